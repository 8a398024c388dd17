"""The control law against finite differences of its own task functions, and its limits."""

from __future__ import annotations

import numpy as np
import pytest

import sesc
from controller.core import ControllerCore, CoreConfig, ramp_rotation
from controller.law import LawConfig
from robot_emu import HOAP3_URDF
from robot_emu.hoap3 import BUS_JOINTS, DEFAULT_POSTURE_RAD, FRONTAL_JOINTS

DT = 0.001


def make_core(law: LawConfig | None = None, joints=BUS_JOINTS, variant="sesc-flat"):
    cfg = CoreConfig(
        urdf_path=HOAP3_URDF,
        bus_joints=tuple(joints),
        variant=variant,
        law=law or LawConfig(),
        fixed_posture_rad=tuple(DEFAULT_POSTURE_RAD.items()),
    )
    core = ControllerCore(cfg)
    q_bus = np.array([DEFAULT_POSTURE_RAD.get(j, 0.0) for j in joints])
    core.step(0, q_bus)
    return core, q_bus


def task_values(core: ControllerCore, q_full: np.ndarray, G: np.ndarray) -> np.ndarray:
    """[CoM projection xy (2), left-sole position (3), left-sole rotation (9)] at q_full."""
    m = core.model
    data = m.create_data()
    com = G @ m.com(q_full)
    sesc.forward_kinematics(m, data, q_full)
    R, p = sesc.frame_placement(m, data, core.law.lfoot)
    return np.concatenate([com[:2], p, R.ravel()])


def fd_jacobian(core, q_full, G, idx, h=1e-6):
    cols = []
    for i in idx:
        qp, qm = q_full.copy(), q_full.copy()
        qp[i] += h
        qm[i] -= h
        cols.append((task_values(core, qp, G) - task_values(core, qm, G)) / (2 * h))
    return np.array(cols).T


@pytest.mark.parametrize("roll_deg,pitch_deg", [(0.0, 10.0), (8.0, -5.0), (-12.0, 12.0)])
def test_law_step_matches_finite_differences(roll_deg, pitch_deg):
    law_cfg = LawConfig(rate_limit_radps=100.0, posture_gain_per_s=0.5)
    core, _ = make_core(law_cfg)
    A0 = ramp_rotation(np.radians(roll_deg), np.radians(pitch_deg))
    G = A0 @ core.R_ramp_foot
    q_before = core.law.q_cmd_full.copy()
    out = core.law.step(q_before.copy(), A0, DT)
    dq = core.law.q_cmd_full[core.bus_idx] - q_before[core.bus_idx]
    J = fd_jacobian(core, q_before, G, core.bus_idx)
    predicted = J @ dq
    # CoM rows: the projection moves by dt * gain * error (error capped), up to the damping.
    err = np.asarray(out.error_xy_m)
    n_err = np.linalg.norm(err)
    expect = DT * law_cfg.com_gain_per_s * err * min(1.0, law_cfg.max_com_error_m / n_err)
    np.testing.assert_allclose(predicted[:2], expect, rtol=0.02, atol=1e-9)
    # Foot rows: the left sole does not move relative to the right one (closed chain).
    assert np.max(np.abs(predicted[2:])) < 1e-3 * np.max(np.abs(expect))


def test_posture_task_does_not_disturb_the_primary_tasks():
    A0 = ramp_rotation(np.radians(5), np.radians(8))
    dqs = []
    for gain in (0.0, 5.0):
        core, _ = make_core(LawConfig(posture_gain_per_s=gain, rate_limit_radps=100.0))
        core.law.q_ref_full = core.law.q_ref_full + 0.05  # make the posture task active
        q0 = core.law.q_cmd_full.copy()
        core.law.step(q0.copy(), A0, DT)
        dqs.append(core.law.q_cmd_full[core.bus_idx] - q0[core.bus_idx])
    G = A0 @ core.R_ramp_foot
    J = fd_jacobian(core, q0, G, core.bus_idx)
    assert not np.allclose(dqs[0], dqs[1])  # the posture task did something ...
    np.testing.assert_allclose(J @ dqs[0], J @ dqs[1], atol=1e-8)  # ... in the null space only


def test_law_converges_kinematically_on_a_slope():
    core, _ = make_core()
    A0 = ramp_rotation(np.radians(10), np.radians(15))
    q = core.law.q_cmd_full.copy()
    for _ in range(6000):
        out = core.law.step(q, A0, DT)
        q[core.bus_idx] = out.q_cmd_rad
    assert np.linalg.norm(out.error_xy_m) < 1e-4
    assert out.foot_error_m < 1e-6


def test_frontal_configuration_tracks_lateral_axis_only():
    core, _ = make_core(LawConfig(mode="frontal"), joints=FRONTAL_JOINTS)
    A0 = ramp_rotation(np.radians(6), 0.0)
    q = core.law.q_cmd_full.copy()
    first = None
    for _ in range(3000):
        out = core.law.step(q, A0, DT)
        q[core.bus_idx] = out.q_cmd_rad
        first = first if first is not None else abs(out.error_xy_m[1])
    assert abs(out.error_xy_m[1]) < 0.05 * first
    assert out.foot_error_m < 1e-5


def test_rate_and_joint_limits_hold_under_huge_errors():
    law_cfg = LawConfig(rate_limit_radps=1.0)
    core, _ = make_core(law_cfg)
    A0 = ramp_rotation(np.radians(29), np.radians(29))
    q = core.law.q_cmd_full.copy()
    lo, hi = core.law.lo, core.law.hi
    for _ in range(3000):
        prev = q[core.bus_idx].copy()
        out = core.law.step(q, A0, DT)
        assert np.all(np.abs(out.q_cmd_rad - prev) <= law_cfg.rate_limit_radps * DT + 1e-12)
        assert np.all(out.q_cmd_rad >= lo - 1e-12) and np.all(out.q_cmd_rad <= hi + 1e-12)
        q[core.bus_idx] = out.q_cmd_rad


def test_bad_law_mode_is_refused():
    with pytest.raises(ValueError, match="law mode"):
        make_core(LawConfig(mode="sideways"))


def test_feedforward_matches_the_drift_the_moving_ramp_causes():
    """With the posture frozen, the ramp's motion moves the projection error; the feed-forward
    must ask the CoM task for exactly that velocity (central differences over time)."""
    from controller.core import ramp_rotation_rate

    law_cfg = LawConfig(rate_limit_radps=100.0, com_gain_per_s=0.0, posture_gain_per_s=0.0)
    core, _ = make_core(law_cfg)
    r, p, rd, pd = np.radians(7.0), np.radians(-9.0), np.radians(8.0), np.radians(-6.0)
    q0 = core.law.q_cmd_full.copy()

    def error(t: float) -> np.ndarray:
        A = ramp_rotation(r + rd * t, p + pd * t)
        G = A @ core.R_ramp_foot
        return core.law.target_xy(A) - (G @ core.model.com(q0))[:2]

    h = 1e-5
    drift = (error(h) - error(-h)) / (2 * h)
    A0 = ramp_rotation(r, p)
    core.law.step(q0.copy(), A0, DT, A0_rate=ramp_rotation_rate(r, p, rd, pd))
    dq = core.law.q_cmd_full[core.bus_idx] - q0[core.bus_idx]
    J = fd_jacobian(core, q0, A0 @ core.R_ramp_foot, core.bus_idx)
    np.testing.assert_allclose(J[:2] @ dq / DT, drift, rtol=0.02, atol=1e-7)
    assert np.linalg.norm(drift) > 1e-3  # the check is not vacuous


@pytest.mark.parametrize("mode", ["full3d", "frontal"])
def test_compiled_step_equals_the_numpy_reference(mode):
    """law.step (one numba call) against law.step_reference (numpy), cycle by cycle, with
    random measured postures, slopes, slope rates and saturating errors."""
    from controller.core import ramp_rotation_rate

    cfg = LawConfig(mode=mode, rate_limit_radps=0.5)
    a, _ = make_core(cfg)
    b, _ = make_core(cfg)
    rng = np.random.default_rng(7)
    saw_rate_limit = False
    for _ in range(200):
        qm = a.law.q_cmd_full + rng.normal(0.0, 0.02, a.law.q_cmd_full.size)
        r, p = rng.normal(0.0, 0.2, 2)
        A0 = ramp_rotation(r, p)
        A0_rate = ramp_rotation_rate(r, p, *rng.normal(0.0, 0.3, 2))
        x = a.law.step(qm, A0, DT, A0_rate=A0_rate)
        y = b.law.step_reference(qm, A0, DT, A0_rate=A0_rate)
        np.testing.assert_allclose(x.q_cmd_rad, y.q_cmd_rad, rtol=0, atol=1e-12)
        np.testing.assert_allclose(x.com_xy_m, y.com_xy_m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(x.target_xy_m, y.target_xy_m, rtol=0, atol=1e-14)
        assert x.foot_error_m == pytest.approx(y.foot_error_m, abs=1e-12)
        assert (x.rate_limited, x.limit_clamped) == (y.rate_limited, y.limit_clamped)
        saw_rate_limit |= x.rate_limited
    assert saw_rate_limit


def _projection_error_y(core, q_full: np.ndarray, A0: np.ndarray) -> float:
    """Lateral CoM projection error (m) of posture q_full: target minus projected CoM."""
    G = A0 @ core.R_ramp_foot
    return float(core.law.target_xy(A0)[1] - (G @ core.model.com(q_full))[1])


def _frontal_core():
    core, q_bus = make_core(LawConfig(mode="frontal"), joints=FRONTAL_JOINTS)
    return core, core.law.q_cmd_full.copy()


def test_frontal_limits_keep_the_closed_chain_and_reach_the_best_posture():
    """At 15 deg of roll the 6 frontal joints cannot centre the CoM (the hip-roll limits stop
    the legs' sideways lean): the law must hold the limits, keep the feet a closed chain, and
    end at the best reachable posture, found here by brute force over the legs' one closed-
    chain motion (hips -a, ankles +a) and the two shoulder rolls."""
    core, q0 = _frontal_core()
    A0 = ramp_rotation(np.radians(15.0), 0.0)
    law = core.law
    q = q0.copy()
    saw_limit = False
    for _ in range(6000):
        out = law.step(q, A0, 0.002)
        q[core.bus_idx] = out.q_cmd_rad
        saw_limit |= out.limit_clamped
        assert out.foot_error_m < 1e-5  # the legs never fight
    assert saw_limit
    assert np.all(out.q_cmd_rad >= law.lo - 1e-12) and np.all(out.q_cmd_rad <= law.hi + 1e-12)
    # Brute force (bus order: R hip, R ankle, R shoulder, L hip, L ankle, L shoulder).
    lo, hi = law.lo, law.hi
    a_max = min(-lo[0], hi[1], -lo[3], hi[4])
    best = np.inf
    for a in np.linspace(0.0, a_max, 40):
        for r_sh in np.linspace(lo[2], hi[2], 10):
            for l_sh in np.linspace(lo[5], hi[5], 30):
                qb = q0.copy()
                qb[core.bus_idx] = [-a, a, r_sh, -a, a, l_sh]
                best = min(best, abs(_projection_error_y(core, qb, A0)))
    reached = abs(_projection_error_y(core, q, A0))
    assert best > 0.015  # the centre is out of reach at 15 deg (docs/results.md)
    assert reached <= best + 0.5e-3


def test_frontal_law_centres_the_com_where_the_joints_reach():
    core, q0 = _frontal_core()
    A0 = ramp_rotation(np.radians(10.0), 0.0)
    q = q0.copy()
    for _ in range(4000):
        out = core.law.step(q, A0, 0.002)
        q[core.bus_idx] = out.q_cmd_rad
    assert abs(_projection_error_y(core, q, A0)) < 1e-3
    assert out.foot_error_m < 1e-5


def test_joints_slow_down_before_their_limits():
    """The velocity damper: no joint approaches a limit faster than distance / approach_s."""
    cfg = LawConfig(mode="frontal", limit_approach_s=0.1)
    core, _ = make_core(cfg, joints=FRONTAL_JOINTS)
    A0 = ramp_rotation(np.radians(20.0), 0.0)
    q = core.law.q_cmd_full.copy()
    lo, hi = core.law.lo, core.law.hi
    for _ in range(3000):
        prev = q[core.bus_idx].copy()
        out = core.law.step(q, A0, 0.002)
        v = (out.q_cmd_rad - prev) / 0.002
        assert np.all(v <= (hi - prev) / 0.1 + 1e-9) and np.all(v >= (lo - prev) / 0.1 - 1e-9)
        q[core.bus_idx] = out.q_cmd_rad


def test_compiled_step_equals_the_reference_through_the_limits():
    """law.step against law.step_reference while joints are held at their limits."""
    cfg = LawConfig(mode="frontal")
    a, _ = make_core(cfg, joints=FRONTAL_JOINTS)
    b, _ = make_core(cfg, joints=FRONTAL_JOINTS)
    rng = np.random.default_rng(3)
    A0 = ramp_rotation(np.radians(18.0), 0.0)
    held = 0
    for _ in range(250):  # 10 ms steps: the legs reach their limits in about 80
        qm = a.law.q_cmd_full + rng.normal(0.0, 0.002, a.law.q_cmd_full.size)
        x = a.law.step(qm, A0, 0.01)
        y = b.law.step_reference(qm, A0, 0.01)
        np.testing.assert_allclose(x.q_cmd_rad, y.q_cmd_rad, rtol=0, atol=1e-11)
        assert (x.rate_limited, x.limit_clamped) == (y.rate_limited, y.limit_clamped)
        held += x.limit_clamped
    assert held > 50
