"""A HOAP-3 balance controller in Python with stock python-can and cantools only (no canlink).

Written from docs/protocol.md and the DBC alone, as a third party would: the same controller as
examples/c_controller (same checks, same law, same numbers: the tests hold the two to each other
command for command), on any python-can bus::

    hil dbc -o hoap3_fd.dbc
    python hoap3_ctl.py --dbc hoap3_fd.dbc --bus udp_multicast:ff11::4242@43113 &
    hil emulate --bus udp_multicast:ff11::4242@43113

What it does per cycle: on SYNC(k) note k; check every frame (known ID, not one of the
controller's own, DBC length, E2E Profile 5 CRC, counter); assemble the sensor frames of k;
when complete, run the law (posture hold + ankle pitch and roll feedback from a complementary
filter attitude, see `Law`) and send JOINT_CMD(cycle = k) and the heartbeat (when due). At exit
(robot quiet for --idle-timeout, Ctrl-C, SIGTERM) one JSON line of counters on stdout.

Units: joint positions rad, rates rad/s, specific force m/s^2, time s; the bus carries raw
counts (scales from the DBC).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from dataclasses import dataclass, field

import can
import cantools
import cantools.autosar

ROBOT, CONTROLLER = "ROBOT", "CONTROLLER"
RESTART_CYCLES = 64  # a cycle this far behind: the robot restarted its count
TAG_AHEAD = 7  # cycle tags unwrap into [ref - (modulus - 8), ref + 7]
MAX_GAP_CYCLES = 50  # a longer gap integrates as this many cycles
REJECT_REASONS = ("unknown_id", "bad_length", "corrupted", "repeated", "reordered")


def _attr(obj, name: str, default=None):
    attrs = obj.dbc.attributes if obj.dbc is not None else {}
    return attrs[name].value if name in attrs else default


def c_round(x: float) -> int:
    """Round half away from zero (C's round()), exactly."""
    a = abs(x)
    r = math.floor(a)
    if a - r >= 0.5:
        r += 1
    return int(r) if x >= 0 else -int(r)


# --- the wire profile, from the DBC --------------------------------------------------------


@dataclass
class Msg:
    """One DBC message: what the controller needs of it."""

    name: str
    frame_id: int
    length: int
    sender: str
    group: str  # HilGroup: sync, sensors, status, command, heartbeat
    period: int  # cycles
    phase: int  # sent on cycles k with k % period == phase
    db: cantools.database.Message

    def due(self, k: int) -> bool:
        return k % self.period == self.phase


class Profile:
    """A DBC of the contract: messages, bus joints, scales, cycle."""

    def __init__(self, dbc_path: str) -> None:
        db = cantools.database.load_file(dbc_path)
        self.db = db
        self.name = str(_attr(db, "HilProfile", ""))
        self.cycle_us = int(_attr(db, "HilCycleTime_us", 1000))
        self.cycle_s = self.cycle_us * 1e-6
        self.msgs: dict[int, Msg] = {}
        for m in db.messages:
            period = int(round((m.cycle_time or 0) * 1000)) // self.cycle_us
            self.msgs[m.frame_id] = Msg(m.name, m.frame_id, m.length, m.senders[0],
                                        _attr(m, "HilGroup", ""), max(period, 1),
                                        int(_attr(m, "HilPhase", 0)), m)  # fmt: skip
        self.is_fd = any(m.is_fd for m in db.messages)
        fb = sorted(
            (m for m in self.msgs.values() if m.group == "sensors"), key=lambda m: m.frame_id
        )
        self.joints = [s.name[2:] for m in fb for s in m.db.signals if s.name.startswith("q_")]
        sig = {s.name: s for m in fb for s in m.db.signals}
        self.q_scale = sig[f"q_{self.joints[0]}"].scale
        self.gyro_scale = sig["gyro_x"].scale
        self.accel_scale = sig["accel_x"].scale
        tags = [s for m in db.messages for s in m.signals if s.name == "cycle_tag"]
        self.tag_modulus = (1 << tags[0].length) if tags else 0

    def q_rad(self, counts: int) -> float:
        return counts * self.q_scale

    def q_counts(self, rad: float) -> int:
        return c_round(rad / self.q_scale)


# --- E2E Profile 5 receive checks (docs/protocol.md, "E2E protection") ----------------------


class E2ERx:
    """Receive state of one frame ID: length, CRC, then the counter rule."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.back: int | None = None
        self.lost_last = 0

    def check(self, data: bytes, expected_len: int, data_id: int) -> str:
        """'ok' or the reason the frame is ignored."""
        self.lost_last = 0
        if len(data) != expected_len or len(data) < 3:
            return "bad_length"
        if cantools.autosar.compute_profile5_crc(data, data_id) != data[0] | (data[1] << 8):
            return "corrupted"
        cnt = data[2]
        if self.last is not None:
            d = (cnt - self.last) & 0xFF
            if d == 0:
                return "repeated"
            if d >= 128:  # behind; two in a row, one apart: the sender restarted
                if self.back is None or ((cnt - self.back) & 0xFF) != 1:
                    self.back = cnt
                    return "reordered"
            else:
                self.lost_last = d - 1
        self.last, self.back = cnt, None
        return "ok"


# --- the law -------------------------------------------------------------------------------


@dataclass
class Gains:
    """Gains of the law (defaults: those of the C controller)."""

    kp_pitch: float = 1.0  # rad ankle pitch per rad of ramp pitch
    kp_roll: float = 1.0  # rad of leg lean (ankle and hip roll) per rad of ramp roll
    tau_s: float = 0.5  # complementary filter time constant
    slope_tau_s: float = 0.3  # low-pass of the slope estimate
    max_offset_rad: float = 25.0 * 3.14159265358979323846 / 180.0


@dataclass
class Packet:
    """One cycle's sensors, raw counts (None: not scheduled in this cycle)."""

    cycle: int
    q: list[int]
    gyro: list[int] | None
    accel: list[int] | None
    fsr: list[int] | None


class Law:
    """Posture hold plus ankle pitch and roll feedback against the ramp's slope.

    Trunk attitude R = Rx(roll) Ry(pitch) relative to gravity (IMU = CHEST frame, x forward,
    y left, z up; pitch > 0 leaning forward, roll > 0 leaning left), fused by a complementary
    filter: accelerometer pitch = atan2(-f_x, f_z), roll = atan2(f_y, sqrt(f_x^2 + f_z^2));
    gyro pitch rate w_y, roll rate w_x cos(pitch) + w_z sin(pitch); angle <- a (angle + rate dt)
    + (1 - a) angle_accel, a = tau_s / (tau_s + dt_accel), from the first accelerometer sample.

    The trunk's angles on the feet, from the encoders (joint axes of the HOAP-3 URDF, mean of
    the two legs): pitch_feet = q_CHEST - (q_LFE + q_KN + q_AFE), roll_feet = -(q_LAA + q_AAA).
    The slope under the feet is attitude - angle on the feet. The law holds the posture of the
    first packet (with an accelerometer sample: the robot is still at cycle 0) and takes the
    slope then as the reference; from the next packet on

        u_pitch = kp_pitch (slope_pitch - ref)   on both ankle pitch joints (AFE, + leans back)
        u_roll  = kp_roll  (slope_roll - ref)    on both ankle roll joints (AAA) and, negated,
                                                 both hip roll joints (LAA): the legs lean as a
                                                 parallelogram, the feet keep their pose

    (kp = 1: the trunk keeps its attitude while the ramp tilts). The offsets leave the slope
    estimate unchanged (they move the attitude and the angle on the feet alike), so the law is
    no loop through the servos; and it is linear, so a controller restarted on a running robot
    (it holds what the previous one commanded) continues the same command.
    """

    def __init__(self, profile: Profile, gains: Gains) -> None:
        self.p, self.g = profile, gains
        self.cycle_s = profile.cycle_s
        idx = {n: i for i, n in enumerate(profile.joints)}
        legs = ("R", "L")
        self.afe = [idx.get(f"{s}_AFE") for s in legs]
        self.aaa = [idx.get(f"{s}_AAA") for s in legs]
        self.laa = [idx.get(f"{s}_LAA") for s in legs]
        self.pitch_chain = [[idx.get(f"{s}_{j}") for j in ("LFE", "KN", "AFE")] for s in legs]
        self.chest = idx.get("CHEST")
        self.has_pitch = all(j is not None for c in self.pitch_chain for j in c)
        self.has_roll = all(j is not None for j in self.aaa + self.laa)
        self.reset()

    def reset(self) -> None:
        self.started = self.have_att = self.ref_set = False
        self.last_cycle = self.last_accel_cycle = 0
        self.q_hold: list[int] = []
        self.roll_rad = self.pitch_rad = 0.0
        self.slope_pitch_rad = self.slope_roll_rad = 0.0
        self.pitch_ref_rad = self.roll_ref_rad = 0.0
        self.u_pitch_rad = self.u_roll_rad = 0.0

    def _on_feet(self, q: list[int]) -> tuple[float, float]:
        """(pitch, roll) of the trunk on the feet, rad, from encoder counts."""
        r = self.p.q_rad
        pitch = roll = 0.0
        if self.has_pitch:
            chest = r(q[self.chest]) if self.chest is not None else 0.0
            for lfe, kn, afe in self.pitch_chain:
                pitch += 0.5 * (chest - (r(q[lfe]) + r(q[kn]) + r(q[afe])))
        if self.has_roll:
            for laa, aaa in zip(self.laa, self.aaa, strict=True):
                roll += 0.5 * -(r(q[laa]) + r(q[aaa]))
        return pitch, roll

    def step(self, pkt: Packet) -> tuple[list[int], int]:
        """Joint targets (counts, bus order) for packet `pkt`, and the state (0 STARTING, 1
        RUNNING)."""
        p, g, k = self.p, self.g, pkt.cycle
        dt_s = 0.0
        if not self.started:
            self.started = True
            self.last_cycle = k
            self.q_hold = list(pkt.q)
        else:
            gap = (k - self.last_cycle) & 0xFFFFFFFF
            dt_s = min(gap, MAX_GAP_CYCLES) * self.cycle_s
            self.last_cycle = k
        if pkt.gyro is not None and self.have_att:
            wx, wy, wz = (c * p.gyro_scale for c in pkt.gyro)
            self.pitch_rad += wy * dt_s
            self.roll_rad += (wx * math.cos(self.pitch_rad) + wz * math.sin(self.pitch_rad)) * dt_s
        if pkt.accel is not None:
            ax, ay, az = (c * p.accel_scale for c in pkt.accel)
            pitch_acc = math.atan2(-ax, az)
            roll_acc = math.atan2(ay, math.sqrt(ax * ax + az * az))
            if not self.have_att:
                self.have_att = True
                self.pitch_rad, self.roll_rad = pitch_acc, roll_acc
            else:
                gap = (k - self.last_accel_cycle) & 0xFFFFFFFF
                dt_a = min(gap, MAX_GAP_CYCLES) * self.cycle_s
                a = g.tau_s / (g.tau_s + dt_a)
                self.pitch_rad = a * self.pitch_rad + (1.0 - a) * pitch_acc
                self.roll_rad = a * self.roll_rad + (1.0 - a) * roll_acc
            self.last_accel_cycle = k
        feet_pitch, feet_roll = self._on_feet(pkt.q)
        if not self.ref_set:
            self.slope_pitch_rad = self.pitch_rad - feet_pitch
            self.slope_roll_rad = self.roll_rad - feet_roll
        else:
            b = dt_s / (g.slope_tau_s + dt_s)
            self.slope_pitch_rad += b * (self.pitch_rad - feet_pitch - self.slope_pitch_rad)
            self.slope_roll_rad += b * (self.roll_rad - feet_roll - self.slope_roll_rad)
        q = list(self.q_hold)
        if not self.ref_set:
            if self.have_att:
                self.ref_set = True
                self.pitch_ref_rad, self.roll_ref_rad = self.slope_pitch_rad, self.slope_roll_rad
            return q, 0
        lim = g.max_offset_rad
        if self.has_pitch:
            self.u_pitch_rad = _clip(g.kp_pitch * (self.slope_pitch_rad - self.pitch_ref_rad), lim)
        if self.has_roll:
            self.u_roll_rad = _clip(g.kp_roll * (self.slope_roll_rad - self.roll_ref_rad), lim)
        for joints, u in ((self.afe, self.u_pitch_rad), (self.aaa, self.u_roll_rad),
                          (self.laa, -self.u_roll_rad)):  # fmt: skip
            for j in joints:
                if j is not None:
                    q[j] = p.q_counts(p.q_rad(self.q_hold[j]) + u)
        return q, 1


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


# --- the node ------------------------------------------------------------------------------


def unwrap_tag(tag: int, modulus: int, ref: int) -> int:
    """Full cycle c with c % modulus == tag, in [ref - (modulus - 8), ref + 7]."""
    base = ref - (modulus - 1 - TAG_AHEAD)
    c = base + ((tag - base) % modulus)
    return c + modulus if c < 0 else c


def _diff(a: int, b: int) -> int:
    """a - b of two uint32 cycle numbers, signed."""
    d = (a - b) & 0xFFFFFFFF
    return d - (1 << 32) if d >= 1 << 31 else d


@dataclass
class _Assembly:
    cycle: int | None = None
    parts: dict[int, bytes] = field(default_factory=dict)
    done: bool = False


class Controller:
    """The controller's protocol logic: feed() every received frame, it returns the frames to
    send (can.Message). Counters in `counts`."""

    def __init__(self, profile: Profile, gains: Gains) -> None:
        self.p = profile
        self.law = Law(profile, gains)
        self.rx = {i: E2ERx() for i in profile.msgs}
        self.tx_cnt = {i: 0 for i in profile.msgs}
        self.sync_cycle: int | None = None
        self.answered: int | None = None
        self.packet_cycle: int | None = None
        self.sens, self.stat = _Assembly(), _Assembly()
        self.status: dict | None = None
        self.counts = dict.fromkeys(
            ("syncs", "cycles", "late", "received", "lost", *REJECT_REASONS, "own_echo_ignored",
             "stale", "incomplete", "robot_restarts"), 0)  # fmt: skip
        #: (cycle, pitch_rad, roll_rad, u_pitch_rad, u_roll_rad) per law step, if not None
        self.trace: list[tuple] | None = None

    @property
    def frames_rejected(self) -> int:
        return sum(self.counts[r] for r in REJECT_REASONS)

    def feed(self, msg: can.Message) -> tuple[bool, list[can.Message]]:
        """(a valid ROBOT frame?, frames to send) for one received frame."""
        n = self.counts
        m = self.p.msgs.get(msg.arbitration_id)
        if m is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            n["unknown_id"] += 1
            return False, []
        if m.sender == CONTROLLER:
            n["own_echo_ignored"] += 1
            return False, []
        data = bytes(msg.data)
        rx = self.rx[m.frame_id]
        verdict = rx.check(data, m.length, m.frame_id)
        if verdict != "ok":
            n[verdict] += 1
            return False, []
        n["received"] += 1
        n["lost"] += rx.lost_last
        sig = m.db.decode(data, decode_choices=False, scaling=False)
        if m.group == "sync":
            self._on_sync(sig["cycle"])
            return True, []
        if self.sync_cycle is None:
            return True, []  # the cycle of a frame is known from the first SYNC on
        k = sig["cycle"] if "cycle" in sig else unwrap_tag(sig["cycle_tag"], self.p.tag_modulus,
                                                           self.sync_cycle)  # fmt: skip
        if m.group == "sensors":
            due = {i for i, s in self.p.msgs.items() if s.group == "sensors" and s.due(k)}
            if self._add(self.sens, k, m.frame_id, data, due):
                return True, self._on_packet(k)
        elif m.group == "status":
            due = {i for i, s in self.p.msgs.items() if s.group == "status"}
            if self._add(self.stat, k, m.frame_id, data, due):
                self.status = {}
                for i, d in self.stat.parts.items():
                    self.status.update(self.p.msgs[i].db.decode(d, decode_choices=False))
        return True, []

    def _add(self, a: _Assembly, k: int, i: int, data: bytes, due: set[int]) -> bool:
        if a.cycle is None or _diff(k, a.cycle) > 0 or _diff(k, a.cycle) < -RESTART_CYCLES:
            if a.parts and not a.done:
                self.counts["incomplete"] += 1
            a.cycle, a.parts, a.done = k, {}, False
        elif _diff(k, a.cycle) < 0:
            self.counts["stale"] += 1
            return False
        if a.done:
            a.parts, a.done = {}, False
        a.parts[i] = data
        if due <= a.parts.keys():
            a.done = True
            return True
        return False

    def _on_sync(self, k: int) -> None:
        if self.sync_cycle is not None and k != self.sync_cycle:
            if self.answered != self.sync_cycle:
                self.counts["late"] += 1
            if _diff(k, self.sync_cycle) < -RESTART_CYCLES:
                self.counts["robot_restarts"] += 1
                self.law.reset()
                self.packet_cycle = self.answered = None
        self.sync_cycle = k
        self.counts["syncs"] += 1

    def _on_packet(self, k: int) -> list[can.Message]:
        if self.packet_cycle is not None and _diff(k, self.packet_cycle) <= 0:
            return []
        fields: dict[str, list[int]] = {}
        for i, d in sorted(self.sens.parts.items()):
            m = self.p.msgs[i]
            sig = m.db.decode(d, decode_choices=False, scaling=False)
            for s in m.db.signals:
                prefix = s.name.split("_", 1)[0]
                if prefix in ("q", "gyro", "accel", "fsr"):
                    fields.setdefault(prefix, []).append(sig[s.name])
        pkt = Packet(k, fields["q"], fields.get("gyro"), fields.get("accel"), fields.get("fsr"))
        q_cmd, state = self.law.step(pkt)
        self.packet_cycle = k
        if self.trace is not None:
            lw = self.law
            self.trace.append(
                (
                    k,
                    lw.pitch_rad,
                    lw.roll_rad,
                    lw.u_pitch_rad,
                    lw.u_roll_rad,
                    lw.slope_pitch_rad,
                    lw.slope_roll_rad,
                )
            )
        if _diff(k, self.sync_cycle) < 0 or self.answered == k:
            return []  # the answer to SYNC(k) is due before SYNC(k+1): not once that came
        self.answered = k
        self.counts["cycles"] += 1
        return self._answer(k, q_cmd, state)

    def _answer(self, k: int, q_cmd: list[int], state: int) -> list[can.Message]:
        out = []
        joints = iter(q_cmd)
        for m in sorted(self.p.msgs.values(), key=lambda m: m.frame_id):
            if m.sender != CONTROLLER or m.group not in ("command", "heartbeat") or not m.due(k):
                continue
            sig = {s.name: 0 for s in m.db.signals}
            sig["cycle" if "cycle" in sig else "cycle_tag"] = (
                k if "cycle" in sig else k % self.p.tag_modulus
            )
            sig["CNT"] = self.tx_cnt[m.frame_id]
            self.tx_cnt[m.frame_id] = (self.tx_cnt[m.frame_id] + 1) & 0xFF
            if m.group == "command":
                for s in m.db.signals:
                    if s.name.startswith("q_"):
                        sig[s.name] = next(joints)
            else:
                sig["state"] = state
            # unused bits and padding 0 (cantools' padding=True would set them to 1)
            data = bytearray(m.db.encode(sig, scaling=False, padding=False, strict=True))
            crc = cantools.autosar.compute_profile5_crc(bytes(data), m.frame_id)
            data[0], data[1] = crc & 0xFF, crc >> 8
            out.append(can.Message(arbitration_id=m.frame_id, data=bytes(data),
                                   is_extended_id=False, is_fd=self.p.is_fd,
                                   bitrate_switch=self.p.is_fd))  # fmt: skip
        return out

    def summary(self, end: str) -> dict:
        return {
            "controller": "hoap3_ctl.py",
            "profile": self.p.name,
            "end": end,
            **{k: self.counts[k] for k in ("cycles", "late", "syncs")},
            "frames_received": self.counts["received"],
            "frames_lost": self.counts["lost"],
            "frames_rejected": self.frames_rejected,
            "rejected": {r: self.counts[r] for r in REJECT_REASONS},
            **{
                k: self.counts[k]
                for k in ("stale", "incomplete", "own_echo_ignored", "robot_restarts")
            },  # fmt: skip
            "robot_status": self.status,
        }


# --- command line --------------------------------------------------------------------------


def open_bus(spec: str, fd: bool) -> can.BusABC:
    """python-can bus from `udp_multicast:GROUP@PORT`, `socketcan:vcan0` or `INTERFACE:CHANNEL`."""
    interface, sep, channel = spec.partition(":")
    if not sep or not channel:
        raise ValueError(f"--bus {spec!r}: accepted INTERFACE:CHANNEL, e.g. socketcan:vcan0 or "
                         "udp_multicast:ff11::4242@43113")  # fmt: skip
    kw: dict = {}
    if interface == "udp_multicast" and not channel.lower().startswith("ff11:"):
        # interface-local IPv6 groups only: nothing leaves the host, no other host hears it
        raise ValueError(f"--bus {spec!r}: accepted udp_multicast groups are interface-local "
                         "IPv6 ones (ff11::...), e.g. udp_multicast:ff11::4242@43113")  # fmt: skip
    if interface == "udp_multicast" and "@" in channel:
        channel, port = channel.rsplit("@", 1)
        if not (port.isdigit() and 0 < int(port) < 65536):
            raise ValueError(f"--bus {spec!r}: port {port!r}; accepted 1..65535")
        kw["port"] = int(port)
    return can.Bus(interface=interface, channel=channel, fd=fd, **kw)


EXAMPLES = """examples:
  hil dbc -o hoap3_fd.dbc
  python hoap3_ctl.py --dbc hoap3_fd.dbc --bus udp_multicast:ff11::4242@43113 &
  hil emulate --bus udp_multicast:ff11::4242@43113
  python hoap3_ctl.py --dbc hoap3_fd.dbc --bus socketcan:vcan0 --no-feedback
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="hoap3_ctl.py",
        description="HOAP-3 balance controller (stock python-can + cantools): posture hold plus "
        "ankle pitch and roll feedback from a complementary-filter trunk attitude.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--dbc", required=True, metavar="FILE", help="the DBC (`hil dbc -o FILE`)")
    ap.add_argument("--bus", required=True, metavar="SPEC", help="python-can INTERFACE:CHANNEL")
    ap.add_argument("--no-feedback", action="store_true", help="gains 0: posture hold alone")
    g0 = Gains()
    for name, help_ in (("kp_pitch", "rad/rad"), ("kp_roll", "rad/rad"), ("tau_s", "s"),
                        ("slope_tau_s", "s")):  # fmt: skip
        flag = "--" + name.removesuffix("_s").replace("_", "-")
        ap.add_argument(flag, dest=name, type=float, default=getattr(g0, name),
                        help=f"{help_} (default {getattr(g0, name)})")  # fmt: skip
    ap.add_argument("--idle-timeout", type=float, default=2.0, metavar="S",
                    help="exit when the robot has been quiet this long (default 2 s)")  # fmt: skip
    ap.add_argument("--compute-us", type=float, default=0.0, metavar="US",
                    help="answer no sooner than US after the SYNC arrived: a slower controller "
                    "(what real time does to it: docs/protocol.md, 'Latency budget')")  # fmt: skip
    a = ap.parse_args(argv)
    if not 0.0 <= a.compute_us <= 1e6:
        print(f"hoap3_ctl.py: --compute-us {a.compute_us:g}: accepted 0..1e6", file=sys.stderr)
        return 2
    gains = Gains(a.kp_pitch, a.kp_roll, a.tau_s, a.slope_tau_s)
    if a.no_feedback:
        gains.kp_pitch = gains.kp_roll = 0.0
    try:
        profile = Profile(a.dbc)
    except (OSError, UnicodeError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        print(f"hoap3_ctl.py: --dbc {a.dbc}: cannot read it ({first})", file=sys.stderr)
        return 2
    except (KeyError, IndexError, ValueError):
        print(f"hoap3_ctl.py: --dbc {a.dbc}: not a HOAP-3 HIL DBC (no joint, gyro or "
              "accelerometer signals; `hil dbc -o FILE` writes one)", file=sys.stderr)  # fmt: skip
        return 2
    try:
        bus = open_bus(a.bus, profile.is_fd)
    except (ValueError, can.CanError, OSError) as exc:
        print(f"hoap3_ctl.py: {exc}", file=sys.stderr)
        return 2
    ctl = Controller(profile, gains)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append("SIGTERM"))
    end, last_robot = "robot quiet", None
    sync_ids = {i for i, m in profile.msgs.items() if m.group == "sync"}
    spin_s, t_sync = a.compute_us * 1e-6, 0.0
    try:
        while not stop:
            msg = bus.recv(timeout=0.1)
            now = time.monotonic()
            if msg is None:
                if last_robot is not None and now - last_robot > a.idle_timeout:
                    break
                continue
            if msg.arbitration_id in sync_ids:
                t_sync = time.perf_counter()
            robot, out = ctl.feed(msg)
            if robot:
                last_robot = now
            if out and spin_s:
                while time.perf_counter() - t_sync < spin_s:
                    pass
            for m in out:
                bus.send(m)
    except KeyboardInterrupt:
        end = "SIGINT"
    finally:
        bus.shutdown()
    if stop:
        end = stop[0]
    print(json.dumps(ctl.summary(end)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
