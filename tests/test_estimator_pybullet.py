"""SlopeEstimator on the PyBullet emulator (robot_emu.World) against simulator ground truth,
and the physical tilt bound (never runs away).

Regression of the divergence on the real emulator: the robot's own servo/contact oscillation
(4-7 Hz, 0.25 m/s^2 at the chest on a 5 deg slope) made the former NIS gate drop the large
swings of a skewed disturbance, which biased the gyro-bias estimate: 1.2 deg RMS roll error
(5 deg -> 7.5 deg drift reported by the lead) on a static slope. Truth: World.truth().
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import sesc
from estimator import EstimatorConfig, SlopeEstimator
from robot_emu import HOAP3_URDF, hoap3
from robot_emu.ramp import parse_ramp
from robot_emu.sensors import IMU_POS_CHEST_M
from robot_emu.world import World, WorldConfig

DEG = math.pi / 180


def _run(spec: str, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Drive World with the default posture; feed the estimator like controller/core.py."""
    tree = sesc.KinematicTree.from_urdf(HOAP3_URDF, root="R_FOOT")
    m = sesc.Sesc(tree)
    d = m.create_data()
    names = list(m.joint_names)
    bidx = np.array([names.index(j) for j in hoap3.BUS_JOINTS])
    q = np.zeros(m.nq)
    sesc.forward_kinematics(m, d, q)
    R_ramp_foot = sesc.frame_placement(m, d, "base_link")[0].T
    for j, v in hoap3.DEFAULT_POSTURE_RAD.items():
        if j in names:
            q[names.index(j)] = v
    sesc.forward_kinematics(m, d, q)
    pivot = 0.5 * sesc.frame_placement(m, d, m.frame_id("L_FOOT"))[1]
    chest = m.frame_id("CHEST")
    off = np.asarray(IMU_POS_CHEST_M)
    est = SlopeEstimator()
    out = {k: np.zeros(n) for k in ("roll", "pitch", "t_roll", "t_pitch", "healthy")}
    with World(WorldConfig(seed=seed, ramp=parse_ramp(spec))) as w:
        for k in range(n):
            s, t = w.sense(), w.truth()
            q[bidx] = s.joint_pos_rad
            sesc.forward_kinematics(m, d, q)
            R_foot_imu, p_foot_chest = sesc.frame_placement(m, d, chest)
            p = R_ramp_foot @ (p_foot_chest + R_foot_imu @ off - pivot)
            e = est.step(
                s.gyro_radps, s.accel_mps2, R_ramp_foot @ R_foot_imu, w.dt_s, p_ramp_imu_m=p
            )
            out["roll"][k], out["pitch"][k] = e.roll_rad, e.pitch_rad
            out["t_roll"][k], out["t_pitch"][k] = t.ramp_roll_rad, t.ramp_pitch_rad
            out["healthy"][k] = e.healthy
            assert not t.fell
            w.set_joint_targets(hoap3.DEFAULT_POSTURE_BUS_RAD)
            w.step()
    return out


@pytest.mark.parametrize(
    "spec", ["constant:roll=0,pitch=5", "sine:roll_amp=4,pitch_amp=-4,period=8,ramp_in=1"]
)
def test_estimator_tracks_pybullet_truth(spec):
    o = _run(spec, 4000)
    s = slice(2000, None)  # after the 2 s convergence window
    err = np.degrees(np.stack([o["roll"] - o["t_roll"], o["pitch"] - o["t_pitch"]]))[:, s]
    rms = np.sqrt((err**2).mean(axis=1))
    # before the fix: 1.2 deg RMS roll on the static 5 deg slope; now ~0.1-0.15 deg
    assert rms.max() < 0.35, rms
    assert np.abs(err).max() < 0.7, np.abs(err).max(axis=1)
    assert o["healthy"][s].all()


def test_tilt_never_runs_away_beyond_physical_bound():
    """A gyro reading 60 deg/s with the accelerometer gone would integrate to 120 deg in 2 s:
    the estimate must stay within max_tilt_rad, turn unhealthy, then re-initialise. (The
    reading alternates by 0.001 deg/s: a bit-identical one is a stuck gyro, rejected, and its
    held rate is the smoothed one of before.)"""
    est = SlopeEstimator(EstimatorConfig.from_sensor_spec())
    R = np.eye(3)
    f0 = np.array([0.0, 0.0, 9.80665])
    for _ in range(500):
        e = est.step(np.zeros(3), f0, R, 1e-3)
    assert e.healthy
    lim = est.config.max_tilt_rad
    seen_unhealthy = False
    for i in range(2000):
        e = est.step(np.array([(60 + 0.001 * (i % 2)) * DEG, 0.0, 0.0]), None, R, 1e-3)
        assert abs(e.roll_rad) <= lim and abs(e.pitch_rad) <= lim
        seen_unhealthy |= not e.healthy
    assert seen_unhealthy and not e.healthy
    assert est.n_tilt_bound > 0
    # the accelerometer comes back (level): re-initialised to it, healthy again
    for i in range(300):
        e = est.step(np.array([0.001 * DEG * (i % 2), 0.0, 0.0]), f0, R, 1e-3)
    assert e.healthy and e.n_reinit >= 1
    assert abs(e.roll_rad) < 1 * DEG and abs(e.pitch_rad) < 1 * DEG


def test_impossible_accelerometer_tilt_does_not_initialise():
    est = SlopeEstimator()
    c, s = math.cos(60 * DEG), math.sin(60 * DEG)
    for _ in range(50):  # 60 deg of roll: beyond the bound, not a slope this platform can have
        e = est.step(np.zeros(3), 9.80665 * np.array([0.0, s, c]), np.eye(3), 1e-3)
    assert not e.healthy and abs(e.roll_rad) <= est.config.max_tilt_rad


def test_max_tilt_config_is_validated():
    with pytest.raises(ValueError, match="max_tilt_rad"):
        EstimatorConfig.from_sensor_spec(max_tilt_rad=2.0)
    with pytest.raises(ValueError, match="nis_gate"):
        EstimatorConfig.from_sensor_spec(nis_gate=0.0)
