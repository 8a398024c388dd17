"""Kalman filter of the ground (ramp) slope from the chest gyro and accelerometer.

Gyro = control input of the prediction (de-lagged by inverting its known first-order low-pass);
accelerometer gravity direction = measurement (every `accel_update_every` cycles on the mean of
the accepted samples); the no-yaw ramp constraint = pseudo-measurement of the third bias
direction. Prediction and update are filterpy.kalman.predict / update on (7, 1) / (7, 7) arrays.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from scipy.stats import chi2

from estimator import _kernels as K
from estimator.config import EstimatorConfig, EstimatorInputError

N_X = 7
IDX_BIAS = slice(2, 5)


class SlopeEstimate(NamedTuple):
    """One estimator output (immutable record). Angles rad, rates rad/s, A0 = Rx(roll) @ Ry(pitch).

    A0 is the ramp orientation relative to gravity (world z up); bias_radps is the gyro bias in
    the IMU frame. Flags are about this cycle; counters are totals since construction (or
    reset). The arrays are fresh copies. A NamedTuple rather than a frozen dataclass: it is
    built every 1 ms cycle and costs 1 us instead of 5 us.
    """

    A0: np.ndarray
    roll_rad: float
    pitch_rad: float
    roll_rate_radps: float
    pitch_rate_radps: float
    roll_std_rad: float
    pitch_std_rad: float
    bias_radps: np.ndarray  # (3,) gyro bias, IMU frame
    healthy: bool
    accel_gated: bool
    stale: bool
    reinitialised: bool
    rejected_sample: bool
    n_rejected: int
    n_gated: int
    n_stale: int
    n_reinit: int


def _as_vec3(name: str, a: object) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (3,):
        raise EstimatorInputError(f"{name}: expected shape (3,), got {arr.shape}")
    return arr


def _as_mat3(name: str, a: object) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (3, 3):
        raise EstimatorInputError(f"{name}: expected shape (3, 3), got {arr.shape}")
    return arr


def _check_dt(dt_s: float) -> float:
    dt = float(dt_s)
    if not (math.isfinite(dt) and 0.0 < dt <= 1.0):
        raise EstimatorInputError(f"dt_s={dt_s!r}: accepted is a finite time step in (0, 1] s")
    return dt


class SlopeEstimator:
    """Ramp roll/pitch + gyro-bias Kalman filter (filterpy style API).

    est.predict(gyro_radps, R_ramp_imu, dt_s, omega_rel_imu_radps=None)
    est.update_accel(accel_mps2, R_ramp_imu, accel_kin_imu_mps2=None)
    est.step(gyro_radps, accel_mps2, R_ramp_imu, dt_s) -> SlopeEstimate

    Inputs: gyro (3,) rad/s and accel (3,) m/s^2 in the IMU frame, R_ramp_imu (3, 3) the IMU
    orientation in the ramp frame (from encoders + kinematics). `None` = no new sample this
    cycle. Non-finite, saturated or out-of-range samples are rejected and counted, never raise.
    """

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config if config is not None else EstimatorConfig.from_sensor_spec()
        c = self.config
        g = c.accel
        self._g = 9.80665
        self._params = np.zeros(16)
        p = self._params
        p[0] = c.gyro_lpf_tau_s
        p[1] = c.gyro.full_scale_radps - c.gyro.lsb_radps  # at or above: saturated
        p[2] = c.gyro_sigma_radps**2
        p[3] = c.gyro.scale_sigma**2
        p[4] = c.gyro.bias_rw_radps_rsqrt_s**2
        p[5] = c.hold_rate_sigma_radps**2
        p[6] = c.rate_output_tau_s
        p[7] = g.full_scale_mps2 - g.lsb_mps2
        p[8] = self._g
        p[9] = c.accel_norm_gate_mps2
        p[10] = c.lever_vel_tau_s
        p[11] = c.lever_rate_tau_s
        self._acc_var_1 = (c.accel_sigma_mps2 / self._g) ** 2  # one-sample tilt variance, rad^2
        self._off_var = (g.offset_sigma_mps2 / self._g) ** 2
        self._dyn_var = (c.accel_dyn_sigma_mps2 / self._g) ** 2
        # workspace (reused every cycle)
        self._Phi = np.eye(N_X)
        self._U = np.zeros((N_X, 1))
        self._Q = np.zeros((N_X, N_X))
        self._I = np.eye(N_X)
        self._xn, self._Pn = np.zeros((N_X, 1)), np.zeros((N_X, N_X))  # next x, P
        self.compiled = True
        """False: the filterpy predict / update functions themselves (the reference)."""
        self._x0 = np.zeros((N_X, 1))
        self._mem = np.zeros(24)
        self._Rp = np.eye(3)
        self._acc_c = np.zeros(6)
        self._Rmid = np.zeros((3, 3))
        self._acc_a = np.zeros(5)
        self._lk = np.zeros(17)
        self._kr = np.zeros(3)
        self._zero3 = np.zeros(3)
        self._g_prev = np.zeros(3)
        self.n_stuck = 0
        """Gyro samples rejected as stuck (``gyro_stuck_after`` bit-identical in a row)."""
        self._A0 = np.eye(3)
        # window measurement workspace: rows roll tilt, pitch tilt, yaw constraint
        self._z = np.zeros((3, 1))
        self._Hw = np.zeros((3, N_X))
        self._Rw = np.eye(3)
        self._wq = np.zeros(10)
        self._wq[0] = self._acc_var_1
        self._wq[1] = self._dyn_var
        self._wq[2] = c.gyro_sigma_radps**2
        self._wq[6] = c.nis_gate
        self._wq[7] = c.gyro.scale_sigma**2
        self._wq[8] = float(chi2.ppf(0.999, 1))
        self._wq[9] = self._dyn_var
        self.n_rejected = 0
        self.n_gated = 0
        self.n_stale = 0
        self.n_reinit = 0
        self.n_tilt_bound = 0
        self.reset()

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget everything; the next accepted accelerometer sample initialises the angles."""
        c = self.config
        self.x = np.zeros((N_X, 1))
        self.P = np.zeros((N_X, N_X))
        self.P[0, 0] = self.P[1, 1] = (math.pi / 2) ** 2
        for i in range(2, 5):
            self.P[i, i] = c.init_bias_sigma_radps**2
        self.P[5, 5] = self.P[6, 6] = max(self._off_var, 1e-12)
        self._mem[:] = 0.0
        self._acc_c[:] = 0.0
        self._acc_a[:] = 0.0
        self._lk[:] = 0.0
        self._initialised = False
        self._reinit_pending = True
        self._cycles_since_update = 0
        self._cov_due = False
        self._win_gated = 0
        self._start_window()
        self._missing_run = 0
        self._same_run = 0
        self._have_g = False
        self._nis_run = 0
        self._flag_gated = False
        self._flag_reinit = False
        self._flag_rejected = False
        self._last_nis = float("nan")
        self._window_nis = float("nan")
        self._good_x = self.x.copy()
        self._good_P = self.P.copy()
        self._distrust_s = self._distrust_left_s = 0.0
        self._distrust_var = self._dyn_var

    def seed(
        self,
        roll_rad: float,
        pitch_rad: float,
        sigma_rad: float,
        accel_distrust_s: float = 0.5,
        accel_distrust_sigma_mps2: float = 2.0,
    ) -> None:
        """Start from a prior slope instead of the first accelerometer sample.

        For a filter that starts while the body may still be moving (a controller restarted on
        a running robot): one accelerometer sample then carries the body's own acceleration
        (measured: 2.5 m/s^2 of rocking gave a 12 deg error). The angles start at the prior
        (rad, ramp roll and pitch) with std ``sigma_rad``; for ``accel_distrust_s`` of predicted
        time the accelerometer's dynamic noise is ``accel_distrust_sigma_mps2`` (falling back
        linearly to the configured one), so the gyro carries the estimate while the body settles.
        """
        lim = self.config.max_tilt_rad
        for name, v in (("roll_rad", roll_rad), ("pitch_rad", pitch_rad)):
            if not (math.isfinite(v) and abs(v) <= lim):
                raise ValueError(f"seed {name}={v!r}: accepted finite, |value| <= {lim:.4f} rad")
        if not (math.isfinite(sigma_rad) and 0.0 < sigma_rad <= math.pi):
            raise ValueError(f"seed sigma_rad={sigma_rad!r}: accepted 0 < sigma <= pi rad")
        if not (math.isfinite(accel_distrust_s) and accel_distrust_s >= 0.0):
            raise ValueError(f"seed accel_distrust_s={accel_distrust_s!r}: accepted >= 0 s")
        if not (math.isfinite(accel_distrust_sigma_mps2) and accel_distrust_sigma_mps2 > 0.0):
            raise ValueError(
                f"seed accel_distrust_sigma_mps2={accel_distrust_sigma_mps2!r}: accepted > 0"
            )
        self.reset()
        self.x[0, 0], self.x[1, 0] = float(roll_rad), float(pitch_rad)
        self.P[0, 0] = self.P[1, 1] = float(sigma_rad) ** 2
        self._initialised = True
        self._reinit_pending = False
        self._good_x = self.x.copy()
        self._good_P = self.P.copy()
        self._start_window()
        self._distrust_s = self._distrust_left_s = float(accel_distrust_s)
        self._distrust_var = max((accel_distrust_sigma_mps2 / self._g) ** 2, self._dyn_var)

    def _start_window(self) -> None:
        self._x0[:] = self.x
        self._Phi[:] = self._I
        self._U[:] = 0.0
        self._Q[:] = 0.0

    def _swap(self) -> None:
        """x, P <- the compiled step's outputs (fresh arrays: callers may keep the old ones)."""
        self.x, self._xn = self._xn, np.empty_like(self._xn)
        self.P, self._Pn = self._Pn, np.empty_like(self._Pn)

    def _propagate_cov(self) -> None:
        """filterpy predict over the window: x = Phi x0 + U, P = Phi P Phi^T + sum Q."""
        if self.compiled:  # filterpy's predict, compiled (held to it by the tests)
            K.kf_predict(self._x0, self.P, self._Phi, self._Q, self._U, self._xn, self._Pn)
            self._swap()
        else:
            self.x, self.P = kf_predict(self._x0, self.P, self._Phi, self._Q, self._U, self._I)
        self._start_window()
        self._cov_due = True

    @property
    def initialised(self) -> bool:
        """True once an accelerometer sample has set the angles."""
        return self._initialised

    @property
    def last_nis(self) -> float:
        """NIS of the last accelerometer tilt innovation (2 dof), nan if none yet."""
        return self._last_nis

    @property
    def window_nis(self) -> float:
        """How far the accelerometer disagreed with the gyro-propagated slope in the last
        update window: its NIS (2 dof) with the configured accelerometer noise (also while
        ``distrust_accel`` inflates the one in use), inf when the window rule dropped its
        samples (at least half failed the norm gate), nan when it had none (or before
        initialisation)."""
        return self._window_nis

    def distrust_accel(self, duration_s: float, sigma_mps2: float) -> None:
        """From now, the accelerometer's dynamic noise is ``sigma_mps2`` (m/s^2), falling back
        linearly to the configured one over ``duration_s`` of predicted time (a caller that
        knows the body is moving, e.g. rocking on its soles: its specific force then is not
        gravity, and a persistent innovation must not re-initialise the slope from it)."""
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"distrust_accel duration_s={duration_s!r}: accepted > 0 s")
        if not (math.isfinite(sigma_mps2) and sigma_mps2 > 0.0):
            raise ValueError(f"distrust_accel sigma_mps2={sigma_mps2!r}: accepted > 0 m/s^2")
        self._distrust_s = self._distrust_left_s = float(duration_s)
        self._distrust_var = max((sigma_mps2 / self._g) ** 2, self._dyn_var)

    # ---------------------------------------------------------------- predict
    def predict(
        self,
        gyro_radps: np.ndarray | None,
        R_ramp_imu: np.ndarray,
        dt_s: float,
        omega_rel_imu_radps: np.ndarray | None = None,
        gap_s: float = 0.0,
    ) -> None:
        """Propagate by dt_s with the gyro (rad/s, IMU frame) as the control input.

        The chest's own rotation relative to the ramp (omega_rel_imu_radps, IMU frame, or the
        finite difference of R_ramp_imu between calls) is removed. gyro None = no new sample:
        the last good ramp rate is held (Q inflated) and the stale counter runs.

        gap_s (s, of dt_s): a sensor gap, time before this sample without any (frames lost):
        the ramp is propagated over it at its last good rate (Q inflated as for a missing
        sample), and the gyro's de-lagging and trapezoid restart at this sample. Why: the
        chest's rate jumps when the servos stop or restart during a gap, so the mean of the
        gyro samples either side of it is not the chest's mean rate over it (measured: after a
        200 ms robot silence on a ramp turning at 9.4 deg/s, the gap's 1.9 deg of pitch read
        as -0.3 deg, and the robot's CoM error doubled).
        """
        dt = _check_dt(dt_s)
        R = _as_mat3("R_ramp_imu", R_ramp_imu)
        gap = float(gap_s)
        if not (math.isfinite(gap) and 0.0 <= gap < dt):
            raise EstimatorInputError(f"gap_s={gap_s!r}: accepted 0 <= gap_s < dt_s ({dt} s)")
        if gap > 0.0:
            # the window so far is before the gap: its accelerometer samples judge the state
            # of then, not the one propagated over the gap
            if self._cycles_since_update > 0 and self._initialised:
                self._propagate_cov()
                self._window_update()
            # held over the gap: the smoothed ramp rate, as for any missing or rejected gyro
            # sample (K.predict_prep; one cycle's rate carries the encoders' quantisation over
            # 1 ms: measured 1.3-14 deg/s on a 6.8 deg/s roll)
            prm = self._params
            prm[5] = self.config.gap_rate_sigma_radps**2
            K.predict_prep(
                self._zero3, False, R, self._zero3, False, gap, prm, self._mem,
                self._Rp, self.x, self._Phi, self._U, self._Q, self._acc_c, self._Rmid,
            )  # fmt: skip
            prm[5] = self.config.hold_rate_sigma_radps**2
            if self._distrust_left_s > 0.0:
                self._distrust_left_s = max(self._distrust_left_s - gap, 0.0)
            dt -= gap
        if gyro_radps is None:
            g = self._zero3
            present = False
        else:
            g = _as_vec3("gyro_radps", gyro_radps)
            present = True
        if omega_rel_imu_radps is None:
            w, w_given = self._zero3, False
        else:
            w = _as_vec3("omega_rel_imu_radps", omega_rel_imu_radps)
            w_given = bool(np.isfinite(w).all())
        stuck = False
        n_stuck = self.config.gyro_stuck_after
        if present and n_stuck > 0:
            p = self._g_prev
            same = self._have_g and g[0] == p[0] and g[1] == p[1] and g[2] == p[2]
            self._same_run = self._same_run + 1 if same else 1
            p[0], p[1], p[2] = g[0], g[1], g[2]
            self._have_g = True
            stuck = self._same_run >= n_stuck
        st = K.predict_prep(
            g, present and not stuck, R, w, w_given, dt, self._params, self._mem, self._Rp,
            self.x, self._Phi, self._U, self._Q, self._acc_c, self._Rmid,
        )  # fmt: skip
        if stuck:  # held like a rejected sample, not missing: the estimate stays healthy
            st = (st & ~K.GYRO_MISSING) | K.GYRO_REJECTED
            self.n_stuck += 1
        if st & (K.GYRO_REJECTED | K.R_INVALID):
            self.n_rejected += 1
            self._flag_rejected = True
        if st & K.GYRO_MISSING:
            self._missing_run += 1
            if self._missing_run >= self.config.stale_after:
                self.n_stale += 1
        else:
            self._missing_run = 0
        self._cycles_since_update += 1
        if self._distrust_left_s > 0.0:
            self._distrust_left_s = max(self._distrust_left_s - dt, 0.0)
        if gap > 0.0:
            self._mem[19] = dt + gap  # the lever-arm differences span the whole gap
        if self._cycles_since_update >= self.config.accel_update_every:
            self._propagate_cov()

    # ---------------------------------------------------------------- update
    def update_accel(
        self,
        accel_mps2: np.ndarray | None,
        R_ramp_imu: np.ndarray,
        accel_kin_imu_mps2: np.ndarray | None = None,
        p_ramp_imu_m: np.ndarray | None = None,
    ) -> bool:
        """Add an accelerometer sample (specific force, m/s^2, IMU frame). Returns accepted.

        accel_kin_imu_mps2: optional known non-gravitational acceleration of the IMU point
        (IMU frame, e.g. from the kinematic model), subtracted before use.
        p_ramp_imu_m: optional IMU position (m, ramp frame) relative to the ramp's tilt pivot
        (about the centre of the feet soles); the lever-arm acceleration of the ramp rotation
        and of the chest's own motion is then computed here and removed. Give it every cycle
        (also when accel_mps2 is None): it is differenced over each predicted dt.
        The KF update runs every `accel_update_every` predicted cycles on the window mean.
        """
        R = _as_mat3("R_ramp_imu", R_ramp_imu)
        accepted = False
        kr_given = False
        if p_ramp_imu_m is not None:
            # Every cycle, with or without an accelerometer sample: the finite differences of
            # the IMU position take the cycle's dt (a 250 Hz accelerometer on a 500 Hz cycle
            # would otherwise see positions 2 dt apart over one dt: 2x the velocity).
            pos = _as_vec3("p_ramp_imu_m", p_ramp_imu_m)
            kr_given = K.lever_accel(pos, True, self.x, self._params, self._mem, self._lk, self._kr)
        if accel_mps2 is not None:
            f = _as_vec3("accel_mps2", accel_mps2)
            if accel_kin_imu_mps2 is None:
                kin, kin_given = self._zero3, False
            else:
                kin, kin_given = _as_vec3("accel_kin_imu_mps2", accel_kin_imu_mps2), True
            code = K.accel_sample(
                f, R, kin, kin_given, self._kr, kr_given, self._params, self.x, self._acc_a
            )
            if code == K.ACC_REJECTED:
                self.n_rejected += 1
                self._flag_rejected = True
            elif code == K.ACC_GATED:
                self.n_gated += 1
                self._flag_gated = True
                self._win_gated += 1
            else:
                accepted = True
                lim = self.config.max_tilt_rad
                if self._reinit_pending and (
                    abs(self._acc_a[3]) <= lim and abs(self._acc_a[4]) <= lim
                ):
                    self._reinitialise()
        if self._cov_due:
            self._window_update()
        return accepted

    def _reinitialise(self) -> None:
        """Angles from the last accepted accelerometer sample, covariance from the spec."""
        c = self.config
        b = self.x[IDX_BIAS, 0].copy()
        # keep a plausible bias estimate (within 3 sigma of the turn-on prior), else restart at 0
        if not np.isfinite(b).all() or np.abs(b).max() > 3.0 * c.init_bias_sigma_radps:
            b[:] = 0.0
        roll, pitch = float(self._acc_a[3]), float(self._acc_a[4])
        self.x = np.zeros((N_X, 1))
        self.x[0, 0], self.x[1, 0] = roll, pitch
        self.x[IDX_BIAS, 0] = b
        self.P = np.zeros((N_X, N_X))
        cr2 = max(math.cos(roll) ** 2, 1e-3)
        so = self._off_var
        # measured tilt = angle + offset  ->  angle = tilt - offset
        r_1 = self._acc_var_1 + self._dyn_var
        for ia, io, r1 in ((0, 5, r_1), (1, 6, r_1 / cr2)):
            self.P[ia, ia] = r1 + so
            self.P[io, io] = max(so, 1e-12)
            self.P[ia, io] = self.P[io, ia] = -so
        for i in range(2, 5):
            self.P[i, i] = c.init_bias_sigma_radps**2
        self._acc_a[0:3] = 0.0
        self._acc_c[:] = 0.0
        self._cycles_since_update = 0
        self._cov_due = False
        self._start_window()
        self._nis_run = 0
        self._mem[6:10] = 0.0
        if self._initialised:
            self.n_reinit += 1
            self._flag_reinit = True
        self._initialised = True
        self._reinit_pending = False
        self._good_x = self.x.copy()
        self._good_P = self.P.copy()

    def _window_update(self) -> None:
        c = self.config
        self._cycles_since_update = 0
        self._cov_due = False
        q = self._wq
        q[1] = self._dyn_var
        if self._distrust_left_s > 0.0:  # after seed(): the body may still be moving
            q[1] += (self._distrust_var - self._dyn_var) * self._distrust_left_s / self._distrust_s
        q[3] = self._mem[10] if c.gyro_lpf_tau_s > 0 else 0.0
        q[4] = 1.0 if self._initialised else 0.0
        q[5] = 1.0 if (c.yaw_constraint and self._initialised) else 0.0
        dropped = self._win_gated > 0 and self._win_gated >= self._acc_a[2]
        if dropped:
            # at least half the window's samples failed the norm gate: the others are the
            # tails of the same disturbance (under the gate only by noise), drop them too
            self._acc_a[0:3] = 0.0
        self._win_gated = 0
        had_a = self._acc_a[2] > 0 and self._initialised
        nis, nis_cfg, use_a, use_c = K.window_measurement(
            self.x, self.P, self._acc_a, self._acc_c, q, self._z, self._Hw, self._Rw
        )
        if dropped and self._initialised:
            self._window_nis = math.inf
        elif had_a:
            self._window_nis = nis_cfg
        else:
            self._window_nis = math.nan
        if had_a:
            self._last_nis = nis
            if not use_a:
                self.n_gated += 1
                self._flag_gated = True
            if not use_a or not nis <= c.nis_reinit_level:
                self._nis_run += 1
                if self._nis_run >= c.reinit_after_nis_gated:
                    self._reinit_pending = True
            else:
                self._nis_run = 0
        if use_a or use_c:
            # z is a column vector and H is passed: filterpy keeps x (n, 1)
            if self.compiled:  # filterpy's update, compiled (held to it by the tests)
                K.kf_update(self.x, self.P, self._z, self._Rw, self._Hw, self._xn, self._Pn)
                self._swap()
            else:
                self.x, self.P = kf_update(self.x, self.P, self._z, self._Rw, self._Hw)
        self._acc_a[0:3] = 0.0
        self._acc_c[:] = 0.0
        self._check_health()
        self._start_window()

    def _check_health(self) -> None:
        self.P = 0.5 * (self.P + self.P.T)
        lim = self.config.max_tilt_rad
        if (
            bool(np.isfinite(self.x).all())
            and abs(self.x[0, 0]) <= lim
            and abs(self.x[1, 0]) <= lim
            and K.covariance_ok(self.P)
        ):
            self._good_x = self.x.copy()
            self._good_P = self.P.copy()
        else:
            # keep the last good estimate for the output; re-initialise from the accelerometer
            self.x = self._good_x.copy()
            self.P = self._good_P.copy()
            self._reinit_pending = True

    # ---------------------------------------------------------------- step/output
    def step(
        self,
        gyro_radps: np.ndarray | None,
        accel_mps2: np.ndarray | None,
        R_ramp_imu: np.ndarray,
        dt_s: float,
        omega_rel_imu_radps: np.ndarray | None = None,
        accel_kin_imu_mps2: np.ndarray | None = None,
        p_ramp_imu_m: np.ndarray | None = None,
        gap_s: float = 0.0,
    ) -> SlopeEstimate:
        """predict + update_accel + estimate (flags cover this call); gap_s: see predict."""
        self._flag_gated = self._flag_reinit = self._flag_rejected = False
        self.predict(gyro_radps, R_ramp_imu, dt_s, omega_rel_imu_radps, gap_s)
        self.update_accel(accel_mps2, R_ramp_imu, accel_kin_imu_mps2, p_ramp_imu_m)
        return self.estimate()

    def estimate(self) -> SlopeEstimate:
        """The current estimate. Never NaN: a non-finite state falls back to the last good one.

        The angle std is that of the last covariance propagation (at most
        `accel_update_every` cycles old).
        """
        ok, roll, pitch, s_r, s_p, rr, pr = K.output_values(self.x, self.P, self._mem, self._A0)
        lim = self.config.max_tilt_rad
        if ok and (abs(roll) > lim or abs(pitch) > lim):
            # physically impossible slope: the state ran away; never report it
            self.n_tilt_bound += 1
            ok = False
        if not ok:
            self.x = self._good_x.copy()
            self.P = self._good_P.copy()
            self._start_window()
            self._reinit_pending = True
            ok, roll, pitch, s_r, s_p, rr, pr = K.output_values(self.x, self.P, self._mem, self._A0)
        stale = self._missing_run >= self.config.stale_after
        hs = self.config.healthy_std_rad
        healthy = (
            self._initialised and not self._reinit_pending and not stale and s_r < hs and s_p < hs
        )
        return SlopeEstimate(
            self._A0.copy(),
            roll,
            pitch,
            rr,
            pr,
            s_r,
            s_p,
            self.x[IDX_BIAS, 0].copy(),
            healthy,
            self._flag_gated,
            stale,
            self._flag_reinit,
            self._flag_rejected,
            self.n_rejected,
            self.n_gated,
            self.n_stale,
            self.n_reinit,
        )
