"""JSON schemas of every channel (jsonschema encoding, JSON messages).

Foxglove well-known schemas (``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``,
``foxglove.Log``) keep Foxglove's names and field layout, so its 3D and Log panels read them
with no custom code; the schemas below list the fields this recorder writes. ``hil.*`` schemas
are this project's own, documented in docs/logging.md. Units are SI and named in each field.
"""

from __future__ import annotations

import json

NUM = {"type": ["number", "null"]}  # null: not finite (NaN), or not defined
FNUM = {"type": "number"}  # Foxglove schemas: numbers only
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


TIME = _obj(
    {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
    title="time",
)
VEC3 = _obj({"x": FNUM, "y": FNUM, "z": FNUM}, title="foxglove.Vector3")
QUAT = _obj({"x": FNUM, "y": FNUM, "z": FNUM, "w": FNUM}, title="foxglove.Quaternion")
POSE = _obj({"position": VEC3, "orientation": QUAT}, title="foxglove.Pose")
COLOR = _obj({"r": FNUM, "g": FNUM, "b": FNUM, "a": FNUM}, title="foxglove.Color")
POINT3 = _obj({"x": FNUM, "y": FNUM, "z": FNUM}, title="foxglove.Point3")

FRAME_TRANSFORMS = _obj(
    {
        "transforms": _arr(
            _obj(
                {
                    "timestamp": TIME,
                    "parent_frame_id": STR,
                    "child_frame_id": STR,
                    "translation": VEC3,
                    "rotation": QUAT,
                },
                title="foxglove.FrameTransform",
            )
        )
    },
    title="foxglove.FrameTransforms",
    desc="world -> ramp, world -> WAIST, then parent body -> body for every robot body (m)",
)

_PRIM = {
    "cubes": _obj({"pose": POSE, "size": VEC3, "color": COLOR}, title="foxglove.CubePrimitive"),
    "spheres": _obj({"pose": POSE, "size": VEC3, "color": COLOR}, title="foxglove.SpherePrimitive"),
    "lines": _obj(
        {
            "type": _d({"type": "integer", "enum": [0, 1, 2]}, "0 strip, 1 loop, 2 list"),
            "pose": POSE,
            "thickness": FNUM,
            "scale_invariant": BOOL,
            "points": _arr(POINT3),
            "color": COLOR,
            "colors": _arr(COLOR),
            "indices": _arr(INT),
        },
        title="foxglove.LinePrimitive",
    ),
}

SCENE_UPDATE = _obj(
    {
        "deletions": _arr(
            _obj({"timestamp": TIME, "type": INT, "id": STR}, title="foxglove.SceneEntityDeletion")
        ),
        "entities": _arr(
            _obj(
                {
                    "timestamp": TIME,
                    "frame_id": STR,
                    "id": STR,
                    "lifetime": TIME,
                    "frame_locked": BOOL,
                    "metadata": _arr(_obj({"key": STR, "value": STR})),
                    **{k: _arr(v) for k, v in _PRIM.items()},
                },
                required=("timestamp", "frame_id", "id"),
                title="foxglove.SceneEntity",
            )
        ),
    },
    title="foxglove.SceneUpdate",
    desc="Ramp, robot links, CoM, its projection, the SESC chain and the support polygon",
)

LOG = _obj(
    {
        "timestamp": TIME,
        "level": _d(
            {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
            "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal",
        ),
        "message": STR,
        "name": _d(STR, "node: emulator, controller, recorder, bus"),
        "file": STR,
        "line": {"type": "integer", "minimum": 0},
    },
    required=("timestamp", "level", "message", "name"),
    title="foxglove.Log",
    desc="Events: faults, falls, deadline misses, timeouts, rejected and lost frames",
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
        "stability_margin_m": _d(NUM, "signed distance to the support polygon edge (<0 out)"),
        "support_polygon_xy_m": _arr(
            _arr(NUM, 2), None, "CCW hull of the soles, world XY (scene cycles, contact changes)"
        ),
        "base_pos_m": _arr(NUM, 3, "WAIST frame position, world"),
        "base_quat_xyzw": _arr(NUM, 4, "WAIST frame orientation, world"),
        "foot_contact": _arr(BOOL, 2, "right, left foot touches the ramp"),
        "foot_slip_m": _d(NUM, "largest horizontal foot displacement since cycle 0, ramp frame"),
        "q_rad": _arr(NUM, None, "true bus joint positions, Fujitsu order (scene cycles only)"),
        "fell": BOOL,
        "fell_reason": STR,
    },
    required=(
        "cycle",
        "t_s",
        "ramp_roll_rad",
        "ramp_pitch_rad",
        "ramp_roll_rate_radps",
        "ramp_pitch_rate_radps",
        "com_world_m",
        "foot_slip_m",
    ),
    title="hil.GroundTruth",
    desc="Simulator ground truth of one cycle (never on the robot's bus). Contact-derived "
    "fields, base pose and q_rad are present every 10th cycle (the emulator's trace rate)",
)

EMULATOR = _obj(
    {
        "cycle": INT,
        "t_s": NUM,
        "t_wall_ns": INT,
        "command_ok": _d(BOOL, "the command of this cycle arrived in time"),
        "servo_hold": BOOL,
        "deadline_misses": _d(INT, "running total"),
        "commands_timed_out": _d(INT, "running total"),
        "commands_late": _d(INT, "running total"),
        "commands_clamped": _d(INT, "running total"),
        "commands_rejected": _d(INT, "running total"),
        "frames_rejected": _d(INT, "running total at the robot's receiver"),
        "frames_lost": _d(INT, "running total at the robot's receiver (E2E counter gaps)"),
    },
    title="hil.EmulatorCycle",
    desc="The robot node's counters: written when any value changes, else every 100 cycles",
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
        "P": _arr(_arr(NUM), None, "Kalman covariance N x N (every 10th cycle)"),
    },
    required=("cycle", "roll_rad", "pitch_rad", "roll_std_rad", "pitch_std_rad", "healthy"),
    title="hil.SlopeEstimate",
    desc="Slope Kalman filter output, state and covariance",
)


def _optional(schema: dict) -> dict:
    """Foxglove's schemas require no field (readers default what is absent): drop 'required'."""
    out = {k: v for k, v in schema.items() if k != "required"}
    if "properties" in out:
        out["properties"] = {k: _optional(v) for k, v in out["properties"].items()}
    if isinstance(out.get("items"), dict):
        out["items"] = _optional(out["items"])
    return out


FRAME_TRANSFORMS = _optional(FRAME_TRANSFORMS)
SCENE_UPDATE = _optional(SCENE_UPDATE)
LOG = _optional(LOG)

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
}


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


def encode(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
