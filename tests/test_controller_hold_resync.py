"""Two ways a controller's commands stop acting, on the sweep's fastest phases (issue 20).

1. A controller whose commands stop acting (its transmitter silent, issue 20's sweep) starts its
law again from the measured posture when ROBOT_STATUS reports the servo hold.

Against the simulator's truth: PyBullet in process (bench/closed_loop.py, the soak's controller
silence, ROBOT_STATUS through the DBC codec), on the sweep's cell at phase 35.5 s of the default
ramp (pitching at 9.4 deg/s when the fault hits). A 200 ms robot silence holds the servos the
same way and the robot stands; a 200 ms controller silence fell (the law went on from its own
undelivered commands, and the first command to arrive jumped the held posture to them).

2. A controller killed for 100 ms and started again joins a robot on a ramp turning at 9 deg/s:
its slope smoothing started from rest, and the rocking detector took the estimator's rate
converging for rocking and held the feed-forward at 0 for 0.4 s (28 mm; with the true slope,
9 mm). CoreConfig.join_settle_s lets the detector start from the converged rate."""

from __future__ import annotations

import pytest
from closed_loop_util import closed_loop

from hil.robustness import T_FAULT_S, ramp_csv


def _kill_cell(tmp_path, spec: dict) -> dict:
    ramp = tmp_path / "kill.csv"
    seconds = T_FAULT_S + 0.1 + 2.3
    ramp_csv(5.5, str(ramp), end_s=seconds)
    faults = (("controller_kill", T_FAULT_S, 0.1),)
    return closed_loop().run(spec, seconds, ramp=f"csv:{ramp}", delay=1, faults=faults)


@pytest.mark.slow
def test_a_100_ms_kill_on_a_turning_ramp_joins_within_the_criteria(tmp_path):
    r = _kill_cell(tmp_path, {})
    assert not r["fell"] and r["com_error_max_mm"] <= 20.0, r  # 14 mm here
    old = _kill_cell(tmp_path, {"join_settle_s": 0.0})  # the join before the fix
    assert old["com_error_max_mm"] > 25.0, old  # 27.9 mm


def _cell(tmp_path, resync: bool) -> dict:
    cl = closed_loop()
    if not resync:  # the controller before the fix: ROBOT_STATUS's servo hold ignored
        cl.ControllerCore = type("NoResync", (cl.ControllerCore,), {"restart_law": lambda s: None})
    ramp = tmp_path / "ramp.csv"
    seconds = T_FAULT_S + 0.2 + 2.3  # the cell of `hil robustness`: 2 s to recover, 0.3 s tail
    ramp_csv(35.5, str(ramp), end_s=seconds)
    faults = (("controller_silence", T_FAULT_S, 0.2),)
    return cl.run({}, seconds, ramp=f"csv:{ramp}", delay=1, faults=faults)  # as the node


@pytest.mark.slow
def test_a_200_ms_controller_silence_on_a_pitching_ramp_stands_within_the_criteria(tmp_path):
    r = _cell(tmp_path, resync=True)
    assert not r["fell"], r
    assert r["com_error_max_mm"] <= 25.0, r  # the soak's criterion
    old = _cell(tmp_path, resync=False)  # the reference that it is the resync that does it
    assert old["fell"] or old["com_error_max_mm"] > 25.0, old
