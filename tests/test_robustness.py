"""`hil robustness`: cells that meet their fault at the ramp's phase, run as soaks through the
campaign machinery, and the table, heat map and report they make.

References: the default ramp itself (the cell's ramp equals it from the blend's end on, at the
phase), the soak's own verdict (each cell is a `hil soak` run), PNG and CSV readers.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from hil.errors import UserError
from hil.robustness import (
    BLEND_S,
    T_FAULT_S,
    Cell,
    episode_toml,
    parse_faults,
    phases,
    ramp_csv,
)


def test_the_cells_ramp_is_the_default_ramp_at_the_phase(tmp_path):
    from robot_emu.ramp import DEFAULT_RAMP, parse_ramp

    phase = 10.447  # the 1 h soak's fall
    path = tmp_path / "r.csv"
    ramp_csv(phase, str(path), end_s=9.0)
    cell = parse_ramp(f"csv:{path}")  # the robot's own reader, with its limit checks
    t = np.arange(BLEND_S, 9.0, 0.001)
    got = np.array(cell.evaluate(t))
    ref = np.array(DEFAULT_RAMP.evaluate(t - T_FAULT_S + phase + 60.0))
    assert np.abs(got[:2] - ref[:2]).max() < np.radians(0.01)  # angles
    assert np.abs(got[2:] - ref[2:]).max() < np.radians(0.05)  # rates
    # at the fault the pitch descends at the default ramp's fastest, as in the 1 h soak
    _, _, _, pitch_rate = cell(T_FAULT_S)
    assert math.degrees(pitch_rate) == pytest.approx(-9.4, abs=0.1)
    start = np.array(cell.evaluate(np.array([0.0])))
    assert np.abs(start).max() < 1e-9  # level and at rest, like every soak's start


def test_phases_include_the_fastest_pitch_and_roll_instants():
    ph = phases(12)
    assert len(ph) == 12 and ph[0] == 0.5 and ph[2] == 10.5 and ph[6] == 30.5
    with pytest.raises(UserError, match="--phases 0: accepted 1..240"):
        phases(0)


@pytest.mark.parametrize(
    "text, match",
    [
        ("nope", "accepted kinds are robot_silence"),
        ("robot_silence:a/b", "magnitudes are numbers"),
        ("robot_silence:-3", "accepted magnitudes"),
    ],
)
def test_bad_fault_lists_are_one_line_errors(text, match):
    with pytest.raises(UserError, match=match) as info:
        parse_faults(text)
    assert "\n" not in str(info.value)


def test_every_kind_makes_a_plan_the_soak_accepts():
    from hil.faultplan import parse_plan, realise

    for kind, mags in parse_faults(None):
        cell = Cell(kind, mags[-1], 10.5)
        plan = parse_plan(episode_toml(cell), source=cell.name)
        (ep,) = realise(plan, T_FAULT_S + cell.duration_s + 2.5, seed=0)
        assert ep.start_s == T_FAULT_S and ep.duration_s == pytest.approx(cell.duration_s)


@pytest.mark.slow
def test_a_small_sweep_writes_its_table_heat_map_and_report(tmp_path):
    out = tmp_path / "sweep"
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "robustness", "--faults", "robot_silence:15",
         "--phases", "2", "--out", str(out), "--json",
         "--port-base", str(36000 + os.getpid() % 2000)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode in (0, 1), proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["cells"] == 2 and summary["target_cells"] == 2
    rows = list(csv.DictReader(open(out / "robustness.csv")))
    assert [r["phase_s"] for r in rows] == ["0.5", "30.5"]
    for r in rows:  # each cell is a soak of its own, judged by the soak
        assert r["error"] == "" and r["com_error_max_mm"] != ""
        name = Cell("robot_silence", 15, float(r["phase_s"])).name
        rep = json.load(open(out / "cells" / f"{name}.json"))
        assert rep["passed"] == (r["passed"] == "True")
        assert rep["episodes"][0]["start_s"] == T_FAULT_S
    assert summary["passed"] == sum(r["passed"] == "True" for r in rows)
    png = (out / "robustness.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert "robustness.png" in (out / "robustness.html").read_text()
    assert proc.returncode == (0 if summary["target_passed"] == 2 else 1)


def test_cells_an_interrupted_sweep_never_ran_are_not_run_not_failed(tmp_path):
    from hil.robustness import row, summarise, write_outputs

    ran = Cell("robot_silence", 15, 0.5)
    rep = {"passed": False, "criteria": {"never_fell": {"passed": False}}, "metrics": {},
           "episodes": [{"ok": False, "why": "fell", "com_error_max_mm": 300.0}]}  # fmt: skip
    rows = [row(ran, {"passed": False, "report": rep}), row(Cell("robot_silence", 15, 30.5), None)]
    assert rows[0]["passed"] is False and rows[1]["passed"] is None
    assert rows[1]["error"] == "not run"
    s = summarise(rows)
    assert (s["passed"], s["not_run"], s["target_passed"]) == (0, 1, 0)
    assert [f["phase_s"] for f in s["failed"]] == [0.5]  # the one that ran and failed
    paths = write_outputs(rows, str(tmp_path), "t")
    assert "1 not run (interrupted)" in open(paths["html"]).read()
