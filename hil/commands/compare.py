"""`hil compare`: the four controllers on one ramp and seed, plus static-slope limits."""

from __future__ import annotations

import argparse
import json
import sys

from hil.units import duration_arg, seed_arg

EXAMPLES = """examples:
  hil compare                                   # default ramp, 30 s, then static-slope bisection
  hil compare --duration 20 --no-static         # moving ramp only
  hil compare --controllers sesc-kf,none --axes pitch --tolerance 2
  hil compare --out docs/results.md --plot docs/results.png --json
  hil compare --profile classic                 # the paper's 6 roll joints, its roll-only ramp

Each profile has its own section of the results page (--out): a run replaces that section and
keeps the rest of the page.
  hil compare --config err.toml --sesc ident.json --controllers sesc-oracle --no-static

The static-slope search raises the ramp smoothly (<= 4 deg/s mean) on one axis, holds it 3 s,
and bisects the largest slope the robot survives: roll (symmetric) and both signs of pitch (on
classic roll only: its joints do not control pitch). It takes one run per step: about 4-5 steps
x 3 x controllers.
"""


def register(sub) -> None:
    import canlink

    p = sub.add_parser(
        "compare",
        help="compare sesc-kf, sesc-oracle, sesc-flat and none on the same ramp and seed",
        description="Run the controllers on the same ramp and seed, write a results table "
        "(markdown) and an image, and bisect the largest static slope each survives.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--ramp",
        default="default",
        metavar="PROFILE",
        help="moving-ramp profile (default: the wire profile's default ramp)",
    )
    p.add_argument(
        "--profile",
        default="fd",
        choices=("fd", "classic"),
        help="wire profile: CAN FD with 21 joints, or classic CAN with 6 (default fd)",
    )
    from hil.commands._common import add_strict_lockstep_arg

    add_strict_lockstep_arg(p)
    p.add_argument(
        "--duration",
        type=duration_arg,
        default=30.0,
        metavar="S",
        help="moving-ramp duration (default 30 s)",
    )
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N", help="seed (default 0)")
    p.add_argument("--bus", default=canlink.DEFAULT_BUS_SPEC, metavar="SPEC", help="bus spec")
    p.add_argument(
        "--controllers",
        default=",".join(("sesc-kf", "sesc-oracle", "sesc-flat", "none")),
        metavar="LIST",
        help="comma-separated controllers (default: all four)",
    )
    p.add_argument(
        "--axes",
        default=None,
        metavar="LIST",
        help="axes for the static search (default roll,pitch; classic: roll)",
    )
    p.add_argument(
        "--tolerance",
        type=float,
        default=1.0,
        metavar="DEG",
        help="bisection tolerance (default 1 deg)",
    )
    p.add_argument("--no-static", action="store_true", help="skip the static-slope search")
    p.add_argument(
        "--static-controllers",
        default=None,
        metavar="LIST",
        help="controllers for the static search (default: those of --controllers)",
    )
    p.add_argument(
        "--out",
        default="docs/results.md",
        metavar="FILE",
        help="markdown results (default docs/results.md)",
    )
    p.add_argument(
        "--plot",
        default=None,
        metavar="FILE",
        help="PNG image (default docs/results.png; classic: docs/results_classic.png)",
    )
    p.add_argument(
        "--sesc",
        metavar="FILE",
        help="an identified SESC (`hil identify`): one more moving-ramp row for each SESC "
        "controller in --controllers, with this SESC in place of the URDF's",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="TOML with [law] and [world] tables (e.g. the robot's model error), as `hil run`",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from hil import compare
    from hil.errors import UserError
    from hil.runner import run as run_one
    from hil.session import RunConfig

    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in names if c not in compare.CONTROLLERS]
    if bad or not names:
        raise UserError(
            f"--controllers {args.controllers!r}: accepted are {', '.join(compare.CONTROLLERS)}"
        )
    axes_text = args.axes or ("roll" if args.profile == "classic" else "roll,pitch")
    axes = [a.strip() for a in axes_text.split(",") if a.strip()]
    if not axes or any(a not in ("roll", "pitch") for a in axes):
        raise UserError(f"--axes {axes_text!r}: accepted are roll, pitch")
    if not 0.05 <= args.tolerance <= 10:
        raise UserError(f"--tolerance {args.tolerance}: accepted 0.05..10 deg")
    plot_path = args.plot or (
        "docs/results.png" if args.profile == "fd" else f"docs/results_{args.profile}.png"
    )
    law: dict = {}
    world: dict = {}
    if args.config:
        from hil.commands._common import load_config_tables

        tables = load_config_tables(args.config, ("law", "world"))
        law, world = tables["law"], tables["world"]
    base = RunConfig(
        duration_s=args.duration,
        ramp=args.ramp,
        seed=args.seed,
        bus=args.bus,
        profile=args.profile,
        strict_lockstep=args.strict_lockstep,
        law=law,
        world=world,
    )
    from hil.commands._common import warn_pitch

    warn_pitch("compare", base)
    sesc_rows: list[str] = []
    if args.sesc:
        from hil.session import validate

        validate(RunConfig(**{**base.__dict__, "sesc": args.sesc}))
        sesc_rows = [c for c in names if c in compare.SESC_CONTROLLERS]
        if not sesc_rows:
            raise UserError(
                f"--sesc: none of --controllers {args.controllers!r} uses a SESC model; "
                f"accepted are {', '.join(compare.SESC_CONTROLLERS)}"
            )
    static_names = names
    if args.static_controllers:
        static_names = [c.strip() for c in args.static_controllers.split(",") if c.strip()]
        if any(c not in compare.CONTROLLERS for c in static_names):
            raise UserError(
                f"--static-controllers {args.static_controllers!r}: accepted are "
                f"{', '.join(compare.CONTROLLERS)}"
            )
    cmd = "hil " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["compare"] else "hil compare"
    moving: dict[str, dict] = {}
    limits: dict[str, dict] = {}

    def save() -> None:
        """Write what is known so far: a long search keeps its finished parts."""
        try:
            try:
                with open(args.out) as f:
                    page = f.read()
            except FileNotFoundError:
                page = ""
            section = compare.markdown(moving, limits, base, cmd)
            with open(args.out, "w") as f:
                f.write(compare.update_page(page, base.profile, section))
            if moving:
                compare.plot(moving, limits, plot_path)
        except OSError as exc:
            raise UserError(
                f"--out/--plot: cannot write ({exc.strerror}: {exc.filename})"
            ) from None

    jobs = [(c, c, None) for c in names]
    jobs += [(compare.sesc_row_name(c, args.sesc), c, args.sesc) for c in sesc_rows]
    bar = tqdm(jobs, desc="moving ramp", disable=args.json, leave=False)
    for row, c, sesc_file in bar:
        bar.set_postfix_str(row)
        cfg = RunConfig(**{**base.__dict__, "controller": c, "sesc": sesc_file})
        out = run_one(cfg, show_progress=False)
        moving[row] = {k: v for k, v in out.items() if k != "config"}
        save()
    if not args.no_static:
        # Roll is symmetric (the robot is mirror-symmetric); pitch is not (ankle 40 mm from the
        # heel, 68 mm from the toe), so it is searched both ways.
        cols = [(a, s) for a in axes for s in ((1.0, -1.0) if a == "pitch" else (1.0,))]
        bar = tqdm(
            total=len(static_names) * len(cols),
            desc="static slopes",
            disable=args.json,
            leave=False,
        )
        for c in static_names:
            limits[c] = {}
            for axis, sign in cols:
                bar.set_postfix_str(f"{c} {axis}{'+' if sign > 0 else '-'}")
                lim = compare.largest_static_slope(base, c, axis, sign, args.tolerance)
                limits[c][f"{axis} {'+' if sign > 0 else '-'}"] = lim
                bar.update(1)
                save()
        bar.close()
    save()
    text = compare.markdown(moving, limits, base, cmd)
    if args.json:
        print(json.dumps({"moving": moving, "static_limits_deg": limits}))
    else:
        print(text)
    return 0
