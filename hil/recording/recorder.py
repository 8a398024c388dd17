"""The recorder process: drains the side-channel queue, encodes and writes MCAP.

`Recorder` is the parent's handle: `start()` spawns the process, `queue` and `failed` go to the
node processes (hil/recording/tap.py), `close(summary)` ends the log and returns what it wrote.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import queue as _queue
import subprocess
import sys
import time
from importlib import metadata as md
from pathlib import Path

from hil.recording.tap import BATCH_CYCLES
from hil.recording.writer import LogWriteError, LogWriter, preflight

#: Disk room asked for per simulated second before a run: a 20 s default run writes 230 B per
#: 1 ms cycle (docs/logging.md); fault scenarios (events, retransmissions) write more.
BYTES_PER_SIM_S = 300_000
#: robot_emu's trace reads contact-derived truth every 10 cycles; the tap follows it.
CONTACT_EVERY = 10
#: Batches in flight in each producer's multiprocessing queue (2 s of one node's 20-cycle
#: batches). The recorder's forwarders empty these queues as the batches come, so they fill only
#: when the recorder's backlog is full; what waits in them stays in the producer's process
#: (unpickled, in its queue's feeder buffer), so they are kept short.
QUEUE_BATCHES = 100
#: Pickled bytes of the batches that may wait in the recorder (`_Backlog`): ~16 s of a 1 kHz
#: fd run (14 kB per 20 robot cycles, 7 kB per 20 controller cycles). Past it the producers'
#: queues fill: in lockstep the nodes wait, in real time they drop batches and count them.
#: The old bound, 2000 batches unpickled, was ~110 MB the recorder kept once it had grown.
BACKLOG_BYTES = 16 * 2**20
PACKAGES = ("hoap3-hil", "numpy", "pybullet", "python-can", "cantools", "filterpy", "mcap",
            "numba", "scipy")  # fmt: skip


def default_log_path(kind: str = "run", folder: str = "logs") -> Path:
    """logs/<kind>-YYYYmmdd-HHMMSS-<pid>.mcap"""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(folder) / f"{kind}-{stamp}-{os.getpid()}.mcap"


def git_revision(cwd: str | None = None) -> str:
    """`git describe --always --dirty` of the source tree, or 'unknown' without git."""
    here = cwd or str(Path(__file__).resolve().parents[2])
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=40"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for p in PACKAGES:
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = "absent"
    return out


def run_metadata(kind: str, config: dict, seed=None) -> dict[str, dict[str, str]]:
    """MCAP metadata records: scenario, versions, git revision."""
    scen = {k: json.dumps(v) if not isinstance(v, str) else v for k, v in config.items()}
    scen["kind"] = kind
    if seed is not None:
        scen["seed"] = str(seed)
    return {
        "scenario": scen,
        "versions": versions(),
        "build": {
            "git_revision": git_revision(),
            "host": platform.node(),
            "platform": platform.platform(),
            "argv": " ".join(sys.argv),
        },
    }


def start_message(metadata: dict) -> str:
    """The first /events message of a log: 'hil run started: profile fd, controller sesc-kf,
    ramp default, seed 0, lockstep' (the scenario's keys that are there)."""
    scen = metadata.get("scenario", {})
    parts = [f"{k} {scen[k]}" for k in ("profile", "controller", "ramp", "seed") if k in scen]
    if "realtime" in scen:
        parts.append("real time" if scen["realtime"] == "true" else "lockstep")
    return f"hil {scen.get('kind', 'run')} started" + (": " + ", ".join(parts) if parts else "")


def attachments(profile: str, urdf_path: str | None, config: dict) -> list:
    import canlink

    out = [("contract.dbc", "text/plain", canlink.dbc_path(profile).read_bytes())]
    if urdf_path:
        out.append(("robot.urdf", "application/xml", Path(urdf_path).read_bytes()))
    out.append(("config.json", "application/json", json.dumps(config, indent=1).encode()))
    return out


def _nbytes(item: tuple) -> int:
    """What an item waiting in the backlog costs: a packed batch its pickle, records not packed
    (a plain list, as a test may send) ~512 B each, the small control items nothing."""
    if item[0] != "B":
        return 0
    batch = item[2]
    return getattr(batch, "nbytes", 0) or 512 * len(batch)


class _Backlog:
    """What the producers sent and the recorder has not handled yet, in arrival order: batches
    still packed (`tap.Batch`), at most `budget` bytes of them (a batch larger than the budget
    waits alone). `put` waits for room; control items ("D", "X") take none, so they are never
    held back. Peaks are kept for the run's summary."""

    def __init__(self, budget: int) -> None:
        import collections
        import threading

        self.budget = int(budget)
        self._items: collections.deque = collections.deque()
        lock = threading.Lock()
        self._not_empty = threading.Condition(lock)
        self._not_full = threading.Condition(lock)
        self.nbytes = 0
        self.peak_bytes = 0
        self.peak_batches = 0

    def put(self, item: tuple) -> None:
        n = _nbytes(item)
        with self._not_full:
            while n and self._items and self.nbytes + n > self.budget:
                self._not_full.wait()
            self._items.append((item, n))
            self.nbytes += n
            self.peak_bytes = max(self.peak_bytes, self.nbytes)
            self.peak_batches = max(self.peak_batches, len(self._items))
            self._not_empty.notify()

    def get(self, timeout: float | None = None) -> tuple:
        """The oldest item; queue.Empty after `timeout` s without one."""
        with self._not_empty:
            if not self._not_empty.wait_for(lambda: self._items, timeout):
                raise _queue.Empty
            item, n = self._items.popleft()
            self.nbytes -= n
            self._not_full.notify_all()
            return item

    def qsize(self) -> int:
        return len(self._items)

    def report(self) -> dict:
        return {
            "budget_mb": round(self.budget / 2**20, 1),
            "peak_mb": round(self.peak_bytes / 2**20, 2),
            "peak_batches": self.peak_batches,
        }


def _merged(main_q, extra: tuple = (), budget: int = BACKLOG_BYTES) -> _Backlog:
    """One local backlog fed by a thread per producer queue (main first). A producer that is
    killed (the soak's controller) may die holding its queue's write lock; with a queue of its
    own that blocks nobody else, where one shared queue stalled every producer for good. The
    batches wait packed, `budget` bytes at most (`_Backlog`): before, up to 2000 unpickled
    batches (~110 MB) waited here whenever the recorder fell behind, and the process kept
    that memory."""
    import threading

    local = _Backlog(budget)

    def forward(src) -> None:
        try:
            while True:
                item = src.get()
                local.put(item)
                if item[0] == "X" and src is main_q:
                    return
        except Exception:  # a producer killed in mid-message: its queue ends there
            return

    for src in (main_q, *extra):
        threading.Thread(target=forward, args=(src,), daemon=True).start()
    return local


def _main(q, failed, status, path: str | None, opts: dict, extra: tuple = ()) -> None:
    import canlink
    from canlink.rt import node_cpu, request_background

    # Beside the nodes the recorder takes what they leave (it never sits in the loop), on the
    # controller's core: the robot's is the loop's bottleneck (a lockstep soak ran 15 % faster
    # so, docs/benchmarks.md)
    request_background(cpu=node_cpu("controller"))
    from hil.errors import UserError
    from hil.recording.encode import LOG_ERROR, LOG_INFO, LOG_WARNING, Encoder
    from hil.recording.scene import SceneBuilder

    contract = canlink.load_contract(profile=opts["profile"])
    writer = live = None
    try:
        if opts.get("live") is not None:  # live view (hil/recording/live.py), before the log
            from hil.recording import schemas as S
            from hil.recording.live import LiveServer

            try:
                live = LiveServer(
                    *opts["live"],
                    {t: (n, S.SCHEMAS[n]) for t, n in S.TOPICS.items()},
                    start_ns=opts["base_ns"],
                )
            except UserError as exc:
                status.put(("error", str(exc)))
                return
            status.put(("live", live.url))
        if path is not None:
            writer = LogWriter(
                path,
                attachments=opts["attachments"],
                metadata=opts["metadata"],
                rollover_s=opts["rollover_s"],
                flush_s=opts.get("flush_s", 1.0),
            )
        if live is not None:
            from hil.recording.live import LiveTee

            writer = LiveTee(writer, live)
        scene = None
        if opts.get("urdf_path") and opts.get("scene_every"):
            scene = SceneBuilder(
                opts["urdf_path"], list(contract.bus_joints), opts.get("fixed_posture_rad", {})
            )
        enc = Encoder(
            writer,
            contract,
            base_ns=opts["base_ns"],
            scene=scene,
            scene_every=opts.get("scene_every") or 20,
        )
        # the first event: what runs (so /events has a message in every log, and the Log
        # panel shows the run it belongs to)
        enc.event(enc.t(0), LOG_INFO, "recorder", start_message(opts["metadata"]))
        for w in enc.shape_warnings:  # what of the URDF's geometry the 3D panel will not show
            enc.event(enc.t(0), LOG_WARNING, "recorder", f"robot shape: {w}")
        dropped = {}
        # always through the backlog: what waits, waits packed and bounded in bytes
        q = backlog = _merged(q, extra, opts.get("backlog_bytes", BACKLOG_BYTES))
        closing = None  # with own queues: the close waits until they are drained
        while True:
            try:
                item = q.get(timeout=1.0 if closing is None else 0.2)
            except _queue.Empty:
                if closing is None:
                    writer.flush()
                    continue
                item = closing
            else:
                if item[0] == "X" and extra and closing is None:
                    closing = item
                    continue
            kind = item[0]
            if kind == "B":
                for rec in item[2]:
                    enc.handle(rec)
                if live is not None and writer.overflowed():
                    enc.event(
                        enc.t(enc.dec.cycle),
                        LOG_WARNING,
                        "recorder",
                        "live view: a viewer fell behind; the SDK dropped its oldest messages",
                    )
            elif kind == "D":
                dropped[item[1]] = item[2]
                if item[2]:
                    enc.event(
                        enc.t(enc.dec.cycle),
                        LOG_ERROR,
                        "recorder",
                        f"{item[1]}: {item[2]} telemetry batches dropped (recorder behind)",
                    )
            elif kind == "X":  # close, with the run summary
                enc.finish()
                summary = item[1]
                if summary and any(dropped.values()):  # the log's summary says so too
                    summary = {**summary, "telemetry_dropped_batches": dropped}
                if summary:
                    writer.add_metadata("summary", {k: json.dumps(v) for k, v in summary.items()})
                paths = writer.close()
                res = {
                    "paths": [str(p) for p in paths],
                    "bytes": writer.bytes_closed,
                    "messages": writer.messages,
                    "dropped_batches": dropped,
                    "backlog": backlog.report(),
                }
                if live is not None:
                    res["live"] = live.report()
                status.put(("ok", res))
                if live is not None:
                    live.close()
                return
    except LogWriteError as exc:
        failed.set()
        status.put(("error", str(exc)))
        # keep draining so producers never block on a full queue
        while True:
            try:
                item = q.get(timeout=30)
            except _queue.Empty:
                return
            if item[0] == "X":
                return
    except Exception as exc:  # any bug must stop the run loudly, not lose data silently
        failed.set()
        status.put(("error", f"recorder failed: {type(exc).__name__}: {exc}"))
        while True:
            try:
                item = q.get(timeout=30)
            except _queue.Empty:
                return
            if item[0] == "X":
                return


class Recorder:
    """Parent-side handle of one recorder process."""

    def __init__(
        self,
        ctx,
        path: str | os.PathLike | None,
        *,
        kind: str,
        profile: str,
        config: dict,
        expected_s: float,
        urdf_path: str | None = None,
        fixed_posture_rad: dict | None = None,
        rollover_min: float | None = 10.0,
        scene_hz: float = 10.0,
        seed=None,
        live: tuple[str, int] | None = None,
        own_queues: int = 0,
        backlog_bytes: int = BACKLOG_BYTES,
    ) -> None:
        """path: the MCAP log (None: no log, e.g. a live view alone); live: (host, port) of
        the live view (hil/recording/live.py), None: none; own_queues: queues for producers
        that may be killed, one each (`own_queue`), beside the shared `queue`; backlog_bytes:
        pickled batches that may wait in the recorder (`BACKLOG_BYTES`)."""
        import canlink

        self.path = None if path is None else preflight(path, int(expected_s * BYTES_PER_SIM_S))
        self.live = live
        self.live_url: str | None = None
        contract = canlink.load_contract(profile=profile)
        cfg = {k: v for k, v in config.items()}
        self.ctx = ctx
        self.queue = ctx.Queue(maxsize=QUEUE_BATCHES)
        self._own = [ctx.Queue(maxsize=QUEUE_BATCHES) for _ in range(own_queues)]
        self._next_own = 0
        self.failed = ctx.Event()
        self.status = ctx.Queue()
        # the scene needs the contact-derived truth, read every CONTACT_EVERY cycles
        every = 0
        if scene_hz:
            n = max(1, int(round(1.0 / (scene_hz * contract.cycle_s * CONTACT_EVERY))))
            every = n * CONTACT_EVERY
        self.opts = {
            "profile": profile,
            "attachments": attachments(profile, urdf_path, cfg),
            "metadata": run_metadata(kind, cfg, seed),
            "rollover_s": None if not rollover_min else rollover_min * 60.0,
            "urdf_path": urdf_path,
            "fixed_posture_rad": dict(fixed_posture_rad or {}),
            "scene_every": every,
            "base_ns": time.time_ns(),
            "live": live,
            "backlog_bytes": int(backlog_bytes),
        }
        self.proc = None
        self.result: dict | None = None
        self.error: str | None = None

    def own_queue(self):
        """A queue of its own for a producer that may be killed (one of `own_queues`, each
        handed out once; the shared `queue` once they are used up)."""
        if self._next_own < len(self._own):
            self._next_own += 1
            return self._own[self._next_own - 1]
        return self.queue

    def start(self, timeout_s: float = 60.0) -> None:
        """Start the recorder process; with a live view, wait until it serves (its URL in
        `live_url`) and raise a one-line UserError if it cannot."""
        path = None if self.path is None else str(self.path)
        self.proc = self.ctx.Process(
            target=_main,
            args=(self.queue, self.failed, self.status, path, self.opts, tuple(self._own)),
            daemon=True,
        )
        self.proc.start()
        if self.live is not None:
            from hil.errors import UserError

            try:
                kind, payload = self.status.get(timeout=timeout_s)
            except _queue.Empty:
                kind, payload = "error", f"--live: no server after {timeout_s:.0f} s"
            if kind != "live":
                self.proc.join(10)
                raise UserError(payload)
            self.live_url = payload

    def close(self, summary: dict | None = None, timeout_s: float = 600.0) -> dict:
        """Finish the log; return {"paths", "bytes", "messages", "dropped_batches" (per
        producer), "backlog" (its budget and peak), ...}; raise LogWriteError."""
        if self.error is None and self.result is None:
            if self.failed.is_set() or not self.proc.is_alive():
                self._collect(5.0)
            else:
                self.queue.put(("X", summary))
                self._collect(timeout_s)
        if self.error is not None:
            self.queue.put(("X", None))
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.terminate()
        if self.error:
            raise LogWriteError(self.error)
        if self.result is None:
            raise LogWriteError(
                f"log {str(self.path)!r}: recorder ended without closing the file "
                f"(exit code {self.proc.exitcode})"
            )
        return self.result

    def _collect(self, timeout_s: float) -> None:
        try:
            kind, payload = self.status.get(timeout=timeout_s)
        except _queue.Empty:
            self.error = f"log {str(self.path)!r}: recorder did not finish in {timeout_s:.0f} s"
            return
        if kind == "ok":
            self.result = payload
        else:
            self.error = payload

    def check(self) -> str | None:
        """The recorder's error, if it failed (non-blocking)."""
        if self.failed.is_set() and self.error is None:
            try:
                kind, payload = self.status.get(timeout=1.0)
                if kind == "error":
                    self.error = payload
            except _queue.Empty:
                pass
        return self.error


def recording_report(res: dict) -> tuple[dict, str | None]:
    """From a recorder's result: what a run's report says of the recording (batches dropped per
    producer, the backlog's budget and peak) and, if any batch was dropped, a one-line warning
    (the log also has an ERROR event per producer and the count in its summary metadata)."""
    dropped = {k: int(v) for k, v in (res.get("dropped_batches") or {}).items()}
    out = {"dropped_batches": dropped, "backlog": res.get("backlog")}
    n = sum(dropped.values())
    if not n:
        return out, None
    per = ", ".join(f"{k} {v}" for k, v in dropped.items() if v)
    return out, (
        f"telemetry: {n} batches of {BATCH_CYCLES} cycles dropped, the recorder behind ({per}); "
        "the log misses those cycles"
    )


def config_dict(cfg) -> dict:
    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else dict(cfg)
