"""Recording and analysis on synthetic logs: channels, schemas, crash safety, disk checks,
corrupt inputs, export. (End-to-end runs: tests/test_logging_e2e.py.)"""

from __future__ import annotations

import errno
import json
import math
import os
import subprocess
import sys

import cantools
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from test_logging_util import BASE_NS, check, write_synthetic

import canlink
from hil.analysis import analyse, open_log
from hil.cli import main as hil_main
from hil.errors import UserError
from hil.recording import SCHEMAS, TOPICS, LogWriteError, LogWriter, preflight, rollover_path
from hil.recording.encode import SupportPolygon
from hil.recording.schemas import signals_schema


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "s.mcap"
    fed = write_synthetic(path, cycles=400)
    return path, fed


def _all(path):
    r = open_log(path)
    return r, list(r.decoded())


def test_every_channel_written_and_read_back(synth):
    path, fed = synth
    r, msgs = _all(path)
    topics = {t for t, _, _ in msgs}
    assert set(TOPICS) - {"/events"} <= topics and "/can/signals" in topics
    assert r.recovery[0].complete
    assert set(r.attachments) == {"contract.dbc", "robot.urdf", "config.json"}
    assert r.attachments["contract.dbc"] == canlink.dbc_path("fd").read_bytes()
    assert {"scenario", "versions", "build"} <= set(r.metadata)
    assert r.metadata["versions"]["mcap"]
    truth = [m for t, _, m in msgs if t == "/truth"]
    assert [m["cycle"] for m in truth] == list(range(400))
    # the values fed in come back (to the logged precision)
    for m, rec in zip(truth[::37], fed["truth"][::37], strict=True):
        assert m["ramp_roll_rad"] == pytest.approx(rec[4], abs=1e-6)
        assert m["com_world_m"] == pytest.approx(list(rec[8]), abs=1e-6)
    # decoded signals equal cantools' own decoding of the raw frames in the same message
    db = canlink.load_contract(profile="fd").db
    frames = {m["cycle"]: m for t, _, m in msgs if t == "/can/frames"}
    for t, _, sig in msgs:
        if t != "/can/signals" or sig["cycle"] % 50:
            continue
        for f in frames[sig["cycle"]]["frames"]:
            msg = db.get_message_by_frame_id(f["id"])
            ref = msg.decode(bytes.fromhex(f["data"]), decode_choices=False, scaling=True)
            for name, v in sig[msg.name].items():
                assert v == pytest.approx(ref[name], abs=msg.get_signal_by_name(name).scale / 2)
    # commands in the raw frames are the fed ones, bit for bit
    cmd_id = canlink.load_contract(profile="fd").groups["command"][0].frame_id
    tx = canlink.load_contract(profile="fd").controller_tx()
    logged = [bytes.fromhex(f["data"]) for c in sorted(frames) for f in frames[c]["frames"]
              if f["id"] == cmd_id]  # fmt: skip
    expect = [bytes(m.data) for p in fed["commands"] for m in tx.command(p)]
    assert logged == expect


def test_messages_validate_against_their_schemas(synth):
    path, _ = synth
    r, msgs = _all(path)
    db = canlink.load_contract(profile="fd").db
    schemas = dict(SCHEMAS)
    name, sch = signals_schema(db, "fd")
    schemas[name] = sch
    seen = set()
    for topic, _, m in msgs:
        ch = r.channels[topic]
        assert ch.encoding == "json"
        check(m, schemas[ch.schema_name])
        seen.add(ch.schema_name)
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "hil.CanFrames"} <= seen


def test_scene_is_consistent_with_truth(synth):
    path, _ = synth
    _, msgs = _all(path)
    scene = next(m for t, _, m in msgs if t == "/scene")
    ids = {e["id"] for e in scene["entities"]}
    assert ids == {"ramp", "robot", "sesc", "com", "support_polygon"}
    com = next(e for e in scene["entities"] if e["id"] == "com")["spheres"][0]["pose"]
    truth0 = next(m for t, _, m in msgs if t == "/truth")
    assert [com["position"][k] for k in "xyz"] == pytest.approx(truth0["com_world_m"], abs=1e-4)
    tf = next(m for t, _, m in msgs if t == "/tf")["transforms"]
    kids = {x["child_frame_id"] for x in tf}
    assert {"ramp", "WAIST", "CHEST", "R_AAA", "L_AAA"} <= kids
    assert len(kids) == len(tf)
    for x in tf:  # unit quaternions
        q = np.array([x["rotation"][k] for k in "xyzw"])
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-4)


def test_analysis_matches_a_direct_computation(synth):
    path, fed = synth
    an = analyse(open_log(path))
    s = an.summary
    truth = fed["truth"]
    # direct: support centre held between contact cycles, no fall
    centre, errs = None, []
    for rec in truth:
        if rec[10] is not None:
            centre = np.mean(rec[10][0], axis=0)
        errs.append(np.hypot(rec[8][0] - centre[0], rec[8][1] - centre[1]))
    assert s["com_error_rms_mm"] == pytest.approx(np.sqrt(np.mean(np.square(errs))) * 1e3,
                                                  abs=2e-3)  # fmt: skip
    assert s["com_error_max_mm"] == pytest.approx(max(errs) * 1e3, abs=2e-3)
    margins = [rec[10][1] for rec in truth if rec[10] is not None]
    assert s["stability_margin_min_mm"] == pytest.approx(min(margins) * 1e3, abs=2e-3)
    cus = np.array([c[3] for c in fed["ctrl"]])
    assert s["cycle_time_p50_us"] == pytest.approx(np.percentile(cus, 50))
    assert s["cycle_time_p99_us"] == pytest.approx(np.percentile(cus, 99))
    assert s["sim_time_s"] == pytest.approx(0.4)
    assert s["deadline_misses"] == 3  # running total k // 100 at the last cycle
    assert s["bus_load_pct"] == pytest.approx(canlink.bus_load(canlink.load_contract()).total_pct,
                                              abs=0.01)  # fmt: skip
    assert s["slope_error_rms_deg"] is None  # 0.4 s < the 2 s warm-up
    assert s["fell"] is False


def test_fall_ends_the_metrics_like_hil_metrics(tmp_path):
    fed = write_synthetic(tmp_path / "f.mcap", cycles=200, fell_at=120)
    s = analyse(open_log(tmp_path / "f.mcap")).summary
    assert s["fell"] is True and s["fell_at_s"] == pytest.approx(0.12)
    margins = [r[10][1] for r in fed["truth"] if r[10] is not None and r[1] < 120]
    assert s["stability_margin_min_mm"] == pytest.approx(min(margins) * 1e3, abs=2e-3)


def test_streaming_percentiles_are_exact_at_log_resolution():
    from hil.analysis.metrics import ComputeHistogram

    rng = np.random.default_rng(3)
    vals = np.round(rng.gamma(3.0, 150.0, 20001), 1)
    vals[::997] = 250_000.5  # beyond the histogram: the overflow list
    h = ComputeHistogram()
    for v in vals[:5000]:
        h.add(float(v))
    h.add_many(vals[5000:])
    for q in (0, 1, 50, 99, 99.9, 100):
        assert h.percentile(q) == pytest.approx(np.percentile(vals, q), abs=1e-6)


def test_rollover_files_are_each_complete(tmp_path):
    path = tmp_path / "r.mcap"
    write_synthetic(path, cycles=250, rollover_s=0.1)
    parts = [rollover_path(path, i) for i in range(len(list(tmp_path.glob("r*.mcap"))))]
    assert len(parts) == 3 and all(p.exists() for p in parts) and parts[0] == path
    r = open_log([str(p) for p in parts])
    truth = [m["cycle"] for t, _, m in r.decoded(["/truth"])]
    assert truth == list(range(250))
    assert all(rec.complete for rec in r.recovery)
    for p in parts:  # each file stands alone: its own DBC attachment
        assert "contract.dbc" in open_log(p).preload().attachments
        assert "/events" in _channels(p)  # and its /events channel (issue #23)
    assert analyse(r).summary["sim_time_s"] == pytest.approx(0.25)


def _channels(path) -> dict[str, tuple[str, int]]:
    """topic -> (schema name, message count), from the file's summary (the mcap library)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    return {c.topic: (summary.schemas[c.schema_id].name, counts.get(c.id, 0))
            for c in summary.channels.values()}  # fmt: skip


def test_events_channel_is_in_a_log_where_nothing_happened(tmp_path):
    """The apps list a topic only from its channel: without one, the layout's Log panel on
    /events waits forever and a Raw Messages panel shows the topic in red (issue #23)."""
    w = LogWriter(tmp_path / "quiet.mcap", rollover_s=None)
    w.write("/truth", BASE_NS, {"cycle": 0, "t_s": 0.0})
    w.close()
    assert _channels(tmp_path / "quiet.mcap") == {"/events": ("foxglove.Log", 0),
                                                  "/truth": ("hil.GroundTruth", 1)}  # fmt: skip


def _truncate_copy(src, dst, keep: int):
    data = open(src, "rb").read()
    open(dst, "wb").write(data[:keep])


def test_truncated_log_recovers_complete_chunks(tmp_path, synth):
    src, _ = synth
    path = tmp_path / "big.mcap"
    # small chunks and a 0 s flush, like a killed run's file
    write_synthetic(path, cycles=400, chunk_bytes=64 * 1024)
    full = open_log(path)
    n_full = sum(1 for _ in full.messages())
    size = os.path.getsize(path)
    cut = tmp_path / "cut.mcap"
    _truncate_copy(path, cut, int(size * 0.6))
    r = open_log(cut)
    got = list(r.decoded(["/truth"]))
    rec = r.recovery[0]
    assert not rec.complete and rec.chunks >= 2 and "truncated" in rec.reason
    cycles = [m["cycle"] for _, _, m in got]
    assert cycles == list(range(len(cycles))) and 0 < len(cycles) < 400
    assert 0 < rec.messages < n_full
    # mcap's own stream reader reads the same complete chunks before failing at the cut
    n = 0
    with pytest.raises(Exception):  # noqa: B017 - mcap raises EndOfFile or a struct error
        for record in StreamReader(open(cut, "rb")).records:
            n += type(record).__name__ == "Message"
    assert n >= rec.messages
    # and the CLI analyses it with a recovery line, exit 0
    out = subprocess.run([sys.executable, "-m", "hil.cli", "analyze", str(cut), "--no-plots",
                          "--out", str(tmp_path / "rep"), "--json"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "recovery" in out.stderr and "not closed" in out.stderr
    assert json.loads(out.stdout)["sim_time_s"] == pytest.approx(len(cycles) * 1e-3)


@pytest.mark.parametrize(
    "content, expect",
    [
        (b"", "empty"),
        (b"hello world, not a log at all", "not an MCAP"),
        (b"\x89MCAP0\r\n", None),  # magic only: analysed as empty, no traceback
    ],
)
def test_bad_files_get_one_line(tmp_path, capsys, content, expect):
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    rc = hil_main(["analyze", str(p), "--no-plots", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    if expect is None:
        assert rc == 0 and "not closed" in err
    else:
        assert rc == 2 and expect in err and len(err.strip().splitlines()) == 1


def test_corrupt_chunk_stops_there(tmp_path, synth):
    src, _ = synth
    data = bytearray(open(src, "rb").read())
    i = data.find(b"zstd")  # inside the first chunk header: damage its compressed payload
    data[i + 200 : i + 260] = b"\x00" * 60
    p = tmp_path / "corrupt.mcap"
    p.write_bytes(bytes(data))
    r = open_log(p)
    list(r.messages())
    rec = r.recovery[0]
    assert not rec.complete and "damaged chunk" in rec.reason
    assert hil_main(["analyze", str(p), "--no-plots", "--out", str(tmp_path / "o")]) == 0


def test_missing_and_directory_inputs(tmp_path, capsys):
    for arg, msg in ((tmp_path / "nope.mcap", "no such file"), (tmp_path, "is a directory")):
        assert hil_main(["analyze", str(arg)]) == 2
        assert msg in capsys.readouterr().err


class _FullDisk:
    """A file that raises ENOSPC once `room` bytes were written (a full disk)."""

    def __init__(self, path, mode, room):
        self.f = open(path, mode)
        self.room = room

    def write(self, b):
        if self.f.tell() + len(b) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.f.write(b)

    def __getattr__(self, name):
        return getattr(self.f, name)


def test_disk_full_mid_write_is_one_clear_error(tmp_path):
    path = tmp_path / "full.mcap"
    with pytest.raises(LogWriteError, match="disk full"):
        write_synthetic(path, cycles=2000, chunk_bytes=32 * 1024,
                        opener=lambda p, m: _FullDisk(p, m, 200_000))  # fmt: skip
    # what was written before is a readable log
    r = open_log(path)
    assert sum(1 for _ in r.decoded(["/truth"])) > 0


def test_preflight_refuses_unwritable_and_small_disks(tmp_path):
    with pytest.raises(LogWriteError, match="ending in .mcap"):
        preflight(tmp_path / "x.txt")
    with pytest.raises(LogWriteError, match="is a directory"):
        preflight(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "f").write_text("x")
    with pytest.raises(LogWriteError, match="cannot create"):
        preflight(ro / "f" / "sub" / "x.mcap")  # a file where a folder should be
    with pytest.raises(LogWriteError, match="MB free"):
        preflight(tmp_path / "huge.mcap", expected_bytes=1 << 60)
    assert preflight(tmp_path / "a" / "ok.mcap") == tmp_path / "a" / "ok.mcap"


def test_tiny_tmpfs_is_refused_before_the_run(tmp_path):
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
                        capture_output=True).returncode == 0  # fmt: skip
    if not ok:
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        rc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--duration", "1",
                             "--log", str(mnt / "x.mcap"), "--bus", "virtual:never-opened"],
                            capture_output=True, text=True, timeout=60)  # fmt: skip
        assert rc.returncode == 2
        assert "MB free" in rc.stderr and len(rc.stderr.strip().splitlines()) == 1
        assert not (mnt / "x.mcap").exists()
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_log_flags_are_checked(capsys):
    assert hil_main(["run", "--log", "a.mcap", "--no-log", "--duration", "1"]) == 2
    assert "--no-log" in capsys.readouterr().err
    assert hil_main(["run", "--log-rollover", "-1", "--duration", "1", "--no-log"]) == 2
    assert "--log-rollover" in capsys.readouterr().err
    assert hil_main(["emulate", "--log-rollover", "nan", "--duration", "1"]) == 2


def test_export_candump_decodes_with_cantools(tmp_path, synth):
    src, fed = synth
    out = tmp_path / "x.log"
    assert hil_main(["export", str(src), "--format", "candump", "--out", str(out)]) == 0
    db = cantools.database.load_file(str(canlink.dbc_path("fd")))
    parser = cantools.logreader.Parser(open(out))
    sync_cycles, q_fb = [], []
    for frame in parser:
        if frame is None:
            continue
        msg = db.get_message_by_frame_id(frame.frame_id)
        d = msg.decode(frame.data, decode_choices=False, scaling=False)
        if msg.name == "SYNC":
            sync_cycles.append(d["cycle"])
        if msg.name == "JOINT_FB":
            q_fb.append([d[s.name] for s in sorted(msg.signals, key=lambda s: s.start)
                         if s.name.startswith("q_")])  # fmt: skip
    assert sync_cycles == list(range(400))
    assert np.array_equal(np.array(q_fb), np.array([p.q_counts for p in fed["sensors"]]))


@pytest.mark.parametrize("fmt, ext", [("asc", ".asc"), ("blf", ".blf")])
def test_export_vector_logs_read_back_with_python_can(tmp_path, synth, fmt, ext):
    import can

    src, _ = synth
    out = tmp_path / f"x{ext}"
    assert hil_main(["export", str(src), "--format", fmt, "--out", str(out)]) == 0
    frames = list(can.LogReader(str(out)))
    r = open_log(src)
    n = sum(len(m["frames"]) for _, _, m in r.decoded(["/can/frames"]))
    assert len(frames) == n
    assert frames[0].arbitration_id == 0x80 and frames[0].is_fd


def test_export_csv_tables(tmp_path, synth):
    import csv

    src, fed = synth
    out = tmp_path / "csv"
    assert hil_main(["export", str(src), "--format", "csv", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"truth.csv", "controller.csv", "frames.csv", "signals_JOINT_FB.csv"} <= names
    rows = list(csv.DictReader(open(out / "truth.csv")))
    assert len(rows) == 400 and float(rows[10]["com_world_m_2"]) == pytest.approx(0.3)
    # the controller's wall time is its messages' publish_time
    ctrl = list(csv.DictReader(open(out / "controller.csv")))
    assert [int(r["t_wall_ns"]) for r in ctrl] == [c[2] - c[2] % 1000 for c in fed["ctrl"]]
    # signals at full rate, decoded from the raw frames: cantools' decoding of the fed frames
    fb = list(csv.DictReader(open(out / "signals_JOINT_FB.csv")))
    assert [float(r["cycle"]) for r in fb] == list(range(400))  # JOINT_FB's own cycle signal
    c = canlink.load_contract(profile="fd")
    msg = c.db.get_message_by_name("JOINT_FB")
    rtx = c.robot_tx()
    for k in (0, 7, 399):
        frame = next(m for m in rtx.sensors(fed["sensors"][k]) if m.arbitration_id == msg.frame_id)
        ref = msg.decode(bytes(frame.data), decode_choices=False, scaling=True)
        for name in ("q_R_KN", "q_L_AFE"):
            scale = msg.get_signal_by_name(name).scale
            assert float(fb[k][name]) == pytest.approx(ref[name], abs=scale / 2)


def test_export_bad_inputs(tmp_path, synth, capsys):
    src, _ = synth
    assert hil_main(["export", str(src), "--format", "asc", "--out", str(tmp_path / "a.log")]) == 2
    assert "needs a .asc file" in capsys.readouterr().err
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        assert hil_main(["export", str(src), "--format", "parquet",
                         "--out", str(tmp_path / "pq")]) == 2  # fmt: skip
        assert "needs pyarrow" in capsys.readouterr().err


def test_writer_refuses_writes_after_close(tmp_path):
    w = LogWriter(tmp_path / "c.mcap")
    w.write("/events", BASE_NS, {"timestamp": {"sec": 0, "nsec": 0}, "level": 2,
                                 "message": "x", "name": "t", "file": "", "line": 0})  # fmt: skip
    w.close()
    with pytest.raises(UserError):
        w.write("/events", BASE_NS, {})


def test_support_polygon_margin_is_the_robots_definition():
    """hil/recording's margin (recorder side) against robot_emu's own (the truth's)."""
    from robot_emu.world import _hull, signed_distance_to_polygon

    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 3, 5, 8, 12):
        for _ in range(20):
            pts = rng.uniform(-0.1, 0.1, (n, 2))
            hull = np.array(_hull([tuple(p) for p in pts.tolist()]), dtype=float).reshape(-1, 2)
            poly = SupportPolygon(hull)
            for px, py in rng.uniform(-0.15, 0.15, (10, 2)).tolist():
                ref = signed_distance_to_polygon(np.array([px, py]), hull)
                got = poly.margin(px, py)
                assert (math.isnan(got) and math.isnan(ref)) or got == pytest.approx(ref, abs=1e-12)


def test_stability_margin_is_in_every_truth_message(synth):
    """On contact cycles the robot's own value; between them this cycle's CoM against the last
    contact cycle's polygon, by robot_emu's definition (issue #23: the plot legend was blank
    at 9 cycles in 10)."""
    from robot_emu.world import signed_distance_to_polygon

    path, fed = synth
    truth = [m for _, _, m in open_log(path).decoded(["/truth"])]
    assert len(truth) == 400 and all("stability_margin_m" in m for m in truth)
    poly = None
    for rec, m in zip(fed["truth"], truth, strict=True):
        if rec[10] is not None:
            poly = np.asarray(rec[10][2])
            assert m["stability_margin_m"] == pytest.approx(rec[10][1], abs=1e-6)
        else:
            ref = signed_distance_to_polygon(rec[8][:2], poly)
            assert m["stability_margin_m"] == pytest.approx(ref, abs=1e-6)
            assert "support_polygon_xy_m" not in m and "fell" not in m  # contact cycles only
