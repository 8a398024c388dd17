"""The procedure as a controller node on the bus, and what it measures per posture."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

import canlink
from hil.errors import UserError
from hil.identify.config import (
    STATIC_DRIFT_M,
    TILT_DRIFT_RAD,
    IdentifyConfig,
    free_joints,
    identification_tree,
)
from hil.identify.geometry import Geometry
from hil.identify.plan import Plan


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
        """JSON-safe (a rejected posture's missing values are null)."""
        return {
            "index": self.index,
            "group": self.group,
            "q_rad": _json_list(self.q_rad),
            "accel_mps2": _json_list(self.accel_mps2),
            "fsr_n": _json_list(self.fsr_n),
            "drift_m": _json_float(self.drift_m),
            "tilt_drift_rad": _json_float(self.tilt_drift_rad),
            "static": self.static,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Measurement:
        def arr(v) -> np.ndarray:
            return np.array([np.nan if x is None else x for x in v], dtype=float)

        def num(v) -> float:
            return math.inf if v is None else float(v)

        return cls(
            int(d["index"]), int(d["group"]), arr(d["q_rad"]), arr(d["accel_mps2"]),
            arr(d["fsr_n"]), num(d["drift_m"]), num(d["tilt_drift_rad"]), bool(d["static"]),
        )  # fmt: skip


def _json_float(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _json_list(a: np.ndarray) -> list:
    return [_json_float(float(x)) for x in a]


class ProcedureError(UserError):
    """The procedure stopped early; ``measurements`` holds what was measured."""

    def __init__(self, message: str, measurements: list[Measurement]) -> None:
        super().__init__(message)
        self.measurements = measurements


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
