"""The compiled scanning kernels of `hil analyze` (hil/analysis/scan.py) against independent
references: Python's float() and json.loads for numbers and fields, mcap's own StreamReader
for the records of a chunk, a plain list for the decimated series; and the analysis of a log
whose messages are re-serialised in another key order and without chunks (the generic path)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from test_logging_util import write_synthetic

from hil.analysis import analyse, open_log
from hil.analysis.metrics import Series
from hil.analysis.scan import FieldSpec, dlc_busy, first_number, records


def _pack(texts: list[bytes]):
    buf = np.frombuffer(b"".join(texts), dtype=np.uint8)
    end = np.cumsum([len(t) for t in texts]).astype(np.int64)
    return buf, end - np.array([len(t) for t in texts], dtype=np.int64), end


def _read(spec, texts):
    buf, start, end = _pack(texts)
    return spec.read(buf, start, end)


FLOATS = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(FLOATS, FLOATS.map(lambda x: round(x, 6)),
                          st.integers(-(2**62), 2**62)), min_size=1, max_size=40))  # fmt: skip
def test_numbers_parse_like_python_or_are_flagged(vals):
    texts = [json.dumps({"v": v, "w": [v, -v]}).encode() for v in vals]
    f = _read(FieldSpec([("v", -1), ("w", 1)]), texts)
    for i, v in enumerate(vals):
        if f.flags[i]:  # outside the exact fast path: the caller re-reads it with json
            continue
        got, got_w = f.col("v")[i], f.col("w[1]")[i]
        assert np.float64(got).tobytes() == np.float64(float(v)).tobytes(), v
        assert np.float64(got_w).tobytes() == np.float64(float(-v)).tobytes(), v
        if isinstance(v, int):
            assert f.icol("v")[i] == v
    # the recorder's values (6 decimals, small integers, 19-digit ns times) are never flagged
    rng = np.random.default_rng(5)
    mine = [round(float(x), 6) for x in rng.normal(0, 3, 2000)] + [1_797_226_237_269_078_000]
    f = _read(FieldSpec([("v", -1)]), [json.dumps({"v": v}).encode() for v in mine])
    assert not f.flags.any()
    assert f.col("v").tolist() == [float(v) for v in mine]
    assert f.icol("v")[-1] == 1_797_226_237_269_078_000


def test_fields_in_any_layout_and_missing_or_odd_values():
    spec = FieldSpec([("cycle", -1), ("a", -1), ("xy", 0), ("xy", 1), ("ok", -1), ("gone", -1)])
    objs = [
        {"cycle": 3, "a": 1.5, "xy": [0.25, -2e-07], "ok": True},
        {"ok": False, "xy": [1, 2], "a": -0.0, "cycle": -1},  # another key order
        {"s": 'has "a":9, "cycle":7 inside', "nested": {"a": 8, "xy": [9, 9]}, "cycle": 4},
        {"cycle": 5, "a": None, "xy": None, "ok": None},  # nulls
        {"cycle": 6, "a": "text", "xy": [[1, 2], 3]},  # not numbers
    ]
    texts = [json.dumps(o).encode() for o in objs]
    texts.append(b' { "cycle" : 8 , "a" :\t2.5 , "xy" : [ 1.0 , 4.0 ] } ')  # spaces
    f = _read(spec, texts)
    assert not f.flags.any()
    assert f.icol("cycle").tolist() == [3, -1, 4, 5, 6, 8]
    a = f.col("a")
    assert a[0] == 1.5 and a[1] == 0.0 and np.signbit(a[1]) and np.isnan(a[2])
    assert np.isnan(a[3]) and np.isnan(a[4]) and a[5] == 2.5
    assert f.has("a").tolist() == [True, True, False, True, True, True]  # top level only
    assert f.col("xy[1]")[0] == -2e-07 and f.col("xy[0]")[1] == 1.0 and f.col("xy[1]")[5] == 4.0
    assert np.isnan(f.col("xy[0]")[3]) and np.isnan(f.col("xy[0]")[4])
    assert f.icol("ok")[:2].tolist() == [1, 0] and not f.has("gone").any()


def test_malformed_messages_are_flagged_for_json():
    f = _read(FieldSpec([("a", -1)]), [b'{"b":1', b"[1,2]", b'{"a" 1}', b'{"b":"x', b'{"a":1}'])
    assert f.flags.tolist() == [2, 2, 2, 2, 0] and f.col("a")[4] == 1.0


def test_first_number_and_dlc_busy():
    frames = b'{"frames":[{"id":1,"dlc":8,"data":"00"},{"id":2,"dlc":64,"data":"dlc"}]}'
    texts = [b'{"H":{"cycle":1,"compute_time_us":412}}', b'{"x":1}', frames]
    buf, start, end = _pack(texts)
    out, ok = np.empty(3), np.empty(3, np.uint8)
    first_number(buf, start, end, np.frombuffer(b'"compute_time_us":', np.uint8).copy(), out, ok)
    assert ok.tolist() == [1, 0, 0] and out[0] == 412.0
    lut = np.arange(65, dtype=float) * 1e-6
    assert dlc_busy(buf, start, end, lut) == pytest.approx((8 + 64) * 1e-6)


def test_records_of_a_chunk_match_mcaps_stream_reader(tmp_path):
    stream = io.BytesIO()
    w = Writer(stream, compression=CompressionType.NONE, use_chunking=False)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    cids = [w.register_channel(f"/t{i}", "json", sid) for i in range(3)]
    rng = np.random.default_rng(2)
    for k in range(200):
        c = cids[int(rng.integers(0, 3))]
        w.add_message(c, 10**18 + k * 10**6, b"x" * int(rng.integers(0, 300)), 5 + k)
    w.finish()
    data = stream.getvalue()
    ref = [r for r in StreamReader(io.BytesIO(data)).records if type(r).__name__ == "Message"]
    # the data section after the magic and the header: a sequence of records, like a chunk
    body = data[8 + 9 + int.from_bytes(data[9:17], "little") :]
    op, start, end, cid, tlog, status = records(np.frombuffer(body, np.uint8))
    msg = op == 5
    assert status == 0 and msg.sum() == len(ref)
    assert cid[msg].tolist() == [r.channel_id for r in ref]
    assert tlog[msg].tolist() == [r.log_time for r in ref]
    assert [body[s:e] for s, e in zip(start[msg], end[msg], strict=True)] == [r.data for r in ref]
    # a record cut short is reported, the records before it are kept
    op2, *_, status2 = records(np.frombuffer(body[: int(end[msg][50]) - 3], np.uint8))
    assert status2 == 1 and (op2 == 5).sum() == 50


def test_series_keeps_every_stride_th_row():
    rng = np.random.default_rng(4)
    for cap in (7, 10, 64):
        s, rows = Series(2, cap=cap), []
        for _ in range(200):
            block = rng.normal(size=(int(rng.integers(0, 3 * cap)), 2))
            if rng.random() < 0.3:
                for r in block:
                    s.add(*r)
            else:
                s.columns(block[:, 0], block[:, 1])
            rows.extend(block.tolist())
            ref = np.array(rows).reshape(-1, 2)[:: s.stride]
            assert len(ref) < cap and np.array_equal(s.array(), ref)


def _rewrite(src, dst, drop=(), reserialise=False) -> None:
    """Copy a log with mcap's own writer, unchunked, without the topics in `drop`;
    reserialise: every message as json.dumps(sort_keys=True) (another layout, with spaces)."""
    r = open_log(src).preload()
    with open(dst, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        for name, data in r.attachments.items():
            w.add_attachment(0, 0, name, "application/octet-stream", data)
        for name, md in r.metadata.items():
            w.add_metadata(name, md)
        ids: dict[str, int] = {}
        for topic, t_log, t_pub, data in r.messages():
            if topic in drop:
                continue
            if topic not in ids:
                sid = w.register_schema(topic, "jsonschema", b"{}")
                ids[topic] = w.register_channel(topic, "json", sid)
            if reserialise:
                data = json.dumps(json.loads(data), sort_keys=True).encode()
            w.add_message(ids[topic], t_log, data, t_pub)
        w.finish()


def test_analysis_does_not_depend_on_layout_or_chunking(tmp_path):
    """The same log with every message re-serialised (sorted keys, spaces) and written without
    chunks gives the same summary: the fast path assumes nothing about the recorder's layout."""
    src = tmp_path / "s.mcap"
    write_synthetic(src, cycles=300)
    ref = analyse(open_log(src)).summary
    _rewrite(src, tmp_path / "other.mcap", reserialise=True)
    got = analyse(open_log(tmp_path / "other.mcap")).summary
    assert {k: v for k, v in got.items() if k != "log"} == {
        k: v for k, v in ref.items() if k != "log"
    }

    # the chunks read ahead in a thread are the chunks read in line
    def blocks(prefetch):
        return [(b.raw, {k: [a.tolist() for a in v] for k, v in b.topics.items()})
                for b in open_log(src).chunks(prefetch=prefetch)]  # fmt: skip

    assert blocks(True) == blocks(False)


def test_log_without_controller_internals(tmp_path, monkeypatch):
    """A robot-only log (hil emulate): compute times from the CTRL_HEARTBEAT signals, no slope
    error, and truth rows waiting for controller rows are bounded (PENDING_MAX)."""
    from hil.analysis import metrics
    from hil.recording.encode import SIGNALS_EVERY

    src = tmp_path / "s.mcap"
    n = 2200  # past the 2 s warm-up of the slope error
    write_synthetic(src, cycles=n)
    full = analyse(open_log(src)).summary
    _rewrite(src, tmp_path / "emu.mcap", drop=("/controller", "/estimator"))
    monkeypatch.setattr(metrics, "PENDING_MAX", 50)
    s = analyse(open_log(tmp_path / "emu.mcap")).summary
    assert full["slope_error_rms_deg"] is not None and s["slope_error_rms_deg"] is None
    assert s["sim_time_s"] == pytest.approx(n * 1e-3)
    hb = [400 + k % 7 for k in range(0, n, SIGNALS_EVERY)]  # test_logging_util's heartbeats
    assert s["cycle_time_p50_us"] == pytest.approx(np.percentile(hb, 50))
    assert s["cycle_time_p99_us"] == pytest.approx(np.percentile(hb, 99))
    for key in ("com_error_rms_mm", "stability_margin_min_mm", "foot_slip_max_mm"):
        assert s[key] == full[key]
