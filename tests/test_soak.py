"""`hil soak` end to end: processes over udp_multicast, default fault plan, JUnit output.

The suite runs the issue's ~60 s simulated soak with the default plan and the wire-timing model:
about 2.5 min wall on this 2-core machine (the loop runs at ~0.45x real time).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"


def _bus(offset: int) -> str:
    return f"udp_multicast:{GROUP}@{20000 + (os.getpid() * 11 + 7000 + offset) % 20000}"


def _soak(*args: str, timeout: float = 900):
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "soak", "--json", "--no-log", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    out = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.stdout.strip() else None
    return proc.returncode, out, proc.stderr


def test_bad_input_exits_2_with_one_line():
    for args in (["--duration", "-5"], ["--faults", "/no/such.toml"], ["--duration", "2x"]):
        proc = subprocess.run(
            [sys.executable, "-m", "hil.cli", "soak", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_short_soak_with_the_default_plan_reconciles_every_frame(tmp_path):
    junit = tmp_path / "soak.xml"
    rc, rep, err = _soak(
        "--duration", "60", "--bus", _bus(1), "--junit", str(junit), "--wire-timing"
    )  # fmt: skip
    assert rep is not None, err
    inj = rep["counters"]
    # faults were really injected, and the receivers saw them
    assert inj["robot"]["babble"] > 0 and inj["controller"]["silenced"] > 0
    assert rep["reconciliation"]["ok"], rep["reconciliation"]
    # the wire model at the DBC's bitrates: late controller frames only under the faults
    # (babble floods, duplicates), few, and explained by the reconciliation above
    # (the nominal schedule meets every deadline: a command is late only when the robot stepped
    # on without it, a lockstep timeout on a loaded host, and it shares the next cycle's wire)
    w = rep["wire"]
    assert w["peer_frames"] > 0 and w["peer_frames_late"] < 0.01 * w["peer_frames"], w
    assert inj["robot"]["rx_corrupted"] >= inj["controller"]["corrupted"]
    suite = ET.parse(junit).getroot().find("testsuite")
    names = [tc.get("name") for tc in suite.findall("testcase")]
    assert names == list(rep["criteria"])
    assert int(suite.get("failures")) == sum(not v["passed"] for v in rep["criteria"].values())
    assert rc == (0 if rep["passed"] else 1)
    assert rep["criteria"]["no_crash_no_hang"]["passed"]
    # Every episode degrades safely and recovers, the controller kill included: the restarted
    # controller reads the slope from the posture it finds (controller/core.py, join).
    bad = [e for e in rep["episodes"] if not e["ok"]]
    assert not bad, bad
    assert rep["criteria"]["com_error"]["passed"], rep["criteria"]["com_error"]
    # silences: the robot resumes on the next SYNC/command (hold only for the silence itself)
    sil = [e for e in rep["episodes"] if e["fault"] == "silence"]
    assert len(sil) >= 2 and all(e["ok"] and e["servo_hold_s"] < 0.05 for e in sil), sil
    # the kill lasts its planned 0.1 s of simulated time, whatever the restart's wall time:
    # servo hold from 20 ms after the kill until the new controller's first command
    (kill,) = [e for e in rep["episodes"] if e["fault"] == "kill"]
    assert kill["detected"] and 0.06 <= kill["servo_hold_s"] <= 0.15, kill
    # Memory flat (traces spooled to files, streaming timing): each node's RSS from 10 s to the
    # end, measured by the parent in /proc; per-cycle lists (0.8 kB/cycle) would add ~40 MB.
    for node in ("robot", "controller"):
        m = rep["memory"][node]
        assert m is not None and m["to_s"] >= 59.0, rep["memory"]
        assert m["end_mb"] - m["start_mb"] < 4.0, (node, m)


@pytest.mark.slow
def test_no_faults_means_nothing_lost_or_rejected():
    rc, rep, err = _soak("--duration", "4", "--faults", "none", "--bus", _bus(2))
    assert rep is not None, err
    for node in ("robot", "controller"):
        c = rep["counters"][node]
        assert c["rx_lost"] == c["rx_corrupted"] == c["rx_repeated"] == c["rx_reordered"] == 0
    assert rep["episodes"] == [] and rep["reconciliation"]["ok"]
