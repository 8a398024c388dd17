"""The FSR model against PyBullet's contacts and the true CoM: a static robot's CoP from the 8
FSR forces (and the known sensor positions) is its CoM's gravity projection (docs/hoap3.md)."""

import numpy as np
import pytest

from robot_emu import hoap3
from robot_emu._pybullet import pb
from robot_emu.world import World, WorldConfig


def _sensor_positions_world(w: World) -> np.ndarray:
    out = []
    for side, foot in (("R", "R_FOOT"), ("L", "L_FOOT")):
        p, R = w.frame_pose(foot)
        out.append(p + w.sensors.fsr.positions_m(side) @ R.T)
    return np.vstack(out)


def _pybullet_cop(w: World) -> tuple[np.ndarray, float]:
    """CoP and total of the robot-platform contact forces along each sole's normal (normal and
    friction forces of PyBullet's contact points, projected), straight from PyBullet."""
    cps = pb.getContactPoints(w.robot_id, w.ramp_id, physicsClientId=w._cid)
    normal = {}
    for foot in ("R_FOOT", "L_FOOT"):
        normal[w.link_index[foot] if foot in w.link_index else w._frames[foot][0]] = w.frame_pose(
            foot
        )[1][:, 0]
    p = np.array([c[5] for c in cps])
    f = np.array(
        [
            (c[9] * np.array(c[7]) + c[10] * np.array(c[11]) + c[12] * np.array(c[13]))
            @ normal[c[3]]
            for c in cps
        ]
    )
    return f @ p / f.sum(), float(f.sum())


@pytest.mark.parametrize(
    ("ramp", "lean"),
    [
        ("constant:roll=0,pitch=0", 0.0),
        ("constant:roll=6,pitch=-4", 0.0),
        ("constant:roll=-3,pitch=5", 0.08),
        ("tilting", 0.0),  # the ramp tilts under the standing robot, then holds
    ],
)
def test_static_fsr_cop_is_the_com_projection(ramp, lean, tmp_path):
    if ramp == "tilting":  # contacts formed on level ground keep their first normal in PyBullet
        csv = tmp_path / "tilt.csv"
        csv.write_text("t_s,roll_deg,pitch_deg\n0,0,0\n0.1,0,0\n1.0,5,-4\n9,5,-4\n")
        ramp = f"csv:{csv}"
    w = World(WorldConfig(seed=3, ramp=ramp))
    try:
        q0 = np.array(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float)
        lean_q = np.zeros_like(q0)
        lean_q[hoap3.BUS_JOINTS.index("WAIST_CHEST_joint")] = lean  # moves the CoM forward
        cops, forces = [], []
        n = 2500 if lean or "csv" in ramp else 1500  # a change rocks the body for about 1.5 s
        for k in range(n):
            w.set_joint_targets(q0 + lean_q * min(1.0, k / 500))
            w.step()
            r = w.sense()
            if k >= n - 200:  # settled: static
                cops.append(r.fsr_n @ _sensor_positions_world(w) / r.fsr_n.sum())
                forces.append(r.fsr_n.sum())
        t = w.truth()
        assert not t.fell
        pb_cop, pb_f = _pybullet_cop(w)
        true_cop = np.array(w.truth().fsr_true_n) @ _sensor_positions_world(w) / pb_f
        # noise-free forces: the FSR CoP is the CoP of PyBullet's contact forces
        np.testing.assert_allclose(true_cop, pb_cop, rtol=0, atol=1e-6)
        assert w.truth().fsr_true_n.sum() == pytest.approx(pb_f, rel=1e-9)
        # measured (noise 0.05 N, 0.01 N counts): each sample within 1 mm of the true CoM's
        # gravity projection onto the platform, the mean within 0.1 mm
        err_mm = np.linalg.norm(np.array(cops) - t.com_proj_world_m, axis=1) * 1e3
        assert err_mm.max() < 1.0, err_mm.max()
        assert np.linalg.norm(np.mean(cops, axis=0) - t.com_proj_world_m) * 1e3 < 0.1
        assert np.mean(forces) == pytest.approx(w.total_mass_kg * 9.81, rel=0.01)
    finally:
        w.close()
