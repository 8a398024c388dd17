"""A sensor gap on a moving ramp (issue 20: the sweep's 200 ms robot silences).

Against the simulator's truth: PyBullet's ramp under the robot, in process (bench/closed_loop.py,
the soak's robot silence). During the gap the servos hold and the chest turns with the ramp; the
gyro's rate jumps. Before the fix the estimator averaged the gyro samples either side of the gap
(minus the joints' rotation over it): the 1.9 deg the ramp turned read as -0.3 deg, and the
first accelerometer window after the gap (9 of its 10 samples from before it) pulled the slope
back further.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from closed_loop_util import closed_loop

from estimator import EstimatorConfig, EstimatorInputError, SlopeEstimator
from hil.robustness import ramp_csv


@pytest.mark.slow
def test_the_slope_after_a_200_ms_robot_silence_on_a_turning_ramp_matches_the_truth(tmp_path):
    ramp = tmp_path / "ramp.csv"
    ramp_csv(35.5, str(ramp), end_s=8.33)  # the sweep's cell: pitch at 9.4 deg/s at 6 s
    err: dict[int, tuple[float, float]] = {}

    def on_cycle(k, core, res, truth, gyro, accel):
        if res is not None and k >= 5990:
            err[k] = (
                math.degrees(res.roll_est_rad - truth.ramp_roll_rad),
                math.degrees(res.pitch_est_rad - truth.ramp_pitch_rad),
            )

    out = closed_loop().run(
        {}, 6.6, ramp=f"csv:{ramp}", delay=1, on_cycle=on_cycle,
        faults=(("robot_silence", 6.0, 0.2),),
    )  # fmt: skip
    assert not out["fell"]
    assert not any(5999 < k < 6200 for k in err)  # the silence: no sensors, no step
    first = min(k for k in err if k >= 6200)
    # the ramp turned 1.9 deg in pitch and 1.4 deg in roll during the gap
    assert max(abs(v) for v in err[first]) < 0.3, err[first]  # before the fix: 2.4 deg
    after = np.array([err[k] for k in err if k >= first])
    assert np.abs(after).max() < 1.0, np.abs(after).max(axis=0)  # before: 2.4, and 3 with the
    # rate fix alone (the accelerometer of the rocking body pulled an inflated variance)


def test_gap_s_is_checked_and_named():
    est = SlopeEstimator(EstimatorConfig.from_sensor_spec())
    R = np.eye(3)
    for bad in (-0.001, 0.2, math.nan):
        with pytest.raises(EstimatorInputError, match="gap_s"):
            est.predict(np.zeros(3), R, 0.2, gap_s=bad)


def test_no_gap_is_the_plain_step_bit_for_bit():
    rng = np.random.default_rng(3)
    a, b = (SlopeEstimator(EstimatorConfig.from_sensor_spec()) for _ in range(2))
    R = np.eye(3)
    for _ in range(300):
        g, f = rng.normal(0, 0.01, 3), np.array([0.0, 0.0, 9.80665]) + rng.normal(0, 0.05, 3)
        ea = a.step(g, f, R, 1e-3)
        eb = b.step(g, f, R, 1e-3, gap_s=0.0)
        assert (ea.roll_rad, ea.pitch_rad) == (eb.roll_rad, eb.pitch_rad)


@pytest.mark.slow
def test_a_frozen_gyro_on_a_turning_ramp_holds_the_smoothed_rate(tmp_path):
    """The sweep's worst frozen-gyro cell (500 ms at phase 20.5 s) and the 1 h soak's slope
    error: the rejected gyro's held ramp rate was one cycle's sample, which carries the
    encoders' quantisation over 1 ms (7 deg/s off here); the rocking detector then distrusted
    the accelerometer for the whole freeze and the slope drifted 4 deg (CoM 24.7 mm)."""
    ramp = tmp_path / "ramp.csv"
    ramp_csv(20.5, str(ramp), end_s=8.8)
    err: list[float] = []

    def on_cycle(k, core, res, truth, gyro, accel):
        if res is not None and 6000 <= k < 7500:
            e = core.last_estimate
            err.append(
                math.hypot(e.roll_rad - truth.ramp_roll_rad, e.pitch_rad - truth.ramp_pitch_rad)
            )

    r = closed_loop().run({}, 8.8, ramp=f"csv:{ramp}", delay=1, on_cycle=on_cycle,
                          faults=(("gyro_stuck", 6.0, 0.5),))  # fmt: skip
    assert not r["fell"] and r["com_error_max_mm"] <= 10.0, r  # 4.7 mm (24.7 before)
    assert math.degrees(max(err)) < 1.5, math.degrees(max(err))  # 0.5 deg (4.0 before)
