"""The controller core closed on the PyBullet world in one process (no bus, no processes):
a quick way to compare controller settings on a ramp against the simulator's ground truth.

    .venv/bin/python bench/closed_loop.py [--seconds 20] [--ramp SPEC] \\
        '{}' '{"variant": "sesc-oracle"}' '{"ff_rate_tau_s": 0.08}' \\
        '{"world": {"merge_fixed_links": true}}'

Each JSON argument is one run: CoreConfig fields, plus "world" (SolverConfig fields). Prints the
CoM projection error against the midpoint of the soles (RMS and max after 2 s), the slope error
and the wall time. Commands are quantised to encoder counts as on the bus.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

import canlink
from controller.core import ControllerCore, CoreConfig
from robot_emu import HOAP3_URDF
from robot_emu.hoap3 import BUS_JOINTS, DEFAULT_POSTURE_RAD
from robot_emu.ramp import DEFAULT_RAMP_SPEC
from robot_emu.world import SolverConfig, World, WorldConfig

SCALES = canlink.sensor_scales(canlink.load_contract("fd"))


def run(spec: dict, seconds: float, ramp: str, seed: int) -> dict:
    """One closed-loop run; the slope source is used by the sesc-oracle variant only."""
    spec = dict(spec)
    world_kw = spec.pop("world", {})
    ramp = DEFAULT_RAMP_SPEC if ramp == "default" else ramp
    world = World(WorldConfig(seed=seed, ramp=ramp, solver=replace(SolverConfig(), **world_kw)))
    cfg = CoreConfig(
        urdf_path=HOAP3_URDF,
        bus_joints=tuple(BUS_JOINTS),
        fixed_posture_rad=tuple(DEFAULT_POSTURE_RAD.items()),
    )
    cfg = replace(cfg, **spec)
    truth_slope: list = [None]
    core = ControllerCore(cfg, slope_source=(lambda c: truth_slope[0]))
    com_err, slope_err, t0 = [], [], time.perf_counter()
    fell = None
    for k in range(int(seconds * 1000)):
        readings, tr = world.sense(), world.truth()
        truth_slope[0] = (tr.ramp_roll_rad, tr.ramp_pitch_rad, *world.ramp_state()[2:])
        q = np.asarray(readings.encoder_counts, dtype=float) * SCALES.rad_per_count
        g = np.asarray(readings.gyro_counts, dtype=float) * SCALES.gyro_radps_per_count
        a = np.asarray(readings.accel_counts, dtype=float) * SCALES.accel_mps2_per_count
        res = core.step(k, q, g, a)
        world.set_joint_targets(
            np.rint(res.q_cmd_rad * SCALES.counts_per_rad) / SCALES.counts_per_rad
        )
        world.step()
        if k >= 2000:
            mid = np.mean([p for p, _ in tr._feet], axis=0)[:2]
            com_err.append(float(np.linalg.norm(np.asarray(tr.com_proj_xy_m) - mid)))
            slope_err.append(
                max(
                    abs(res.roll_est_rad - tr.ramp_roll_rad),
                    abs(res.pitch_est_rad - tr.ramp_pitch_rad),
                )
            )
        if tr.fell:
            fell = round(k / 1000, 3)
            break
    world.close()
    e = np.array(com_err) * 1e3
    return {
        "fell_at_s": fell,
        "com_error_rms_mm": round(float(np.sqrt(np.mean(e**2))), 3) if e.size else None,
        "com_error_max_mm": round(float(e.max()), 3) if e.size else None,
        "slope_error_max_deg": round(float(np.degrees(max(slope_err))), 4) if slope_err else None,
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("runs", nargs="*", default=["{}"], help="JSON objects, one per run")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--ramp", default="default")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for text in args.runs:
        out = run(json.loads(text), args.seconds, args.ramp, args.seed)
        print(f"{text:50s} {out}", flush=True)


if __name__ == "__main__":
    main()
