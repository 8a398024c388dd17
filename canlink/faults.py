"""Fault-injecting python-can bus: a `can.BusABC` wrapped around a real bus.

`FaultyBus(inner, config, rng)` faults the frames its node *sends* (a bad transceiver or wire
between the node and the bus): random loss, loss bursts, delay with jitter, duplication,
reordering, bit corruption (the E2E CRC must catch it), silence (bus-off) windows, and babbling
(random IDs and payloads flooding the bus). Received frames pass untouched.

Per-frame faults are drawn from `rng` (numpy Generator) once per sent frame, one outcome per
frame, so a run is reproducible from its seed and the order of sends. Windows (silence, babble)
are given in seconds of `clock()` (default `time.monotonic`; the soak passes simulated time).
Delays are in wall seconds: a transport delay, which in lockstep only costs wall time.

Every injection is counted in `counts` and reported to `on_event(kind, info)` if given, so a
soak can reconcile what was injected with what the receivers saw (`canlink.RxStats`).

`ReceiveFaults(bus, ids, make_faulty)` applies the same faults on the receiving side to the
frames of other senders (``ids``), for a sender this process cannot wrap (a user's controller
program): the frames go through a FaultyBus into a queue the receiver reads, so what arrives is
what a faulty transmitter would have put on the wire.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

KINDS = (
    "dropped",
    "burst_dropped",
    "corrupted",
    "duplicated",
    "reordered",
    "delayed",
    "silenced",
    "babble",
)
"""Keys of `FaultyBus.counts`: frames affected per fault kind (babble: frames added)."""

WINDOW_KINDS = ("silence", "babble", "drop")
_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_REORDER_HOLD_MAX_S = 0.002  # a held frame goes out after this long even if nothing follows


class FaultConfigError(ValueError):
    """A bus fault configuration value out of range (message names the field)."""


@dataclass(frozen=True)
class FaultWindow:
    """A window [start_s, end_s) of clock time. kind 'silence': every frame of the node is
    dropped (bus-off); 'babble': `rate` random frames are added after each frame sent; 'drop':
    the node's frames with an ID in `ids` are lost (a burst of lost commands, say), counted
    as burst_dropped."""

    kind: str
    start_s: float
    end_s: float
    rate: int = 0
    ids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in WINDOW_KINDS:
            raise FaultConfigError(
                f"window kind {self.kind!r}: accepted are {', '.join(WINDOW_KINDS)}"
            )
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s)):
            raise FaultConfigError("window start_s/end_s: accepted finite seconds")
        if self.end_s <= self.start_s:
            raise FaultConfigError(f"window {self.kind}: end_s must be after start_s")
        if self.rate < 0 or (self.kind == "babble" and self.rate < 1):
            raise FaultConfigError(f"window {self.kind}: rate {self.rate} must be >= 1")
        if self.kind == "drop" and not self.ids:
            raise FaultConfigError("window drop: ids must name at least one frame ID")


@dataclass(frozen=True)
class BusFaultConfig:
    """Per-frame probabilities (0..1, at most 1 in total) and their parameters.

    loss_prob: frame dropped. burst_prob: a loss burst starts (this frame and the next
    burst_len - 1 frames dropped, burst_len uniform in burst_len_frames).
    corrupt_prob: 1..corrupt_bits_max random bits flipped. duplicate_prob: sent twice.
    reorder_prob: held back and sent after the next frame. delay_prob: held for
    delay_s + |N(0, jitter_s)| wall seconds. windows: silence and babble windows.
    """

    loss_prob: float = 0.0
    burst_prob: float = 0.0
    burst_len_frames: tuple[int, int] = (2, 8)
    corrupt_prob: float = 0.0
    corrupt_bits_max: int = 3
    duplicate_prob: float = 0.0
    reorder_prob: float = 0.0
    delay_prob: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    windows: tuple[FaultWindow, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        probs = ("loss_prob", "burst_prob", "corrupt_prob", "duplicate_prob", "reorder_prob")
        total = 0.0
        for name in (*probs, "delay_prob"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise FaultConfigError(f"{name}={v!r}: accepted a probability 0..1")
            total += v
        if total > 1.0 + 1e-12:
            raise FaultConfigError(f"per-frame probabilities sum to {total:.3g}: accepted <= 1")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 10.0):
                raise FaultConfigError(f"{name}={v!r}: accepted 0..10 s")
        lo, hi = self.burst_len_frames
        if not 1 <= lo <= hi <= 10_000:
            raise FaultConfigError(
                f"burst_len_frames={self.burst_len_frames!r}: accepted (lo, hi), 1 <= lo <= hi"
            )
        if not 1 <= self.corrupt_bits_max <= 64:
            raise FaultConfigError(f"corrupt_bits_max={self.corrupt_bits_max}: accepted 1..64")
        for w in self.windows:
            if not isinstance(w, FaultWindow):
                raise FaultConfigError("windows: accepted FaultWindow items")

    @property
    def enabled(self) -> bool:
        return bool(self.windows) or any(
            getattr(self, n) > 0
            for n in (
                "loss_prob",
                "burst_prob",
                "corrupt_prob",
                "duplicate_prob",
                "reorder_prob",
                "delay_prob",
            )
        )


def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id,
        data=bytearray(msg.data if data is None else data),
        is_extended_id=msg.is_extended_id,
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        check=False,
    )


class FaultyBus(can.BusABC):
    """A fault-injecting wrapper around `inner` (any python-can bus). See the module doc.

    clock: seconds for the windows (default wall time). on_event(kind, info): called once per
    injection with kind in KINDS (info: arbitration_id, and e.g. bits or delay_s) and once per
    window opening/closing with kind 'window' (info: window kind, start_s, end_s).
    """

    def __init__(
        self,
        inner: can.BusABC,
        config: BusFaultConfig,
        rng: np.random.Generator,
        *,
        clock: Callable[[], float] | None = None,
        on_event: Callable[[str, dict], None] | None = None,
    ) -> None:
        if not isinstance(config, BusFaultConfig):
            raise FaultConfigError("config: accepted a canlink.faults.BusFaultConfig")
        if not isinstance(rng, np.random.Generator):
            raise FaultConfigError("rng: accepted a numpy.random.Generator")
        self.inner = inner
        self.config = config
        self.rng = rng
        self.clock = clock or time.monotonic
        self.on_event = on_event
        self.counts: dict[str, int] = dict.fromkeys(KINDS, 0)
        self.frames_in = 0
        self.frames_out = 0
        c = config
        # cumulative thresholds of the one-outcome-per-frame draw
        self._edges = np.cumsum(
            [
                c.loss_prob,
                c.burst_prob,
                c.corrupt_prob,
                c.duplicate_prob,
                c.reorder_prob,
                c.delay_prob,
            ]
        ).tolist()
        self._uniform: list[float] = []
        self._burst_left = 0
        self._held: tuple[float, can.Message] | None = None
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._seq = 0
        self._windows = sorted(c.windows, key=lambda w: w.start_s)
        self._open: set[int] = set()
        self._next = 0  # the first window not yet reached by the clock
        self._last_t = -math.inf
        self._dropping: set[int] = set()
        self.channel_info = f"FaultyBus({getattr(inner, 'channel_info', type(inner).__name__)})"
        super().__init__(channel=getattr(inner, "channel", None))

    # ---- python-can interface ------------------------------------------------------------
    @property
    def protocol(self) -> can.CanProtocol:
        return getattr(self.inner, "protocol", can.CanProtocol.CAN_FD)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._flush(time.monotonic())
        self.frames_in += 1
        now_s = self.clock()
        silence, babble = self._active(now_s)
        if silence:
            self._count("silenced", msg)
        elif self._dropping and msg.arbitration_id in self._dropping:
            self._count("burst_dropped", msg)
        elif self._burst_left > 0:
            self._burst_left -= 1
            self._count("burst_dropped", msg)
        else:
            self._fault(msg)
        for _ in range(babble):
            self._babble()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        now = time.monotonic()
        self._flush(now)
        nxt = self._next_release()
        if nxt is not None:
            wait = max(nxt - now, 0.0)
            timeout = wait if timeout is None else min(timeout, wait)
        return self.inner.recv(timeout=timeout), False

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self._flush(math.inf)
            self.inner.shutdown()
        super().shutdown()

    # ---- internals -----------------------------------------------------------------------
    def _u(self) -> float:
        if not self._uniform:
            self._uniform = self.rng.random(1024).tolist()
        return self._uniform.pop()

    def _count(self, kind: str, msg: can.Message | None, **info) -> None:
        self.counts[kind] += 1
        if self.on_event is not None:
            if msg is not None:
                info["arbitration_id"] = msg.arbitration_id
            self.on_event(kind, info)

    def _emit(self, msg: can.Message) -> None:
        self.inner.send(msg)
        self.frames_out += 1

    def _fault(self, msg: can.Message) -> None:
        u = self._u()
        e = self._edges
        if u < e[0]:
            self._count("dropped", msg)
        elif u < e[1]:
            lo, hi = self.config.burst_len_frames
            n = lo + int(self._u() * (hi - lo + 1))
            self._burst_left = min(n, hi) - 1
            self._count("burst_dropped", msg, burst_len=min(n, hi))
        elif u < e[2]:
            self._corrupt(msg)
        elif u < e[3]:
            self._emit(msg)
            self._emit(_copy(msg))
            self._count("duplicated", msg)
        elif u < e[4]:
            if self._held is None:
                self._held = (time.monotonic(), _copy(msg))
                self._count("reordered", msg)
                return
            self._emit(msg)
        elif u < e[5]:
            c = self.config
            d = c.delay_s + abs(self.rng.normal(0.0, c.jitter_s)) if c.jitter_s else c.delay_s
            heapq.heappush(self._delayed, (time.monotonic() + d, self._seq, _copy(msg)))
            self._seq += 1
            self._count("delayed", msg, delay_s=d)
            return
        else:
            self._emit(msg)
        self._release_held()

    def _corrupt(self, msg: can.Message) -> None:
        data = bytearray(msg.data)
        if not data:
            self._emit(msg)
            return
        nbits = 1 + int(self._u() * self.config.corrupt_bits_max)
        positions = self.rng.choice(len(data) * 8, size=min(nbits, len(data) * 8), replace=False)
        for p in positions.tolist():
            data[p // 8] ^= 1 << (p % 8)
        self._emit(_copy(msg, data))
        self._count("corrupted", msg, bits=len(positions))

    def _babble(self) -> None:
        rng = self.rng
        n = int(rng.choice(_FD_LENGTHS if self.protocol == can.CanProtocol.CAN_FD else range(9)))
        fd = n > 8 or self.protocol == can.CanProtocol.CAN_FD
        msg = can.Message(
            arbitration_id=int(rng.integers(0, 0x800)),
            data=bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes()),
            is_extended_id=False,
            is_fd=fd,
            bitrate_switch=fd,
            check=False,
        )
        self._emit(msg)
        self._count("babble", msg)

    def _release_held(self) -> None:
        if self._held is not None:
            held, self._held = self._held[1], None
            self._emit(held)

    def _next_release(self) -> float | None:
        t = self._delayed[0][0] if self._delayed else None
        if self._held is not None:
            h = self._held[0] + _REORDER_HOLD_MAX_S
            t = h if t is None else min(t, h)
        return t

    def _flush(self, now: float) -> None:
        if self._held is not None and now - self._held[0] >= _REORDER_HOLD_MAX_S:
            self._release_held()
        while self._delayed and self._delayed[0][0] <= now:
            self._emit(heapq.heappop(self._delayed)[2])

    def _active(self, t_s: float) -> tuple[bool, int]:
        """(silence, babble rate) at clock time ``t_s``; notes the drop IDs and reports each
        window's opening and closing. O(open windows) per frame: the clock only moves on, so
        windows are taken in start order (a clock that went back scans them all again)."""
        ws = self._windows
        if t_s < self._last_t:  # not monotonic: start over (events are not repeated)
            self._next = 0
        self._last_t = t_s
        while self._next < len(ws) and ws[self._next].start_s <= t_s:
            i = self._next
            self._next += 1
            if t_s < ws[i].end_s and i not in self._open:
                self._open.add(i)
                self._window_event(ws[i], "open", t_s)
        silence, babble = False, 0
        if self._open:
            self._dropping = set()
            for i in sorted(self._open):
                w = ws[i]
                if t_s >= w.end_s:
                    self._open.discard(i)
                    self._window_event(w, "closed", t_s)
                elif w.kind == "silence":
                    silence = True
                elif w.kind == "drop":
                    self._dropping.update(w.ids)
                else:
                    babble += w.rate
            if not self._open:
                self._dropping = set()
        return silence, babble

    def _window_event(self, w: FaultWindow, state: str, t_s: float) -> None:
        if self.on_event is not None:
            self.on_event(
                "window",
                {"window": w.kind, "state": state, "start_s": w.start_s, "end_s": w.end_s,
                 "t_s": t_s},
            )  # fmt: skip


class _Sink(can.BusABC):
    """A bus that keeps what is sent to it, for ReceiveFaults."""

    def __init__(self, protocol: can.CanProtocol) -> None:
        self.frames: list[can.Message] = []
        self._protocol = protocol
        self.channel_info = "ReceiveFaults sink"
        super().__init__(channel=None)

    @property
    def protocol(self) -> can.CanProtocol:
        return self._protocol

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.frames.append(msg)

    def _recv_internal(self, timeout: float | None):
        return None, False


class ReceiveFaults(can.BusABC):
    """Faults of another node's transmitter, applied on this node's receive side (see the
    module doc). ``make_faulty(sink)`` builds the FaultyBus around the sink; frames whose ID is
    not in ``ids`` pass untouched; sent frames go straight to ``bus``."""

    def __init__(
        self,
        bus: can.BusABC,
        ids,
        make_faulty: Callable[[can.BusABC], FaultyBus],
    ) -> None:
        self.bus = bus
        self.ids = frozenset(int(i) for i in ids)
        self._sink = _Sink(getattr(bus, "protocol", can.CanProtocol.CAN_FD))
        self.faulty = make_faulty(self._sink)
        self._ready: list[can.Message] = []
        self.channel_info = f"ReceiveFaults({getattr(bus, 'channel_info', type(bus).__name__)})"
        super().__init__(channel=getattr(bus, "channel", None))

    @property
    def protocol(self) -> can.CanProtocol:
        return getattr(self.bus, "protocol", can.CanProtocol.CAN_FD)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)

    def _take(self) -> can.Message | None:
        self.faulty._flush(time.monotonic())  # delayed or held frames that are due
        if self._sink.frames:
            self._ready.extend(self._sink.frames)
            self._sink.frames.clear()
        return self._ready.pop(0) if self._ready else None

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            got = self._take()
            if got is not None:
                return got, False
            wait = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            nxt = self.faulty._next_release()
            if nxt is not None:
                w = max(nxt - time.monotonic(), 0.0)
                wait = w if wait is None else min(wait, w)
            msg = self.bus.recv(timeout=wait)
            if msg is not None:
                if msg.arbitration_id in self.ids and not msg.is_error_frame:
                    self.faulty.send(msg)
                    continue
                return msg, False
            if deadline is not None and time.monotonic() >= deadline:
                return self._take(), False

    def shutdown(self) -> None:
        self.faulty._flush(math.inf)
        self.bus.shutdown()
        super().shutdown()
