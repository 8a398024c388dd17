"""Benchmark of recording: its cost in the 1 ms loop, the recorder's throughput, the log size
per hour and the analysis time of a 1 h log. Run by hand:

    .venv/bin/python bench/bench_logging.py [--cycles 3000] [--synthetic-s 120] [--no-loop]
        [--keep PATH]
    .venv/bin/python bench/bench_logging.py --analyse LOG [LOG...]

1. Loop cost: the real EmulatorNode in lockstep on a python-can virtual bus, answered by a
   minimal command responder thread, with and without recording (TapBus + emulator_hook +
   Telemetry into the queue of a real recorder process). Prints the time spent in the hook and
   the tap per cycle (measured around them) and the per-cycle wall time of both runs.
2. Recorder throughput and size: the recorder's Encoder + LogWriter fed realistic synthetic
   records (frames encoded by canlink, noisy sensors) for --synthetic-s of simulated time
   (CPU time of the recorder alone; the records are built outside the clock).
3. Analysis: `hil analyze`'s pass over that synthetic log, extrapolated to 1 h
   (`--analyse LOG...` times it on existing logs instead, e.g. a real `hil run` log).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import threading
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import canlink  # noqa: E402
from hil.recording import Recorder, TapBus, Telemetry, emulator_hook  # noqa: E402
from hil.recording.encode import Encoder  # noqa: E402
from hil.recording.recorder import attachments, run_metadata  # noqa: E402
from hil.recording.writer import LogWriter  # noqa: E402


def _responder(spec: str, contract, stop: threading.Event) -> None:
    """Answers each complete sensor packet with a hold-posture JOINT_CMD (not a controller)."""
    bus = canlink.open_bus(spec, fd=contract.is_fd)
    rx, tx = contract.controller_rx(), contract.controller_tx()
    q = np.zeros(len(contract.bus_joints), dtype=np.int64)
    while not stop.is_set():
        msg = bus.recv(timeout=0.05)
        if msg is None:
            continue
        ev = rx.feed(msg)
        if isinstance(ev, canlink.SensorPacket):
            for m in tx.command(canlink.CommandPacket(ev.cycle, ev.q_counts if q.size else q)):
                bus.send(m)
    bus.shutdown()


def loop_cost(cycles: int, record: bool) -> dict:
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD
    from robot_emu.node import EmulatorConfig, EmulatorNode

    spec = f"virtual:bench-logging-{os.getpid()}-{int(record)}"
    contract = canlink.load_contract(profile="fd")
    stop = threading.Event()
    th = threading.Thread(target=_responder, args=(spec, contract, stop), daemon=True)
    th.start()
    bus = canlink.open_bus(spec, fd=True)
    cfg = EmulatorConfig(bus=spec, duration_s=cycles * 1e-3, ramp="sine:amp=5,period=10")
    rec = tel = None
    spent = [0.0]
    if record:
        tmp = tempfile.mkdtemp(prefix="bench-logging-")
        rec = Recorder(mp.get_context("spawn"), os.path.join(tmp, "b.mcap"), kind="bench",
                       profile="fd", config={"bench": True}, expected_s=cycles * 1e-3,
                       urdf_path=HOAP3_URDF,
                       fixed_posture_rad=dict(DEFAULT_POSTURE_RAD))  # fmt: skip
        rec.start()
        tel = Telemetry(rec.queue, rec.failed, source="emulator")
        own = [s.frame_id for s in contract.specs.values() if s.sender == "ROBOT"]
        tap = _TimedTap(bus, tel, own, spent)
        bus = tap
    node = EmulatorNode(cfg, bus=bus)
    if record:
        hook = emulator_hook(node, tel)

        def timed(*a):
            t0 = time.perf_counter()
            hook(*a)
            spent[0] += time.perf_counter() - t0

        node.on_cycle = timed
    t0 = time.perf_counter()
    node.run()
    wall = time.perf_counter() - t0
    n = node.stats.cycles
    if record:
        t1 = time.perf_counter()
        tel.close()
        spent[0] += time.perf_counter() - t1
    node.close()
    stop.set()
    th.join(2)
    out = {"cycles": n, "wall_per_cycle_us": wall / n * 1e6, "hook_tap_us": spent[0] / n * 1e6}
    if rec is not None:
        res = rec.close()
        out["log_bytes"] = res["bytes"]
    bus.shutdown()
    return out


class _TimedTap(TapBus):
    """TapBus that accounts its own bookkeeping (not the inner bus's send/recv)."""

    def __init__(self, bus, tel, own, spent) -> None:
        super().__init__(bus, tel, own)
        self._spent = spent

    def send(self, msg, timeout=None) -> None:
        self.bus.send(msg, timeout)
        t0 = time.perf_counter()
        self.tel.batch.append(("F", time.time_ns(), msg.arbitration_id, bytes(msg.data),
                               msg.is_fd, msg.bitrate_switch, 0))  # fmt: skip
        self._spent[0] += time.perf_counter() - t0

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        t0 = time.perf_counter()
        if msg is not None and msg.arbitration_id not in self.own:
            self.tel.batch.append(("F", time.time_ns(), msg.arbitration_id, bytes(msg.data),
                                   msg.is_fd, msg.bitrate_switch, 1))  # fmt: skip
        self._spent[0] += time.perf_counter() - t0
        return msg


def synthetic_records(sim_s: float, seed: int = 0, batch: int = 1000):
    """Realistic side-channel records (frames encoded by canlink, noisy sensors; no physics),
    `batch` cycles at a time: lists of record tuples as the taps put them in the queue."""
    rng = np.random.default_rng(seed)
    c = canlink.load_contract(profile="fd")
    rtx, ctx = c.robot_tx(), c.controller_tx()
    nj = len(c.bus_joints)
    q0 = rng.integers(-3000, 3000, nj)
    wall = time.time_ns()
    poly = np.array([[0.05, -0.1], [0.05, 0.1], [-0.05, 0.1], [-0.05, -0.1]])
    out: list[tuple] = []
    for k in range(int(sim_s * 1000)):
        t = k * 1e-3
        roll, pitch = 0.1 * np.sin(t / 2), 0.08 * np.cos(t / 3)
        qc = q0 + np.rint(200 * np.sin(t + np.arange(nj)) + rng.normal(0, 1.5, nj)).astype(int)
        pkt = canlink.SensorPacket(k, qc, rng.integers(-50, 50, 3), rng.integers(-80, 80, 3),
                                   rng.integers(0, 2000, 8))  # fmt: skip
        msgs = rtx.sync(k) + rtx.sensors(pkt)
        if k % 10 == 0:
            msgs += rtx.status(canlink.StatusPacket(k, 0, False, False, False, 0, 0, 0, 0))
        # wall times with a realistic jitter of a few us
        for i, m in enumerate(msgs):
            out.append(("F", wall + k * 1_000_000 + i * 20_000 + int(rng.integers(0, 5000)),
                        m.arbitration_id, bytes(m.data), True, True, 0))  # fmt: skip
        for i, m in enumerate(ctx.command(canlink.CommandPacket(k, qc)) +
                              ctx.heartbeat(canlink.HeartbeatPacket(k, 1, 0, 500))):  # fmt: skip
            out.append(("F", wall + k * 1_000_000 + 500_000 + i * 20_000
                        + int(rng.integers(0, 5000)), m.arbitration_id, bytes(m.data), True, True,
                        1))  # fmt: skip
        com = np.array([0.01 * np.sin(t), 0.01 * np.cos(t), 0.3]) + rng.normal(0, 1e-4, 3)
        cont = None
        if k % 10 == 0:
            cont = (poly, 0.04 + rng.normal(0, 1e-3), poly, (True, True), False, "",
                    np.array([0, 0, 0.35]), np.array([0, 0, 0, 1.0]), qc / 11975.0)  # fmt: skip
        # SYNC time (ns) with a few us of jitter; the robot's work and the command latency of
        # the previous cycle (s), as hil/recording/tap.py records them
        timing = (float("nan"),) * 2 if k == 0 else (
            (600 + rng.normal(0, 30)) * 1e-6, (800 + rng.normal(0, 50)) * 1e-6)  # fmt: skip
        out.append(("E", k, wall + k * 1_000_000 + int(rng.integers(0, 5000)), t, roll, pitch,
                    0.05, 0.02, com, rng.normal(0, 1e-5, (2, 3)), cont, True, False,
                    0, 0, 0, 0, 0, 0, 0, timing))  # fmt: skip
        e = None
        if k % 10 == 0:  # hil/recording/tap.py: the estimator's state every 10th cycle
            e = (roll, pitch, 0.05, 0.02, 1e-3, 1e-3, rng.normal(0, 1e-4, 3), True, False,
                 False, rng.normal(0, 1e-3, 7), np.eye(7).ravel() * 1e-6)  # fmt: skip
        out.append(("C", k, wall + k * 1_000_000 + 400_000 + int(rng.integers(0, 5000)),
                    round(500 + rng.normal(0, 30), 1), 1, 0, roll + rng.normal(0, 1e-3),
                    pitch + rng.normal(0, 1e-3), (0.0, 0.0), (com[0], com[1]), None, 0, 0,
                    e))  # fmt: skip
        if (k + 1) % batch == 0:
            yield out
            out = []
    if out:
        yield out


def synthetic_log(path: str, sim_s: float, seed: int = 0, message_index: bool = True) -> dict:
    """Write a log of synthetic_records through the recorder's own Encoder and LogWriter;
    encode_s is the recorder's time alone (the records are built outside the clock)."""
    from hil.recording.scene import SceneBuilder
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

    c = canlink.load_contract(profile="fd")
    w = LogWriter(path, attachments=attachments("fd", HOAP3_URDF, {"synthetic": True}),
                  metadata=run_metadata("synthetic", {"profile": "fd"}),
                  message_index=message_index)  # fmt: skip
    scene = SceneBuilder(HOAP3_URDF, list(c.bus_joints), dict(DEFAULT_POSTURE_RAD))
    enc = Encoder(w, c, base_ns=time.time_ns(), scene=scene, scene_every=100)
    spent = 0.0
    for batch in synthetic_records(sim_s, seed):
        t0 = time.process_time()
        for rec in batch:
            enc.handle(rec)
        spent += time.process_time() - t0
    t0 = time.process_time()
    enc.finish()
    w.close()
    spent += time.process_time() - t0
    n = int(sim_s * 1000)
    return {"cycles": n, "encode_s": spent, "bytes": w.bytes_closed}


def analysis_time(paths: list[str]) -> tuple[float, float, dict]:
    """(wall s, CPU s, summary) of `hil analyze`'s pass (analyse) over a log, without plots;
    the compiled kernels are loaded first (a one-off ~1 s, not per log hour)."""
    from hil.analysis import analyse, open_log, scan

    scan.records(np.zeros(0, dtype=np.uint8))
    t0, c0 = time.perf_counter(), time.process_time()
    an = analyse(open_log(paths))
    return time.perf_counter() - t0, time.process_time() - c0, an.summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--synthetic-s", type=float, default=120.0)
    ap.add_argument("--no-loop", action="store_true", help="skip part 1 (the loop cost)")
    ap.add_argument("--keep", metavar="PATH", help="write the synthetic log here (.mcap)")
    ap.add_argument("--index-cost", action="store_true",
                    help="also write the synthetic log without Message Index records and time "
                    "both analyses side by side (what the indexes cost)")  # fmt: skip
    ap.add_argument("--analyse", metavar="LOG", nargs="+",
                    help="only time the analysis of these existing log files")  # fmt: skip
    args = ap.parse_args(argv)

    if args.analyse:
        wall, cpu, summ = analysis_time(args.analyse)
        sim = summ["sim_time_s"]
        print(f"analysis           : {wall:.2f} s wall, {cpu:.2f} s CPU for {sim:.0f} s -> "
              f"{wall / sim * 3600:.1f} s wall per 1 h log (target <= 60 s)")  # fmt: skip
        return
    if not args.no_loop:
        base = loop_cost(args.cycles, record=False)
        rec = loop_cost(args.cycles, record=True)
        print(f"loop, no recording : {base['wall_per_cycle_us']:8.1f} us/cycle ({base['cycles']})")
        print(f"loop, recording    : {rec['wall_per_cycle_us']:8.1f} us/cycle")
        print(f"hook + tap in loop : {rec['hook_tap_us']:8.1f} us/cycle = "
              f"{rec['hook_tap_us'] / 10:.2f} % of the 1 ms cycle (target <= 10 %)")  # fmt: skip
        print(f"wall ratio rec/no  : {rec['wall_per_cycle_us'] / base['wall_per_cycle_us']:8.3f}")

    path = args.keep or os.path.join(tempfile.mkdtemp(prefix="bench-logging-"), "synthetic.mcap")
    syn = synthetic_log(path, args.synthetic_s)
    per_cycle = syn["bytes"] / syn["cycles"]
    print(f"recorder CPU       : {syn['encode_s'] / syn['cycles'] * 1e6:8.1f} us/cycle "
          f"(keeps up with 1 kHz real time if < 1000)")  # fmt: skip
    print(f"log size           : {per_cycle:8.1f} B/cycle -> {per_cycle * 3.6e6 / 1e9:.2f} GB/h "
          f"(target <= 1 GB/h; synthetic records, see docs/logging.md for a real run)")  # fmt: skip
    wall, cpu, summ = analysis_time([path])
    print(f"analysis           : {wall:.2f} s wall, {cpu:.2f} s CPU for {args.synthetic_s:.0f} s "
          f"-> {wall / args.synthetic_s * 3600:.1f} s wall per 1 h log (target <= 60 s); "
          f"sim_time_s {summ['sim_time_s']}")  # fmt: skip
    if args.index_cost:
        bare = path[: -len(".mcap")] + ".noindex.mcap"
        nob = synthetic_log(bare, args.synthetic_s, message_index=False)
        walls = {"indexed": [], "bare": []}
        for _ in range(3):  # alternated, best of 3 each: the machine is shared
            walls["indexed"].append(analysis_time([path])[0])
            walls["bare"].append(analysis_time([bare])[0])
        wi, wb = min(walls["indexed"]), min(walls["bare"])
        print(f"message indexes    : +{(syn['bytes'] / nob['bytes'] - 1) * 100:.1f} % bytes "
              f"({(syn['bytes'] - nob['bytes']) / syn['cycles']:.1f} B/cycle); analysis "
              f"{wi:.2f} s vs {wb:.2f} s without: ratio {wi / wb:.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
