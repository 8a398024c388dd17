"""Sensor specifications and the filter configuration derived from them.

All figures SI: rad, rad/s, m/s^2, s. The derivation of Q and R is written in docs/estimator.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from scipy.stats import chi2

G_MPS2 = 9.80665
DEG = math.pi / 180.0


class EstimatorConfigError(ValueError):
    """A sensor specification or estimator configuration value is out of range."""


class EstimatorInputError(ValueError):
    """A call argument has the wrong shape or an unusable value (programming error)."""


def _check(name: str, value: float, lo: float, hi: float, lo_open: bool = False) -> None:
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise EstimatorConfigError(f"{name}={value!r}: accepted range is {bracket}{lo}, {hi}]")


@dataclass(frozen=True, slots=True)
class GyroSpec:
    """3-axis rate gyro (HOAP-3 chest IMU defaults).

    Model: y = LPF((1+scale) * w + bias) + white noise, quantised, saturated.
    """

    lsb_radps: float = 0.198 * DEG  # 3.4558e-3 rad/s per count
    full_scale_radps: float = 100.0 * DEG
    white_noise_counts: float = 1.5  # RMS per sample, added after the low-pass
    lpf_hz: float = 10.0  # first-order low-pass corner; 0 = none
    bias_sigma_radps: float = 0.5 * DEG  # turn-on bias, per axis
    bias_rw_radps_rsqrt_s: float = 2e-5  # bias random walk density
    scale_sigma: float = 0.005

    def __post_init__(self) -> None:
        _check("lsb_radps", self.lsb_radps, 0.0, 1.0, lo_open=True)
        _check("full_scale_radps", self.full_scale_radps, 0.0, 100.0, lo_open=True)
        _check("white_noise_counts", self.white_noise_counts, 0.0, 1e3)
        _check("lpf_hz", self.lpf_hz, 0.0, 1e6)
        _check("bias_sigma_radps", self.bias_sigma_radps, 0.0, 1.0)
        _check("bias_rw_radps_rsqrt_s", self.bias_rw_radps_rsqrt_s, 0.0, 1.0)
        _check("scale_sigma", self.scale_sigma, 0.0, 0.5)

    @property
    def sample_sigma_radps(self) -> float:
        """Per-sample white noise incl. quantisation (LSB^2/12), rad/s."""
        return math.sqrt((self.white_noise_counts * self.lsb_radps) ** 2 + self.lsb_radps**2 / 12)

    @property
    def lpf_tau_s(self) -> float:
        """Low-pass time constant (0 when there is no low-pass), s."""
        return 0.0 if self.lpf_hz == 0.0 else 1.0 / (2.0 * math.pi * self.lpf_hz)


@dataclass(frozen=True, slots=True)
class AccelSpec:
    """3-axis accelerometer (HOAP-3 chest IMU defaults, calibrated unit)."""

    lsb_mps2: float = 0.0127 * G_MPS2  # 0.12454 m/s^2 per count
    full_scale_mps2: float = 3.8 * G_MPS2
    white_noise_counts: float = 1.0
    lpf_hz: float = 125.0
    offset_sigma_mps2: float = 2e-3 * G_MPS2  # 2 mg per axis after calibration

    def __post_init__(self) -> None:
        _check("lsb_mps2", self.lsb_mps2, 0.0, 10.0, lo_open=True)
        _check("full_scale_mps2", self.full_scale_mps2, 1.5 * G_MPS2, 1e3)
        _check("white_noise_counts", self.white_noise_counts, 0.0, 1e3)
        _check("lpf_hz", self.lpf_hz, 0.0, 1e6)
        _check("offset_sigma_mps2", self.offset_sigma_mps2, 0.0, 5.0)

    @property
    def sample_sigma_mps2(self) -> float:
        """Per-sample white noise incl. quantisation, m/s^2."""
        return math.sqrt((self.white_noise_counts * self.lsb_mps2) ** 2 + self.lsb_mps2**2 / 12)


def stuck_run_for(white_noise_counts: float, p_false: float = 1e-12, longest: int = 50) -> int:
    """Run of bit-identical 3-axis samples that a gyro with this white noise (counts RMS per
    sample, independent samples) produces by chance with probability < p_false per sample:
    one axis repeats when the difference of two samples (std sqrt(2) sigma) rounds to 0,
    p1 = erf(0.25 / sigma). 0 (off) when the noise is too small for the run to stay short."""
    if white_noise_counts <= 0.0:
        return 0
    p3 = math.erf(0.25 / white_noise_counts) ** 3
    if p3 <= 0.0:
        return 2
    n = 1 + math.ceil(math.log(p_false) / math.log(p3))
    return n if n <= longest else 0


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Everything the SlopeEstimator needs. Build it with `from_sensor_spec`.

    Noise terms (derived): gyro_sigma_radps (per-sample white rate noise), gyro_scale_sigma,
    bias_rw_radps_rsqrt_s, accel_sigma_mps2 (per-sample white), accel_offset_sigma_mps2.
    Robustness terms (policy, not sensor): gates, counts, hold inflation.
    """

    dt_s: float = 1e-3
    gyro: GyroSpec = field(default_factory=GyroSpec)
    accel: AccelSpec = field(default_factory=AccelSpec)
    gyro_sigma_radps: float = GyroSpec().sample_sigma_radps
    gyro_lpf_tau_s: float = GyroSpec().lpf_tau_s
    accel_sigma_mps2: float = AccelSpec().sample_sigma_mps2
    init_bias_sigma_radps: float = 0.5 * DEG
    #: residual non-gravitational specific force not removed by the lever-arm model (not
    #: averaged by the window: correlated over seconds), m/s^2
    accel_dyn_sigma_mps2: float = 0.05
    #: accelerometer KF update every k-th cycle on the mean of the samples in between
    accel_update_every: int = 10
    #: | |f| - g | above this -> sample gated (robot or ramp accelerating), m/s^2
    accel_norm_gate_mps2: float = 4.0 * math.hypot(AccelSpec().sample_sigma_mps2, 0.05)
    #: NIS gate of the 2-D tilt innovation: windows above it are dropped. Off (inf) by
    #: default: the body's own motion (servo/contact oscillation, up to +-7 deg of apparent
    #: tilt on the PyBullet robot) is skewed, and dropping its large swings biases the mean
    #: and drags the bias estimate (docs/estimator.md, "PyBullet divergence").
    #: chi2.ppf(0.999, 2) = 13.8 suits a body that stays still between faults.
    nis_gate: float = math.inf
    #: windows whose NIS exceeds this count towards the persistent-innovation re-init
    #: (chi-square 2 dof, 1 - 1e-9: 41.4)
    nis_reinit_level: float = float(chi2.isf(1e-9, 2))
    #: this many consecutive windows above nis_reinit_level (or NIS-gated) -> re-initialise
    reinit_after_nis_gated: int = 100
    #: |roll| or |pitch| above this is physically impossible here: unhealthy + re-initialise
    max_tilt_rad: float = 45.0 * DEG
    #: cycles without a new gyro sample before `stale` is flagged
    stale_after: int = 20
    #: this many bit-identical consecutive gyro samples (all 3 axes) are a stuck gyro: its
    #: samples are then rejected (the last good ramp rates held, Q inflated) until it moves.
    #: A gyro with the spec's white noise repeats itself so by chance with probability
    #: < 1e-12 (from_sensor_spec derives it; 0: off, e.g. for a noiseless sensor).
    gyro_stuck_after: int = 7
    #: held-rate error assumed while the gyro is missing or rejected (inflates Q), rad/s
    hold_rate_sigma_radps: float = 10.0 * DEG
    #: held-rate error over a sensor gap (SlopeEstimator.predict gap_s), rad/s: the smoothed
    #: ramp rate of just before it, off by the ramp's acceleration over the gap (the default
    #: ramp: 0.1 rad/s^2 peak, 0.02 rad/s over 200 ms) plus its noise. Smaller than the hold
    #: of a missing gyro, on purpose: an inflated angle variance lets the first accelerometer
    #: samples after the gap, of a body the servos' restart has set rocking, pull the slope
    #: (measured: 3 deg off for 1.6 s after a 200 ms robot silence with the 10 deg/s hold).
    gap_rate_sigma_radps: float = 1.0 * DEG
    #: use the no-yaw ramp constraint as a pseudo-measurement of the third bias direction
    yaw_constraint: bool = True
    #: time constant of the first-order smoothing of the output rates, s
    rate_output_tau_s: float = GyroSpec().lpf_tau_s
    #: smoothing of the finite-difference IMU velocity/acceleration (lever-arm term), s
    lever_vel_tau_s: float = 0.01
    #: smoothing of the ramp rate and its derivative (lever-arm term), s
    lever_rate_tau_s: float = 0.05
    #: roll/pitch std above which the estimate is reported not healthy, rad
    healthy_std_rad: float = 2.0 * DEG

    def __post_init__(self) -> None:
        _check("dt_s", self.dt_s, 0.0, 1.0, lo_open=True)
        _check("gyro_sigma_radps", self.gyro_sigma_radps, 0.0, 10.0, lo_open=True)
        _check("gyro_lpf_tau_s", self.gyro_lpf_tau_s, 0.0, 10.0)
        _check("accel_sigma_mps2", self.accel_sigma_mps2, 0.0, 100.0, lo_open=True)
        _check("accel_dyn_sigma_mps2", self.accel_dyn_sigma_mps2, 0.0, 100.0)
        _check("init_bias_sigma_radps", self.init_bias_sigma_radps, 0.0, 1.0, lo_open=True)
        _check("accel_update_every", self.accel_update_every, 1, 10_000)
        _check("accel_norm_gate_mps2", self.accel_norm_gate_mps2, 0.0, 100.0, lo_open=True)
        if not (self.nis_gate > 0.0):  # inf accepted: no gate
            raise EstimatorConfigError(f"nis_gate={self.nis_gate!r}: accepted is > 0 (inf = off)")
        if not (self.nis_reinit_level > 0.0):
            raise EstimatorConfigError(
                f"nis_reinit_level={self.nis_reinit_level!r}: accepted is > 0 (inf = off)"
            )
        _check("max_tilt_rad", self.max_tilt_rad, 0.0, math.pi / 2, lo_open=True)
        _check("reinit_after_nis_gated", self.reinit_after_nis_gated, 1, 10**9)
        _check("stale_after", self.stale_after, 1, 10**9)
        _check("gyro_stuck_after", self.gyro_stuck_after, 0, 10**6)
        if not isinstance(self.gyro_stuck_after, int):
            raise EstimatorConfigError(
                f"gyro_stuck_after={self.gyro_stuck_after!r}: accepted is an int >= 0"
            )
        _check("hold_rate_sigma_radps", self.hold_rate_sigma_radps, 0.0, 100.0)
        _check("gap_rate_sigma_radps", self.gap_rate_sigma_radps, 0.0, 100.0)
        _check("rate_output_tau_s", self.rate_output_tau_s, 0.0, 100.0)
        _check("lever_vel_tau_s", self.lever_vel_tau_s, 0.0, 10.0)
        _check("lever_rate_tau_s", self.lever_rate_tau_s, 0.0, 10.0)
        _check("healthy_std_rad", self.healthy_std_rad, 0.0, math.pi, lo_open=True)
        if not isinstance(self.accel_update_every, int):
            raise EstimatorConfigError(
                f"accel_update_every={self.accel_update_every!r}: accepted is an int >= 1"
            )

    @classmethod
    def from_sensor_spec(
        cls,
        gyro: GyroSpec | None = None,
        accel: AccelSpec | None = None,
        dt_s: float = 1e-3,
        **overrides: object,
    ) -> EstimatorConfig:
        """Derive the noise model (Q, R inputs) from the sensor specifications.

        Q per step: angles (gyro_sigma^2 + (scale_sigma*|w|)^2) dt^2, biases rw^2 dt.
        R per accel window of m samples: accel_sigma^2 / (g^2 m) (roll), / cos^2(roll) (pitch).
        Gate on the accel norm: 4 sigmas of (per-sample noise, admitted dynamic acceleration).
        See docs/estimator.md.
        """
        g = gyro if gyro is not None else GyroSpec()
        a = accel if accel is not None else AccelSpec()
        dyn = float(overrides.get("accel_dyn_sigma_mps2", 0.05))  # type: ignore[arg-type]
        _check("dt_s", dt_s, 0.0, 1.0, lo_open=True)
        base = dict(
            dt_s=dt_s,
            gyro=g,
            accel=a,
            gyro_sigma_radps=g.sample_sigma_radps,
            gyro_lpf_tau_s=g.lpf_tau_s,
            accel_sigma_mps2=a.sample_sigma_mps2,
            init_bias_sigma_radps=max(g.bias_sigma_radps, 1e-6),
            accel_norm_gate_mps2=4.0 * math.hypot(a.sample_sigma_mps2, dyn),
            rate_output_tau_s=g.lpf_tau_s,
            gyro_stuck_after=stuck_run_for(g.white_noise_counts),
        )
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]

    def with_(self, **changes: object) -> EstimatorConfig:
        """Copy with some fields changed (validated)."""
        return replace(self, **changes)  # type: ignore[arg-type]
