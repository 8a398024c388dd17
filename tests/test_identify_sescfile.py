"""Identified SESC files: held joints folded into the tree, write/load round trip, bad files,
and the controller running on one (`--sesc FILE`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sesc
from controller.core import ControllerCore, CoreConfig
from hil.identify import free_joints, identification_tree
from robot_emu import HOAP3_URDF, hoap3
from sesc.identify import Identification


def _q_model(model: sesc.Sesc, named: dict[str, float]) -> np.ndarray:
    return np.array([named.get(j, 0.0) for j in model.joint_names])


def test_fixed_joints_tree_is_the_robot_with_those_joints_held():
    full = sesc.Sesc(sesc.KinematicTree.from_urdf(HOAP3_URDF, root="R_FOOT"))
    tree, held = identification_tree(free_joints("arms"))  # legs, waist held (non-zero)
    reduced = sesc.Sesc(tree)
    assert reduced.nq == 8 and reduced.nb == 9
    assert reduced.total_mass == pytest.approx(full.total_mass, rel=1e-12)
    rng = np.random.default_rng(2)
    for _ in range(5):
        arms = dict(zip(reduced.joint_names, rng.uniform(-0.5, 0.5, 8), strict=True))
        q_full = _q_model(full, {**held, **arms})
        q_red = _q_model(reduced, arms)
        np.testing.assert_allclose(reduced.com(q_red), full.com(q_full), atol=1e-12)
        for frame in ("L_FOOT", "CHEST", "L_HAND"):
            for a, b in zip(reduced.frame_placement(q_red, frame),
                            full.frame_placement(q_full, frame), strict=True):  # fmt: skip
                np.testing.assert_allclose(a, b, atol=1e-12)
    with pytest.raises(sesc.SescInputError, match="not movable joints"):
        sesc.fixed_joints_tree(tree, {"no_such_joint": 0.0})


def _identification(model: sesc.Sesc, r: np.ndarray) -> Identification:
    return Identification(
        r=r, mu=np.full(model.nb, np.nan), rank=45, generic_rank=45, n_unknowns=66,
        condition_number=1e3, residual_rms_m=1e-4, n_postures=40,
        model=model.with_parameters(r, np.zeros(model.nb)),
    )  # fmt: skip


@pytest.fixture()
def urdf_file(tmp_path):
    """An identified SESC file holding the URDF's own r vectors (a perfect identification)."""
    tree, held = identification_tree(free_joints("all"))
    model = sesc.Sesc(tree)
    path = tmp_path / "ident.json"
    sesc.write_identified(path, _identification(model, model.r.copy()), fixed_joints=held,
                          metadata={"note": "test"})  # fmt: skip
    return path, model


def test_round_trip_and_the_controller_runs_on_it(urdf_file):
    path, model = urdf_file
    loaded = sesc.load_identified(path, HOAP3_URDF)
    np.testing.assert_array_equal(loaded.r, model.r)
    assert np.isnan(loaded.total_mass)  # not identifiable
    doc = json.loads(path.read_text())
    assert doc["complete"] is True and doc["metadata"] == {"note": "test"}
    # the controller on the file and on the URDF: the same commands, cycle by cycle
    cfgs = [CoreConfig(urdf_path=HOAP3_URDF, bus_joints=hoap3.BUS_JOINTS, variant="sesc-flat",
                       fixed_posture_rad=tuple(sorted(hoap3.DEFAULT_POSTURE_RAD.items())),
                       sesc_path=p) for p in (None, str(path))]  # fmt: skip
    cores = [ControllerCore(c) for c in cfgs]
    assert cores[1].model.nb == 22 < cores[0].model.nb
    q = np.array(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float)
    rng = np.random.default_rng(0)
    for k in range(30):
        meas = q + rng.normal(0, 1e-3, q.shape)
        outs = [c.step(k, meas, np.zeros(3), np.array([0, 0, 9.81])) for c in cores]
        np.testing.assert_allclose(outs[0].q_cmd_rad, outs[1].q_cmd_rad, atol=1e-9)
        q = outs[0].q_cmd_rad


def test_other_r_vectors_move_the_controllers_com(urdf_file, tmp_path):
    path, model = urdf_file
    r = model.r.copy()
    r[0] += [0.002, -0.001, 0.0]  # the root body's vector: the CoM moves by it (q-independent)
    other = tmp_path / "other.json"
    held = json.loads(path.read_text())["fixed_joints"]
    sesc.write_identified(other, _identification(model, r), fixed_joints=held)
    loaded = sesc.load_identified(other, HOAP3_URDF)
    q = _q_model(loaded, dict(hoap3.DEFAULT_POSTURE_RAD))
    np.testing.assert_allclose(loaded.com(q) - model.com(q), [0.002, -0.001, 0.0], atol=1e-12)


def _rewrite(path, tmp_path, **changes):
    doc = json.loads(path.read_text())
    doc.update(changes)
    out = tmp_path / "bad.json"
    out.write_text(json.dumps(doc))
    return out


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda p, t: t / "missing.json", "cannot read"),
        (lambda p, t: (t / "x.json").write_text("{oops") and t / "x.json", "not valid JSON"),
        (lambda p, t: _rewrite(p, t, format="other"), "not an identified SESC"),
        (lambda p, t: _rewrite(p, t, version=9), "version 9"),
        (lambda p, t: _rewrite(p, t, complete=False), "partial record"),
        (lambda p, t: _rewrite(p, t, fixed_joints={}), "do not match"),
        (lambda p, t: _rewrite(p, t, r_m=[[0.0, 0.0]]), "r_m must be"),
        (lambda p, t: _rewrite(p, t, fixed_joints={"nope": 0.0}), "not movable joints"),
    ],
)
def test_bad_files_are_one_line_errors(urdf_file, tmp_path, make, needle):
    path, _ = urdf_file
    bad = make(path, tmp_path)
    with pytest.raises(sesc.SescInputError, match=needle) as exc:
        sesc.load_identified(bad, HOAP3_URDF)
    assert "\n" not in str(exc.value)


def test_cli_refuses_a_bad_sesc_file_in_one_line(tmp_path, capsys):
    from hil.cli import main

    partial = tmp_path / "p.json"
    partial.write_text(json.dumps({"format": "sesc-identified", "version": 1, "complete": False}))
    assert main(["run", "--no-log", "--duration", "0.1", "--sesc", str(partial)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--sesc" in err[0] and "partial record" in err[0]
    assert main(["control", "--sesc", str(tmp_path / "none.json"), "--idle-timeout", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read" in err[0]


def test_hil_compare_row_for_an_identified_sesc_keeps_the_identification_section():
    from hil import compare
    from hil.runner import RunConfig

    page = "# Results\n\n## Identification (hil identify)\n\nfigures\n"
    row = compare.sesc_row_name("sesc-oracle", "/x/ident.json")
    moving = {"sesc-oracle": {"fell": False}, row: {"fell": False}}
    base = RunConfig(world={"mass_error": 0.1})
    new = compare.update_page(page, "fd", compare.markdown(moving, {}, base, "hil compare"))
    assert "## Identification (hil identify)\n\nfigures" in new
    assert "`sesc-oracle + ident.json`" in new and "mass_error" in new
