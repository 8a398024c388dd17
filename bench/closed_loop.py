"""The controller core closed on the PyBullet world in one process (no bus, no processes):
a quick way to compare controller settings on a ramp against the simulator's ground truth.

    .venv/bin/python bench/closed_loop.py [--seconds 20] [--ramp SPEC] [--profile classic] \\
        [--delay 1] '{}' '{"variant": "sesc-oracle"}' '{"ff_rate_tau_s": 0.08}' \\
        '{"law": {"com_gain_per_s": 4}}' '{"estimator": {"accel_dyn_sigma_mps2": 0.1}}' \\
        '{"world": {"merge_fixed_links": true}}'

Each JSON argument is one run: CoreConfig fields, plus "law" (LawConfig fields), "estimator"
(EstimatorConfig fields), "world" (SolverConfig fields) and "servo" (the world's ServoConfig
fields). The cycle is the node's: the world
is sensed once per bus cycle and stepped for the profile's cycle time (2 ms on classic), the
sensor values and commands go through the profile's real codec (the DBC's scales, the 11-bit
IMU signals of classic, its 250 Hz accelerometer and 125 Hz FSR schedule), and with
``--delay 1`` a command acts one cycle later (pipelined lockstep). The metrics are those of
``hil run`` (hil/metrics.py on the emulator's truth trace): CoM projection error against the
support centre, slope error after 2 s, fall.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

import canlink
import estimator
from controller.core import ControllerCore, CoreConfig
from controller.law import LawConfig
from controller.node import ControllerTrace
from hil.metrics import summarise
from robot_emu import HOAP3_URDF, hoap3
from robot_emu.actuators import ServoBank, ServoConfig
from robot_emu.ramp import default_ramp_spec
from robot_emu.trace import EmulatorTrace
from robot_emu.world import SolverConfig, World, WorldConfig

KEYS = (
    "fell",
    "fell_at_s",
    "com_error_rms_mm",
    "com_error_max_mm",
    "slope_error_rms_deg",
    "slope_error_max_deg",
)


def run(
    spec: dict,
    seconds: float,
    ramp: str = "default",
    seed: int = 0,
    profile: str = "fd",
    delay: int = 0,
    on_cycle=None,
) -> dict:
    """One closed-loop run; returns the ``hil run`` metrics plus the wall time (s).

    ``on_cycle(k, core, result, truth, gyro_radps, accel_mps2)``, if given, is called after the
    controller's step of each cycle (diagnostics: the core's estimator, law and SESC data)."""
    spec = dict(spec)
    world_kw = spec.pop("world", {})
    servo_kw = spec.pop("servo", {})
    law_kw = spec.pop("law", {})
    est_kw = spec.pop("estimator", None)
    contract = canlink.load_contract(profile=profile)
    scales = canlink.sensor_scales(contract)
    ramp = default_ramp_spec(profile) if ramp == "default" else ramp
    world = World(
        WorldConfig(
            seed=seed,
            ramp=ramp,
            solver=replace(SolverConfig(), **world_kw),
            servo=replace(ServoConfig(), **servo_kw),
        )
    )
    steps = int(round(contract.cycle_s / world.config.dt_s))
    law = LawConfig(mode="full3d" if profile == "fd" else "frontal")
    cfg = CoreConfig(
        urdf_path=HOAP3_URDF,
        bus_joints=tuple(contract.bus_joints),
        fixed_posture_rad=tuple(sorted(hoap3.DEFAULT_POSTURE_RAD.items())),
        dt_s=contract.cycle_s,
        law=replace(law, **law_kw),
    )
    if est_kw is not None:
        spec["estimator"] = estimator.EstimatorConfig.from_sensor_spec(**est_kw)
    cfg = replace(cfg, **spec)
    truth_slope: list = [None]
    core = ControllerCore(cfg, slope_source=(lambda c: truth_slope[0]))
    robot_tx, ctrl_rx = contract.robot_tx(), contract.controller_rx()
    ctrl_tx = contract.controller_tx()
    robot_rx = contract.robot_rx(robot_tx)
    names = list(hoap3.BUS_JOINTS)
    bus_idx = np.array([names.index(j) for j in contract.bus_joints], dtype=np.intp)
    servos = ServoBank(
        ServoConfig(cycle_s=contract.cycle_s), initial_target_rad=hoap3.DEFAULT_POSTURE_BUS_RAD
    )
    cmd_full = np.asarray(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float).copy()
    trace, ctrace = EmulatorTrace(), ControllerTrace()
    pending: list = []  # commands not yet applied (pipelined: one cycle)
    fell_at = None
    t0 = time.perf_counter()
    n = int(round(seconds / contract.cycle_s))
    for k in range(n):
        readings, tr = world.sense(), world.truth()
        truth_slope[0] = (tr.ramp_roll_rad, tr.ramp_pitch_rad, *world.ramp_state()[2:])
        pkt = canlink.SensorPacket(
            k,
            np.asarray(readings.encoder_counts)[bus_idx],
            readings.gyro_counts,
            readings.accel_counts,
            readings.fsr_counts,
        )
        got = None
        for msg in robot_tx.sync(k) + robot_tx.sensors(pkt):
            ev = ctrl_rx.feed(msg)
            if isinstance(ev, canlink.SensorPacket):
                got = ev
        q = got.q_counts / scales.counts_per_rad
        g = None if got.gyro_counts is None else got.gyro_counts * scales.gyro_radps_per_count
        a = None if got.accel_counts is None else got.accel_counts * scales.accel_mps2_per_count
        res = core.step(k, q, g, a)
        ctrace.append(res, 0.0)
        if on_cycle is not None:
            on_cycle(k, core, res, tr, g, a)
        counts = np.rint(res.q_cmd_rad * scales.counts_per_rad).astype(np.int64)
        for msg in ctrl_tx.command(canlink.CommandPacket(k, counts, 0)):
            cmd = robot_rx.feed(msg)
            if cmd is not None:
                pending.append(cmd)
        trace.begin(k, tr)
        cmd = pending.pop(0) if len(pending) > delay else None
        if cmd is not None:
            cmd_full[bus_idx] = np.asarray(cmd.q_counts, dtype=float) / scales.counts_per_rad
            servos.command(cmd_full, cmd.cycle)
        # as the node: the servos ramp to the cycle's target over its physics steps
        world.set_joint_targets(servos.tick(k * contract.cycle_s), over_steps=steps)
        trace.end(cmd is not None, servos.hold)
        if tr.fell:
            fell_at = round(tr.t_s, 3)
            break
        for _ in range(steps):
            world.step()
    wall = time.perf_counter() - t0
    world.close()
    emu = {
        "fell": fell_at is not None,
        "fell_at_s": fell_at,
        "sim_time_s": len(trace) * contract.cycle_s,
        "wall_time_s": wall,
        "realtime_factor": None,
        "deadline_misses": 0,
        "frames_lost": 0,
        "frames_rejected": 0,
    }
    out = summarise(emu, trace.arrays(), None, ctrace.arrays())
    return {**{k: out[k] for k in KEYS}, "wall_s": round(wall, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("runs", nargs="*", default=["{}"], help="JSON objects, one per run")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--ramp", default="default", help="ramp spec (default: the profile's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", default="fd", choices=canlink.PROFILES)
    ap.add_argument(
        "--delay",
        type=int,
        default=0,
        choices=(0, 1),
        help="command delay in cycles (1 = pipelined lockstep)",
    )
    args = ap.parse_args()
    for text in args.runs:
        out = run(json.loads(text), args.seconds, args.ramp, args.seed, args.profile, args.delay)
        print(f"{text:50s} {out}", flush=True)


if __name__ == "__main__":
    main()
