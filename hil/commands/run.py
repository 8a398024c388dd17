"""`hil run`: the main job, emulator + controller over CAN on a moving ramp."""

from __future__ import annotations

import argparse
import json
import sys

from hil.commands._common import (
    CONTROLLERS,
    add_log_args,
    add_secoc_arg,
    add_wire_args,
    live_from_args,
    load_config_tables,
    log_path_from_args,
    notify,
    secoc_key_from_args,
    warn_pitch,
    wire_from_args,
)
from hil.errors import UserError
from hil.units import duration_arg, seed_arg

EXAMPLES = """examples:
  hil run                                   # default moving ramp, 30 s, sesc-kf, lockstep
  hil run --duration 60 --ramp sine:amp=10,period=12 --seed 3
  hil run --controller sesc-flat --ramp constant:pitch=12 --json
  hil run --bus virtual:demo                # NOT across processes: use udp_multicast or socketcan
  hil run --bus udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@43200 --realtime
  hil run --duration 60 --log logs/sine.mcap   # then: hil analyze logs/sine.mcap
  hil run --no-log --json                   # no MCAP log (default: one in logs/)
  hil run --wire-timing --wire-data-bitrate 2e6   # an overloaded FD bus: late commands
  hil run --strict-lockstep --duration 60   # zero-delay lockstep (no actuation delay)
  hil run --profile classic                 # classic CAN, 6 roll joints, roll-only ramp +-15 deg
  hil run --live 8765 --realtime --duration 120   # watch it live in Foxglove/Lichtblick
  hil run --config err.toml --sesc ident.json --controller sesc-oracle   # identified SESC

exit status: 0 if the robot stayed up, 1 if it fell, 2 on bad input.
"""


def register(sub) -> None:
    import canlink

    p = sub.add_parser(
        "run",
        help="run the emulated robot and the controller on a moving ramp (the main job)",
        description="Start the emulated HOAP-3 and the SESC controller as separate processes on "
        "one CAN bus, run a ramp scenario, and print a summary.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--duration",
        type=duration_arg,
        default=30.0,
        metavar="S",
        help="simulated time: seconds or with a unit (90, 2m) (default 30)",
    )
    p.add_argument(
        "--ramp",
        default="default",
        metavar="PROFILE",
        help="ramp profile spec, e.g. sine:amp=15,period=10 (default: the profile's: fd roll "
        "and pitch together up to +-15 deg, classic roll only +-15 deg)",
    )
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N", help="seed (default 0)")
    p.add_argument(
        "--bus",
        default=canlink.DEFAULT_BUS_SPEC,
        metavar="SPEC",
        help="bus spec: socketcan:vcan0, udp_multicast:GROUP[@PORT], config "
        f"(default {canlink.DEFAULT_BUS_SPEC})",
    )
    p.add_argument(
        "--profile",
        default="fd",
        choices=("fd", "classic"),
        help="wire profile: CAN FD with 21 joints, or classic CAN with 6 (default fd)",
    )
    p.add_argument("--realtime", action="store_true", help="wall-clock 1 kHz instead of lockstep")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI")
    p.add_argument(
        "--controller",
        default="sesc-kf",
        choices=CONTROLLERS,
        help="sesc-kf (default), sesc-oracle (true slope), sesc-flat (A0 = I), none",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file with [run], [law] and [world] tables; flags given override it",
    )
    p.add_argument(
        "--sesc",
        metavar="FILE",
        help="identified SESC (JSON from `hil identify`) for the controller in place of the URDF's",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    add_secoc_arg(p)  # SecOC
    add_wire_args(p)
    add_log_args(p)  # recording (hil/recording)
    p.set_defaults(func=run)


def config_from_args(args) -> object:
    from hil.session import RunConfig

    base = {}
    law: dict = {}
    world: dict = {}
    if args.config:
        tables = load_config_tables(args.config, ("run", "law", "world"))
        base, law, world = tables["run"], tables["law"], tables["world"]
        fields = set(RunConfig.__dataclass_fields__) - {"law", "world"}
        bad = set(base) - fields
        if bad:
            raise UserError(
                f"--config [run]: unknown keys {sorted(bad)}; accepted are {sorted(fields)}"
            )
    defaults = {
        "duration": 30.0,
        "ramp": "default",
        "seed": 0,
        "profile": "fd",
        "controller": "sesc-kf",
    }
    import canlink

    defaults["bus"] = canlink.DEFAULT_BUS_SPEC
    for key, default in defaults.items():
        value = getattr(args, key)
        cfg_key = "duration_s" if key == "duration" else key
        if value != default or cfg_key not in base:
            base[cfg_key] = value
    base["realtime"] = args.realtime or bool(base.get("realtime", False))
    base["gui"] = args.gui or bool(base.get("gui", False))
    if getattr(args, "secoc_key", None):  # SecOC (hil/commands/soak.py)
        base["secoc_key"] = secoc_key_from_args(args)
    wire = wire_from_args(args)
    if wire is not None:
        base["wire_timing"] = wire
    base["pipeline"] = bool(getattr(args, "pipeline", False) or base.get("pipeline", False))
    if getattr(args, "deadline_us", None) is not None:
        base["deadline_us"] = args.deadline_us
    base["strict_lockstep"] = bool(
        getattr(args, "strict_lockstep", False) or base.get("strict_lockstep", False)
    )
    if getattr(args, "sesc", None):
        base["sesc"] = args.sesc
    return RunConfig(**base, law=law, world=world)


def _r(v) -> str:
    return "-" if v is None else f"{v:.0f}" if isinstance(v, float) else str(v)


def print_table(out: dict, file=sys.stdout) -> None:
    rows = [
        ("controller", out["controller"]),
        ("SESC", out.get("sesc") or "URDF"),
        ("ramp", out.get("ramp_spec") or out["ramp"]),
        ("fell", out["fell"]),
        ("sim time [s]", out["sim_time_s"]),
        ("wall time [s]", out["wall_time_s"]),
        ("real-time factor", out["realtime_factor"]),
        ("CoM error RMS / max [mm]", f"{out['com_error_rms_mm']} / {out['com_error_max_mm']}"),
        ("stability margin min [mm]", out["stability_margin_min_mm"]),
        (
            "slope error RMS / max [deg]",
            f"{out['slope_error_rms_deg']} / {out['slope_error_max_deg']}",
        ),
        (
            "cycle time p50 / p99 [us]",
            f"{_r(out['cycle_time_p50_us'])} / {_r(out['cycle_time_p99_us'])}",
        ),
        (
            "robot work p50 / p99 [us]",
            f"{_r(out.get('emulator_busy_p50_us'))} / {_r(out.get('emulator_busy_p99_us'))}",
        ),
        (
            "command latency p50 / p99 [us]",
            f"{_r(out.get('command_latency_p50_us'))} / {_r(out.get('command_latency_p99_us'))}",
        ),
        (
            "SYNC period p50 / p99 / max [us]",
            f"{_r(out.get('sync_period_p50_us'))} / {_r(out.get('sync_period_p99_us'))} / "
            f"{_r(out.get('sync_period_max_us'))}",
        ),
        (
            "deadline misses / late commands",
            f"{out['deadline_misses']} / {out.get('commands_late', 0)}",
        ),
        ("frames lost / rejected", f"{out['frames_lost']} / {out['frames_rejected']}"),
        ("bus load [%]", out["bus_load_pct"]),
        ("foot slip max [mm]", out["foot_slip_max_mm"]),
        ("log", out["log"]),
    ]
    if out.get("live"):
        lv = out["live"]
        live = f"{lv['url']}: {lv['viewers']} viewers, {lv['messages_served']} messages, "
        rows.append(("live view", live + f"{lv['outbox_overflows']} outbox overflows"))
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        if isinstance(v, float):
            v = f"{v:.3f}"
        print(f"{k:<{width}}  {v}", file=file)


def run(args) -> int:
    from hil import runner

    cfg = config_from_args(args)
    warn_pitch("run", cfg)
    log = log_path_from_args(args, "run")
    out = runner.run(
        cfg,
        show_progress=not args.json,
        log_path=log,
        log_rollover_min=args.log_rollover or None,
        live=live_from_args(args),
        notify=notify,
    )
    for w in out.get("warnings") or []:
        print(f"hil run: warning: {w}", file=sys.stderr)
    if args.json:
        out = {k: v for k, v in out.items() if k != "config"}
        print(json.dumps(out))
    else:
        print_table(out)
    return 1 if out["fell"] else 0
