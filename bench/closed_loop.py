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

``--fault KIND:START_S:DURATION_S[:VALUE[:AXIS]]`` (repeatable) injects what the soak injects,
in the same places of the cycle (docs/soak.md):

- ``robot_silence``: no SYNC and no sensors reach the controller (so no commands either); the
  servos keep their last target (hold after the servo timeout: the same target);
- ``controller_silence``: the controller runs but its commands are lost;
- ``controller_kill``: no controller; at the end a new ControllerCore joins the running robot
  (fresh E2E receiver and sender, as a restarted process);
- ``gyro_stuck``, ``accel_stuck``: the counts frozen at their value when the window opens;
  ``gyro_spike``: VALUE counts added on AXIS (default 300 on x, the default plan's).
- ``cmd_loss``: the commands of the window are lost (a burst of lost commands).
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

FAULT_KINDS = (
    "robot_silence",
    "controller_silence",
    "controller_kill",
    "gyro_stuck",
    "accel_stuck",
    "gyro_spike",
    "cmd_loss",
)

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
    faults: tuple[tuple, ...] = (),
) -> dict:
    """One closed-loop run; returns the ``hil run`` metrics plus the wall time (s).

    ``on_cycle(k, core, result, truth, gyro_radps, accel_mps2)``, if given, is called after the
    controller's step of each cycle (diagnostics: the core's estimator, law and SESC data;
    ``result`` is None in cycles the controller did not run). ``faults``: (kind, start_s,
    duration_s[, value[, axis]]) tuples, see the module doc."""
    spec = dict(spec)
    for f in faults:
        if f[0] not in FAULT_KINDS:
            raise ValueError(f"fault {f[0]!r}: accepted are {', '.join(FAULT_KINDS)}")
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
    restarted: set[int] = set()
    t0 = time.perf_counter()
    n = int(round(seconds / contract.cycle_s))
    windows = [
        (f[0], int(round(f[1] / contract.cycle_s)), int(round((f[1] + f[2]) / contract.cycle_s)),
         float(f[3]) if len(f) > 3 else 300.0, int(f[4]) if len(f) > 4 else 0)
        for f in faults
    ]  # fmt: skip
    frozen: dict[int, np.ndarray] = {}

    def active(kind: str, k: int) -> tuple | None:
        for i, w in enumerate(windows):
            if w[0] == kind and w[1] <= k < w[2]:
                return (i, *w)
        return None

    for k in range(n):
        readings, tr = world.sense(), world.truth()
        truth_slope[0] = (tr.ramp_roll_rad, tr.ramp_pitch_rad, *world.ramp_state()[2:])
        gyro_c, accel_c = readings.gyro_counts, readings.accel_counts
        for kind in ("gyro_stuck", "accel_stuck", "gyro_spike"):
            w = active(kind, k)
            src = accel_c if kind == "accel_stuck" else gyro_c
            if w is None:
                continue
            if kind == "gyro_spike":
                src = np.array(src, dtype=np.int64)
                src[w[5]] += int(round(w[4]))
            else:
                src = frozen.setdefault(w[0], np.array(src, dtype=np.int64))
            if kind == "accel_stuck":
                accel_c = src
            else:
                gyro_c = src
        pkt = canlink.SensorPacket(
            k,
            np.asarray(readings.encoder_counts)[bus_idx],
            gyro_c,
            accel_c,
            readings.fsr_counts,
        )
        robot_silent = active("robot_silence", k) is not None
        killed = active("controller_kill", k)
        if killed is not None and killed[0] not in restarted:
            restarted.add(killed[0])
            core = None
        if core is None and killed is None:  # the restarted controller joins
            core = ControllerCore(cfg, slope_source=(lambda c: truth_slope[0]))
            ctrl_rx, ctrl_tx = contract.controller_rx(), contract.controller_tx()
        res = None
        frames = robot_tx.sync(k) + robot_tx.sensors(pkt)
        if contract.status_due(k):  # as the node: the servo hold is on ROBOT_STATUS
            frames += robot_tx.status(
                canlink.StatusPacket(k, 0, servos.hold, servos.hold, False, 0, 0, 0, 0)
            )
        if not robot_silent and core is not None:
            got, held = None, False
            for msg in frames:
                ev = ctrl_rx.feed(msg)
                if isinstance(ev, canlink.SensorPacket):
                    got = ev
                elif isinstance(ev, canlink.StatusPacket) and ev.servo_hold:
                    held = True
            if got is not None:
                q = got.q_counts / scales.counts_per_rad
                g = (
                    None
                    if got.gyro_counts is None
                    else got.gyro_counts * scales.gyro_radps_per_count
                )
                a = (
                    None
                    if got.accel_counts is None
                    else got.accel_counts * scales.accel_mps2_per_count
                )
                res = core.step(k, q, g, a)
                ctrace.append(res, 0.0)
            if held:  # after the sensors, as the node's frames come: ControllerNode._on_status
                core.restart_law()
        if on_cycle is not None:
            on_cycle(k, core, res, tr, None if res is None else g, None if res is None else a)
        lost = active("controller_silence", k) is not None or active("cmd_loss", k) is not None
        if res is not None and not lost:
            counts = np.rint(res.q_cmd_rad * scales.counts_per_rad).astype(np.int64)
            for msg in ctrl_tx.command(canlink.CommandPacket(k, counts, 0)):
                cmd = robot_rx.feed(msg)
                if cmd is not None:
                    pending.append(cmd)
        trace.begin(k, tr)
        # the answer to k - delay acts at tick k (the newest one due, as the node's servos)
        cmd = None
        while pending and pending[0].cycle <= k - delay:
            cmd = pending.pop(0)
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
    ap.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND:START_S:DURATION_S[:VALUE[:AXIS]]",
        help=f"inject a fault (repeatable); KIND: {', '.join(FAULT_KINDS)}",
    )
    args = ap.parse_args()
    faults = []
    for text in args.fault:
        parts = text.split(":")
        try:
            if parts[0] not in FAULT_KINDS or not 3 <= len(parts) <= 5:
                raise ValueError
            faults.append((parts[0], *(float(v) for v in parts[1:])))
        except ValueError:
            ap.error(
                f"--fault {text!r}: accepted KIND:START_S:DURATION_S[:VALUE[:AXIS]] with KIND one "
                f"of {', '.join(FAULT_KINDS)}"
            )
    for text in args.runs:
        out = run(
            json.loads(text), args.seconds, args.ramp, args.seed, args.profile, args.delay,
            faults=tuple(faults),
        )  # fmt: skip
        print(f"{text:50s} {out}", flush=True)


if __name__ == "__main__":
    main()
