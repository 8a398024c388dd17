"""Identified SESC files: the r vectors found by `sesc.identify`, with what they belong to.

A file is JSON (``format`` = "sesc-identified", ``version`` 1): the root link, the joints that
were held fixed during the identification (and at which values), the body names and joint names
of the resulting model (checked on load against the URDF), the r vectors (m, body frames, at
q = 0) and mass fractions of prismatic bodies, the fit figures (rank, condition number,
residuals) and free-form ``metadata``. Only the URDF's geometry is used on load: the masses in
it are replaced by the identified r vectors.

A file whose ``complete`` is false holds a partial record (postures measured before a failure):
`load_identified` refuses it.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import replace

import numpy as np

from sesc.errors import SescInputError
from sesc.identify import Identification
from sesc.model import Sesc
from sesc.spatial import axis_angle, homogeneous
from sesc.tree import KinematicTree

FORMAT = "sesc-identified"
VERSION = 1


def fixed_joints_tree(tree: KinematicTree, values: dict[str, float]) -> KinematicTree:
    """``tree`` with the named movable joints made fixed at ``values`` (rad, or m for prismatic
    joints): their bodies merge into their parents, as on a robot that holds them still."""
    movable = set(tree.joint_names)
    unknown = sorted(set(values) - movable)
    if unknown:
        raise SescInputError(f"fixed joints {unknown}: not movable joints of robot {tree.name!r}")
    joints = []
    for j in tree.joints:
        if j.name in values:
            v = float(values[j.name])
            if j.type == "prismatic":
                motion = homogeneous(np.eye(3), j.axis * v)
            else:
                motion = homogeneous(axis_angle(j.axis, v), np.zeros(3))
            j = replace(j, type="fixed", origin=j.origin @ motion)
        joints.append(j)
    return KinematicTree(tree.name, list(tree.links.values()), joints, root=tree.root)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def write_identified(
    path: str | os.PathLike,
    ident: Identification,
    *,
    fixed_joints: dict[str, float] | None = None,
    metadata: dict | None = None,
) -> None:
    """Write ``ident`` (its model must come from the tree the file names) atomically: the file
    appears complete or not at all."""
    model = ident.model
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "complete": True,
        "robot": model.tree.name,
        "root": model.root,
        "fixed_joints": {k: float(v) for k, v in (fixed_joints or {}).items()},
        "joint_names": list(model.joint_names),
        "body_names": list(model.body_names),
        "r_m": np.asarray(ident.r, dtype=float).tolist(),
        "mu": [_finite_or_none(v) for v in ident.mu],
        "rank": int(ident.rank),
        "rank_used": int(ident.rank_used),
        "generic_rank": int(ident.generic_rank),
        "n_unknowns": int(ident.n_unknowns),
        "condition_number": _finite_or_none(ident.condition_number),
        "residual_rms_m": _finite_or_none(ident.residual_rms_m),
        "n_postures": int(ident.n_postures),
        "metadata": metadata or {},
    }
    write_json_atomic(path, doc)


def write_json_atomic(path: str | os.PathLike, doc: dict) -> None:
    """Write ``doc`` as JSON to ``path`` through a temporary file and a rename."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".sesc-", suffix=".json", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=1, allow_nan=False)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_identified(path: str | os.PathLike) -> dict:
    """The checked contents of an identified SESC file (raises SescInputError, one line)."""
    name = os.fspath(path)
    try:
        with open(name, encoding="utf-8") as f:
            doc = json.load(f)
    except OSError as exc:
        raise SescInputError(f"SESC file {name!r}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise SescInputError(f"SESC file {name!r}: not valid JSON ({exc.msg})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise SescInputError(f"SESC file {name!r}: not an identified SESC (format {FORMAT!r})")
    if doc.get("version") != VERSION:
        raise SescInputError(
            f"SESC file {name!r}: version {doc.get('version')!r}; accepted {VERSION}"
        )
    if doc.get("complete") is not True:
        raise SescInputError(
            f"SESC file {name!r}: a partial record (the identification did not finish); "
            "run the identification again"
        )
    for key in ("root", "joint_names", "body_names", "r_m", "mu", "fixed_joints"):
        if key not in doc:
            raise SescInputError(f"SESC file {name!r}: missing {key!r}")
    r = np.asarray(doc["r_m"], dtype=float)
    if r.ndim != 2 or r.shape != (len(doc["body_names"]), 3) or not np.all(np.isfinite(r)):
        raise SescInputError(
            f"SESC file {name!r}: r_m must be {len(doc['body_names'])} finite 3-vectors"
        )
    return doc


def load_identified(path: str | os.PathLike, urdf_path: str | os.PathLike) -> Sesc:
    """The SESC of ``path`` on the geometry of ``urdf_path``: the URDF re-rooted at the file's
    root, its held joints fixed, the identified r vectors in place of the URDF's masses."""
    doc = read_identified(path)
    name = os.fspath(path)
    tree = KinematicTree.from_urdf(urdf_path, root=doc["root"])
    try:
        tree = fixed_joints_tree(tree, doc["fixed_joints"])
    except SescInputError as exc:
        raise SescInputError(f"SESC file {name!r}: {exc}") from None
    model = Sesc(tree)
    if list(model.body_names) != list(doc["body_names"]) or list(model.joint_names) != list(
        doc["joint_names"]
    ):
        raise SescInputError(
            f"SESC file {name!r}: its bodies and joints do not match {os.fspath(urdf_path)!r} "
            f"(identified on robot {doc.get('robot')!r})"
        )
    mu = np.array([np.nan if v is None else float(v) for v in doc["mu"]])
    if mu.shape != (model.nb,):
        raise SescInputError(f"SESC file {name!r}: mu must have {model.nb} entries")
    return model.with_parameters(np.asarray(doc["r_m"], dtype=float), np.nan_to_num(mu, nan=0.0))
