"""`hil soak`: a long run with fault injection, judged against stated criteria.

A use of the session layer (hil/session): the robot and the controller run as processes with a
fault plan (hil/faultplan.py). This parent watches progress (a stall watchdog and a wall-time
limit), kills and restarts the controller when the plan says so, then hands the traces and
counters to the verdict (hil/soak_verdict.py).

Criteria (one JUnit testcase each): never_fell, com_error, slope_error, frames_reconciled,
fault_responses, no_crash_no_hang, log_intact.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

import canlink
from hil.errors import UserError
from hil.faultplan import (
    COUNTERS,
    GATE_KILL,
    GATE_OPEN,
    GATE_RESTART,
    FaultPlan,
    plan_to_dict,
    realise,
)
from hil.metrics import SLOPE_WARMUP_S, summarise
from hil.session import RunConfig, Session, node_configs, validate
from hil.session.external import controller_argv
from hil.soak_verdict import (
    check_logs,
    counter_wraps,
    deadline_misses,
    evaluate_episode,
    junit_xml,
    reconcile,
    slope_error_max,
)

__all__ = ["CRITERIA", "SoakConfig", "junit_xml", "reconcile", "run_soak"]

CRITERIA = (
    "never_fell",
    "com_error",
    "slope_error",
    "frames_reconciled",
    "fault_responses",
    "no_crash_no_hang",
    "log_intact",
)
#: receiver counters shown in the progress bar as rejected frames
_REJECTED = (
    "repeated",
    "reordered",
    "corrupted",
    "bad_length",
    "unknown_id",
    "secoc_unauthenticated",
    "secoc_replayed",
    "secoc_stale",
)


@dataclass
class SoakConfig:
    """One soak. duration_s simulated; watchdog_s wall limit (None: 40 x duration + 300 s)."""

    duration_s: float = 60.0
    ramp: str = "default"
    seed: int = 0
    plan: FaultPlan | None = None
    controller: str = "sesc-kf"
    bus: str = canlink.DEFAULT_BUS_SPEC
    profile: str = "fd"
    secoc_key: str | None = None
    rogue: bool = False
    record_targets: bool = False
    watchdog_s: float | None = None
    #: the robot steps on without a command after this long (wall s; see RunConfig)
    lockstep_timeout_s: float = 0.01
    #: a restarted controller holds the measured posture this long while its estimator
    #: converges (ControllerConfig.warmup_s). Off: measured no better (see docs/soak.md).
    restart_warmup_s: float = 0.0
    law: dict = field(default_factory=dict)
    world: dict = field(default_factory=dict)
    #: wire timing (see RunConfig.wire_timing); None: off
    wire_timing: dict | None = None
    #: strict lockstep (see RunConfig.strict_lockstep); default: the real-time timing
    strict_lockstep: bool = False
    #: kept for old callers: the pipelined timing is now the default (no effect)
    pipeline: bool = False
    #: 1 kHz on the wall clock, the nodes scheduled as in `hil run --realtime`; controller
    #: kills do not pause the robot (a standby controller joins at the planned instant)
    realtime: bool = False
    #: Lockstep: answers later than this after their SYNC (us) are dropped as late, as in
    #: real time (RunConfig.deadline_us); None: off
    deadline_us: float | None = None
    #: A controller program in place of ours (`hil soak --controller-cmd`, placeholders in
    #: hil.session.external.controller_argv); None: ours (``controller``).
    controller_cmd: str | None = None

    def run_config(self) -> RunConfig:
        """The RunConfig of the same nodes (what the soak shares with `hil run`)."""
        return RunConfig(
            duration_s=self.duration_s,
            ramp=self.ramp,
            seed=self.seed,
            bus=self.bus,
            profile=self.profile,
            controller=self.controller,
            law=dict(self.law),
            world=dict(self.world),
            lockstep_timeout_s=self.lockstep_timeout_s,
            wire_timing=self.wire_timing,
            strict_lockstep=self.strict_lockstep,
            pipeline=self.pipeline,
            secoc_key=self.secoc_key,
            realtime=self.realtime,
            deadline_us=self.deadline_us,
        )


#: SCHED_FIFO priority of the real-time soak's gate thread: below the nodes' (50).
GATE_PRIORITY = 30


class _RealtimeGates(threading.Thread):
    """Real time: acts on the robot's kill gate within a millisecond (the robot never waits):
    SIGKILL the controller at a kill's start cycle, ``restart()`` at its end cycle (make the
    standby the controller, or start the controller program), then ``prepare()`` the next
    kill's (None: nothing to prepare), through ``want_prepare``: the soak's main thread starts
    node processes, which die with the thread that started them."""

    def __init__(self, session: Session, gate, pending: list, kill_log: list, restart, prepare):
        super().__init__(daemon=True, name="soak-gates")
        self.s, self.gate, self.pending, self.kill_log = session, gate, pending, kill_log
        self.restart, self.prepare = restart, prepare
        self.episode = None
        self.want_prepare = False
        self.dead: list = []
        self.error: str | None = None
        self._done = threading.Event()

    def run(self) -> None:
        try:  # this thread only: act within a millisecond even on a loaded host
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(GATE_PRIORITY))
        except OSError:
            pass
        try:
            while not self._done.is_set():
                g = self.gate[0]
                if g == GATE_KILL and self.pending:
                    e = self.episode = self.pending.pop(0)
                    try:  # its exit (unlocking its memory) must not hold the standby's core
                        os.sched_setscheduler(self.s.ctrl.pid, os.SCHED_OTHER, os.sched_param(0))
                    except OSError:
                        pass
                    self.s.ctrl.kill()  # reaped at the end: a process with locked memory
                    self.dead.append(self.s.ctrl)  # takes a while to die
                    self.kill_log.append({"t_s": e.start_s, "label": e.label})
                    self.gate[0] = GATE_OPEN
                elif g == GATE_RESTART and self.episode is not None:
                    self.restart()
                    self.kill_log[-1]["restart_t_s"] = self.episode.end_s
                    self.gate[0] = GATE_OPEN
                    self.episode = None
                    if self.pending and self.prepare is not None:
                        self.want_prepare = True  # the main thread starts it (see on_poll)
                else:
                    time.sleep(0.0005)
        except Exception as exc:  # reported as a hang: the run cannot go on as planned
            self.error = f"controller restart failed ({exc})"

    def stop(self) -> None:
        self._done.set()
        self.join(5)
        for p in self.dead:
            p.join(10)


def _ctr(arr) -> dict[str, int]:
    return {n: int(arr[i]) for i, n in enumerate(COUNTERS)}


def _validate(cfg: SoakConfig) -> RunConfig:
    rcfg = cfg.run_config()
    if cfg.secoc_key is not None and cfg.profile != "fd":
        raise UserError(f"--secoc-key: profile {cfg.profile}; accepted profile is fd")
    validate(rcfg)
    canlink.open_bus_check(cfg.bus)
    return rcfg


def run_soak(
    cfg: SoakConfig,
    *,
    show_progress: bool = True,
    out_dir: str | None = None,
    log_path: str | None = None,
    log_rollover_min: float | None = 10.0,
    live: tuple[str, int] | None = None,
    notify: Callable[[str], None] | None = None,
) -> dict:
    """Run the soak; return the report (criteria, counters, episodes, metrics). live: (host,
    port) of a live view from the recorder (hil/recording/live.py); notify: gets one-line
    messages for the user."""
    from hil.faultplan import NONE_PLAN
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

    plan = cfg.plan or NONE_PLAN
    rcfg = _validate(cfg)
    started_unix_s = time.time()
    contract = canlink.load_contract(profile=cfg.profile)
    episodes = realise(plan, cfg.duration_s, cfg.seed)
    spec = {
        "plan": plan_to_dict(plan),
        "episodes": [asdict(e) for e in episodes],
        "seed": cfg.seed,
        "profile": cfg.profile,
        "record_targets": cfg.record_targets,
    }
    argv = None
    if cfg.controller_cmd is not None:
        argv = controller_argv(cfg.controller_cmd, cfg.bus, cfg.profile)
        if shutil.which(argv[0]) is None:
            raise UserError(
                f"--controller-cmd: {argv[0]!r} is not an executable program (a path or a "
                "name on PATH)"
            )
    s = Session(
        cfg.profile,
        cfg.duration_s,
        out_dir=out_dir,
        with_oracle=cfg.controller == "sesc-oracle" and argv is None,
        notify=notify,
    )
    ctx = s.ctx
    sh_robot = ctx.Array("q", len(COUNTERS), lock=False)
    sh_ctrl = ctx.Array("q", len(COUNTERS), lock=False)
    gate = ctx.Array("q", 1, lock=False)  # controller kills, see NodeInjection._wait_gate
    emu_cfg, ctrl_cfg = node_configs(rcfg, realtime=cfg.realtime)
    kills = [e for e in episodes if e.kind == "node" and e.fault == "kill"]
    if log_path is not None or live is not None:
        s.start_recorder(
            log_path,
            kind="soak",
            profile=cfg.profile,
            config={**asdict(rcfg), "faults": plan.name, "secoc": cfg.secoc_key is not None},
            expected_s=cfg.duration_s,
            urdf_path=HOAP3_URDF,
            fixed_posture_rad=dict(DEFAULT_POSTURE_RAD),
            rollover_min=log_rollover_min,
            seed=cfg.seed,
            live=live,
            own_queues=1 + len(kills),  # a killed controller must not hold the robot's queue
        )

    def start_controller(base: list[int], standby: bool = False) -> None:
        c = dict(ctrl_cfg)
        if (standby or any(base)) and cfg.restart_warmup_s > 0:  # a restart
            c["warmup_s"] = cfg.restart_warmup_s
        inject = {"spec": spec, "shared": sh_ctrl, "base": base}
        s.start_controller(c, inject=inject, own_queue=True, standby=standby)

    rogue = rogue_stop = None
    rogue_counts = ctx.Array("q", 2, lock=False)  # forged, replayed

    def activate_standby() -> None:
        if s.standby is None:
            raise RuntimeError("no controller ready: kills closer together than its start-up")
        s.activate()

    def prepare_standby() -> None:
        start_controller([0] * len(COUNTERS), standby=True)

    def restart_program() -> None:
        s.start_external(argv)

    try:
        if argv is not None:  # the user's controller program
            s.start_external(argv)
        else:
            start_controller([0] * len(COUNTERS))
            if cfg.realtime and kills:  # the first restart's controller, started ahead
                prepare_standby()
        if cfg.rogue:
            from hil.rogue import rogue_main

            rogue_stop, rogue_ready = ctx.Event(), ctx.Event()
            rogue = ctx.Process(
                target=rogue_main,
                args=(cfg.bus, cfg.profile, cfg.seed, rogue_stop, rogue_ready, rogue_counts),
                daemon=True,
            )
            rogue.start()
            if not rogue_ready.wait(60):
                raise UserError("rogue node process did not start")
    except UserError:
        s.abort((rogue,) if rogue is not None else ())
        raise
    robot_inject = {
        "spec": spec,
        "shared": sh_robot,
        "gate": gate,
        "gate_blocking": not cfg.realtime,
        # a program's transmitter faults are injected where the robot receives its frames
        "peer": {"shared": sh_ctrl} if argv is not None else None,
    }
    s.start_emulator(emu_cfg, inject=robot_inject, wire=cfg.wire_timing)
    watchdog = cfg.watchdog_s or 40.0 * cfg.duration_s + 300.0
    stall_s = plan.criteria["stall_s"]
    kill_log: list[dict] = []
    pending = list(kills)
    state = {"last_k": -1, "last_change": time.perf_counter(), "episode": None}

    gates = None
    if cfg.realtime and kills:
        if argv is not None:
            gates = _RealtimeGates(s, gate, pending, kill_log, restart_program, None)
        else:
            gates = _RealtimeGates(s, gate, pending, kill_log, activate_standby, prepare_standby)
        gates.start()

    def on_poll(k: int, elapsed: float) -> str | None:
        now = time.perf_counter()
        if k != state["last_k"]:
            state["last_k"], state["last_change"] = k, now
        if gates is not None:
            if gates.error:
                return gates.error
            if gates.want_prepare:  # node processes start from this thread: they die with it
                gates.want_prepare = False
                gates.prepare()
        # lockstep: the robot pauses at a kill's start and end (simulated time) until we act
        elif gate[0] == GATE_KILL and pending:
            e = state["episode"] = pending.pop(0)
            s.ctrl.kill()
            s.ctrl.join(10)
            kill_log.append({"t_s": e.start_s, "label": e.label})
            gate[0] = GATE_OPEN
        elif gate[0] == GATE_RESTART:
            time.sleep(state["episode"].down_s)
            if argv is not None:
                restart_program()
            else:
                start_controller(list(sh_ctrl))
            kill_log[-1]["restart_t_s"] = state["episode"].end_s
            gate[0] = GATE_OPEN
            state["last_change"] = time.perf_counter()
        if now - state["last_change"] > stall_s:
            return f"no simulated progress for {stall_s:.0f} s of wall time at cycle {k}"
        if elapsed > watchdog:
            return f"wall-time watchdog ({watchdog:.0f} s) fired at cycle {k}"
        return None

    def postfix(k: int, elapsed: float) -> str:
        r, c = _ctr(sh_robot), _ctr(sh_ctrl)
        lost = r["rx_lost"] + c["rx_lost"]
        rej = sum(x[f"rx_{n}"] for x in (r, c) for n in _REJECTED)
        inj = sum(x[n] for x in (r, c) for n in COUNTERS[:10])
        sim = k * contract.cycle_s
        return (
            f"sim {sim:.1f}s x{sim / max(elapsed, 1e-9):.2f} lost {lost} rej {rej} inj {inj} "
            f"kills {len(kill_log)}"
        )

    extra = (rogue,) if rogue is not None else ()
    try:
        hung = s.watch(
            desc="hil soak",
            show_progress=show_progress,
            on_poll=on_poll,
            postfix=postfix,
            extra=extra,
        )
    finally:
        if gates is not None:
            gates.stop()
    notes: list[str] = []
    if rogue is not None:
        rogue_stop.set()
        rogue.join(10)
        if rogue.is_alive():
            rogue.kill()
    if not s.stop_controller(20.0):
        notes.append("controller did not exit on its own after the run")
    wall = s.wall_s
    crashed = []
    if s.emu.exitcode not in (0, None) and not hung:
        crashed.append(f"emulator exit code {s.emu.exitcode}")
    if s.ctrl.exitcode not in (0, None, -9):
        crashed.append(f"controller exit code {s.ctrl.exitcode}")
    res = s.results(why=hung or "")
    emu_sum, truth, ctrl_trace = res.emulator, res.truth, res.controller_trace
    metrics = summarise(emu_sum, truth, res.controller, ctrl_trace)
    if kill_log and ctrl_trace is not None:
        # a restarted controller's estimator gets the same warm-up as at the start
        warm = [(k["restart_t_s"], k["restart_t_s"] + SLOPE_WARMUP_S) for k in kill_log]
        metrics["slope_error_max_deg"] = slope_error_max(truth, ctrl_trace, warm)
    injected = {"robot": _ctr(sh_robot), "controller": _ctr(sh_ctrl)}
    events = []
    for node in ("robot", "controller"):
        p = f"{s.out_dir}/faults_{node}.json"
        if os.path.exists(p):
            with open(p) as f:
                events += json.load(f)["events"]
    rogue_frames = {"forged": int(rogue_counts[0]), "replayed": int(rogue_counts[1])}
    wire = emu_sum.get("wire")
    late = wire["peer_frames_late"] if wire else 0
    recon = reconcile(
        injected,
        len(kill_log),
        sum(rogue_frames.values()),
        wire_late=late,
        wraps=counter_wraps(episodes, contract),
    )
    responses = [
        evaluate_episode(
            e,
            truth,
            ctrl_trace,
            injected,
            plan.criteria,
            contract.cycle_s,
            # recovery is judged before the next episode starts (it may disturb the robot)
            next_start_s=min((o.start_s for o in episodes if o.start_s >= e.end_s), default=None),
        )
        for e in episodes
    ]
    report = {
        "passed": False,
        "faults": plan.name,
        "mode": "realtime" if cfg.realtime else "lockstep",
        "started_unix_s": round(started_unix_s, 3),
        "duration_s": cfg.duration_s,
        "sim_time_s": metrics["sim_time_s"],
        "wall_time_s": round(wall, 3),
        "realtime_factor": round(metrics["sim_time_s"] / wall, 3) if wall > 0 else None,
        "seed": cfg.seed,
        "ramp": cfg.ramp,
        "controller": cfg.controller if argv is None else "external",
        "controller_cmd": argv,
        "controller_output": s.ctrl.output_tail() if argv is not None else None,
        "secoc": cfg.secoc_key is not None,
        "rogue": rogue_frames if cfg.rogue else None,
        "metrics": metrics,
        "emulator": {
            k: emu_sum[k]
            for k in (
                "commands_accepted",
                "commands_late",
                "commands_timed_out",
                "commands_rejected",
            )
        },
        "wire": wire,
        "counters": injected,
        "reconciliation": recon,
        "episodes": responses,
        "kills": kill_log,
        "memory": s.memory_report(),
        "events": events,
        "notes": notes,
        "log": None,
    }
    tpath = f"{s.out_dir}/faults_robot_targets.npy"
    if cfg.record_targets and os.path.exists(tpath):
        tg = np.load(tpath)
        report["targets"] = {
            "cycles": int(tg.shape[0]),
            "sha256": hashlib.sha256(np.ascontiguousarray(tg).tobytes()).hexdigest(),
            "path": tpath if s.keep_dir else None,
        }
    log_ok, log_msg = None, "no log requested"
    try:
        rec = s.close_recorder({k: v for k, v in report.items() if k != "events"})
        if rec is not None:
            report["log"] = rec["paths"] or None
            report["live"] = rec.get("live")
            from hil.recording.recorder import recording_report

            report["recording"], dropped = recording_report(rec)
            if rec["paths"]:
                log_ok, log_msg = check_logs(rec["paths"])
            if dropped:
                notes.append(dropped)
                log_msg = f"{log_msg}; {dropped}"
    except UserError as exc:
        log_ok, log_msg = False, str(exc)
    c = plan.criteria
    slope = metrics.get("slope_error_max_deg")
    crit = {
        "never_fell": (not metrics["fell"], f"fell_at_s={metrics.get('fell_at_s')}"),
        "com_error": (
            metrics["com_error_max_mm"] is not None
            and metrics["com_error_max_mm"] <= c["com_error_max_mm"],
            f"max {metrics['com_error_max_mm']} mm (bound {c['com_error_max_mm']} mm)",
        ),
        "slope_error": (
            slope is not None and slope <= c["slope_error_max_deg"],
            f"max {slope} deg (bound {c['slope_error_max_deg']} deg)",
        )
        if argv is None and metrics["sim_time_s"] > SLOPE_WARMUP_S
        else (True, f"not judged: the run is not longer than the {SLOPE_WARMUP_S:g} s warm-up")
        if argv is None
        else (True, "not judged: a controller program's slope estimate is not on the bus"),
        "frames_reconciled": (recon["ok"], "; ".join(recon["unexplained"]) or "all explained"),
        "fault_responses": (
            all(r["ok"] for r in responses),
            "; ".join(f"{r['label']}: {r['why']}" for r in responses if not r["ok"])
            or f"{len(responses)} episodes ok",
        ),
        "no_crash_no_hang": (
            not hung and not crashed,
            "; ".join([*filter(None, [hung]), *crashed]) or "clean exit",
        ),
        "log_intact": (log_ok is not False, log_msg),
    }
    if cfg.realtime:
        dm = report["deadline_misses"] = deadline_misses(
            truth, episodes, injected, contract.cycle_s
        )
        crit["deadline_misses"] = (
            dm["ok"],
            f"{dm['unexplained']} of {dm['cycles_outside_windows']} ticks outside fault windows "
            f"without a command ({dm['unexplained_pct']} %, bound 0.1 %; "
            f"{dm['explained_by_frame_faults']} more explained by frame faults)",
        )
    if cfg.rogue:
        r = injected["robot"]
        rejected = r["rx_secoc_unauthenticated"] + r["rx_secoc_replayed"] + r["rx_secoc_stale"]
        sent = sum(rogue_frames.values())
        crit["rogue_rejected"] = (
            sent > 0 and rejected >= sent,
            f"rogue sent {rogue_frames}; robot SecOC rejected {rejected}"
            + ("" if cfg.secoc_key else " (SecOC off: forged commands reach the servos)"),
        )
    report["criteria"] = {k: {"passed": bool(v[0]), "detail": v[1]} for k, v in crit.items()}
    report["passed"] = all(v[0] for v in crit.values())
    if s.keep_dir:
        report["run_dir"] = s.out_dir
    s.cleanup()
    return report
