"""One robot and one controller on one bus, each in its own process, with an optional recorder.

`hil run`, `hil soak`, `hil rt-check` and the others are uses of this: they start the nodes,
watch the run (a progress bar and, for the soak, its fault gates and watchdog) and read the
results back. The session never prints; what a user should see goes through ``notify``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import canlink
from canlink.records import columns, load_records
from hil import oracle
from hil.errors import UserError
from hil.session.nodes import (
    CONTROLLER_FILE,
    TRUTH_FILE,
    controller_main,
    controller_trace_files,
    emulator_main,
)

#: Simulated time after which a node's memory counts as warmed up (numba, buffers, queues).
RSS_WARMUP_S = 10.0


_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    """CPU time (user + system, s) a process has used so far (from /proc), None if unknown."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) * _TICK_S
    except (OSError, ValueError, IndexError):
        return None


def rss_bytes(pid: int) -> int | None:
    """Resident set size of a process (bytes, from /proc), None if unknown."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


@dataclass
class NodeResults:
    """What the two nodes left in the session's folder."""

    emulator: dict
    truth: dict
    controller: dict | None
    controller_trace: dict | None


class Session:
    """Processes of one run (spawn start method) and the folder they write into.

    ``out_dir``: keep the nodes' files there (else a temporary folder, removed by
    :meth:`cleanup`). ``oracle``: a shared truth cell for the sesc-oracle controller.
    ``notify``: called with one-line messages for the user (the live view's URL)."""

    def __init__(
        self,
        profile: str,
        duration_s: float,
        *,
        out_dir: str | None = None,
        with_oracle: bool = False,
        notify: Callable[[str], None] | None = None,
    ) -> None:
        self.ctx = mp.get_context("spawn")
        self.contract = canlink.load_contract(profile=profile)
        self.n_cycles = int(round(duration_s / self.contract.cycle_s))
        self.keep_dir = out_dir is not None
        self.out_dir = out_dir or tempfile.mkdtemp(prefix="hil-session-")
        os.makedirs(self.out_dir, exist_ok=True)
        self.progress = self.ctx.Value("q", 0, lock=False)
        self.cell = oracle.make_cell(self.ctx) if with_oracle else None
        self.notify = notify
        self.recorder = None
        self.emu: mp.Process | None = None
        self.ctrl: mp.Process | None = None
        self.t0: float | None = None
        self.controllers_started = 0
        self.standby: mp.Process | None = None
        self.externals: list = []  # controller programs started (hil soak --controller-cmd)
        self._events: dict[int, tuple] = {}
        #: per node: (simulated s, RSS bytes, CPU s) after the warm-up, and the last sample
        self.rss: dict[str, dict[str, tuple[float, int, float] | None]] = {
            n: {"start": None, "end": None} for n in ("robot", "controller", "recorder")
        }

    # -- recording ------------------------------------------------------------------------
    def start_recorder(self, log_path: str | None, **kwargs) -> None:
        """Start the recorder process (hil.recording.Recorder keyword arguments)."""
        from hil.recording import Recorder

        self.recorder = Recorder(self.ctx, log_path, **kwargs)
        self.recorder.start()
        if self.recorder.live_url and self.notify is not None:
            self.notify(
                f"live view: {self.recorder.live_url} (Foxglove/Lichtblick: open connection > "
                "Foxglove WebSocket; layout docs/foxglove-layout.json)"
            )

    def rec(self, own_queue: bool = False) -> tuple | None:
        """The (queue, failed flag) a node's telemetry writes to; ``own_queue`` for a node that
        may be killed (it must not hold the shared queue's lock when it dies)."""
        if self.recorder is None:
            return None
        q = self.recorder.own_queue() if own_queue else self.recorder.queue
        return (q, self.recorder.failed)

    def close_recorder(self, summary: dict | None = None) -> dict | None:
        """Close the log (its summary metadata ``summary``); the recorder's result or None."""
        if self.recorder is None:
            return None
        rec, self.recorder = self.recorder, None
        return rec.close(summary)

    # -- nodes ----------------------------------------------------------------------------
    def start_controller(
        self,
        ctrl_cfg: dict,
        *,
        inject: dict | None = None,
        own_queue: bool = False,
        standby: bool = False,
    ) -> mp.Process:
        """Start our controller node and wait (up to 120 s) until it listens. Each one started
        spools its trace to a file of its own (CONTROLLER_FILE).

        ``standby``: start it beside the running one, on the controller's CPU and niced, and
        keep it waiting (a real-time restart: :meth:`activate` makes it the controller at the
        planned instant, however long a controller takes to start). Returns the process."""
        n = self.controllers_started
        self.controllers_started += 1
        trace_path = os.path.join(self.out_dir, CONTROLLER_FILE.format(n=n))
        ctrl_cfg = {**ctrl_cfg, "trace_path": trace_path}
        ready = self.ctx.Event()
        go = self.ctx.Event() if standby else None
        p = self.ctx.Process(
            target=controller_main,
            args=(ctrl_cfg, self.out_dir, self.cell, ready, self.rec(own_queue), inject, go),
            daemon=True,
        )
        p.start()
        if standby:  # behind the running nodes while it starts (then it pins itself)
            try:
                os.setpriority(os.PRIO_PROCESS, p.pid, 10)
            except OSError:
                pass
        t_start = time.perf_counter()
        while not ready.wait(0.5):
            if not p.is_alive() or time.perf_counter() - t_start > 120:
                p.kill()
                raise UserError(
                    f"controller process did not start within 120 s (exit code {p.exitcode})"
                )
        self._events[p.pid] = (ready, go)  # kept: the child holds them
        if standby:
            self.standby = p
        else:
            self.ctrl = p
        return p

    def start_external(self, argv: list[str]):
        """Start a controller program (hil.session.external.ExternalController) as the
        controller; its output goes to controller-N.log in the session's folder. It is not
        waited for: the robot's start (and rejoin) handshake waits for its first answer."""
        from hil.session.external import ExternalController

        n = self.controllers_started
        self.controllers_started += 1
        self.ctrl = ExternalController(argv, os.path.join(self.out_dir, f"controller-{n}.log"))
        self.externals.append(self.ctrl)
        return self.ctrl

    def activate(self) -> mp.Process:
        """Make the standby controller the controller: it joins the robot now."""
        p, self.standby = self.standby, None
        if p is None:
            raise RuntimeError("Session.activate: no standby controller")
        self._events[p.pid][1].set()
        self.ctrl = p
        return p

    def start_emulator(
        self,
        emu_cfg: dict,
        *,
        inject: dict | None = None,
        wire: dict | None = None,
        timing=None,
    ) -> mp.Process:
        """Start the robot node (it begins cycle 0 at once: start the controller first)."""
        # kept: a child unpickles its arguments after start() returns
        ready = self._emu_ready = self.ctx.Event()
        self.emu = self.ctx.Process(
            target=emulator_main,
            args=(
                emu_cfg,
                self.out_dir,
                self.progress,
                self.cell,
                ready,
                self.rec(),
                inject,
                wire,
                timing,
            ),
            daemon=True,
        )
        self.t0 = time.perf_counter()
        self.emu.start()
        return self.emu

    def watch(
        self,
        *,
        desc: str,
        show_progress: bool = True,
        on_poll: Callable[[int, float], str | None] | None = None,
        postfix: Callable[[int, float], str] | None = None,
        extra: tuple = (),
    ) -> str | None:
        """Wait for the robot to finish, with a progress bar (ETA) over its cycles.

        ``on_poll(cycle, elapsed_s)`` runs every 0.2 s and may return a reason to stop (a hang):
        the robot is then killed and the reason returned. ``postfix(cycle, elapsed_s)`` is the
        bar's text. On Ctrl-C every process (and ``extra`` ones) is killed, what was logged is
        closed, and the KeyboardInterrupt goes on."""
        bar = None
        if show_progress:
            from tqdm import tqdm

            bar = tqdm(
                total=self.n_cycles,
                unit="cyc",
                unit_scale=True,
                desc=desc,
                leave=False,
                mininterval=0.5,
            )
        self._bar = bar
        stop = None
        try:
            while self.emu.is_alive():
                self.emu.join(0.2)
                k, elapsed = self.progress.value, time.perf_counter() - self.t0
                self._sample_rss(k * self.contract.cycle_s)
                if on_poll is not None:
                    stop = on_poll(k, elapsed)
                    if stop:
                        self.emu.kill()
                        break
                if bar is not None:
                    bar.n = k
                    bar.set_postfix_str(
                        postfix(k, elapsed) if postfix else f"sim {k * self.contract.cycle_s:.1f} s"
                    )
                    bar.refresh()
        except KeyboardInterrupt:
            self.abort(extra)
            raise
        finally:
            if bar is not None:
                bar.close()
            self._bar = None
        return stop

    def _sample_rss(self, sim_s: float) -> None:
        rec = None if self.recorder is None else self.recorder.proc
        for name, p in (("robot", self.emu), ("controller", self.ctrl), ("recorder", rec)):
            if p is None or not p.is_alive():
                continue
            b, c = rss_bytes(p.pid), cpu_s(p.pid)
            if b is None or c is None:
                continue
            r = self.rss[name]
            if p.pid != r.get("pid"):  # a restarted controller: add the CPU of the ones before
                r["pid"], r["cpu_base"] = p.pid, r["end"][2] if r["end"] is not None else 0.0
            c += r["cpu_base"]
            if r["start"] is None and sim_s >= RSS_WARMUP_S:
                r["start"] = (sim_s, b, c)
            r["end"] = (sim_s, b, c)

    def memory_report(self) -> dict:
        """Each node's RSS after the warm-up and at the end (MB), its growth (MB per hour of
        simulated time) and its CPU time per simulated cycle in between (us, user + system:
        what the node costs, whatever else the machine runs); None where the run was too short
        to tell."""
        out = {}
        for name, r in self.rss.items():
            a, b = r["start"], r["end"]
            if a is None or b is None:
                out[name] = None
                continue
            span_h = (b[0] - a[0]) / 3600.0
            out[name] = {
                "start_mb": round(a[1] / 2**20, 1),
                "end_mb": round(b[1] / 2**20, 1),
                "from_s": round(a[0], 1),
                "to_s": round(b[0], 1),
                "growth_mb_per_h": round((b[1] - a[1]) / 2**20 / span_h, 1) if span_h else None,
                "cpu_us_per_cycle": round(
                    (b[2] - a[2]) / ((b[0] - a[0]) / self.contract.cycle_s) * 1e6, 1
                )
                if b[0] > a[0]
                else None,
            }
        return out

    def say(self, msg: str) -> None:
        """A one-line message for the user, above the progress bar if one shows."""
        bar = getattr(self, "_bar", None)
        if bar is not None:
            bar.write(msg)
        elif self.notify is not None:
            self.notify(msg)

    def abort(self, extra: tuple = ()) -> None:
        """Kill every process; close what was logged (kept readable)."""
        for p in (self.emu, self.ctrl, self.standby, *extra):
            if p is not None and p.is_alive():
                p.kill()
        try:
            self.close_recorder()
        except UserError:
            pass

    def stop_controller(self, timeout_s: float = 15.0) -> bool:
        """Wait for the controller to end on its own (it stops when the robot goes quiet);
        kill it after ``timeout_s``. True if it ended on its own."""
        if self.standby is not None:  # never needed
            self.standby.kill()
            self.standby.join(5)
            self.standby = None
        if self.ctrl is None:
            return True
        self.ctrl.join(timeout_s)
        if self.ctrl.is_alive():
            self.ctrl.kill()
            self.ctrl.join(5)
            return False
        return True

    @property
    def wall_s(self) -> float:
        return time.perf_counter() - self.t0 if self.t0 is not None else 0.0

    def results(self, why: str = "") -> NodeResults:
        """Read the nodes' summaries and traces (the truth memory-mapped; the controller's
        incarnations joined). If the robot left none, close the log and raise a one-line
        UserError (``why`` is added to it)."""
        out = self.out_dir
        emu_json = os.path.join(out, "emulator.json")
        if self.emu is None or not os.path.exists(emu_json):
            try:
                self.close_recorder()
            except UserError:
                pass
            code = None if self.emu is None else self.emu.exitcode
            raise UserError(
                f"emulator process failed (exit code {code}){'; ' + why if why else ''}; "
                "see its output"
            )
        with open(emu_json) as f:
            emu = json.load(f)
        truth = columns(load_records(os.path.join(out, TRUTH_FILE)))
        ctrl = ctrl_trace = None
        if os.path.exists(os.path.join(out, "controller.json")):
            with open(os.path.join(out, "controller.json")) as f:
                ctrl = json.load(f)
        parts = [load_records(f) for f in controller_trace_files(out)]
        parts = [p for p in parts if len(p)]
        if parts:
            ctrl_trace = columns(parts[0] if len(parts) == 1 else np.concatenate(parts))
        return NodeResults(emu, truth, ctrl, ctrl_trace)

    def cleanup(self) -> None:
        """Remove the session's folder unless the caller gave it."""
        if not self.keep_dir:
            shutil.rmtree(self.out_dir, ignore_errors=True)
