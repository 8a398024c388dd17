"""Bounded per-cycle records: the nodes' traces spool to .npy files, their timing quantiles
are streaming (the soak's flat resident set size is checked by tests/test_soak.py).

References: numpy's percentile on the same values (the streaming quantiles), numpy's own .npy
reader (the spool files).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from canlink.records import RowSpool, columns, load_records
from canlink.stats import LogHistogram

DT = np.dtype([("cycle", np.int64), ("x", np.float64), ("ok", np.bool_)])


def test_spool_round_trip_is_numpys_own_npy(tmp_path):
    path = tmp_path / "r.npy"
    sp = RowSpool(DT, str(path), pack_rows=8)
    rows = [(k, k * 0.5, k % 3 == 0) for k in range(1000)]
    for r in rows:
        sp.append(r)
        sp.pack()  # idle time: a block of 8 once 8 wait
    assert sp.pending < 8 and len(sp) == 1000
    sp.close()
    ref = np.array(rows, dtype=DT)
    assert np.array_equal(np.load(path), ref)  # numpy reads the file on its own
    assert np.array_equal(load_records(str(path)), ref)
    assert np.array_equal(columns(ref)["x"], ref["x"])


def test_spool_of_a_writer_that_died_reads_to_its_last_whole_row(tmp_path):
    path = tmp_path / "dead.npy"
    sp = RowSpool(DT, str(path), pack_rows=4)
    for k in range(10):
        sp.append((k, float(k), True))
        sp.pack()
    # no close(): the header still says 0 rows, 8 rows were written, 2 wait in memory
    with open(path, "ab") as f:
        f.write(b"\x01\x02\x03")  # half a row, as if killed mid-write
    got = load_records(str(path))
    assert got["cycle"].tolist() == list(range(8))


def test_spool_without_a_path_keeps_compact_blocks():
    sp = RowSpool(DT, None, pack_rows=16, max_pending=64)
    for k in range(200):
        sp.append((k, 1.0, False))  # never packed by hand: max_pending packs it
    assert sp.pending <= 64
    assert sp.records()["cycle"].tolist() == list(range(200))


def test_load_records_refuses_a_file_that_is_no_spool(tmp_path):
    p = tmp_path / "x.npy"
    p.write_bytes(b"not numpy at all")
    with pytest.raises(ValueError, match="not a record spool"):
        load_records(str(p))


@pytest.mark.parametrize("seed", [0, 1])
def test_streaming_quantiles_are_within_a_tenth_of_a_percent_of_numpys(seed):
    rng = np.random.default_rng(seed)
    # durations like the nodes': ~500 us with a tail to 8 ms, a NaN for a missing answer
    x = np.concatenate([rng.lognormal(math.log(5e-4), 0.3, 50_000), rng.uniform(1e-3, 8e-3, 500)])
    h = LogHistogram()
    for v in x.tolist():
        h.add(v)
    h.add(float("nan"))
    assert h.count == x.size and h.nan == 1
    assert h.max == x.max() and h.min == x.min()  # exact
    for q in (0.5, 0.9, 0.99, 0.999):
        assert h.quantile(q) == pytest.approx(np.percentile(x, 100 * q), rel=1e-3)
    assert LogHistogram().quantile(0.5) is None


def test_a_sparse_tails_quantile_interpolates_between_its_neighbours():
    # 1091 values: p99's rank 1080.9 falls between two tail values 6 us apart; numpy's
    # linear percentile is near the upper one, the lower bin alone is 0.5 % low
    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(3e-4, 6e-4, 1091))
    x[1075:] = 1.10e-3 + 6e-6 * np.arange(16)
    h = LogHistogram()
    for v in rng.permutation(x).tolist():
        h.add(v)
    for q in (0.5, 0.99, 0.995, 0.999, 1.0, 0.0):
        assert h.quantile(q) == pytest.approx(np.percentile(x, 100 * q), rel=1e-3), q


def test_merged_histograms_equal_one_of_everything():
    rng = np.random.default_rng(2)
    a, b, both = LogHistogram(), LogHistogram(), LogHistogram()
    for v in rng.uniform(1e-4, 1e-2, 2000).tolist():
        a.add(v)
        both.add(v)
    for v in rng.uniform(1e-4, 1e-1, 2000).tolist():
        b.add(v)
        both.add(v)
    a.merge(b)
    assert [a.quantile(q) for q in (0.1, 0.5, 0.99)] == [both.quantile(q) for q in (0.1, 0.5, 0.99)]
    with pytest.raises(ValueError, match="different bins"):
        a.merge(LogHistogram(lo=1e-6))
