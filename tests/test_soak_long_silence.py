"""A robot silence longer than 128 cycles in a lockstep soak (issue 20, the sweep's 200 ms cells).

Each cycle of a silence used to cost a lockstep timeout of wall time (the robot waited for the
answer to a SYNC that never went out): 200 ms of silence were 2 s of quiet bus, the
controller's idle timeout, and the controller quit. And a gap of >= 128 frames wraps the 8-bit
E2E counter: the receiver rejects one frame per ID as reordered, which the reconciliation
must explain, not flag.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

import canlink
from hil.faultplan import Episode
from hil.soak_verdict import counter_wraps, reconcile

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"

PLAN = """
name = "long-silence"
[criteria]
com_error_max_mm = 25.0
slope_error_max_deg = 6.0
recovery_s = 2.0
stall_s = 120.0
[[episode]]
kind = "bus"
fault = "silence"
node = "robot"
duration_s = 0.25
every_s = 1000
first_s = 3.0
"""


def _counts(**kw) -> dict:
    base = dict.fromkeys(("dropped", "burst_dropped", "silenced", "corrupted", "reordered",
                          "delayed", "duplicated", "babble"), 0)  # fmt: skip
    base.update({f"rx_{n}": 0 for n in ("lost", "repeated", "reordered", "corrupted",
                                          "bad_length", "unknown_id", "secoc_replayed",
                                          "secoc_unauthenticated", "secoc_stale")})  # fmt: skip
    base.update(kw)
    return base


def test_counter_wraps_counts_the_ids_of_each_long_silence():
    c = canlink.load_contract(profile="fd")
    robot_ids = sum(s.sender == "ROBOT" for s in c.specs.values())
    ctrl_ids = len(c.specs) - robot_ids
    eps = [
        Episode("bus", "silence", 1.0, 0.2, node="robot"),
        Episode("bus", "silence", 5.0, 0.1, node="robot"),  # 100 cycles: no wrap
        Episode("bus", "silence", 9.0, 0.5, node="controller"),
        Episode("sensor", "frozen", 2.0, 0.5),
    ]
    assert counter_wraps(eps, c) == {"robot": robot_ids, "controller": ctrl_ids}
    # the wrap explains the rejected frames at the receiver, and nothing more
    inj = {"robot": _counts(silenced=200 * robot_ids), "controller": _counts(rx_lost=0)}
    inj["controller"]["rx_reordered"] = robot_ids
    assert not reconcile(inj, 0, 0)["ok"]
    assert reconcile(inj, 0, 0, wraps={"robot": robot_ids})["ok"]
    inj["controller"]["rx_reordered"] = robot_ids + 1
    assert not reconcile(inj, 0, 0, wraps={"robot": robot_ids})["ok"]


@pytest.mark.slow
def test_a_250_ms_robot_silence_keeps_the_controller_and_reconciles(tmp_path):
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)
    port = 20000 + (os.getpid() * 13 + 9100) % 20000
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "soak", "--json", "--no-log", "--duration", "6",
         "--faults", str(plan), "--bus", f"udp_multicast:{GROUP}@{port}"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    rep = json.loads(proc.stdout.strip().splitlines()[-1])
    ctrl, robot = rep["counters"]["controller"], rep["counters"]["robot"]
    # the controller lived through the silence: it answered the cycles after it
    assert ctrl["cycles"] >= robot["cycles"] - 250 - 5, (ctrl["cycles"], robot["cycles"])
    assert robot["silenced"] > 0
    # the counter wrapped (250 frames of each per-cycle ID), and that is explained
    assert ctrl["rx_reordered"] > 0
    assert rep["reconciliation"]["ok"], rep["reconciliation"]
    ep = rep["episodes"][0]
    assert ep["ok"], ep
    assert rep["passed"] and proc.returncode == 0, rep["criteria"]
