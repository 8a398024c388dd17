"""A controller restarted on a running robot (the soak's kill episode), closed in-process
against PyBullet (no bus): the new controller reads the slope from the posture it finds and
seeds its estimator with it, instead of one accelerometer sample taken while the body rocks.
References: the simulator's ground truth (ramp angles, CoM, support centre)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import canlink
from controller.core import ControllerCore, CoreConfig
from estimator import SlopeEstimator
from robot_emu import HOAP3_URDF
from robot_emu.hoap3 import BUS_JOINTS, DEFAULT_POSTURE_RAD
from robot_emu.world import World, WorldConfig

SCALES = canlink.sensor_scales(canlink.load_contract("fd"))
CFG = CoreConfig(
    urdf_path=HOAP3_URDF,
    bus_joints=tuple(BUS_JOINTS),
    fixed_posture_rad=tuple(DEFAULT_POSTURE_RAD.items()),
)


def _si(readings):
    q = np.asarray(readings.encoder_counts, dtype=float) * SCALES.rad_per_count
    g = np.asarray(readings.gyro_counts, dtype=float) * SCALES.gyro_radps_per_count
    a = np.asarray(readings.accel_counts, dtype=float) * SCALES.accel_mps2_per_count
    return q, g, a


def _com_error_m(truth) -> float:
    """CoM gravity projection against the midpoint of the two sole centres (world XY)."""
    mid = truth.foot_pos_m.mean(axis=0)[:2]
    return float(np.linalg.norm(np.asarray(truth.com_proj_xy_m) - mid))


def _run(world: World, core: ControllerCore | None, k0: int, k1: int, log: list) -> None:
    """Cycles k0..k1-1: sense, control (None = no command: the servos keep the last target)."""
    for k in range(k0, k1):
        readings, truth = world.sense(), world.truth()
        log.append((k, truth.ramp_roll_rad, truth.ramp_pitch_rad, _com_error_m(truth), core))
        if core is not None:
            res = core.step(k, *_si(readings))
            log[-1] = (*log[-1][:4], (res.roll_est_rad, res.pitch_est_rad))
            world.set_joint_targets(res.q_cmd_rad)
        world.step()


@pytest.fixture(scope="module")
def restart_run():
    world = World(WorldConfig(seed=3))
    first = ControllerCore(CFG)
    log: list = []
    _run(world, first, 0, 3000, log)
    q_full = first.q_full.copy()
    truth = world.truth()
    posture = first.posture_slope(q_full), (truth.ramp_roll_rad, truth.ramp_pitch_rad)
    _run(world, None, 3000, 3100, log)  # killed: 0.1 s without commands
    second = ControllerCore(CFG)
    _run(world, second, 3100, 3600, log)
    world.close()
    return first, second, posture, log


def test_posture_slope_reads_the_true_slope_from_a_balanced_posture(restart_run):
    _, _, (est, true), _ = restart_run
    assert abs(true[1]) > np.radians(5)  # the ramp is really tilted at the kill
    assert np.degrees(np.max(np.abs(np.subtract(est, true)))) < 1.5


def test_restarted_controller_joins_seeded_and_keeps_the_com_centred(restart_run):
    first, second, _, log = restart_run
    assert not first.joined and second.joined
    after = [row for row in log if row[0] >= 3100]
    slope_err = [
        max(abs(est[0] - r), abs(est[1] - p)) for _, r, p, _, est in after if est is not None
    ]
    assert np.degrees(max(slope_err)) < 1.5  # one accelerometer sample: 5 deg
    assert max(row[3] for row in after) < 0.025  # the soak's CoM bound
    assert max(row[3] for row in log if row[0] < 3000 and row[0] > 1000) < 0.015


def test_seed_validates_its_inputs_and_starts_from_the_prior():
    est = SlopeEstimator()
    for kwargs in (
        {"roll_rad": float("nan"), "pitch_rad": 0.0, "sigma_rad": 0.01},
        {"roll_rad": 2.0, "pitch_rad": 0.0, "sigma_rad": 0.01},
        {"roll_rad": 0.0, "pitch_rad": 0.0, "sigma_rad": 0.0},
        {"roll_rad": 0.0, "pitch_rad": 0.0, "sigma_rad": 0.01, "accel_distrust_s": -1.0},
    ):
        with pytest.raises(ValueError, match="seed"):
            est.seed(**kwargs)
    est.seed(0.1, -0.2, np.radians(1.0))
    out = est.step(np.zeros(3), None, np.eye(3), 0.001)
    assert out.healthy and out.roll_rad == pytest.approx(0.1) and out.pitch_rad == -0.2


def test_seeded_filter_still_converges_to_a_static_accelerometer_tilt():
    """After the distrust period the accelerometer wins over a wrong prior (5 deg off)."""
    est = SlopeEstimator()
    roll = np.radians(8.0)
    f = np.array([0.0, 9.80665 * np.sin(roll), 9.80665 * np.cos(roll)])  # level IMU on the ramp
    est.seed(roll - np.radians(5.0), 0.0, np.radians(1.5), accel_distrust_s=0.2)
    for _ in range(3000):
        out = est.step(np.zeros(3), f, np.eye(3), 0.001)
    assert abs(np.degrees(out.roll_rad - roll)) < 0.2


def test_controller_started_at_cycle_zero_does_not_join():
    core = ControllerCore(replace(CFG))
    q = np.array([DEFAULT_POSTURE_RAD[j] for j in BUS_JOINTS])
    core.step(0, q, np.zeros(3), None)
    assert not core.joined
