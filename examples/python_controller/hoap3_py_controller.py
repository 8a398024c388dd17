#!/usr/bin/env python3
"""A HOAP-3 balance controller written from docs/protocol.md alone, as a third party would.

Stock python-can for the bus and cantools with the profile's DBC (`hil dbc -o hoap3_fd.dbc`)
for the frame layouts; nothing of this project is imported. Per cycle it waits for SYNC(k),
collects the joint, gyro, accelerometer and FSR frames of k (checking length, CRC and counter
as the protocol says; bad frames are rejected and counted), and answers with JOINT_CMD(k) and
CTRL_HEARTBEAT(k) before SYNC(k+1).

The law: hold the posture measured at the first sensor packet, plus ankle pitch (and ankle and
hip roll) integral feedback on the trunk's attitude, estimated with a complementary filter of
the gyro and the accelerometer, so the trunk stays upright as the ramp tilts the feet.
`--hold-only` sets the feedback gains to 0 (posture hold alone); `--compute-us N` spins N us
per cycle before answering (a slower controller: what real time does to it,
docs/protocol.md, "Latency budget").

    hil dbc -o hoap3_fd.dbc
    python hoap3_py_controller.py --dbc hoap3_fd.dbc --bus socketcan:vcan0 --hold-only
    python hoap3_py_controller.py --dbc hoap3_fd.dbc \
        --bus udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@43000

It ends when the robot has been quiet for --idle-timeout seconds (or on SIGINT/SIGTERM) and
prints its counters as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time

import can
import cantools
from cantools.autosar import compute_profile5_crc

SENSORS = ("JOINT_FB", "IMU_GYRO", "IMU_ACCEL", "FOOT_FSR")
#: joints the attitude feedback moves: (signal, sign); see the module doc
PITCH_JOINTS = (("q_R_AFE", -1.0), ("q_L_AFE", -1.0))
ROLL_JOINTS = (("q_R_AAA", -1.0), ("q_L_AAA", -1.0), ("q_R_LAA", 1.0), ("q_L_LAA", 1.0))


def open_bus(spec: str) -> can.BusABC:
    """A stock python-can bus from 'interface:channel' (udp_multicast: channel GROUP@PORT)."""
    kind, _, chan = spec.partition(":")
    if kind == "udp_multicast":
        group, _, port = chan.rpartition("@")
        return can.Bus(interface="udp_multicast", channel=group, port=int(port), fd=True)
    if kind == "socketcan":
        return can.Bus(interface="socketcan", channel=chan, fd=True)
    raise SystemExit(f"--bus {spec!r}: accepted socketcan:IFACE or udp_multicast:GROUP@PORT")


class Receiver:
    """The protocol's receive checks, per frame ID (docs/protocol.md, "E2E protection")."""

    def __init__(self, db: cantools.database.Database, own: set[int]) -> None:
        self.db, self.own = db, own
        self.last_cnt: dict[int, int] = {}
        self.behind: dict[int, int] = {}
        self.rejected = dict.fromkeys(
            ("unknown_id", "bad_length", "corrupted", "repeated", "reordered"), 0
        )
        self.lost = 0

    def check(self, msg: can.Message):
        """The decoded raw signals of an accepted frame, else None (counted)."""
        if msg.arbitration_id in self.own:
            return None  # our own echo
        try:
            m = self.db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            self.rejected["unknown_id"] += 1
            return None
        data = bytes(msg.data)
        if len(data) != m.length:
            self.rejected["bad_length"] += 1
            return None
        if compute_profile5_crc(data, m.frame_id) != data[0] | (data[1] << 8):
            self.rejected["corrupted"] += 1
            return None
        cnt, fid = data[2], m.frame_id
        last = self.last_cnt.get(fid)
        if last is not None:
            d = (cnt - last) % 256
            if d == 0:
                self.rejected["repeated"] += 1
                return None
            if d >= 128:  # behind: ignored, unless the sender restarted (rule 5)
                if self.behind.get(fid) != (cnt - 1) % 256:
                    self.behind[fid] = cnt
                    self.rejected["reordered"] += 1
                    return None
            else:
                self.lost += d - 1
        self.last_cnt[fid] = cnt
        self.behind.pop(fid, None)
        return m.name, m.decode(data, decode_choices=False, scaling=False)


class Controller:
    def __init__(self, db, scale: dict[str, float], gain_pitch: float, gain_roll: float) -> None:
        self.db, self.scale = db, scale
        self.cmd = db.get_message_by_name("JOINT_CMD")
        self.hb = db.get_message_by_name("CTRL_HEARTBEAT")
        self.q_names = [s.name for s in self.cmd.signals if s.name.startswith("q_")]
        self.q0: dict[str, int] | None = None
        self.kp, self.kr = gain_pitch, gain_roll
        self.roll = self.pitch = 0.0
        self.roll0 = self.pitch0 = None
        self.u_pitch = self.u_roll = 0.0
        self.cnt = {self.cmd.frame_id: 0, self.hb.frame_id: 0}
        self.last_k: int | None = None

    def step(self, k: int, frames: dict[str, dict], dt: float) -> dict[str, int]:
        fb, gy, ac = frames["JOINT_FB"], frames["IMU_GYRO"], frames["IMU_ACCEL"]
        if self.q0 is None:  # hold the posture the robot has at the start
            self.q0 = {n: fb[n] for n in self.q_names}
        g = self.scale["gyro"]
        fx, fy, fz = (ac[f"accel_{a}"] * self.scale["accel"] for a in "xyz")
        # complementary filter of the trunk attitude (rad): gyro high-passed, accel low-passed
        roll_acc = math.atan2(fy, fz)
        pitch_acc = math.atan2(-fx, math.hypot(fy, fz))
        a = 0.995  # time constant ~0.2 s: the accelerometer also feels the body's motion
        if self.last_k is None:
            self.roll, self.pitch = roll_acc, pitch_acc
        else:
            self.roll = a * (self.roll + gy["gyro_x"] * g * dt) + (1 - a) * roll_acc
            self.pitch = a * (self.pitch + gy["gyro_y"] * g * dt) + (1 - a) * pitch_acc
        self.last_k = k
        if self.roll0 is None:
            self.roll0, self.pitch0 = self.roll, self.pitch
        # integral feedback: the ankles turn until the trunk is as upright as at the start
        self.u_pitch -= self.kp * (self.pitch - self.pitch0) * dt
        self.u_roll -= self.kr * (self.roll - self.roll0) * dt
        lim = math.radians(25.0)
        self.u_pitch = min(max(self.u_pitch, -lim), lim)
        self.u_roll = min(max(self.u_roll, -lim), lim)
        q = dict(self.q0)
        per = self.scale["q"]
        for name, sign in PITCH_JOINTS:
            q[name] += round(sign * self.u_pitch / per)
        for name, sign in ROLL_JOINTS:
            q[name] += round(sign * self.u_roll / per)
        return q

    def frames(self, k: int, q: dict[str, int], compute_us: int) -> list[can.Message]:
        out = []
        for m, sig in (
            (self.cmd, {"cycle": k, "flags": 0, **q}),
            (self.hb, {"cycle": k, "state": 1, "flags": 0, "compute_time_us": compute_us}),
        ):
            cnt = self.cnt[m.frame_id]
            self.cnt[m.frame_id] = (cnt + 1) % 256
            values = dict.fromkeys((s.name for s in m.signals), 0)  # reserved, SecOC: 0
            values.update(sig, CNT=cnt)
            data = bytearray(m.encode(values, scaling=False, strict=False))
            crc = compute_profile5_crc(bytes(data), m.frame_id)
            data[0], data[1] = crc & 0xFF, crc >> 8
            out.append(
                can.Message(
                    arbitration_id=m.frame_id,
                    data=data,
                    is_extended_id=False,
                    is_fd=True,
                    bitrate_switch=True,
                )
            )
        return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog="examples:\n  hil dbc -o hoap3_fd.dbc && python hoap3_py_controller.py "
        "--dbc hoap3_fd.dbc --bus socketcan:vcan0",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--bus", required=True, help="socketcan:IFACE or udp_multicast:GROUP@PORT")
    ap.add_argument("--dbc", required=True, help="the fd profile's DBC (hil dbc -o FILE)")
    ap.add_argument("--gain-pitch", type=float, default=2.0, help="ankle pitch gain (1/s)")
    ap.add_argument("--gain-roll", type=float, default=1.0, help="ankle/hip roll gain (1/s)")
    ap.add_argument("--hold-only", action="store_true", help="gains 0: posture hold alone")
    ap.add_argument("--compute-us", type=float, default=0.0, help="spin this long per cycle")
    ap.add_argument("--idle-timeout", type=float, default=2.0, help="quit after this quiet (s)")
    a = ap.parse_args(argv)
    db = cantools.database.load_file(a.dbc)
    scale = {
        "q": db.get_message_by_name("JOINT_FB").get_signal_by_name("q_R_AFE").scale,
        "gyro": db.get_message_by_name("IMU_GYRO").get_signal_by_name("gyro_x").scale,
        "accel": db.get_message_by_name("IMU_ACCEL").get_signal_by_name("accel_x").scale,
    }
    sync = db.get_message_by_name("SYNC")
    cycle_s = (sync.cycle_time or 1) / 1000.0
    gains = (0.0, 0.0) if a.hold_only else (a.gain_pitch, a.gain_roll)
    ctrl = Controller(db, scale, *gains)
    rx = Receiver(db, own=set(ctrl.cnt))
    bus = open_bus(a.bus)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    k = None
    got: dict[str, dict] = {}
    counts = {"cycles": 0, "late_syncs": 0}
    last_rx = time.monotonic()
    try:
        while not stop:
            msg = bus.recv(timeout=0.05)
            now = time.monotonic()
            if msg is None:
                if counts["cycles"] and now - last_rx > a.idle_timeout:
                    break
                continue
            t_sync = time.perf_counter()
            res = rx.check(msg)
            if res is None:
                continue
            last_rx = now
            name, sig = res
            if name == "SYNC":
                if k is not None and len(got) < len(SENSORS):
                    counts["late_syncs"] += 1  # the last cycle never completed
                k, got, t0 = sig["cycle"], {}, t_sync
                continue
            if name in SENSORS and k is not None and sig["cycle"] == k:
                got[name] = sig
                if len(got) == len(SENSORS):
                    dt = cycle_s if ctrl.last_k is None else (k - ctrl.last_k) * cycle_s
                    q = ctrl.step(k, got, max(dt, cycle_s))
                    while (time.perf_counter() - t0) * 1e6 < a.compute_us:
                        pass
                    us = int(min((time.perf_counter() - t0) * 1e6, 65535))
                    for m in ctrl.frames(k, q, us):
                        bus.send(m)
                    counts["cycles"] += 1
                    k = None
    finally:
        bus.shutdown()
        att = {
            "trunk_roll_deg": round(math.degrees(ctrl.roll - (ctrl.roll0 or 0.0)), 2),
            "trunk_pitch_deg": round(math.degrees(ctrl.pitch - (ctrl.pitch0 or 0.0)), 2),
            "ankle_roll_deg": round(math.degrees(ctrl.u_roll), 2),
            "ankle_pitch_deg": round(math.degrees(ctrl.u_pitch), 2),
        }
        print(json.dumps({**counts, "lost": rx.lost, "rejected": rx.rejected, **att}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
