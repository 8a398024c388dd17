"""The recorder survives a producer killed while holding its queue's write lock.

The soak SIGKILLs the controller process. A multiprocessing queue's feeder thread holds the
queue's shared write lock while it writes a message: a producer killed then leaves the lock
held for good, and with one queue shared by every producer the robot's next write blocked
forever (seen as a 1 h soak that stopped at its first kill). Each killable producer has a
queue of its own (Recorder(own_queues=N), Recorder.own_queue()).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal

from hil.recording import Recorder


def _die_holding_the_lock(q) -> None:
    q.put(("D", "controller", 3))  # sent before the kill: must reach the log
    q.close()
    q.join_thread()  # the item is in the pipe
    q._wlock.acquire()  # as a feeder thread in mid-write
    os.kill(os.getpid(), signal.SIGKILL)


def _recorder(tmp_path, own: int) -> Recorder:
    ctx = mp.get_context("spawn")
    rec = Recorder(
        ctx, tmp_path / "k.mcap", kind="soak", profile="fd", config={}, expected_s=1.0,
        own_queues=own,
    )  # fmt: skip
    rec.start()
    return rec


def test_a_killed_producer_blocks_nobody_and_what_it_sent_is_kept(tmp_path):
    rec = _recorder(tmp_path, own=2)
    ctx = mp.get_context("spawn")
    q = rec.own_queue()
    assert q is not rec.queue and rec.own_queue() is not q
    assert rec.own_queue() is rec.queue  # both used up: the shared one
    p = ctx.Process(target=_die_holding_the_lock, args=(q,))
    p.start()
    p.join(60)
    assert p.exitcode == -signal.SIGKILL
    rec.queue.put(("D", "emulator", 0))  # the robot's side still writes
    res = rec.close({"cycles": 0}, timeout_s=60)
    assert res["dropped_batches"] == {"controller": 3, "emulator": 0}
    assert (tmp_path / "k.mcap").stat().st_size > 0


def test_without_own_queues_everything_goes_through_the_shared_one(tmp_path):
    rec = _recorder(tmp_path, own=0)
    assert rec.own_queue() is rec.queue
    rec.queue.put(("D", "controller", 1))
    res = rec.close(None, timeout_s=60)
    assert res["dropped_batches"] == {"controller": 1}
