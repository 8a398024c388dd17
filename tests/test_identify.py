"""`hil identify` on the emulator over udp_multicast: a short identification recovers a known
perturbation of the robot's masses; bad inputs and failed procedures are one-line errors that
never leave a partial result looking complete."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

import sesc
from hil import identify as ident
from hil.errors import UserError
from robot_emu import HOAP3_URDF
from robot_emu.world import perturb_urdf

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
ERROR = {"mass_error": 0.10, "com_error_m": 0.005}
#: The short version: the 8 arm joints (9 bodies, 19 identifiable combinations), legs held.
SHORT = ["--joints", "arms", "--postures", "14", "--tilt-deg", "6", "--move", "0.4",
         "--settle", "0.5", "--measure", "0.25", "--tilt-change", "1.5"]  # fmt: skip


def bus_spec(offset: int) -> str:
    return f"udp_multicast:{GROUP}@{20000 + (os.getpid() * 7 + offset) % 20000}"


def hil(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


def _one_line_error(proc: subprocess.CompletedProcess, needle: str) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """One short identification of a robot with model error (seed 0)."""
    folder = tmp_path_factory.mktemp("identify")
    cfg = folder / "err.toml"
    cfg.write_text("[world]\nmass_error = 0.10\ncom_error_m = 0.005\n")
    out = folder / "ident.json"
    proc = hil("identify", *SHORT, "--config", str(cfg), "--bus", bus_spec(1), "--out",
               str(out), "--json")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), out


def _true_and_urdf_models():
    tree, held = ident.identification_tree(ident.free_joints("arms"))
    text = perturb_urdf(open(HOAP3_URDF, encoding="utf-8").read(), 0, **ERROR)
    true_tree = sesc.KinematicTree.from_urdf_string(text, root="R_FOOT")
    return sesc.Sesc(sesc.fixed_joints_tree(true_tree, held)), sesc.Sesc(tree)


def test_short_identification_recovers_the_perturbation(short_run):
    summary, out = short_run
    for key in ("postures", "rank", "n_unknowns", "heldout_rms_mm", "heldout_max_mm",
                "urdf_heldout_rms_mm", "urdf_heldout_max_mm", "out"):  # fmt: skip
        assert key in summary
    assert summary["out"] == str(out) and os.path.exists(summary["plot"])
    assert summary["rank"] == 19 < summary["n_unknowns"] == 27  # axis components merge
    assert summary["postures"] >= 12  # a posture still rocking after 0.5 s is rejected
    model = sesc.load_identified(out, HOAP3_URDF)
    true, urdf = _true_and_urdf_models()
    # Judged against the true (perturbed) model, which only the emulator knows: new arm
    # postures (drawn like the procedure's, another seed) on tilts within the identified range.
    rng = np.random.default_rng(7)
    geo = ident.Geometry(urdf.tree)
    plan = ident.make_plan(ident.IdentifyConfig(joints="arms", postures=300, seed=99), 0.001)
    q = np.array([geo.q_model(r) for r in plan.refs])
    rots = np.array([geo.base_rotation(u) for u in _ups(rng, 300, 6.0)])
    tp = true.com(q, base_rotation=rots)[:, :2]
    e_id = np.linalg.norm(model.com(q, base_rotation=rots)[:, :2] - tp, axis=1)
    e_urdf = np.linalg.norm(urdf.com(q, base_rotation=rots)[:, :2] - tp, axis=1)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert rms(e_urdf) > 0.8e-3  # the perturbation is visible
    assert rms(e_id) < rms(e_urdf) / 3, (rms(e_id), rms(e_urdf))
    # and on the robot's own held-out postures, measured by its FSRs
    assert summary["heldout_rms_mm"] < summary["urdf_heldout_rms_mm"]


def _ups(rng, n, max_deg):
    """Up directions in the right sole frame for random ramp tilts up to max_deg."""
    from controller.core import ramp_rotation

    tree, _ = ident.identification_tree(ident.free_joints("arms"))
    R = ident.Geometry(tree).R_ramp_foot
    angles = np.radians(rng.uniform(-max_deg, max_deg, (n, 2))) / np.sqrt(2.0)
    return [R.T @ ramp_rotation(*a).T @ np.array([0.0, 0.0, 1.0]) for a in angles]


def _measurements(out):
    doc = json.loads(open(out).read())
    return [ident.Measurement.from_dict(m) for m in doc["metadata"]["measurements"]]


def test_solve_refuses_no_tilt_too_few_and_degenerate(short_run):
    _, out = short_run
    ms = _measurements(out)
    cfg = ident.IdentifyConfig(joints="arms", postures=len(ms))
    level = [m for m in ms if m.group == 0]
    same = [ident.Measurement(**{**m.__dict__, "index": i, "group": 0})
            for i, m in enumerate(level * 3)]  # fmt: skip
    with pytest.raises(UserError, match="no tilt"):
        ident.solve(cfg, same)
    with pytest.raises(UserError, match="too few postures"):
        ident.solve(cfg, ms[:9])
    frozen = [ident.Measurement(**{**m.__dict__, "q_rad": ms[0].q_rad}) for m in ms]
    with pytest.raises(UserError, match="degenerate postures"):
        ident.solve(cfg, frozen)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--postures", "8"], "too few"),
        (["--joints", "arms", "--postures", "12"], "too few"),
        (["--tilt-deg", "0"], "the base must tilt"),
        (["--tilt-deg", "45"], "--tilt-deg"),
        (["--level-postures", "3"], "--external only"),
        (["--settle", "0"], "--settle"),
        (["--heldout", "0.9"], "--heldout"),
        (["--bus", "udp_multicast:fe80::1@1"], "ff11"),  # not multicast: refused,
    ],
)
def test_bad_input_is_one_line_and_nothing_runs(tmp_path, capsys, args, needle):
    from hil.cli import main

    t0 = time.monotonic()
    assert main(["identify", "--out", str(tmp_path / "x.json"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not os.path.exists(tmp_path / "x.json")
    assert time.monotonic() - t0 < 20  # refused before any robot starts


def test_bad_world_key_is_one_line(tmp_path, capsys):
    from hil.cli import main

    cfg = tmp_path / "e.toml"
    cfg.write_text("[world]\nmass_eror = 0.1\n")
    assert main(["identify", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mass_eror" in err[0]


def test_a_robot_that_falls_gives_a_one_line_error_and_only_a_partial_record(tmp_path):
    bus = bus_spec(2)
    emu = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "emulate", "--bus", bus, "--lockstep", "--duration",
         "20", "--ramp", "constant:roll=24", "--no-log"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        out = tmp_path / "ident.json"
        proc = hil("identify", "--external", "--bus", bus, "--out", str(out), "--json", timeout=120)
        line = _one_line_error(proc, "the robot fell")
        assert "partial.json" in line
    finally:
        emu.terminate()
        emu.wait(30)
    assert not out.exists()  # nothing that looks complete
    partial = tmp_path / "ident.partial.json"
    doc = json.loads(partial.read_text())
    assert doc["complete"] is False and "the robot fell" in doc["reason"]
    with pytest.raises(sesc.SescInputError, match="partial record"):
        sesc.load_identified(partial, HOAP3_URDF)


def test_an_arms_only_sesc_is_refused_by_hil_run(short_run, capsys):
    from hil.cli import main

    _, out = short_run
    assert main(["run", "--no-log", "--duration", "0.1", "--sesc", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bus joints held" in err[0]
