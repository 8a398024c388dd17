"""Loop benchmarks: the emulator against an instantly answering peer (with its CPU per cycle
against its own stepSimulation, measured in the same run), the full lockstep loop in the default
timing and in strict lockstep, the controller's compute per cycle, and a real-time run at 1 kHz
(deadline misses, SYNC period jitter, the robot's work and the command latency).

    .venv/bin/python bench/bench_loop.py [--seconds 10] [--skip-realtime] [--emulator-only]
        [--rt] [--plot FILE.png]

--rt: the emulator benchmark's two processes ask for real-time scheduling (SCHED_FIFO, one
CPU each), as real-time runs always do: steadier figures on a busy machine. The `hil run`
lockstep loops run as users run them (no real-time scheduling).
Reference for every ratio is the wall clock (1 kHz): "x real time" = simulated / wall seconds.
Run on an otherwise idle machine; the figures go to docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import tempfile
import time

import numpy as np

from canlink.records import load_records

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"


def _spec(offset: int) -> str:
    return f"udp_multicast:{GROUP}@{30000 + (os.getpid() + offset) % 20000}"


def _instant_peer(spec: str, ready, stop, result=None, rt: bool = False) -> None:
    """Answers every complete sensor packet at once with the default posture (no compute).

    With `result` (a Queue): puts the process CPU time (s) spent serving, at the end.
    """
    import canlink
    from robot_emu.hoap3 import COUNTS_PER_RAD, DEFAULT_POSTURE_RAD

    if rt:
        from canlink.rt import node_cpu, request_realtime

        request_realtime(node_cpu("controller"))

    contract = canlink.load_contract("fd")
    bus = canlink.open_bus(spec, fd=True)
    rx, tx = contract.controller_rx(), contract.controller_tx()
    q = np.rint(
        np.array([DEFAULT_POSTURE_RAD[j] for j in contract.bus_joints]) * COUNTS_PER_RAD
    ).astype(np.int64)
    cpu0 = time.process_time()
    ready.set()
    while not stop.is_set():
        msg = bus.recv(timeout=0.05)
        if msg is None:
            continue
        ev = rx.feed(msg)
        if isinstance(ev, canlink.SensorPacket):
            for m in tx.command(canlink.CommandPacket(ev.cycle, q, 0)):
                bus.send(m)
    if result is not None:
        result.put(time.process_time() - cpu0)
    bus.shutdown()


def _sched_state() -> tuple:
    return os.sched_getaffinity(0), os.sched_getscheduler(0), os.sched_getparam(0)


def _sched_restore(state: tuple) -> None:
    cpus, policy, param = state
    try:
        os.sched_setscheduler(0, policy, param)
        os.sched_setaffinity(0, cpus)
    except OSError:
        pass


def bench_emulator(seconds: float, spec: str | None = None, rt: bool = False) -> dict:
    """Emulator cycle (physics + sensors + encoding + bus) in lockstep with an instant peer.

    Besides the wall-clock ratio, the CPU time per cycle of the emulator (its main thread) and
    of the peer: on a shared machine these show the cost of the work itself, which the wall
    clock mixes with waiting for a core. The emulator's pybullet.stepSimulation calls are timed
    (thread CPU) in the same run: the emulator's CPU per cycle over its stepSimulation's is the
    cost of everything that is not physics.
    """
    import robot_emu.world as world_mod
    from robot_emu.node import EmulatorConfig, EmulatorNode

    spec = spec or _spec(1)
    ctx = mp.get_context("spawn")
    ready, stop, result = ctx.Event(), ctx.Event(), ctx.Queue()
    peer = ctx.Process(target=_instant_peer, args=(spec, ready, stop, result, rt), daemon=True)
    peer.start()
    ready.wait(60)
    saved = _sched_state()
    if rt:
        from canlink.rt import node_cpu, request_realtime

        request_realtime(node_cpu("robot"))
    node = EmulatorNode(EmulatorConfig(bus=spec, duration_s=seconds, ramp="default"))
    pb = world_mod.pb
    real_step, step_cpu = pb.stepSimulation, [0]

    def timed_step(*a, **k):
        t = time.thread_time_ns()
        r = real_step(*a, **k)
        step_cpu[0] += time.thread_time_ns() - t
        return r

    world_mod.pb = _Shim(pb, stepSimulation=timed_step)
    try:
        cpu0 = time.thread_time()
        t0 = time.perf_counter()
        out = node.run()
        wall = time.perf_counter() - t0
        cpu = time.thread_time() - cpu0
    finally:
        world_mod.pb = pb
        _sched_restore(saved)  # later benches start processes: they must not inherit one CPU
    node.close()
    stop.set()
    peer_cpu = result.get(timeout=10)
    peer.join(5)
    n = max(out["cycles"], 1)
    steps = n * node._steps_per_cycle
    return {
        "sim_s": out["sim_time_s"],
        "wall_s": wall,
        "x_realtime": out["sim_time_s"] / wall,
        "timeouts": out["commands_timed_out"],
        "wall_us_per_cycle": wall / n * 1e6,
        "emulator_cpu_us_per_cycle": cpu / n * 1e6,
        "step_cpu_us_per_cycle": step_cpu[0] / 1e3 / n,
        "cpu_over_step": cpu * 1e9 / step_cpu[0] if step_cpu[0] else None,
        "steps": steps,
        "peer_cpu_us_per_cycle": peer_cpu / n * 1e6,
    }


class _Shim:
    """The pybullet module with some functions replaced (for timing them in place)."""

    def __init__(self, inner, **replace) -> None:
        self._inner, self._replace = inner, replace

    def __getattr__(self, name):
        return self._replace.get(name) or getattr(self._inner, name)


def bench_full_loop(
    seconds: float, realtime: bool, keep: str | None = None, strict: bool = False
) -> dict:
    from hil.runner import RunConfig, run

    cfg = RunConfig(
        duration_s=seconds,
        bus=_spec(2 if not realtime else 3 + int(strict)),
        realtime=realtime,
        strict_lockstep=strict,
    )
    return run(cfg, show_progress=False, out_dir=keep)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--emulator-only", action="store_true", help="only the emulator benchmark")
    ap.add_argument("--rt", action="store_true", help="real-time scheduling for the emulator bench")
    ap.add_argument("--plot", default="docs/bench/jitter.png")
    args = ap.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.2f}{', --rt' if args.rt else ''}"
    )
    emu = bench_emulator(args.seconds, rt=args.rt)
    print(
        f"emulator + instant peer : {emu['x_realtime']:.2f}x real time "
        f"({emu['sim_s']:.1f} s in {emu['wall_s']:.1f} s; target >= 2x); per cycle "
        f"{emu['wall_us_per_cycle']:.0f} us wall, CPU {emu['emulator_cpu_us_per_cycle']:.0f} us "
        f"emulator + {emu['peer_cpu_us_per_cycle']:.0f} us peer"
    )
    print(
        f"emulator CPU / its stepSimulation: {emu['cpu_over_step']:.2f} "
        f"({emu['emulator_cpu_us_per_cycle']:.0f} / {emu['step_cpu_us_per_cycle']:.0f} us per "
        f"cycle, same run; target <= 1.8)"
    )
    if args.emulator_only:
        return
    full = bench_full_loop(args.seconds, realtime=False)
    print(
        f"full loop, lockstep     : {full['realtime_factor']:.2f}x real time (target >= 1.6x); "
        f"controller compute p50 {full['cycle_time_p50_us']:.0f} us, "
        f"p99 {full['cycle_time_p99_us']:.0f} us (target p99 <= 300 us); robot work p99 "
        f"{full['emulator_busy_p99_us']:.0f} us"
    )
    strict = bench_full_loop(args.seconds, realtime=False, strict=True)
    print(
        f"full loop, strict       : {strict['realtime_factor']:.2f}x real time "
        f"(--strict-lockstep: the nodes take turns); controller compute p50 "
        f"{strict['cycle_time_p50_us']:.0f} us, p99 {strict['cycle_time_p99_us']:.0f} us"
    )
    if not args.skip_realtime:
        with tempfile.TemporaryDirectory() as keep:
            rt = bench_full_loop(args.seconds, realtime=True, keep=keep)
            wall = load_records(os.path.join(keep, "truth.npy"))["wall_s"]
        period_us = np.diff(wall) * 1e6
        n = int(round(args.seconds * 1000))
        print(
            f"real time, 1 kHz        : deadline misses {rt['deadline_misses']} of {n} "
            f"({100.0 * rt['deadline_misses'] / n:.3f} %, target < 0.1 %), late commands "
            f"{rt['commands_late']}; realtime_factor {rt['realtime_factor']:.3f}; fell {rt['fell']}"
        )
        print(
            f"                          SYNC period p50 {np.percentile(period_us, 50):.0f} us, "
            f"p99 {np.percentile(period_us, 99):.0f} us, max {period_us.max():.0f} us; robot "
            f"work p99 {rt['emulator_busy_p99_us']:.0f} us; command latency p50 "
            f"{rt['command_latency_p50_us']:.0f} us, p99 {rt['command_latency_p99_us']:.0f} us; "
            f"controller compute p99 {rt['cycle_time_p99_us']:.0f} us; CoM error RMS "
            f"{rt['com_error_rms_mm']} mm"
        )
        print(f"                          scheduling {rt['rt_scheduling']}")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        os.makedirs(os.path.dirname(args.plot) or ".", exist_ok=True)
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.hist(period_us - 1000.0, bins=200, log=True)
        ax.set_xlabel("SYNC period - 1 ms [us]")
        ax.set_ylabel("cycles")
        ax.set_title(f"real-time SYNC period jitter, {args.seconds:g} s at 1 kHz")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"jitter histogram        : {args.plot}")


if __name__ == "__main__":
    main()
