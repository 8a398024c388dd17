"""Benchmark the emulated world: cost of step / sense / truth per setting, and what each
setting costs in accuracy against a high-iteration reference run.

Run by hand: ``.venv/bin/python bench/bench_world.py [--seconds 3] [--ramp SPEC]``.

Scenario: the robot holds DEFAULT_POSTURE_RAD (no balance controller) on a slowly tilting
ramp, so it stays standing in every setting. All settings run side by side, stepped in turns of
100 steps, so a change of machine load hits every row alike. Timing: wall clock, median per
call over the run; "raw" is pybullet.stepSimulation alone (the physics floor of that setting).
Accuracy, against the reference row (PyBullet motors on all joints, 100 solver iterations, no
link merging): max foot slip on the platform, max CoM distance and trunk-tilt difference over
the run, RMS FSR-sum error. Then the floors: raw step cost with the contacts and the motors
taken away one by one.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import replace

import numpy as np
import pybullet as pb

from robot_emu import hoap3
from robot_emu.actuators import ServoConfig
from robot_emu.world import SolverConfig, World, WorldConfig

ROWS: list[tuple[str, dict, dict]] = [
    (
        "reference: position, it=100, no merge",
        {"mode": "position"},
        {"num_solver_iterations": 100, "merge_fixed_links": False},
    ),
    ("DEFAULT: hybrid, it=20, merge, anchors", {}, {}),
    ("hybrid, it=5", {}, {"num_solver_iterations": 5}),
    ("hybrid, it=10", {}, {"num_solver_iterations": 10}),
    ("hybrid, it=15", {}, {"num_solver_iterations": 15}),
    ("hybrid, it=50", {}, {"num_solver_iterations": 50}),
    ("hybrid, no friction anchors", {}, {"friction_anchor": False}),
    ("hybrid, feet-only collision", {}, {"collide_non_feet": False}),
    ("hybrid, no merge", {}, {"merge_fixed_links": False}),
    ("position (28 motors), it=20", {"mode": "position"}, {}),
    ("pd (0 motors), it=20", {"mode": "pd"}, {}),
]
BLOCK = 100  # steps per turn


def _step(w: World) -> float:
    """World.step, with pybullet.stepSimulation timed inside it: returns that time (s)."""
    w._apply_robot_targets()
    w._k += 1
    w._drive_ramp(*w._ramp_target(w._k))
    t0 = time.perf_counter()
    pb.stepSimulation(physicsClientId=w._cid)
    t = time.perf_counter() - t0
    w._post_step()
    return t


class _Run:
    """One setting: its world and what it measured so far."""

    def __init__(self, cfg: WorldConfig, n: int) -> None:
        self.w = World(cfg)
        self.n, self.k = n, 0
        self.t = np.zeros((5, n))  # raw, step, sense, truth, fields
        self.f0 = self.w.truth().foot_pos_ramp_m
        self.com, self.tilt, self.fsr = np.zeros((n, 3)), np.zeros(n), np.zeros(n)
        self.slip, self.fell = 0.0, False

    def advance(self, steps: int) -> None:
        w, q, pc = self.w, hoap3.DEFAULT_POSTURE_BUS_RAD, time.perf_counter
        for k in range(self.k, min(self.k + steps, self.n)):
            t0 = pc()
            w.set_joint_targets(q)
            raw = _step(w)
            t1 = pc()
            s = w.sense()
            t2 = pc()
            tr = w.truth()
            t3 = pc()
            # the fields a device node logs every cycle (GroundTruth computes them on access)
            _ = (
                tr.com_world_m,
                tr.com_proj_xy_m,
                tr.stability_margin_m,
                tr.foot_pos_ramp_m,
                tr.sole_corners_xy_m,
                tr.fell,
            )
            t4 = pc()
            self.t[:, k] = raw, t1 - t0, t2 - t1, t3 - t2, t4 - t3
            self.com[k], self.tilt[k] = tr.com_world_m, tr.trunk_tilt_rad
            self.fsr[k] = s.fsr_n.sum()
            self.slip = max(self.slip, float(np.abs(tr.foot_pos_ramp_m - self.f0).max()))
            self.fell |= tr.fell
            self.k = k + 1


def _raw_floors(floors, n: int = 600) -> list[float]:
    """Median stepSimulation (us) per floor setting after settling, stepped in turns; without
    contacts every robot-platform pair is filtered out (the robot then falls freely: only the
    timing means something)."""
    worlds = []
    for _, solver, servo, contacts in floors:
        w = World(WorldConfig(solver=SolverConfig(**solver), servo=ServoConfig(**servo)))
        if not contacts:
            for li in range(-1, w._n_links):
                pb.setCollisionFilterPair(w.robot_id, w.ramp_id, li, w.platform_link, 0,
                                          physicsClientId=w._cid)  # fmt: skip
        worlds.append(w)
    t = np.zeros((len(worlds), n))
    for k0 in range(0, n, BLOCK):
        for i, w in enumerate(worlds):
            for k in range(k0, min(k0 + BLOCK, n)):
                t[i, k] = _step(w)
    for w in worlds:
        w.close()
    return (np.median(t, axis=1) * 1e6).tolist()


FLOORS = [
    ("default (hybrid: 13 motors, contacts, it=20)", {}, {}, True),
    ("it=1", {"num_solver_iterations": 1}, {}, True),
    ("no contacts", {}, {}, False),
    ("no contacts, it=1", {"num_solver_iterations": 1}, {}, False),
    ("no contacts, no motors (pd), it=1", {"num_solver_iterations": 1}, {"mode": "pd"}, False),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument(
        "--ramp", default="sine:roll_amp=6,pitch_amp=4,roll_period=4,pitch_period=3,ramp_in=1"
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    n = int(round(args.seconds / 0.001))
    base = WorldConfig(seed=args.seed, ramp=args.ramp)
    runs = [
        (name, _Run(replace(base, servo=ServoConfig(**sv), solver=SolverConfig(**so)), n))
        for name, sv, so in ROWS
    ]
    for _ in range(0, n, BLOCK):
        for _, r in runs:
            r.advance(BLOCK)
    results = []
    for name, r in runs:
        med = np.median(r.t, axis=1) * 1e6
        results.append(
            (
                name,
                {
                    "raw": med[0],
                    "step": med[1],
                    "sense": med[2],
                    "truth": med[3],
                    "fields": med[4],
                    "total": float(np.median(r.t[1:].sum(axis=0)) * 1e6),
                    "com": r.com,
                    "tilt": r.tilt,
                    "fsr": r.fsr,
                    "slip_mm": r.slip * 1e3,
                    "fell": r.fell,
                },
            )
        )
        r.w.close()
    ref = results[0][1]
    print(f"{n} cycles, ramp {args.ramp!r}; times are medians per call (us)")
    hdr = (
        f"{'setting':40s} {'raw':>5s} {'step':>6s} {'sense':>6s} {'truth':>6s} {'fields':>6s} "
        f"{'total':>6s} "
        f"{'xRT':>5s} {'slip_mm':>8s} {'dCoM_mm':>8s} {'dtilt_deg':>9s} {'fsr_rms_N':>9s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for name, r in results:
        dcom = np.linalg.norm(r["com"] - ref["com"], axis=1).max() * 1e3
        dtilt = math.degrees(np.abs(r["tilt"] - ref["tilt"]).max())
        fsr_rms = float(np.sqrt(np.mean((r["fsr"] - ref["fsr"]) ** 2)))
        flag = " FELL" if r["fell"] else ""
        print(
            f"{name:40s} {r['raw']:5.0f} {r['step']:6.0f} {r['sense']:6.0f} {r['truth']:6.0f} "
            f"{r['fields']:6.0f} "
            f"{r['total']:6.0f} {1e3 / r['total']:5.1f} {r['slip_mm']:8.3f} {dcom:8.3f} "
            f"{dtilt:9.4f} {fsr_rms:9.3f}{flag}"
        )
    print("fields = reading com, com_proj, margin, feet, corners, fell from the GroundTruth.")
    print("\nphysics floors: median pybullet.stepSimulation (us), same load")
    for (name, *_), us in zip(FLOORS, _raw_floors(FLOORS), strict=True):
        print(f"  {name:48s} {us:6.0f}")
    print(
        "xRT = real-time factor of the world alone (1 ms / total); load average at the end:",
        " ".join(f"{x:.2f}" for x in os.getloadavg()),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
