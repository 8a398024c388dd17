"""Issue 20, section 1: the fall after a robot silence (docs/soak.md, "1 h, 2026-12-17").

A 30 ms robot silence during the default ramp's fast pitch descent (10.447 s, the 1 h soak's
430.447 s at the same phase) made the robot fall 2 s later: after the servo hold the whole robot
rocks on its soles, the estimator read that rocking as ramp motion, and its rate, fed forward,
rocked the robot harder. The 14 s soak through the CLI, judged on the simulator's ground truth
by the soak's own criteria (no fall, CoM error max <= 25 mm, recovered within 2 s).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"

SILENCE_PLAN = """
name = "silence"
description = "the robot silence of the 1 h soak's fall, at the same ramp phase"
[criteria]
com_error_max_mm = 25.0
slope_error_max_deg = 6.0
recovery_s = 2.0
stall_s = 120.0
[[episode]]
kind = "bus"
fault = "silence"
node = "robot"
duration_s = 0.03
every_s = 1000
first_s = 10.447
"""


def _bus() -> str:
    return f"udp_multicast:{GROUP}@{19400 + (os.getpid() * 13) % 100}"


@pytest.mark.slow
def test_robot_silence_in_the_fast_pitch_descent_does_not_make_the_robot_fall(tmp_path):
    plan = tmp_path / "silence.toml"
    plan.write_text(SILENCE_PLAN)
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "soak", "--duration", "14", "--faults", str(plan)]
        + ["--no-log", "--json", "--bus", _bus()],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.stdout.strip(), proc.stderr
    rep = json.loads(proc.stdout.strip().splitlines()[-1])
    crit = rep["criteria"]
    (ep,) = rep["episodes"]
    assert ep["fault"] == "silence" and ep["detected"], ep
    # the silence really held the servos (the robot's 20 ms timeout), so the kick happened
    assert ep["servo_hold_s"] > 0.005, ep
    assert crit["never_fell"]["passed"], crit["never_fell"]
    assert ep["ok"], ep
    assert ep["com_error_max_mm"] <= 25.0, ep
    assert crit["com_error"]["passed"], crit["com_error"]
    assert crit["slope_error"]["passed"], crit["slope_error"]
    assert rep["passed"] and proc.returncode == 0, crit
