"""Receive statistics: what each receiver accepted and why it ignored the rest."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields


@dataclass
class MessageStats:
    """Counts for one DBC message at one receiver.

    received: frames accepted (length, CRC and counter all good).
    lost: frames missing by the E2E counter (sum of counter gaps - 1).
    repeated: frames with the same counter as the last accepted one (ignored).
    reordered: frames with a counter behind the last accepted one (ignored).
    corrupted: frames whose CRC failed (ignored).
    bad_length: frames whose length differs from the DBC length (ignored).
    own_echo_ignored: frames of this message sent by the receiving node itself (ignored).
    """

    received: int = 0
    lost: int = 0
    repeated: int = 0
    reordered: int = 0
    corrupted: int = 0
    bad_length: int = 0
    own_echo_ignored: int = 0


_COUNTS = tuple(f.name for f in fields(MessageStats))


@dataclass
class RxStats:
    """Per-message counts plus receiver-wide ones; totals are properties.

    unknown_id: frames with an ID not in the DBC, an extended ID, or remote/error frames.
    incomplete: cycles (or multi-frame commands/status) dropped because a newer cycle started
      before all their frames arrived.
    stale: valid frames of a cycle older than the one being assembled (ignored).
    """

    messages: dict[str, MessageStats] = field(default_factory=dict)
    unknown_id: int = 0
    incomplete: int = 0
    stale: int = 0

    def _total(self, name: str) -> int:
        return sum(getattr(m, name) for m in self.messages.values())

    @property
    def received(self) -> int:
        return self._total("received")

    @property
    def lost(self) -> int:
        return self._total("lost")

    @property
    def repeated(self) -> int:
        return self._total("repeated")

    @property
    def reordered(self) -> int:
        return self._total("reordered")

    @property
    def corrupted(self) -> int:
        return self._total("corrupted")

    @property
    def bad_length(self) -> int:
        return self._total("bad_length")

    @property
    def own_echo_ignored(self) -> int:
        return self._total("own_echo_ignored")

    @property
    def rejected(self) -> int:
        """Frames ignored as bad: repeated + reordered + corrupted + bad_length + unknown_id."""
        return self.repeated + self.reordered + self.corrupted + self.bad_length + self.unknown_id

    # aliases with an explicit "total" in the name
    @property
    def total_received(self) -> int:
        return self.received

    @property
    def total_lost(self) -> int:
        return self.lost

    @property
    def total_rejected(self) -> int:
        return self.rejected

    def totals(self) -> dict[str, int]:
        """All totals as a flat dict."""
        out = {name: self._total(name) for name in _COUNTS}
        out.update(unknown_id=self.unknown_id, incomplete=self.incomplete, stale=self.stale)
        return out

    def as_dict(self) -> dict:
        """Totals and per-message counts, JSON-ready."""
        return {
            "total": self.totals(),
            "messages": {k: asdict(v) for k, v in self.messages.items()},
        }


class LogHistogram:
    """Streaming quantiles of positive values (durations in s, say) in bounded memory.

    Counts go into log-spaced bins of relative width ``rel`` between ``lo`` and ``hi`` (values
    outside are counted in the end bins); the count, the minimum and the maximum are exact, a
    quantile is within ``rel`` of the order statistic numpy's percentile interpolates (values
    clamped to [min, max]). NaN values are counted apart (``nan``) and never binned."""

    __slots__ = ("lo", "_inv", "_rel", "_bins", "count", "nan", "min", "max")

    def __init__(self, lo: float = 1e-7, hi: float = 100.0, rel: float = 1e-3) -> None:
        if not (0 < lo < hi and 0 < rel < 0.5):
            raise ValueError(f"LogHistogram(lo={lo}, hi={hi}, rel={rel}): need 0 < lo < hi")
        self.lo = lo
        self._rel = math.log1p(rel)
        self._inv = 1.0 / self._rel
        self._bins = [0] * (int(math.log(hi / lo) * self._inv) + 1)
        self.count = 0
        self.nan = 0
        self.min = math.inf
        self.max = -math.inf

    def add(self, x: float, _log=math.log) -> None:
        if x != x:  # NaN
            self.nan += 1
            return
        self.count += 1
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x
        b = self._bins
        i = int(_log(x / self.lo) * self._inv) if x > self.lo else 0
        b[i if i < len(b) else -1] += 1

    def quantile(self, q: float) -> float | None:
        """The q-quantile (0..1), None if empty: numpy's "linear" percentile, interpolated
        between the bins of the two order statistics either side of its rank (a tail's
        neighbours can be far apart: taking the upper one alone overstates p99)."""
        if not self.count:
            return None
        rank = q * (self.count - 1)
        j = int(rank)
        frac = rank - j
        lo = self._order_stat(j)
        if frac == 0.0 or j + 1 >= self.count:
            return lo
        return lo + frac * (self._order_stat(j + 1) - lo)

    def _order_stat(self, j: int) -> float:
        """The j-th smallest value (0-based), to the bins' resolution, clamped to [min, max]."""
        if j == 0:
            return self.min
        if j == self.count - 1:
            return self.max
        seen = 0
        for i, c in enumerate(self._bins):
            seen += c
            if seen > j:
                v = self.lo * math.exp((i + 0.5) * self._rel)
                return min(max(v, self.min), self.max)
        return self.max

    def count_above(self, x: float) -> int:
        """How many values exceed ``x`` (to the bins' resolution: values within ``rel`` of x
        may count either way)."""
        if not self.count or x >= self.max:
            return 0
        if x < self.min:
            return self.count
        i = int(math.log(x / self.lo) * self._inv) + 1 if x > self.lo else 0
        return sum(self._bins[i:])

    def merge(self, other: LogHistogram) -> None:
        """Add another histogram of the same bins into this one."""
        if len(other._bins) != len(self._bins) or other.lo != self.lo:
            raise ValueError("LogHistogram.merge: different bins")
        self._bins = [a + b for a, b in zip(self._bins, other._bins, strict=True)]
        self.count += other.count
        self.nan += other.nan
        self.min = min(self.min, other.min)
        self.max = max(self.max, other.max)
