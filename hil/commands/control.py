"""`hil control`: the SESC controller alone on a bus, against any robot that speaks the DBC."""

from __future__ import annotations

import argparse
import json

from hil.errors import UserError

EXAMPLES = """examples:
  hil control                              # default bus, sesc-kf, until the robot goes quiet
  hil control --bus socketcan:vcan0 --controller sesc-flat
  hil control --realtime --json            # SCHED_FIFO and CPU pinning when permitted
  hil control --sesc ident.json            # the SESC found by `hil identify`

Pair it with `hil emulate` (or a real robot) on the same bus.
"""


def register(sub) -> None:
    import canlink

    p = sub.add_parser(
        "control",
        help="run the SESC controller alone on a bus",
        description="Run the CoM-projection controller as a CAN node (estimator + SESC + law).",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--bus", default=canlink.DEFAULT_BUS_SPEC, metavar="SPEC", help="bus spec")
    p.add_argument("--profile", default="fd", choices=("fd", "classic"), help="wire profile")
    p.add_argument(
        "--controller",
        default="sesc-kf",
        choices=("sesc-kf", "sesc-flat", "none"),
        help="control variant (sesc-oracle needs ground truth: use `hil run`)",
    )
    p.add_argument(
        "--urdf",
        default=None,
        metavar="FILE",
        help="robot model (default: the project's HOAP-3 URDF)",
    )
    p.add_argument(
        "--sesc",
        metavar="FILE",
        help="identified SESC (JSON from `hil identify`) in place of the URDF's",
    )
    p.add_argument("--realtime", action="store_true", help="request real-time scheduling")
    p.add_argument(
        "--idle-timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="stop after this long without frames (default 5 s)",
    )
    p.add_argument("--json", action="store_true", help="print a machine-readable summary")
    from hil.commands._common import add_secoc_arg  # SecOC

    add_secoc_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from controller.node import ControllerConfig, ControllerNode
    from hil.commands._common import secoc_key_from_args
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

    node = ControllerNode(
        ControllerConfig(
            urdf_path=args.urdf or HOAP3_URDF,
            bus=args.bus,
            profile=args.profile,
            variant=args.controller,
            realtime=args.realtime,
            idle_timeout_s=args.idle_timeout,
            fixed_posture_rad=dict(DEFAULT_POSTURE_RAD),
            secoc_key=secoc_key_from_args(args),  # SecOC
            sesc_path=args.sesc,
        )
    )
    try:
        summary = node.run()
    except KeyboardInterrupt:
        summary = node.summary()
    finally:
        node.close()
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:<20}  {v}")
    if summary.get("bus_error"):  # e.g. SocketCAN interface down: the node stopped
        raise UserError(f"bus {args.bus} failed ({summary['bus_error']}); stopped after "
                        f"{summary['cycles']} cycles")  # fmt: skip
    return 0
