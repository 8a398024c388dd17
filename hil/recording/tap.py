"""Telemetry side channel: what the node processes do for recording (kept cheap).

The hooks copy a few arrays into a tuple and append it to a local batch; every `batch_cycles`
cycles the batch goes into a multiprocessing queue in one `put`, as a `Batch` (its records one
pickle, which stays packed while it waits in the recorder). Encoding and writing happen in the
recorder process (hil/recording/recorder.py), never in the 1 ms loop. `TapBus` wraps the
robot's bus and notes every frame it sends and every foreign frame it receives (udp_multicast
echoes a node's own frames back; those are the frames already noted at send).

Record tuples (first item is the kind):
  ("F", t_wall_ns, arbitration_id, data bytes, is_fd, bitrate_switch, dir 0 tx / 1 rx)
  ("E", cycle, t_sync_ns, truth fields..., contact tuple or None, command_ok, hold, counters,
        (busy_s, latency_s) of cycle - 1, known at this tick)
  ("T", last cycle, t_sync_ns, command_ok, hold, counters, (busy_s, latency_s) of it): once, at
        close, after the node's last period and its drain (what no "E" record can know)
  ("C", cycle, t_wall_ns, compute_us, state, flags, roll, pitch, target_xy, com_xy, q_cmd,
        frames_rejected, frames_lost, estimate or None)
"""

from __future__ import annotations

import pickle
import queue as _queue
import time

import numpy as np

#: Cycles per batch put into the queue (20 ms of data at 1 kHz).
BATCH_CYCLES = 20
#: Longest wait for room in the queue before a batch is counted as dropped (lockstep only).
PUT_TIMEOUT_S = 5.0


def _packed(blob: bytes) -> Batch:
    """A `Batch` as it arrives in another process: its records still one pickle."""
    b = Batch.__new__(Batch)
    b._records, b._blob = None, blob
    return b


class Batch:
    """One node's records of BATCH_CYCLES cycles on their way to the recorder.

    Pickled (by the queue's feeder thread, off the loop) it carries its records as one pickle
    of their own, which arrives as it left: a batch waiting in the recorder costs its pickled
    bytes (`nbytes`, ~14 kB for 20 robot cycles of the fd profile), not the ~76 kB of Python
    objects its records unpickle to (tuples, ints, bytes, small numpy arrays). Iterating it
    unpacks it (once)."""

    __slots__ = ("_blob", "_records")

    def __init__(self, records: list) -> None:
        self._records: list | None = records
        self._blob: bytes | None = None

    def __reduce__(self):
        blob = self._blob
        if blob is None:
            blob = pickle.dumps(self._records, protocol=pickle.HIGHEST_PROTOCOL)
        return (_packed, (blob,))

    @property
    def nbytes(self) -> int:
        """Bytes of the pickle it holds while packed; 0 once unpacked (or never packed)."""
        return 0 if self._blob is None else len(self._blob)

    @property
    def packed(self) -> bool:
        return self._records is None

    def records(self) -> list:
        if self._records is None:
            self._records, self._blob = pickle.loads(self._blob), None
        return self._records

    def __iter__(self):
        return iter(self.records())

    def __len__(self) -> int:
        return len(self.records())


class Telemetry:
    """Batching producer for one node process.

    q: the recorder's multiprocessing queue. failed: an Event the recorder sets when it cannot
    write (the node then stops). blocking: wait for room (lockstep) or drop and count (real
    time, where waiting would be a deadline miss).
    """

    def __init__(self, q, failed=None, *, source: str, blocking: bool = True) -> None:
        self.q = q
        self.failed = failed
        self.source = source
        self.blocking = blocking
        self.batch: list[tuple] = []
        self.dropped_batches = 0
        self._cycles = 0
        #: Called by close() before the last batch ships: a hook's closing record ("T").
        self.closing = None

    def add(self, rec: tuple) -> None:
        self.batch.append(rec)

    def end_cycle(self) -> bool:
        """Count a cycle; ship the batch when due. False if the recorder failed (stop)."""
        self._cycles += 1
        if self._cycles % BATCH_CYCLES == 0:
            self.flush()
            if self.failed is not None and self.failed.is_set():
                return False
        return True

    def flush(self) -> None:
        if not self.batch:
            return
        batch, self.batch = Batch(self.batch), []
        try:
            if self.blocking:
                self.q.put(("B", self.source, batch), timeout=PUT_TIMEOUT_S)
            else:
                self.q.put_nowait(("B", self.source, batch))
        except _queue.Full:
            self.dropped_batches += 1

    def close(self) -> None:
        """Ship what is left and say how many batches were dropped."""
        if self.closing is not None:
            self.closing()
        self.flush()
        try:
            self.q.put(("D", self.source, self.dropped_batches), timeout=PUT_TIMEOUT_S)
        except _queue.Full:
            pass


class TapBus:
    """A python-can bus wrapper that notes every frame into a Telemetry batch.

    own_ids: arbitration IDs the wrapped node sends (their echoes are not noted twice).
    """

    def __init__(self, bus, tel: Telemetry, own_ids) -> None:
        self.bus = bus
        self.tel = tel
        self.own = frozenset(own_ids)

    def send(self, msg, timeout=None) -> None:
        self.bus.send(msg, timeout)
        self.tel.batch.append(
            ("F", time.time_ns(), msg.arbitration_id, bytes(msg.data), msg.is_fd,
             msg.bitrate_switch, 0)
        )  # fmt: skip

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is not None and msg.arbitration_id not in self.own:
            self.tel.batch.append(
                ("F", time.time_ns(), msg.arbitration_id, bytes(msg.data), msg.is_fd,
                 msg.bitrate_switch, 1)
            )  # fmt: skip
        return msg

    def shutdown(self) -> None:
        self.bus.shutdown()

    def __getattr__(self, name):
        return getattr(self.bus, name)


def emulator_hook(node, tel: Telemetry):
    """An ``EmulatorNode.on_cycle`` hook that records truth, counters and the cycle's timing.

    Contact-derived truth (support polygon, margin, contacts, fall) costs a convex hull, so like
    the node's own trace it is read only every ``trace.contact_every`` cycles, together with the
    base pose and the true joint positions; the rest is read every cycle.

    Timing (the node's ``timing_of`` its last two cycles, docs/logging.md): the record's time
    is when SYNC(k) went out, on the monotonic clock (``perf_counter``) shifted once to the epoch,
    so record times difference exactly into SYNC periods; the record carries the robot's work
    of cycle k-1 and the latency of the answer to SYNC(k-1) (known only at tick k, hence one
    record late). The last cycle's work and latency go in the closing "T" record.
    """
    stats, rx, servos = node.stats, node.rx.stats, node.servos
    every = max(1, int(getattr(node.trace, "contact_every", 1)))
    timing_of = node.timing_of
    # one shift from the monotonic clock to the epoch: times keep the monotonic differences
    off_ns = time.time_ns() - time.perf_counter_ns()
    nan = float("nan")
    last = [0, True]  # cycle, command_ok of the last record

    def on_cycle(k, truth, readings, targets, cmd) -> None:
        c = None
        if k % every == 0:
            c = (
                truth.sole_corners_xy_m,
                truth.stability_margin_m,
                truth.support_polygon_xy_m,
                truth.foot_contact,
                truth.fell,
                truth.fell_reason,
                truth.base_pos_m,
                truth.base_quat_xyzw,
                np.array(truth.q_rad, dtype=float),
            )
        timing = timing_of(k - 1) if k > 0 else (nan, nan)
        last[0], last[1] = k, cmd is not None
        tel.batch.append(
            (
                "E",
                k,
                off_ns + round(node.sync_wall_s * 1e9),
                truth.t_s,
                truth.ramp_roll_rad,
                truth.ramp_pitch_rad,
                truth.ramp_roll_rate_radps,
                truth.ramp_pitch_rate_radps,
                truth.com_world_m.copy(),
                truth.foot_pos_ramp_m,
                c,
                cmd is not None,
                servos.hold,
                stats.deadline_misses,
                stats.commands_timed_out,
                stats.commands_late,
                servos.clamped,
                servos.rejected,
                rx.total_rejected,
                rx.total_lost,
                timing,
            )
        )
        if not tel.end_cycle():
            node.stop()

    def closing() -> None:
        if node.sync_wall_s != node.sync_wall_s:  # no SYNC went out
            return
        tel.batch.append(
            (
                "T",
                last[0],
                off_ns + round(node.sync_wall_s * 1e9),
                last[1],
                servos.hold,
                stats.deadline_misses,
                stats.commands_timed_out,
                stats.commands_late,
                servos.clamped,
                servos.rejected,
                rx.total_rejected,
                rx.total_lost,
                timing_of(last[0]),
            )
        )

    tel.closing = closing
    return on_cycle


#: Bus cycles per recorded estimator state (state, covariance, flags).
ESTIMATOR_EVERY = 10


def controller_hook(node, tel: Telemetry):
    """A ``ControllerNode.on_cycle`` hook that records the law's and the estimator's state."""
    rx = node.rx.stats

    def on_cycle(res, compute_us, core) -> None:
        est = core.last_estimate
        e = None
        # The estimator's full state every ESTIMATOR_EVERY cycles (100 Hz): its roll and pitch
        # are in every controller record anyway.
        if est is not None and res.cycle % ESTIMATOR_EVERY == 0:
            kf = core.estimator
            e = (
                est.roll_rad,
                est.pitch_rad,
                est.roll_rate_radps,
                est.pitch_rate_radps,
                est.roll_std_rad,
                est.pitch_std_rad,
                est.bias_radps,
                est.healthy,
                est.accel_gated,
                est.stale,
                kf.x.ravel().copy(),
                kf.P.ravel().copy(),
            )
        tel.batch.append(
            (
                "C",
                res.cycle,
                time.time_ns(),
                compute_us,
                res.state,
                res.flags,
                res.roll_est_rad,
                res.pitch_est_rad,
                res.target_xy_m,
                res.com_xy_m,
                res.q_cmd_rad,
                rx.total_rejected,
                rx.total_lost,
                e,
            )
        )
        if not tel.end_cycle():
            node.stop()

    return on_cycle
