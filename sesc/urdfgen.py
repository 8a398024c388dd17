"""Seeded random URDF trees for tests and benchmarks (not used by the core).

`random_tree` returns the URDF text and a plain description (lists of dicts) that an
independent implementation can use without parsing the URDF.
"""

from __future__ import annotations

import numpy as np


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def random_tree(
    rng: np.random.Generator,
    n_links: int = 12,
    types: tuple[str, ...] = ("revolute", "continuous", "prismatic", "fixed"),
    frame_only_fraction: float = 0.2,
    shuffle: bool = True,
    name: str = "random_tree",
    aligned_axes: bool = False,
) -> tuple[str, dict]:
    """A random branched tree of `n_links` links (link 0 is the URDF root).

    Each link i > 0 hangs on a random earlier link through a joint of a random type from
    `types`, with a random origin (xyz, rpy), random unit axis and, for revolute/prismatic
    joints, random limits. About `frame_only_fraction` of the links have no inertial; the
    others get a random mass, CoM (with a random inertial rpy) and a physical inertia (a box's).
    `shuffle` writes joints (and links) in a random document order; `aligned_axes` draws every
    axis from +-x, +-y, +-z instead.
    Returns (urdf_text, spec) with spec = {"links": [...], "joints": [...]} where each link is
    {name, mass, com_xyz, com_rpy, inertia (3x3 in the inertial frame)} (mass 0 when frame-only)
    and each joint {name, type, parent, child, xyz, rpy, axis, lower, upper}.
    """
    links, joints = [], []
    for i in range(n_links):
        frame_only = i > 0 and rng.random() < frame_only_fraction
        if frame_only:
            links.append(
                {
                    "name": f"link{i}",
                    "mass": 0.0,
                    "com_xyz": np.zeros(3),
                    "com_rpy": np.zeros(3),
                    "inertia": np.zeros((3, 3)),
                }
            )
        else:
            a = rng.normal(size=(3, 3))
            # a physical inertia: a solid box (0.1-0.3 m sides, 1 kg scale) in a random frame
            d2 = (0.1 + 0.2 * np.tanh(np.abs(a[:, 0]))) ** 2
            rot = np.linalg.qr(a)[0]
            inertia = rot @ np.diag([d2[1] + d2[2], d2[0] + d2[2], d2[0] + d2[1]]) @ rot.T / 12
            links.append(
                {
                    "name": f"link{i}",
                    "mass": float(rng.uniform(0.1, 3.0)),
                    "com_xyz": rng.uniform(-0.1, 0.1, 3),
                    "com_rpy": rng.uniform(-3, 3, 3),
                    "inertia": inertia,
                }
            )
    for i in range(1, n_links):
        jtype = str(rng.choice(types))
        if aligned_axes:
            axis = np.zeros(3)
            axis[int(rng.integers(0, 3))] = float(rng.choice([-1.0, 1.0]))
        else:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
        lo = float(rng.uniform(-2.0, -0.1))
        hi = float(rng.uniform(0.1, 2.0))
        if jtype == "prismatic":
            lo, hi = lo * 0.1, hi * 0.1
        joints.append(
            {
                "name": f"joint{i}",
                "type": jtype,
                "parent": f"link{int(rng.integers(0, i))}",
                "child": f"link{i}",
                "xyz": rng.uniform(-0.2, 0.2, 3),
                "rpy": rng.uniform(-3, 3, 3),
                "axis": axis,
                "lower": lo if jtype in ("revolute", "prismatic") else -np.inf,
                "upper": hi if jtype in ("revolute", "prismatic") else np.inf,
            }
        )
    link_order = list(range(n_links))
    joint_order = list(range(n_links - 1))
    if shuffle:
        rng.shuffle(link_order)
        rng.shuffle(joint_order)
    links = [links[i] for i in link_order]
    joints = [joints[i] for i in joint_order]
    return to_urdf(name, links, joints), {"links": links, "joints": joints}


def to_urdf(name: str, links: list[dict], joints: list[dict]) -> str:
    """URDF text of a description in the format of `random_tree`."""
    out = [f'<robot name="{name}">']
    for link in links:
        if link["mass"] == 0.0 and not np.any(link["inertia"]):
            out.append(f'  <link name="{link["name"]}"/>')
            continue
        i = link["inertia"]
        out.append(
            f'  <link name="{link["name"]}"><inertial>'
            f'<origin xyz="{_fmt(link["com_xyz"])}" rpy="{_fmt(link["com_rpy"])}"/>'
            f'<mass value="{float(link["mass"])!r}"/>'
            f'<inertia ixx="{float(i[0, 0])!r}" iyy="{float(i[1, 1])!r}" izz="{float(i[2, 2])!r}" '
            f'ixy="{float(i[0, 1])!r}" ixz="{float(i[0, 2])!r}" iyz="{float(i[1, 2])!r}"/>'
            "</inertial>"
            '<visual><geometry><mesh filename="package://missing/mesh.dae"/></geometry></visual>'
            "</link>"
        )
    for j in joints:
        parts = [
            f'  <joint name="{j["name"]}" type="{j["type"]}">',
            f'<parent link="{j["parent"]}"/><child link="{j["child"]}"/>',
            f'<origin xyz="{_fmt(j["xyz"])}" rpy="{_fmt(j["rpy"])}"/>',
        ]
        if j["type"] != "fixed":
            parts.append(f'<axis xyz="{_fmt(j["axis"])}"/>')
        if j["type"] in ("revolute", "prismatic"):
            parts.append(
                f'<limit lower="{float(j["lower"])!r}" upper="{float(j["upper"])!r}" '
                'effort="10" velocity="5"/>'
            )
        parts.append("</joint>")
        out.append("".join(parts))
    out.append("</robot>")
    return "\n".join(out)
