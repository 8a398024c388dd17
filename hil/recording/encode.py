"""Turn side-channel records (hil/recording/tap.py) into channel messages and write them.

Runs in the recorder process. Floats are rounded to 6 decimals (1 um, 1 urad); decoded signals
to the fewest decimals that keep each raw value distinct (raw = round(value / scale)).
A value that is not finite is left out (its field is absent: the apps' JSON-schema subset
has one type per field, so no nulls), so every message is strict JSON. Wall times are kept to
the microsecond. Nothing derivable from another channel is written twice at 1 kHz (commands and
encoder readings are in /can/signals).
"""

from __future__ import annotations

import json
import math

import numpy as np

from canlink.e2e import check_crc
from hil.recording import schemas as S
from hil.recording.scene import SceneBuilder, _time

DECIMALS = 6
#: /emulator is written when a value changes, else every this many cycles.
EMULATOR_EVERY = 100
#: Cycles between full covariance matrices on /estimator (the std devs are every cycle).
P_EVERY = 10
LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = 2, 3, 4, 5


def fl(x) -> float | None:
    """x rounded to DECIMALS; None (the field is left out) if not finite."""
    x = float(x)
    return round(x, DECIMALS) if math.isfinite(x) else None


def fa(a, decimals: int = DECIMALS) -> list | None:
    """A flat list rounded to `decimals`; None (the field is left out) if any value is not
    finite (an array of numbers has one item type: no nulls in it)."""
    a = np.round(np.asarray(a, dtype=float).ravel(), decimals)
    return a.tolist() if np.isfinite(a).all() else None


def _clean(obj):
    """obj without None values and non-finite floats in its objects, and without the arrays
    holding one: a missing value is an absent field (docs/logging.md)."""
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            v = _clean(v)
            if v is not _GONE:
                out[k] = v
        return out
    if isinstance(obj, list):
        items = [_clean(v) for v in obj]
        return _GONE if any(v is _GONE for v in items) else items
    if obj is None or (isinstance(obj, float) and not math.isfinite(obj)):
        return _GONE
    return obj


_GONE = object()


#: Decoded signals are written for one bus cycle in this many (50 Hz at 1 kHz): they repeat
#: what /can/frames holds raw at every cycle (`hil export` decodes every frame with the
#: attached DBC), and at full rate they were 45 % of the log (1.42 GB/h, budget 1 GB/h).
SIGNALS_EVERY = 20

#: Contact-derived /truth fields (every CONTACT_EVERY-th cycle), after the 1 kHz ones.
_CONTACT_KEYS = (
    "support_centre_xy_m",
    "stability_margin_m",
    "foot_contact",
    "fell",
    "fell_reason",
    "base_pos_m",
    "base_quat_xyzw",
    "q_rad",
    "support_polygon_xy_m",
)
#: E2E protection fields: in the raw frames, left out of the decoded signals.
E2E_FIELDS = ("CRC", "CNT")


def _digits(scale: float) -> int | None:
    """Fewest decimals that keep every raw value distinct (10^-d <= scale); None: integer."""
    if scale == int(scale):
        return None
    return max(0, math.ceil(-math.log10(abs(scale)) - 1e-9))


class _MsgConv:
    """Precompiled physical conversion of one DBC message (vectorised, E2E fields dropped)."""

    def __init__(self, spec, message) -> None:
        sig = {s.name: s for s in message.signals}
        self.spec = spec
        names = spec.layout.names
        keep = [i for i, n in enumerate(names) if n not in E2E_FIELDS]
        self.names = [names[i] for i in keep]
        self.keep = np.array(keep, dtype=np.intp)
        scale = np.array([float(sig[names[i]].scale) for i in keep])
        offset = np.array([float(sig[names[i]].offset) for i in keep])
        nd = [_digits(float(sig[names[i]].scale)) for i in keep]
        self.is_int = all(d is None for d in nd) and not offset.any()
        self.scale, self.offset = scale, offset
        self.p10 = np.array([1.0 if d is None else 10.0**d for d in nd])

    def decode(self, raw: tuple) -> dict:
        if self.is_int:
            vals = [raw[i] for i in self.keep]
        else:
            a = np.asarray(raw, dtype=float)[self.keep] * self.scale + self.offset
            vals = (np.rint(a * self.p10) / self.p10).tolist()
        return dict(zip(self.names, vals, strict=True))


class FrameDecoder:
    """Raw frame -> (name, sender, decoded signal dict) from the DBC, and the SYNC cycle.

    every: convert the signals only of the bus cycles that are a multiple of it (the others
    get SKIPPED: their length is checked and a SYNC still sets `cycle`); None: every cycle.
    """

    def __init__(self, contract, every: int | None = None) -> None:
        self.contract = contract
        self.every = every
        self._msg = {}
        for spec in contract.specs.values():
            m = contract.db.get_message_by_frame_id(spec.frame_id)
            self._msg[spec.frame_id] = (spec, _MsgConv(spec, m), spec.layout.unpack_fast)
        self.sync_id = contract.groups["sync"][0].frame_id
        self.cycle = -1

    def decode(self, frame_id: int, data: bytes) -> tuple[str, str, dict | None]:
        got = self._msg.get(frame_id)
        if got is None:
            return "", "", None
        spec, conv, unpack = got
        if len(data) != spec.length:
            return spec.name, spec.sender, None
        raw = None
        if frame_id == self.sync_id and check_crc(data, frame_id):
            # a corrupted SYNC (the soak's bit flips) never moves the cycle: its cycle field
            # would date the log's messages up to 2^28 cycles (3 days) away and roll the file
            raw = unpack(data)
            self.cycle = int(raw[spec.cycle_index])
        if self.every is not None and self.cycle % self.every:
            return spec.name, spec.sender, SKIPPED
        return spec.name, spec.sender, conv.decode(unpack(data) if raw is None else raw)


#: FrameDecoder.decode's signals of a frame whose cycle is not converted (length checked).
SKIPPED: dict = {}


def _json(obj) -> bytes:
    """Compact strict JSON; fields without a finite value are left out (see _clean)."""
    return json.dumps(_clean(obj), separators=(",", ":"), allow_nan=False).encode()


def _r6(*vals) -> list:
    """Floats rounded to 6 decimals exactly as numpy.round (rint(x * 1e6) / 1e6, the sign of
    zero kept); non-finite values pass through."""
    out = []
    for v in vals:
        m = float(v) * 1e6
        if m - m == 0.0:  # finite
            r = round(m)
            out.append(r / 1e6 if r else math.copysign(0.0, m))
        else:
            out.append(float(v))
    return out


def _finite(vals) -> bool:
    return all(v - v == 0.0 for v in vals)


#: Timing fields of /truth (of the previous cycle: its work and its command's latency are
#: known at this cycle's tick) and of the closing /emulator message (the last cycle's), from the
#: seconds the tap records, in whole microseconds: at 0.1 us they cost 2.7 B per cycle more
#: (docs/logging.md). The SYNC times themselves are the publish times (ns).
TIMING_KEYS = ("emulator_busy_us", "command_latency_us")


def _timing_text(seconds) -> str:
    """',"key":value' for each finite value (integer us); a value not known is left out."""
    out = ""
    for key, x in zip(TIMING_KEYS, seconds, strict=True):
        us = float(x) * 1e6
        if us - us == 0.0:
            out += f',"{key}":{round(us)}'
    return out


class SupportPolygon:
    """A CCW convex support polygon (world XY, m, as robot_emu's truth gives it) and the
    signed distance of a point to its edge, as robot_emu/world.py defines the stability
    margin: > 0 inside, < 0 outside (the distance to the polygon), NaN for no polygon."""

    def __init__(self, points) -> None:
        pts = [(float(x), float(y)) for x, y in np.asarray(points, dtype=float).reshape(-1, 2)]
        n = len(pts)
        self.closed = n >= 3
        self.edges = []
        for i in range(n if n >= 3 else max(1, n - 1) if n else 0):
            ax, ay = pts[i]
            bx, by = pts[(i + 1) % n]
            ex, ey = bx - ax, by - ay
            L2 = ex * ex + ey * ey
            self.edges.append((ax, ay, ex, ey, L2, math.sqrt(L2)))

    def margin(self, px: float, py: float) -> float:
        if not self.edges:
            return math.nan
        inside = self.closed
        d_in = d_out = math.inf
        for ax, ay, ex, ey, L2, L in self.edges:
            if self.closed:
                d = (ex * (py - ay) - ey * (px - ax)) / L
                if d < 0:
                    inside = False
                d_in = min(d_in, d)
            t = 0.0 if L2 == 0 else min(1.0, max(0.0, ((px - ax) * ex + (py - ay) * ey) / L2))
            d_out = min(d_out, math.hypot(ax + t * ex - px, ay + t * ey - py))
        return d_in if inside else -d_out


class Encoder:
    """Writes the channels of one run. base_ns: log time of cycle 0; dt_ns: cycle period.

    scene_every: cycles between 3D scene messages (20 -> 50 Hz at 1 kHz); None: no scene.
    log_time_from_wall: log times from each frame's wall time (standalone `hil record`).
    """

    def __init__(
        self,
        writer,
        contract,
        *,
        base_ns: int,
        scene: SceneBuilder | None = None,
        scene_every: int = 20,
        log_time_from_wall: bool = False,
    ) -> None:
        self.w = writer
        self.dec = FrameDecoder(contract, every=SIGNALS_EVERY)
        self.base_ns = base_ns
        self.dt_ns = int(round(contract.cycle_s * 1e9))
        self.scene = scene
        self.scene_every = scene_every
        self.from_wall = log_time_from_wall
        writer.add_schema("/can/signals", *S.signals_schema(contract.db, contract.profile))
        #: What could not be drawn of the robot's shape (a mesh file that cannot be read)
        self.shape_warnings: list[str] = []
        if scene is not None:  # the robot's shape, once, at cycle 0's time
            shape, self.shape_warnings = scene.robot(base_ns)
            writer.write_raw(S.ROBOT_TOPIC, base_ns, _json(shape), base_ns)
        self._frames: list[str] = []
        self._signals: dict = {}
        self._t_first = 0
        self._foot0 = None
        self._contact = None
        self._emu_prev = None
        self._emu_state = None
        self._last_t_s = math.nan
        self._support: SupportPolygon | None = None  # of the last contact cycle
        self._ctrl_prev = (None, 0)
        self.fell_logged = False
        self.counts = {"frames": 0, "truth": 0, "controller": 0, "events": 0}

    def t(self, cycle: int) -> int:
        return self.base_ns + max(cycle, 0) * self.dt_ns

    def event(self, t_ns: int, level: int, name: str, message: str) -> None:
        self.w.write(
            "/events",
            t_ns,
            {"timestamp": _time(t_ns), "level": level, "message": message, "name": name,
             "file": "", "line": 0},
        )  # fmt: skip
        self.counts["events"] += 1

    # -- records ------------------------------------------------------------------------
    def frame(self, rec: tuple) -> None:
        """One raw frame. Frames are grouped by bus cycle (a SYNC starts the next group)."""
        _, t_wall, fid, data, is_fd, brs, direction = rec
        t_wall -= t_wall % 1000
        prev = self.dec.cycle
        name, sender, sig = self.dec.decode(fid, data)
        if self.dec.cycle != prev and self._frames:
            self._emit_frames(prev)
        if not self._frames:
            self._t_first = t_wall
        self._frames.append(
            f'{{"t_us":{(t_wall - self._t_first) // 1000},"id":{fid},'
            f'"dir":"{"rx" if direction else "tx"}","dlc":{len(data)},'
            f'"fd":{"true" if is_fd else "false"},"brs":{"true" if brs else "false"},'
            f'"data":"{data.hex()}"}}'
        )
        if sig is SKIPPED:
            pass
        elif sig is not None:
            self._signals[name] = sig
        elif name:
            self.event(
                self._t_group(self.dec.cycle, t_wall),
                LOG_WARNING,
                "bus",
                f"frame {name} (0x{fid:X}) has {len(data)} bytes, the DBC says otherwise",
            )
        self.counts["frames"] += 1

    def _t_group(self, cycle: int, t_wall: int) -> int:
        return t_wall if self.from_wall or cycle < 0 else self.t(cycle)

    def _emit_frames(self, cycle: int) -> None:
        t = self._t_group(cycle, self._t_first)
        text = (
            f'{{"cycle":{cycle},"t_wall_ns":{self._t_first},"frames":['
            + ",".join(self._frames)
            + "]}"
        )
        self.w.write_raw("/can/frames", t, text.encode(), self._t_first)
        if self._signals and cycle % SIGNALS_EVERY == 0:
            self._signals["cycle"] = cycle
            self.w.write_raw("/can/signals", t, _json(self._signals), self._t_first)
        self._frames, self._signals = [], {}

    def finish(self) -> None:
        """Write the last, still open, frame group."""
        if self._frames:
            self._emit_frames(self.dec.cycle)

    def emulator(self, rec: tuple) -> None:
        (
            _, k, t_wall, t_s, roll, pitch, droll, dpitch, com, feet, c, cmd_ok, hold,
            dmiss, timeouts, late, clamped, rejected_cmd, frames_rej, frames_lost,
        ) = rec[:20]  # fmt: skip
        timing = _timing_text(rec[20]) if len(rec) > 20 else ""
        t = self.t(k)
        feet = np.asarray(feet, dtype=float).reshape(-1, 3).tolist()
        if self._foot0 is None:
            self._foot0 = feet
        # as robot_emu/trace.py: largest horizontal displacement of a foot since cycle 0
        slip = math.sqrt(
            max(
                (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2
                for a, b in zip(feet, self._foot0, strict=True)
            )
        )
        com = np.asarray(com, dtype=float)
        v = _r6(t_s, roll, pitch, droll, dpitch, com[0], com[1], com[2], slip)
        truth = {
            "cycle": k,
            "t_s": v[0],
            "ramp_roll_rad": v[1],
            "ramp_pitch_rad": v[2],
            "ramp_roll_rate_radps": v[3],
            "ramp_pitch_rate_radps": v[4],
            "com_world_m": v[5:8],
            "foot_slip_m": v[8],
        }
        if _finite(v):
            # the 1 kHz part as an f-string (json.dumps of `truth` gives the same bytes)
            n = [repr(x) for x in v]
            text = (
                f'{{"cycle":{k},"t_s":{n[0]},"ramp_roll_rad":{n[1]},"ramp_pitch_rad":{n[2]},'
                f'"ramp_roll_rate_radps":{n[3]},"ramp_pitch_rate_radps":{n[4]},'
                f'"com_world_m":[{n[5]},{n[6]},{n[7]}],"foot_slip_m":{n[8]}'
            )
        else:
            text = _json(truth).decode()[:-1]
        text += timing
        fell = False
        poly = None
        if c is None:
            # between contact cycles: the margin of this cycle's CoM to the support polygon of
            # the last contact cycle (at most CONTACT_EVERY - 1 cycles old), so every message
            # has one (the apps' plots and legends read each message)
            if self._support is not None:
                m = _r6(self._support.margin(float(com[0]), float(com[1])))[0]
                if m - m == 0.0:
                    text += f',"stability_margin_m":{m!r}'
        else:
            corners, margin, poly, contact, fell, fell_reason, base_p, base_q, q = c
            self._support = SupportPolygon(poly)
            corners = np.asarray(corners, dtype=float).reshape(-1, 2)
            centre = corners.mean(axis=0) if len(corners) else np.full(2, np.nan)
            poly = np.round(np.asarray(poly, float).reshape(-1, 2), 5)
            extra = {
                "support_centre_xy_m": fa(centre),
                "stability_margin_m": fl(margin),
                "foot_contact": [bool(x) for x in contact],
                "fell": bool(fell),
                "fell_reason": fell_reason,
                "base_pos_m": fa(base_p),
                "base_quat_xyzw": fa(base_q),
                "q_rad": fa(q),
                "support_polygon_xy_m": [{"x": x, "y": y} for x, y in poly.tolist()],
            }
            text += "," + _json(extra).decode()[1:-1]
            truth.update(extra)
        # publish_time: when SYNC(k) went out, to the ns (the analysis differences it)
        self.w.write_raw("/truth", t, (text + "}").encode(), t_wall)
        self.counts["truth"] += 1
        if c is not None and self.scene is not None and k % self.scene_every == 0:
            cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
            n = np.array([sp, -sr * cp, cr * cp])  # A0[:, 2], A0 = Rx(roll) @ Ry(pitch)
            st = dict(truth, support_polygon_xy_m=poly, base_pos_m=base_p, base_quat_xyzw=base_q,
                      q_rad=q, com_world_m=com)  # fmt: skip
            st["com_proj_world_m"] = [com[0], com[1], -(n[0] * com[0] + n[1] * com[1]) / n[2]]
            tf, scene = self.scene.build(t, st)
            t_us = t_wall - t_wall % 1000
            self.w.write_raw("/tf", t, _json(tf), t_us)
            self.w.write_raw("/scene", t, _json(scene), t_us)
        cur = (dmiss, timeouts, late, clamped, rejected_cmd, frames_rej, frames_lost, hold)
        self._counters(k, t, t_s, t_wall, cmd_ok, cur, k % EMULATOR_EVERY == 0)
        self._last_t_s = t_s
        if fell and not self.fell_logged:
            self.fell_logged = True
            self.event(t, LOG_FATAL, "emulator", f"cycle {k}: robot fell ({c[5]})")

    def closing(self, rec: tuple) -> None:
        """The emulator's closing record ("T"): the counters after its last period and drain,
        and the last cycle's work and command latency (in no /truth message)."""
        _, k, t_wall, cmd_ok, hold, *counters, timing = rec
        cur = (*counters, hold)
        extra = _timing_text(timing)
        self._counters(k, self.t(k), self._last_t_s, t_wall, cmd_ok, cur, True, extra)

    def _counters(self, k, t, t_s, t_wall, cmd_ok, cur, due, extra="") -> None:
        """/emulator (sparse: on any change, when `due`, else the last value holds) and the
        events of the counters that grew."""
        dmiss, timeouts, late, clamped, rejected_cmd, frames_rej, frames_lost, hold = cur
        prev = self._emu_prev
        state = (cur, bool(cmd_ok))
        if state != self._emu_state or due:
            text = _json({
                "cycle": k,
                "t_s": fl(t_s),
                "t_wall_ns": t_wall,
                "command_ok": bool(cmd_ok),
                "servo_hold": bool(hold),
                "deadline_misses": dmiss,
                "commands_timed_out": timeouts,
                "commands_late": late,
                "commands_clamped": clamped,
                "commands_rejected": rejected_cmd,
                "frames_rejected": frames_rej,
                "frames_lost": frames_lost,
            })  # fmt: skip
            if extra:
                text = text[:-1] + extra.encode() + b"}"
            self.w.write_raw("/emulator", t, text, t_wall)
        self._emu_state = state
        if prev is not None:
            labels = (
                (LOG_WARNING, "deadline miss"),
                (LOG_WARNING, "command timed out"),
                (LOG_WARNING, "late command"),
                (LOG_INFO, "command clamped to joint limits"),
                (LOG_ERROR, "command rejected by the servos"),
                (LOG_WARNING, "frame rejected by the robot"),
                (LOG_WARNING, "frame lost (E2E counter gap) at the robot"),
            )
            for (lvl, what), a, b in zip(labels, prev, cur, strict=False):
                if b > a:
                    self.event(t, lvl, "emulator", f"cycle {k}: {what} (+{b - a}, total {b})")
            if hold and not prev[-1]:
                self.event(t, LOG_WARNING, "emulator", f"cycle {k}: servos hold (no command)")
        self._emu_prev = cur

    def controller(self, rec: tuple) -> None:
        (_, k, t_wall, cus, state, flags, roll, pitch, target, com, q_cmd, rej, lost, e) = rec
        t = self.t(k)
        t_wall -= t_wall % 1000
        tx, ty = target
        cx, cy = com
        v = _r6(roll, pitch, tx, ty, cx, cy, tx - cx, ty - cy)
        cus = round(float(cus), 1)
        if _finite(v) and cus - cus == 0.0:
            n = [repr(x) for x in v]
            # the wall time is the message's publish_time (not repeated in the JSON)
            text = (
                f'{{"cycle":{k},"compute_us":{cus!r},"state":{int(state)},'
                f'"flags":{int(flags)},"roll_est_rad":{n[0]},"pitch_est_rad":{n[1]},'
                f'"target_xy_m":[{n[2]},{n[3]}],"com_xy_m":[{n[4]},{n[5]}],'
                f'"error_xy_m":[{n[6]},{n[7]}],"frames_rejected":{int(rej)},'
                f'"frames_lost":{int(lost)}}}'
            )
        else:  # same layout, the fields without a finite value left out
            text = _json(
                {"cycle": k, "compute_us": cus, "state": int(state), "flags": int(flags),
                 "roll_est_rad": v[0], "pitch_est_rad": v[1], "target_xy_m": v[2:4],
                 "com_xy_m": v[4:6], "error_xy_m": v[6:8], "frames_rejected": int(rej),
                 "frames_lost": int(lost)}
            ).decode()  # fmt: skip
        self.w.write_raw("/controller", t, text.encode(), t_wall)
        self.counts["controller"] += 1
        if e is not None:
            r, p, dr, dp, sr, sp, bias, healthy, gated, stale, x, P = e
            v = _r6(r, p, dr, dp, sr, sp, *bias)
            msg = {
                "cycle": k,
                "roll_rad": v[0],
                "pitch_rad": v[1],
                "roll_rate_radps": v[2],
                "pitch_rate_radps": v[3],
                "roll_std_rad": v[4],
                "pitch_std_rad": v[5],
                "bias_radps": v[6:9],
                "healthy": bool(healthy),
                "accel_gated": bool(gated),
                "stale": bool(stale),
            }
            if k % P_EVERY == 0:  # the named fields above are the state's parts, every cycle
                msg["x"] = fa(x)
                P = np.asarray(P, dtype=float).ravel()
                n = math.isqrt(P.size)
                msg["P"] = fa(P, 10)  # row-major, no array of arrays
                msg["P_shape"] = [n, n]
            self.w.write_raw("/estimator", t, _json(msg), t_wall)
        pstate, pflags = self._ctrl_prev
        new = flags & ~pflags
        if state == 2 and pstate != 2:
            self.event(t, LOG_ERROR, "controller", f"cycle {k}: controller holds (flags {flags})")
        for bit, what in ((1, "sensors stale"), (2, "estimator unhealthy"), (32, "bad input")):
            if new & bit:
                self.event(t, LOG_WARNING, "controller", f"cycle {k}: {what}")
        if pstate is not None and (rej, lost) != getattr(self, "_ctrl_rx", (rej, lost)):
            a, b = self._ctrl_rx
            if rej > a:
                self.event(t, LOG_WARNING, "controller", f"cycle {k}: frame rejected (+{rej - a})")
            if lost > b:
                self.event(t, LOG_WARNING, "controller", f"cycle {k}: frame lost (+{lost - b})")
        self._ctrl_rx = (rej, lost)
        self._ctrl_prev = (state, flags)

    def handle(self, rec: tuple) -> None:
        kind = rec[0]
        if kind == "F":
            self.frame(rec)
        elif kind == "E":
            self.emulator(rec)
        elif kind == "C":
            self.controller(rec)
        elif kind == "T":
            self.closing(rec)
