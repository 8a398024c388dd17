"""`hil identify`: find the SESC of the robot from static postures (paper VI.B, eq. 13-15)."""

from __future__ import annotations

import argparse
import json

from hil.errors import UserError
from hil.units import seed_arg

EXAMPLES = """examples:
  hil identify                                   # 48 postures on 7 ramp tilts, sesc_identified.json
  hil identify --config err.toml --out ident.json   # a robot whose masses differ from the URDF
  hil run --config err.toml --sesc ident.json --controller sesc-oracle   # then use it
  hil identify --postures 60 --tilt-deg 12 --seed 3 --json
  hil identify --joints arms --postures 16 --tilt-deg 5   # arms only (legs held), quick
  hil emulate --bus udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@43210 \\
      --ramp steps:amp=8,hold=12 --duration 10m &
  hil identify --external --bus udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@43210

err.toml:  [world]  mass_error = 0.10  com_error_m = 0.005   (the emulated robot's model error)

Each posture: move (--move, balanced by the URDF's SESC law), hold still (--settle), measure
(--measure): FSR CoP, encoders, accelerometer. A posture whose CoP still drifts is rejected.
--external: the robot is already on the bus and its ramp must tilt by itself, holding still at
times (a steps profile); the accelerometer is calibrated only with --level-postures K (the
first K postures stand on level ground).

exit status: 0 when identified, 2 on bad input or a failed procedure (a fall, too few static
postures, no tilt); then nothing is written to --out (what was measured goes to
OUT.partial.json, marked incomplete).
"""


def register(sub) -> None:
    import canlink

    p = sub.add_parser(
        "identify",
        help="identify the robot's SESC from static postures (paper eq. 13-15)",
        description="Drive the robot over the bus through static postures on several ramp "
        "tilts, measure the CoP (FSRs), encoders and accelerometer, solve for the SESC vectors "
        "(sesc.identify), predict held-out postures with the identified and the URDF SESC, and "
        "write the identified SESC (JSON) and a chain plot (PNG).",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--postures", type=int, default=48, metavar="N", help="postures (default 48)")
    p.add_argument("--seed", type=seed_arg, default=None, metavar="N", help="seed (default 0)")
    p.add_argument(
        "--out",
        default="sesc_identified.json",
        metavar="FILE",
        help="identified SESC, JSON (default sesc_identified.json)",
    )
    p.add_argument(
        "--plot", default=None, metavar="FILE", help="chain plot, PNG (default: --out with .png)"
    )
    p.add_argument(
        "--bus", default=None, metavar="SPEC", help=f"bus spec (default {canlink.DEFAULT_BUS_SPEC})"
    )
    p.add_argument(
        "--external",
        action="store_true",
        help="a robot already on the bus (do not start the emulator)",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="TOML: [world] (mass_error, com_error_m, solver keys) for the emulated "
        "robot; [run] seed, bus, strict_lockstep, lockstep_timeout_s",
    )
    p.add_argument(
        "--joints",
        default="all",
        choices=("all", "arms"),
        help="joints to vary: all 21 (default) or the 8 arm joints (legs and waist "
        "held at the default posture, not balanced: keep --tilt-deg small)",
    )
    p.add_argument(
        "--tilt-deg",
        type=float,
        default=10.0,
        metavar="DEG",
        help="ramp tilt of the tilted groups (default 10; not with --external)",
    )
    p.add_argument(
        "--heldout",
        type=float,
        default=0.25,
        metavar="FRACTION",
        help="fraction of the postures held out for prediction (default 0.25)",
    )
    p.add_argument(
        "--prior",
        default="urdf",
        choices=("urdf", "none"),
        help="urdf (default): correct the URDF's SESC, keeping its values where the postures "
        "tell nothing (below --rcond); none: eq. 15's plain pseudo-inverse",
    )
    p.add_argument(
        "--rcond",
        type=float,
        default=1e-4,
        metavar="X",
        help="with --prior urdf: drop singular directions below X times the largest (default 1e-4)",
    )
    p.add_argument(
        "--move",
        type=float,
        default=1.0,
        metavar="S",
        help="time to reach each posture (default 1.0 s)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=1.5,
        metavar="S",
        help="hold before measuring (default 1.5 s)",
    )
    p.add_argument(
        "--measure", type=float, default=0.6, metavar="S", help="measurement window (default 0.6 s)"
    )
    p.add_argument(
        "--tilt-change",
        type=float,
        default=2.5,
        metavar="S",
        help="time the ramp takes from one tilt group to the next (default 2.5 s)",
    )
    p.add_argument(
        "--level-postures",
        type=int,
        default=None,
        metavar="K",
        help="the first K postures stand on level ground: calibrate the "
        "accelerometer there (default: the level group; 0 with --external)",
    )
    from hil.commands._common import add_strict_lockstep_arg

    add_strict_lockstep_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def config_from_args(args):
    import canlink
    from hil.commands._common import load_config_tables
    from hil.identify import IdentifyConfig

    run_table: dict = {}
    world: dict = {}
    if args.config:
        tables = load_config_tables(args.config, ("run", "law", "world"))
        run_table, world = tables["run"], tables["world"]
        allowed = {"seed", "bus", "strict_lockstep", "lockstep_timeout_s"}
        ignored = {"duration_s", "ramp", "controller", "profile", "realtime", "gui", "pipeline"}
        bad = sorted(set(run_table) - allowed - ignored)
        if bad:
            raise UserError(
                f"--config [run]: unknown keys {bad}; hil identify reads {sorted(allowed)}"
            )
    seed = args.seed if args.seed is not None else run_table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UserError(f"--config [run] seed {seed!r}: accepted is an integer >= 0")
    return IdentifyConfig(
        postures=args.postures,
        seed=seed,
        bus=args.bus or run_table.get("bus", canlink.DEFAULT_BUS_SPEC),
        external=args.external,
        joints=args.joints,
        tilt_deg=args.tilt_deg,
        heldout_fraction=args.heldout,
        prior=args.prior,
        rcond=args.rcond,
        move_s=args.move,
        settle_s=args.settle,
        measure_s=args.measure,
        tilt_change_s=args.tilt_change,
        level_postures=args.level_postures,
        world=world,
        strict_lockstep=bool(args.strict_lockstep or run_table.get("strict_lockstep", False)),
        lockstep_timeout_s=float(run_table.get("lockstep_timeout_s", 1.0)),
        out=args.out,
        plot=args.plot,
    )


def run(args) -> int:
    from hil import identify

    cfg = config_from_args(args)
    out = identify.run(cfg, show_progress=not args.json)
    if args.json:
        print(json.dumps(out))
        return 0
    rows = [
        ("postures (static / measured)", f"{out['postures']} / {out['measured']}"),
        ("training / held out", f"{out['n_train']} / {out['n_heldout']}"),
        ("rank (used) / unknowns", f"{out['rank']} ({out['rank_used']}) / {out['n_unknowns']}"),
        ("condition number", f"{out['condition_number']:.3g}"),
        ("fit residual RMS [mm]", out["residual_rms_mm"]),
        (
            "held out, identified RMS / max [mm]",
            f"{out['heldout_rms_mm']} / {out['heldout_max_mm']}",
        ),
        (
            "held out, URDF RMS / max [mm]",
            f"{out['urdf_heldout_rms_mm']} / {out['urdf_heldout_max_mm']}",
        ),
        ("sim / wall time [s]", f"{out['sim_time_s']} / {out['wall_time_s']}"),
        ("identified SESC", out["out"]),
        ("chain plot", out["plot"]),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    return 0
