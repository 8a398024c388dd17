"""Run configuration shared by the sessions (run, soak, identify, compare): the dataclass, the
node configurations it implies, and every check made before any process starts."""

from __future__ import annotations

from dataclasses import dataclass, field

import canlink
from hil.errors import UserError


@dataclass
class RunConfig:
    """One end-to-end run. Durations in s."""

    duration_s: float = 30.0
    #: "default": the profile's default ramp (robot_emu.ramp.DEFAULT_RAMP_SPECS)
    ramp: str = "default"
    seed: int = 0
    bus: str = canlink.DEFAULT_BUS_SPEC
    profile: str = "fd"
    realtime: bool = False
    gui: bool = False
    controller: str = "sesc-kf"
    law: dict = field(default_factory=dict)
    world: dict = field(default_factory=dict)
    #: Lockstep: the robot steps on without a command after this long (wall s). Every lost
    #: command costs this much wall time; soaks use 0.01 (a 1 ms cycle computes in < 2 ms).
    lockstep_timeout_s: float = 1.0
    #: SecOC key (hex) given to both nodes (fd only; docs/security.md); None: off.
    secoc_key: str | None = None
    #: Wire timing (canlink.wiretime.LockstepWireBus keyword arguments, e.g. data_bitrate,
    #: peer_latency_s; {} = the DBC's bitrates); None: off. Lockstep only.
    wire_timing: dict | None = None
    #: Strict lockstep (EmulatorConfig.command_delay_cycles = 0): the robot applies the answer
    #: to SYNC(k) before stepping, no actuation delay, the nodes take turns. Lockstep only.
    #: Default (False): the synchronous-bus timing of real time, commands act at the next tick.
    strict_lockstep: bool = False
    #: Kept for old configurations: the pipelined timing is now the default (no effect).
    pipeline: bool = False
    #: An identified SESC file (`hil identify`) for the controller in place of the URDF's.
    sesc: str | None = None
    #: Lockstep: drop as late, and count as a deadline miss, a command that reaches the bus
    #: more than this long after its SYNC (us), as real time would; None: off.
    deadline_us: float | None = None


def pitch_warning(ramp: str, profile: str, duration_s: float, seed: int = 0) -> str | None:
    """The one-line warning for a ramp that pitches on a profile whose joints cannot balance
    pitch (classic: the 6 frontal-plane roll joints), or None. ``ramp`` may be "default"."""
    from robot_emu.ramp import PITCH_TOLERANCE_DEG, max_pitch_deg, parse_ramp, resolve_ramp_spec

    if profile != "classic":
        return None
    spec = resolve_ramp_spec(ramp, profile)
    peak = max_pitch_deg(parse_ramp(spec, seed=seed), duration_s)
    if peak <= PITCH_TOLERANCE_DEG:
        return None
    return (
        f"ramp {spec!r} pitches up to {peak:.3g} deg: the classic profile's 6 roll joints do "
        "not control pitch, so the robot may fall (a roll-only ramp: --ramp default)"
    )


def node_configs(cfg, *, realtime: bool = False, gui: bool = False) -> tuple[dict, dict]:
    """(EmulatorConfig kwargs, ControllerConfig kwargs) of a run or soak configuration ``cfg``
    (anything with bus, profile, duration_s, ramp, seed, controller, lockstep_timeout_s, law,
    world and secoc_key). The ramp "default" becomes the profile's default ramp."""
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD
    from robot_emu.ramp import resolve_ramp_spec

    emu_cfg = {
        "bus": cfg.bus,
        "profile": cfg.profile,
        "mode": "realtime" if realtime else "lockstep",
        "duration_s": cfg.duration_s,
        "ramp": resolve_ramp_spec(cfg.ramp, cfg.profile),
        "seed": cfg.seed,
        "gui": gui,
        "lockstep_timeout_s": cfg.lockstep_timeout_s,
        "world_overrides": world_overrides(cfg.world),
        "command_delay_cycles": 0 if getattr(cfg, "strict_lockstep", False) else 1,
    }
    if getattr(cfg, "deadline_us", None) is not None:
        emu_cfg["deadline_s"] = cfg.deadline_us * 1e-6
    ctrl_cfg = {
        "urdf_path": HOAP3_URDF,
        "bus": cfg.bus,
        "profile": cfg.profile,
        "variant": cfg.controller,
        "realtime": realtime,
        "fixed_posture_rad": dict(DEFAULT_POSTURE_RAD),
        "law": dict(cfg.law) if cfg.law else None,
    }
    if getattr(cfg, "sesc", None) is not None:
        ctrl_cfg["sesc_path"] = cfg.sesc
    if cfg.secoc_key is not None:  # SecOC
        emu_cfg["secoc_key"] = ctrl_cfg["secoc_key"] = cfg.secoc_key
    return emu_cfg, ctrl_cfg


#: `[world]` keys that set the robot's model error (robot_emu.world.WorldConfig); the other
#: `[world]` keys are physics settings (SolverConfig).
MODEL_ERROR_KEYS = ("mass_error", "com_error_m")


def world_overrides(world: dict) -> dict:
    """EmulatorConfig.world_overrides of a `[world]` table: model-error keys go to WorldConfig,
    the rest to its SolverConfig."""
    out: dict = {k: world[k] for k in MODEL_ERROR_KEYS if k in world}
    solver = {k: v for k, v in world.items() if k not in MODEL_ERROR_KEYS}
    if solver:
        out["solver"] = solver
    return out


_WIRE_KEYS = ("nominal_bitrate", "data_bitrate", "peer_latency_s", "deadline_s")


def check_wire_timing(wire: dict, realtime: bool = False) -> None:
    """One-line UserError for a wire-timing setting the LockstepWireBus would refuse."""
    if realtime:
        raise UserError("--wire-timing: lockstep only (in real time the wire is the real bus)")
    bad = set(wire) - set(_WIRE_KEYS)
    if bad:
        raise UserError(f"wire timing: unknown keys {sorted(bad)}; accepted {list(_WIRE_KEYS)}")
    for key, lo, hi in (
        ("nominal_bitrate", 1e3, 1e8),
        ("data_bitrate", 1e3, 1e8),
        ("peer_latency_s", 0.0, 0.999),
        ("deadline_s", 1e-6, 1.0),
    ):
        v = wire.get(key)
        if v is not None and not (isinstance(v, int | float) and lo <= v <= hi):
            raise UserError(f"wire timing {key} {v!r}: accepted {lo:g}..{hi:g}")


def check_deadline(deadline_us: float | None, realtime: bool) -> None:
    """One-line UserError for a --deadline-us the robot would refuse."""
    if deadline_us is None:
        return
    if realtime:
        raise UserError("--deadline-us: lockstep only (in real time the deadline is the tick)")
    if not (isinstance(deadline_us, int | float) and 10 <= deadline_us <= 1e6):
        raise UserError(f"--deadline-us {deadline_us!r}: accepted 10..1e6 us")


def check_sesc_file(path: str) -> None:
    """One-line UserError unless ``path`` is an identified SESC the controller can use."""
    import sesc
    from robot_emu import HOAP3_URDF

    try:
        model = sesc.load_identified(path, HOAP3_URDF)
    except ValueError as exc:
        raise UserError(f"--sesc: {exc}") from None
    if model.root != "R_FOOT":
        raise UserError(f"--sesc {path!r}: rooted at {model.root!r}; the controller needs R_FOOT")
    held = [j for j in canlink.load_contract(profile="fd").bus_joints if j not in model.joint_names]
    if held:
        raise UserError(
            f"--sesc {path!r}: identified with {len(held)} bus joints held ({held[0]}, ...); "
            "the controller moves them (identify with --joints all)"
        )


def validate(cfg: RunConfig) -> None:
    """Check everything the children would choke on, before any process starts."""
    import dataclasses

    from controller.core import VARIANTS
    from controller.law import LawConfig
    from robot_emu.ramp import parse_ramp
    from robot_emu.world import SolverConfig, WorldConfig

    if cfg.controller not in VARIANTS:
        raise UserError(f"--controller {cfg.controller!r}: accepted are {', '.join(VARIANTS)}")
    if cfg.profile not in canlink.PROFILES:
        raise UserError(f"--profile {cfg.profile!r}: accepted are {', '.join(canlink.PROFILES)}")
    if not (isinstance(cfg.duration_s, int | float) and 0 < cfg.duration_s < 1e7):
        raise UserError(f"duration {cfg.duration_s!r}: accepted is a positive number of seconds")
    if not (isinstance(cfg.lockstep_timeout_s, int | float) and 0 < cfg.lockstep_timeout_s <= 10):
        raise UserError(
            f"lockstep timeout {cfg.lockstep_timeout_s!r}: accepted is 0 < seconds <= 10"
        )
    if cfg.ramp != "default":
        parse_ramp(cfg.ramp, seed=cfg.seed)  # the profiles' default ramps are parsed at import
    if cfg.wire_timing is not None:
        check_wire_timing(cfg.wire_timing, realtime=bool(getattr(cfg, "realtime", False)))
    if getattr(cfg, "strict_lockstep", False) and getattr(cfg, "realtime", False):
        raise UserError(
            "--strict-lockstep: lockstep only (real time applies each command at the tick after "
            "its SYNC)"
        )
    if getattr(cfg, "strict_lockstep", False) and getattr(cfg, "pipeline", False):
        raise UserError("--strict-lockstep and --pipeline: give one of them")
    if cfg.sesc is not None:
        check_sesc_file(cfg.sesc)
    check_deadline(getattr(cfg, "deadline_us", None), bool(getattr(cfg, "realtime", False)))
    if cfg.secoc_key is not None:  # SecOC
        from canlink.secoc import SecOCError, parse_key

        try:
            parse_key(cfg.secoc_key)
        except SecOCError as exc:
            raise UserError(str(exc)) from None
        if cfg.profile != "fd":
            raise UserError(f"secoc key: profile {cfg.profile}; accepted profile is fd")
    for table, cls in (("law", LawConfig), ("world", SolverConfig)):
        given = dict(getattr(cfg, table))
        known = {f.name for f in dataclasses.fields(cls)}
        if table == "world":
            model_error = {k: given.pop(k) for k in MODEL_ERROR_KEYS if k in given}
            known |= set(MODEL_ERROR_KEYS)
            try:
                WorldConfig(**model_error)
            except (TypeError, ValueError) as exc:
                raise UserError(f"--config [world]: {exc}") from None
        bad = sorted(set(given) - known)
        if bad:
            raise UserError(f"--config [{table}]: unknown keys {bad}; accepted are {sorted(known)}")
        try:
            cls(**given)
        except (TypeError, ValueError) as exc:
            raise UserError(f"--config [{table}]: {exc}") from None
