"""The plan: posture references within safe spans, tilt groups, the schedule and the ramp."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.identify.config import SPANS_DEG, IdentifyConfig, free_joints


def _span_rad(joint: str) -> float:
    return math.radians(SPANS_DEG[joint.removesuffix("_joint").split("_")[-1]])


@dataclass
class Plan:
    """The schedule, in bus cycles from the first one: per posture the start of its move, hold
    and measurement and its end; per posture its tilt group, the group tilts (rad) and the
    posture references (bus joint order, rad)."""

    move: np.ndarray
    hold: np.ndarray
    measure: np.ndarray
    end: np.ndarray
    group: np.ndarray
    tilts_rad: np.ndarray  # (G, 2) roll, pitch
    tilt_start: np.ndarray  # (G,) first cycle of each group's tilt change (0 for the first)
    refs: np.ndarray  # (N, 21)
    dt_s: float

    @property
    def n_cycles(self) -> int:
        return int(self.end[-1])


def n_groups(n: int) -> int:
    return min(7, max(3, math.ceil(n / 7)))


def tilt_directions(n_groups_: int, amp_rad: float) -> np.ndarray:
    """(G, 2) roll, pitch per group: level first, then the axes both ways, then diagonals."""
    d = amp_rad / math.sqrt(2.0)
    dirs = [(0, 0), (amp_rad, 0), (0, amp_rad), (-amp_rad, 0), (0, -amp_rad), (d, d), (-d, d)]
    return np.array(dirs[:n_groups_], dtype=float)


def make_plan(cfg: IdentifyConfig, dt_s: float) -> Plan:
    """Deterministic plan of ``cfg`` (seeded): posture references and the schedule."""
    from robot_emu import hoap3

    free = free_joints(cfg.joints)
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(0x1D,)))
    n = cfg.postures
    g = n_groups(n)
    default = np.array(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float)
    margin = math.radians(4.0)
    lo, hi = hoap3.BUS_LOWER_RAD + margin, hoap3.BUS_UPPER_RAD - margin
    refs = np.tile(default, (n, 1))
    idx = [hoap3.BUS_JOINTS.index(j) for j in free]
    span = np.array([_span_rad(j) for j in free])
    for i in range(1, n):  # posture 0 is the default posture
        scale = rng.uniform(0.3, 1.0)
        refs[i, idx] = np.clip(
            default[idx] + scale * span * rng.uniform(-1, 1, len(idx)), lo[idx], hi[idx]
        )
    group = np.minimum((np.arange(n) * g) // n, g - 1)
    c = lambda s: int(round(s / dt_s))  # noqa: E731
    move, hold, meas, end = (np.zeros(n, dtype=np.int64) for _ in range(4))
    tilt_start = np.zeros(g, dtype=np.int64)
    k = 0
    for i in range(n):
        if i > 0 and group[i] != group[i - 1]:
            tilt_start[group[i]] = k
            k += c(cfg.tilt_change_s)
        move[i] = k
        hold[i] = k + c(cfg.move_s)
        meas[i] = hold[i] + c(cfg.settle_s)
        end[i] = k = meas[i] + c(cfg.measure_s)
    return Plan(move, hold, meas, end, group, tilt_directions(g, math.radians(cfg.tilt_deg)),
                tilt_start, refs, dt_s)  # fmt: skip


def write_ramp_csv(plan: Plan, tilt_change_s: float, path: str) -> None:
    """The orchestrated ramp (t_s, roll_deg, pitch_deg): each group's tilt reached by the end
    of its tilt change and held (robot_emu's csv profile: monotone cubic, zero end slopes)."""
    dt = plan.dt_s
    rows = [(0.0, 0.0, 0.0)]
    for gi in range(1, len(plan.tilts_rad)):
        t0 = plan.tilt_start[gi] * dt
        rows.append((t0, *np.degrees(plan.tilts_rad[gi - 1])))
        rows.append((t0 + tilt_change_s, *np.degrees(plan.tilts_rad[gi])))
    rows.append((plan.n_cycles * dt + 1.0, *np.degrees(plan.tilts_rad[-1])))
    with open(path, "w") as f:
        f.write("t_s,roll_deg,pitch_deg\n")
        for t, r, p in rows:
            f.write(f"{t:.4f},{r:.6f},{p:.6f}\n")
