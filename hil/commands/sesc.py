"""`hil sesc`: build the SESC of a URDF, print its parameters, optionally plot the chain."""

from __future__ import annotations

import argparse
import os
import warnings

import numpy as np

from hil.errors import UserError

EXAMPLES = """examples:
  hil sesc robot_emu/hoap3.urdf                      # masses, r vectors, CoM at q = 0
  hil sesc robot_emu/hoap3.urdf --root R_FOOT        # the paper's stance-foot root
  hil sesc robot_emu/hoap3.urdf --root R_FOOT --plot chain.png
  hil sesc talos_reduced.urdf --root left_sole_link --plot talos.png   # TALOS (Fig. 10)

What is odd in the URDF but harmless to the SESC (a point mass, an impossible rotational
inertia, an inverted joint limit, ...) is listed under "warnings"; what breaks the model (no
root, a cycle, an unknown joint type, a negative mass, ...) is a one-line error (exit 2).
The corpus of real URDFs the tests use (TALOS, iCub, Romeo, ...) is fetched and its folder
printed by: python -c "import sesc.corpus as c; print(c.example_robot_data())"
"""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sesc",
        help="print the statically equivalent serial chain of a URDF",
        description=(
            "Build the Statically Equivalent Serial Chain (Cotton, Murray, Fraisse 2008) of a "
            "URDF: total mass, the SESC vector r of every body (mm, in the body frame) and the "
            "CoM at q = 0 in the root frame."
        ),
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("urdf", metavar="URDF", help="path of the URDF file")
    p.add_argument("--root", metavar="LINK", help="root the tree at this link (default: URDF root)")
    p.add_argument("--plot", metavar="FILE", help="draw the chain at q = 0 into this PNG file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sesc

    if not os.path.isfile(args.urdf):
        raise UserError(f"URDF {args.urdf!r}: no such file (give the path of a .urdf file)")
    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise UserError(f"--plot {args.plot!r}: expected a file name ending in .png")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sesc.UrdfWarning)  # printed below, with the output
        try:
            tree = sesc.KinematicTree.from_urdf(args.urdf, root=args.root)
        except sesc.UrdfError as exc:
            raise UserError(f"URDF {args.urdf!r}: {exc}") from None
    model = sesc.Sesc(tree)
    q0 = np.zeros(model.nq)
    com = model.com(q0)
    print(f"robot {tree.name!r}: root {model.root}, {model.nq} joints, {model.nb} bodies")
    print(f"total mass: {model.total_mass:.4f} kg")
    print("SESC vectors r (mm, body frame):")
    width = max(len(n) for n in model.body_names)
    for name, mass, r in zip(model.body_names, model.body_mass, model.r, strict=True):
        x, y, z = r * 1e3
        print(f"  {name:<{width}}  m={mass:8.4f} kg  r=({x:9.3f}, {y:9.3f}, {z:9.3f})")
    print(f"CoM at q = 0 (m, root frame): ({com[0]:.5f}, {com[1]:.5f}, {com[2]:.5f})")
    print(f"warnings: {len(tree.warnings) or 'none'}")
    for msg in tree.warnings:
        print(f"  {msg}")
    if args.plot:
        if not model.total_mass > 0.0:
            raise UserError(f"--plot: robot {tree.name!r} has no mass, so it has no SESC to draw")
        try:
            title = f"SESC of {tree.name or 'robot'} at q = 0, root {model.root}, "
            sesc.plot_chain(model, q0, args.plot, title=title + f"M = {model.total_mass:.3f} kg")
        except OSError as exc:
            raise UserError(f"--plot {args.plot!r}: cannot write ({exc.strerror})") from None
        print(f"chain plot: {args.plot}")
    return 0
