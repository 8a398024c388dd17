"""Lockstep that predicts real time for slow controllers (`--deadline-us`), the answers'
latency every lockstep summary reports, and the warning when real time would miss.

Reference: a peer that answers each SYNC after a delay it chooses (even cycles fast, odd ones
slower than the budget) and times itself; the robot must drop exactly its slow answers.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

import canlink
from robot_emu.hoap3 import COUNTS_PER_RAD, DEFAULT_POSTURE_RAD
from robot_emu.node import EmulatorConfig, EmulatorNode


class SlowPeer(threading.Thread):
    """Answers cycle k fast_s (even k) or slow_s (odd k) after the robot sent SYNC(k), and
    notes when it actually answered (on a loaded host a fast answer may be late too)."""

    def __init__(self, spec: str, fast_s: float, slow_s: float) -> None:
        super().__init__(daemon=True)
        c = canlink.load_contract("fd")
        self.bus = canlink.open_bus(spec, fd=True)
        self.rx, self.tx = c.controller_rx(), c.controller_tx()
        self.q = np.rint(
            np.array([DEFAULT_POSTURE_RAD[j] for j in c.bus_joints]) * COUNTS_PER_RAD
        ).astype(np.int64)
        self.fast_s, self.slow_s = fast_s, slow_s
        self.delays: dict[int, float] = {}
        self.stop = threading.Event()

    def run(self) -> None:
        t_sync = {}
        while not self.stop.is_set():
            msg = self.bus.recv(0.02)
            if msg is None:
                continue
            ev = self.rx.feed(msg)
            if isinstance(ev, canlink.Sync):  # when the robot sent it (the bus's timestamp)
                t_sync[ev.cycle] = msg.timestamp
            elif isinstance(ev, canlink.SensorPacket):
                k = ev.cycle
                target = t_sync[k] + (self.slow_s if k % 2 else self.fast_s)
                while time.time() < target:
                    time.sleep(0.0001)
                cmd = self.tx.command(canlink.CommandPacket(k, self.q, 0))
                self.delays[k] = time.time() - t_sync[k]  # what the robot will see
                for m in cmd:
                    self.bus.send(m)

    def close(self) -> None:
        self.stop.set()
        self.join(5)
        self.bus.shutdown()


def _run(deadline_s: float | None, tag: str):
    spec = f"virtual:deadline-{tag}-{os.getpid()}"
    peer = SlowPeer(spec, fast_s=0.0002, slow_s=0.004)
    peer.start()
    node = EmulatorNode(
        EmulatorConfig(bus=spec, duration_s=0.4, deadline_s=deadline_s, lockstep_timeout_s=0.5)
    )
    try:
        summary = node.run()
    finally:
        node.close()
        peer.close()
    return summary, peer.delays


def test_lockstep_with_a_deadline_drops_the_answers_real_time_would_miss():
    summary, delays = _run(0.001, "on")
    slow = sum(1 for k, d in delays.items() if d > 0.001 and k < 399)
    fast = sum(1 for k, d in delays.items() if d < 0.001 and k < 399)
    assert slow > 150 and fast > 50  # (on a loaded host some fast answers come late too)
    # every slow answer dropped as late and counted a deadline miss, the fast ones applied
    assert summary["deadline_misses"] == summary["commands_late"]
    assert abs(summary["deadline_misses"] - slow) <= 2, (summary["deadline_misses"], slow)
    assert abs(summary["commands_accepted"] - fast) <= 2
    assert summary["commands_timed_out"] == 0  # late is not lost
    assert summary["answer_over_budget_pct"] == pytest.approx(100 * slow / (slow + fast), abs=1)
    assert summary["answer_latency_max_us"] >= 4000 and summary["latency_budget_us"] == 1000
    (w,) = summary["warnings"]
    assert "deadline miss" in w and "1000 us" in w


def test_without_a_deadline_lockstep_applies_every_answer_and_warns():
    summary, delays = _run(None, "off")
    assert summary["deadline_misses"] == 0 and summary["commands_late"] == 0
    assert summary["commands_accepted"] >= 398
    # the warning tells the author what real time will do
    slow = sum(1 for k, d in delays.items() if d > 0.001 and k < 399)
    assert summary["answer_over_budget_pct"] == pytest.approx(100 * slow / 399, abs=1)
    assert summary["warnings"] and "in real time each is a deadline miss" in summary["warnings"][0]


def test_deadline_is_refused_in_real_time_and_out_of_range():
    with pytest.raises(ValueError, match="lockstep only"):
        EmulatorConfig(mode="realtime", deadline_s=0.001)
    with pytest.raises(ValueError, match="accepted 10 us"):
        EmulatorConfig(deadline_s=5.0)


def test_deadline_flag_bad_input_is_one_line():
    import subprocess
    import sys

    for args, match in (
        (["run", "--realtime", "--deadline-us", "1000"], "lockstep only"),
        (["emulate", "--deadline-us", "3"], "accepted 10..1e6 us"),
    ):
        p = subprocess.run([sys.executable, "-m", "hil.cli", *args, "--duration", "1"],
                           capture_output=True, text=True, timeout=60)  # fmt: skip
        assert p.returncode == 2 and match in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1
