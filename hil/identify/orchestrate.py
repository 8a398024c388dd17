"""Validation, orchestration (the emulator process, the node, the solve) and the files."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import shutil
import tempfile
import time

import canlink
import sesc
from hil.errors import UserError
from hil.identify.config import IdentifyConfig, free_joints
from hil.identify.measure import IdentifyNode, Measurement, ProcedureError
from hil.identify.plan import make_plan, write_ramp_csv
from hil.identify.solve import minimum_postures, n_heldout, solve


def validate(cfg: IdentifyConfig) -> None:
    """One-line UserError for anything the procedure would choke on, before it starts."""
    from hil.session import MODEL_ERROR_KEYS, RunConfig
    from hil.session import validate as validate_run

    free = free_joints(cfg.joints)
    if not (isinstance(cfg.postures, int) and 4 <= cfg.postures <= 1000):
        raise UserError(f"--postures {cfg.postures!r}: accepted 4..1000")
    if cfg.prior not in ("urdf", "none"):
        raise UserError(f"--prior {cfg.prior!r}: accepted are urdf, none")
    if not (math.isfinite(cfg.rcond) and 0.0 <= cfg.rcond <= 0.1):
        raise UserError(f"--rcond {cfg.rcond!r}: accepted 0..0.1 (relative singular value)")
    if not 0.05 <= cfg.heldout_fraction <= 0.5:
        raise UserError(f"--heldout {cfg.heldout_fraction!r}: accepted 0.05..0.5")
    need, g_rank, nb = minimum_postures(free)
    h = n_heldout(cfg.postures, cfg.heldout_fraction)
    if cfg.postures - h < need:
        raise UserError(
            f"--postures {cfg.postures}: too few; the identification needs at least {need} "
            f"training postures ({g_rank} identifiable combinations of the {nb} bodies, 2 "
            f"equations per posture) plus {n_heldout(need + h, cfg.heldout_fraction)} held out, "
            f"so --postures >= {need + n_heldout(need + h, cfg.heldout_fraction)} "
            f"(about {math.ceil(1.5 * nb) + h} advised with noise)"
        )
    if not cfg.external and not 1.0 <= cfg.tilt_deg <= 20.0:
        raise UserError(
            f"--tilt-deg {cfg.tilt_deg:g}: accepted 1..20 deg (the base must tilt: with one "
            "gravity direction the vertical components are unobservable)"
        )
    for name, v, lo, hi in (
        ("--move", cfg.move_s, 0.2, 10.0),
        ("--settle", cfg.settle_s, 0.1, 20.0),
        ("--measure", cfg.measure_s, 0.05, 10.0),
        ("--tilt-change", cfg.tilt_change_s, 0.5, 30.0),
    ):
        if not lo <= v <= hi:
            raise UserError(f"{name} {v:g}: accepted {lo:g}..{hi:g} s")
    if cfg.level_postures is not None:
        if not cfg.external:
            raise UserError(
                "--level-postures: with --external only (the orchestrated ramp starts level)"
            )
        if not 0 <= cfg.level_postures <= cfg.postures:
            raise UserError(f"--level-postures {cfg.level_postures}: accepted 0..{cfg.postures}")
    canlink.open_bus_check(cfg.bus)
    if cfg.external and cfg.world:
        raise UserError("--config [world]: the robot is external (its own configuration)")
    bad = sorted(set(cfg.world) - set(MODEL_ERROR_KEYS) - _solver_keys())
    if bad:
        raise UserError(f"--config [world]: unknown keys {bad}")
    validate_run(RunConfig(bus=cfg.bus, world=dict(cfg.world), strict_lockstep=cfg.strict_lockstep))
    for path in (cfg.out, cfg.plot or _plot_path(cfg.out)):
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
            raise UserError(f"--out/--plot {path!r}: folder {folder!r} is not writable")


def _solver_keys() -> set[str]:
    import dataclasses

    from robot_emu.world import SolverConfig

    return {f.name for f in dataclasses.fields(SolverConfig)}


def _plot_path(out: str) -> str:
    return os.path.splitext(out)[0] + ".png"


def partial_path(out: str) -> str:
    """Where an unfinished procedure keeps what it measured (never the complete file)."""
    return os.path.splitext(out)[0] + ".partial.json"


def _write_partial(cfg: IdentifyConfig, ms: list[Measurement], reason: str) -> str:
    from sesc.sescfile import FORMAT, VERSION, write_json_atomic

    path = partial_path(cfg.out)
    write_json_atomic(
        path,
        {
            "format": FORMAT,
            "version": VERSION,
            "complete": False,
            "reason": reason,
            "config": _config_dict(cfg),
            "measurements": [m.as_dict() for m in ms],
        },
    )
    return path


def _config_dict(cfg: IdentifyConfig) -> dict:
    from dataclasses import asdict

    return {k: v for k, v in asdict(cfg).items() if k not in ("out", "plot")}


def run(cfg: IdentifyConfig, *, show_progress: bool = True) -> dict:
    """The whole procedure: start the robot (unless external), measure, identify, write.

    Returns the `hil identify --json` summary. Raises UserError (one line) on bad input or a
    failed procedure; then nothing is written to ``cfg.out`` (measured postures go to
    partial_path(cfg.out), marked incomplete)."""
    from hil.session import RunConfig, emulator_main, node_configs
    from robot_emu.ramp import parse_ramp

    validate(cfg)
    dt = canlink.load_contract(profile="fd").cycle_s
    plan = make_plan(cfg, dt)
    folder = tempfile.mkdtemp(prefix="hil-identify-")
    ctx = mp.get_context("spawn")
    emu = None
    bar = None
    t0 = time.perf_counter()
    try:
        slope_source = None
        if not cfg.external:
            csv = os.path.join(folder, "ramp.csv")
            write_ramp_csv(plan, cfg.tilt_change_s, csv)
            ramp = parse_ramp(f"csv:{csv}", seed=cfg.seed)

            def slope_source(cycle: int) -> tuple[float, float, float, float]:
                return ramp(cycle * dt)  # the slope this procedure commands

        bus = canlink.open_bus(cfg.bus, fd=True)
        if show_progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.postures, unit="posture", desc="hil identify", leave=False)

        def progress(done: int) -> None:
            if bar is not None:
                bar.n = done
                bar.refresh()

        node = IdentifyNode(cfg, plan, bus, slope_source=slope_source, progress=progress)
        if not cfg.external:
            run_cfg = RunConfig(
                duration_s=plan.n_cycles * dt,
                ramp=f"csv:{csv}",
                seed=cfg.seed,
                bus=cfg.bus,
                world=dict(cfg.world),
                lockstep_timeout_s=cfg.lockstep_timeout_s,
                strict_lockstep=cfg.strict_lockstep,
            )
            emu_cfg, _ = node_configs(run_cfg)
            ready = ctx.Event()
            emu = ctx.Process(
                target=emulator_main,
                args=(emu_cfg, folder, ctx.Value("q", 0, lock=False), None, ready),
                daemon=True,
            )
            emu.start()
        try:
            ms = node.run()
        except ProcedureError as exc:
            where = _write_partial(cfg, exc.measurements, str(exc))
            raise UserError(
                f"{exc}; the {len(exc.measurements)} measured postures are in {where}"
            ) from None
        except KeyboardInterrupt:
            _write_partial(cfg, node.measurements, "interrupted")
            raise
        finally:
            bus.shutdown()
    finally:
        if bar is not None:
            bar.close()
        if emu is not None:
            emu.join(30)
            if emu.is_alive():
                emu.terminate()
                emu.join(5)
        shutil.rmtree(folder, ignore_errors=True)
    try:
        out = solve(cfg, ms, cfg.level_postures or 0)
    except UserError as exc:
        where = _write_partial(cfg, ms, str(exc))
        raise UserError(f"{exc} (the measured postures are in {where})") from None
    return _write(cfg, out, ms, time.perf_counter() - t0, plan)


def _write(cfg: IdentifyConfig, out: dict, ms: list[Measurement], wall_s: float, plan) -> dict:
    from hil.identify.plot import plot

    ident, held = out.pop("_ident"), out.pop("_held")
    urdf_model = out.pop("_urdf_model")
    heldout_index = out.pop("_heldout_index")
    e_id, e_urdf = out.pop("_errors_mm")
    out["sim_time_s"] = round(plan.n_cycles * plan.dt_s, 3)
    out["wall_time_s"] = round(wall_s, 1)
    plot_path = cfg.plot or _plot_path(cfg.out)
    meta = {
        "summary": dict(out),
        "config": _config_dict(cfg),
        "heldout_index": heldout_index,
        "heldout_errors_mm": {
            "identified": e_id.round(4).tolist(),
            "urdf": e_urdf.round(4).tolist(),
        },
        "measurements": [m.as_dict() for m in ms],
    }
    sesc.write_identified(cfg.out, ident, fixed_joints=held, metadata=meta)
    plot(ident.model, urdf_model, e_id, e_urdf, plot_path, out)
    out["out"] = cfg.out
    out["plot"] = plot_path
    return out
