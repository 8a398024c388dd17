"""URDF parsing (stdlib xml.etree) into a validated, re-rootable kinematic tree.

Only kinematics and inertials are read; visual/collision geometry (and missing mesh files)
are ignored.
"""

from __future__ import annotations

import os
import warnings as _warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from sesc.errors import UrdfError, UrdfWarning
from sesc.spatial import homogeneous, rpy_to_matrix

JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class Link:
    """One URDF link: mass (kg), CoM (m) and inertia about the CoM (kg m^2), link frame."""

    name: str
    mass_kg: float
    com_m: np.ndarray
    inertia_kgm2: np.ndarray


@dataclass(frozen=True)
class Joint:
    """One URDF joint. `origin` is the 4x4 parent-link -> joint(child) frame transform at q = 0;
    `axis` a unit vector in the joint frame; limits in rad (or m), +-inf when absent."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float


@dataclass(frozen=True)
class Edge:
    """A joint as seen from the root: traversed from `source` (root side) to `target`.

    `forward` is True when the URDF parent is on the root side."""

    joint: Joint
    source: str
    target: str
    forward: bool


def _floats(text: str | None, n: int, where: str, default: tuple[float, ...]) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    parts = text.split()
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise UrdfError(f"{where}: {text!r} is not {n} numbers") from None
    if len(vals) != n or not all(np.isfinite(vals)):
        raise UrdfError(f"{where}: {text!r} is not {n} finite numbers")
    return np.array(vals, dtype=float)


def _float_attr(el: ET.Element, attr: str, where: str, default: float | None = None) -> float:
    text = el.get(attr)
    if text is None:
        if default is None:
            raise UrdfError(f"{where}: missing attribute {attr!r}")
        return default
    try:
        value = float(text)
    except ValueError:
        raise UrdfError(f"{where}: {attr}={text!r} is not a number") from None
    if np.isnan(value):
        raise UrdfError(f"{where}: {attr}={text!r} is not a number")
    return value


def _origin(el: ET.Element | None, where: str) -> np.ndarray:
    if el is None:
        return np.eye(4)
    xyz = _floats(el.get("xyz"), 3, f"{where} <origin xyz>", (0.0, 0.0, 0.0))
    rpy = _floats(el.get("rpy"), 3, f"{where} <origin rpy>", (0.0, 0.0, 0.0))
    return homogeneous(rpy_to_matrix(rpy), xyz)


#: Eigenvalues of an <inertia> down to -INERTIA_RTOL x its largest |eigenvalue| are round-off
#: (exporters write -2.5e-22 next to 3e-06, or six significant digits): positive semi-definite.
INERTIA_RTOL = 1e-6
#: An inertia below m x (1 um)^2 (radius of gyration under a micrometre) is a point mass.
POINT_MASS_GYRATION_M = 1e-6


def _eigs(values: np.ndarray) -> str:
    return ", ".join(f"{e:.3g}" for e in values)


def _check_inertia(where: str, mass: float, inertia: np.ndarray, warns: list[str]) -> None:
    """Warn (never refuse): the SESC uses masses and CoMs only, as Pinocchio accepts any
    symmetric inertia. Zero mass with zero inertia is a plain frame link (no warning)."""
    eig = np.linalg.eigvalsh(inertia)
    if not np.all(np.isfinite(eig)):
        raise UrdfError(f"{where}: <inertia> has non-finite entries")
    scale = float(np.abs(eig).max())
    if mass > 0.0 and scale <= mass * POINT_MASS_GYRATION_M**2:
        warns.append(
            f"{where}: <inertia> is zero for a {mass:g} kg mass (a point mass; accepted, the "
            "SESC needs no rotational inertia)"
        )
    elif eig[0] < -INERTIA_RTOL * scale:
        warns.append(
            f"{where}: <inertia> is not positive semi-definite (eigenvalues {_eigs(eig)} "
            "kg m^2), physically impossible; accepted, the SESC needs no rotational inertia"
        )
    elif eig[0] + eig[1] < eig[2] - INERTIA_RTOL * scale:
        warns.append(
            f"{where}: <inertia> eigenvalues {_eigs(eig)} kg m^2 break the triangle "
            "inequality (no rigid body has them); accepted, the SESC needs no rotational inertia"
        )


def _parse_link(el: ET.Element, warns: list[str]) -> Link:
    name = el.get("name")
    if not name:
        raise UrdfError("a <link> has no name attribute")
    where = f"link {name!r}"
    inertial = el.find("inertial")
    if inertial is None:
        return Link(name, 0.0, np.zeros(3), np.zeros((3, 3)))
    origin = _origin(inertial.find("origin"), f"{where} <inertial>")
    mass_el = inertial.find("mass")
    mass = 0.0 if mass_el is None else _float_attr(mass_el, "value", f"{where} <mass>")
    if mass < 0.0 or not np.isfinite(mass):
        raise UrdfError(f"{where}: <mass value> must be finite and >= 0, got {mass}")
    inertia_el = inertial.find("inertia")
    inertia = np.zeros((3, 3))
    if inertia_el is not None:
        w = f"{where} <inertia>"
        ixx, iyy, izz = (_float_attr(inertia_el, a, w, 0.0) for a in ("ixx", "iyy", "izz"))
        ixy, ixz, iyz = (_float_attr(inertia_el, a, w, 0.0) for a in ("ixy", "ixz", "iyz"))
        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    _check_inertia(where, mass, inertia, warns)
    rot = origin[:3, :3]
    return Link(name, mass, origin[:3, 3].copy(), rot @ inertia @ rot.T)


def _parse_joint(el: ET.Element, links: dict[str, Link], warns: list[str]) -> Joint:
    name = el.get("name")
    if not name:
        raise UrdfError("a <joint> has no name attribute")
    where = f"joint {name!r}"
    jtype = el.get("type")
    if jtype not in JOINT_TYPES:
        kind = "unsupported URDF" if jtype in ("floating", "planar") else "unknown"
        raise UrdfError(f"{where}: {kind} type {jtype!r} (accepted: {', '.join(JOINT_TYPES)})")
    ends = []
    for tag in ("parent", "child"):
        sub = el.find(tag)
        link = None if sub is None else sub.get("link")
        if not link:
            raise UrdfError(f"{where}: missing <{tag} link=...>")
        if link not in links:
            raise UrdfError(f"{where}: {tag} link {link!r} is not a <link> of the robot")
        ends.append(link)
    if ends[0] == ends[1]:
        raise UrdfError(f"{where}: parent and child are the same link {ends[0]!r} (a cycle)")
    origin = _origin(el.find("origin"), where)
    axis_el = el.find("axis")
    axis = _floats(
        None if axis_el is None else axis_el.get("xyz"), 3, f"{where} <axis xyz>", (1, 0, 0)
    )
    norm = float(np.linalg.norm(axis))
    if jtype != "fixed" and norm < 1e-12:
        raise UrdfError(f"{where}: <axis xyz> must be a non-zero vector")
    axis = axis / norm if norm > 0 else axis
    lower, upper = -np.inf, np.inf
    limit = el.find("limit")
    if jtype in ("revolute", "prismatic") and limit is not None:
        lower = _float_attr(limit, "lower", f"{where} <limit>", -np.inf)
        upper = _float_attr(limit, "upper", f"{where} <limit>", np.inf)
        if lower > upper:  # PyBullet's idiom for "no limit" (cartpole.urdf): do the same
            warns.append(
                f"{where}: <limit> lower {lower:g} > upper {upper:g}; treated as no limit "
                "(as PyBullet does)"
            )
            lower, upper = -np.inf, np.inf
    return Joint(name, jtype, ends[0], ends[1], origin, axis, lower, upper)


def _xml_root(text: str | bytes, warns: list[str]) -> ET.Element:
    if isinstance(text, str) and text[:1] == "\ufeff":  # a byte-order mark read as text
        text = text[1:]
    if text[:1].isspace():
        stripped = text.lstrip()
        if stripped[:5] in ("<?xml", b"<?xml"):
            warns.append(
                "the XML declaration <?xml ...?> is not at the very start of the file "
                "(whitespace before it, ignored; strict XML parsers refuse this file)"
            )
            text = stripped
    try:
        return ET.fromstring(text)
    except ET.ParseError as exc:
        raise UrdfError(f"unparsable URDF XML: {exc}") from None


def parse_urdf(text: str | bytes) -> tuple[str, list[Link], list[Joint], list[str]]:
    """Parse URDF text (str, or bytes in the encoding the XML declaration names) into (robot
    name, links, joints, warnings) in document order. Raises UrdfError for what breaks the
    model; the warnings (one line each) name what is odd but harmless to the SESC."""
    warns: list[str] = []
    root = _xml_root(text, warns)
    if root.tag != "robot":
        raise UrdfError(f"URDF root element is <{root.tag}>, expected <robot>")
    links: dict[str, Link] = {}
    for el in root.findall("link"):
        link = _parse_link(el, warns)
        if link.name in links:
            raise UrdfError(f"link {link.name!r} is defined twice")
        links[link.name] = link
    if not links:
        raise UrdfError("URDF <robot> has no <link>")
    joints: list[Joint] = []
    seen: set[str] = set()
    for el in root.findall("joint"):
        joint = _parse_joint(el, links, warns)
        if joint.name in seen:
            raise UrdfError(f"joint {joint.name!r} is defined twice")
        seen.add(joint.name)
        joints.append(joint)
    return root.get("name", ""), list(links.values()), joints, warns


class KinematicTree:
    """A validated URDF kinematic tree, rooted at `root` (any link, frame-only links included).

    Attributes: `root` (link name), `link_names` (document order), `joint_names` (movable joints
    in URDF document order: the order of q), `joint_types` (one of revolute/continuous/prismatic
    per movable joint), `lower_rad`, `upper_rad` (arrays, +-inf when absent; metres for prismatic
    joints), `links` (name -> Link), `joints` (all joints, document order), `name`, `warnings`
    (tuple of one-line strings: what is odd in the URDF but harmless to the SESC; each is also
    issued once as a `sesc.UrdfWarning` by `from_urdf` / `from_urdf_string`).
    Joint variables keep their URDF meaning and sign whatever the root.
    """

    def __init__(
        self,
        name: str,
        links: list[Link],
        joints: list[Joint],
        root: str | None = None,
        warnings: tuple[str, ...] | list[str] = (),
    ):
        self.name = name
        self.links = {link.name: link for link in links}
        self.joints = tuple(joints)
        self.link_names = tuple(link.name for link in links)
        movable = [j for j in joints if j.type in MOVABLE_TYPES]
        self.joint_names = tuple(j.name for j in movable)
        self.joint_types = tuple(j.type for j in movable)
        self.lower_rad = np.array([j.lower for j in movable], dtype=float)
        self.upper_rad = np.array([j.upper for j in movable], dtype=float)
        self.lower_rad.flags.writeable = False
        self.upper_rad.flags.writeable = False
        self.urdf_root = self._check_tree()
        warns = list(warnings)
        self.total_mass_kg = float(sum(link.mass_kg for link in links))
        if self.total_mass_kg == 0.0:
            msg = (
                f"robot {name!r}: total mass is 0 kg, so the CoM and its Jacobian are NaN "
                "(frame placements and Jacobians still work)"
            )
            if msg not in warns:
                warns.append(msg)
        self.warnings = tuple(warns)
        if root is None:
            root = self.urdf_root
        if root not in self.links:
            shown = ", ".join(self.link_names[:8]) + (", ..." if len(self.link_names) > 8 else "")
            raise UrdfError(f"root {root!r} is not a link of the URDF (links: {shown})")
        self.root = root
        self.edges = self._edges_from_root()

    @classmethod
    def from_urdf_string(cls, text: str | bytes, root: str | None = None) -> KinematicTree:
        """Build from URDF text (str, or bytes in their declared encoding); `root` re-roots at
        any link (default: the URDF root). Issues each of `tree.warnings` as a UrdfWarning."""
        return cls._build(text, root, stacklevel=3)

    @classmethod
    def from_urdf(cls, path: str | os.PathLike, root: str | None = None) -> KinematicTree:
        """Build from a URDF file; `root` re-roots at any link (default: the URDF root).
        Issues each of `tree.warnings` as a UrdfWarning."""
        try:
            with open(path, "rb") as fh:
                text = fh.read()
        except OSError as exc:
            raise UrdfError(f"cannot read URDF file {os.fspath(path)!r}: {exc.strerror}") from None
        return cls._build(text, root, stacklevel=3)

    @classmethod
    def _build(cls, text: str | bytes, root: str | None, stacklevel: int) -> KinematicTree:
        name, links, joints, warns = parse_urdf(text)
        tree = cls(name, links, joints, root, warns)
        for msg in tree.warnings:
            _warnings.warn(msg, UrdfWarning, stacklevel=stacklevel)
        return tree

    def rerooted(self, root: str) -> KinematicTree:
        """The same robot rooted at link `root` (its warnings are kept, not issued again)."""
        return KinematicTree(
            self.name, list(self.links.values()), list(self.joints), root, self.warnings
        )

    def _check_tree(self) -> str:
        parent_joint: dict[str, Joint] = {}
        for j in self.joints:
            if j.child in parent_joint:
                other = parent_joint[j.child].name
                raise UrdfError(
                    f"joint {j.name!r}: link {j.child!r} is already the child of joint "
                    f"{other!r} (a link has one parent; closed loops are not supported)"
                )
            parent_joint[j.child] = j
        for start in self.link_names:
            seen = {start}
            link = start
            while link in parent_joint:
                link = parent_joint[link].parent
                if link in seen:
                    raise UrdfError(
                        f"joint {parent_joint[link].name!r}: the joints form a cycle through "
                        f"link {link!r}"
                    )
                seen.add(link)
        roots = [n for n in self.link_names if n not in parent_joint]
        if len(roots) != 1:
            raise UrdfError(
                f"URDF has {len(roots)} root links ({', '.join(roots[:5])}): "
                "the links must form one connected tree"
            )
        return roots[0]

    def _edges_from_root(self) -> tuple[Edge, ...]:
        """Edges in depth-first pre-order from the root (neighbours in joint document order)."""
        adjacency: dict[str, list[tuple[Joint, str, bool]]] = {n: [] for n in self.link_names}
        for j in self.joints:
            adjacency[j.parent].append((j, j.child, True))
            adjacency[j.child].append((j, j.parent, False))
        edges: list[Edge] = []
        visited = {self.root}
        stack = [(self.root, iter(adjacency[self.root]))]
        while stack:
            link, it = stack[-1]
            for joint, other, forward in it:
                if other not in visited:
                    visited.add(other)
                    edges.append(Edge(joint, link, other, forward))
                    stack.append((other, iter(adjacency[other])))
                    break
            else:
                stack.pop()
        return tuple(edges)
