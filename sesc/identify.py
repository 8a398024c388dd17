"""Identification of the SESC vectors from CoM projections (paper VI.B, eq. 13-15).

Geometry is known, masses are not. In a neutrally stable (tip-over) posture the horizontal
projection of the CoM in the gravity frame is known; each posture i gives two equations linear
in the unknown r vectors:

    [A0_i sum_k R_k(q_i) r_k]_xy = projection_i - origin_i

(plus, for each prismatic joint j, the unknown mass fraction mu_j = M_sub(j) / M times the
known column [A0_i R_parent(j) X_j a_j q_ij]_xy). Stacking m postures gives eq. 14, solved by
least squares (eq. 15, numpy.linalg.lstsq, minimum norm).

Some components are unobservable (an r component along its joint axis merges with the
parent's; with no base tilt every vertical component is lost). The minimum-norm solution still
predicts the CoM exactly wherever the data constrain it, so the identified model is judged by
its predictions, not by its r vectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sesc.algorithms import forward_kinematics
from sesc.errors import IdentificationError
from sesc.model import MF_APAR, TYPE_PRISMATIC, Sesc
from sesc.tree import KinematicTree

_GENERIC_SEED = 20080101  # fixed: the generic rank is a property of the model, not of the data


@dataclass(frozen=True)
class Identification:
    """Result of `identify`.

    `r` (nb, 3) identified SESC vectors at q = 0 (m, body frames, minimum-norm), `mu` (nb,)
    identified mass fractions of prismatic bodies (NaN elsewhere), `rank` of the regressor,
    `generic_rank` (its rank for generic postures: the number of identifiable combinations),
    `n_unknowns`, `condition_number` (of the part used), `residual_rms_m` (fit residual
    per equation), `n_postures`, `model`: a Sesc with the identified parameters and the
    original geometry (same com / com_jacobian / frame API; total_mass is NaN: not identifiable),
    and `rank_used` (the singular directions kept by ``rcond``).
    """

    r: np.ndarray
    mu: np.ndarray
    rank: int
    generic_rank: int
    n_unknowns: int
    condition_number: float
    residual_rms_m: float
    n_postures: int
    model: Sesc
    #: Singular directions of the regressor the solution used (== rank unless ``rcond`` cut).
    rank_used: int = -1


def _prismatic_bodies(model: Sesc) -> list[int]:
    return [k for k in range(1, model.nb) if int(model._mi[k, 2]) == TYPE_PRISMATIC]


def regressor(model: Sesc, q_postures: np.ndarray, base_rotations: np.ndarray) -> np.ndarray:
    """The (2m, 3 nb + n_prismatic) matrix of eq. 14: rows x, y of posture 0, then posture 1..."""
    prism = _prismatic_bodies(model)
    m = q_postures.shape[0]
    out = np.zeros((2 * m, 3 * model.nb + len(prism)))
    data = model.create_data()
    for i in range(m):
        forward_kinematics(model, data, q_postures[i])
        a0 = base_rotations[i][:2]
        out[2 * i : 2 * i + 2, : 3 * model.nb] = np.einsum("ij,kjl->ikl", a0, data.R).reshape(2, -1)
        for c, k in enumerate(prism):
            par = int(model.parent[k])
            q = q_postures[i, int(model._mi[k, 1])]
            out[2 * i : 2 * i + 2, 3 * model.nb + c] = (
                a0 @ data.R[par] @ (model._mf[k, MF_APAR : MF_APAR + 3] * q)
            )
    return out


def _rank(s: np.ndarray, shape: tuple[int, int]) -> int:
    if s.size == 0 or s[0] == 0.0:
        return 0
    tol = s[0] * max(shape) * np.finfo(float).eps * 1e3
    return int(np.sum(s > tol))


def generic_rank(model: Sesc) -> int:
    """Rank of the regressor for random postures with random base rotations (seeded)."""
    rng = np.random.default_rng(_GENERIC_SEED)
    n_unknowns = 3 * model.nb + len(_prismatic_bodies(model))
    m = n_unknowns + 8
    lo = np.where(np.isfinite(model.lower_rad), model.lower_rad, -np.pi)
    hi = np.where(np.isfinite(model.upper_rad), model.upper_rad, np.pi)
    qs = rng.uniform(lo, hi, size=(m, model.nq))
    rots = _random_rotations(rng, m)
    a = regressor(model, qs, rots)
    return _rank(np.linalg.svd(a, compute_uv=False), a.shape)


def _random_rotations(rng: np.random.Generator, m: int) -> np.ndarray:
    quat = rng.normal(size=(m, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    w, x, y, z = quat.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _check_inputs(model, q_postures, base_rotations, projections_xy_m, origin_xy_m):
    q = np.asarray(q_postures, dtype=float)
    if q.ndim != 2 or q.shape[1] != model.nq:
        raise IdentificationError(f"q_postures: expected shape (m, {model.nq}), got {q.shape}")
    m = q.shape[0]
    rots = np.asarray(base_rotations, dtype=float)
    if rots.shape != (m, 3, 3):
        raise IdentificationError(f"base_rotations: expected shape ({m}, 3, 3), got {rots.shape}")
    err = np.abs(np.einsum("nij,nkj->nik", rots, rots) - np.eye(3)).max() if m else 0.0
    if err > 1e-6 or (m and np.any(np.linalg.det(rots) < 0)):
        raise IdentificationError("base_rotations: every entry must be a rotation matrix")
    proj = np.asarray(projections_xy_m, dtype=float)
    if proj.shape != (m, 2):
        raise IdentificationError(f"projections_xy_m: expected shape ({m}, 2), got {proj.shape}")
    if origin_xy_m is None:
        origin = np.zeros((m, 2))
    else:
        origin = np.asarray(origin_xy_m, dtype=float)
        if origin.shape not in ((2,), (m, 2)):
            raise IdentificationError(
                f"origin_xy_m: expected shape (2,) or ({m}, 2), got {origin.shape}"
            )
    for name, arr in (("q_postures", q), ("base_rotations", rots), ("projections_xy_m", proj)):
        if not np.all(np.isfinite(arr)):
            raise IdentificationError(f"{name}: contains a non-finite value")
    return q, rots, proj - origin


def identify(
    model_or_tree: Sesc | KinematicTree,
    q_postures: np.ndarray,
    base_rotations: np.ndarray,
    projections_xy_m: np.ndarray,
    *,
    origin_xy_m: np.ndarray | None = None,
    prior: Sesc | None = None,
    rcond: float | None = None,
) -> Identification:
    """Identify the SESC vectors from m postures (eq. 13-15).

    q_postures (m, n) joint values; base_rotations (m, 3, 3) rotation A0 of the root frame
    relative to the gravity frame (encoders + base tilt); projections_xy_m (m, 2) the measured
    horizontal CoM projection in the gravity frame; origin_xy_m (2,) or (m, 2) the horizontal
    position of the root origin in that frame (default 0). Only the geometry of the model is
    used. Raises IdentificationError for too few postures, no base tilt, or degenerate postures.

    Eq. 15's pseudo-inverse, optionally regularised: ``rcond`` drops the singular directions of
    the regressor below ``rcond`` times the largest (directions the postures barely excite,
    where noise would be amplified), and ``prior`` (a Sesc of the same tree, e.g. the URDF's)
    makes the solution the minimum-norm correction of its parameters, so what the postures do
    not determine keeps the prior's values instead of 0.
    """
    model = model_or_tree if isinstance(model_or_tree, Sesc) else Sesc(model_or_tree)
    q, rots, rhs = _check_inputs(model, q_postures, base_rotations, projections_xy_m, origin_xy_m)
    m = q.shape[0]
    n_prism = len(_prismatic_bodies(model))
    n_unknowns = 3 * model.nb + n_prism
    g_rank = generic_rank(model)
    need = math.ceil(g_rank / 2)
    advice = f"about {math.ceil(1.5 * model.nb)} (1.5 x the {model.nb} bodies) for noisy data"
    if m < need:
        raise IdentificationError(
            f"identification needs at least {need} postures ({g_rank} identifiable "
            f"combinations, 2 equations per posture; {advice}), got {m}"
        )
    horiz = rots[:, :2, :].reshape(-1, 3)
    sv = np.linalg.svd(horiz, compute_uv=False)
    if sv[-1] < 1e-3 * sv[0]:
        raise IdentificationError(
            "base_rotations: the base must tilt (all postures share one gravity direction, so "
            f"the vertical components are unobservable); use at least {need} postures with "
            "varied base tilt"
        )
    a = regressor(model, q, rots)
    x0 = np.zeros(a.shape[1])
    if prior is not None:
        if prior.nb != model.nb or prior.body_names != model.body_names:
            raise IdentificationError("prior: not a SESC of the same tree (bodies differ)")
        x0[: 3 * model.nb] = np.asarray(prior.r, dtype=float).reshape(-1)
        for c, k in enumerate(_prismatic_bodies(model)):
            x0[3 * model.nb + c] = prior.mass_fraction[k]
    if rcond is not None and not (math.isfinite(rcond) and 0.0 <= rcond < 1.0):
        raise IdentificationError(f"rcond {rcond!r}: accepted 0 <= rcond < 1")
    b = rhs.reshape(-1) - a @ x0
    dx, _, _, s = np.linalg.lstsq(a, b, rcond=rcond)
    x = x0 + dx
    rank = _rank(s, a.shape)
    if rank < g_rank:
        raise IdentificationError(
            f"degenerate postures: regressor rank {rank} < {g_rank} identifiable combinations; "
            f"vary the joints and the base tilt more ({advice})"
        )
    used = rank if rcond is None else min(rank, int(np.sum(s > rcond * s[0])))
    residual = a @ x - rhs.reshape(-1)
    r = x[: 3 * model.nb].reshape(model.nb, 3)
    mu = np.full(model.nb, np.nan)
    for c, k in enumerate(_prismatic_bodies(model)):
        mu[k] = x[3 * model.nb + c]
    identified = model.with_parameters(r, np.nan_to_num(mu, nan=0.0))
    return Identification(
        r=r,
        mu=mu,
        rank=rank,
        generic_rank=g_rank,
        n_unknowns=n_unknowns,
        condition_number=float(s[0] / s[used - 1]),
        residual_rms_m=float(np.sqrt(np.mean(residual**2))),
        n_postures=m,
        model=identified,
        rank_used=used,
    )
