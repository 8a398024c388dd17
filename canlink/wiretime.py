"""Wire timing: frames take their transmission time on a shared bus, won by ID arbitration.

`WireModel(nominal_bitrate, data_bitrate, fd)` is one physical bus: frames queued by any of its
`WireTimeBus` wrappers (python-can `BusABC`s around each node's real bus) contend for it. When
the bus falls idle, the queued frame with the lowest arbitration ID wins (ties: first queued)
and occupies the wire for its worst-case length (canlink.busload: classic 55 + 10 n bits, FD
33 nominal + data-rate bits); it reaches the real bus, and so its receivers, when its last bit
is sent. A started frame is never pre-empted. An overloaded schedule therefore shows up as
queueing latency, worst for the low-priority IDs, and as missed deadlines (a frame delivered
more than `deadline_s` after it was queued).

Time comes from `clock()` (default time.monotonic, seconds). Frames are delivered when a wrapper
is used (send, recv, poll) after their end time; recv waits no longer than the next delivery.
Deterministic for a given clock: tests drive a fake clock.
"""

from __future__ import annotations

import collections
import heapq
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from canlink.busload import classic_frame_bits, fd_frame_bits
from canlink.packets import SensorPacket


class WireTimeError(ValueError):
    """A bad bitrate, deadline or frame length (message names the input)."""


@dataclass
class IdTiming:
    """Per-ID latency statistics (s): queued -> last bit on the wire."""

    frames: int = 0
    latency_sum_s: float = 0.0
    latency_max_s: float = 0.0
    deadline_misses: int = 0

    @property
    def latency_mean_s(self) -> float:
        return self.latency_sum_s / self.frames if self.frames else 0.0


@dataclass
class WireStats:
    frames: int = 0
    busy_s: float = 0.0
    deadline_misses: int = 0
    queue_max: int = 0
    by_id: dict[int, IdTiming] = field(default_factory=dict)


class WireModel:
    """One bus shared by WireTimeBus wrappers. Bitrates in bit/s; deadline_s per frame (None:
    no deadline)."""

    def __init__(
        self,
        nominal_bitrate: float,
        data_bitrate: float | None = None,
        *,
        fd: bool = True,
        deadline_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        for name, v in (("nominal_bitrate", nominal_bitrate), ("data_bitrate", data_bitrate)):
            if v is not None and not (math.isfinite(v) and 1e3 <= v <= 1e8):
                raise WireTimeError(f"{name} {v!r}: accepted 1e3..1e8 bit/s")
        if deadline_s is not None and not (math.isfinite(deadline_s) and deadline_s > 0):
            raise WireTimeError(f"deadline_s {deadline_s!r}: accepted > 0 s or None")
        self.nominal = float(nominal_bitrate)
        self.data = float(data_bitrate or nominal_bitrate)
        self.fd = fd
        self.deadline_s = deadline_s
        self.clock = clock
        self.stats = WireStats()
        self._queue: list[tuple[int, int, float, can.Message, WireTimeBus]] = []
        self._seq = 0
        self._free_at = -math.inf
        self._current: tuple[float, float, can.Message, WireTimeBus] | None = None
        self.last_end_s = -math.inf

    @classmethod
    def for_contract(cls, contract, **kw) -> WireModel:
        """A model at the contract's DBC bitrates (Baudrate / BaudrateCANFD)."""
        return cls(contract.nominal_bitrate, contract.data_bitrate, fd=contract.is_fd, **kw)

    def frame_s(self, msg: can.Message) -> float:
        """Worst-case time of `msg` on the wire (s), as canlink.busload counts bits."""
        n = len(msg.data)
        try:
            if self.fd and msg.is_fd:
                nom, dat = fd_frame_bits(n)
                return nom / self.nominal + dat / (
                    self.data if msg.bitrate_switch else self.nominal
                )
            return classic_frame_bits(n) / self.nominal
        except ValueError as exc:
            raise WireTimeError(f"frame 0x{msg.arbitration_id:X}: {exc}") from None

    def enqueue(self, msg: can.Message, via: WireTimeBus) -> None:
        now = self.clock()
        self.advance(now)
        heapq.heappush(self._queue, (msg.arbitration_id, self._seq, now, msg, via))
        self._seq += 1
        self.stats.queue_max = max(self.stats.queue_max, len(self._queue))
        self.advance(now)

    def _start_next(self) -> bool:
        """Arbitrate among the frames queued by the time the bus is free; False if none."""
        if self._current is not None or not self._queue:
            return False
        t_first = min(q[2] for q in self._queue)
        t0 = max(self._free_at, t_first)
        contenders = [q for q in self._queue if q[2] <= t0]
        win = min(contenders, key=lambda q: (q[0], q[1]))
        self._queue.remove(win)
        heapq.heapify(self._queue)
        end = t0 + self.frame_s(win[3])
        self._current = (win[2], end, win[3], win[4])
        self._free_at = end
        return True

    def advance(self, now: float) -> None:
        """Deliver every frame whose last bit is on the wire by `now`."""
        while True:
            if self._current is None and not self._start_next():
                return
            t_q, end, msg, via = self._current
            if end > now:
                return
            self._current = None
            self.last_end_s = end  # for observers: when the frame just delivered ended
            via._deliver(msg)
            lat = end - t_q
            st = self.stats
            st.frames += 1
            st.busy_s += self.frame_s(msg)
            it = st.by_id.setdefault(msg.arbitration_id, IdTiming())
            it.frames += 1
            it.latency_sum_s += lat
            it.latency_max_s = max(it.latency_max_s, lat)
            if self.deadline_s is not None and lat > self.deadline_s + 1e-12:
                st.deadline_misses += 1
                it.deadline_misses += 1

    def next_delivery_s(self) -> float | None:
        """Clock time of the next delivery, if a frame is on the wire or queued."""
        if self._current is None and not self._start_next():
            return None
        return self._current[1]

    @property
    def pending(self) -> int:
        return len(self._queue) + (self._current is not None)


class WireTimeBus(can.BusABC):
    """A node's real bus behind the shared WireModel: sent frames take their wire time."""

    def __init__(self, inner: can.BusABC, wire: WireModel, **kwargs) -> None:
        self.inner = inner
        self.wire = wire
        self.channel_info = f"WireTimeBus({getattr(inner, 'channel_info', type(inner).__name__)})"
        super().__init__(channel=getattr(inner, "channel", None), **kwargs)

    @property
    def protocol(self) -> can.CanProtocol:
        return getattr(self.inner, "protocol", can.CanProtocol.CAN_FD)

    def _deliver(self, msg: can.Message) -> None:
        self.inner.send(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.wire.enqueue(msg, self)

    def poll(self) -> None:
        """Deliver what is due now (call when idle and not receiving)."""
        self.wire.advance(self.wire.clock())

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        now = self.wire.clock()
        self.wire.advance(now)
        nxt = self.wire.next_delivery_s()
        if nxt is not None:
            wait = max(nxt - now, 0.0)
            timeout = wait if timeout is None else min(timeout, wait)
        return self.inner.recv(timeout=timeout), False

    def flush(self) -> None:
        """Deliver everything still queued, at its wire time (used at shutdown)."""
        self.wire.advance(math.inf)

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self.flush()
            self.inner.shutdown()
        super().shutdown()


class _Sink:
    """A WireModel endpoint that only records deliveries (the frames travel on regardless)."""

    def __init__(self, on_delivery: Callable[[can.Message, float], None], wire: WireModel):
        self._on, self._wire = on_delivery, wire

    def _deliver(self, msg: can.Message) -> None:
        self._on(msg, self._wire.last_end_s)


class LockstepWireBus(can.BusABC):
    """Wire timing for lockstep runs, on the robot's side of the bus, in simulated time.

    The robot sees every frame of a two-node bus (its own as it sends them, the others as they
    arrive), so it can replay each cycle on a `WireModel`: its frames are queued when cycle k
    starts (t = k * cycle_s, from the SYNC it sends), the other nodes' frames once the cycle's
    sensor packet has fully arrived plus ``peer_latency_s`` (their compute time). A frame
    another node sent that ends on the wire more than ``deadline_s`` after its cycle began
    missed its deadline: it is counted and dropped, as on a real bus where it arrives in the
    next cycle. Frames still queued carry over into the next cycle, so an overloaded bus
    shows up as growing latency and missed commands. Wall-clock delivery is not delayed.
    """

    def __init__(
        self,
        inner: can.BusABC,
        contract,
        *,
        nominal_bitrate: float | None = None,
        data_bitrate: float | None = None,
        peer_latency_s: float = 2e-4,
        deadline_s: float | None = None,
        **kwargs,
    ) -> None:
        if not (math.isfinite(peer_latency_s) and 0.0 <= peer_latency_s < 1.0):
            raise WireTimeError(f"peer_latency_s {peer_latency_s!r}: accepted 0 <= s < 1")
        self.inner = inner
        self.cycle_s = float(contract.cycle_s)
        self.deadline_s = self.cycle_s if deadline_s is None else float(deadline_s)
        if not (math.isfinite(self.deadline_s) and self.deadline_s > 0):
            raise WireTimeError(f"deadline_s {deadline_s!r}: accepted > 0 s")
        self.peer_latency_s = float(peer_latency_s)
        self._now = 0.0
        self.wire = WireModel(
            nominal_bitrate or contract.nominal_bitrate,
            data_bitrate or (contract.data_bitrate if contract.is_fd else None),
            fd=contract.is_fd,
            clock=lambda: self._now,
        )
        self._own = {sp.frame_id for sp in contract.specs.values() if sp.sender == "ROBOT"}
        self._rx = contract.controller_rx()  # the robot's frames as delivered: sensor packets
        self._sync_rx = contract.controller_rx()  # the robot's SYNCs as sent: cycle starts
        self._sync_id = contract.specs["SYNC"].frame_id
        self._robot_sink = _Sink(self._robot_delivered, self.wire)
        self._peer_sink = _Sink(self._peer_delivered, self.wire)
        self._t0 = 0.0
        self._sensors_at = 0.0
        self._peer_end = 0.0
        self._pending: collections.deque[can.Message] = collections.deque()
        self.frames_late = 0
        self.late_by_id: dict[str, int] = {}
        self.late_first: list[dict] = []
        self.peer_frames = 0
        self.peer_latency_max_s = 0.0
        self.channel_info = f"LockstepWireBus({getattr(inner, 'channel_info', '?')})"
        super().__init__(channel=getattr(inner, "channel", None), **kwargs)

    @property
    def protocol(self) -> can.CanProtocol:
        return getattr(self.inner, "protocol", can.CanProtocol.CAN_FD)

    def _robot_delivered(self, msg: can.Message, end_s: float) -> None:
        ev = self._rx.feed(msg)
        if isinstance(ev, SensorPacket):
            self._sensors_at = end_s

    def _peer_delivered(self, msg: can.Message, end_s: float) -> None:
        self._peer_end = end_s

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self._sync_id:
            # A new cycle: what the other nodes sent in the last one is on the wire in it, even
            # if the robot has not read it yet (a heartbeat after the command it waited for).
            while (m := self.inner.recv(timeout=0.0)) is not None:
                if m.arbitration_id in self._own or not self._model_peer(m):
                    self._pending.append(m)
            ev = self._sync_rx.feed(msg)
            if ev is not None:
                self._t0 = ev.cycle * self.cycle_s
        if msg.arbitration_id in self._own:
            self._now = max(self._now, self._t0)
        self.wire.enqueue(msg, self._robot_sink)
        self.inner.send(msg, timeout)

    def _model_peer(self, msg: can.Message) -> bool:
        """Put another node's frame on the wire model; True if it ends after its deadline."""
        # It can go on the wire once this cycle's sensors have arrived, plus the peer's compute.
        while self.wire.pending and self._sensors_at < self._t0:
            nxt = self.wire.next_delivery_s()
            if nxt is None:
                break
            self._now = max(self._now, nxt)
            self.wire.advance(self._now)
        self._now = max(self._sensors_at, self._t0) + self.peer_latency_s
        self._peer_end = math.nan
        self.wire.enqueue(msg, self._peer_sink)
        while math.isnan(self._peer_end):
            self._now = max(self._now, self.wire.next_delivery_s())
            self.wire.advance(self._now)
        lat = self._peer_end - self._t0
        self.peer_frames += 1
        self.peer_latency_max_s = max(self.peer_latency_max_s, lat)
        if lat <= self.deadline_s + 1e-12:
            return False
        self.frames_late += 1
        key = f"0x{msg.arbitration_id:03X}"
        self.late_by_id[key] = self.late_by_id.get(key, 0) + 1
        if len(self.late_first) < 10:
            self.late_first.append(
                {"cycle": round(self._t0 / self.cycle_s), "id": key, "latency_s": lat}
            )
        return True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._pending:
            return self._pending.popleft(), False
        msg = self.inner.recv(timeout=timeout)
        if msg is None or msg.arbitration_id in self._own:  # own frames echoed by the transport
            return msg, False
        return (None if self._model_peer(msg) else msg), False

    def report(self) -> dict:
        """Wire statistics for run summaries (times in s)."""
        st = self.wire.stats
        return {
            "nominal_bitrate": self.wire.nominal,
            "data_bitrate": self.wire.data,
            "deadline_s": self.deadline_s,
            "peer_latency_s": self.peer_latency_s,
            "frames": st.frames,
            "load_pct": round(100.0 * st.busy_s / max(self._t0 + self.cycle_s, 1e-9), 2),
            "peer_frames": self.peer_frames,
            "peer_frames_late": self.frames_late,
            "late_by_id": dict(self.late_by_id),
            "late_first": list(self.late_first),
            "peer_latency_max_s": self.peer_latency_max_s,
            "queue_max": st.queue_max,
        }

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self.inner.shutdown()
        super().shutdown()
