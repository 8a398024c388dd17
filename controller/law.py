"""The CoM-projection control law on the SESC (paper Fig. 11, with the slope of eq. 11).

Frames: the SESC is rooted at the right sole frame (``R_FOOT``). ``R_ramp_foot`` is the constant
rotation of that frame in the ramp frame (the feet are flat on the ramp), and ``A0`` the ramp's
rotation relative to gravity, so a point p in the foot frame is at ``A0 @ R_ramp_foot @ p`` in the
gravity frame (origin at the right sole centre, z up).

Each cycle the law solves three prioritised tasks on the commanded posture:
1. the left sole keeps its pose relative to the right sole (double support is a closed chain:
   the commanded posture must stay a consistent chain, so the legs never fight each other);
2. the gravity projection of the CoM tracks the target (damped least squares on the horizontal
   rows of the projected CoM Jacobian), in the null space of 1;
3. a posture task pulls towards the reference posture, in the null space of 1 and 2.
Joint limits (with a margin) are kept inside the hierarchy: a joint that would cross one is held
at it and the tasks are solved again without it (so the feet stay a closed chain and the other
joints take over the CoM task); the rate limit scales the whole step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import sesc
from controller import _kernels as K
from controller._kernels import prioritised_step
from sesc._kernels import ERRORS as _SESC_ERRORS


def sesc_error(code: int) -> str:
    return _SESC_ERRORS.get(code, f"sesc kernel error {code}")


@dataclass(frozen=True)
class LawConfig:
    """Gains and limits of the law. Rates in 1/s, angles in rad."""

    com_gain_per_s: float = 2.5
    #: Feed the slope's rate forward (the drift of the projection the moving ramp causes).
    feedforward: bool = True
    posture_gain_per_s: float = 0.5
    foot_gain_per_s: float = 50.0
    damping_m: float = 0.01
    rate_limit_radps: float = 2.0
    limit_margin_rad: float = float(np.deg2rad(2.0))
    #: A joint approaches its limit (with the margin) at most at distance / this (s): it slows
    #: down exponentially instead of stopping dead there (measured on classic at +-15 deg: the
    #: legs hitting their hip-roll limit at full speed jerked the chest, and the slope estimate
    #: jumped 3 deg). 0: straight onto the limit.
    limit_approach_s: float = 0.1
    max_com_error_m: float = 0.03
    #: "full3d" tracks both horizontal axes; "frontal" tracks only the lateral (y) axis.
    mode: str = "full3d"
    target_xy_m: tuple[float, float] | None = None


@dataclass
class LawOutput:
    """One cycle of the law: commanded joint positions (rad, controlled joints) and internals."""

    q_cmd_rad: np.ndarray
    target_xy_m: np.ndarray
    com_xy_m: np.ndarray
    error_xy_m: np.ndarray
    foot_error_m: float
    rate_limited: bool = False
    limit_clamped: bool = False


class ComProjectionLaw:
    """Prioritised damped-least-squares CoM projection law.

    ``model`` is a ``sesc.Sesc`` rooted at the right sole; ``controlled`` lists the model joint
    names the law may move (others keep ``q_full`` values). Call :meth:`reset` with the posture
    to hold, then :meth:`step` every cycle.
    """

    def __init__(
        self,
        model: sesc.Sesc,
        controlled: list[str],
        R_ramp_foot: np.ndarray,
        q_ref_full_rad: np.ndarray,
        config: LawConfig | None = None,
        left_foot: str = "L_FOOT",
    ) -> None:
        self.model = model
        self.cfg = config or LawConfig()
        if self.cfg.mode not in ("full3d", "frontal"):
            raise ValueError(f"law mode {self.cfg.mode!r}: accepted are 'full3d' and 'frontal'")
        names = list(model.joint_names)
        missing = [j for j in controlled if j not in names]
        if missing:
            raise ValueError(f"controlled joints {missing} are not in the model")
        self.idx = np.array([names.index(j) for j in controlled], dtype=np.intp)
        self.R_ramp_foot = np.asarray(R_ramp_foot, dtype=float)
        self.q_ref_full = np.asarray(q_ref_full_rad, dtype=float).copy()
        self.data = model.create_data()
        self.data_meas = model.create_data()
        self.lfoot = model.frame_id(left_foot)
        lo = np.asarray(model.tree.lower_rad, dtype=float)[self.idx]
        hi = np.asarray(model.tree.upper_rad, dtype=float)[self.idx]
        self.lo = lo + self.cfg.limit_margin_rad
        self.hi = hi - self.cfg.limit_margin_rad
        self.q_cmd_full = self.q_ref_full.copy()
        self._rows = np.array([0, 1] if self.cfg.mode == "full3d" else [1], dtype=np.intp)
        self.R_lf_des = np.eye(3)
        self.p_lf_des = np.zeros(3)
        # Compiled path (step): parameters, offsets and buffers prepared once.
        c = self.cfg
        self._prm = np.zeros(K.N_PARAMS)
        self._prm[K.P_COM_GAIN] = c.com_gain_per_s
        self._prm[K.P_FF] = 1.0 if c.feedforward else 0.0
        self._prm[K.P_POSTURE_GAIN] = c.posture_gain_per_s
        self._prm[K.P_FOOT_GAIN] = c.foot_gain_per_s
        self._prm[K.P_DAMPING] = c.damping_m
        self._prm[K.P_RATE_LIMIT] = c.rate_limit_radps
        self._prm[K.P_MAX_ERR] = c.max_com_error_m
        self._prm[K.P_LIMIT_TAU] = c.limit_approach_s
        if c.target_xy_m is not None:
            self._prm[K.P_TARGET_GIVEN] = 1.0
            self._prm[K.P_TX], self._prm[K.P_TY] = (float(v) for v in c.target_xy_m)
        lay = self.data.layout
        self._lay = np.array([lay["J"], lay["fR"], lay["fp"], lay["fJ"]], dtype=np.int64)
        self._out = np.zeros(K.N_OUT)
        self._zero33 = np.zeros((3, 3))

    @property
    def q_ref_full(self) -> np.ndarray:
        """Posture-task reference (model order, rad). Assign a new array to change it."""
        return self._q_ref_full

    @q_ref_full.setter
    def q_ref_full(self, q: np.ndarray) -> None:
        self._q_ref_full = np.asarray(q, dtype=float).copy()
        self._q_ref_c = np.ascontiguousarray(self._q_ref_full[self.idx])

    def reset(self, q_full_rad: np.ndarray) -> None:
        """Hold ``q_full_rad``: it becomes the commanded posture and fixes the foot-to-foot pose."""
        self.q_cmd_full = np.asarray(q_full_rad, dtype=float).copy()
        self.q_cmd_full[self.idx] = np.clip(self.q_cmd_full[self.idx], self.lo, self.hi)
        sesc.forward_kinematics(self.model, self.data, self.q_cmd_full)
        R, p = sesc.frame_placement(self.model, self.data, self.lfoot)
        self.R_lf_des = R.copy()
        self.p_lf_des = p.copy()

    def target_xy(self, A0: np.ndarray) -> np.ndarray:
        """Target CoM projection (m, gravity frame at the right sole): the support centre."""
        if self.cfg.target_xy_m is not None:
            return np.asarray(self.cfg.target_xy_m, dtype=float)
        mid = 0.5 * self.p_lf_des
        return (A0 @ (self.R_ramp_foot @ mid))[:2]

    def step(
        self,
        q_meas_full_rad: np.ndarray,
        A0: np.ndarray,
        dt_s: float,
        A0_rate: np.ndarray | None = None,
        com_root_m: np.ndarray | None = None,
    ) -> LawOutput:
        """One control cycle. ``q_meas_full_rad``: measured posture (model order, rad);
        ``A0_rate``: dA0/dt (1/s) for the feed-forward of the ramp's motion; ``com_root_m``:
        the measured posture's CoM in the root frame if the caller has it (saves a pass).

        One compiled call (controller._kernels.law_cycle); :meth:`step_reference` is the same
        law in numpy, kept as its readable specification (the tests hold them equal)."""
        if com_root_m is None:
            com_root_m = sesc.com(self.model, self.data_meas, q_meas_full_rad).copy()
        prm, out = self._prm, self._out
        prm[K.P_DT] = dt_s
        code = K.law_cycle(
            np.ascontiguousarray(com_root_m, dtype=float),
            self.q_cmd_full,
            np.ascontiguousarray(A0, dtype=float),
            self._zero33 if A0_rate is None else np.ascontiguousarray(A0_rate, dtype=float),
            self.R_ramp_foot,
            self.p_lf_des,
            self.R_lf_des,
            self.idx,
            self._rows,
            self._q_ref_c,
            self.model._mf,
            self.model._ff,
            self.data.buf,
            self._lay,
            self.lfoot,
            prm,
            self.lo,
            self.hi,
            out,
        )
        if code:  # only a non-finite commanded posture can get here; keep the last one
            raise ValueError(f"control law: {sesc_error(code)}")
        target = out[K.O_TARGET : K.O_TARGET + 2].copy()
        com_xy = out[K.O_COM : K.O_COM + 2].copy()
        return LawOutput(
            q_cmd_rad=self.q_cmd_full[self.idx],
            target_xy_m=target,
            com_xy_m=com_xy,
            error_xy_m=target - com_xy,
            foot_error_m=float(out[K.O_FOOT]),
            rate_limited=bool(out[K.O_RATE]),
            limit_clamped=bool(out[K.O_CLAMP]),
        )

    def step_reference(
        self,
        q_meas_full_rad: np.ndarray,
        A0: np.ndarray,
        dt_s: float,
        A0_rate: np.ndarray | None = None,
    ) -> LawOutput:
        """:meth:`step` in numpy (the specification of the compiled kernel)."""
        m, cfg, idx = self.model, self.cfg, self.idx
        G = A0 @ self.R_ramp_foot  # foot frame -> gravity frame
        # Measured CoM projection (closes the loop on the robot's real posture).
        com_meas = sesc.com(m, self.data_meas, q_meas_full_rad, base_rotation=G)
        com_xy = com_meas[:2].copy()
        target = self.target_xy(A0)
        err = target - com_xy
        n_err = float(np.linalg.norm(err))
        if n_err > cfg.max_com_error_m:
            err *= cfg.max_com_error_m / n_err
        # Feed-forward: with the posture frozen, the ramp's motion moves the error by
        # (dG/dt (p_mid - c))_xy; ask the CoM task for that velocity on top of the feedback.
        ff = np.zeros(2)
        if cfg.feedforward and A0_rate is not None:
            c_foot = self.R_ramp_foot.T @ (A0.T @ com_meas)
            ff = (A0_rate @ (self.R_ramp_foot @ (0.5 * self.p_lf_des - c_foot)))[:2]

        # Task Jacobians at the commanded posture (a consistent closed chain).
        q = self.q_cmd_full
        sesc.forward_kinematics(m, self.data, q)
        R_lf, p_lf = sesc.frame_placement(m, self.data, self.lfoot)
        J_foot = sesc.frame_jacobian(m, self.data, self.lfoot)
        J_com = sesc.com_jacobian(m, self.data, q)
        args = (J_foot, J_com, G, idx, self._rows, p_lf, R_lf, self.p_lf_des, self.R_lf_des)
        gains = (cfg.foot_gain_per_s, cfg.posture_gain_per_s, cfg.damping_m)
        v_task = cfg.com_gain_per_s * err + ff
        q_c, q_ref = q[idx].copy(), self.q_ref_full[idx]
        # Limits inside the hierarchy: a joint may approach a limit at most at distance / tau;
        # one that would go faster is held at that speed and the tasks are solved again with
        # the others (see _kernels.limited_step).
        free = np.ones(idx.size, dtype=bool)
        v_fixed = np.zeros(idx.size)
        v, foot_err = prioritised_step(*args, v_task, q_c, q_ref, *gains, free, v_fixed)
        tau = max(cfg.limit_approach_s, dt_s)
        for _ in range(idx.size):
            v_lo, v_hi = (self.lo - q_c) / tau, (self.hi - q_c) / tau
            over = np.where(free, np.maximum(v_lo - v, v - v_hi), 0.0)
            if not np.any(over > 0.0):
                break
            j = int(np.argmax(over))
            free[j] = False
            v_fixed[j] = v_lo[j] if v[j] < v_lo[j] else v_hi[j]
            v, foot_err = prioritised_step(*args, v_task, q_c, q_ref, *gains, free, v_fixed)
        # Rate limit: scale the whole step (its direction keeps the feet's closed chain).
        peak = float(np.max(np.abs(v))) * dt_s
        step_max = cfg.rate_limit_radps * dt_s
        rate_limited = peak > step_max
        q_new = q_c + v * dt_s * (step_max / peak if rate_limited else 1.0)
        clamped = bool(not free.all() or np.any((q_new < self.lo) | (q_new > self.hi)))
        q_new = np.clip(q_new, self.lo, self.hi)
        if not np.all(np.isfinite(q_new)):
            q_new = q[idx].copy()
        self.q_cmd_full[idx] = q_new
        return LawOutput(
            q_cmd_rad=q_new,
            target_xy_m=target,
            com_xy_m=com_xy,
            error_xy_m=target - com_xy,
            foot_error_m=float(foot_err),
            rate_limited=rate_limited,
            limit_clamped=clamped,
        )
