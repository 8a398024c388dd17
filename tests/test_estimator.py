"""SlopeEstimator: static slopes, kinematics, bias, gating, rejection, stale, re-init, trap.

References: the analytic truth of estimator.simulate (independent of the filter), filterpy's own
KalmanFilter class for the trap, scipy for chi-square.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from estimator import (
    AccelSpec,
    EstimatorConfig,
    EstimatorConfigError,
    EstimatorInputError,
    GyroSpec,
    SlopeEstimate,
    SlopeEstimator,
)
from estimator.config import stuck_run_for
from estimator.rotations import a0_from_roll_pitch, rx, rz, tilt_from_specific_force
from estimator.simulate import SimConfig, run_filter, simulate

DEG = math.pi / 180
G = 9.80665
BIAS = (0.5 * DEG, -0.5 * DEG, 0.5 * DEG)
SPEC = AccelSpec()
OFFSET_TILT_SIGMA_RAD = SPEC.offset_sigma_mps2 / G


def _static(roll_deg: float, pitch_deg: float, seed: int, duration_s: float = 6.0, **kw):
    return simulate(
        SimConfig(
            seed=seed,
            duration_s=duration_s,
            roll_amp_rad=0.0,
            pitch_amp_rad=0.0,
            roll_offset_rad=roll_deg * DEG,
            pitch_offset_rad=pitch_deg * DEG,
            gyro_bias0_radps=BIAS,
            **kw,
        )
    )


def _offset_induced_tilt(d, k: int) -> np.ndarray:
    """Tilt error that the accelerometer offset alone causes at sample k (static, exact)."""
    R = d.R_ramp_imu[k]
    f = d.accel_true_mps2[k]
    t_true = np.array(tilt_from_specific_force(*(R @ f)))
    t_off = np.array(tilt_from_specific_force(*(R @ (f + d.accel_offset_mps2))))
    return t_off - t_true


@pytest.mark.parametrize(
    "roll_deg,pitch_deg,seed",
    [(0.0, 0.0, 11), (5.0, -3.0, 12), (20.0, 0.0, 13), (0.0, 20.0, 14), (-20.0, 15.0, 15)],
)
def test_static_slope_converges_to_truth(roll_deg, pitch_deg, seed):
    d = _static(roll_deg, pitch_deg, seed)
    est = SlopeEstimator()
    o = run_filter(est, d)
    k = d.t_s.shape[0] - 1
    err = np.array([o["roll"][k] - d.roll_rad[k], o["pitch"][k] - d.pitch_rad[k]])
    # the accelerometer offset is unobservable on a static chest: the rest must be tiny
    assert np.abs(err - _offset_induced_tilt(d, k)).max() < 0.05 * DEG
    # and the reported std covers the offset (consistent: within 3 sigma)
    std = np.array([o["roll_std"][k], o["pitch_std"][k]])
    assert np.all(std >= 0.9 * OFFSET_TILT_SIGMA_RAD)
    assert np.all(np.abs(err) < 3.0 * std)
    # converged within 2 s
    m = d.t_s >= 2.0
    e2 = np.r_[o["roll"][m] - d.roll_rad[m], o["pitch"][m] - d.pitch_rad[m]]
    assert np.abs(e2).max() < 0.6 * DEG
    e = est.estimate()
    assert e.healthy and not e.stale
    np.testing.assert_allclose(e.A0, a0_from_roll_pitch(e.roll_rad, e.pitch_rad), atol=1e-12)


def test_gyro_propagation_exact_with_tilted_mount_and_sway():
    """Noise-free 10 Hz low-passed gyro, general IMU mount, +-10 deg chest sway at 0.5 Hz,
    +-15 deg ramp: after an exact start, gyro-only propagation must stay on the truth
    (de-lag, removal of the chest's own rotation, mapping to roll/pitch rates)."""
    mount = tuple(map(tuple, rz(0.4) @ rx(-0.3)))
    gs = GyroSpec(
        white_noise_counts=0, lpf_hz=10.0, bias_sigma_radps=0, bias_rw_radps_rsqrt_s=0,
        scale_sigma=0, lsb_radps=1e-9,
    )  # fmt: skip
    d = simulate(
        SimConfig(seed=1, duration_s=8.0, sway_amp_rad=10 * DEG, R_mount=mount, gyro=gs,
                  gyro_bias0_radps=(0.0, 0.0, 0.0))
    )  # fmt: skip
    for use_omega in (False, True):
        est = SlopeEstimator(EstimatorConfig.from_sensor_spec(gs))
        f0 = d.R_world_imu[0].T @ np.array([0.0, 0.0, G])  # gravity only: exact start
        for k in range(d.t_s.shape[0]):
            w = d.omega_rel_imu_radps[k] if use_omega else None
            e = est.step(d.gyro_radps[k], f0 if k == 0 else None, d.R_ramp_imu[k], d.dt_s, w)
            if k % 500 == 0 or k == d.t_s.shape[0] - 1:
                assert abs(e.roll_rad - d.roll_rad[k]) < 0.005 * DEG
                assert abs(e.pitch_rad - d.pitch_rad[k]) < 0.005 * DEG
        # without the chest-rotation removal the error would be the sway itself
        assert np.abs(d.omega_rel_imu_radps).max() > 30 * DEG


def test_gyro_bias_estimated_on_moving_ramp():
    d = simulate(SimConfig(seed=21, duration_s=20.0, sway_amp_rad=10 * DEG, gyro_bias0_radps=BIAS))
    o = run_filter(SlopeEstimator(), d, use_lever=True)
    b_err = o["bias"][-1] - d.gyro_bias_radps[-1]
    # 0.5 deg/s turn-on bias on each axis: all three (incl. the ramp-normal one) to < 0.1 deg/s
    assert np.abs(b_err).max() < 0.1 * DEG
    assert np.abs(o["bias"][0] - d.gyro_bias_radps[0]).max() > 0.4 * DEG  # it did have to learn


def test_third_bias_axis_from_no_yaw_constraint_on_static_chest():
    d = _static(5.0, 5.0, seed=22, duration_s=10.0)
    on = run_filter(SlopeEstimator(), d)
    off = run_filter(SlopeEstimator(EstimatorConfig.from_sensor_spec(yaw_constraint=False)), d)
    # with the IMU aligned to the ramp, z is (almost) the ramp normal: accel cannot see it
    assert abs(on["bias"][-1, 2] - d.gyro_bias_radps[-1, 2]) < 0.05 * DEG
    assert abs(off["bias"][-1, 2] - d.gyro_bias_radps[-1, 2]) > 0.3 * DEG


def _moving(seed: int, duration_s: float = 12.0):
    return simulate(SimConfig(seed=seed, duration_s=duration_s, gyro_bias0_radps=BIAS))


def test_acceleration_transient_is_gated_and_estimate_unaffected():
    d = _moving(31)
    clean = run_filter(SlopeEstimator(), d)
    bumped = simulate(SimConfig(seed=31, duration_s=12.0, gyro_bias0_radps=BIAS))
    k0, k1 = 8000, 8300  # 0.3 s of a 4 m/s^2 horizontal push (world x) on the chest
    a_extra = np.array([4.0, 0.0, 0.0])
    bumped.accel_mps2[k0:k1] += np.einsum("nji,j->ni", bumped.R_world_imu[k0:k1], a_extra)
    est = SlopeEstimator()
    o = run_filter(est, bumped)
    # the few edge samples of the push (under the norm gate while the 125 Hz LPF rises) are
    # used (no NIS gate by default): ~0.06 deg
    assert np.abs(o["roll"] - clean["roll"]).max() < 0.1 * DEG
    assert np.abs(o["pitch"] - clean["pitch"]).max() < 0.1 * DEG
    assert est.n_gated >= 0.9 * (k1 - k0)
    assert est.n_reinit == 0


def test_norm_preserving_disturbance_is_caught_by_nis_gate():
    d = _moving(32)
    clean = run_filter(SlopeEstimator(), d)
    k0, k1 = 8000, 8200
    rot = rx(8 * DEG)  # gravity direction wrong by 8 deg, |f| unchanged: only NIS sees it
    d.accel_mps2[k0:k1] = d.accel_mps2[k0:k1] @ rot.T
    # the NIS gate is off by default (body motion on the robot); on for a still body
    est = SlopeEstimator(EstimatorConfig.from_sensor_spec(nis_gate=float(chi2.ppf(0.999, 2))))
    o = run_filter(est, d)
    assert np.abs(o["roll"] - clean["roll"]).max() < 0.1 * DEG
    assert est.n_gated >= 15  # windows of 10 samples
    assert est.n_reinit == 0


def test_bad_samples_rejected_and_counted():
    d = _moving(33, duration_s=8.0)
    clean = run_filter(SlopeEstimator(), d)
    bad_g = {3000: [np.nan, 0, 0], 3001: [0, np.inf, 0], 3002: [0, 0, 100 * DEG],
             3003: [-100 * DEG, 0, 0], 3004: [1e300, 0, 0]}  # fmt: skip
    bad_a = {4000: [np.nan, 0, G], 4001: [0, -np.inf, G], 4002: [3.8 * G, 0, 0],
             4003: [0, 0, -3.8 * G], 4004: [0, 0, 1e308]}  # fmt: skip
    for k, v in bad_g.items():
        d.gyro_radps[k] = v
    for k, v in bad_a.items():
        d.accel_mps2[k] = v
    est = SlopeEstimator()
    flags = []
    for k in range(d.t_s.shape[0]):
        e = est.step(d.gyro_radps[k], d.accel_mps2[k], d.R_ramp_imu[k], d.dt_s)
        flags.append(e.rejected_sample)
    assert est.n_rejected == len(bad_g) + len(bad_a)
    assert sorted(np.flatnonzero(flags)) == sorted([*bad_g, *bad_a])
    # a rejected gyro sample holds the last good rate: no visible effect on the angle
    assert abs(e.roll_rad - clean["roll"][-1]) < 0.02 * DEG
    assert abs(e.pitch_rad - clean["pitch"][-1]) < 0.02 * DEG


def test_stale_flag_after_n_missing_gyro_cycles_and_recovery():
    n_stale = 15
    est = SlopeEstimator(EstimatorConfig.from_sensor_spec(stale_after=n_stale))
    d = _static(3.0, -2.0, seed=34, duration_s=4.0)
    ks = range(d.t_s.shape[0])
    outs = []
    for k in ks:
        g = None if 2000 <= k < 2000 + 40 else d.gyro_radps[k]
        outs.append(est.step(g, d.accel_mps2[k], d.R_ramp_imu[k], d.dt_s))
    stale = np.array([o.stale for o in outs])
    assert not stale[: 2000 + n_stale - 1].any()
    assert stale[2000 + n_stale - 1 : 2040].all()
    assert not stale[2040:].any()
    assert not outs[2030].healthy and outs[-1].healthy
    assert outs[-1].n_stale == 40 - n_stale + 1
    assert abs(outs[-1].roll_rad - d.roll_rad[-1]) < 0.5 * DEG


def test_reinitialises_on_nan_covariance():
    d = _static(4.0, 4.0, seed=35, duration_s=3.0)
    est = SlopeEstimator()
    reinit_at = []
    for k in range(d.t_s.shape[0]):
        if k == 1500:
            est.P[0, 0] = np.nan
        e = est.step(d.gyro_radps[k], d.accel_mps2[k], d.R_ramp_imu[k], d.dt_s)
        assert math.isfinite(e.roll_rad) and math.isfinite(e.roll_std_rad)
        if e.reinitialised:
            reinit_at.append(k)
    assert len(reinit_at) == 1 and 1500 <= reinit_at[0] < 1500 + 25
    assert e.n_reinit == 1 and e.healthy
    assert abs(e.roll_rad - d.roll_rad[-1]) < 0.4 * DEG


def test_reinitialises_on_persistent_innovation():
    """Gravity direction jumps by 10 deg for good (|f| unchanged, gyro sees nothing): the NIS
    stays above nis_reinit_level, and after `reinit_after_nis_gated` windows the filter
    re-initialises (without a NIS gate: the windows are used, not dropped)."""
    d = _static(-6.0, 8.0, seed=36, duration_s=5.0)
    n_windows = 50
    est = SlopeEstimator(EstimatorConfig.from_sensor_spec(reinit_after_nis_gated=n_windows))
    rot = rx(10 * DEG)
    reinit_at = []
    for k in range(d.t_s.shape[0]):
        a = d.accel_mps2[k] if k < 2000 else rot @ d.accel_mps2[k]
        e = est.step(d.gyro_radps[k], a, d.R_ramp_imu[k], d.dt_s)
        if e.reinitialised:
            reinit_at.append(k)
    assert len(reinit_at) == 1
    assert 2000 + 10 * (n_windows - 1) <= reinit_at[0] <= 2000 + 10 * (n_windows + 2)
    assert e.n_gated <= 2  # norm-gated samples only: the NIS gate is off by default
    # after it, the estimate follows the (rotated) gravity direction again
    ref = tilt_from_specific_force(*(d.R_ramp_imu[-1] @ rot @ d.accel_true_mps2[-1]))
    assert abs(e.roll_rad - ref[0]) < 0.5 * DEG and abs(e.pitch_rad - ref[1]) < 0.5 * DEG
    assert abs(e.roll_rad - d.roll_rad[-1]) > 5 * DEG


def test_state_stays_column_vector_through_every_branch():
    """The filterpy 2.x trap: 1-D z with H passed turns x into a matrix. Guard every path."""
    d = _moving(37, duration_s=3.0)
    d.accel_mps2[1000:1100] *= 1.3  # norm gate
    d.accel_mps2[1500:1600] = d.accel_mps2[1500:1600] @ rx(0.2).T  # NIS gate
    d.gyro_radps[1700:1720] = np.nan
    est = SlopeEstimator(EstimatorConfig.from_sensor_spec(reinit_after_nis_gated=5))
    for k in range(d.t_s.shape[0]):
        g = None if 2000 <= k < 2050 else d.gyro_radps[k]
        est.step(g, d.accel_mps2[k], d.R_ramp_imu[k], d.dt_s)
        assert est.x.shape == (7, 1) and est.P.shape == (7, 7)
    assert est.n_gated > 0 and est.n_rejected > 0 and est.n_stale > 0 and est.n_reinit > 0


def test_filterpy_trap_is_real():
    """If filterpy stops having the trap this test tells us the guard above may be relaxed."""
    kf = KalmanFilter(dim_x=3, dim_z=2)
    H = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    kf.update(np.array([0.1, 0.2]), H=H)
    assert kf.x.shape != (3, 1)


def test_estimate_type_and_fields():
    est = SlopeEstimator()
    e = est.step(np.zeros(3), np.array([0.0, 0.0, G]), np.eye(3), 1e-3)
    assert isinstance(e, SlopeEstimate)
    assert e.bias_radps.shape == (3,) and e.A0.shape == (3, 3)
    e.bias_radps[0] = 99.0  # a copy: the filter is not affected
    assert est.x[2, 0] != 99.0
    with pytest.raises(AttributeError):
        e.roll_rad = 1.0  # immutable


def test_not_healthy_before_first_accel_sample():
    est = SlopeEstimator()
    e = est.step(np.zeros(3), None, np.eye(3), 1e-3)
    assert not e.healthy and not est.initialised
    e = est.step(np.zeros(3), np.array([0.0, G * math.sin(0.1), G * math.cos(0.1)]), np.eye(3),
                 1e-3)  # fmt: skip
    assert est.initialised and abs(e.roll_rad - 0.1) < 0.05


def test_bad_call_arguments_raise_one_line_errors():
    est = SlopeEstimator()
    with pytest.raises(EstimatorInputError, match="gyro_radps"):
        est.predict(np.zeros(4), np.eye(3), 1e-3)
    with pytest.raises(EstimatorInputError, match="R_ramp_imu"):
        est.predict(np.zeros(3), np.eye(4), 1e-3)
    for dt in (0.0, -1e-3, math.nan, math.inf, 2.0):
        with pytest.raises(EstimatorInputError, match="dt_s"):
            est.predict(np.zeros(3), np.eye(3), dt)
    with pytest.raises(EstimatorInputError, match="accel_mps2"):
        est.update_accel(np.zeros(2), np.eye(3))
    with pytest.raises(EstimatorInputError, match="p_ramp_imu_m"):
        est.update_accel(np.zeros(3), np.eye(3), p_ramp_imu_m=np.zeros(2))
    assert issubclass(EstimatorInputError, ValueError)


def test_non_rotation_R_is_rejected_not_raised():
    est = SlopeEstimator()
    a = np.array([0.0, 0.0, G])
    est.step(np.zeros(3), a, np.eye(3), 1e-3)
    e = est.step(np.zeros(3), a, 2.0 * np.eye(3), 1e-3)
    assert e.rejected_sample and e.n_rejected == 2  # the gyro's and the accel's use of it
    e = est.step(np.zeros(3), a, np.full((3, 3), np.nan), 1e-3)
    assert e.n_rejected == 4 and math.isfinite(e.roll_rad)


def test_config_from_sensor_spec_derivation_and_errors():
    g, a = GyroSpec(), AccelSpec()
    c = EstimatorConfig.from_sensor_spec(g, a, dt_s=1e-3)
    lsb = 0.198 * DEG
    assert c.gyro_sigma_radps == pytest.approx(math.sqrt((1.5 * lsb) ** 2 + lsb**2 / 12))
    assert c.gyro_lpf_tau_s == pytest.approx(1 / (2 * math.pi * 10))
    assert c.accel_sigma_mps2 == pytest.approx(math.sqrt(1 + 1 / 12) * 0.0127 * G)
    assert c.accel_norm_gate_mps2 == pytest.approx(4 * math.hypot(c.accel_sigma_mps2, 0.05))
    # a noisier gyro gives a larger Q input, an accel with no LPF keeps working
    c2 = EstimatorConfig.from_sensor_spec(GyroSpec(white_noise_counts=3.0), a)
    assert c2.gyro_sigma_radps > c.gyro_sigma_radps
    with pytest.raises(EstimatorConfigError, match="lpf_hz"):
        GyroSpec(lpf_hz=-1.0)
    with pytest.raises(EstimatorConfigError, match="white_noise_counts"):
        AccelSpec(white_noise_counts=math.nan)
    with pytest.raises(EstimatorConfigError, match="dt_s"):
        EstimatorConfig.from_sensor_spec(dt_s=0.0)
    with pytest.raises(EstimatorConfigError, match="accel_update_every"):
        EstimatorConfig.from_sensor_spec(accel_update_every=0)
    with pytest.raises(EstimatorConfigError, match="accel_update_every"):
        EstimatorConfig.from_sensor_spec(accel_update_every=2.5)
    with pytest.raises(EstimatorConfigError, match="stale_after"):
        EstimatorConfig.from_sensor_spec(stale_after=0)
    assert issubclass(EstimatorConfigError, ValueError)


def test_accel_update_every_cycle_matches_windowed():
    d = _moving(38, duration_s=8.0)
    m = d.t_s >= 2.0
    errs = []
    for every in (1, 10):
        o = run_filter(
            SlopeEstimator(EstimatorConfig.from_sensor_spec(accel_update_every=every)), d
        )
        errs.append(np.r_[o["roll"][m] - d.roll_rad[m], o["pitch"][m] - d.pitch_rad[m]])
    rms = [math.sqrt(np.mean(e**2)) for e in errs]
    assert abs(rms[0] - rms[1]) < 0.3 * rms[1]


def test_compiled_predict_and_update_equal_filterpy():
    """The compiled predict / update (estimator._kernels) against filterpy's own functions, on
    a moving ramp with sway, lever arm and a gated transient: same estimates to 1e-12."""
    d = simulate(SimConfig(seed=4, duration_s=3.0, sway_amp_rad=5 * DEG))
    ref = SlopeEstimator()
    ref.compiled = False
    fast = SlopeEstimator()
    assert fast.compiled
    a = run_filter(fast, d, use_omega_rel=True, use_lever=True)
    b = run_filter(ref, d, use_omega_rel=True, use_lever=True)
    for key in ("roll", "pitch", "roll_std", "pitch_std", "bias"):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-12, atol=1e-15, err_msg=key)
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-10, atol=1e-18)
    assert np.ptp(a["roll"][1000:]) > 1 * DEG  # the ramp moved: the filter worked


def test_window_nis_says_how_far_the_accelerometer_disagrees():
    """The controller's rocking detector reads it: small on a moving ramp, large for a wrong
    gravity direction, inf for a window whose samples failed the norm gate, nan before any."""
    d = _moving(33)
    k_rot, k_push = (8000, 8200), (9000, 9300)
    rot = rx(8 * DEG)  # gravity direction wrong by 8 deg, |f| unchanged
    d.accel_mps2[k_rot[0] : k_rot[1]] = d.accel_mps2[k_rot[0] : k_rot[1]] @ rot.T
    push = np.einsum("nji,j->ni", d.R_world_imu[k_push[0] : k_push[1]], np.array([4.0, 0, 0]))
    d.accel_mps2[k_push[0] : k_push[1]] += push
    est = SlopeEstimator()
    assert math.isnan(est.window_nis)
    nis = np.full(d.t_s.size, np.nan)
    for k in range(d.t_s.size):
        est.step(d.gyro_radps[k], d.accel_mps2[k], d.R_ramp_imu[k], 1e-3,
                 p_ramp_imu_m=d.p_ramp_imu_m[k])  # fmt: skip
        nis[k] = est.window_nis
    quiet = (d.t_s > 2.0) & (d.t_s < 7.9)
    assert np.all(np.isfinite(nis[quiet])) and np.percentile(nis[quiet], 99) < 20.0
    # chi2(2) at 1 - 1e-9 is 41.4: the rotated gravity is far beyond it ...
    assert np.median(nis[k_rot[0] + 20 : k_rot[1]]) > 100.0
    # ... and the push fails the norm gate: whole windows dropped
    assert np.isinf(nis[k_push[0] + 20 : k_push[1] - 20]).mean() > 0.9


def test_distrust_accel_keeps_a_rocking_body_from_dragging_the_slope():
    """A 1 s wrong gravity direction (8 deg, |f| kept: a rocking body's specific force): with
    distrust_accel renewed during it the estimate stays on the gyro (and no re-init), without
    it the accelerometer drags the slope; window_nis still says how far it disagrees."""
    d = _moving(34)
    clean = run_filter(SlopeEstimator(), d)
    k0, k1 = 6000, 7000
    d.accel_mps2[k0:k1] = d.accel_mps2[k0:k1] @ rx(8 * DEG).T
    errs, nis_in = {}, {}
    for distrust in (False, True):
        est = SlopeEstimator()
        roll = np.empty(d.t_s.size)
        nis = []
        for k in range(d.t_s.size):
            if distrust and k0 <= k < k1:
                est.distrust_accel(0.2, 2.0)
            e = est.step(d.gyro_radps[k], d.accel_mps2[k], d.R_ramp_imu[k], 1e-3,
                         p_ramp_imu_m=d.p_ramp_imu_m[k])  # fmt: skip
            roll[k] = e.roll_rad
            if k0 + 20 <= k < k1:
                nis.append(est.window_nis)
        errs[distrust] = np.abs(roll - clean["roll"])[k0 : k1 + 500].max()
        nis_in[distrust] = float(np.median(nis))
        if distrust:
            assert est.n_reinit == 0  # (without: 1 s of persistent innovation re-initialises)
    assert errs[True] < 0.25 * DEG, np.degrees(errs[True])
    assert errs[False] > 2.0 * DEG, np.degrees(errs[False])
    assert nis_in[True] > 100.0  # the configured noise: the disagreement stays visible
    for bad in ((0.0, 2.0), (0.2, -1.0), (math.nan, 2.0)):
        with pytest.raises(ValueError, match="distrust_accel"):
            SlopeEstimator().distrust_accel(*bad)


def test_a_stuck_gyro_is_rejected_and_the_ramp_rate_held():
    """The gyro frozen for 0.5 s (bit-identical counts) on the moving ramp while the chest
    sways (+-10 deg, 0.5 Hz): taken as the ramp rate, frozen samples minus the chest's own
    rotation run the estimate away; rejected after gyro_stuck_after samples, the last good ramp
    rate is held and the estimate stays on the truth. A noisy gyro is never taken as stuck."""
    d = simulate(SimConfig(seed=35, duration_s=12.0, gyro_bias0_radps=BIAS, sway_amp_rad=10 * DEG))
    k0, k1 = 8000, 8500
    d.gyro_radps[k0:k1] = d.gyro_radps[k0]
    errs = {}
    for n in (EstimatorConfig.from_sensor_spec().gyro_stuck_after, 0):
        est = SlopeEstimator(EstimatorConfig.from_sensor_spec(gyro_stuck_after=n))
        err = np.empty(d.t_s.size)
        healthy = np.empty(d.t_s.size, dtype=bool)
        stuck_seen = []
        for k in range(d.t_s.size):
            e = est.step(d.gyro_radps[k], d.accel_mps2[k], d.R_ramp_imu[k], 1e-3,
                         p_ramp_imu_m=d.p_ramp_imu_m[k])  # fmt: skip
            err[k] = math.hypot(e.roll_rad - d.roll_rad[k], e.pitch_rad - d.pitch_rad[k])
            healthy[k] = e.healthy
            stuck_seen.append(est.n_stuck)
        errs[n] = err[k0 : k1 + 200].max()
        assert healthy[k0:k1].all()  # held, not stale: the slope is not frozen
        if n:
            assert est.n_stuck == k1 - k0 - (n - 1)
            assert stuck_seen[k0 + n - 2] == 0 and stuck_seen[k0 + n - 1] == 1
    # measured: 0.34 deg (the same run without the freeze: 0.11), 5.8 deg without the rule
    assert errs[7] < 0.5 * DEG, np.degrees(errs[7])
    assert errs[0] > 10 * errs[7], np.degrees(errs[0])
    # the run that a gyro with this white noise repeats by chance with probability < 1e-12
    assert (stuck_run_for(1.5), stuck_run_for(1.0), stuck_run_for(0.0), stuck_run_for(0.2)) == (
        7,
        9,
        0,
        0,
    )


@pytest.mark.parametrize("bad", [-1, 2.5, float("nan")])
def test_bad_gyro_stuck_after_is_refused_with_its_name(bad):
    with pytest.raises(EstimatorConfigError, match="gyro_stuck_after"):
        EstimatorConfig.from_sensor_spec(gyro_stuck_after=bad)
