"""`hil robustness`: faults swept over the ramp's phases; a table and a heat map."""

from __future__ import annotations

import argparse
import json
import sys

from hil.units import seed_arg

EXAMPLES = """examples:
  hil robustness                                # every fault kind, 12 phases (about 1 h here)
  hil robustness --faults robot_silence:30/60 --phases 24 --out logs/sweep
  hil robustness --faults controller_kill --controller-cmd "./my_ctrl {bus}"
  hil robustness --address tcp://10.0.0.5:8786  # on a Dask cluster (see hil campaign --help)
  hil robustness --json                         # the summary as one JSON object

fault kinds (magnitudes: ms unless said): robot_silence 15/30/60/100/200, controller_silence
30/60/100/200/500/1000, controller_kill 30/100/200/500/1000, command_burst 5/20/50 commands,
gyro_frozen 500, gyro_spike 300 counts (5 ms), accel_stuck 500. Give KIND:M1/M2 for others.
Each cell is a soak (default criteria: no fall, CoM error max <= 25 mm, recovered within 2 s)
that meets its fault at the ramp's phase, moving as in a long soak (hil/robustness.py).
Outputs in --out: robustness.csv, .json, .png (heat map), .html, cells/ (plans, ramps, reports).
exit status: 0 every target cell passed (#20: silences <= 200 ms, kills <= 1 s), 1 one failed,
2 bad input, 130 interrupted (finished cells kept).
"""


def register(sub) -> None:
    p = sub.add_parser(
        "robustness",
        help="sweep faults over the ramp's phases: where does the controller break?",
        description="Run one short soak per (fault, magnitude, phase) cell through the "
        "campaign machinery and write a table, a heat map and an HTML report.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--faults", metavar="KINDS", help="KIND[:M1/M2/...],... (default: every kind)")
    p.add_argument("--phases", type=int, default=12, metavar="N",
                   help="phases of the default ramp, evenly from 0.5 s (default 12)")  # fmt: skip
    p.add_argument("--profile", default="fd", choices=("fd", "classic"))
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N", help="seed (default 0)")
    p.add_argument("--controller", default=None, metavar="NAME",
                   help="our controller variant (default sesc-kf)")  # fmt: skip
    p.add_argument("--controller-cmd", metavar="CMD",
                   help="soak a controller program instead (see hil soak --help)")  # fmt: skip
    p.add_argument("--realtime", action="store_true", help="each cell at 1 kHz on the wall clock")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="soaks at a time locally (a soak needs 2 cores; default 1)")  # fmt: skip
    p.add_argument("--address", metavar="tcp://HOST:PORT", help="run the cells on Dask")
    p.add_argument("--port-base", type=int, default=36000, metavar="P",
                   help="cell i uses udp_multicast port P + i (default 36000)")  # fmt: skip
    p.add_argument("--out", default="logs/robustness", metavar="DIR",
                   help="output folder (default logs/robustness)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    from hil.robustness import parse_faults, run_robustness

    faults = parse_faults(args.faults)
    extra = ["--seed", str(args.seed)]
    if args.controller:
        extra += ["--controller", args.controller]
    if args.controller_cmd:
        extra += ["--controller-cmd", args.controller_cmd]
    if args.realtime:
        extra += ["--realtime"]
    out = run_robustness(
        faults,
        args.phases,
        args.out,
        profile=args.profile,
        extra_args=extra,
        workers=args.workers,
        address=args.address,
        port_base=args.port_base,
        show_progress=not args.json,
    )
    if args.json:
        print(json.dumps(out))
    else:
        not_run = f"; {out['not_run']} not run (interrupted)" if out["not_run"] else ""
        print(f"hil robustness: {out['passed']} of {out['cells']} cells passed; target cells "
              f"{out['target_passed']} of {out['target_cells']}{not_run}")  # fmt: skip
        for f in out["failed"]:
            print(f"  FAIL {f['kind']} {f['magnitude']:g} at {f['phase_s']:g} s: "
                  f"CoM max {f['com_error_max_mm']} mm; {f['why']}")  # fmt: skip
        print(f"  {out['paths']['html']}", file=sys.stdout)
    if out["interrupted"]:
        return 130
    return 0 if out["target_passed"] == out["target_cells"] else 1
