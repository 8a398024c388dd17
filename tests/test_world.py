"""World: determinism, standing, ramp tracking, ground truth and input checks."""

import math

import numpy as np
import pybullet as pb
import pytest

from robot_emu import hoap3
from robot_emu.world import (
    SolverConfig,
    World,
    WorldConfig,
    ramp_orientation,
    signed_distance_to_polygon,
)

Q0 = hoap3.DEFAULT_POSTURE_BUS_RAD


def _cycle(w, q=Q0):
    w.set_joint_targets(q)
    w.step()
    return w.sense(), w.truth()


def _same(a, b):
    names = type(a).FIELDS if hasattr(type(a), "FIELDS") else vars(a)
    for name in names:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y), name
        else:
            assert x == y or (x != x and y != y), name


def test_determinism_same_seed_bit_for_bit_and_worlds_do_not_interfere():
    cfg = WorldConfig(seed=11, ramp="sine:amp=5,period=2")
    a, b = World(cfg), World(cfg)
    c = World(WorldConfig(seed=12, ramp="sine:amp=5,period=2"))
    rng = np.random.default_rng(0)
    differs = False
    for _ in range(150):  # interleaved stepping of three clients in one process
        q = Q0 + rng.normal(0, 0.01, 21)
        ra, ta = _cycle(a, q)
        rb, tb = _cycle(b, q)
        rc, tc = _cycle(c, q)
        _same(ra, rb)
        _same(ta, tb)
        np.testing.assert_array_equal(ta.stability_margin_m, tb.stability_margin_m)  # NaN-aware
        differs |= not np.array_equal(ra.gyro_counts, rc.gyro_counts)
    assert differs  # another seed draws other sensor errors
    assert np.array_equal(ta.q_rad, tc.q_rad)  # ... on the same physics
    for w in (a, b, c):
        w.close()


def test_reset_returns_to_the_fresh_state():
    cfg = WorldConfig(seed=4, ramp="sine:amp=3,period=2", settle_s=0.1)
    a = World(cfg)
    first = [_cycle(a) for _ in range(30)]
    a.reset()
    assert a.t_s == 0.0
    again = [_cycle(a) for _ in range(30)]
    for (r1, t1), (r2, t2) in zip(first, again, strict=True):
        _same(r1, r2)
        _same(t1, t2)
    a.close()
    with pytest.raises(RuntimeError, match="closed"):
        a.reset()


def test_stands_two_seconds_on_level_ramp():
    w = World(WorldConfig(seed=1, ramp="constant:roll=0,pitch=0"))
    t0 = w.truth()
    assert t0.foot_contact.all() and not t0.fell
    for _ in range(2000):
        _, tr = _cycle(w)
    assert tr.t_s == pytest.approx(2.0)
    assert not tr.fell and tr.fell_reason == ""
    slip = np.abs(tr.foot_pos_ramp_m - t0.foot_pos_ramp_m).max()
    assert slip < 0.001
    assert tr.foot_contact.all()
    assert tr.stability_margin_m > 0.03
    assert np.degrees(np.abs(tr.q_rad - Q0)).max() < 1.0  # servos hold the posture
    assert tr.com_height_above_ramp_m == pytest.approx(0.30, abs=0.01)
    assert tr.trunk_tilt_rad == pytest.approx(math.radians(10), abs=math.radians(1.5))
    w.close()


def test_ramp_follows_profile_in_pybullet_link_state():
    w = World(
        WorldConfig(ramp="sine:roll_amp=10,pitch_amp=8,roll_period=3,pitch_period=2,ramp_in=0.5")
    )
    worst_deg = 0.0
    for _ in range(1500):
        _, tr = _cycle(w)
        r, p, rd, pd = w.ramp(tr.t_s)
        ls = pb.getLinkState(
            w.ramp_id, w.platform_link, computeForwardKinematics=1, physicsClientId=w._cid
        )
        R = np.array(pb.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
        cosang = (np.trace(R.T @ ramp_orientation(r, p)) - 1) / 2
        worst_deg = max(worst_deg, math.degrees(math.acos(min(1.0, cosang))))
        assert np.allclose(ls[4], 0.0, atol=1e-6)  # pivot does not move
        assert np.allclose(tr.A0, R, atol=1e-6)
        assert tr.ramp_roll_rate_radps == pytest.approx(rd, abs=math.radians(0.5))
        assert tr.ramp_pitch_rate_radps == pytest.approx(pd, abs=math.radians(0.5))
    assert worst_deg < 0.1
    w.close()


def test_starts_flat_on_tilted_ramp_and_ground_truth_is_consistent():
    w = World(WorldConfig(ramp="constant:roll=6,pitch=4"))
    for _ in range(50):
        _, tr = _cycle(w)
    A0 = ramp_orientation(math.radians(6), math.radians(4))
    assert np.allclose(tr.A0, A0, atol=1e-4)
    # soles flat on the platform: both foot frames at zero height in the ramp frame
    assert np.allclose(tr.foot_pos_ramp_m[:, 2], 0.0, atol=0.001)
    # CoM from the link masses equals the independent sum over PyBullet link states
    c = w._cid
    m = [pb.getDynamicsInfo(w.robot_id, i, physicsClientId=c)[0] for i in range(-1, w._n_links)]
    p = [pb.getBasePositionAndOrientation(w.robot_id, physicsClientId=c)[0]] + [
        pb.getLinkState(w.robot_id, i, physicsClientId=c)[0] for i in range(w._n_links)
    ]
    com = np.array(m) @ np.array(p) / sum(m)
    assert np.allclose(tr.com_world_m, com, atol=1e-12)
    assert tr.com_height_above_ramp_m == pytest.approx(tr.A0[:, 2] @ com)
    n = tr.A0[:, 2]
    assert n @ tr.com_proj_world_m == pytest.approx(0.0, abs=1e-12)  # on the ramp plane
    assert np.allclose(tr.com_proj_world_m[:2], tr.com_proj_xy_m)
    # polygon: the two soles side by side, ~0.108 long, ~0.161 wide (in world XY)
    poly = tr.support_polygon_xy_m
    span = poly.max(axis=0) - poly.min(axis=0)
    assert span[0] == pytest.approx(0.108 * math.cos(math.radians(4)), abs=0.01)
    assert span[1] == pytest.approx(0.161 * math.cos(math.radians(6)), abs=0.01)
    assert tr.stability_margin_m == pytest.approx(
        signed_distance_to_polygon(tr.com_proj_xy_m, poly)
    )
    assert tr.stability_margin_m > 0
    # trunk orientation and base pose
    assert np.allclose(np.linalg.norm(tr.base_quat_xyzw), 1.0)
    R = np.array(pb.getMatrixFromQuaternion(tr.chest_quat_xyzw)).reshape(3, 3)
    assert np.allclose(R, tr.chest_R, atol=1e-9)
    w.close()


def test_fell_detected_on_steep_ramp():
    w = World(WorldConfig(ramp="constant:roll=25,pitch=0"))
    fell_at = None
    for k in range(2500):
        _, tr = _cycle(w)
        if tr.fell:
            fell_at = k
            break
    assert fell_at is not None, "a 25 deg rigidly tilted robot must fall"
    assert tr.fell_reason
    w.close()


def test_ramp_orientation_is_rx_times_ry():
    r, p = 0.3, -0.2
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    assert np.allclose(ramp_orientation(r, p), rx @ ry, atol=1e-15)


def test_polygon_signed_distance():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert signed_distance_to_polygon(np.array([0.5, 0.5]), sq) == pytest.approx(0.5)
    assert signed_distance_to_polygon(np.array([0.9, 0.5]), sq) == pytest.approx(0.1)
    assert signed_distance_to_polygon(np.array([2.0, 0.5]), sq) == pytest.approx(-1.0)
    assert signed_distance_to_polygon(np.array([2.0, 2.0]), sq) == pytest.approx(-math.sqrt(2))
    assert math.isnan(signed_distance_to_polygon(np.array([0.0, 0.0]), np.zeros((0, 2))))
    seg = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert signed_distance_to_polygon(np.array([0.5, 0.3]), seg) == pytest.approx(-0.3)
    assert signed_distance_to_polygon(np.array([3.0, 4.0]), seg[:1]) == pytest.approx(-5.0)
    # hull of a square's corners plus an interior point is the square, counter-clockwise
    from robot_emu.world import _convex_hull

    pts = np.array([[1, 1], [0, 0], [1, 0], [0, 1], [0.5, 0.5]], dtype=float)
    h = _convex_hull(pts)
    assert len(h) == 4
    area = 0.5 * sum(h[i, 0] * h[(i + 1) % 4, 1] - h[(i + 1) % 4, 0] * h[i, 1] for i in range(4))
    assert area == pytest.approx(1.0)


def test_bad_inputs():
    w = World(WorldConfig(settle_s=0.0))
    with pytest.raises(ValueError, match="shape"):
        w.set_joint_targets(np.zeros(20))
    with pytest.raises(ValueError, match="finite"):
        w.set_joint_targets(np.full(21, np.nan))
    w.close()
    w.close()  # idempotent
    for kwargs, needle in [
        ({"dt_s": 0.0}, "dt_s"),
        ({"settle_s": -1.0}, "settle_s"),
        ({"seed": -3}, "seed"),
        ({"seed": 1.5}, "seed"),
    ]:
        with pytest.raises(ValueError, match=needle):
            WorldConfig(**kwargs)
    with pytest.raises(ValueError, match="num_solver_iterations"):
        SolverConfig(num_solver_iterations=0)
    with pytest.raises(ValueError, match="unknown key"):
        World(WorldConfig(ramp="sine:foo=1"))


def test_bus_joint_positions_match_truth_and_encoders():
    w = World(WorldConfig(seed=2, settle_s=0.1))
    s, tr = _cycle(w)
    q = w.bus_joint_positions_rad()
    assert q.shape == (21,) and np.array_equal(q, tr.q_rad)
    assert np.array_equal(s.encoder_counts, np.rint(q * hoap3.COUNTS_PER_RAD).astype(np.int64))
    w.close()


@pytest.mark.parametrize(
    ("servo", "solver"),
    [
        ({"mode": "position"}, {"merge_fixed_links": False}),
        ({"mode": "pd"}, {"collide_non_feet": False}),
    ],
)
def test_alternative_servo_and_solver_settings_run(servo, solver):
    from robot_emu.actuators import ServoConfig

    w = World(WorldConfig(settle_s=0.2, servo=ServoConfig(**servo), solver=SolverConfig(**solver)))
    for _ in range(100):
        s, tr = _cycle(w)
    assert not tr.fell and tr.foot_contact.all()
    assert s.fsr_n.sum() == pytest.approx(w.total_mass_kg * 9.81, rel=0.05)
    assert np.degrees(np.abs(tr.q_rad - Q0)).max() < 2.0
    w.close()


@pytest.mark.parametrize("model_error", [False, True], ids=["nominal", "perturbed"])
def test_true_com_is_pybullets_link_state_com(model_error):
    """World.truth's CoM (the SESC of the true model on the joint states and the base pose)
    against PyBullet's own link CoM positions after each step, on a moving ramp; the
    housekeeping check finds the same."""
    kw = {"mass_error": 0.1, "com_error_m": 0.005} if model_error else {}
    w = World(WorldConfig(seed=2, ramp="sine:amp=10,period=2", **kw))
    try:
        q0 = w.bus_joint_positions_rad()
        worst, coms = 0.0, []
        for k in range(250):
            w.set_joint_targets(q0 + 0.05 * np.sin(0.03 * k))
            w.step()
            coms.append(w.truth().com_world_m)
            worst = max(worst, np.abs(coms[-1] - w.com_world_m_pybullet()).max())
            w.housekeeping()
        assert worst < 1e-12
        assert 0.0 < w.truth_com_check_m < 1e-12  # the check ran (every 100 steps)
        # and the CoM moved: a check on a still robot would prove little
        assert np.ptp(np.array(coms), axis=0).max() > 1e-3
    finally:
        w.close()
