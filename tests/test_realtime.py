"""Real-time support: the udp_multicast bus's packing and kernel acceptance filter against stock
python-can, real-time scheduling requests, the robot's timing figures, `hil rt-check` and a
short `hil run --realtime`."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time

import can
import numpy as np
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from canlink.bus import LocalUdpMulticastBus, _Packer
from canlink.rt import (
    frozen_gc,
    node_cpu,
    node_scheduling,
    request_background,
    request_realtime,
)
from hil.rtcheck import verdict
from hil.session import THIN_MARGIN

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"


def _port(offset: int) -> int:
    return 20000 + (os.getpid() * 17 + 9000 + offset) % 30000


def test_packer_is_python_cans_pack_message_byte_for_byte():
    pk, rng = _Packer(), random.Random(1)
    for _ in range(3000):
        n = rng.choice([0, 1, 7, 8, 12, 16, 20, 24, 64])
        fd = n > 8 or rng.random() < 0.5
        ext = rng.random() < 0.3
        m = can.Message(
            timestamp=rng.random() * 1e9 if rng.random() < 0.5 else 0.0,
            arbitration_id=rng.randrange(0x20000000 if ext else 0x800),
            is_extended_id=ext,
            data=bytes(rng.randrange(256) for _ in range(n)),
            is_fd=fd,
            bitrate_switch=fd and rng.random() < 0.7,
            channel=rng.choice([None, "x"]),
            check=False,
        )
        assert pk.pack(m) == pack_message(m)


def test_kernel_acceptance_filter_keeps_only_matching_frames_stock_peers_see_all():
    port = _port(1)
    a = LocalUdpMulticastBus(GROUP, port=port, fd=True)
    f = LocalUdpMulticastBus(
        GROUP, port=port, fd=True, can_filters=[{"can_id": 0x100, "can_mask": 0x7FF}]
    )
    stock = can.Bus(interface="udp_multicast", channel=GROUP, port=port, fd=True)
    try:
        assert f.kernel_id_filter, "the filter should be attached in the kernel here"
        ids = [0x100, 0x300, 0x101, 5, 200, 0x100, 0x7FF]
        for i in ids:
            a.send(can.Message(arbitration_id=i, data=bytes(12), is_fd=True, is_extended_id=False))
        time.sleep(0.05)
        # the raw receive (no software filter) sees only what the kernel let through
        raw = []
        while (m := f._recv_internal(0.01)[0]) is not None:
            raw.append(m.arbitration_id)
        assert raw == [0x100, 0x100]
        got = []
        while (m := stock.recv(0.01)) is not None:
            got.append(m.arbitration_id)
        assert got == ids
        f.set_filters(None)  # removed: everything again (own frames still dropped)
        a.send(can.Message(arbitration_id=0x300, data=bytes(8), is_extended_id=False))
        time.sleep(0.02)
        assert f.recv(0.2).arbitration_id == 0x300
    finally:
        for b in (a, f, stock):
            b.shutdown()


def test_receive_queue_is_deep():
    import socket

    b = LocalUdpMulticastBus(GROUP, port=_port(2), fd=True)
    try:
        assert b._rx.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= 1 << 20
    finally:
        b.shutdown()


def test_realtime_requests_report_what_was_granted():
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:  # a child process: its scheduling dies with it
        granted = pool.apply(request_realtime, (node_cpu("robot"),))
        nice = pool.apply(request_background)
        pinned = pool.apply(_background_on, (node_cpu("controller"),))
    assert "SCHED_FIFO" in granted and "timer slack" in granted and "memory" in granted
    assert nice.startswith("nice")
    cpu = node_cpu("controller")
    if cpu is not None:  # the recorder beside the controller: every thread on its CPU
        assert pinned == (f"nice +10, CPU {cpu}", [cpu], [cpu])


def _background_on(cpu: int):
    import threading

    t = threading.Thread(target=time.sleep, args=(1.0,))
    t.start()  # a thread that exists before the request
    granted = request_background(cpu=cpu)
    other = sorted(os.sched_getaffinity(t.native_id))
    t.join()
    return granted, sorted(os.sched_getaffinity(0)), other


def _pinned_in_lockstep(role: str):
    with node_scheduling(role, realtime=False) as sched:
        inside = sorted(os.sched_getaffinity(0))
    return sched.granted, inside, sorted(os.sched_getaffinity(0))


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_lockstep_nodes_are_pinned_apart_and_restored():
    # wake-affine placement puts two nodes that wake each other on one core; lockstep pins
    # them as real time does, and gives the CPU set back when the loop ends
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        robot = pool.apply(_pinned_in_lockstep, ("robot",))
        ctrl = pool.apply(_pinned_in_lockstep, ("controller",))
    cpus = sorted(os.sched_getaffinity(0))
    assert robot == (f"CPU {cpus[0]}", [cpus[0]], cpus)
    assert ctrl == (f"CPU {cpus[-1]}", [cpus[-1]], cpus)


def test_frozen_gc_freezes_and_restores():
    import gc

    before = gc.get_freeze_count()
    with frozen_gc():
        assert gc.get_freeze_count() > before
    assert gc.get_freeze_count() == before


@pytest.mark.parametrize(
    "work, latency, wake, period, misses, fell, answer, lacking",
    [
        (400.0, 500.0, 20.0, 1000.0, 0, False, "holds", None),
        (700.0, 500.0, 50.0, 1000.0, 0, False, "holds, margin thin", "robot work"),
        (400.0, 900.0, 20.0, 1000.0, 0, False, "holds, margin thin", "controller latency"),
        (400.0, 500.0, 20.0, 1000.0, 5, False, "does not hold", None),  # 0.17 % misses
        (400.0, 500.0, 20.0, 1000.0, 2, False, "holds, margin thin", None),  # 0.067 %
        (980.0, 500.0, 40.0, 1000.0, 0, False, "does not hold", "robot work"),
        (200.0, 500.0, 350.0, 1000.0, 0, False, "does not hold", "timer wake-up"),
        (400.0, 500.0, 20.0, 1400.0, 0, False, "holds, margin thin", "SYNC jitter"),
        (400.0, 500.0, 20.0, 1000.0, 0, True, "does not hold", None),
    ],
)
def test_rt_check_verdict(work, latency, wake, period, misses, fell, answer, lacking):
    """Each part against its target (hil.session.TARGETS): the answer names the part that
    lacks headroom, with its figure."""
    timer = {"wakeup_p99_us": wake}
    run = {
        "sim_time_s": 3.0,
        "emulator_busy_p99_us": work,
        "answer_latency_p99_us": latency,
        "sync_period_p99_us": period,
        "deadline_misses": misses,
        "fell": fell,
    }
    v = verdict(1000.0, timer, run)
    assert v["answer"] == answer
    assert v["robot_margin_us"] == pytest.approx(1000.0 - work - wake)
    assert v["controller_margin_us"] == pytest.approx(1000.0 - latency)
    bad = [p["part"] for p in v["parts"] if p["status"] != "ok"]
    assert bad == ([lacking] if lacking else [])
    if lacking:
        assert any(w.startswith(lacking) for w in v["why"]), v["why"]
    if answer == "holds":
        assert v["margin_pct"] >= 100 * THIN_MARGIN and not v["why"]


def test_tight_timing_warning():
    from hil.session import tight_timing_warning

    assert tight_timing_warning(0.001, 500.0, 600.0, 0) is None
    msg = tight_timing_warning(0.001, 900.0, 600.0, 0)
    assert msg and "\n" not in msg and "900 us" in msg and "hil rt-check" in msg
    assert tight_timing_warning(0.001, 300.0, 400.0, 3) is not None  # misses already


def test_node_reports_its_work_and_the_command_latency():
    from tests.test_node_emulator import _run

    out, tr, _, _ = _run(2, "timing", duration_s=0.2)
    for name in ("emulator_busy", "command_latency"):
        p50, p99, mx = (out[f"{name}_{q}_us"] for q in ("p50", "p99", "max"))
        assert 0 < p50 <= p99 <= mx < 1e6
    # SYNC(k) wall times are increasing; the work of a cycle ends before the next SYNC
    assert (np.diff(tr["wall_s"]) > 0).all()
    period_us = np.diff(tr["wall_s"]) * 1e6
    assert out["emulator_busy_p50_us"] <= np.percentile(period_us, 50) + 1.0


def _hil(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_rt_check_bad_input_is_one_line():
    p = _hil("rt-check", "--seconds", "0.1")
    assert p.returncode == 2 and "--seconds" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_realtime_run_keeps_the_clock_and_reports_its_timing():
    """A short `hil run --realtime`: on a loaded 2-core machine its deadline figures are not
    judged here (bench/bench_loop.py and `hil rt-check` are); that it runs on the clock and
    reports every timing figure is."""
    bus = f"udp_multicast:{GROUP}@{_port(3)}"
    p = _hil("run", "--realtime", "--duration", "2", "--json", "--no-log", "--bus", bus)
    assert p.returncode in (0, 1), p.stderr
    out = json.loads(p.stdout)
    assert out["mode"] == "realtime" and out["sim_time_s"] == 2.0
    assert 0.9 < out["realtime_factor"] < 1.05  # the loop's own wall time: the clock
    for key in (
        "sync_period_p50_us",
        "sync_period_p99_us",
        "sync_period_max_us",
        "emulator_busy_p99_us",
        "command_latency_p99_us",
        "deadline_misses",
        "commands_late",
    ):
        assert out[key] is not None, key
    assert 990 <= out["sync_period_p50_us"] <= 1010
    assert "SCHED_FIFO" in out["rt_scheduling"]["emulator"]


@pytest.mark.slow
def test_realtime_clock_starts_at_the_first_answer_of_a_controller_started_later():
    """`hil emulate --realtime` first, `hil control --realtime` later: the robot repeats
    SYNC(0) and its sensors unchanged until the controller answers, the world still, and its
    1 kHz clock (and the run's wall time) starts there."""
    port = _port(4)
    bus = f"udp_multicast:{GROUP}@{port}"
    emu = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "emulate", "--realtime", "--duration", "1",
         "--no-log", "--json", "--connect-timeout", "60", "--bus", bus],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    syncs = []
    try:
        with can.Bus(interface="udp_multicast", channel=GROUP, port=port, fd=True) as peer:
            deadline = time.monotonic() + 120
            while len(syncs) < 2 and time.monotonic() < deadline:  # SYNC(0) and one copy
                m = peer.recv(timeout=1.0)
                if m is not None and m.arbitration_id == 0x80:
                    syncs.append((m.timestamp, bytes(m.data)))
        assert len(syncs) == 2, "no SYNC(0) twice from the waiting robot"
        ctl = _hil("control", "--realtime", "--bus", bus, "--json")
        out, err = emu.communicate(timeout=120)
    finally:
        emu.kill()
    assert emu.returncode == 0, err
    assert syncs[0][1] == syncs[1][1]  # the same frame again: SYNC(0), same counter and CRC
    assert 0.05 < syncs[1][0] - syncs[0][0] < 1.0
    emu_out, ctl_out = json.loads(out), json.loads(ctl.stdout)
    assert emu_out["connected"] and not emu_out["fell"]
    assert 0.9 < emu_out["realtime_factor"] < 1.05  # the wait is not the run's
    assert emu_out["sync_period_max_us"] < 500e3  # nor a SYNC period
    assert emu_out["commands_accepted"] >= 900
    assert ctl_out["cycles"] >= 900
