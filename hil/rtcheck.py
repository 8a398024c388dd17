"""`hil rt-check`: will 1 kHz real time hold on this machine, and with what margin?

Two measurements, each in the scheduling a real-time run gets (canlink.rt: SCHED_FIFO, one CPU
per node, 1 ns timer slack, locked memory; whatever of it the machine grants):

1. Timer wake-up: a process on the robot's CPU sleeps until each 1 ms tick the way the robot
   node does (a receive with a timeout) and notes how late it woke.
2. The loop itself: a short `hil run --realtime` (emulator and controller processes on one
   udp_multicast bus): the robot's work per cycle (from its SYNC to the next sensors ready),
   the command latency it sees (SYNC(k) to the arrival of the answer to k) and the deadline
   misses.

Margins are what is left of the cycle period: robot = period - (work p99 + wake-up p99),
controller = period - latency p99. Real time holds when both are positive and misses stay
under 0.1 %. Each part (robot work, controller latency, timer wake-up, SYNC jitter) is judged
against its target in hil.session.TARGETS, and the answer names the one lacking headroom.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import platform
import select
import socket
import time

import numpy as np

from hil.session import MISS_LIMIT, MISS_TARGET, TARGETS


def _timer_probe(seconds: float, period_s: float, cpu, out) -> None:
    """Child: sleep until each tick with select() (as the robot's receive does); lateness."""
    from canlink.rt import request_realtime

    granted = request_realtime(cpu)
    a, b = socket.socketpair()  # nothing ever arrives: select() sleeps until the timeout
    n = max(1, int(seconds / period_s))
    late = np.empty(n)
    t0 = time.monotonic() + 0.01
    for k in range(n):
        tick = t0 + k * period_s
        remaining = tick - time.monotonic()
        if remaining > 0:
            select.select((a,), (), (), remaining)
        late[k] = time.monotonic() - tick
    a.close()
    b.close()
    out.put((granted, late))


def timer_jitter(seconds: float = 1.0, period_s: float = 0.001) -> dict:
    """Wake-up lateness (us) of timed sleeps on the robot's CPU with real-time scheduling."""
    from canlink.rt import node_cpu

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_timer_probe, args=(seconds, period_s, node_cpu("robot"), q))
    p.start()
    granted, late = q.get(timeout=60 + 2 * seconds)
    p.join(10)
    us = np.asarray(late) * 1e6
    return {
        "scheduling": granted,
        "wakeup_p50_us": round(float(np.percentile(us, 50)), 1),
        "wakeup_p99_us": round(float(np.percentile(us, 99)), 1),
        "wakeup_max_us": round(float(us.max()), 1),
    }


def verdict(period_us: float, timer: dict, run: dict) -> dict:
    """Each part against its target (hil.session.TARGETS), the margins and the plain answer.

    A part is "ok" under its target, "thin" between its target and its limit, "lacks" past
    its limit; the robot's limit counts its work and the timer's wake-up together (both must
    fit in the period). Real time "does not hold" if the robot fell, a part lacks headroom or
    misses reach MISS_LIMIT; it "holds, margin thin" if a part is thin or misses pass
    MISS_TARGET; else it "holds". ``answer_latency_p99_us`` falls back to the command
    latency the robot saw when the run has no answer timestamps."""
    n = max(1, round(run["sim_time_s"] * 1e6 / period_us))
    figures = {**run, "wakeup_p99_us": timer.get("wakeup_p99_us")}
    if figures.get("answer_latency_p99_us") is None:
        figures["answer_latency_p99_us"] = run.get("command_latency_p99_us")
    wake = timer.get("wakeup_p99_us") or 0.0
    parts = []
    for t in TARGETS:
        v = figures.get(t.figure)
        if v is None:
            parts.append({"part": t.part, "figure": t.figure, "measured_us": None,
                          "status": "unknown", "what": t.what})  # fmt: skip
            continue
        used = v + wake if t.part == "robot work" else v
        status = "ok" if used <= t.target * period_us else "thin"
        if used > t.limit * period_us:
            status = "lacks"
        parts.append(
            {
                "part": t.part,
                "figure": t.figure,
                "measured_us": round(float(v), 1),
                "target_us": round(t.target * period_us, 1),
                "limit_us": round(t.limit * period_us, 1),
                "headroom_us": round(t.target * period_us - used, 1),
                "status": status,
                "what": t.what,
            }
        )
    misses = run.get("deadline_misses", 0)
    miss_frac = misses / n
    work = run.get("emulator_busy_p99_us")
    latency = figures.get("answer_latency_p99_us")
    robot = None if work is None else period_us - (work + wake)
    ctrl = None if latency is None else period_us - latency
    margins = [m for m in (robot, ctrl) if m is not None]
    worst = min(margins) if margins else None
    lacking = [p for p in parts if p["status"] == "lacks"]
    thin = [p for p in parts if p["status"] == "thin"]
    if run.get("fell") or worst is None or lacking or miss_frac >= MISS_LIMIT:
        answer = "does not hold"
    elif thin or miss_frac >= MISS_TARGET:
        answer = "holds, margin thin"
    else:
        answer = "holds"
    why = [
        f"{p['part']} {p['measured_us']:.0f} us > {'limit' if p in lacking else 'target'} "
        f"{p['limit_us' if p in lacking else 'target_us']:.0f} us"
        for p in lacking + thin
    ]
    if miss_frac >= MISS_TARGET:
        why.append(f"deadline misses {100 * miss_frac:.3f} % (target < {100 * MISS_TARGET:g} %)")
    if run.get("fell"):
        why.insert(0, "the robot fell")
    return {
        "answer": answer,
        "why": why,
        "parts": parts,
        "period_us": period_us,
        "robot_margin_us": None if robot is None else round(robot, 1),
        "controller_margin_us": None if ctrl is None else round(ctrl, 1),
        "margin_pct": None if worst is None else round(100.0 * worst / period_us, 1),
        "deadline_misses": misses,
        "deadline_miss_pct": round(100.0 * miss_frac, 3),
    }


def speed_probe(repeat: int = 3) -> float:
    """Milliseconds a loop of 1e6 Python additions takes here (median of ``repeat``): the
    VM's speed of the moment, to pair with every absolute figure (this one doubles when the
    host gives the VM half its speed)."""
    times = []
    for _ in range(repeat):
        t0, s = time.perf_counter(), 0
        for i in range(1_000_000):
            s += i
        times.append(time.perf_counter() - t0)
    return round(float(np.median(times)) * 1e3, 1)


def rt_check(seconds: float = 3.0, profile: str = "fd", bus: str | None = None) -> dict:
    """Timer probe, then a short real-time run; the verdict (see the module doc)."""
    import canlink
    from hil.runner import RunConfig, run

    contract = canlink.load_contract(profile)
    period_us = contract.cycle_s * 1e6
    speed = speed_probe()
    timer = timer_jitter(min(seconds, 1.0), contract.cycle_s)
    if bus is None:
        port = 20000 + (os.getpid() * 11 + 7) % 20000
        bus = f"udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@{port}"
    out = run(
        RunConfig(duration_s=seconds, profile=profile, realtime=True, bus=bus),
        show_progress=False,
    )
    keys = (
        "fell",
        "sim_time_s",
        "realtime_factor",
        "deadline_misses",
        "commands_late",
        "emulator_busy_p50_us",
        "emulator_busy_p99_us",
        "command_latency_p50_us",
        "command_latency_p99_us",
        "answer_latency_p50_us",
        "answer_latency_p99_us",
        "cycle_time_p99_us",
        "sync_period_p50_us",
        "sync_period_p99_us",
        "sync_period_max_us",
        "rt_scheduling",
    )
    loop = {k: out.get(k) for k in keys}
    return {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip()
        + f", {os.cpu_count()} CPUs",
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "python_loop_ms": speed,
        "profile": profile,
        "timer": timer,
        "loop": loop,
        **verdict(period_us, timer, loop),
    }
