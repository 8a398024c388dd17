"""`hil soak`: a long lockstep run with fault injection, judged against stated criteria.

The emulator and the controller run as processes (the child entry points of hil.runner) with a
fault plan (hil/faultplan.py). This parent watches progress (a stall watchdog and a wall-time
limit), kills and restarts the controller when the plan says so, then reconciles what the
injectors did with what the receivers saw and checks every episode's response.

Criteria (one JUnit testcase each): never_fell, com_error, slope_error, frames_reconciled,
fault_responses, no_crash_no_hang, log_intact.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from xml.sax.saxutils import escape, quoteattr

import numpy as np

import canlink
from hil import oracle
from hil.errors import UserError
from hil.faultplan import (
    COUNTERS,
    GATE_KILL,
    GATE_OPEN,
    GATE_RESTART,
    Episode,
    FaultPlan,
    plan_to_dict,
    realise,
)
from hil.metrics import SLOPE_WARMUP_S, summarise

CRITERIA = (
    "never_fell",
    "com_error",
    "slope_error",
    "frames_reconciled",
    "fault_responses",
    "no_crash_no_hang",
    "log_intact",
)
_CMD_IDS = 2  # frame IDs the controller sends (JOINT_CMD, CTRL_HEARTBEAT): restart allowance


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


def _ctr(arr) -> dict[str, int]:
    return {n: int(arr[i]) for i, n in enumerate(COUNTERS)}


def run_soak(
    cfg: SoakConfig,
    *,
    show_progress: bool = True,
    out_dir: str | None = None,
    log_path: str | None = None,
    log_rollover_min: float | None = 10.0,
    live: tuple[str, int] | None = None,
) -> dict:
    """Run the soak; return the report (criteria, counters, episodes, metrics). live: (host,
    port) of a live view from the recorder (hil/recording/live.py)."""
    from hil import runner
    from hil.faultplan import NONE_PLAN
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

    plan = cfg.plan or NONE_PLAN
    rcfg = runner.RunConfig(
        duration_s=cfg.duration_s,
        ramp=cfg.ramp,
        seed=cfg.seed,
        bus=cfg.bus,
        profile=cfg.profile,
        controller=cfg.controller,
        law=dict(cfg.law),
        world=dict(cfg.world),
        lockstep_timeout_s=cfg.lockstep_timeout_s,
        wire_timing=cfg.wire_timing,
        strict_lockstep=cfg.strict_lockstep,
        pipeline=cfg.pipeline,
    )
    runner.validate(rcfg)
    canlink.open_bus_check(cfg.bus)
    if cfg.secoc_key is not None:
        from canlink.secoc import SecOCError, parse_key

        try:
            parse_key(cfg.secoc_key)
            if cfg.profile != "fd":
                raise SecOCError(f"--secoc-key: profile {cfg.profile}; accepted profile is fd")
        except SecOCError as exc:
            raise UserError(str(exc)) from None
    contract = canlink.load_contract(profile=cfg.profile)
    episodes = realise(plan, cfg.duration_s, cfg.seed)
    spec = {
        "plan": plan_to_dict(plan),
        "episodes": [asdict(e) for e in episodes],
        "seed": cfg.seed,
        "record_targets": cfg.record_targets,
    }
    keep_dir = out_dir is not None
    out_dir = out_dir or tempfile.mkdtemp(prefix="hil-soak-")
    ctx = mp.get_context("spawn")
    progress = ctx.Value("q", 0, lock=False)
    sh_robot = ctx.Array("q", len(COUNTERS), lock=False)
    sh_ctrl = ctx.Array("q", len(COUNTERS), lock=False)
    gate = ctx.Array("q", 1, lock=False)  # controller kills, see NodeInjection._wait_gate
    cell = oracle.make_cell(ctx) if cfg.controller == "sesc-oracle" else None
    emu_cfg, ctrl_cfg = runner.node_configs(cfg)
    n_cycles = int(round(cfg.duration_s / contract.cycle_s))
    recorder = rec = None
    n_kills = sum(1 for e in episodes if e.kind == "node" and e.fault == "kill")
    if log_path is not None or live is not None:
        from hil.commands.run import print_live
        from hil.recording import Recorder

        recorder = Recorder(
            ctx,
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
            own_queues=1 + n_kills,  # a killed controller must not hold the robot's queue
        )
        recorder.start()
        print_live(recorder.live_url)
        rec = (recorder.queue, recorder.failed)

    def start_controller(base: list[int]) -> mp.Process:
        ready = ctx.Event()
        inject = {"spec": spec, "shared": sh_ctrl, "base": base}
        c = dict(ctrl_cfg)
        if any(base) and cfg.restart_warmup_s > 0:  # a restart
            c["warmup_s"] = cfg.restart_warmup_s
        ctrl_rec = None if recorder is None else (recorder.own_queue(), recorder.failed)
        p = ctx.Process(
            target=runner._controller_main,
            args=(c, out_dir, cell, ready, ctrl_rec, inject),
            daemon=True,
        )
        p.start()
        t_start = time.perf_counter()
        while not ready.wait(0.5):
            if not p.is_alive() or time.perf_counter() - t_start > 120:
                p.kill()
                raise UserError(f"controller process did not start (exit code {p.exitcode})")
        return p

    notes: list[str] = []
    kills = [e for e in episodes if e.kind == "node" and e.fault == "kill"]
    kill_log: list[dict] = []
    ctrl = start_controller([0] * len(COUNTERS))
    emu_ready = ctx.Event()
    emu = ctx.Process(
        target=runner._emulator_main,
        args=(
            emu_cfg,
            out_dir,
            progress,
            cell,
            emu_ready,
            rec,
            {"spec": spec, "shared": sh_robot, "gate": gate},
            cfg.wire_timing,
        ),
        daemon=True,
    )
    rogue = rogue_stop = None
    rogue_counts = ctx.Array("q", 2, lock=False)  # forged, replayed
    if cfg.rogue:
        rogue_stop, rogue_ready = ctx.Event(), ctx.Event()
        rogue = ctx.Process(
            target=_rogue_main,
            args=(cfg.bus, cfg.profile, cfg.seed, rogue_stop, rogue_ready, rogue_counts),
            daemon=True,
        )
        rogue.start()
        if not rogue_ready.wait(60):
            rogue.kill()
            raise UserError("rogue node process did not start")
    t0 = time.perf_counter()
    emu.start()
    watchdog = cfg.watchdog_s or 40.0 * cfg.duration_s + 300.0
    stall_s = plan.criteria["stall_s"]
    bar = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(
            total=n_cycles,
            unit="cyc",
            unit_scale=True,
            desc="hil soak",
            leave=False,
            mininterval=1.0,
        )
    hung = None
    last_k, last_change = -1, time.perf_counter()
    try:
        while emu.is_alive():
            emu.join(0.2)
            k, now = progress.value, time.perf_counter()
            if k != last_k:
                last_k, last_change = k, now
            # the robot pauses at a kill's start and end (simulated time) until we act
            if gate[0] == GATE_KILL and kills:
                e = kills.pop(0)
                ctrl.kill()
                ctrl.join(10)
                kill_log.append({"t_s": e.start_s, "label": e.label})
                gate[0] = GATE_OPEN
            elif gate[0] == GATE_RESTART:
                time.sleep(e.down_s)
                ctrl = start_controller(list(sh_ctrl))
                kill_log[-1]["restart_t_s"] = e.end_s
                gate[0] = GATE_OPEN
                last_change = time.perf_counter()
            if now - last_change > stall_s:
                hung = f"no simulated progress for {stall_s:.0f} s of wall time at cycle {k}"
            elif now - t0 > watchdog:
                hung = f"wall-time watchdog ({watchdog:.0f} s) fired at cycle {k}"
            if hung:
                emu.kill()
                break
            if bar is not None:
                r, c = _ctr(sh_robot), _ctr(sh_ctrl)
                lost = r["rx_lost"] + c["rx_lost"]
                rej = sum(
                    x[f"rx_{n}"]
                    for x in (r, c)
                    for n in (
                        "repeated",
                        "reordered",
                        "corrupted",
                        "bad_length",
                        "unknown_id",
                        "secoc_unauthenticated",
                        "secoc_replayed",
                        "secoc_stale",
                    )
                )
                inj = sum(x[n] for x in (r, c) for n in COUNTERS[:10])
                bar.n = k
                bar.set_postfix_str(
                    f"sim {k * contract.cycle_s:.1f}s x{k * contract.cycle_s / (now - t0):.2f} "
                    f"lost {lost} rej {rej} inj {inj} kills {len(kill_log)}"
                )
                bar.refresh()
    except KeyboardInterrupt:
        for p in (emu, ctrl, rogue):
            if p is not None:
                p.kill()
        if recorder is not None:
            recorder.close()
        raise
    finally:
        if bar is not None:
            bar.close()
    if rogue is not None:
        rogue_stop.set()
        rogue.join(10)
        if rogue.is_alive():
            rogue.kill()
    ctrl.join(20)
    if ctrl.is_alive():
        ctrl.kill()
        notes.append("controller did not exit on its own after the run")
    wall = time.perf_counter() - t0
    crashed = []
    if emu.exitcode not in (0, None) and not hung:
        crashed.append(f"emulator exit code {emu.exitcode}")
    if ctrl.exitcode not in (0, None, -9):
        crashed.append(f"controller exit code {ctrl.exitcode}")
    emu_json = os.path.join(out_dir, "emulator.json")
    if not os.path.exists(emu_json):
        if recorder is not None:
            try:
                recorder.close()
            except UserError:
                pass
        raise UserError(
            f"emulator process failed (exit code {emu.exitcode}){'; ' + hung if hung else ''}"
        )
    with open(emu_json) as f:
        emu_sum = json.load(f)
    truth = dict(np.load(os.path.join(out_dir, "truth.npz")))
    ctrl_sum = ctrl_trace = None
    if os.path.exists(os.path.join(out_dir, "controller.json")):
        with open(os.path.join(out_dir, "controller.json")) as f:
            ctrl_sum = json.load(f)
        ctrl_trace = dict(np.load(os.path.join(out_dir, "controller.npz")))
    metrics = summarise(emu_sum, truth, ctrl_sum, ctrl_trace)
    if kill_log and ctrl_trace is not None:
        # a restarted controller's estimator gets the same warm-up as at the start
        warm = [(k["restart_t_s"], k["restart_t_s"] + SLOPE_WARMUP_S) for k in kill_log]
        metrics["slope_error_max_deg"] = _slope_error_max(truth, ctrl_trace, warm)
    injected = {"robot": _ctr(sh_robot), "controller": _ctr(sh_ctrl)}
    events = []
    for node in ("robot", "controller"):
        p = os.path.join(out_dir, f"faults_{node}.json")
        if os.path.exists(p):
            with open(p) as f:
                events += json.load(f)["events"]
    rogue_frames = {"forged": int(rogue_counts[0]), "replayed": int(rogue_counts[1])}
    wire = emu_sum.get("wire")
    late = wire["peer_frames_late"] if wire else 0
    recon = reconcile(injected, len(kill_log), sum(rogue_frames.values()), wire_late=late)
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
        "duration_s": cfg.duration_s,
        "sim_time_s": metrics["sim_time_s"],
        "wall_time_s": round(wall, 3),
        "realtime_factor": round(metrics["sim_time_s"] / wall, 3) if wall > 0 else None,
        "seed": cfg.seed,
        "ramp": cfg.ramp,
        "controller": cfg.controller,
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
        "events": events,
        "notes": notes,
        "log": None,
    }
    tpath = os.path.join(out_dir, "faults_robot_targets.npy")
    if cfg.record_targets and os.path.exists(tpath):
        import hashlib

        tg = np.load(tpath)
        report["targets"] = {
            "cycles": int(tg.shape[0]),
            "sha256": hashlib.sha256(np.ascontiguousarray(tg).tobytes()).hexdigest(),
            "path": tpath if keep_dir else None,
        }
    log_ok, log_msg = None, "no log requested"
    if recorder is not None:
        try:
            res = recorder.close({k: v for k, v in report.items() if k != "events"})
            report["log"] = res["paths"] or None
            report["live"] = res.get("live")
            if res["paths"]:
                log_ok, log_msg = _check_logs(res["paths"])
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
        ),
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
    if keep_dir:
        report["run_dir"] = out_dir
    else:
        shutil.rmtree(out_dir, ignore_errors=True)
    return report


def _slope_error_max(truth: dict, ctrl: dict, exclude: list[tuple[float, float]]) -> float | None:
    """Max slope estimate error (deg) after the warm-up, outside the `exclude` windows (s)."""
    cyc = ctrl["cycle"].astype(np.int64)
    if not cyc.size:
        return None
    _, i_t, i_c = np.intersect1d(truth["cycle"].astype(np.int64), cyc, return_indices=True)
    t = truth["t_s"][i_t]
    keep = (t >= SLOPE_WARMUP_S) & ~np.asarray(truth["fell"], dtype=bool)[i_t]
    for a, b in exclude:
        keep &= (t < a) | (t >= b)
    if not np.any(keep):
        return None
    dr = (ctrl["roll_est_rad"][i_c] - truth["ramp_roll_rad"][i_t])[keep]
    dp = (ctrl["pitch_est_rad"][i_c] - truth["ramp_pitch_rad"][i_t])[keep]
    return round(float(np.degrees(max(np.max(np.abs(dr)), np.max(np.abs(dp))))), 4)


def reconcile(injected: dict, kills: int, rogue: int, wire_late: int = 0) -> dict:
    """Every frame a receiver lost or rejected must be explained by an injection.

    injected[node]: that node's injector counts (faults on frames it sent) and its receiver
    counts (rx_*). Frames sent by the robot are received by the controller and vice versa;
    babble reaches both; a controller restart resets its E2E counters (allowance per ID);
    frames the wire model delivered after their deadline (``wire_late``) never reach the robot.
    """
    out: dict = {"ok": True, "unexplained": [], "checks": []}
    babble = injected["robot"]["babble"] + injected["controller"]["babble"]
    for rx_node, tx_node in (("controller", "robot"), ("robot", "controller")):
        rx, tx = injected[rx_node], injected[tx_node]
        restart = kills * _CMD_IDS if rx_node == "robot" else 0
        extra = rogue if rx_node == "robot" else 0
        gaps = (
            tx["dropped"]
            + tx["burst_dropped"]
            + tx["silenced"]
            + tx["corrupted"]
            + tx["reordered"]
            + tx["delayed"]
            + 127 * (restart + extra)
            + (wire_late if rx_node == "robot" else 0)
        )
        checks = [
            ("lost", rx["rx_lost"], gaps),
            (
                "repeated+replayed",
                rx["rx_repeated"] + rx["rx_secoc_replayed"],
                # with SecOC a late (reordered, delayed) genuine command is a replay too
                tx["duplicated"] + tx["reordered"] + tx["delayed"] + restart + extra,
            ),
            ("reordered", rx["rx_reordered"], tx["reordered"] + tx["delayed"] + restart + extra),
            (
                "corrupted+bad_length+unknown_id+unauthenticated",
                rx["rx_corrupted"]
                + rx["rx_bad_length"]
                + rx["rx_unknown_id"]
                + rx["rx_secoc_unauthenticated"]
                + rx["rx_secoc_stale"],
                tx["corrupted"] + babble + extra,
            ),
        ]
        for name, seen, budget in checks:
            ok = seen <= budget
            out["checks"].append(
                {
                    "receiver": rx_node,
                    "what": name,
                    "seen": seen,
                    "explained_up_to": budget,
                    "ok": ok,
                }
            )
            if not ok:
                out["ok"] = False
                out["unexplained"].append(f"{rx_node} {name}: saw {seen}, injected {budget}")
        # the CRC must have caught every corruption (exact where the receiver never died)
        if rx_node == "robot" or kills == 0:
            ok = rx["rx_corrupted"] >= tx["corrupted"]
            out["checks"].append(
                {
                    "receiver": rx_node,
                    "what": "crc_caught_all",
                    "seen": rx["rx_corrupted"],
                    "injected": tx["corrupted"],
                    "ok": ok,
                }
            )
            if not ok:
                out["ok"] = False
                out["unexplained"].append(
                    f"{rx_node}: {tx['corrupted']} corrupted frames injected, only "
                    f"{rx['rx_corrupted']} caught by the CRC"
                )
    return out


_FLAGS_DETECT = 0b100111  # stale sensors, estimator unhealthy, slope frozen, bad input


def evaluate_episode(
    e: Episode,
    truth: dict,
    ctrl: dict | None,
    injected: dict,
    crit: dict,
    cycle_s: float,
    next_start_s: float | None = None,
) -> dict:
    """Detected / degraded safely / recovered for one episode, from the traces.

    Recovered: in the 0.2 s before min(end + recovery_s, next_start_s) no servo hold, every
    command accepted, CoM error within bounds."""
    t = truth["t_s"]
    rec_end = e.end_s + crit["recovery_s"]
    if next_start_s is not None:
        rec_end = max(min(rec_end, next_start_s), e.end_s + 0.2)
    win = (t >= e.start_s) & (t < rec_end)
    com = np.hypot(
        truth["com_proj_x_m"] - truth["support_x_m"], truth["com_proj_y_m"] - truth["support_y_m"]
    )
    hold = truth["servo_hold"].astype(bool)
    out = {
        "label": e.label,
        "kind": e.kind,
        "fault": e.fault,
        "start_s": e.start_s,
        "end_s": e.end_s,
    }
    if not np.any(win):
        out.update(
            detected=None,
            degraded_safely=None,
            recovered=None,
            ok=False,
            why="run ended before the episode",
        )
        return out
    margin = truth["stability_margin_m"][win]
    safe = not bool(np.any(truth["fell"][win])) and not bool(np.nanmin(margin, initial=1.0) <= 0)
    tail = win & (t >= rec_end - 0.2)
    # >= 90 % of the tail's commands accepted: a lockstep timeout on a loaded host is no fault
    recovered = bool(
        np.any(tail)
        and np.all(~hold[tail])
        and np.mean(truth["command_ok"][tail]) >= 0.9
        and not float(np.nanmax(com[tail], initial=0.0)) * 1e3 > crit["com_error_max_mm"]
    )
    detected, required = None, False
    if e.kind in ("node",) or (e.kind == "bus" and e.fault == "silence"):
        # the robot must notice (servo hold after its 20 ms timeout), then hold its posture
        near = (t >= e.start_s) & (t < e.end_s + 1.0 if e.kind == "bus" else t < e.start_s + 30.0)
        detected, required = bool(np.any(hold[near])), e.duration_s > 0.02
    elif e.kind == "bus" and e.fault == "babble":
        detected = any(
            injected[n][f"rx_{k}"] > 0 for n in injected for k in ("unknown_id", "bad_length")
        )
        required = True
    elif e.kind == "sensor" and ctrl is not None and len(ctrl.get("cycle", [])):
        ct = ctrl["cycle"] * cycle_s
        m = (ct >= e.start_s) & (ct < e.end_s + 0.1)
        detected = bool(np.any(ctrl["flags"][m].astype(int) & _FLAGS_DETECT)) if np.any(m) else None
    why = []
    if not safe:
        why.append("unsafe (fell or CoM left the support polygon)")
    if not recovered:
        why.append(f"not recovered {crit['recovery_s']} s after the episode")
    if required and not detected:
        why.append("not detected")
    out.update(
        detected=detected,
        degraded_safely=safe,
        recovered=recovered,
        ok=not why,
        why="; ".join(why) or "ok",
    )
    out["com_error_max_mm"] = round(float(np.nanmax(com[win], initial=0.0)) * 1e3, 3)
    out["servo_hold_s"] = round(float(np.count_nonzero(hold[win])) * cycle_s, 4)
    return out


def _check_logs(paths: list[str]) -> tuple[bool, str]:
    """Every log file opens and has a summary section (a cleanly closed MCAP)."""
    from mcap.reader import make_reader

    n = 0
    for p in paths:
        try:
            with open(p, "rb") as f:
                summary = make_reader(f).get_summary()
        except Exception as exc:  # mcap raises several types on a damaged file
            return False, f"{p}: unreadable ({type(exc).__name__}: {exc})"
        if summary is None or summary.statistics is None:
            return False, f"{p}: no summary section (not closed cleanly)"
        n += summary.statistics.message_count
    return True, f"{len(paths)} file(s), {n} messages"


def junit_xml(report: dict) -> str:
    """JUnit XML: one testsuite 'hil soak', one testcase per criterion."""
    crit = report["criteria"]
    fails = sum(1 for v in crit.values() if not v["passed"])
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<testsuites><testsuite name="hil soak" tests="{len(crit)}" failures="{fails}" '
        f'errors="0" time="{report["wall_time_s"]}">',
    ]
    for name, v in crit.items():
        lines.append(f'<testcase classname="hil.soak" name={quoteattr(name)}>')
        if not v["passed"]:
            lines.append(
                f"<failure message={quoteattr(v['detail'])}>{escape(v['detail'])}</failure>"
            )
        else:
            lines.append(f"<system-out>{escape(str(v['detail']))}</system-out>")
        lines.append("</testcase>")
    lines.append("</testsuite></testsuites>")
    return "\n".join(lines) + "\n"


def _rogue_main(bus_spec: str, profile: str, seed: int, stop, ready, counts) -> None:
    """A rogue node on the bus: forges joint commands, replays recorded ones.

    It knows the wire contract and the E2E scheme (both public) but not the SecOC key. After
    every ROGUE_EVERY-th SYNC it sends (1) a forged JOINT_CMD for that cycle, continuing the
    genuine E2E counter, with a valid CRC and every joint target moved by 5 degrees, and (2) a
    replay of a genuine command recorded about 50 cycles earlier, byte for byte.
    """
    from binascii import crc_hqx

    import can

    contract = canlink.load_contract(profile=profile)
    bus = canlink.open_bus(bus_spec, fd=contract.is_fd)
    sync = contract.groups["sync"][0]
    cmd = contract.groups["command"][0]  # fd: one frame; classic: the first of three
    lay, ids = cmd.layout, bytes((cmd.frame_id & 0xFF, cmd.frame_id >> 8))
    q_idx = [li for li, f, _ in cmd.arrays if f == "q"]
    rng = np.random.default_rng([seed, 0x0106E])
    shift = int(round(np.radians(5.0) * 180 * 209 / np.pi))
    recorded: list[bytes] = []
    last_cmd = None
    n_sync = 0
    ready.set()
    try:
        while not stop.is_set():
            msg = bus.recv(timeout=0.1)
            if msg is None or msg.is_error_frame:
                continue
            if msg.arbitration_id == cmd.frame_id and len(msg.data) == cmd.length:
                data = bytes(msg.data)
                if crc_hqx(ids, crc_hqx(data[2:], 0xFFFF)) == data[0] | (data[1] << 8):
                    last_cmd = data
                    recorded.append(data)
                    del recorded[:-64]
                continue
            if msg.arbitration_id != sync.frame_id or len(msg.data) != sync.length:
                continue
            n_sync += 1
            if n_sync % ROGUE_EVERY or last_cmd is None:
                continue
            k = sync.layout.unpack(bytes(msg.data))[sync.cycle_index]
            vals = list(lay.unpack(last_cmd))
            vals[cmd.cnt_index] = (vals[cmd.cnt_index] + 1) & 0xFF
            if cmd.cycle_index is not None:
                vals[cmd.cycle_index] = k
            else:
                vals[cmd.tag_index] = k % cmd.tag_modulus
            sign = int(rng.choice((-1, 1)))
            for li in q_idx:
                vals[li] = int(np.clip(vals[li] + sign * shift, lay.lo[li], lay.hi[li]))
            data = lay.pack(vals)
            crc = crc_hqx(ids, crc_hqx(bytes(data[2:]), 0xFFFF))
            data[0], data[1] = crc & 0xFF, crc >> 8
            frames = [bytes(data)]
            if len(recorded) >= 50:
                frames.append(recorded[-50])
            for i, d in enumerate(frames):
                bus.send(
                    can.Message(
                        arbitration_id=cmd.frame_id,
                        data=d,
                        is_extended_id=False,
                        is_fd=contract.is_fd,
                        bitrate_switch=contract.is_fd,
                    )
                )
                counts[i] += 1
    finally:
        bus.shutdown()


ROGUE_EVERY = 10
"""The rogue node acts after every 10th SYNC (100 forged + 100 replayed frames/s at 1 kHz)."""
