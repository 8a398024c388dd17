"""`hil identify`: the paper's identification (VI.B, eq. 13-15) run on the robot over the bus.

The procedure is a CAN controller node: it balances the robot with the SESC law of the URDF
(controller.core) while it drives the posture reference through N random postures within safe
spans of the default posture, each on one of several ramp tilts. Each posture is then held (the
command frozen) while the robot settles, and measured: the CoP of the 8 FSRs (for a static robot
the gravity projection of its CoM), the encoders, and the base orientation from the
accelerometer (its offset calibrated on the level postures). `sesc.identify` solves eq. 14-15
on the training postures; held-out postures are predicted with both the identified and the
URDF SESC.

Orchestrated (default): the robot is started here (`hil run`'s emulator process) on a ramp
profile written from the plan (csv: level first, then tilted groups), and the law balances with
the slope it commanded. ``external``: the robot is already on the bus; the law balances with the
Kalman slope estimate and the tilts come from whatever the ramp does.

Frames: the SESC is rooted at the right sole (R_FOOT); a posture's base rotation A0 maps that
frame to a gravity frame (z up); projections are [A0 p]_xy (m).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

import canlink
import sesc
from hil.errors import UserError
from sesc.spatial import axis_angle

G_MPS2 = 9.80665
#: Half-width (deg) of the random posture spans around the default posture, by joint kind.
SPANS_DEG = {  # keyed by the joint's child link (without the side)
    "LR": 12.0,  # hip yaw
    "LAA": 6.0,  # hip roll
    "LFE": 15.0,  # hip pitch
    "KN": 20.0,  # knee
    "AFE": 12.0,  # ankle pitch
    "AAA": 6.0,  # ankle roll
    "SFE": 60.0,  # shoulder pitch
    "SAA": 40.0,  # shoulder roll
    "SHR": 45.0,  # shoulder yaw
    "EB": 45.0,  # elbow
    "CHEST": 12.0,  # waist pitch
}
JOINT_GROUPS = ("all", "arms")
#: The CoP of the two halves of a measurement window may differ by this much (m) in a static
#: posture (a rocking body shows as a drift).
STATIC_DRIFT_M = 0.15e-3
#: In external mode a hold is given up when the measured tilt moves this much (rad).
TILT_DRIFT_RAD = math.radians(1.5)


@dataclass
class IdentifyConfig:
    """One identification. Durations in simulated s, angles in deg at this edge."""

    postures: int = 48
    seed: int = 0
    bus: str = canlink.DEFAULT_BUS_SPEC
    external: bool = False
    joints: str = "all"
    tilt_deg: float = 10.0
    heldout_fraction: float = 0.25
    #: "urdf": the solution is the minimum-norm correction of the URDF's SESC, singular
    #: directions below ``rcond`` (relative) dropped, so what the postures barely excite keeps
    #: the URDF's values; "none": eq. 15's plain pseudo-inverse from zero.
    prior: str = "urdf"
    rcond: float = 1e-4
    move_s: float = 1.0
    settle_s: float = 1.5
    measure_s: float = 0.6
    tilt_change_s: float = 2.5
    #: External only: the first K postures stand on level ground (accelerometer offset).
    level_postures: int | None = None
    world: dict = field(default_factory=dict)
    #: Strict lockstep (commands act in the cycle they answer); default: the pipelined timing
    #: of `hil run` (commands act one cycle later).
    strict_lockstep: bool = False
    lockstep_timeout_s: float = 1.0
    out: str = "sesc_identified.json"
    plot: str | None = None
    idle_timeout_s: float = 5.0
    #: Longest wait for the robot's first frame (it may still be starting).
    connect_timeout_s: float = 60.0


# ----------------------------------------------------------------------------- the model


def free_joints(joints: str) -> tuple[str, ...]:
    """Bus joints the procedure moves (the others are held at the default posture)."""
    from robot_emu import hoap3

    if joints == "all":
        return tuple(hoap3.BUS_JOINTS)
    if joints == "arms":
        return tuple(hoap3.ARM_JOINTS)
    raise UserError(f"--joints {joints!r}: accepted are {', '.join(JOINT_GROUPS)}")


def identification_tree(free: tuple[str, ...]) -> tuple[sesc.KinematicTree, dict[str, float]]:
    """The URDF rooted at R_FOOT with every joint the robot holds still made fixed (the head,
    wrists and grippers at 0, bus joints not in ``free`` at the default posture)."""
    from robot_emu import HOAP3_URDF, hoap3

    tree = sesc.KinematicTree.from_urdf(HOAP3_URDF, root=hoap3.FOOT_LINKS[0])
    held = {j: float(hoap3.DEFAULT_POSTURE_RAD[j]) for j in tree.joint_names if j not in free}
    for j in hoap3.NON_BUS_JOINTS:
        held[j] = 0.0  # the world holds them at 0
    return sesc.fixed_joints_tree(tree, held), held


def _span_rad(joint: str) -> float:
    return math.radians(SPANS_DEG[joint.removesuffix("_joint").split("_")[-1]])


# ----------------------------------------------------------------------------- the plan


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


# ----------------------------------------------------------------------------- measurements


@dataclass
class Measurement:
    """One held posture, averaged over its measurement window (SI; bus joint order)."""

    index: int
    group: int
    q_rad: np.ndarray  # (21,)
    accel_mps2: np.ndarray  # (3,) IMU frame (orchestrated: over the whole hold)
    fsr_n: np.ndarray  # (8,)
    drift_m: float  # CoP change between the window's halves
    tilt_drift_rad: float
    static: bool

    def as_dict(self) -> dict:
        return {
            "index": self.index,
            "group": self.group,
            "q_rad": self.q_rad.tolist(),
            "accel_mps2": self.accel_mps2.tolist(),
            "fsr_n": self.fsr_n.tolist(),
            "drift_m": self.drift_m,
            "tilt_drift_rad": self.tilt_drift_rad,
            "static": self.static,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Measurement:
        return cls(
            int(d["index"]), int(d["group"]), np.asarray(d["q_rad"], float),
            np.asarray(d["accel_mps2"], float), np.asarray(d["fsr_n"], float),
            float(d["drift_m"]), float(d["tilt_drift_rad"]), bool(d["static"]),
        )  # fmt: skip


class ProcedureError(UserError):
    """The procedure stopped early; ``measurements`` holds what was measured."""

    def __init__(self, message: str, measurements: list[Measurement]) -> None:
        super().__init__(message)
        self.measurements = measurements


class Geometry:
    """What turns raw measurements into eq. 14 rows: the SESC geometry (URDF, R_FOOT root,
    held joints fixed) and the FSR positions (docs/hoap3.md)."""

    def __init__(self, tree: sesc.KinematicTree) -> None:
        from robot_emu import hoap3
        from robot_emu.sensors import FsrConfig, fsr_positions_m

        self.model = sesc.Sesc(tree)  # URDF masses: the nominal prediction
        self.data = self.model.create_data()
        names = list(self.model.joint_names)
        self.q_idx = [(names.index(j), i) for i, j in enumerate(hoap3.BUS_JOINTS) if j in names]
        self.fsr_pos = (fsr_positions_m(FsrConfig(), "R"), fsr_positions_m(FsrConfig(), "L"))
        q0 = np.zeros(self.model.nq)
        sesc.forward_kinematics(self.model, self.data, q0)
        R_foot_base, _ = sesc.frame_placement(self.model, self.data, "base_link")
        self.R_ramp_foot = R_foot_base.T.copy()  # feet flat on the ramp, base upright at q = 0

    def q_model(self, q_bus: np.ndarray) -> np.ndarray:
        q = np.zeros(self.model.nq)
        for m, b in self.q_idx:
            q[m] = q_bus[b]
        return q

    def cop_root(self, q_bus: np.ndarray, fsr_n: np.ndarray) -> np.ndarray:
        """CoP (3,) of the 8 forces in the right sole frame (m); the left foot placed by the
        encoders."""
        sesc.forward_kinematics(self.model, self.data, self.q_model(q_bus))
        R_lf, p_lf = sesc.frame_placement(self.model, self.data, "L_FOOT")
        pts = np.vstack([self.fsr_pos[0], self.fsr_pos[1] @ R_lf.T + p_lf])
        f = np.asarray(fsr_n, dtype=float)
        return f @ pts / f.sum()

    def imu_rotation(self, q_bus: np.ndarray) -> np.ndarray:
        """R_root_imu (3, 3): the IMU (CHEST) frame in the root frame at the posture."""
        sesc.forward_kinematics(self.model, self.data, self.q_model(q_bus))
        return sesc.frame_placement(self.model, self.data, "CHEST")[0].copy()

    def base_rotation(self, up_root: np.ndarray) -> np.ndarray:
        """A0 (3, 3): root frame -> a gravity frame (z up) with the ramp frame's heading."""
        v = self.R_ramp_foot @ up_root
        axis = np.cross(v, [0.0, 0.0, 1.0])
        s, c = np.linalg.norm(axis), float(v[2])
        if s < 1e-12:
            return self.R_ramp_foot.copy()
        return axis_angle(axis / s, math.atan2(s, c)) @ self.R_ramp_foot


# ----------------------------------------------------------------------------- the bus node


class IdentifyNode:
    """The procedure as a controller node: answers every sensor packet with a command."""

    def __init__(self, cfg: IdentifyConfig, plan: Plan, bus, slope_source=None, progress=None):
        from controller.core import ControllerCore, CoreConfig
        from controller.law import LawConfig
        from robot_emu import HOAP3_URDF, hoap3

        self.cfg, self.plan, self.bus, self.progress = cfg, plan, bus, progress
        self.contract = canlink.load_contract(profile="fd")
        self.scales = canlink.sensor_scales(self.contract)
        self.tx, self.rx = self.contract.controller_tx(), self.contract.controller_rx()
        free = free_joints(cfg.joints)
        self.free_idx = np.array([hoap3.BUS_JOINTS.index(j) for j in free], dtype=np.intp)
        self.core = ControllerCore(
            CoreConfig(
                urdf_path=HOAP3_URDF,
                bus_joints=free,
                variant="sesc-kf" if slope_source is None else "sesc-oracle",
                law=LawConfig(posture_gain_per_s=3.0),
                fixed_posture_rad=tuple(sorted(hoap3.DEFAULT_POSTURE_RAD.items())),
                dt_s=self.contract.cycle_s,
            ),
            slope_source=slope_source,
        )
        self.q_cmd = np.array(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float)
        self.measurements: list[Measurement] = []
        self.k0: int | None = None
        self.weight_n: float | None = None
        self._frozen = False
        self._acc: dict = {}
        self._accel_lp: np.ndarray | None = None  # low-passed accelerometer (tau 0.1 s)
        self.geometry: Geometry | None = None

    def _send(self, cycle: int, state: int = 1) -> None:
        q_counts = np.rint(self.q_cmd * self.scales.counts_per_rad).astype(np.int64)
        msgs = self.tx.command(canlink.CommandPacket(cycle, q_counts, 0))
        msgs += self.tx.heartbeat(canlink.HeartbeatPacket(cycle, state, 0, 0))
        for m in msgs:
            self.bus.send(m)

    def _fail(self, message: str) -> None:
        raise ProcedureError(message, self.measurements)

    def run(self) -> list[Measurement]:
        """Serve the plan; returns the measurements (raises ProcedureError on a failure)."""
        last_rx = time.monotonic()
        while True:
            msg = self.bus.recv(timeout=0.05)
            now = time.monotonic()
            if msg is None:
                limit = (
                    self.cfg.idle_timeout_s if self.k0 is not None else self.cfg.connect_timeout_s
                )
                if now - last_rx > limit:
                    where = "before its first cycle" if self.k0 is None else "mid-procedure"
                    self._fail(f"the robot went quiet {where} (no frames for {limit:g} s)")
                continue
            ev = self.rx.feed(msg)
            if ev is None:
                continue
            last_rx = now
            if isinstance(ev, canlink.StatusPacket) and ev.fell:
                self._fail_fell("the robot fell (its status reports it)")
            if isinstance(ev, canlink.SensorPacket) and self._on_sensors(ev):
                return self.measurements

    def _fail_fell(self, why: str) -> None:
        i = len(self.measurements)
        self._fail(f"{why} during posture {i + 1} of {self.cfg.postures}; nothing identified")

    def _on_sensors(self, pkt: canlink.SensorPacket) -> bool:
        if pkt.accel_counts is None or pkt.fsr_counts is None or pkt.gyro_counts is None:
            self._fail("the robot's sensor packets lack accelerometer or FSR data (profile fd)")
        sc = self.scales
        if self.k0 is None:
            self.k0 = pkt.cycle
        k = pkt.cycle - self.k0
        q = pkt.q_counts * sc.rad_per_count
        gyro = pkt.gyro_counts * sc.gyro_radps_per_count
        accel = pkt.accel_counts * sc.accel_mps2_per_count
        fsr = pkt.fsr_counts * sc.fsr_n_per_count
        total = float(fsr.sum())
        if self.weight_n is None:
            self.weight_n = total
        elif total < 0.3 * self.weight_n:
            self._fail_fell("the robot fell (the feet lost their load)")
        if self._accel_lp is None:
            self._accel_lp = accel.copy()
        self._accel_lp += (self.contract.cycle_s / 0.1) * (accel - self._accel_lp)
        plan = self.plan
        i = min(int(np.searchsorted(plan.end, k, side="right")), len(plan.end) - 1)
        balance = k < plan.hold[i] or k >= plan.end[i]  # a tilt change or a move
        if balance and self._frozen and self.core.law is not None:
            # resume from the held posture (the law's own state drifted during the hold)
            q_reset = self.core.q_full.copy()
            q_reset[self.core.bus_idx] = self.q_cmd[self.free_idx]
            self.core.law.reset(q_reset)
            self._frozen = False
        # the estimator (external mode) runs through the holds too
        res = self.core.step(pkt.cycle, q[self.free_idx], gyro, accel)
        if balance:
            if k >= plan.move[i]:
                prev = plan.refs[i - 1] if i > 0 else plan.refs[0]
                x = min(1.0, (k - plan.move[i]) / max(1.0, 0.6 * (plan.hold[i] - plan.move[i])))
                s = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))  # minimum jerk
                ref = self.core.q_full.copy()
                ref[self.core.bus_idx] = (prev + s * (plan.refs[i] - prev))[self.free_idx]
                self.core.law.q_ref_full = ref
            self.q_cmd[self.free_idx] = res.q_cmd_rad
        else:  # hold: command frozen while the robot settles, then measured
            self._frozen = True
            if k == plan.hold[i]:
                self._acc = {"tilt0": self._accel_lp.copy(), "n": 0, "hold_accel": np.zeros(3),
                             "hold_n": 0}  # fmt: skip
            if self.cfg.external and self._tilt_moved(self._accel_lp):
                self._acc["aborted"] = True
            # Gravity from the whole hold: a body at rest at both ends of it accelerates by
            # (v_end - v_start) / T = 0 on average, and 3.5x the samples halve the noise.
            self._acc["hold_accel"] += accel
            self._acc["hold_n"] += 1
            if k >= plan.measure[i] and not self._acc.get("aborted"):
                self._accumulate(k - plan.measure[i], plan.end[i] - plan.measure[i], q, accel,
                                 fsr)  # fmt: skip
        self._send(pkt.cycle)
        if k == plan.end[i] - 1:
            self._finish(i, q)
            if self.progress is not None:
                self.progress(len(self.measurements))
            return i == len(plan.end) - 1
        return False

    def _tilt_moved(self, accel: np.ndarray) -> bool:
        a, b = self._acc["tilt0"], accel
        cosang = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
        return math.acos(min(1.0, cosang)) > TILT_DRIFT_RAD

    def _accumulate(self, j: int, n: int, q, accel, fsr) -> None:
        a = self._acc
        if j == 0:
            a.update(q=np.zeros(21), accel=np.zeros(3), fsr=np.zeros(8), halves=np.zeros((2, 8)),
                     accel_halves=np.zeros((2, 3)), n=0)  # fmt: skip
        h = 0 if j < n // 2 else 1
        a["q"] += q
        a["accel"] += accel
        a["fsr"] += fsr
        a["halves"][h] += fsr
        a["accel_halves"][h] += accel
        a["n"] += 1

    def _finish(self, i: int, q_last: np.ndarray) -> None:
        a, plan = self._acc, self.plan
        if self.geometry is None:
            self.geometry = Geometry(identification_tree(free_joints(self.cfg.joints))[0])
        if a.get("aborted") or a.get("n", 0) == 0:
            m = Measurement(i, int(plan.group[i]), q_last.copy(), np.full(3, np.nan),
                            np.full(8, np.nan), math.inf, math.inf, False)  # fmt: skip
        else:
            n = a["n"]
            q, accel, fsr = a["q"] / n, a["accel"] / n, a["fsr"] / n
            if not self.cfg.external:  # the ramp held still through the hold
                accel = a["hold_accel"] / a["hold_n"]
            geo = self.geometry
            c1 = geo.cop_root(q, a["halves"][0])
            c2 = geo.cop_root(q, a["halves"][1])
            drift = float(np.linalg.norm(c1 - c2))
            t1, t2 = a["accel_halves"]
            cosang = float(t1 @ t2 / np.linalg.norm(t1) / np.linalg.norm(t2))
            tilt_drift = math.acos(min(1.0, cosang))
            m = Measurement(i, int(plan.group[i]), q, accel, fsr, drift, tilt_drift,
                            drift <= STATIC_DRIFT_M)  # fmt: skip
        self.measurements.append(m)


# ----------------------------------------------------------------------------- the solution


_OFFSET_SCALE = 1e-3


def gravity_directions(
    geo: Geometry, ms: list[Measurement], stance: list, level_stance
) -> tuple[np.ndarray, np.ndarray]:
    """Up directions (m, 3) in the root frame and the accelerometer offset (3,) m/s^2.

    Postures that share a stance (the soles on the same ramp pose: a tilt group of the plan)
    share one gravity vector in the root frame; each reading is a_i = R_imu_root(q_i) v + o.
    On the level stance v = s u0 with u0 the ramp normal (the soles on level ground). All of
    it is linear in (o, s, v per stance): one least-squares solve. The offset o is estimated
    when the data separate it from the gravity vectors (a level stance, or a stance whose
    postures turn the chest); what they do not separate is left out of it.
    """
    u0 = geo.R_ramp_foot.T @ np.array([0.0, 0.0, 1.0])
    others = sorted({s for s in stance if s != level_stance}, key=str)
    has_level = level_stance in stance
    col = {s: (4 if has_level else 3) + 3 * j for j, s in enumerate(others)}
    n_unk = (4 if has_level else 3) + 3 * len(others)
    A = np.zeros((3 * len(ms), n_unk))
    b = np.zeros(3 * len(ms))
    for i, (m, st) in enumerate(zip(ms, stance, strict=True)):
        M = geo.imu_rotation(m.q_rad).T  # root -> IMU
        rows = slice(3 * i, 3 * i + 3)
        A[rows, 0:3] = _OFFSET_SCALE * np.eye(3)
        if st == level_stance:
            A[rows, 3] = M @ u0
        else:
            A[rows, col[st] : col[st] + 3] = M
        b[rows] = m.accel_mps2
    # Minimum norm with the offset columns scaled down: what the data do not separate (the
    # offset along a stance's gravity; all of it without a level stance or chest motion) goes
    # to the gravity vectors, not to the offset.
    x = np.linalg.lstsq(A, b, rcond=1e-12)[0]
    x[:3] *= _OFFSET_SCALE
    ups = []
    for st in stance:
        if st == level_stance:
            ups.append(u0)
        else:
            v = x[col[st] : col[st] + 3]
            ups.append(v / np.linalg.norm(v))
    return np.array(ups), x[:3]


def equations(geo: Geometry, ms: list[Measurement], ups: np.ndarray):
    """(q (m, n) model order, A0 (m, 3, 3), measured projections (m, 2) m) of eq. 14."""
    q = np.array([geo.q_model(m.q_rad) for m in ms])
    rots = np.array([geo.base_rotation(u) for u in ups])
    proj = np.array(
        [(A @ geo.cop_root(m.q_rad, m.fsr_n))[:2] for m, A in zip(ms, rots, strict=True)]
    )
    return q, rots, proj


def minimum_postures(free: tuple[str, ...]) -> tuple[int, int, int]:
    """(training postures needed, identifiable combinations, bodies) of a joint selection."""
    from sesc.identify import generic_rank

    model = sesc.Sesc(identification_tree(free)[0])
    g = generic_rank(model)
    return math.ceil(g / 2), g, model.nb


def n_heldout(n: int, fraction: float) -> int:
    return max(2, int(round(fraction * n)))


def solve(cfg: IdentifyConfig, ms: list[Measurement], level_postures: int = 0) -> dict:
    """Identify from the measurements; returns the summary (and private '_' entries).

    Orchestrated: the postures of a tilt group share a stance, group 0 is level. External:
    each posture is its own stance; the first ``level_postures`` stand on level ground."""
    free = free_joints(cfg.joints)
    tree, held = identification_tree(free)
    geo = Geometry(tree)
    usable = [m for m in ms if m.static]
    rejected = [m.index for m in ms if not m.static]
    if len(usable) < 4:
        raise UserError(
            f"too few static postures: {len(usable)} of {len(ms)} settled (CoP drift <= "
            f"{STATIC_DRIFT_M * 1e3:g} mm); lengthen --settle or hold the ramp still"
        )
    if cfg.external:
        stance = ["level" if m.index < level_postures else m.index for m in usable]
    else:
        stance = [m.group for m in usable]
    level_stance = "level" if cfg.external else 0
    ups, offset = gravity_directions(geo, usable, stance, level_stance)
    n_level = sum(1 for st in stance if st == level_stance)
    q, rots, proj = equations(geo, usable, ups)
    spread = max(math.degrees(math.acos(min(1.0, float(a @ b)))) for a in ups for b in ups)
    if spread < 1.0:
        raise UserError(
            f"no tilt: the base's gravity direction varied by {spread:.2f} deg over the "
            "postures (the vertical components are unobservable); tilt the ramp by a few "
            "degrees between postures (--tilt-deg, or a moving ramp with --external)"
        )
    need, g_rank, nb = minimum_postures(free)
    h = n_heldout(len(usable), cfg.heldout_fraction)
    order = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(0x4E,))).permutation(
        len(usable)
    )
    held_i, train_i = np.sort(order[:h]), np.sort(order[h:])
    if len(train_i) < need:
        raise UserError(
            f"too few postures: {len(train_i)} for training ({len(usable)} static, {h} held "
            f"out); the identification needs at least {need} ({g_rank} identifiable "
            f"combinations, 2 equations per posture), about {math.ceil(1.5 * nb)} with noise"
        )
    try:
        if cfg.prior == "urdf":
            ident = sesc.identify(geo.model, q[train_i], rots[train_i], proj[train_i],
                                  prior=geo.model, rcond=cfg.rcond)  # fmt: skip
        else:
            ident = sesc.identify(geo.model, q[train_i], rots[train_i], proj[train_i])
    except sesc.IdentificationError as exc:
        raise UserError(str(exc)) from None

    def errors(model: sesc.Sesc, idx: np.ndarray) -> np.ndarray:
        pred = model.com(q[idx], base_rotation=rots[idx])[:, :2]
        return np.linalg.norm(pred - proj[idx], axis=1)

    e_id, e_urdf = errors(ident.model, held_i), errors(geo.model, held_i)
    e_id_train, e_urdf_train = errors(ident.model, train_i), errors(geo.model, train_i)

    def mm(x: np.ndarray, how: str) -> float:
        v = np.sqrt(np.mean(x**2)) if how == "rms" else np.max(x)
        return round(float(v) * 1e3, 4)

    return {
        "postures": len(usable),
        "measured": len(ms),
        "rejected": rejected,
        "n_train": int(len(train_i)),
        "n_heldout": int(h),
        "rank": int(ident.rank),
        "rank_used": int(ident.rank_used),
        "prior": cfg.prior,
        "generic_rank": int(ident.generic_rank),
        "n_unknowns": int(ident.n_unknowns),
        "condition_number": float(ident.condition_number),
        "residual_rms_mm": round(ident.residual_rms_m * 1e3, 4),
        "heldout_rms_mm": mm(e_id, "rms"),
        "heldout_max_mm": mm(e_id, "max"),
        "urdf_heldout_rms_mm": mm(e_urdf, "rms"),
        "urdf_heldout_max_mm": mm(e_urdf, "max"),
        "train_rms_mm": mm(e_id_train, "rms"),
        "urdf_train_rms_mm": mm(e_urdf_train, "rms"),
        "tilt_spread_deg": round(spread, 3),
        "accel_offset_mps2": offset.round(5).tolist(),
        "level_postures": n_level,
        "_ident": ident,
        "_held": held,
        "_urdf_model": geo.model,
        "_heldout_index": [usable[i].index for i in held_i],
        "_errors_mm": (e_id * 1e3, e_urdf * 1e3),
    }


# ----------------------------------------------------------------------------- orchestration


def validate(cfg: IdentifyConfig) -> None:
    """One-line UserError for anything the procedure would choke on, before it starts."""
    from hil.runner import MODEL_ERROR_KEYS, RunConfig
    from hil.runner import validate as validate_run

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
    from hil.runner import RunConfig, _emulator_main, node_configs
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
                target=_emulator_main,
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
    from hil.identify_plot import plot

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
