"""The robot node's timing in the log and in `hil analyze`: SYNC periods, robot work, command
latency, deadline misses and late commands.

References: numpy's percentiles of the periods fed in (synthetic logs through the recorder's own
Encoder and LogWriter), and the `hil run --json` summary of real runs, whose figures come from
the same clock (EmulatorNode's per-cycle lists)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from test_logging_util import BASE_NS

import canlink
from hil.analysis import analyse, open_log, scan
from hil.cli import main as hil_main
from hil.recording import schemas as S
from hil.recording.encode import Encoder
from hil.recording.recorder import attachments, run_metadata
from hil.recording.writer import LogWriter

HERE = os.path.dirname(__file__)
OLD_LOG = os.path.join(HERE, "data", "log-v1-run-2.5s.mcap")
PORT0 = 20000 + (os.getpid() * 7 + 3) % 20000
GROUP = "udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
TIMING = tuple(f"{n}_{q}_us" for n in ("sync_period", "emulator_busy", "command_latency")
               for q in ("p50", "p99", "max"))  # fmt: skip


def _timed_log(path, n: int = 3000, gap=(1500, 1520), seed: int = 1) -> dict:
    """A log of `n` cycles whose SYNC times, work and latencies are known; the cycles in `gap`
    are missing (a dropped telemetry batch). Returns the reference values."""
    rng = np.random.default_rng(seed)
    c = canlink.load_contract(profile="fd")
    w = LogWriter(path, attachments=attachments("fd", None, {}),
                  metadata=run_metadata("test", {"profile": "fd"}))  # fmt: skip
    enc = Encoder(w, c, base_ns=BASE_NS)
    period_ns = 1_000_000 + rng.normal(0, 20_000, n).round().astype(np.int64)
    period_ns[rng.choice(n, 15, replace=False)] += 7_000_000  # overruns of a few ms
    sync_ns = BASE_NS + np.cumsum(period_ns)
    busy_us = rng.integers(300, 900, n).astype(float)
    busy_us[-1] = 20_000.0  # the last cycle's: only in the closing message
    lat_us = rng.integers(100, 1200, n).astype(float)
    lat_us[rng.choice(n, 40, replace=False)] = np.nan  # no answer came
    logged = np.ones(n, dtype=bool)
    logged[gap[0] : gap[1]] = False
    feet = np.zeros((2, 3))
    com = np.array([0.0, 0.0, 0.3])
    nan = float("nan")
    for k in np.nonzero(logged)[0].tolist():
        prev = (busy_us[k - 1] * 1e-6, lat_us[k - 1] * 1e-6) if k else (nan, nan)
        enc.handle(("E", k, int(sync_ns[k]), k * 1e-3, 0.0, 0.0, 0.0, 0.0, com, feet, None,
                    True, False, 2, 0, 1, 0, 0, 0, 0, prev))  # fmt: skip
    # the closing record: totals after the last period and the drain, the last cycle's timing
    enc.handle(("T", n - 1, int(sync_ns[-1]), True, False, 4, 0, 3, 0, 0, 0, 0,
                (busy_us[-1] * 1e-6, lat_us[-1] * 1e-6)))  # fmt: skip
    enc.finish()
    w.close()
    # what the node would report: periods between logged consecutive cycles only; the work
    # and latency of every cycle whose record (the next cycle's, or the closing one) is there
    both = logged[1:] & logged[:-1]
    periods_us = np.diff(sync_ns)[both] / 1e3
    carried = np.append(logged[1:], True)  # cycle k's values ride on record k + 1
    return {"period": periods_us, "busy": busy_us[carried], "latency": lat_us[carried]}


def _close(summary: dict, name: str, values: np.ndarray, tol: float) -> None:
    v = values[np.isfinite(values)]
    for q, p in (("p50", 50), ("p99", 99), ("max", 100)):
        assert summary[f"{name}_{q}_us"] == pytest.approx(np.percentile(v, p), abs=tol), q


@pytest.fixture(scope="module")
def timed(tmp_path_factory):
    path = tmp_path_factory.mktemp("timing") / "t.mcap"
    return path, _timed_log(path)


def test_known_periods_give_their_percentiles(timed):
    path, ref = timed
    an = analyse(open_log(path))
    s = an.summary
    # the periods are exact in the log (ns); the analysis keeps them to 0.1 us and rounds
    _close(s, "sync_period", ref["period"], 0.1)
    assert s["sync_period_max_us"] > 7000  # an overrun is in, the gap's false period is not
    assert an.sync_period.n == len(ref["period"])
    _close(s, "emulator_busy", ref["busy"], 0.06)  # whole us in the log
    _close(s, "command_latency", ref["latency"], 0.06)
    assert s["emulator_busy_max_us"] == 20_000.0  # the last cycle's, from the closing message
    # the totals of the closing message, not those of the last cycle's record
    assert (s["deadline_misses"], s["commands_late"], s["commands_timed_out"]) == (4, 3, 0)
    # over time, every bucket keeps its extreme: the largest period is on the plot
    env = an.period_time.array()
    assert env[:, 2].max() == pytest.approx(ref["period"].max(), abs=1e-6)
    assert env[:, 1].min() == pytest.approx(ref["period"].min(), abs=1e-6)


def test_log_fields_and_schemas(timed):
    path, _ = timed
    r = open_log(path)
    truth = [(pub, m) for t, _, pub, m in _messages(r, "/truth")]
    emu = [m for _, _, _, m in _messages(r, "/emulator")]
    assert r.metadata["format"] == S.FORMAT_METADATA
    assert "emulator_busy_us" not in truth[0][1]  # cycle 0: no previous cycle
    assert all(isinstance(m["emulator_busy_us"], int) for _, m in truth[1:])
    assert any("command_latency_us" not in m for _, m in truth[1:])  # absent, never null
    # /truth's publish time is the SYNC time to the ns; /emulator's t_wall_ns the same clock
    pubs = {m["cycle"]: pub for pub, m in truth}
    for m in emu[:-1]:
        assert m["t_wall_ns"] == pubs[m["cycle"]]
    # the analysis' compiled reader of publish times (scan.publish_times) reads the same
    kernel = []
    for block in open_log(path).chunks(["/truth"]):
        if "/truth" in block.topics:
            kernel += scan.publish_times(block.buf, block.topics["/truth"][1]).tolist()
    assert kernel == [pub for pub, _ in truth]
    last = emu[-1]  # the closing message
    assert last["commands_late"] == 3 and last["emulator_busy_us"] == 20_000
    props = S.SCHEMAS["hil.GroundTruth"]["properties"]
    assert props["emulator_busy_us"]["type"] == props["command_latency_us"]["type"] == "number"


def _messages(reader, topic):
    for t, lt, pub, data in reader.messages([topic]):
        yield t, lt, pub, json.loads(data)


def test_analyze_prints_and_reports_the_timing(timed, tmp_path, capsys):
    path, _ = timed
    out = tmp_path / "rep"
    assert hil_main(["analyze", str(path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for key in (*TIMING, "deadline_misses", "commands_late"):
        assert key in text
    assert hil_main(["analyze", str(path), "--out", str(out), "--json", "--no-plots"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["commands_late"] == 3 and got["sync_period_p50_us"] is not None
    html = (out / "report.html").read_text()
    assert "SYNC period jitter" in html and "alt='sync_period'" in html
    assert (out / "sync_period.png").stat().st_size > 10_000


def test_logs_before_the_timing_still_analyse(tmp_path, monkeypatch, capsys):
    # format 1 (tests/data): no timing fields, publish times of the hook
    s = analyse(open_log(OLD_LOG)).summary
    assert all(s[k] is None for k in TIMING)
    assert s["commands_late"] == 0 and s["deadline_misses"] == 0
    assert hil_main(["analyze", OLD_LOG, "--out", str(tmp_path / "old")]) == 0
    assert (tmp_path / "old" / "sync_period.png").exists()
    capsys.readouterr()
    # format 2 from before the timing: its /truth publish times are not SYNC times, so no
    # period is made of them
    monkeypatch.setattr(S, "FORMAT_METADATA", {"version": "2"})
    path = tmp_path / "f2.mcap"
    _timed_log(path, n=300, gap=(0, 0))
    s = analyse(open_log(path)).summary
    assert s["sync_period_p50_us"] is None and s["emulator_busy_p50_us"] is not None


@pytest.mark.parametrize("delay", [1, 0])
def test_tap_records_the_nodes_own_timing_one_record_late(delay):
    """The recorder's hook against what EmulatorNode measured, record by record (a percentile
    comparison would not see a record carrying the wrong cycle's values): every value the node
    adds to its streaming timing, in order, and the SYNC times of its own truth trace."""
    import queue

    from test_node_emulator import RAMP, Peer

    from canlink.stats import LogHistogram
    from hil.recording import Telemetry, emulator_hook
    from robot_emu.node import EmulatorConfig, EmulatorNode

    class Seen(LogHistogram):  # the node's histogram, keeping what it was given
        def __init__(self) -> None:
            super().__init__()
            self.values: list[float] = []

        def add(self, x: float) -> None:
            self.values.append(x)
            super().add(x)

    spec = f"virtual:timing-tap-{os.getpid()}-{delay}"
    peer = Peer(spec)
    peer.start()
    node = EmulatorNode(EmulatorConfig(bus=spec, duration_s=0.15, ramp=RAMP,
                                       command_delay_cycles=delay))  # fmt: skip
    q: queue.Queue = queue.Queue()
    tel = Telemetry(q, source="emulator")
    node._busy_s, node._latency_s = busy, latency = Seen(), Seen()
    node.on_cycle = emulator_hook(node, tel)
    try:
        node.run()
    finally:
        tel.close()
        node.close()
        peer.close()
    busy, latency = busy.values, latency.values
    recs = []
    while not q.empty():
        item = q.get()
        if item[0] == "B":
            recs += item[2]
    emu = [r for r in recs if r[0] == "E"]
    (closing,) = [r for r in recs if r[0] == "T"]
    sync_wall = node.trace.arrays()["wall_s"]
    n = len(sync_wall)
    assert [r[1] for r in emu] == list(range(n)) and n == 150
    assert len(busy) == n and len(latency) == n
    t_ns = np.array([r[2] for r in emu])
    ref_ns = np.array(sync_wall) * 1e9
    assert np.abs(np.diff(t_ns) - np.diff(ref_ns)).max() < 2  # the node's clock, to the ns
    assert abs(t_ns[0] / 1e9 - time.time()) < 60  # shifted to the epoch
    assert all(math.isnan(x) for x in emu[0][20])  # cycle 0: no previous cycle
    assert [r[20][0] for r in emu[1:]] == busy[: n - 1]
    assert [r[20][1] for r in emu[1:]] == latency[: n - 1]
    assert closing[12] == (busy[-1], latency[-1]) and closing[1] == n - 1
    assert closing[7] == node.stats.commands_late and closing[5] == node.stats.deadline_misses
    assert np.isfinite(latency).all()  # every command came: the values are real


def _run(log, *extra) -> dict:
    port = PORT0
    out = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--duration", "1", "--json",
                          "--log", str(log), "--bus", f"{GROUP}@{port}", *extra],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode in (0, 1), out.stderr
    return json.loads(out.stdout)


def test_realtime_run_log_timing_equals_the_run_summary(tmp_path):
    """Real time (lockstep: tests/test_logging_e2e.py compares the same keys on its run).
    Reliable on a loaded machine: both figures come from one clock, however late the cycles."""
    log = tmp_path / "rt.mcap"
    run = _run(log, "--realtime")
    got = analyse(open_log(log)).summary
    for key in TIMING:  # the log keeps SYNC times to the ns, work and latency to 1 us
        assert run[key] is not None and not math.isnan(run[key]), key
        # the robot's own quantiles are streaming (within 0.1 %); its maxima are exact
        rel = 0.0 if key.endswith("max_us") or key.startswith("sync") else 2e-3
        assert got[key] == pytest.approx(run[key], abs=1.0, rel=rel), key
    for key in ("deadline_misses", "commands_late", "commands_timed_out"):
        assert got[key] == run[key], key


def test_export_has_the_timing_columns(timed, tmp_path):
    import csv

    path, ref = timed
    assert hil_main(["export", str(path), "--format", "csv", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "truth.csv")))
    # columns of fields absent from the first rows (cycle 0 has no previous cycle) are there
    assert rows[0]["emulator_busy_us"] == "" and rows[1]["emulator_busy_us"] != ""
    cyc = np.array([int(r["cycle"]) for r in rows])
    t = np.array([int(r["t_sync_ns"]) for r in rows])
    per = np.diff(t)[np.diff(cyc) == 1] / 1e3
    assert per == pytest.approx(ref["period"], abs=1e-9)
    # each row carries its previous cycle's work; the last cycle's is in the closing /emulator
    busy = [float(r["emulator_busy_us"]) for r in rows[1:]]
    assert busy == ref["busy"][:-1].tolist()
