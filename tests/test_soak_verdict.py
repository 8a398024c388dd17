"""The soak's episode verdict on synthetic traces: recovery judged after the episode's own end."""

from __future__ import annotations

import numpy as np

from hil.faultplan import Episode
from hil.soak_verdict import evaluate_episode

CRIT = {"com_error_max_mm": 25.0, "recovery_s": 2.0}


def _truth(hold_until_s: float) -> dict:
    t = np.arange(0.0, 3.0, 0.001)
    n = t.size
    hold = (t >= 1.02) & (t < hold_until_s)  # the 20 ms timeout, then held until commands return
    return {
        "t_s": t,
        "com_proj_x_m": np.zeros(n), "support_x_m": np.zeros(n),
        "com_proj_y_m": np.full(n, 0.003), "support_y_m": np.zeros(n),
        "servo_hold": hold, "command_ok": ~hold,
        "stability_margin_m": np.full(n, 0.04), "fell": np.zeros(n, dtype=bool),
    }  # fmt: skip


def _judge(hold_until_s: float, next_start_s: float | None) -> dict:
    e = Episode("bus", "silence", 1.0, 0.03, node="robot")
    return evaluate_episode(e, _truth(hold_until_s), None, {}, CRIT, 0.001, next_start_s)


def test_a_next_episode_soon_after_does_not_judge_this_one_by_its_own_hold():
    # the 1 h soak's case: a controller silence 0.18 s after a 30 ms robot silence
    r = _judge(1.034, next_start_s=1.211)
    assert r["recovered"] and r["ok"], r
    assert r["detected"] and r["servo_hold_s"] == 0.014


def test_a_hold_that_outlasts_the_release_is_not_recovered():
    r = _judge(1.15, next_start_s=1.211)
    assert r["recovered"] is False and "not recovered" in r["why"]
    r = _judge(3.0, next_start_s=None)  # never released
    assert r["recovered"] is False


def test_an_isolated_episode_is_judged_at_its_recovery_time():
    assert _judge(1.034, next_start_s=None)["ok"]
