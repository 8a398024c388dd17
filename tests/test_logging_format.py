"""Log format 2 (what Foxglove and Lichtblick read) and format-1 logs still read.

The format-1 log in tests/data was written by the recorder before this change (a 2.5 s
`hil run`, default ramp, seed 0); its run summary is in its `summary` metadata.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from test_logging_util import BASE_NS, check, write_synthetic

import canlink
from hil.analysis import analyse, open_log
from hil.analysis.compat import log_format, polygon_xy, upgrade
from hil.cli import main as hil_main
from hil.commands.replay import _robot_frames, logged_commands
from hil.recording import SCHEMAS
from hil.recording.encode import Encoder, FrameDecoder
from hil.recording.schemas import signals_schema
from hil.recording.writer import LogWriter

OLD_LOG = Path(__file__).parent / "data" / "log-v1-run-2.5s.mcap"


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    path = tmp_path_factory.mktemp("fmt") / "s.mcap"
    write_synthetic(path, cycles=300)
    return path


def _rules(schema: dict, where: str, out: list) -> None:
    """The apps' JSON-schema rules (Lichtblick mcap-support parseJsonSchema.ts), in Python."""
    if schema.get("type") != "object":
        out.append(f"{where}: root type {schema.get('type')!r}")
        return
    for name, f in schema.get("properties", {}).items():
        at = f"{where}.{name}"
        if "oneOf" in f:
            if not all(isinstance(a.get("const"), int | float) for a in f["oneOf"]):
                out.append(f"{at}: oneOf without number consts")
        elif f.get("type") == "object":
            _rules(f, at, out)
        elif f.get("type") == "array":
            item = f.get("items", {})
            if item.get("type") == "object":
                _rules(item, at + "[]", out)
            elif item.get("type") not in ("boolean", "number", "integer", "string"):
                out.append(f"{at}: array items of type {item.get('type')!r}")
        elif f.get("type") not in ("boolean", "number", "integer", "string"):
            out.append(f"{at}: type {f.get('type')!r}")


def test_every_schema_is_in_the_subset_the_apps_parse():
    schemas = dict(SCHEMAS)
    for profile in canlink.PROFILES:
        name, sch = signals_schema(canlink.load_contract(profile=profile).db, profile)
        schemas[name] = sch
    problems: list[str] = []
    for name, sch in schemas.items():
        _rules(sch, name, problems)
    assert problems == []
    # and the rules do catch what format 1 wrote
    bad: list[str] = []
    _rules({"type": "object", "properties": {"a": {"type": ["number", "null"]},
            "P": {"type": "array", "items": {"type": "array"}}}}, "old", bad)  # fmt: skip
    assert len(bad) == 2


def test_format_metadata_and_message_indexes(synth):
    r = open_log(synth).preload()
    assert log_format(r.metadata) == 2 and log_format(open_log(OLD_LOG).preload().metadata) == 1
    with open(synth, "rb") as f:  # mcap's own indexed reader: every channel indexed per chunk
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.chunk_indexes
        for ci in summary.chunk_indexes:
            assert ci.message_index_offsets and ci.message_index_length > 0
        n = sum(1 for _ in reader.iter_messages(log_time_order=True))
    assert n == sum(summary.statistics.channel_message_counts.values())


def test_not_finite_values_are_absent_fields(tmp_path):
    c = canlink.load_contract(profile="fd")
    w = LogWriter(tmp_path / "n.mcap")
    enc = Encoder(w, c, base_ns=BASE_NS)
    nan = float("nan")
    enc.handle(("E", 0, BASE_NS, 0.0, nan, 0.1, 0.0, 0.0, np.array([nan, 0.0, 0.3]),
                np.zeros((2, 3)), None, True, False, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
    est = (nan, 0.0, 0.0, 0.0, 1e-3, 1e-3, np.zeros(3), False, False, True,
           np.full(7, nan), np.eye(7).ravel())  # fmt: skip
    enc.handle(("C", 0, BASE_NS, nan, 2, 1, nan, 0.02, (0.0, 0.0), (nan, 0.0), None, 0, 0, est))
    enc.finish()
    w.close()
    msgs = {t: m for t, _, m in open_log(tmp_path / "n.mcap").decoded()}
    truth, ctrl, est_m = msgs["/truth"], msgs["/controller"], msgs["/estimator"]
    assert "ramp_roll_rad" not in truth and "com_world_m" not in truth
    assert truth["ramp_pitch_rad"] == 0.1
    assert "compute_us" not in ctrl and "roll_est_rad" not in ctrl and "com_xy_m" not in ctrl
    assert ctrl["pitch_est_rad"] == 0.02 and ctrl["target_xy_m"] == [0.0, 0.0]
    assert "roll_rad" not in est_m and "x" not in est_m and est_m["P_shape"] == [7, 7]
    assert est_m["P"] == np.eye(7).ravel().tolist()
    for topic, m in msgs.items():
        check(m, SCHEMAS[{"/truth": "hil.GroundTruth", "/controller": "hil.ControllerCycle",
                          "/estimator": "hil.SlopeEstimate", "/emulator": "hil.EmulatorCycle",
                          "/events": "foxglove.Log"}[topic]])  # fmt: skip
    assert "null" not in json.dumps(list(msgs.values()))


def test_old_log_analyses_to_its_own_run_summary():
    r = open_log(OLD_LOG)
    got = analyse(r).summary
    run = {k: json.loads(v) for k, v in r.metadata["summary"].items()}
    assert run["slope_error_rms_deg"] is not None
    for key in ("fell", "sim_time_s", "deadline_misses", "frames_lost", "frames_rejected"):
        assert got[key] == run[key], key
    for key, tol in (("com_error_rms_mm", 2e-3), ("com_error_max_mm", 2e-3),
                     ("stability_margin_min_mm", 2e-3), ("foot_slip_max_mm", 2e-3),
                     ("cycle_time_p50_us", 0.11), ("slope_error_rms_deg", 2e-4),
                     ("slope_error_max_deg", 2e-4)):  # fmt: skip
        assert got[key] == pytest.approx(run[key], abs=tol), key


def test_old_and_new_logs_export_the_same_columns(tmp_path, synth):
    heads = {}
    for tag, log in (("old", OLD_LOG), ("new", synth)):
        out = tmp_path / tag
        assert hil_main(["export", str(log), "--format", "csv", "--out", str(out)]) == 0
        heads[tag] = {t: next(csv.reader(open(out / f"{t}.csv"))) for t in ("truth", "estimator")}
    # the robot node's timing exists only in logs recorded since (tests/test_analysis_timing.py)
    timing = ("t_sync_ns", "emulator_busy_us", "command_latency_us")
    assert set(timing) <= set(heads["new"]["truth"])
    for table in ("truth", "estimator"):
        # polygons differ in vertex count between the two runs; every other column is the same
        old, new = ([c for c in heads[k][table] if "polygon" not in c and c not in timing]
                    for k in ("old", "new"))  # fmt: skip
        assert old == new, table
    assert "P_48" in heads["old"]["estimator"] and "P_shape_1" in heads["old"]["estimator"]
    assert "support_polygon_xy_m_0_x" in heads["old"]["truth"]
    assert "support_polygon_xy_m_0_x" in heads["new"]["truth"]


def test_upgrade_of_format_1_messages():
    old = {"cycle": 10, "t_s": None, "P": [[1.0, 2.0], [3.0, 4.0]], "x": [1.0, None]}
    assert upgrade("/estimator", old) == {"cycle": 10, "P": [1.0, 2.0, 3.0, 4.0],
                                          "P_shape": [2, 2]}  # fmt: skip
    poly = [[0.1, -0.2], [0.3, 0.4]]
    new = upgrade("/truth", {"cycle": 0, "support_polygon_xy_m": poly})
    assert new["support_polygon_xy_m"] == [{"x": 0.1, "y": -0.2}, {"x": 0.3, "y": 0.4}]
    assert polygon_xy(new["support_polygon_xy_m"]).tolist() == poly == polygon_xy(poly).tolist()
    assert upgrade("/truth", new) == new


def test_old_log_replay_reads_every_robot_frame():
    r = open_log(OLD_LOG)
    c = canlink.load_contract(profile="fd")
    robot = {s.frame_id for s in c.specs.values() if s.sender == "ROBOT"}
    n_robot = sum(1 for _, _, m in r.decoded(["/can/frames"]) for f in m["frames"]
                  if f["id"] in robot)  # fmt: skip
    truth: dict = {}
    assert sum(1 for _ in _robot_frames(r, c, truth, oracle=True)) == n_robot > 2500 * 4
    assert len(truth) == 2500
    assert len(logged_commands(r, c)) == 2500 * len(c.groups["command"])


def test_grouped_chunks_give_the_oracle_its_truth_first(synth):
    """Messages are grouped by channel inside a chunk (/can/frames of a chunk may come before
    its /truth): replay still has each cycle's truth before that cycle's frames."""
    r = open_log(synth)
    c = canlink.load_contract(profile="fd")
    dec = FrameDecoder(c)
    truth: dict = {}
    cycles = []
    for msg in _robot_frames(r, c, truth, oracle=True):
        dec.decode(msg.arbitration_id, bytes(msg.data))
        if dec.cycle >= 0:
            assert dec.cycle in truth
            cycles.append(dec.cycle)
    assert cycles[-1] == 299 and not math.isnan(truth[299][0])


def test_a_corrupted_sync_never_moves_the_logs_cycle():
    """The soak flips bits in frames: a SYNC whose E2E CRC fails must not date the frames
    after it (its cycle field read 2^28 cycles away and rolled the log over)."""
    c = canlink.load_contract(profile="fd")
    tx, dec = c.robot_tx(), FrameDecoder(c)
    (s5,) = [m for m in tx.sync(5) if m.arbitration_id == dec.sync_id]
    dec.decode(s5.arbitration_id, bytes(s5.data))
    assert dec.cycle == 5
    (s6,) = [m for m in tx.sync(6) if m.arbitration_id == dec.sync_id]
    bad = bytearray(s6.data)
    bad[-1] ^= 0x80  # a bit of the cycle field's end of the payload
    assert not canlink.e2e.check_crc(bad, s6.arbitration_id)
    dec.decode(s6.arbitration_id, bytes(bad))
    assert dec.cycle == 5  # kept
    dec.decode(s6.arbitration_id, bytes(s6.data))
    assert dec.cycle == 6
