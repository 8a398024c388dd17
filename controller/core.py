"""The controller's per-cycle computation, free of any bus: estimator + SESC + control law.

Inputs are SI sensor values (the node decodes frames into them); the output is the commanded
posture of the bus joints. Safety rules live here so they can be tested without a bus:
non-finite or missing encoder data holds the last command; an unhealthy estimator freezes the
slope; the output is always finite, inside the joint limits and within the rate limit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import estimator
import sesc
from controller import _kernels as K
from controller.law import ComProjectionLaw, LawConfig

VARIANTS = ("sesc-kf", "sesc-oracle", "sesc-flat", "none")

# Heartbeat states (documented in docs/protocol.md).
STATE_INIT, STATE_RUN, STATE_HOLD = 0, 1, 2
# Heartbeat flag bits.
FLAG_STALE_SENSORS = 1 << 0
FLAG_ESTIMATOR_UNHEALTHY = 1 << 1
FLAG_SLOPE_FROZEN = 1 << 2
FLAG_RATE_LIMITED = 1 << 3
FLAG_LIMIT_CLAMPED = 1 << 4
FLAG_BAD_INPUT = 1 << 5


@dataclass(frozen=True)
class CoreConfig:
    """What the controller needs to know about the robot and the run."""

    urdf_path: str
    bus_joints: tuple[str, ...]
    variant: str = "sesc-kf"
    law: LawConfig = LawConfig()
    #: The slope estimator's configuration (sesc-kf); None: its defaults.
    estimator: estimator.EstimatorConfig | None = None
    root_frame: str = "R_FOOT"
    left_foot: str = "L_FOOT"
    imu_frame: str = "CHEST"
    base_frame: str = "base_link"
    #: IMU position in the IMU frame's link (m); HOAP-3 [EST] value, see docs/hoap3.md.
    imu_offset_m: tuple[float, float, float] = (-0.035, 0.0, 0.09)
    dt_s: float = 0.001
    #: An identified SESC file (`hil identify`, sesc.load_identified): its r vectors replace
    #: the URDF's masses; the URDF still gives the geometry. None: the URDF's SESC.
    sesc_path: str | None = None
    #: The robot's posture at start (rad, by joint name): joints not on the bus stay there; the
    #: first command of bus joints continues from it if the encoders agree within
    #: ``start_tolerance_deg`` (else from the measured posture).
    fixed_posture_rad: tuple[tuple[str, float], ...] = ()
    start_tolerance_deg: float = 3.0
    #: Low-pass time constant (s) of the estimated slope rate used for the feed-forward. The
    #: estimator's rate carries the chest's own motion (servo response, gyro de-lagging,
    #: encoder steps); fed back fast it closes a loop through the servos. Measured: shorter is
    #: better nominally (in-process, default ramp, 20 s: CoM RMS 2.37 mm at 0.15 s, 1.78 at 0.08,
    #: 1.61 at 0.04; the oracle's 1.29) but under the soak's frozen gyro (its rate then moves
    #: opposite to the chest's own motion) 0.08 and 0.04 fell and 0.15 held (4.4 mm).
    ff_rate_tau_s: float = 0.15
    #: Low-pass time constant (s) of the estimated slope the law uses (0 = none), with a lead
    #: of tau times the filtered rate. Why: each accelerometer update of the filter moves the
    #: slope a little; a law tracking it at once steps the CoM velocity, the stiff servos turn
    #: that into a chest acceleration, the accelerometer reads it as tilt, and the next update
    #: moves the slope further (measured: the estimate ran away within 1 s, the robot fell).
    slope_tau_s: float = 0.1
    #: Clip of that rate (rad/s): the ramp profiles are limited to 60 deg/s.
    ff_rate_max_radps: float = 1.0
    #: Slew limit (rad/s^2) of that filtered rate: ramps accelerate slowly (the default one at
    #: 0.1 rad/s^2 peak), a spiking or stuck gyro does not.
    ff_rate_slew_radps2: float = 1.0
    #: Rocking detector (controller/_kernels.smooth_slope, docs/estimator.md "Rocking"): an
    #: estimated slope rate further than this (rad/s) from its own low-pass (``rock_tau_s``)
    #: while the accelerometer disagrees with the estimate (the estimator's window NIS above
    #: ``rock_accel_nis``) is the robot rocking on its soles, not the ramp; the feed-forward
    #: rate is then held for ``rock_hold_s`` after the last such cycle. 0: off.
    rock_rate_radps: float = float(np.radians(4.0))
    rock_hold_s: float = 0.4
    rock_tau_s: float = 0.15
    #: chi-square (2 dof) at 1 - 1e-9: the accelerometer far outside its noise.
    rock_accel_nis: float = 41.4
    #: While rocking (and ``rock_distrust_s`` after), the estimator's accelerometer noise is
    #: this (m/s^2; SlopeEstimator.distrust_accel): the rocking body's specific force is not
    #: gravity, and must neither drag the slope nor re-initialise it.
    rock_accel_sigma_mps2: float = 2.0
    rock_distrust_s: float = 0.2
    #: Anti-windup of the commanded posture (rad, 0 = off): before each law step, each joint's
    #: lead of the command over the measured posture is kept within this of its usual lead (a
    #: low-pass of it, ``cmd_lead_tau_s``: the servos' lag and static error, e.g. 1.5 deg on
    #: a loaded arm). While the commands do not reach the servos (a controller silence: the
    #: servos hold) the law would otherwise integrate its command away from the held posture,
    #: and the servos jump there when the commands come back: a kick that rocks the robot.
    cmd_lead_max_rad: float = float(np.radians(0.25))
    cmd_lead_tau_s: float = 0.15
    #: Longest sensor gap (s) the estimator integrates over (the elapsed time from the cycle
    #: numbers); a longer one is integrated as this long.
    max_gap_s: float = 1.0
    #: A first sensor cycle at or after this one means the controller joins a running robot
    #: (a restart): it starts from the measured posture and seeds the estimator with the slope
    #: that posture balances (see ``posture_slope``), instead of one accelerometer sample taken
    #: while the body may still rock (measured after a 0.1 s kill: 12 deg off).
    join_after_cycles: int = 100
    #: Std (rad) of that seed: a balanced robot's CoM is within ~5 mm of the target, ~1 deg.
    join_seed_sigma_rad: float = float(np.radians(1.5))
    #: After a join, the rocking detector starts afresh each cycle for this long (s) while the
    #: estimator's rate converges from 0 to the ramp's (~50 ms): it took that convergence for
    #: rocking and held the feed-forward at 0 for 0.4 s (a 100 ms kill on a ramp turning at
    #: 9 deg/s: 28 mm of CoM error, 14 mm with the settling, 9 mm with the true slope).
    join_settle_s: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "rock_rate_radps", "rock_hold_s", "rock_tau_s", "rock_accel_nis",
            "cmd_lead_max_rad", "cmd_lead_tau_s", "join_settle_s",
        ):  # fmt: skip
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"CoreConfig.{name}={v!r}: accepted a finite value >= 0")
        for name in ("max_gap_s", "rock_accel_sigma_mps2", "rock_distrust_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"CoreConfig.{name}={v!r}: accepted a finite value > 0")


@dataclass
class CycleResult:
    """One controller cycle: the command (bus joint order, rad) and what produced it."""

    cycle: int
    q_cmd_rad: np.ndarray
    state: int
    flags: int
    roll_est_rad: float = 0.0
    pitch_est_rad: float = 0.0
    target_xy_m: tuple[float, float] = (0.0, 0.0)
    com_xy_m: tuple[float, float] = (0.0, 0.0)


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def ramp_rotation(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """A0 = Rx(roll) @ Ry(pitch): the ramp's orientation relative to gravity."""
    return _rx(roll_rad) @ _ry(pitch_rad)


_EX = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # [e_x]x
_EY = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])  # [e_y]x


def ramp_rotation_rate(roll_rad: float, pitch_rad: float, roll_rate: float, pitch_rate: float):
    """dA0/dt (1/s) for A0 = Rx(roll) Ry(pitch): roll' Rx [ex]x Ry + pitch' Rx Ry [ey]x."""
    Rx, Ry = _rx(roll_rad), _ry(pitch_rad)
    return roll_rate * (Rx @ _EX @ Ry) + pitch_rate * (Rx @ Ry @ _EY)


class ControllerCore:
    """Estimator + SESC + law. ``slope_source`` (oracle only) returns (roll, pitch) in rad."""

    def __init__(
        self,
        config: CoreConfig,
        slope_source: Callable[[int], tuple[float, float] | None] | None = None,
    ) -> None:
        if config.variant not in VARIANTS:
            raise ValueError(f"controller {config.variant!r}: accepted are {', '.join(VARIANTS)}")
        if config.variant == "sesc-oracle" and slope_source is None:
            raise ValueError("controller 'sesc-oracle' needs a ground-truth slope source")
        self.cfg = config
        if config.sesc_path is None:
            tree = sesc.KinematicTree.from_urdf(config.urdf_path, root=config.root_frame)
            self.model = sesc.Sesc(tree)
        else:
            self.model = sesc.load_identified(config.sesc_path, config.urdf_path)
            tree = self.model.tree
            if self.model.root != config.root_frame:
                raise ValueError(
                    f"SESC file {config.sesc_path!r}: rooted at {self.model.root!r}; the "
                    f"controller needs {config.root_frame!r}"
                )
        names = list(self.model.joint_names)
        missing = [j for j in config.bus_joints if j not in names]
        if missing:
            where = config.urdf_path if config.sesc_path is None else config.sesc_path
            raise ValueError(f"bus joints {missing} are not movable joints of {where}")
        self.bus_idx = np.array([names.index(j) for j in config.bus_joints], dtype=np.intp)
        self.data = self.model.create_data()
        q0 = np.zeros(self.model.nq)
        sesc.forward_kinematics(self.model, self.data, q0)
        R_foot_base, _ = sesc.frame_placement(self.model, self.data, config.base_frame)
        # At q = 0 the base is upright and the soles flat, so this is the sole in the ramp frame.
        self.R_ramp_foot = R_foot_base.T.copy()
        self.imu_id = self.model.frame_id(config.imu_frame)
        self._imu_offset = np.asarray(config.imu_offset_m, dtype=float)
        self._pivot_foot = np.zeros(3)
        self.slope_source = slope_source
        self.estimator = (
            estimator.SlopeEstimator(config.estimator) if config.variant == "sesc-kf" else None
        )
        self.law: ComProjectionLaw | None = None
        #: The estimator's output of the last cycle (sesc-kf only), for recording.
        self.last_estimate = None
        self.q_full = q0.copy()
        # The posture the robot holds at start (all joints it names): the first command
        # continues from it, so the servos see no step (a step jerks the body and the IMU).
        self.q_start_full = q0.copy()
        for name, value in config.fixed_posture_rad:
            if name in names:
                self.q_start_full[names.index(name)] = value
                if name not in config.bus_joints:
                    self.q_full[names.index(name)] = value
        self.q_hold: np.ndarray | None = None
        #: True when the first cycle came after ``join_after_cycles`` (a restart).
        self.joined = False
        self._resync = False  # restart_law() was called
        self._settle_left_s = 0.0  # join settling left (CoreConfig.join_settle_s)
        self.A0 = np.eye(3)
        self.A0_rate = np.zeros((3, 3))
        self._eye3 = np.eye(3)
        self._rate_f = np.zeros(2)
        self._raw, self._rates = np.zeros(2), np.zeros(2)
        self._R_ramp_imu, self._p_ramp_imu = np.zeros((3, 3)), np.zeros(3)
        self._smooth_prm = np.zeros(K.N_SMOOTH)
        sp = self._smooth_prm
        sp[K.S_SLOPE_TAU], sp[K.S_FF_TAU] = config.slope_tau_s, config.ff_rate_tau_s
        sp[K.S_RATE_MAX], sp[K.S_LEAD_TAU] = config.ff_rate_max_radps, config.slope_tau_s
        sp[K.S_SLEW] = config.ff_rate_slew_radps2
        sp[K.S_ROCK_RATE], sp[K.S_ROCK_HOLD] = config.rock_rate_radps, config.rock_hold_s
        sp[K.S_ROCK_TAU], sp[K.S_ROCK_NIS] = config.rock_tau_s, config.rock_accel_nis
        self._det = np.zeros(K.N_DET)
        self._lead = np.zeros(len(config.bus_joints))
        self._lead_ref = np.zeros(len(config.bus_joints))
        self._lead_a = config.dt_s / (config.cmd_lead_tau_s + config.dt_s)
        #: True while the rocking detector holds the feed-forward rate (this cycle).
        self.rocking = False
        #: Cycles the detector held the feed-forward rate (total).
        self.n_rocking_cycles = 0
        #: Cycle number of the estimator's last step (None: none yet).
        self._est_cycle: int | None = None
        #: Elapsed time (s) the last estimator step integrated over.
        self.last_dt_s = config.dt_s
        self._slope_f: np.ndarray | None = None
        self.roll = self.pitch = 0.0
        #: The estimator's own output (the law uses a smoothed version, see slope_tau_s).
        self.est_roll = self.est_pitch = 0.0
        lo = np.asarray(tree.lower_rad, dtype=float)[self.bus_idx]
        hi = np.asarray(tree.upper_rad, dtype=float)[self.bus_idx]
        self.lo, self.hi = lo, hi
        self._warm_up()

    def _warm_up(self) -> None:
        """Run every compiled kernel once on throwaway state, so the first real cycle does not
        pay numba's compile (or cache load) time: seconds on a fresh checkout, during which a
        lockstep robot steps on without commands."""
        law = self._new_law(self.q_start_full)
        law.reset(self.q_start_full)
        law.step(self.q_start_full, np.eye(3), self.cfg.dt_s, A0_rate=np.zeros((3, 3)))
        z2, z33 = np.zeros(2), np.zeros((3, 3))
        K.smooth_slope(
            z2, z2.copy(), z2.copy(), z2.copy(), np.zeros(K.N_DET), self._smooth_prm,
            self.cfg.dt_s, 0.0, z33, z33.copy(),
        )  # fmt: skip
        K.imu_in_ramp(
            np.eye(3), np.zeros(3), self.R_ramp_foot, self._imu_offset, np.zeros(3), z33,
            np.zeros(3),
        )  # fmt: skip
        if self.estimator is not None:
            g = np.array([0.0, 0.0, 9.80665])
            est = estimator.SlopeEstimator(self.estimator.config)
            for _ in range(12):  # predict, accelerometer window and its update
                est.step(np.zeros(3), g, np.eye(3), self.cfg.dt_s, p_ramp_imu_m=np.zeros(3))

    def _slope(self, cycle: int, gyro, accel, flags: int) -> tuple[np.ndarray, int]:
        """A0 for this cycle; also sets ``self.A0_rate`` (dA0/dt, zero when frozen)."""
        v = self.cfg.variant
        if v == "sesc-flat" or v == "none":
            return self._eye3, flags
        if v == "sesc-oracle":
            got = self.slope_source(cycle)
            if got is not None:
                self.roll, self.pitch = got[0], got[1]
                self.est_roll, self.est_pitch = self.roll, self.pitch
                self.A0 = ramp_rotation(self.roll, self.pitch)
                self.A0_rate = (
                    ramp_rotation_rate(self.roll, self.pitch, got[2], got[3])
                    if len(got) >= 4
                    else np.zeros((3, 3))
                )
            else:
                flags |= FLAG_SLOPE_FROZEN
                self.A0_rate = np.zeros((3, 3))
            return self.A0, flags
        R_foot_imu, p_foot_chest = sesc.frame_placement(self.model, self.data, self.imu_id)
        # IMU orientation in the ramp frame, and its position from the ramp's tilt pivot (under
        # the centre of the feet, ramp frame): lets the filter remove the chest's lever-arm
        # acceleration.
        R_ramp_imu, p_ramp_imu = self._R_ramp_imu, self._p_ramp_imu
        K.imu_in_ramp(
            R_foot_imu, p_foot_chest, self.R_ramp_foot, self._imu_offset, self._pivot_foot,
            R_ramp_imu, p_ramp_imu,
        )  # fmt: skip
        dt = self._elapsed_s(cycle)
        # a sensor gap: all but the last cycle of it without samples (SlopeEstimator.predict)
        gap = dt - self.cfg.dt_s if dt > 1.5 * self.cfg.dt_s else 0.0
        est = self.estimator.step(gyro, accel, R_ramp_imu, dt, p_ramp_imu_m=p_ramp_imu, gap_s=gap)
        self.last_estimate = est
        if est.healthy:
            raw = self._raw
            raw[0], raw[1] = est.roll_rad, est.pitch_rad
            if self._slope_f is None:
                self._slope_f = raw.copy()
            rates = self._rates
            rates[0], rates[1] = est.roll_rate_radps, est.pitch_rate_radps
            self.est_roll, self.est_pitch = float(raw[0]), float(raw[1])
            if self._settle_left_s > 0.0:  # just joined: the estimator's rate converges
                self._settle_left_s -= dt
                self._det[:] = 0.0  # the rocking detector starts from the converged rate
            # Low-pass with lead (a first-order filter lags a ramp moving at rate v by tau v)
            self.roll, self.pitch, self.rocking = K.smooth_slope(
                raw, rates, self._slope_f, self._rate_f, self._det, self._smooth_prm, dt,
                self.estimator.window_nis, self.A0, self.A0_rate,
            )  # fmt: skip
            if self.rocking:
                self.n_rocking_cycles += 1
                self.estimator.distrust_accel(
                    self.cfg.rock_distrust_s, self.cfg.rock_accel_sigma_mps2
                )
        else:
            flags |= FLAG_ESTIMATOR_UNHEALTHY | FLAG_SLOPE_FROZEN
            self.A0_rate[:] = 0.0
        return self.A0, flags

    def _elapsed_s(self, cycle: int) -> float:
        """Time (s) since the estimator's last step, from the cycle numbers: one cycle
        normally, 31 after a 30 ms sensor gap; capped at ``max_gap_s``. A cycle number not
        after the last one (the robot restarted its count) counts as one cycle."""
        last, self._est_cycle = self._est_cycle, cycle
        if last is None or cycle <= last:
            return self.cfg.dt_s
        return min((cycle - last) * self.cfg.dt_s, max(self.cfg.max_gap_s, self.cfg.dt_s))

    def _new_law(self, q_ref_full: np.ndarray) -> ComProjectionLaw:
        """A law on the bus joints with ``q_ref_full`` (model order, rad) as posture reference."""
        return ComProjectionLaw(
            self.model,
            list(self.cfg.bus_joints),
            self.R_ramp_foot,
            q_ref_full,
            self.cfg.law,
            left_foot=self.cfg.left_foot,
        )

    def restart_law(self) -> None:
        """The robot holds its servos (ROBOT_STATUS servo_hold): the commands of late did not
        act, so the law's commanded posture is its own fiction. The next step starts the law
        again from the measured posture (the estimator goes on); a command that then reaches
        the robot continues from where the robot is instead of jumping to that fiction."""
        if self.law is not None:
            self._resync = True

    def _resync_law(self, q_meas: np.ndarray) -> None:
        """After a servo hold (restart_law): the same law (posture reference) and slope state,
        its commanded posture the measured one; ``self.q_full`` holds the measurement."""
        self.law.reset(self.q_full)
        self._lead_ref[:] = self.law.q_cmd_full[self.law.idx] - q_meas
        self.q_hold = np.clip(self.q_full[self.bus_idx], self.lo, self.hi)

    def _start_law(self, cycle: int, q_meas: np.ndarray) -> None:
        """(Re)start the law on the first valid cycle; ``self.q_full`` holds the measurement."""
        start = self.q_full.copy()
        self.law = self._new_law(self.q_full.copy())
        self.joined = cycle >= self.cfg.join_after_cycles
        q_known = self.q_start_full[self.bus_idx]
        near_known = np.max(np.abs(q_known - q_meas)) < np.radians(self.cfg.start_tolerance_deg)
        if near_known and not self.joined:
            start[self.bus_idx] = q_known
        self.law.reset(start)
        # the usual lead starts at the start posture's (the servos hold that posture)
        self._lead_ref[:] = self.law.q_cmd_full[self.law.idx] - q_meas
        self._pivot_foot = 0.5 * self.law.p_lf_des
        self.q_hold = np.clip(start[self.bus_idx], self.lo, self.hi)
        if self.joined and self.cfg.variant == "sesc-kf":
            roll, pitch = self.posture_slope(self.q_full)
            self.estimator.seed(roll, pitch, self.cfg.join_seed_sigma_rad)
            self._slope_f = np.array([roll, pitch])
            self._rate_f[:] = 0.0
            self._det[:] = 0.0
            self._settle_left_s = self.cfg.join_settle_s
            self.roll, self.pitch = self.est_roll, self.est_pitch = roll, pitch
            self.A0 = ramp_rotation(roll, pitch)

    def _anti_windup(self, q_meas: np.ndarray) -> np.ndarray:
        """Keep each joint's lead of the law's command over the measured posture within
        ``cmd_lead_max_rad`` of its usual lead (see CoreConfig), never moving the command by
        more than the rate limit from the previous one; writes the law's commanded posture
        back and returns it (bus order, rad)."""
        qc, idx, lead, ref = self.law.q_cmd_full, self.law.idx, self._lead, self._lead_ref
        d = self.cfg.cmd_lead_max_rad
        np.subtract(qc[idx], q_meas, out=lead)
        np.clip(lead, ref - d, ref + d, out=lead)
        q = q_meas + lead
        step = self.cfg.law.rate_limit_radps * self.cfg.dt_s
        np.clip(q, self.q_hold - step, self.q_hold + step, out=q)
        qc[idx] = q
        ref += self._lead_a * (q - q_meas - ref)
        return q

    def posture_slope(self, q_full_rad: np.ndarray) -> tuple[float, float]:
        """The ramp (roll, pitch) rad under which posture ``q_full_rad`` (model order) puts the
        CoM's gravity projection on the support centre (the midpoint of the soles).

        A balancing controller leaves the robot in such a posture, so a restarted controller
        can read the slope from the encoders: with d = R_ramp_foot (c - mid) (ramp frame) and
        A0 = Rx(roll) Ry(pitch), A0 d is vertical when d / |d| = (-sin p cos r, sin r, cos p cos r).
        """
        data = self.model.create_data()
        c = sesc.com(self.model, data, q_full_rad)  # foot frame (forward kinematics included)
        _, p_lf = sesc.frame_placement(self.model, data, self.cfg.left_foot)
        d = self.R_ramp_foot @ (c - 0.5 * p_lf)
        u = d / np.linalg.norm(d)
        lim = self.estimator.config.max_tilt_rad if self.estimator is not None else np.pi / 4
        roll = float(np.clip(np.arcsin(np.clip(u[1], -1.0, 1.0)), -lim, lim))
        pitch = float(np.clip(np.arctan2(-u[0], u[2]), -lim, lim))
        return roll, pitch

    def hold_command(self, cycle: int, flags: int) -> CycleResult:
        """The command to send when inputs are stale or invalid: hold the last one."""
        q = self.q_hold if self.q_hold is not None else np.zeros(self.bus_idx.size)
        return CycleResult(cycle, q.copy(), STATE_HOLD, flags, self.est_roll, self.est_pitch)

    def step(self, cycle: int, q_meas_rad, gyro_radps=None, accel_mps2=None) -> CycleResult:
        """One cycle from decoded SI sensor values (bus joint order). Never returns NaN."""
        flags = 0
        q_meas = np.asarray(q_meas_rad, dtype=float)
        if q_meas.shape != (self.bus_idx.size,) or not np.all(np.isfinite(q_meas)):
            return self.hold_command(cycle, flags | FLAG_BAD_INPUT)
        self.q_full[self.bus_idx] = q_meas
        if self.law is None:
            self._start_law(cycle, q_meas)
        elif self._resync:
            self._resync = False
            self._resync_law(q_meas)
        com_root = sesc.com(self.model, self.data, self.q_full)  # + forward kinematics
        A0, flags = self._slope(cycle, gyro_radps, accel_mps2, flags)
        if self.cfg.variant == "none":
            return CycleResult(cycle, self.q_hold.copy(), STATE_RUN, flags)
        out = self.law.step(
            self.q_full, A0, self.cfg.dt_s, A0_rate=self.A0_rate, com_root_m=com_root
        )
        if out.rate_limited:
            flags |= FLAG_RATE_LIMITED
        if out.limit_clamped:
            flags |= FLAG_LIMIT_CLAMPED
        q_law = out.q_cmd_rad
        if self.cfg.cmd_lead_max_rad > 0.0:
            q_law = self._anti_windup(q_meas)
        q_cmd = np.clip(q_law, self.lo, self.hi)
        if not np.all(np.isfinite(q_cmd)):
            return self.hold_command(cycle, flags | FLAG_BAD_INPUT)
        self.q_hold = q_cmd
        return CycleResult(
            cycle,
            q_cmd.copy(),
            STATE_RUN,
            flags,
            self.est_roll,
            self.est_pitch,
            (float(out.target_xy_m[0]), float(out.target_xy_m[1])),
            (float(out.com_xy_m[0]), float(out.com_xy_m[1])),
        )
