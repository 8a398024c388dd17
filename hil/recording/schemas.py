"""JSON schemas of every channel (jsonschema encoding, JSON messages).

Foxglove well-known messages (``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``,
``foxglove.Log``) use the official schemas unchanged (foxglove_schemas.json) and carry every
field they require, so the 3D and Log panels of Foxglove and Lichtblick read them. ``hil.*``
schemas are this project's own, documented in docs/logging.md, in the subset of JSON Schema
those apps parse (their ``parseJsonSchema``): exactly one ``type`` per field (a value that is
not finite is an absent field, never a null) and no array of arrays (a matrix is flat with its
shape beside it; a polygon is an array of ``{x, y}`` objects). Units are SI, named in fields.
"""

from __future__ import annotations

import json
from pathlib import Path

NUM = {"type": "number"}  # a value that is not finite is left out (the field is absent)
INT = {"type": "integer"}
BOOL = {"type": "boolean"}
STR = {"type": "string"}


def _arr(item: dict, n: int | None = None, desc: str = "") -> dict:
    out: dict = {"type": "array", "items": item}
    if n is not None:
        out["minItems"] = out["maxItems"] = n
    if desc:
        out["description"] = desc
    return out


def _obj(props: dict, required: tuple[str, ...] | None = None, title: str = "", desc: str = ""):
    out: dict = {"type": "object", "properties": props}
    out["required"] = list(props) if required is None else list(required)
    if title:
        out["title"] = title
    if desc:
        out["description"] = desc
    return out


def _d(schema: dict, desc: str) -> dict:
    return {**schema, "description": desc}


def _foxglove() -> dict[str, dict]:
    """The official JSON schemas of the Foxglove messages we write (hil/recording/
    foxglove_schemas.json: @foxglove/schemas 2.1.0, copied unchanged)."""
    text = (Path(__file__).with_name("foxglove_schemas.json")).read_text()
    return json.loads(text)["schemas"]


_FOX = _foxglove()
FRAME_TRANSFORMS = _FOX["foxglove.FrameTransforms"]
SCENE_UPDATE = _FOX["foxglove.SceneUpdate"]
LOG = _FOX["foxglove.Log"]
#: Primitive arrays every foxglove.SceneEntity carries (all required by the official schema).
SCENE_PRIMITIVES = tuple(
    k
    for k, v in SCENE_UPDATE["properties"]["entities"]["items"]["properties"].items()
    if v.get("type") == "array" and k != "metadata"
)

CAN_FRAME = _obj(
    {
        "t_us": _d(INT, "wall time the tap saw the frame, us after the group's t_wall_ns"),
        "id": _d(INT, "arbitration ID (11-bit)"),
        "dir": _d({"type": "string", "enum": ["tx", "rx"]}, "seen from the tapped node"),
        "dlc": _d(INT, "payload length in bytes"),
        "fd": BOOL,
        "brs": BOOL,
        "data": _d(STR, "payload, hex"),
    },
    title="hil.CanFrame",
    desc="One raw CAN frame",
)

CAN_FRAMES = _obj(
    {
        "cycle": _d(INT, "bus cycle: the SYNC that opened this group (-1 before any SYNC)"),
        "t_wall_ns": _d(INT, "wall time of the group's first frame (ns since the epoch, us res.)"),
        "frames": _arr(CAN_FRAME, None, "every frame of the cycle, both directions, in order"),
    },
    title="hil.CanFrames",
    desc="The raw frames of one bus cycle",
)

GROUND_TRUTH = _obj(
    {
        "cycle": INT,
        "t_s": _d(NUM, "simulated time (s)"),
        "ramp_roll_rad": NUM,
        "ramp_pitch_rad": NUM,
        "ramp_roll_rate_radps": NUM,
        "ramp_pitch_rate_radps": NUM,
        "com_world_m": _arr(NUM, 3, "whole-body CoM, world frame"),
        "com_proj_world_m": _arr(
            NUM, 3, "vertical projection of the CoM on the ramp plane (scene cycles only)"
        ),
        "support_centre_xy_m": _arr(NUM, 2, "mean of the sole corners in contact, world XY"),
        "stability_margin_m": _d(
            NUM,
            "signed distance of the CoM's vertical projection to the support polygon edge "
            "(<0 out), every cycle: the robot's own on contact cycles, between them the "
            "recorder's, of this cycle's CoM to the last contact cycle's polygon",
        ),
        "support_polygon_xy_m": _arr(
            _obj({"x": NUM, "y": NUM}, title="hil.PointXY"),
            None,
            "CCW hull of the soles, world XY (m), one {x, y} per vertex (contact cycles)",
        ),
        "base_pos_m": _arr(NUM, 3, "WAIST frame position, world"),
        "base_quat_xyzw": _arr(NUM, 4, "WAIST frame orientation, world"),
        "foot_contact": _arr(BOOL, 2, "right, left foot touches the ramp"),
        "foot_slip_m": _d(NUM, "largest horizontal foot displacement since cycle 0, ramp frame"),
        # the robot node's timing of the previous cycle (known at this cycle's tick)
        "emulator_busy_us": _d(
            NUM, "robot work of cycle - 1: SYNC(cycle - 1) to the sensors of this cycle ready, us"
        ),
        "command_latency_us": _d(
            NUM,
            "SYNC(cycle - 1) to the arrival of the command answering it, us (absent: none came)",
        ),
        "q_rad": _arr(NUM, None, "true bus joint positions, Fujitsu order (scene cycles only)"),
        "fell": BOOL,
        "fell_reason": STR,
    },
    required=("cycle",),
    title="hil.GroundTruth",
    desc="Simulator ground truth of one cycle (never on the robot's bus), with the robot "
    "node's timing of the previous cycle (one record late: cycle - 1's work and command "
    "latency are known at this cycle's tick). Contact-derived fields, base pose and q_rad are "
    "present every 10th cycle (the emulator's trace rate); stability_margin_m every cycle. "
    "publish_time: when SYNC(cycle) went out, ns (monotonic clock shifted to the epoch once: "
    "differences are SYNC periods)",
)

EMU_FIELDS = ("cycle", "t_s", "t_wall_ns", "command_ok", "servo_hold", "deadline_misses",
              "commands_timed_out", "commands_late", "commands_clamped", "commands_rejected",
              "frames_rejected", "frames_lost")  # fmt: skip
EMULATOR = _obj(
    {
        "cycle": INT,
        "t_s": NUM,
        "t_wall_ns": _d(
            INT, "when SYNC(cycle) went out, ns (monotonic clock shifted to the epoch once)"
        ),
        "command_ok": _d(BOOL, "the command of this cycle arrived in time"),
        "servo_hold": BOOL,
        "deadline_misses": _d(INT, "running total"),
        "commands_timed_out": _d(INT, "running total"),
        "commands_late": _d(INT, "running total"),
        "commands_clamped": _d(INT, "running total"),
        "commands_rejected": _d(INT, "running total"),
        "frames_rejected": _d(INT, "running total at the robot's receiver"),
        "frames_lost": _d(INT, "running total at the robot's receiver (E2E counter gaps)"),
        "emulator_busy_us": _d(
            NUM, "closing message only: the robot work of the last cycle, us (/truth has the rest)"
        ),
        "command_latency_us": _d(
            NUM, "closing message only: SYNC(last cycle) to its answer's arrival, us"
        ),
    },
    required=tuple(k for k in EMU_FIELDS if k != "t_s"),
    title="hil.EmulatorCycle",
    desc="The robot node's counters: written when any value changes, else every 100 cycles, "
    "and once at the end (the closing message: the totals after the last period and the drain "
    "of late frames)",
)

CONTROLLER = _obj(
    {
        "cycle": INT,
        "compute_us": _d(NUM, "decode + estimator + SESC + law + encode + send (us)"),
        "state": _d(INT, "0 init, 1 run, 2 hold"),
        "flags": _d(INT, "heartbeat flag bits, docs/protocol.md"),
        "roll_est_rad": NUM,
        "pitch_est_rad": NUM,
        "target_xy_m": _arr(NUM, 2, "CoM projection target, root (right sole) frame"),
        "com_xy_m": _arr(NUM, 2, "projected CoM, root (right sole) frame"),
        "error_xy_m": _arr(NUM, 2, "target - com"),
        "frames_rejected": _d(INT, "running total at the controller's receiver"),
        "frames_lost": _d(INT, "running total at the controller's receiver"),
    },
    required=("cycle", "state", "flags", "frames_rejected", "frames_lost"),
    title="hil.ControllerCycle",
    desc="Controller internals of one cycle (its wall time is the message's publish_time)",
)

ESTIMATOR = _obj(
    {
        "cycle": INT,
        "roll_rad": NUM,
        "pitch_rad": NUM,
        "roll_rate_radps": NUM,
        "pitch_rate_radps": NUM,
        "roll_std_rad": NUM,
        "pitch_std_rad": NUM,
        "bias_radps": _arr(NUM, 3, "gyro bias, IMU frame"),
        "healthy": BOOL,
        "accel_gated": BOOL,
        "stale": BOOL,
        "x": _arr(NUM, None, "Kalman state vector (estimator/slope_kf.py), every 10th cycle"),
        "P": _arr(NUM, None, "Kalman covariance, row-major, P_shape[0] x P_shape[1] (every 10th)"),
        "P_shape": _arr(INT, 2, "rows, columns of P"),
    },
    required=("cycle", "healthy"),
    title="hil.SlopeEstimate",
    desc="Slope Kalman filter output, state and covariance",
)


SCHEMAS: dict[str, dict] = {
    "foxglove.FrameTransforms": FRAME_TRANSFORMS,
    "foxglove.SceneUpdate": SCENE_UPDATE,
    "foxglove.Log": LOG,
    "hil.CanFrames": CAN_FRAMES,
    "hil.GroundTruth": GROUND_TRUTH,
    "hil.EmulatorCycle": EMULATOR,
    "hil.ControllerCycle": CONTROLLER,
    "hil.SlopeEstimate": ESTIMATOR,
}

#: topic -> schema name of the fixed channels (/can/signals gets its schema from the DBC).
TOPICS: dict[str, str] = {
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/events": "foxglove.Log",
    "/can/frames": "hil.CanFrames",
    "/truth": "hil.GroundTruth",
    "/emulator": "hil.EmulatorCycle",
    "/controller": "hil.ControllerCycle",
    "/estimator": "hil.SlopeEstimate",
    "/robot": "foxglove.SceneUpdate",
}
#: The robot's shape (the URDF's geometry), written once per log (hil/recording/robot_shape.py).
ROBOT_TOPIC = "/robot"
#: Topics written once per run: repeated at the start of each rolled-over file and sent again
#: to each live viewer that subscribes (hil/recording/writer.py, live.py).
LATCHED = (ROBOT_TOPIC,)


def signals_schema(db, profile: str) -> tuple[str, dict]:
    """(name, schema) of /can/signals from a cantools DBC: one object per DBC message, keyed by
    message name, holding its decoded signals in physical units (present when that message
    was on the bus in the cycle)."""
    props: dict = {"cycle": _d(INT, "bus cycle (the SYNC that opened the group)")}
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        sig = {}
        for s in sorted(m.signals, key=lambda s: s.start):
            if s.name in ("CRC", "CNT"):  # E2E protection: in the raw frames only
                continue
            unit = f" [{s.unit}]" if s.unit else ""
            sig[s.name] = _d(NUM, f"{s.comment or s.name}{unit}, resolution {s.scale}")
        props[m.name] = _obj(sig, title=m.name, desc=f"0x{m.frame_id:X} from {m.senders}")
    name = f"hil.CanSignals.{profile}"
    return name, _obj(
        props, required=("cycle",), title=name, desc="Decoded signals of one bus cycle (DBC)"
    )


#: Version of the log layout, in the `format` metadata record. 1: the first recorder (nulls,
#: arrays of arrays, no message indexes); 2: the layout the Foxglove/Lichtblick apps read.
FORMAT_VERSION = 2
#: The `format` metadata record. `truth_publish_time: sync`: /truth's publish_time (and
#: /emulator's t_wall_ns) is when SYNC(cycle) went out, in ns, on one clock (the monotonic one
#: shifted to the epoch once), so its differences are the SYNC periods. Logs without it
#: (earlier recorders) have there the wall time the robot's cycle hook ran, to the us.
FORMAT_METADATA = {"version": str(FORMAT_VERSION), "truth_publish_time": "sync"}


def encode(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
