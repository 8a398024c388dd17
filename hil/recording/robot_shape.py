"""The robot's shape for the 3D panel: the URDF's geometry as one foxglove.SceneUpdate.

Each link with geometry becomes one entity, frame-locked to that link's /tf frame (named as the
link; hil/recording/scene.py publishes a frame for every link, fixed ones included), lifetime 0
(until replaced): so it is written once per log (topic /robot, at the run's first cycle) and
sent to each live viewer as it subscribes, and the 3D panel moves it with /tf. A link's
``<visual>`` elements are drawn, or its ``<collision>`` ones when it has no visual (the HOAP-3
URDF of robot_emu has collision boxes and spheres only). Geometry: ``box`` -> cube,
``cylinder`` -> cylinder (the URDF's axis is z, as Foxglove's), ``sphere`` -> sphere,
``mesh`` -> model primitive with the file embedded (STL, COLLADA, glTF binary; `scale` kept),
resolved beside the URDF (``package://PKG/path`` and ``file://`` too). A mesh that cannot be
read is left out and reported in `warnings`. Units: metres, the URDF's link frames.
"""

from __future__ import annotations

import base64
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

from hil.recording.schemas import SCENE_PRIMITIVES

#: Colour of geometry without a URDF material (collision geometry has none): translucent, so
#: the CoM and the SESC chain inside the body show.
DEFAULT_RGBA = (0.72, 0.74, 0.8, 0.55)
MEDIA_TYPES = {
    ".stl": "model/stl",
    ".dae": "model/vnd.collada+xml",
    ".glb": "model/gltf-binary",
}
#: Entity id prefix on /robot (one entity per link: "link/<name>").
ENTITY_PREFIX = "link/"


def _floats(text: str | None, n: int, default: tuple[float, ...]) -> tuple[float, ...]:
    if text is None:
        return default
    vals = tuple(float(x) for x in text.split())
    if len(vals) != n:
        raise ValueError(f"expected {n} numbers, got {text!r}")
    return vals


def quat_from_rpy(r: float, p: float, y: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the URDF's fixed-axis roll, pitch, yaw (R = Rz(y) Ry(p) Rx(r))."""
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def _pose(origin: ET.Element | None) -> dict:
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, (0.0, 0.0, 0.0))
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, (0.0, 0.0, 0.0))
    q = quat_from_rpy(*rpy)
    return {
        "position": dict(zip("xyz", (round(v, 6) for v in xyz), strict=True)),
        "orientation": dict(zip("xyzw", (round(v, 9) for v in q), strict=True)),
    }


def _rgba(el: ET.Element, materials: dict[str, tuple]) -> tuple | None:
    mat = el.find("material")
    if mat is None:
        return None
    color = mat.find("color")
    if color is not None and color.get("rgba"):
        return _floats(color.get("rgba"), 4, DEFAULT_RGBA)
    return materials.get(mat.get("name", ""))


def _resolve(filename: str, urdf_dir: Path) -> Path:
    if filename.startswith("file://"):
        return Path(filename[len("file://") :])
    if filename.startswith("package://"):
        # package://PKG/rel: the package is taken to be the URDF's folder or one above it
        rel = filename[len("package://") :].split("/", 1)
        tail = rel[1] if len(rel) == 2 else rel[0]
        for base in (urdf_dir, urdf_dir.parent, urdf_dir.parent / rel[0]):
            if (base / tail).exists():
                return base / tail
        return urdf_dir / tail
    p = Path(filename)
    return p if p.is_absolute() else urdf_dir / p


def _primitive(geom: ET.Element, pose: dict, rgba: tuple, urdf_dir: Path, where: str, warns):
    """(primitive array name, primitive) of one URDF <geometry>, or None."""
    color = dict(zip("rgba", (float(c) for c in rgba), strict=True))
    shape = next(iter(geom), None)
    if shape is None:
        warns.append(f"{where}: empty <geometry>; not drawn")
        return None
    if shape.tag == "box":
        sx, sy, sz = _floats(shape.get("size"), 3, (0.0, 0.0, 0.0))
        return "cubes", {"pose": pose, "size": {"x": sx, "y": sy, "z": sz}, "color": color}
    if shape.tag == "sphere":
        d = 2.0 * float(shape.get("radius", "0"))
        return "spheres", {"pose": pose, "size": {"x": d, "y": d, "z": d}, "color": color}
    if shape.tag == "cylinder":
        d = 2.0 * float(shape.get("radius", "0"))
        length = float(shape.get("length", "0"))
        return "cylinders", {"pose": pose, "size": {"x": d, "y": d, "z": length},
                             "bottom_scale": 1.0, "top_scale": 1.0, "color": color}  # fmt: skip
    if shape.tag == "mesh":
        name = shape.get("filename", "")
        path = _resolve(name, urdf_dir)
        media = MEDIA_TYPES.get(path.suffix.lower())
        if media is None:
            warns.append(f"{where}: mesh {name!r}: accepted are .stl, .dae, .glb; not drawn")
            return None
        try:
            data = path.read_bytes()
        except OSError as exc:
            warns.append(f"{where}: mesh {name!r}: cannot read {str(path)!r} ({exc.strerror}); "
                         "not drawn")  # fmt: skip
            return None
        sx, sy, sz = _floats(shape.get("scale"), 3, (1.0, 1.0, 1.0))
        return "models", {"pose": pose, "scale": {"x": sx, "y": sy, "z": sz}, "color": color,
                          "override_color": False, "url": "", "media_type": media,
                          "data": base64.b64encode(data).decode()}  # fmt: skip
    warns.append(f"{where}: geometry <{shape.tag}> is not a URDF geometry; not drawn")
    return None


def robot_entities(urdf_path: str | os.PathLike, stamp: dict) -> tuple[list[dict], list[str]]:
    """(foxglove.SceneEntity per link with geometry, warnings) of a URDF file; stamp is the
    entities' timestamp ({sec, nsec})."""
    path = Path(urdf_path)
    root = ET.parse(path).getroot()
    materials = {}
    for m in root.findall("material"):
        c = m.find("color")
        if c is not None and c.get("rgba"):
            materials[m.get("name", "")] = _floats(c.get("rgba"), 4, DEFAULT_RGBA)
    entities, warns = [], []
    for link in root.findall("link"):
        name = link.get("name", "")
        elements = link.findall("visual") or link.findall("collision")
        prims: dict[str, list] = {}
        for i, el in enumerate(elements):
            geom = el.find("geometry")
            if geom is None:
                continue
            where = f"link {name!r} {el.tag} {i}"
            try:
                pose = _pose(el.find("origin"))
                rgba = (_rgba(el, materials) if el.tag == "visual" else None) or DEFAULT_RGBA
                got = _primitive(geom, pose, rgba, path.parent, where, warns)
            except ValueError as exc:
                warns.append(f"{where}: {exc}; not drawn")
                continue
            if got is not None:
                prims.setdefault(got[0], []).append(got[1])
        if not prims:
            continue
        ent = {"timestamp": stamp, "frame_id": name, "id": ENTITY_PREFIX + name,
               "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": []}  # fmt: skip
        for k in SCENE_PRIMITIVES:
            ent[k] = prims.get(k, [])
        entities.append(ent)
    return entities, warns
