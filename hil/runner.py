"""`hil run`: the emulator and the controller as separate processes on one bus.

Each child writes its summary (JSON) and trace (npz) into a run folder; the parent shows a
progress bar from a shared cycle counter and joins the results by cycle.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field

import numpy as np

import canlink
from hil import oracle
from hil.errors import UserError
from hil.metrics import summarise


@dataclass
class RunConfig:
    """One end-to-end run. Durations in s."""

    duration_s: float = 30.0
    #: "default": the profile's default ramp (robot_emu.ramp.DEFAULT_RAMP_SPECS)
    ramp: str = "default"
    seed: int = 0
    bus: str = canlink.DEFAULT_BUS_SPEC
    profile: str = "fd"
    realtime: bool = False
    gui: bool = False
    controller: str = "sesc-kf"
    law: dict = field(default_factory=dict)
    world: dict = field(default_factory=dict)
    #: Lockstep: the robot steps on without a command after this long (wall s). Every lost
    #: command costs this much wall time; soaks use 0.01 (a 1 ms cycle computes in < 2 ms).
    lockstep_timeout_s: float = 1.0
    #: SecOC key (hex) given to both nodes (fd only; docs/security.md); None: off.
    secoc_key: str | None = None
    #: Wire timing (canlink.wiretime.LockstepWireBus keyword arguments, e.g. data_bitrate,
    #: peer_latency_s; {} = the DBC's bitrates); None: off. Lockstep only.
    wire_timing: dict | None = None
    #: Strict lockstep (EmulatorConfig.command_delay_cycles = 0): the robot applies the answer
    #: to SYNC(k) before stepping, no actuation delay, the nodes take turns. Lockstep only.
    #: Default (False): the synchronous-bus timing of real time, commands act at the next tick.
    strict_lockstep: bool = False
    #: Kept for old configurations: the pipelined timing is now the default (no effect).
    pipeline: bool = False
    #: An identified SESC file (`hil identify`) for the controller in place of the URDF's.
    sesc: str | None = None


def _emulator_main(
    cfg: dict, out_dir: str, progress, cell, ready, rec=None, inject=None, wire=None, timing=None
) -> None:
    from robot_emu.node import EmulatorConfig, EmulatorNode

    # --- recording (hil/recording): tap the robot's bus and its cycle hook ---
    tel = bus = None
    if rec is not None:
        from hil.recording import TapBus, Telemetry, emulator_hook

        contract = canlink.load_contract(profile=cfg["profile"])
        tel = Telemetry(rec[0], rec[1], source="emulator", blocking=cfg["mode"] == "lockstep")
        own = [s.frame_id for s in contract.specs.values() if s.sender == "ROBOT"]
        bus = TapBus(canlink.open_bus(cfg["bus"], fd=contract.is_fd), tel, own)
    # --- faults (hil/faultplan): wrap the bus, the sensor models and the servos ---
    inj = None
    if inject is not None:
        from hil.faultplan import NodeInjection

        inj = NodeInjection("robot", inject["spec"], inject.get("shared"), gate=inject.get("gate"))
        raw = bus if bus is not None else canlink.open_bus(cfg["bus"], fd=cfg["profile"] == "fd")
        holder: list = []
        bus = inj.wrap_bus(raw, lambda: holder[0].world.t_s if holder else 0.0)
    # --- end faults ---
    # --- wire timing (canlink.wiretime): the robot replays each cycle on a wire model. Outside
    # the fault wrappers, so it sees every frame the node sends (a dropped SYNC would leave it
    # on the wrong cycle) and the frames the faults let through.
    wire_bus = None
    if wire is not None:
        from canlink.wiretime import LockstepWireBus

        contract = canlink.load_contract(profile=cfg["profile"])
        raw = bus if bus is not None else canlink.open_bus(cfg["bus"], fd=contract.is_fd)
        bus = wire_bus = LockstepWireBus(raw, contract, **wire)
    node = EmulatorNode(EmulatorConfig(**cfg), bus=bus)
    if tel is not None:
        node.on_cycle = emulator_hook(node, tel)
    # --- end recording ---
    if inj is not None:  # faults
        holder.append(node)
        inj.attach_robot(node)
        node.on_cycle = inj.cycle_hook(node, node.on_cycle)
    if cell is not None:
        node.on_truth = oracle.writer(cell)
    if timing is not None:  # the early timing report (runner.warn_if_tight)

        def on_timing(t: dict) -> None:
            timing[1] = t["emulator_busy_p99_us"] or math.nan
            timing[2] = t["command_latency_p99_us"] or math.nan
            timing[3] = node.stats.deadline_misses
            timing[0] = 1.0

        node.on_timing = on_timing
    ready.set()

    def tick(k: int, n: int) -> None:
        if k % 50 == 0 or k == n:
            progress.value = k

    try:
        summary = node.run(progress=tick)
    finally:
        node.trace.save(os.path.join(out_dir, "truth.npz"))
        with open(os.path.join(out_dir, "emulator.json"), "w") as f:
            emu_summary = node.summary()
            if wire_bus is not None:
                emu_summary["wire"] = wire_bus.report()
            json.dump(emu_summary, f)
        node.close()
        if inj is not None:  # faults
            inj.publish_rx(node.rx, node.stats.cycles)  # the frames of the last period too
            inj.save(os.path.join(out_dir, "faults_robot.json"))
            inj.close(own_inner=tel is None)
        if tel is not None:  # recording
            tel.close()
            bus.shutdown()
        if wire_bus is not None and tel is None:  # (with recording, bus is the wire bus)
            wire_bus.shutdown()
    progress.value = summary["cycles"]


def _controller_main(cfg: dict, out_dir: str, cell, ready, rec=None, inject=None) -> None:
    from controller.law import LawConfig
    from controller.node import ControllerConfig, ControllerNode

    law = cfg.pop("law", None)
    if law is not None:
        cfg["law"] = LawConfig(**law)
    source = oracle.reader(cell) if cell is not None else None
    inj = bus = None
    if inject is not None:  # faults (hil/faultplan): wrap the controller's bus
        from hil.faultplan import NodeInjection

        inj = NodeInjection("controller", inject["spec"], inject.get("shared"), inject.get("base"))
        holder: list = []
        bus = inj.wrap_bus(
            canlink.open_bus(cfg["bus"], fd=cfg["profile"] == "fd"),
            lambda: max(holder[0]._last_sync, 0) * holder[0].contract.cycle_s if holder else 0.0,
        )
    node = ControllerNode(ControllerConfig(**cfg), bus=bus, slope_source=source)
    tel = None
    if rec is not None:  # recording (hil/recording)
        from hil.recording import Telemetry, controller_hook

        tel = Telemetry(rec[0], rec[1], source="controller", blocking=not cfg["realtime"])
        node.on_cycle = controller_hook(node, tel)
    if inj is not None:  # faults
        holder.append(node)
        node.on_cycle = inj.cycle_hook(node, node.on_cycle)
    ready.set()
    try:
        summary = node.run()
    finally:
        np.savez_compressed(os.path.join(out_dir, "controller.npz"), **node.trace.arrays())
        node.close()
        if inj is not None:  # faults
            inj.save(os.path.join(out_dir, "faults_controller.json"))
            inj.close(own_inner=True)
        if tel is not None:
            tel.close()
    with open(os.path.join(out_dir, "controller.json"), "w") as f:
        json.dump(summary, f)


def pitch_warning(ramp: str, profile: str, duration_s: float, seed: int = 0) -> str | None:
    """The one-line warning for a ramp that pitches on a profile whose joints cannot balance
    pitch (classic: the 6 frontal-plane roll joints), or None. ``ramp`` may be "default"."""
    from robot_emu.ramp import PITCH_TOLERANCE_DEG, max_pitch_deg, parse_ramp, resolve_ramp_spec

    if profile != "classic":
        return None
    spec = resolve_ramp_spec(ramp, profile)
    peak = max_pitch_deg(parse_ramp(spec, seed=seed), duration_s)
    if peak <= PITCH_TOLERANCE_DEG:
        return None
    return (
        f"ramp {spec!r} pitches up to {peak:.3g} deg: the classic profile's 6 roll joints do "
        "not control pitch, so the robot may fall (a roll-only ramp: --ramp default)"
    )


def node_configs(cfg, *, realtime: bool = False, gui: bool = False) -> tuple[dict, dict]:
    """(EmulatorConfig kwargs, ControllerConfig kwargs) of a run or soak configuration ``cfg``
    (anything with bus, profile, duration_s, ramp, seed, controller, lockstep_timeout_s, law,
    world and secoc_key). The ramp "default" becomes the profile's default ramp."""
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD
    from robot_emu.ramp import resolve_ramp_spec

    emu_cfg = {
        "bus": cfg.bus,
        "profile": cfg.profile,
        "mode": "realtime" if realtime else "lockstep",
        "duration_s": cfg.duration_s,
        "ramp": resolve_ramp_spec(cfg.ramp, cfg.profile),
        "seed": cfg.seed,
        "gui": gui,
        "lockstep_timeout_s": cfg.lockstep_timeout_s,
        "world_overrides": world_overrides(cfg.world),
        "command_delay_cycles": 0 if getattr(cfg, "strict_lockstep", False) else 1,
    }
    ctrl_cfg = {
        "urdf_path": HOAP3_URDF,
        "bus": cfg.bus,
        "profile": cfg.profile,
        "variant": cfg.controller,
        "realtime": realtime,
        "fixed_posture_rad": dict(DEFAULT_POSTURE_RAD),
        "law": dict(cfg.law) if cfg.law else None,
    }
    if getattr(cfg, "sesc", None) is not None:
        ctrl_cfg["sesc_path"] = cfg.sesc
    if cfg.secoc_key is not None:  # SecOC
        emu_cfg["secoc_key"] = ctrl_cfg["secoc_key"] = cfg.secoc_key
    return emu_cfg, ctrl_cfg


#: `[world]` keys that set the robot's model error (robot_emu.world.WorldConfig); the other
#: `[world]` keys are physics settings (SolverConfig).
MODEL_ERROR_KEYS = ("mass_error", "com_error_m")


def world_overrides(world: dict) -> dict:
    """EmulatorConfig.world_overrides of a `[world]` table: model-error keys go to WorldConfig,
    the rest to its SolverConfig."""
    out: dict = {k: world[k] for k in MODEL_ERROR_KEYS if k in world}
    solver = {k: v for k, v in world.items() if k not in MODEL_ERROR_KEYS}
    if solver:
        out["solver"] = solver
    return out


_WIRE_KEYS = ("nominal_bitrate", "data_bitrate", "peer_latency_s", "deadline_s")


def check_wire_timing(wire: dict, realtime: bool = False) -> None:
    """One-line UserError for a wire-timing setting the LockstepWireBus would refuse."""
    if realtime:
        raise UserError("--wire-timing: lockstep only (in real time the wire is the real bus)")
    bad = set(wire) - set(_WIRE_KEYS)
    if bad:
        raise UserError(f"wire timing: unknown keys {sorted(bad)}; accepted {list(_WIRE_KEYS)}")
    for key, lo, hi in (
        ("nominal_bitrate", 1e3, 1e8),
        ("data_bitrate", 1e3, 1e8),
        ("peer_latency_s", 0.0, 0.999),
        ("deadline_s", 1e-6, 1.0),
    ):
        v = wire.get(key)
        if v is not None and not (isinstance(v, int | float) and lo <= v <= hi):
            raise UserError(f"wire timing {key} {v!r}: accepted {lo:g}..{hi:g}")


def check_sesc_file(path: str) -> None:
    """One-line UserError unless ``path`` is an identified SESC the controller can use."""
    import sesc
    from robot_emu import HOAP3_URDF

    try:
        model = sesc.load_identified(path, HOAP3_URDF)
    except ValueError as exc:
        raise UserError(f"--sesc: {exc}") from None
    if model.root != "R_FOOT":
        raise UserError(f"--sesc {path!r}: rooted at {model.root!r}; the controller needs R_FOOT")
    held = [j for j in canlink.load_contract(profile="fd").bus_joints if j not in model.joint_names]
    if held:
        raise UserError(
            f"--sesc {path!r}: identified with {len(held)} bus joints held ({held[0]}, ...); "
            "the controller moves them (identify with --joints all)"
        )


def validate(cfg: RunConfig) -> None:
    """Check everything the children would choke on, before any process starts."""
    import dataclasses

    from controller.core import VARIANTS
    from controller.law import LawConfig
    from robot_emu.ramp import parse_ramp
    from robot_emu.world import SolverConfig, WorldConfig

    if cfg.controller not in VARIANTS:
        raise UserError(f"--controller {cfg.controller!r}: accepted are {', '.join(VARIANTS)}")
    if cfg.profile not in canlink.PROFILES:
        raise UserError(f"--profile {cfg.profile!r}: accepted are {', '.join(canlink.PROFILES)}")
    if not (isinstance(cfg.duration_s, int | float) and 0 < cfg.duration_s < 1e7):
        raise UserError(f"duration {cfg.duration_s!r}: accepted is a positive number of seconds")
    if not (isinstance(cfg.lockstep_timeout_s, int | float) and 0 < cfg.lockstep_timeout_s <= 10):
        raise UserError(
            f"lockstep timeout {cfg.lockstep_timeout_s!r}: accepted is 0 < seconds <= 10"
        )
    if cfg.ramp != "default":
        parse_ramp(cfg.ramp, seed=cfg.seed)  # the profiles' default ramps are parsed at import
    if cfg.wire_timing is not None:
        check_wire_timing(cfg.wire_timing, realtime=bool(getattr(cfg, "realtime", False)))
    if getattr(cfg, "strict_lockstep", False) and getattr(cfg, "realtime", False):
        raise UserError(
            "--strict-lockstep: lockstep only (real time applies each command at the tick after "
            "its SYNC)"
        )
    if getattr(cfg, "strict_lockstep", False) and getattr(cfg, "pipeline", False):
        raise UserError("--strict-lockstep and --pipeline: give one of them")
    if cfg.sesc is not None:
        check_sesc_file(cfg.sesc)
    if cfg.secoc_key is not None:  # SecOC
        from canlink.secoc import SecOCError, parse_key

        try:
            parse_key(cfg.secoc_key)
        except SecOCError as exc:
            raise UserError(str(exc)) from None
        if cfg.profile != "fd":
            raise UserError(f"secoc key: profile {cfg.profile}; accepted profile is fd")
    for table, cls in (("law", LawConfig), ("world", SolverConfig)):
        given = dict(getattr(cfg, table))
        known = {f.name for f in dataclasses.fields(cls)}
        if table == "world":
            model_error = {k: given.pop(k) for k in MODEL_ERROR_KEYS if k in given}
            known |= set(MODEL_ERROR_KEYS)
            try:
                WorldConfig(**model_error)
            except (TypeError, ValueError) as exc:
                raise UserError(f"--config [world]: {exc}") from None
        bad = sorted(set(given) - known)
        if bad:
            raise UserError(f"--config [{table}]: unknown keys {bad}; accepted are {sorted(known)}")
        try:
            cls(**given)
        except (TypeError, ValueError) as exc:
            raise UserError(f"--config [{table}]: {exc}") from None


def _stderr(msg: str) -> None:
    import sys

    print(msg, file=sys.stderr)


def tight_timing_warning(
    cycle_s: float, busy_p99_us: float, latency_p99_us: float, misses: float
) -> str | None:
    """A one-line warning when the first second of a real-time run leaves a thin margin
    (hil.rtcheck.THIN_MARGIN of the period), or None."""
    from hil.rtcheck import THIN_MARGIN

    period_us = cycle_s * 1e6
    worst = max(v for v in (busy_p99_us, latency_p99_us, 0.0) if v == v)
    if misses or worst > (1.0 - THIN_MARGIN) * period_us:
        return (
            f"hil run: warning: real time is tight here: in the first second the robot's work "
            f"p99 is {busy_p99_us:.0f} us and the command latency p99 {latency_p99_us:.0f} us "
            f"of the {period_us:.0f} us cycle, {int(misses)} deadline misses (hil rt-check)"
        )
    return None


def run(
    cfg: RunConfig,
    *,
    show_progress: bool = True,
    out_dir: str | None = None,
    log_path: str | None = None,
    log_rollover_min: float | None = 10.0,
    live: tuple[str, int] | None = None,
) -> dict:
    """Run emulator + controller; return the summary dict of `hil run --json`.

    log_path: write an MCAP log there (hil/recording); None: no log. live: (host, port) of a
    live view from the recorder (hil/recording/live.py)."""
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

    validate(cfg)
    canlink.open_bus_check(cfg.bus)
    contract = canlink.load_contract(profile=cfg.profile)
    report = canlink.bus_load(contract)
    canlink.check_bus_load(report)
    own_dir = out_dir is None
    out_dir = out_dir or tempfile.mkdtemp(prefix="hil-run-")
    ctx = mp.get_context("spawn")
    progress = ctx.Value("q", 0, lock=False)
    cell = oracle.make_cell(ctx) if cfg.controller == "sesc-oracle" else None
    emu_ready, ctrl_ready = ctx.Event(), ctx.Event()
    emu_cfg, ctrl_cfg = node_configs(cfg, realtime=cfg.realtime, gui=cfg.gui)
    n_cycles = int(round(cfg.duration_s / contract.cycle_s))
    # --- recording: checked before anything starts (path writable, disk space) ---
    recorder = rec = None
    if log_path is not None or live is not None:
        from hil.commands.run import print_live
        from hil.recording import Recorder

        recorder = Recorder(
            ctx,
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
        recorder.start()
        print_live(recorder.live_url)
        rec = (recorder.queue, recorder.failed)
    # --- end recording ---
    ctrl = ctx.Process(
        target=_controller_main, args=(ctrl_cfg, out_dir, cell, ctrl_ready, rec), daemon=True
    )
    ctrl.start()
    # The robot starts only once the controller listens, so cycle 0 is not missed.
    if not ctrl_ready.wait(120):
        ctrl.terminate()
        raise UserError("controller process did not start within 120 s")
    timing = ctx.Array("d", 4, lock=False) if cfg.realtime else None
    emu = ctx.Process(
        target=_emulator_main,
        args=(emu_cfg, out_dir, progress, cell, emu_ready, rec, None, cfg.wire_timing, timing),
        daemon=True,
    )
    t0 = time.perf_counter()
    emu.start()
    bar = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(total=n_cycles, unit="cyc", unit_scale=True, desc="hil run", leave=False)
    warned = False
    try:
        while emu.is_alive():
            emu.join(0.2)
            if timing is not None and not warned and timing[0]:
                warned = True
                msg = tight_timing_warning(contract.cycle_s, timing[1], timing[2], timing[3])
                if msg:
                    (bar.write if bar is not None else _stderr)(msg)
            if bar is not None:
                bar.n = progress.value
                bar.set_postfix_str(f"sim {progress.value / 1000:.1f} s")
                bar.refresh()
    except KeyboardInterrupt:
        emu.terminate()
        ctrl.terminate()
        if recorder is not None:  # recording: keep what was logged
            recorder.close()
        raise
    finally:
        if bar is not None:
            bar.close()
    ctrl.join(15)
    if ctrl.is_alive():
        ctrl.terminate()
    wall = time.perf_counter() - t0
    emu_json = os.path.join(out_dir, "emulator.json")
    if emu.exitcode != 0 or not os.path.exists(emu_json):
        if recorder is not None:  # recording: close what was logged, then report the failure
            try:
                recorder.close()
            except UserError:
                pass
        raise UserError(f"emulator process failed (exit code {emu.exitcode}); see its output")
    with open(emu_json) as f:
        emu_sum = json.load(f)
    truth = dict(np.load(os.path.join(out_dir, "truth.npz")))
    ctrl_sum = ctrl_trace = None
    if os.path.exists(os.path.join(out_dir, "controller.json")):
        with open(os.path.join(out_dir, "controller.json")) as f:
            ctrl_sum = json.load(f)
        ctrl_trace = dict(np.load(os.path.join(out_dir, "controller.npz")))
    out = summarise(emu_sum, truth, ctrl_sum, ctrl_trace)
    out["bus_load_pct"] = round(float(report.total_pct), 2)
    # The loop's own wall time (cycle 0 to the end) judges real time; start-up is apart.
    loop_wall = emu_sum.get("wall_time_s") or wall
    out["wall_time_s"] = round(loop_wall, 3)
    out["total_wall_s"] = round(wall, 3)
    out["realtime_factor"] = round(out["sim_time_s"] / loop_wall, 3) if loop_wall > 0 else None
    out["rt_scheduling"] = {
        "emulator": emu_sum.get("rt_scheduling"),
        "controller": (ctrl_sum or {}).get("rt_scheduling"),
    }
    out["controller"] = cfg.controller
    out["sesc"] = cfg.sesc
    out["ramp"] = cfg.ramp
    out["ramp_spec"] = emu_cfg["ramp"]
    out["seed"] = cfg.seed
    out["profile"] = cfg.profile
    out["mode"] = emu_cfg["mode"]
    out["wire"] = emu_sum.get("wire")
    if own_dir:
        shutil.rmtree(out_dir, ignore_errors=True)
    else:
        out["run_dir"] = out_dir
    out["config"] = asdict(cfg)
    if recorder is not None:  # recording
        res = recorder.close({k: v for k, v in out.items() if k != "config"})
        out["log"] = res["paths"][0] if res["paths"] else None
        if len(res["paths"]) > 1:
            out["log_files"] = res["paths"]
        if "live" in res:
            out["live"] = res["live"]
    # A bus that failed (e.g. SocketCAN interface down) stopped the nodes: say so in one line,
    # after the log is closed, so what was recorded up to then stays readable.
    bus_error = emu_sum.get("bus_error") or (ctrl_sum or {}).get("bus_error")
    if bus_error:
        kept = f"; log up to then: {out['log']}" if out.get("log") else ""
        raise UserError(
            f"bus {cfg.bus} failed at {out['sim_time_s']:.3f} s of {cfg.duration_s:g} s "
            f"simulated ({bus_error}); the run stopped{kept}"
        )
    return out
