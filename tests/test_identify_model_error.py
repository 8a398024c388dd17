"""Model error of the emulated robot (`[world] mass_error`, `com_error_m`): the truth follows the
perturbed model, the nominal URDF stays the default, bad values are one-line errors."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

import sesc
from robot_emu import HOAP3_URDF, hoap3
from robot_emu.world import World, WorldConfig, perturb_urdf

NOMINAL = open(HOAP3_URDF, encoding="utf-8").read()


def _inertials(text):
    out = {}
    for link in ET.fromstring(text).iter("link"):
        i = link.find("inertial")
        if i is not None:
            xyz = [float(v) for v in i.find("origin").get("xyz").split()]
            out[link.get("name")] = (float(i.find("mass").get("value")), np.array(xyz))
    return out


def test_perturbation_is_bounded_seeded_and_keeps_geometry():
    nom = _inertials(NOMINAL)
    a = perturb_urdf(NOMINAL, 0, 0.10, 0.005)
    assert a == perturb_urdf(NOMINAL, 0, 0.10, 0.005)  # deterministic by seed
    assert a != perturb_urdf(NOMINAL, 1, 0.10, 0.005)
    got = _inertials(a)
    ratios = np.array([got[k][0] / nom[k][0] for k in nom])
    shifts = np.array([got[k][1] - nom[k][1] for k in nom])
    assert np.all(np.abs(ratios - 1) <= 0.10) and np.std(ratios) > 0.03
    assert np.all(np.abs(shifts) <= 0.005 + 1e-12) and np.std(shifts) > 0.002
    # joints (geometry) are untouched: same kinematic tree, same frame placements
    t_nom = sesc.Sesc(sesc.KinematicTree.from_urdf_string(NOMINAL, root="R_FOOT"))
    t_err = sesc.Sesc(sesc.KinematicTree.from_urdf_string(a, root="R_FOOT"))
    q = np.random.default_rng(0).uniform(-0.3, 0.3, t_nom.nq)
    for frame in ("L_FOOT", "CHEST", "R_HAND"):
        a_nom, a_err = t_nom.frame_placement(q, frame), t_err.frame_placement(q, frame)
        for x, y in zip(a_nom, a_err, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-12)
    assert abs(t_err.total_mass - t_nom.total_mass) > 0.01


def test_world_truth_follows_the_true_model():
    cfg = dict(seed=0, ramp="constant:roll=3,pitch=-2", settle_s=0.2)
    true_model = sesc.Sesc(
        sesc.KinematicTree.from_urdf_string(perturb_urdf(NOMINAL, 0, 0.1, 0.005), root="R_FOOT")
    )
    nominal = sesc.Sesc(sesc.KinematicTree.from_urdf_string(NOMINAL, root="R_FOOT"))
    names = list(nominal.joint_names)
    with (
        World(WorldConfig(**cfg)) as w0,
        World(WorldConfig(**cfg, mass_error=0.1, com_error_m=0.005)) as w1,
    ):
        for _ in range(50):
            w0.step()
            w1.step()
        assert w1.total_mass_kg == pytest.approx(true_model.total_mass, rel=1e-9)
        assert w0.total_mass_kg == pytest.approx(nominal.total_mass, rel=1e-9)
        # the sensor streams do not depend on the model error (same seed, same draws)
        np.testing.assert_array_equal(w0.sensors.gyro.bias_radps, w1.sensors.gyro.bias_radps)
        for w, model in ((w0, nominal), (w1, true_model)):
            t = w.truth()
            q = np.zeros(model.nq)
            for j, v in zip(hoap3.BUS_JOINTS, t.q_rad, strict=True):
                q[names.index(j)] = v
            p, R = w.frame_pose("R_FOOT")
            np.testing.assert_allclose(p + R @ model.com(q), t.com_world_m, atol=2e-7)
        # the true CoM is not where the URDF puts it
        t1 = w1.truth()
        q = np.zeros(nominal.nq)
        for j, v in zip(hoap3.BUS_JOINTS, t1.q_rad, strict=True):
            q[names.index(j)] = v
        p, R = w1.frame_pose("R_FOOT")
        assert np.linalg.norm(p + R @ nominal.com(q) - t1.com_world_m) > 0.5e-3


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("mass_error = 1.5", "mass_error"),
        ("mass_error = -0.1", "mass_error"),
        ('com_error_m = "5mm"', "com_error_m"),
        ("com_error_m = 0.2", "com_error_m"),
        ("mass_errors = 0.1", "mass_errors"),
    ],
)
def test_bad_model_error_is_one_line(tmp_path, capsys, body, needle):
    from hil.cli import main

    cfg = tmp_path / "run.toml"
    cfg.write_text(f"[world]\n{body}\n")
    assert main(["run", "--no-log", "--duration", "0.1", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "[world]" in lines[0] and needle in lines[0]
