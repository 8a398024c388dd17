"""One streaming pass over a log: the `hil run --json` metrics and decimated plot series.

Definitions are those of hil/metrics.py (same warm-up, same error measures), computed with
running sums so memory stays constant: compute times go into an exact histogram at the log's
0.1 us resolution, plot series keep at most `Series.cap` points (the stride doubles when full).
"""

from __future__ import annotations

import functools
import json
import math
import tempfile
from dataclasses import dataclass, field

import numpy as np

from hil.analysis.compat import polygon_xy
from hil.analysis.reader import Block, LogReader
from hil.analysis.scan import FieldSpec, dlc_busy, first_number, publish_times
from hil.metrics import SLOPE_WARMUP_S


def _r1(v: float | None) -> float | None:
    """A figure in us, printed rounded to 0.1 us (None stays None)."""
    return None if v is None else round(float(v), 1)


TOPICS = ("/truth", "/controller", "/emulator", "/can/frames", "/can/signals", "/events")
#: Decode one /can/signals message in this many for the joint plots (the rest are skipped;
#: 5 Hz at the recorder's 50 Hz).
SIGNALS_EVERY = 10
#: Bus-load window (s of log time).
LOAD_WINDOW_S = 0.1


class Series:
    """Decimated time series: keeps < cap rows, doubling its stride when full (a numpy
    buffer; rows n, n + stride, ... of everything added are kept)."""

    def __init__(self, cols: int, cap: int = 5000) -> None:
        self.cap, self.stride, self.n = cap, 1, 0
        self.cols = cols
        self._buf = np.empty((min(cap, 1024), cols))
        self._k = 0

    def wants(self) -> bool:
        """Would the next add() keep its row? (lets callers skip computing dropped rows)"""
        return self.n % self.stride == 0

    def skip(self) -> None:
        """Count a row that was not computed because wants() was False."""
        self.n += 1

    def add(self, *row) -> None:
        if self.n % self.stride == 0:
            if self._k + 1 < min(self.cap, len(self._buf)):
                self._buf[self._k] = row
                self._k += 1
            else:
                self._put(np.asarray(row, dtype=float)[None, :])
        self.n += 1

    def columns(self, *cols) -> None:
        """Add rows given as columns (only the kept rows are stacked)."""
        n = len(cols[0])
        if not n:
            return
        first = (-self.n) % self.stride
        if first < n:
            self._put(np.column_stack([np.asarray(c, dtype=float)[first :: self.stride]
                                       for c in cols]))  # fmt: skip
        self.n += n

    def _put(self, rows: np.ndarray) -> None:
        # rows were picked at the current stride; when the buffer fills, every other kept
        # row goes and the stride doubles (the next rows are picked at the new stride)
        while len(rows):
            room = self.cap - self._k
            if len(self._buf) < self.cap and self._k + len(rows) > len(self._buf):
                grow = np.empty((min(self.cap, 2 * (self._k + len(rows))), self.cols))
                grow[: self._k] = self._buf[: self._k]
                self._buf = grow
            take = rows[:room]
            self._buf[self._k : self._k + len(take)] = take
            self._k += len(take)
            rows = rows[room:]
            if self._k >= self.cap:
                kept = self._buf[: self._k : 2].copy()
                self._k = len(kept)
                self._buf[: self._k] = kept
                self.stride *= 2
                rows = rows[self.cap % 2 :: 2]  # the rest of the block at the new stride

    def array(self) -> np.ndarray:
        return self._buf[: self._k].copy()


class ComputeHistogram:
    """Exact order statistics of compute times logged at 0.1 us resolution."""

    RES_US = 0.1
    BINS = 1_000_000  # up to 100 ms; longer values are kept in a list

    def __init__(self) -> None:
        self.counts = np.zeros(self.BINS, dtype=np.int64)
        self._buf: list[float] = []
        self.over: list[float] = []
        self.under: list[float] = []  # below 0 (not from our recorder; kept exact)
        self.n = 0

    def add(self, us: float) -> None:
        self._buf.append(us)
        if len(self._buf) >= 65536:
            self._flush()

    def add_many(self, a: np.ndarray) -> None:
        self._flush()
        self._add(np.asarray(a, dtype=float))

    def _flush(self) -> None:
        if not self._buf:
            return
        a = np.asarray(self._buf)
        self._buf = []
        self._add(a)

    def _add(self, a: np.ndarray) -> None:
        a = a[np.isfinite(a)]
        idx = np.rint(a / self.RES_US).astype(np.int64)
        big = idx >= self.BINS
        neg = idx < 0
        self.over.extend(a[big].tolist())
        self.under.extend(a[neg].tolist())
        np.add.at(self.counts, idx[~(big | neg)], 1)
        self.n += a.size

    def _kth(self, k: int, cum: np.ndarray) -> float:
        nu = len(self.under)
        if k < nu:
            return sorted(self.under)[k]
        k -= nu
        i = int(np.searchsorted(cum, k + 1))
        if i < self.BINS:
            return i * self.RES_US
        return sorted(self.over)[k - int(cum[-1])]

    def max(self) -> float | None:
        """The largest value added (None if none)."""
        return self.percentile(100.0)

    def values(self) -> tuple[np.ndarray, np.ndarray]:
        """(values_us, counts) of every value added, ascending (for weighted histograms)."""
        self._flush()
        nz = np.nonzero(self.counts)[0]
        v = np.concatenate([np.sort(np.asarray(self.under, dtype=float)), nz * self.RES_US,
                            np.sort(np.asarray(self.over, dtype=float))])  # fmt: skip
        c = np.concatenate([np.ones(len(self.under)), self.counts[nz], np.ones(len(self.over))])
        return v, c

    def percentile(self, q: float) -> float | None:
        """numpy.percentile (linear) of the values added."""
        self._flush()
        if self.n == 0:
            return None
        cum = np.cumsum(self.counts)
        rank = q / 100.0 * (self.n - 1)
        lo, hi = math.floor(rank), math.ceil(rank)
        a, b = self._kth(lo, cum), self._kth(hi, cum)
        return float(a + (rank - lo) * (b - a))

    def hist(self, bins: int = 60) -> tuple[np.ndarray, np.ndarray]:
        """(counts, edges_us) over the populated range, for the plot."""
        self._flush()
        nz = np.nonzero(self.counts)[0]
        if nz.size == 0:
            return np.zeros(0), np.zeros(1)
        vals = np.repeat(nz * self.RES_US, 1)
        edges = np.linspace(vals.min(), max(vals.max(), vals.min() + 1), bins + 1)
        h, _ = np.histogram(nz * self.RES_US, bins=edges, weights=self.counts[nz])
        return h, edges


class Envelope:
    """A time series kept as at most `cap` buckets of `width` consecutive values each: start
    time, min, max, mean (the width doubles when full, merging pairs). Unlike a decimated
    Series no spike is lost: a 1 h run at 1 kHz keeps every period's extreme."""

    def __init__(self, cap: int = 2000) -> None:
        self.cap, self.width = cap, 1
        self._b = np.empty((cap, 5))  # t0, lo, hi, sum, n
        self._k = 0
        self._cur = None  # the open bucket [t0, lo, hi, sum, n]

    def columns(self, t: np.ndarray, v: np.ndarray) -> None:
        ok = np.isfinite(v)
        t, v = np.asarray(t, dtype=float)[ok], np.asarray(v, dtype=float)[ok]
        i, n = 0, len(v)
        while i < n:
            if self._cur is not None:  # fill the open bucket first
                c = self._cur
                take = min(self.width - int(c[4]), n - i)
                seg = v[i : i + take]
                c[1], c[2] = min(c[1], seg.min()), max(c[2], seg.max())
                c[3] += seg.sum()
                c[4] += take
                i += take
                if c[4] == self.width:
                    self._cur = None  # before the push: a merge may open an odd bucket
                    self._push(np.array([c]))
                continue
            w = self.width
            m = min((n - i) // w, self.cap - self._k)
            if m:
                seg = v[i : i + m * w].reshape(m, w)
                t0 = t[i : i + m * w : w]
                rows = [t0, seg.min(axis=1), seg.max(axis=1), seg.sum(axis=1), np.full(m, w)]
                self._push(np.column_stack(rows))
                i += m * w
            elif i < n:
                self._cur = [t[i], math.inf, -math.inf, 0.0, 0]

    def _push(self, rows: np.ndarray) -> None:
        self._b[self._k : self._k + len(rows)] = rows
        self._k += len(rows)
        if self._k >= self.cap:  # merge pairs; an odd last bucket stays open
            b = self._b[: self._k]
            pairs = b[: self._k // 2 * 2].reshape(-1, 2, 5)
            merged = np.column_stack([pairs[:, 0, 0], pairs[:, :, 1].min(axis=1),
                                      pairs[:, :, 2].max(axis=1), pairs[:, :, 3].sum(axis=1),
                                      pairs[:, :, 4].sum(axis=1)])  # fmt: skip
            odd = b[-1].tolist() if self._k % 2 else None
            self._k = len(merged)
            self._b[: self._k] = merged
            self.width *= 2
            if odd is not None:
                self._cur = odd

    def array(self) -> np.ndarray:
        """Rows (t0, min, max, mean) of every bucket, the open one last."""
        rows = self._b[: self._k]
        if self._cur is not None and self._cur[4]:
            rows = np.vstack([rows, [self._cur]])
        out = rows[:, :4].copy()
        out[:, 3] = rows[:, 3] / np.maximum(rows[:, 4], 1)
        return out


def _nan(x) -> float:
    return float("nan") if x is None else float(x)


@dataclass
class Analysis:
    """Everything `hil analyze` reports, filled by `analyse(reader)`."""

    summary: dict = field(default_factory=dict)
    slope: Series = field(default_factory=lambda: Series(5))  # t, roll, pitch, roll_est, pitch_est
    slope_truth: Series = field(default_factory=lambda: Series(3))  # t, roll, pitch (all cycles)
    com: Series = field(default_factory=lambda: Series(6))  # t, err, margin, px, py, slip
    xy: Series = field(default_factory=lambda: Series(4))  # com x, y, centre x, y
    polygons: list = field(default_factory=list)  # (t, polygon) first, and every ~N s
    joints: dict = field(default_factory=dict)  # name -> Series(t, target, position)
    joints_time: Series = field(default_factory=lambda: Series(1, cap=2000))  # decimation
    compute: ComputeHistogram = field(default_factory=ComputeHistogram)
    #: compute times from CTRL_HEARTBEAT (a log without /controller, e.g. `hil record`)
    heartbeat: ComputeHistogram = field(default_factory=ComputeHistogram)
    misses: Series = field(default_factory=lambda: Series(4))  # t, misses, timeouts, late
    #: the robot node's timing per cycle (us): SYNC period, its work, the command latency
    sync_period: ComputeHistogram = field(default_factory=ComputeHistogram)
    busy: ComputeHistogram = field(default_factory=ComputeHistogram)
    latency: ComputeHistogram = field(default_factory=ComputeHistogram)
    period_time: Envelope = field(default_factory=Envelope)  # SYNC period over simulated time
    cycle_us: float = 1000.0  # the contract's cycle period
    load: Series = field(default_factory=lambda: Series(2, cap=1000))  # t, measured load %
    loss: Series = field(default_factory=lambda: Series(5))  # t, robot lost, rej, ctrl lost, rej
    events: list = field(default_factory=list)
    n_events: int = 0
    topics: dict = field(default_factory=dict)


def _contract(reader: LogReader):
    import canlink

    dbc = reader.attachments.get("contract.dbc")
    profile = str(reader.metadata.get("scenario", {}).get("profile", "fd")).strip('"')
    if profile not in canlink.PROFILES:
        profile = "fd"
    if dbc is None:
        return canlink.load_contract(profile=profile)
    with tempfile.NamedTemporaryFile(suffix=".dbc", delete=False) as f:
        f.write(dbc)
    return canlink.load_contract(profile=profile, path=f.name)


#: Rows of /truth and /controller processed together (numpy on the columns of many chunks).
BATCH = 4096
#: Cycles a /truth row waits for the /controller row of the same cycle (and the reverse) to
#: pair them for the slope error; the recorder writes both nodes within its queue's reach
#: (hil/recording/recorder.py). Bounds memory when one of them is not logged (hil emulate).
PENDING_MAX = 200_000

# Fields read from each channel, in the recorder's key order (hil/recording/encode.py; any
# other order is read too, a little slower). name[i] is element i of an array.
_TRUTH = FieldSpec(
    [("cycle", -1), ("t_s", -1), ("ramp_roll_rad", -1), ("ramp_pitch_rad", -1),
     ("com_world_m", 0), ("com_world_m", 1), ("foot_slip_m", -1), ("support_centre_xy_m", 0),
     ("support_centre_xy_m", 1), ("stability_margin_m", -1), ("fell", -1),
     ("emulator_busy_us", -1), ("command_latency_us", -1)]
)  # fmt: skip
_CTRL = FieldSpec(
    [("cycle", -1), ("compute_us", -1), ("roll_est_rad", -1), ("pitch_est_rad", -1),
     ("frames_rejected", -1), ("frames_lost", -1)]
)  # fmt: skip
_EMU = FieldSpec(
    [("t_s", -1), ("t_wall_ns", -1), ("deadline_misses", -1), ("commands_timed_out", -1),
     ("commands_late", -1), ("frames_rejected", -1), ("frames_lost", -1),
     ("emulator_busy_us", -1), ("command_latency_us", -1)]
)  # fmt: skip
_FRAMES = FieldSpec([("cycle", -1)])
_HEARTBEAT = np.frombuffer(b'"compute_time_us":', dtype=np.uint8).copy()  # in CTRL_HEARTBEAT


def _read(spec: FieldSpec, block: Block, start: np.ndarray, end: np.ndarray):
    """spec's fields of the messages block.raw[start:end]; messages the kernel flags (a number
    outside its exact fast path, a value that is not a number) are re-read with json."""
    f = spec.read(block.buf, start, end)
    bad = np.nonzero(f.flags)[0]
    if bad.size:
        objs = []
        for r in bad.tolist():
            try:
                objs.append(json.loads(block.data(int(start[r]), int(end[r]))))
            except ValueError:
                objs.append(None)
        f.fix(bad, objs)
    return f


class _Pass:
    """State of one analysis pass (see analyse)."""

    def __init__(self, an: Analysis, reader: LogReader, joints_plotted: int) -> None:
        self.an, self.reader, self.nj = an, reader, joints_plotted
        self.contract = None
        self.dt = 0.001
        self.t0 = None
        self.n_truth = 0
        self.last_cycle = -1
        self.com_sq = 0.0
        self.n_com = 0
        self.com_max = -math.inf
        self.margin_min = math.inf
        self.slip_max = -math.inf
        self.n_up = 0
        self.centre = (np.nan, np.nan)
        self.fell = False
        self.fell_at = None
        self.pt = np.zeros((0, 4))  # pending truth: cycle, t, roll, pitch (before the fall)
        self.pc = np.zeros((0, 3))  # pending controller: cycle, roll_est, pitch_est
        self.truth_max = -1
        self.ctrl_max = -1
        self.s_sq, self.s_n, self.s_max, self.s_nan = 0.0, 0, 0.0, False
        self.emu_last: dict = {}
        self.ctrl_last = (0, 0)
        self.wall = [None, None]
        self.window = 100
        self.win_n, self.win_t0, self.win_busy, self.win_want = 0, 0.0, 0.0, False
        self.last_frame_cycle = -1
        self.signals_seen = 0
        self.lut = np.zeros(65)
        self.joint_names: list[str] = []
        self.pending: dict[str, list] = {"/truth": [], "/controller": []}
        self.n_pending = {"/truth": 0, "/controller": 0}
        self.heartbeat = None
        self.sync_last = (-2, 0)  # cycle, SYNC time (ns) of the last /truth message

    def start(self, t_ns: int) -> None:
        from canlink.busload import classic_frame_bits, fd_frame_bits

        self.t0 = t_ns
        c = self.contract = _contract(self.reader)
        self.dt = c.cycle_s
        self.window = max(1, int(round(LOAD_WINDOW_S / self.dt)))
        if c.is_fd:
            for n in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64):
                a, b = fd_frame_bits(n)
                self.lut[n] = a / c.nominal_bitrate + b / c.data_bitrate
        else:
            for n in range(9):
                self.lut[n] = classic_frame_bits(n) / c.nominal_bitrate
        self.joint_names = list(c.bus_joints)
        self.an.cycle_us = c.cycle_s * 1e6

    # -- batching of the 1 kHz channels -------------------------------------------------
    def queue(self, topic: str, cols, block: Block | None = None, idx=None) -> None:
        self.pending[topic].append((cols, block, idx))
        self.n_pending[topic] += len(cols)
        if self.n_pending[topic] >= BATCH:
            self.flush(topic)

    def flush(self, topic: str) -> None:
        parts = self.pending[topic]
        if not parts:
            return
        self.pending[topic], self.n_pending[topic] = [], 0
        a = np.concatenate([p[0] for p in parts]) if len(parts) > 1 else parts[0][0]
        if topic == "/truth":
            self.truth(a, parts)
        else:
            self.controller(a)

    # -- /truth -------------------------------------------------------------------------
    def truth_chunk(self, block: Block, start, end) -> None:
        f = _read(_TRUTH, block, start, end)
        # contact cycles: fell is on each of them (format 2 leaves out a centre that is not
        # finite; format 1 wrote null); the margin is on every cycle since issue #23
        have = f.has("fell") | f.has("support_centre_xy_m[0]")
        have = have.astype(float)
        cols = np.column_stack([f.icol("cycle"), f.f[:, 1:10], f.col("fell"), have])
        self.queue("/truth", cols, block, (start, end))
        # the robot node's timing (whole run, fallen or not, as hil/metrics.py); absent in
        # logs before it was recorded
        an = self.an
        an.busy.add_many(f.col("emulator_busy_us"))
        an.latency.add_many(f.col("command_latency_us"))
        # /truth's publish times are SYNC times (hil/recording/schemas.py FORMAT_METADATA;
        # the file's metadata is read before its chunks)
        if self.reader.metadata.get("format", {}).get("truth_publish_time") == "sync":
            self._periods(f.icol("cycle"), publish_times(block.buf, start), f.col("t_s"))

    def _periods(self, cyc: np.ndarray, t_ns: np.ndarray, t_s: np.ndarray) -> None:
        """SYNC periods (us) of consecutive cycles from the SYNC times (ns) of /truth; a gap
        (a dropped batch, the next run's files) starts afresh."""
        cyc = np.concatenate([[self.sync_last[0]], cyc])
        t_ns = np.concatenate([[self.sync_last[1]], t_ns])
        ok = np.diff(cyc) == 1
        per = np.diff(t_ns)[ok] / 1000.0
        self.sync_last = (int(cyc[-1]), int(t_ns[-1]))
        self.an.sync_period.add_many(per)
        self.an.period_time.columns(t_s[ok], per)

    def truth(self, a: np.ndarray, parts) -> None:
        n = len(a)
        cyc = a[:, 0].astype(np.int64)
        t, r, p, cx, cy, slip, sx_v, sy_v, mg = (a[:, i] for i in range(1, 10))
        fell = a[:, 10] == 1.0
        have = a[:, 11] == 1.0
        # the support centre is sampled on contact cycles and held in between
        idx = np.maximum.accumulate(np.where(have, np.arange(n), -1))
        sx = np.where(idx >= 0, sx_v[np.maximum(idx, 0)], self.centre[0])
        sy = np.where(idx >= 0, sy_v[np.maximum(idx, 0)], self.centre[1])
        self.centre = (sx[-1], sy[-1])
        err = np.hypot(cx - sx, cy - sy)
        an = self.an
        an.com.columns(t, err, np.where(have, mg, np.nan), cx, cy, slip)
        an.xy.columns(cx, cy, sx, sy)
        an.slope_truth.columns(t, r, p)
        self._polygons(parts, t, have)
        # hil/metrics.py: the metrics count the cycles before the first fall
        up = np.ones(n, dtype=bool)
        if self.fell:
            up[:] = False
        elif fell.any():
            i = int(np.argmax(fell))
            self.fell, self.fell_at = True, float(t[i])
            up[i:] = False
            if self.n_truth == 0 and i == 0:
                up[0] = True
        self.n_truth += n
        self.last_cycle = max(self.last_cycle, int(cyc.max()))
        self.truth_max = max(self.truth_max, int(cyc.max()))
        if up.any():
            self.n_up += int(up.sum())
            e = err[up]
            e = e[np.isfinite(e)]
            if e.size:
                self.com_sq += float(np.sum(e * e))
                self.n_com += e.size
                self.com_max = max(self.com_max, float(e.max()))
            m = mg[up & have]
            m = m[np.isfinite(m)]
            if m.size:
                self.margin_min = min(self.margin_min, float(m.min()))
            self.slip_max = max(self.slip_max, float(np.max(slip[up])))
            self.pt = np.vstack([self.pt, np.column_stack([cyc[up], t[up], r[up], p[up]])])
        self._join()

    def _polygons(self, parts, t, have) -> None:
        """The support polygon about every 5 s (json of one message in a few thousand)."""
        pol = self.an.polygons
        last = pol[-1][0] if pol else -math.inf
        hits = np.nonzero(have & (t >= last + 5.0))[0][:1]
        if not hits.size:
            return
        i = int(hits[0])
        for cols, block, (start, end) in parts:  # find the message of row i
            if i < len(cols):
                m = json.loads(block.data(int(start[i]), int(end[i])))
                break
            i -= len(cols)
        poly = m.get("support_polygon_xy_m")
        if poly is not None:
            pol.append((float(t[hits[0]]), polygon_xy(poly)))
            if len(pol) > 50:
                self.an.polygons = pol[::2]

    # -- /controller --------------------------------------------------------------------
    def controller_chunk(self, block: Block, start, end) -> None:
        f = _read(_CTRL, block, start, end)
        cols = np.column_stack([f.icol("cycle"), f.f[:, 1:4], f.icol("frames_rejected"),
                                f.icol("frames_lost")])  # fmt: skip
        self.queue("/controller", cols)

    def controller(self, a: np.ndarray) -> None:
        cyc = a[:, 0].astype(np.int64)
        cus, re_, pe = a[:, 1], a[:, 2], a[:, 3]
        self.an.compute.add_many(cus[cus > 0])
        self.ctrl_last = (int(a[-1, 5]), int(a[-1, 4]))
        self.ctrl_max = max(self.ctrl_max, int(cyc.max()))
        self.pc = np.vstack([self.pc, np.column_stack([cyc, re_, pe])])
        el = self.emu_last
        step = max(1, len(cyc) // 50)
        k = len(cyc[::step])
        self.an.loss.columns(cyc[::step] * self.dt, np.full(k, el.get("frames_lost", 0)),
                             np.full(k, el.get("frames_rejected", 0)), a[::step, 5],
                             a[::step, 4])  # fmt: skip
        self._join()

    def _join(self) -> None:
        if not len(self.pt) or not len(self.pc):
            return
        tc, cc = self.pt[:, 0].astype(np.int64), self.pc[:, 0].astype(np.int64)
        # not assume_unique: cycles repeat when the files of two runs are given together
        _, it, ic = np.intersect1d(tc, cc, return_indices=True)
        if it.size:
            ts, r, p = self.pt[it, 1], self.pt[it, 2], self.pt[it, 3]
            re_, pe = self.pc[ic, 1], self.pc[ic, 2]
            self.an.slope.columns(ts, r, p, re_, pe)
            keep = ts >= SLOPE_WARMUP_S
            if keep.any():
                dr, dp = (re_ - r)[keep], (pe - p)[keep]
                v = (dr * dr + dp * dp) / 2.0
                if not np.all(np.isfinite(v)):
                    self.s_nan = True
                self.s_sq += float(np.sum(v))
                self.s_n += int(keep.sum())
                self.s_max = max(self.s_max, float(np.max(np.maximum(np.abs(dr), np.abs(dp)))))
        # in order per node: what is older than the other side's newest can never match
        mt = np.ones(len(tc), dtype=bool)
        mt[it] = False
        mc = np.ones(len(cc), dtype=bool)
        mc[ic] = False
        self.pt = self.pt[mt & (tc > self.ctrl_max)][-PENDING_MAX:]
        self.pc = self.pc[mc & (cc > self.truth_max)][-PENDING_MAX:]

    # -- others -------------------------------------------------------------------------
    def emulator_chunk(self, block: Block, start, end) -> None:
        f = _read(_EMU, block, start, end)
        w = f.icol("t_wall_ns")[f.has("t_wall_ns")]
        if w.size:
            lo, hi = int(w.min()), int(w.max())
            self.wall[0] = lo if self.wall[0] is None else min(self.wall[0], lo)
            self.wall[1] = hi if self.wall[1] is None else max(self.wall[1], hi)
        last = {}
        for name in ("deadline_misses", "commands_timed_out", "commands_late",
                     "frames_rejected", "frames_lost"):  # fmt: skip
            if f.has(name)[-1]:
                last[name] = int(f.icol(name)[-1])
        self.emu_last = last
        # the closing message: the last cycle's work and latency (no /truth carries them)
        self.an.busy.add_many(f.col("emulator_busy_us"))
        self.an.latency.add_many(f.col("command_latency_us"))
        self.an.misses.columns(f.col("t_s"), f.col("deadline_misses"),
                               f.col("commands_timed_out"), f.col("commands_late"))  # fmt: skip

    def frames_chunk(self, block: Block, tlog, start, end) -> None:
        """Measured bus load over windows of LOAD_WINDOW_S worth of cycle groups (only for the
        windows the decimated plot keeps: the load is a plot, not a metric)."""
        cyc = _read(_FRAMES, block, start, end).icol("cycle")
        self.last_frame_cycle = max(self.last_frame_cycle, int(cyc.max()))
        i, n, load = 0, len(start), self.an.load
        while i < n:
            if self.win_n == 0:
                self.win_t0 = (int(tlog[i]) - self.t0) * 1e-9
                self.win_want, self.win_busy = load.wants(), 0.0
            take = min(self.window - self.win_n, n - i)
            if self.win_want:
                self.win_busy += dlc_busy(block.buf, start[i : i + take], end[i : i + take],
                                          self.lut)  # fmt: skip
            self.win_n += take
            i += take
            if self.win_n == self.window:
                self.close_window()

    def close_window(self) -> None:
        if not self.win_n:
            return
        if self.win_want:
            span = self.win_n * self.dt
            self.an.load.add(self.win_t0 + span / 2, 100.0 * self.win_busy / span)
        else:
            self.an.load.skip()
        self.win_n = 0

    def signals_chunk(self, block: Block, tlog, start, end) -> None:
        if self.heartbeat is None:  # no controller internals logged (e.g. `hil record`)
            self.heartbeat = "/controller" not in block.known
        if self.heartbeat:
            us, ok = np.empty(len(start)), np.empty(len(start), np.uint8)
            first_number(block.buf, start, end, _HEARTBEAT, us, ok)
            self.an.heartbeat.add_many(us[ok == 1])
        first = (-self.signals_seen) % SIGNALS_EVERY
        self.signals_seen += len(start)
        s = self.an.joints_time
        for i in range(first, len(start), SIGNALS_EVERY):
            if not s.wants():  # decimated plot: decode only the samples it keeps
                s.skip()
                continue
            s.add(0.0)
            m = json.loads(block.data(int(start[i]), int(end[i])))
            _joints(self.an, (int(tlog[i]) - self.t0) * 1e-9, m, self.joint_names, self.nj)

    def events_chunk(self, block: Block, tlog, start, end) -> None:
        an = self.an
        an.n_events += len(start)
        for i in range(min(len(start), 500 - len(an.events))):
            m = json.loads(block.data(int(start[i]), int(end[i])))
            t = (int(tlog[i]) - self.t0) * 1e-9
            an.events.append((t, m.get("level", 0), m.get("name", ""), m.get("message", "")))


def analyse(reader: LogReader, joints_plotted: int = 6) -> Analysis:
    """One pass over the log; see Analysis."""
    an = Analysis()
    st = _Pass(an, reader, joints_plotted)
    for block in reader.chunks(TOPICS):
        got = block.topics
        if not got:
            continue
        for topic, (tlog, _, _) in got.items():
            an.topics[topic] = an.topics.get(topic, 0) + len(tlog)
        if st.t0 is None:
            st.start(min(int(v[0].min()) for v in got.values()))
        if "/emulator" in got:
            st.emulator_chunk(block, *got["/emulator"][1:])
        if "/truth" in got:
            st.truth_chunk(block, *got["/truth"][1:])
        if "/controller" in got:
            st.controller_chunk(block, *got["/controller"][1:])
        if "/can/frames" in got:
            st.frames_chunk(block, *got["/can/frames"])
        if "/can/signals" in got:
            st.signals_chunk(block, *got["/can/signals"])
        if "/events" in got:
            st.events_chunk(block, *got["/events"])
    st.flush("/truth")
    st.flush("/controller")
    st.close_window()
    return _finish(an, st, reader)


def _finish(an: Analysis, st: _Pass, reader: LogReader) -> Analysis:
    dt = st.dt
    sim_time = (st.last_cycle + 1) * dt if st.n_truth else max(st.last_frame_cycle + 1, 0) * dt
    if an.compute.n + len(an.compute._buf) == 0:  # no controller internals: its heartbeats
        an.compute = an.heartbeat
    wall_s = None
    w = st.wall
    if w[0] is not None and w[1] is not None and w[1] > w[0]:
        wall_s = (w[1] - w[0]) * 1e-9 + dt
    el, cl = st.emu_last, st.ctrl_last
    out = {
        "fell": st.fell,
        "fell_at_s": st.fell_at,
        "sim_time_s": round(sim_time, 6),
        "wall_time_s": None if wall_s is None else round(wall_s, 3),
        "realtime_factor": None if not wall_s else round(sim_time / wall_s, 3),
        "com_error_rms_mm": None,
        "com_error_max_mm": None,
        "stability_margin_min_mm": None,
        "slope_error_rms_deg": None,
        "slope_error_max_deg": None,
        "cycle_time_p50_us": _r1(an.compute.percentile(50)),
        "cycle_time_p99_us": _r1(an.compute.percentile(99)),
        "deadline_misses": el.get("deadline_misses", 0),
        **_timing(an),
        "commands_late": el.get("commands_late", 0),
        "commands_timed_out": el.get("commands_timed_out", 0),
        **_stats("sync_period", an.sync_period),
        "frames_lost": el.get("frames_lost", 0) + cl[0],
        "frames_rejected": el.get("frames_rejected", 0) + cl[1],
        "bus_load_pct": None,
        "foot_slip_max_mm": None,
        "log": reader.paths[0],
    }
    if st.n_com:
        out["com_error_rms_mm"] = round(math.sqrt(st.com_sq / st.n_com) * 1e3, 3)
        out["com_error_max_mm"] = round(st.com_max * 1e3, 3)
        if st.margin_min < math.inf:
            out["stability_margin_min_mm"] = round(st.margin_min * 1e3, 3)
    if st.n_up:
        out["foot_slip_max_mm"] = round(st.slip_max * 1e3, 3)
    if st.s_n:
        nan = float("nan")
        out["slope_error_rms_deg"] = round(
            nan if st.s_nan else math.degrees(math.sqrt(st.s_sq / st.s_n)), 4
        )
        out["slope_error_max_deg"] = round(nan if st.s_nan else math.degrees(st.s_max), 4)
    if st.contract is not None:
        import canlink

        out["bus_load_pct"] = round(float(canlink.bus_load(st.contract).total_pct), 2)
    an.summary = out
    return an


def _stats(name: str, h: ComputeHistogram) -> dict:
    """{name}_p50_us, _p99_us, _max_us as hil/metrics.py gives them (0.1 us; None if no value
    is logged: a log from before the timing was recorded)."""
    qs = (("p50", 50.0), ("p99", 99.0), ("max", 100.0))
    return {
        f"{name}_{q}_us": None if (v := h.percentile(p)) is None else round(v, 1) for q, p in qs
    }


def _timing(an: Analysis) -> dict:
    return {**_stats("emulator_busy", an.busy), **_stats("command_latency", an.latency)}


@functools.lru_cache(maxsize=256)
def _short(joint: str) -> str:
    from canlink.joints import SHORT_TO_JOINT

    return {v: k for k, v in SHORT_TO_JOINT.items()}.get(joint, joint)


def _joints(an, t, m, names, count) -> None:
    cmd = next((v for k, v in m.items() if k.startswith("JOINT_CMD") and isinstance(v, dict)), None)
    fb = next((v for k, v in m.items() if k.startswith("JOINT_FB") and isinstance(v, dict)), None)
    if not names:
        return
    for j in names[:count]:
        key = "q_" + _short(j)
        tgt = None if cmd is None else cmd.get(key)
        pos = None if fb is None else fb.get(key)
        if tgt is None and pos is None:
            continue
        s = an.joints.setdefault(j, Series(3, cap=10**9))
        s.add(t, _nan(tgt), _nan(pos))
