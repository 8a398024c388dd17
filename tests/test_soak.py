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

import numpy as np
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


KILL_PLAN = """
name = "kill"
[criteria]
com_error_max_mm = 25.0
slope_error_max_deg = 6.0
recovery_s = 2.0
stall_s = 120.0
[[episode]]
kind = "node"
fault = "kill"
node = "controller"
duration_s = 0.1
every_s = 1000
first_s = 5.0
"""


@pytest.mark.slow
def test_realtime_soak_replaces_a_killed_controller_at_the_planned_instant(tmp_path):
    """1 kHz on the wall clock: the robot keeps its clock through the kill (servo hold after
    20 ms), and the controller started ahead joins the tilted, moving robot at the planned
    cycle, not after a start-up of seconds; the run is judged as in lockstep, plus misses."""
    from canlink.records import load_records
    from hil.faultplan import parse_plan
    from hil.soak import SoakConfig, run_soak

    rep = run_soak(
        SoakConfig(duration_s=8.0, plan=parse_plan(KILL_PLAN), realtime=True, bus=_bus(3)),
        show_progress=False,
        out_dir=str(tmp_path / "rt"),
    )
    assert rep["mode"] == "realtime" and "deadline_misses" in rep["criteria"]
    (kill,) = rep["episodes"]
    assert kill["ok"] and kill["detected"], kill
    assert 0.06 <= kill["servo_hold_s"] <= 0.12, kill  # 20 ms to 100 ms after the kill
    assert rep["kills"] == [{"t_s": 5.0, "label": kill["label"], "restart_t_s": 5.1}]
    # the robot's ticks stayed 1 ms apart through the kill (its clock is the wall's)
    truth = load_records(str(tmp_path / "rt" / "truth.npy"))
    period_ms = np.diff(truth["wall_s"][4900:5300]) * 1e3
    assert np.median(period_ms) == pytest.approx(1.0, abs=0.02)
    first = load_records(str(tmp_path / "rt" / "controller-1.npy"))["cycle"][0]
    assert 5099 <= first <= 5105, first  # the replacement's first command
    # every tick outside the kill without a command is counted against the bound
    dm = rep["deadline_misses"]
    assert dm["cycles_outside_windows"] > 7000 and dm["ok"] == (dm["unexplained_pct"] < 0.1)


def test_realtime_soak_refuses_lockstep_only_options():
    for extra in (["--wire-timing"], ["--strict-lockstep"]):
        proc = subprocess.run(
            [sys.executable, "-m", "hil.cli", "soak", "--realtime", "--duration", "2", *extra],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "lockstep only" in proc.stderr


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return out


def test_a_killed_soak_leaves_no_node_running():
    """SIGKILL of `hil soak` (an out-of-memory kill, a CI timeout): its robot and controller
    processes die with it (they ask the kernel for it: PR_SET_PDEATHSIG), and free their
    cores."""
    import signal
    import time

    p = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "soak", "--duration", "60", "--no-log", "--json",
         "--bus", _bus(4)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        t0 = time.monotonic()
        while len(_children(p.pid)) < 3 and time.monotonic() - t0 < 120:  # + resource tracker
            time.sleep(0.5)
        kids = _children(p.pid)
        assert len(kids) >= 3, kids
        time.sleep(2.0)  # the nodes are running
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    t0 = time.monotonic()
    alive = kids
    while alive and time.monotonic() - t0 < 10:
        time.sleep(0.2)
        alive = [k for k in kids if os.path.exists(f"/proc/{k}") and _state(k) != "Z"]
    assert not alive, [open(f"/proc/{k}/cmdline").read() for k in alive]


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"
