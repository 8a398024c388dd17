"""The recorder's backlog is bounded in bytes and holds the batches packed (issue #20, memory).

The recorder falls behind its producers whenever it gets less CPU than it needs (in real time
below the SCHED_FIFO nodes; in lockstep on the controller's busy core). Its forwarders then
kept up to 2000 batches unpickled (~56 kB each as resident memory): a 1 h lockstep soak's
recorder grew 188 -> 300 MB, a 10 min real-time one 193 -> 242 MB, and a lockstep soak on one
core showed the local queue at its 2000 batches (+62 MB) and the robot's queue buffer behind
it (+78 MB). Now what waits is the batches' pickles (`tap.Batch`), at most
`budget` bytes of them; past that the producers' short queues fill, and a real-time producer
drops and counts. The references here are computed independently: each batch's pickle size by
pickle itself, the count that fits by a running sum.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import pickle
import threading
import time
import tracemalloc

import numpy as np
import pytest

from hil.recording import Telemetry, tap
from hil.recording import recorder as R

IN_QUEUE = 8  # the producer's own multiprocessing queue


def _robot_batch(i: int, rng) -> list:
    """20 cycles of robot records shaped as tap.py's: 7 frames and one truth record a cycle."""
    out = []
    for c in range(20):
        k = 20 * i + c
        for f in range(7):
            out.append(("F", 1_800_000_000_000_000_000 + k * 1_000_000 + f * 30_000, 0x80 + f,
                        rng.bytes(64), True, True, f % 2))  # fmt: skip
        contact = None
        if k % 10 == 0:
            contact = (rng.random((8, 2)), 0.03, rng.random((6, 2)), (True, True), False, "",
                       rng.random(3), rng.random(4), rng.random(21))  # fmt: skip
        out.append(("E", k, 1_800_000_000_000_000_000 + k * 1_000_000, k * 1e-3,
                    *rng.random(4).tolist(), rng.random(3), rng.random((2, 3)), contact,
                    True, False, 0, 0, 0, 0, 0, 0, 0, (4e-4, 3e-4)))  # fmt: skip
    return out


def _wait(cond, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_a_recorder_behind_keeps_at_most_its_budget_packed_and_the_producer_drops_and_counts(
    monkeypatch,
):
    monkeypatch.setattr(tap, "PUT_TIMEOUT_S", 1.0)  # a put that finds no room fails soon
    rng = np.random.default_rng(0)
    batches = [_robot_batch(i, rng) for i in range(80)]
    sizes = [len(pickle.dumps(b, protocol=pickle.HIGHEST_PROTOCOL)) for b in batches]
    fit = 40  # the budget holds 40 batches and half of the 41st
    budget = sum(sizes[:fit]) + sizes[fit] // 2
    k = max(n for n, s in enumerate(itertools.accumulate(sizes), 1) if s <= budget)
    assert k == fit
    n_put = k + 1 + IN_QUEUE  # k wait in the backlog, 1 in its forwarder's hand, 8 in the queue

    q = mp.get_context("spawn").Queue(maxsize=IN_QUEUE)
    q.cancel_join_thread()  # a failing test must not wait at exit for a backlog nobody drains
    tel = Telemetry(q, source="emulator", blocking=True)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        backlog = R._merged(q, (), budget)  # the recorder's main loop does not take anything
        for b in batches[:n_put]:
            tel.batch = list(b)
            tel.flush()
        _wait(lambda: backlog.qsize() >= k and q.qsize() == IN_QUEUE)
        time.sleep(0.3)  # nothing more comes in
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    waiting = (backlog.qsize(), q.qsize(), tel.dropped_batches, round(grown / 2**20, 2))
    assert waiting[:3] == (k, IN_QUEUE, 0), waiting
    # the batches wait as their pickles: the bytes counted are exactly theirs, within the budget
    assert backlog.nbytes == sum(sizes[:k]) <= budget
    assert backlog.peak_bytes == backlog.nbytes and backlog.peak_batches == k
    # and so the memory: unpickled, these 41 batches took ~5x their pickles
    assert grown < 1.6 * sum(sizes[: k + 1]) + 256 * 1024, (grown, sum(sizes[: k + 1]))

    # a real-time producer (non-blocking) finds its queue full: the batch is dropped, counted
    tel.blocking = False
    tel.batch = list(batches[n_put])
    tel.flush()
    assert tel.dropped_batches == 1
    # the recorder catches up: everything sent comes out in order, then the close's count
    got = []

    def drain() -> None:
        while True:
            item = backlog.get(timeout=10)
            if item[0] == "X":
                return
            got.append(item)

    th = threading.Thread(target=drain, daemon=True)
    th.start()
    tel.close()
    q.put(("X", None), timeout=10)
    th.join(10)
    assert not th.is_alive()
    assert [i[0] for i in got] == ["B"] * n_put + ["D"]
    assert got[-1] == ("D", "emulator", 1)
    from hil.recording.tap import Batch

    for item, b in zip(got[:n_put], batches, strict=False):  # unpacked on use, as sent
        assert isinstance(item[2], Batch) and item[2].packed
        assert pickle.dumps(list(item[2]), protocol=pickle.HIGHEST_PROTOCOL) == pickle.dumps(
            b, protocol=pickle.HIGHEST_PROTOCOL
        )
        assert not item[2].packed
    assert backlog.nbytes == 0 and backlog.qsize() == 0
    assert backlog.report() == {
        "budget_mb": round(budget / 2**20, 1),
        "peak_mb": round(sum(sizes[:k]) / 2**20, 2),
        "peak_batches": k,
    }


def test_a_batch_larger_than_the_budget_waits_alone_and_empty_gets_time_out():
    from hil.recording.tap import Batch

    bl = R._Backlog(budget=10)
    big = ("B", "emulator", pickle.loads(pickle.dumps(Batch([("C", 1)] * 50))))
    assert big[2].nbytes > 10
    bl.put(big)  # room for nothing, but the backlog was empty
    assert bl.qsize() == 1
    bl.put(("D", "emulator", 0))  # control items take no room
    assert bl.get(timeout=1) is big and bl.get(timeout=1) == ("D", "emulator", 0)
    with pytest.raises(R._queue.Empty):
        bl.get(timeout=0.05)


def test_a_batch_in_the_same_process_is_the_list_it_was_given():
    from hil.recording.tap import Batch

    recs = [("C", 1, 2), ("C", 2, 3)]
    b = Batch(recs)
    assert not b.packed and b.nbytes == 0 and list(b) == recs and len(b) == 2
    p = pickle.loads(pickle.dumps(b))
    assert p.packed and p.nbytes == len(pickle.dumps(recs, protocol=pickle.HIGHEST_PROTOCOL))
    assert list(p) == recs and not p.packed


def test_dropped_batches_are_reported_in_one_line():
    from hil.recording.recorder import recording_report

    res = {"dropped_batches": {"emulator": 3, "controller": 0}, "backlog": {"peak_batches": 1}}
    rep, warn = recording_report(res)
    assert rep == {"dropped_batches": {"emulator": 3, "controller": 0},
                   "backlog": {"peak_batches": 1}}  # fmt: skip
    assert warn is not None and "3 batches of 20 cycles dropped" in warn and "emulator 3" in warn
    assert recording_report({"dropped_batches": {"emulator": 0}})[1] is None
