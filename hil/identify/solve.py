"""From measurements to eq. 14 rows, the identification and its held-out errors."""

from __future__ import annotations

import math

import numpy as np

import sesc
from hil.errors import UserError
from hil.identify.config import STATIC_DRIFT_M, IdentifyConfig, free_joints, identification_tree
from hil.identify.geometry import Geometry
from hil.identify.measure import Measurement

_OFFSET_SCALE = 1e-3


def gravity_directions(
    geo: Geometry, ms: list[Measurement], stance: list, level_stance
) -> tuple[np.ndarray, np.ndarray]:
    """Up directions (m, 3) in the root frame and the accelerometer offset (3,) m/s^2.

    Postures that share a stance (the soles on the same ramp pose: a tilt group of the plan)
    share one gravity vector in the root frame; each reading is a_i = R_imu_root(q_i) v + o.
    On the level stance v = s u0 with u0 the ramp normal (the soles on level ground). All of
    it is linear in (o, s, v per stance): one least-squares solve. The offset o is estimated
    when the data separate it from the gravity vectors (a level stance, or a stance whose
    postures turn the chest); what they do not separate is left out of it.
    """
    u0 = geo.R_ramp_foot.T @ np.array([0.0, 0.0, 1.0])
    others = sorted({s for s in stance if s != level_stance}, key=str)
    has_level = level_stance in stance
    col = {s: (4 if has_level else 3) + 3 * j for j, s in enumerate(others)}
    n_unk = (4 if has_level else 3) + 3 * len(others)
    A = np.zeros((3 * len(ms), n_unk))
    b = np.zeros(3 * len(ms))
    for i, (m, st) in enumerate(zip(ms, stance, strict=True)):
        M = geo.imu_rotation(m.q_rad).T  # root -> IMU
        rows = slice(3 * i, 3 * i + 3)
        A[rows, 0:3] = _OFFSET_SCALE * np.eye(3)
        if st == level_stance:
            A[rows, 3] = M @ u0
        else:
            A[rows, col[st] : col[st] + 3] = M
        b[rows] = m.accel_mps2
    # Minimum norm with the offset columns scaled down: what the data do not separate (the
    # offset along a stance's gravity; all of it without a level stance or chest motion) goes
    # to the gravity vectors, not to the offset.
    x = np.linalg.lstsq(A, b, rcond=1e-12)[0]
    x[:3] *= _OFFSET_SCALE
    ups = []
    for st in stance:
        if st == level_stance:
            ups.append(u0)
        else:
            v = x[col[st] : col[st] + 3]
            ups.append(v / np.linalg.norm(v))
    return np.array(ups), x[:3]


def equations(geo: Geometry, ms: list[Measurement], ups: np.ndarray):
    """(q (m, n) model order, A0 (m, 3, 3), measured projections (m, 2) m) of eq. 14."""
    q = np.array([geo.q_model(m.q_rad) for m in ms])
    rots = np.array([geo.base_rotation(u) for u in ups])
    proj = np.array(
        [(A @ geo.cop_root(m.q_rad, m.fsr_n))[:2] for m, A in zip(ms, rots, strict=True)]
    )
    return q, rots, proj


def minimum_postures(free: tuple[str, ...]) -> tuple[int, int, int]:
    """(training postures needed, identifiable combinations, bodies) of a joint selection."""
    from sesc.identify import generic_rank

    model = sesc.Sesc(identification_tree(free)[0])
    g = generic_rank(model)
    return math.ceil(g / 2), g, model.nb


def n_heldout(n: int, fraction: float) -> int:
    return max(2, int(round(fraction * n)))


def solve(cfg: IdentifyConfig, ms: list[Measurement], level_postures: int = 0) -> dict:
    """Identify from the measurements; returns the summary (and private '_' entries).

    Orchestrated: the postures of a tilt group share a stance, group 0 is level. External:
    each posture is its own stance; the first ``level_postures`` stand on level ground."""
    free = free_joints(cfg.joints)
    tree, held = identification_tree(free)
    geo = Geometry(tree)
    usable = [m for m in ms if m.static]
    rejected = [m.index for m in ms if not m.static]
    if len(usable) < 4:
        raise UserError(
            f"too few static postures: {len(usable)} of {len(ms)} settled (CoP drift <= "
            f"{STATIC_DRIFT_M * 1e3:g} mm); lengthen --settle or hold the ramp still"
        )
    if cfg.external:
        stance = ["level" if m.index < level_postures else m.index for m in usable]
    else:
        stance = [m.group for m in usable]
    level_stance = "level" if cfg.external else 0
    ups, offset = gravity_directions(geo, usable, stance, level_stance)
    n_level = sum(1 for st in stance if st == level_stance)
    q, rots, proj = equations(geo, usable, ups)
    spread = max(math.degrees(math.acos(min(1.0, float(a @ b)))) for a in ups for b in ups)
    if spread < 1.0:
        raise UserError(
            f"no tilt: the base's gravity direction varied by {spread:.2f} deg over the "
            "postures (the vertical components are unobservable); tilt the ramp by a few "
            "degrees between postures (--tilt-deg, or a moving ramp with --external)"
        )
    need, g_rank, nb = minimum_postures(free)
    h = n_heldout(len(usable), cfg.heldout_fraction)
    order = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(0x4E,))).permutation(
        len(usable)
    )
    held_i, train_i = np.sort(order[:h]), np.sort(order[h:])
    if len(train_i) < need:
        raise UserError(
            f"too few postures: {len(train_i)} for training ({len(usable)} static, {h} held "
            f"out); the identification needs at least {need} ({g_rank} identifiable "
            f"combinations, 2 equations per posture), about {math.ceil(1.5 * nb)} with noise"
        )
    try:
        if cfg.prior == "urdf":
            ident = sesc.identify(geo.model, q[train_i], rots[train_i], proj[train_i],
                                  prior=geo.model, rcond=cfg.rcond)  # fmt: skip
        else:
            ident = sesc.identify(geo.model, q[train_i], rots[train_i], proj[train_i])
    except sesc.IdentificationError as exc:
        raise UserError(str(exc)) from None

    def errors(model: sesc.Sesc, idx: np.ndarray) -> np.ndarray:
        pred = model.com(q[idx], base_rotation=rots[idx])[:, :2]
        return np.linalg.norm(pred - proj[idx], axis=1)

    e_id, e_urdf = errors(ident.model, held_i), errors(geo.model, held_i)
    e_id_train, e_urdf_train = errors(ident.model, train_i), errors(geo.model, train_i)

    def mm(x: np.ndarray, how: str) -> float:
        v = np.sqrt(np.mean(x**2)) if how == "rms" else np.max(x)
        return round(float(v) * 1e3, 4)

    return {
        "postures": len(usable),
        "measured": len(ms),
        "rejected": rejected,
        "n_train": int(len(train_i)),
        "n_heldout": int(h),
        "rank": int(ident.rank),
        "rank_used": int(ident.rank_used),
        "prior": cfg.prior,
        "generic_rank": int(ident.generic_rank),
        "n_unknowns": int(ident.n_unknowns),
        "condition_number": float(ident.condition_number),
        "residual_rms_mm": round(ident.residual_rms_m * 1e3, 4),
        "heldout_rms_mm": mm(e_id, "rms"),
        "heldout_max_mm": mm(e_id, "max"),
        "urdf_heldout_rms_mm": mm(e_urdf, "rms"),
        "urdf_heldout_max_mm": mm(e_urdf, "max"),
        "train_rms_mm": mm(e_id_train, "rms"),
        "urdf_train_rms_mm": mm(e_urdf_train, "rms"),
        "tilt_spread_deg": round(spread, 3),
        "accel_offset_mps2": offset.round(5).tolist(),
        "level_postures": n_level,
        "_ident": ident,
        "_held": held,
        "_urdf_model": geo.model,
        "_heldout_index": [usable[i].index for i in held_i],
        "_errors_mm": (e_id * 1e3, e_urdf * 1e3),
    }
