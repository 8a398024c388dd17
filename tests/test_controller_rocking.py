"""The controller's rocking detector and the elapsed time after a sensor gap (issue 20, section 1).

The robot rocking on its soles (after a servo hold: docs/estimator.md, "Rocking") turns the
estimated slope rate into an oscillation no ramp makes; the feed-forward must then hold the
ramp's rate instead of feeding the rocking back. The compiled smoothing kernel is held to a
numpy reference; the detector is checked against the analytic ramp (never rocking) and against
an oscillation on top of it; the gap test against the analytic simulation's true slope.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import _kernels as K
from controller.core import ControllerCore, CoreConfig, ramp_rotation, ramp_rotation_rate
from estimator.simulate import SimConfig, simulate
from robot_emu import HOAP3_URDF
from robot_emu.hoap3 import BUS_JOINTS, DEFAULT_POSTURE_RAD
from robot_emu.ramp import DEFAULT_RAMP

DEG = math.pi / 180.0
Q0 = np.array([DEFAULT_POSTURE_RAD[j] for j in BUS_JOINTS])


def make(**kw) -> ControllerCore:
    return ControllerCore(
        CoreConfig(
            urdf_path=HOAP3_URDF,
            bus_joints=tuple(BUS_JOINTS),
            fixed_posture_rad=tuple(DEFAULT_POSTURE_RAD.items()),
            **kw,
        )
    )


class SmoothRef:
    """smooth_slope in plain numpy (its specification, written from the docstring)."""

    def __init__(self, cfg: CoreConfig) -> None:
        self.cfg = cfg
        self.slope_f = None
        self.rate_f = np.zeros(2)
        self.ref = None
        self.left = 0.0

    def step(self, raw, rates, dt, nis):
        c = self.cfg
        lim = c.ff_rate_max_radps
        r = np.clip(np.asarray(rates, float), -lim, lim)
        if self.slope_f is None:
            self.slope_f = np.asarray(raw, float).copy()
        if self.ref is None:
            self.ref = r.copy()
        off = float(np.max(np.abs(r - self.ref)))
        self.ref = self.ref + dt / (c.rock_tau_s + dt) * (r - self.ref)
        if c.rock_rate_radps > 0 and off > c.rock_rate_radps and nis > c.rock_accel_nis:
            self.left = c.rock_hold_s
        else:
            self.left = max(self.left - dt, 0.0)
        rocking = self.left > 0
        self.slope_f = self.slope_f + dt / (c.slope_tau_s + dt) * (np.asarray(raw) - self.slope_f)
        if not rocking:
            d = dt / (c.ff_rate_tau_s + dt) * (r - self.rate_f)
            slew = c.ff_rate_slew_radps2 * dt
            self.rate_f = self.rate_f + np.clip(d, -slew, slew)
        used = self.slope_f + c.slope_tau_s * self.rate_f
        A0 = ramp_rotation(*used)
        A0_rate = ramp_rotation_rate(*used, *self.rate_f)
        return used, rocking, A0, A0_rate


def _kernel_run(core: ControllerCore, raws, rates, dts, nis):
    slope_f = np.array(raws[0], dtype=float)
    rate_f, det = np.zeros(2), np.zeros(K.N_DET)
    A0, A0_rate = np.zeros((3, 3)), np.zeros((3, 3))
    out = []
    for raw, rate, dt, v in zip(raws, rates, dts, nis, strict=True):
        r, p, rocking = K.smooth_slope(
            np.asarray(raw, float), np.asarray(rate, float), slope_f, rate_f, det,
            core._smooth_prm, dt, float(v), A0, A0_rate,
        )  # fmt: skip
        out.append(((r, p), rocking, A0.copy(), A0_rate.copy(), rate_f.copy()))
    return out


def _oscillation(t, t0_s, t1_s, amp_radps, hz=2.0):
    """A rocking-like oscillation of the estimated pitch rate inside [t0, t1)."""
    on = (t >= t0_s) & (t < t1_s)
    return np.where(on, amp_radps * np.sin(2 * math.pi * hz * (t - t0_s)), 0.0)


def test_smooth_slope_kernel_matches_the_numpy_reference():
    core = make()
    rng = np.random.default_rng(3)
    n = 3000
    t = np.arange(n) * 1e-3
    rates = np.stack([0.1 * np.sin(t), 0.15 * np.cos(0.7 * t)], 1) + rng.normal(0, 0.01, (n, 2))
    rates[:, 1] += _oscillation(t, 1.0, 1.6, 0.4)  # rocking-like: the detector must act
    rates[2000:2005, 0] += 2.0  # a spike beyond the clip
    raws = np.cumsum(rates, 0) * 1e-3 + rng.normal(0, 1e-3, (n, 2))
    dts = np.full(n, 1e-3)
    dts[[500, 1500, 2500]] = (0.031, 0.2, 0.002)  # gaps: the elapsed time of those steps
    # the estimator's window NIS: none yet, small, the accelerometer disagreeing, gated
    nis = rng.choice([np.nan, 1.0, 5.0, 100.0, np.inf], n, p=[0.1, 0.4, 0.3, 0.1, 0.1])
    nis[1200:1300] = 1.0  # rocking-like rates the accelerometer agrees with: not rocking
    ref = SmoothRef(core.cfg)
    got = _kernel_run(core, raws, rates, dts, nis)
    n_rocking = 0
    for k in range(n):
        used, rocking, A0, A0_rate = ref.step(raws[k], rates[k], dts[k], nis[k])
        g_used, g_rocking, g_A0, g_A0_rate, _ = got[k]
        assert g_rocking == rocking, k
        np.testing.assert_allclose(g_used, used, atol=1e-12)
        np.testing.assert_allclose(g_A0, A0, atol=1e-12)
        np.testing.assert_allclose(g_A0_rate, A0_rate, atol=1e-12)
        n_rocking += rocking
    assert 500 < n_rocking < 1500


def test_the_default_ramp_never_looks_like_rocking():
    """The estimator's own output on the analytic +-15 deg ramp (default sensors, a 0.5 deg/s
    bias, seed 0): the detector stays quiet and the feed-forward follows the true rate."""
    core = make()
    sim = simulate(SimConfig(duration_s=20.0, gyro_bias0_radps=(0.5 * DEG,) * 3))
    from estimator import EstimatorConfig, SlopeEstimator

    est = SlopeEstimator(EstimatorConfig.from_sensor_spec())
    raws, rates, nis = [], [], []
    for k in range(sim.t_s.size):
        e = est.step(sim.gyro_radps[k], sim.accel_mps2[k], sim.R_ramp_imu[k], 1e-3,
                     p_ramp_imu_m=sim.p_ramp_imu_m[k])  # fmt: skip
        raws.append((e.roll_rad, e.pitch_rad))
        rates.append((e.roll_rate_radps, e.pitch_rate_radps))
        nis.append(est.window_nis)
    got = _kernel_run(core, raws, rates, np.full(len(raws), 1e-3), nis)
    warm = sim.t_s >= 2.0
    rocking = np.array([g[1] for g in got])
    assert not rocking[warm].any()
    # with a margin: the estimated rate never left its reference by 3/4 of the threshold
    # (measured: 2.4 deg/s during the 3 s ramp-in and bias convergence, 1.7 after; 4 deg/s)
    rates = np.asarray(rates)
    ref = rates[0].copy()
    worst = 0.0
    for k in range(rates.shape[0]):
        if warm[k]:
            worst = max(worst, float(np.max(np.abs(rates[k] - ref))))
        ref += 1e-3 / (core.cfg.rock_tau_s + 1e-3) * (rates[k] - ref)
    assert worst < 0.75 * core.cfg.rock_rate_radps, np.degrees(worst)


def test_the_true_default_ramp_rate_plus_rocking_is_detected_and_not_fed_forward():
    core = make()
    off = make(rock_rate_radps=0.0)
    t = np.arange(0, 14.0, 1e-3)
    _, _, rr, pr = DEFAULT_RAMP.evaluate(t)
    rock = _oscillation(t, 10.45, 11.45, 20 * DEG)  # +-20 deg/s at 2 Hz, for 1 s
    rates = np.stack([rr, pr + rock], 1)
    raws = np.cumsum(rates, 0) * 1e-3
    dts = np.full(t.size, 1e-3)
    # the accelerometer disagrees during the rocking (measured: window NIS 170-1070, or every
    # sample past the norm gate), agrees otherwise (measured: < 18 on the fastest ramps)
    nis = np.where((t >= 10.45) & (t < 11.45), 300.0, 3.0)
    on = _kernel_run(core, raws, rates, dts, nis)
    base = _kernel_run(off, raws, rates, dts, nis)
    agree = _kernel_run(core, raws, rates, dts, np.full(t.size, 3.0))
    assert not any(g[1] for g in agree)  # a ramp moving so (accelerometer agrees): no rocking
    rocking = np.array([g[1] for g in on])
    first = t[np.argmax(rocking)]
    assert not rocking[t < 10.45].any()
    assert 10.45 <= first <= 10.45 + 0.03  # within 30 ms of the rocking's start
    inside = (t >= first) & (t < 11.45)
    assert rocking[inside].all()
    last = t[np.nonzero(rocking)[0][-1]]
    # released once the reference (a 0.15 s low-pass) has let go and the hold has run out
    assert 11.45 <= last <= 11.45 + core.cfg.rock_hold_s + 0.2
    ff_on = np.array([g[4][1] for g in on])
    ff_off = np.array([g[4][1] for g in base])
    # held at the ramp's rate of the detection cycle (within 0.5 deg/s of the true one) ...
    k1 = int(np.argmax(rocking))
    assert abs(ff_on[k1] - pr[k1]) < 0.5 * DEG
    assert np.all(ff_on[inside] == ff_on[k1])
    # ... where without the detector the feed-forward swung with the rocking
    assert np.abs(ff_off - pr)[inside].max() > 5 * DEG


def _core_on_sim(core: ControllerCore, sim, gap: range, numbering_with_gap: bool):
    """Feed the core the analytic simulation's sensors at posture Q0, skipping ``gap``."""
    k_out = 0
    after = None
    for k in range(sim.t_s.size):
        if k in gap:
            continue
        cycle = k if numbering_with_gap else k_out
        core.step(cycle, Q0, sim.gyro_radps[k], sim.accel_mps2[k])
        k_out += 1
        if k == gap.stop:
            after = core.est_pitch
        if k == gap.start - 1:
            before = core.est_pitch
    return before, after


def test_the_estimator_integrates_the_elapsed_time_of_a_sensor_gap():
    """A 100 ms sensor gap during a 9.4 deg/s pitch: the first step after it integrates 101 ms
    (the cycle numbers), so the estimate moves with the true slope across the gap."""
    core = make()
    import sesc

    q = core.q_full.copy()
    q[core.bus_idx] = Q0
    sesc.forward_kinematics(core.model, core.data, q)
    R_foot_imu, _ = sesc.frame_placement(core.model, core.data, core.imu_id)
    R_mount = core.R_ramp_foot @ R_foot_imu
    cfg = SimConfig(
        duration_s=6.0, roll_amp_rad=0.0, pitch_amp_rad=15 * DEG, pitch_period_s=10.0,
        pitch_phase_rad=0.0, ramp_in_s=0.5, R_mount=tuple(map(tuple, R_mount)),
        gyro_bias0_radps=(0.0, 0.0, 0.0),
    )  # fmt: skip
    sim = simulate(cfg)
    k0 = int(round(5.0 / 1e-3))  # pitch rate -9.4 deg/s (cos at half the period)
    gap = range(k0, k0 + 100)
    assert abs(sim.pitch_rate_radps[k0]) > 9 * DEG
    true_change = sim.pitch_rad[gap.stop] - sim.pitch_rad[gap.start - 1]
    before, after = _core_on_sim(core, sim, gap, numbering_with_gap=True)
    assert core.last_dt_s == pytest.approx(1e-3)
    err = abs((after - before) - true_change)
    # the old behaviour (one 1 ms step for the 101 ms): the estimate misses 100 ms of motion
    old = make()
    b_old, a_old = _core_on_sim(old, sim, gap, numbering_with_gap=False)
    err_old = abs((a_old - b_old) - true_change)
    assert err < 0.1 * DEG, np.degrees(err)
    assert err_old > 0.6 * DEG, np.degrees(err_old)


def test_elapsed_time_is_capped_and_a_restarted_count_is_one_cycle():
    core = make(max_gap_s=0.5)
    assert core._elapsed_s(10) == pytest.approx(1e-3)
    assert core._elapsed_s(41) == pytest.approx(0.031)
    assert core._elapsed_s(5041) == pytest.approx(0.5)
    assert core._elapsed_s(3) == pytest.approx(1e-3)  # the robot restarted its cycle count


@pytest.mark.parametrize(
    "field, value",
    [("rock_rate_radps", -0.1), ("rock_hold_s", float("nan")), ("rock_tau_s", -1.0),
     ("max_gap_s", 0.0)],
)  # fmt: skip
def test_bad_detector_settings_are_refused_with_their_name(field, value):
    with pytest.raises(ValueError, match=field):
        make(**{field: value})


def _tilted_accel(core: ControllerCore, roll_rad: float) -> np.ndarray:
    """Specific force the chest IMU reads at posture Q0 on a still ramp rolled by roll_rad."""
    import sesc

    q = core.q_full.copy()
    q[core.bus_idx] = Q0
    sesc.forward_kinematics(core.model, core.data, q)
    R_foot_imu, _ = sesc.frame_placement(core.model, core.data, core.imu_id)
    R_world_imu = ramp_rotation(roll_rad, 0.0) @ core.R_ramp_foot @ R_foot_imu
    return R_world_imu.T @ np.array([0.0, 0.0, 9.80665])


def _frozen_robot(core: ControllerCore, n: int, follow_from: int | None = None):
    """The core on a 6 deg rolled ramp whose robot does not move (its servos hold) until
    ``follow_from``, then follows each command one cycle late; the commands' largest lead
    over the measured posture (rad) in each phase."""
    acc = _tilted_accel(core, 6 * DEG)
    q_meas = Q0.copy()
    leads, cmds = [], []
    for k in range(n):
        res = core.step(k, q_meas, np.zeros(3), acc)
        leads.append(float(np.max(np.abs(res.q_cmd_rad - q_meas))))
        cmds.append(res.q_cmd_rad.copy())
        if follow_from is not None and k >= follow_from:
            q_meas = res.q_cmd_rad.copy()
    return np.array(leads), np.array(cmds)


def test_anti_windup_keeps_the_command_near_a_robot_that_does_not_follow():
    """Servos holding (a controller silence seen from the robot): without the anti-windup the
    law integrates its command away from the held posture; with it the lead stays within the
    bound (0.25 deg above the usual lead, which starts at 0 here)."""
    on, off = make(), make(cmd_lead_max_rad=0.0)
    lead_on, _ = _frozen_robot(on, 600)
    lead_off, _ = _frozen_robot(off, 600)
    assert lead_off.max() > 4 * DEG  # the law wants to move several degrees
    bound = on.cfg.cmd_lead_max_rad * (1 + 600 * on._lead_a) + 1e-9  # the reference creeps
    assert lead_on.max() < 2.0 * DEG and lead_on.max() <= bound
    # the reference creeps at most at bound / tau: after 0.6 s far less than without
    assert lead_on[-1] < 0.5 * lead_off[-1]


def test_anti_windup_leaves_a_following_robot_alone():
    """A robot that follows each command one cycle late (the servos' usual lag): the commands
    are those of the law without the anti-windup, to the bit."""
    on, off = make(), make(cmd_lead_max_rad=0.0)
    _, cmd_on = _frozen_robot(on, 400, follow_from=0)
    _, cmd_off = _frozen_robot(off, 400, follow_from=0)
    np.testing.assert_array_equal(cmd_on, cmd_off)
