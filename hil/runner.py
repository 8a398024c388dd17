"""`hil run`: the emulator and the controller as separate processes on one bus.

A use of the session layer (hil/session): the controller starts first (it must listen before
cycle 0), then the robot; a progress bar follows the robot's cycles; the nodes' summaries and
traces are joined by cycle into the run summary (hil/metrics.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict

import canlink
from hil.errors import UserError
from hil.metrics import summarise
from hil.session import (
    RunConfig,
    Session,
    node_configs,
    tight_timing_warning,
    validate,
)

__all__ = ["RunConfig", "run"]


def run(
    cfg: RunConfig,
    *,
    show_progress: bool = True,
    out_dir: str | None = None,
    log_path: str | None = None,
    log_rollover_min: float | None = 10.0,
    live: tuple[str, int] | None = None,
    notify: Callable[[str], None] | None = None,
) -> dict:
    """Run emulator + controller; return the summary dict of `hil run --json`.

    log_path: write an MCAP log there (hil/recording); None: no log. live: (host, port) of a
    live view from the recorder (hil/recording/live.py). notify: gets one-line messages for
    the user (the live view's URL, an early real-time warning)."""
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

    validate(cfg)
    canlink.open_bus_check(cfg.bus)
    contract = canlink.load_contract(profile=cfg.profile)
    report = canlink.bus_load(contract)
    canlink.check_bus_load(report)
    s = Session(
        cfg.profile,
        cfg.duration_s,
        out_dir=out_dir,
        with_oracle=cfg.controller == "sesc-oracle",
        notify=notify,
    )
    emu_cfg, ctrl_cfg = node_configs(cfg, realtime=cfg.realtime, gui=cfg.gui)
    if log_path is not None or live is not None:  # checked before anything starts
        s.start_recorder(
            log_path,
            kind="run",
            profile=cfg.profile,
            config=asdict(cfg),
            expected_s=cfg.duration_s,
            urdf_path=HOAP3_URDF,
            fixed_posture_rad=dict(DEFAULT_POSTURE_RAD),
            rollover_min=log_rollover_min,
            seed=cfg.seed,
            live=live,
        )
    try:
        s.start_controller(ctrl_cfg)
    except UserError:
        s.abort()
        raise
    timing = s.ctx.Array("d", 4, lock=False) if cfg.realtime else None
    s.start_emulator(emu_cfg, wire=cfg.wire_timing, timing=timing)
    warned = [False]

    def on_poll(k: int, elapsed: float) -> None:
        if timing is not None and not warned[0] and timing[0]:
            warned[0] = True
            msg = tight_timing_warning(contract.cycle_s, timing[1], timing[2], timing[3])
            if msg:
                s.say(msg)

    s.watch(desc="hil run", show_progress=show_progress, on_poll=on_poll)
    s.stop_controller(15.0)
    wall = s.wall_s
    if s.emu.exitcode != 0:
        s.abort()
        raise UserError(f"emulator process failed (exit code {s.emu.exitcode}); see its output")
    res = s.results()
    emu_sum = res.emulator
    out = summarise(emu_sum, res.truth, res.controller, res.controller_trace)
    out["bus_load_pct"] = round(float(report.total_pct), 2)
    # The loop's own wall time (cycle 0 to the end) judges real time; start-up is apart.
    loop_wall = emu_sum.get("wall_time_s") or wall
    if not (isinstance(loop_wall, float | int) and math.isfinite(loop_wall)):
        loop_wall = wall
    out["wall_time_s"] = round(loop_wall, 3)
    out["total_wall_s"] = round(wall, 3)
    out["realtime_factor"] = round(out["sim_time_s"] / loop_wall, 3) if loop_wall > 0 else None
    out["rt_scheduling"] = {
        "emulator": emu_sum.get("rt_scheduling"),
        "controller": (res.controller or {}).get("rt_scheduling"),
    }
    out["controller"] = cfg.controller
    out["sesc"] = cfg.sesc
    out["ramp"] = cfg.ramp
    out["ramp_spec"] = emu_cfg["ramp"]
    out["seed"] = cfg.seed
    out["profile"] = cfg.profile
    out["mode"] = emu_cfg["mode"]
    out["wire"] = emu_sum.get("wire")
    out["memory"] = s.memory_report()
    if s.keep_dir:
        out["run_dir"] = s.out_dir
    s.cleanup()
    out["config"] = asdict(cfg)
    rec = s.close_recorder({k: v for k, v in out.items() if k != "config"})
    if rec is not None:
        out["log"] = rec["paths"][0] if rec["paths"] else None
        if len(rec["paths"]) > 1:
            out["log_files"] = rec["paths"]
        if "live" in rec:
            out["live"] = rec["live"]
        from hil.recording.recorder import recording_report

        out["recording"], dropped = recording_report(rec)
        if dropped:
            out.setdefault("warnings", []).append(dropped)
    # A bus that failed (e.g. SocketCAN interface down) stopped the nodes: say so in one line,
    # after the log is closed, so what was recorded up to then stays readable.
    bus_error = emu_sum.get("bus_error") or (res.controller or {}).get("bus_error")
    if bus_error:
        kept = f"; log up to then: {out['log']}" if out.get("log") else ""
        raise UserError(
            f"bus {cfg.bus} failed at {out['sim_time_s']:.3f} s of {cfg.duration_s:g} s "
            f"simulated ({bus_error}); the run stopped{kept}"
        )
    return out
