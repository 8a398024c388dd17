"""Device-side servo command handling for the 21 bus joints (clamp, reject, timeout hold).

The joints themselves are simulated in robot_emu/world.py as torque-limited position servos
(force limit = peak torque x torque_scale by default; ServoConfig.torque_limit), in one of three
ways (ServoConfig.mode):

- "hybrid" (default): PyBullet POSITION_CONTROL motors on the 13 leg and waist joints, explicit
  PD (tau = kp (q_t - q) - kd qd, saturated, applied with TORQUE_CONTROL) on the 8 arm joints
  and the 7 hobby servos.
- "position": PyBullet motors on all 28 joints.  - "pd": explicit PD on all 28 joints.

Why: a PyBullet motor is an implicit constraint row solved with the contacts, so it is stiff and
well damped at 1 ms, but it costs about 5 us per joint per step here. An explicit PD costs a few
us for all joints, but its gains are capped by the explicit-integration stability limits
kp <= 0.5 I/dt^2, kd <= 0.5 I/dt (I: the joint's effective inertia from the floating-base mass
matrix at the default posture: ~1e-3 kg m^2 at the ankles). In stance the leg joints move the
whole body (~0.6 kg m^2 about the ankles), so the capped kd leaves a 2 Hz body sway with a
damping ratio below 0.1 (measured: +-0.03 rad/s trunk rate after 3 s in "pd" mode, 0.0006 rad/s
in "hybrid"). The arms and hobby servos only move their own light links, where the PD is fine
as long as its caps follow the arm's posture (robot_emu/world.py recomputes them as it moves).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_emu import _kernels as _k
from robot_emu import hoap3


@dataclass(frozen=True)
class ServoConfig:
    """Servo settings.

    timeout_s: no valid command for this long -> hold (s).
    cycle_s: duration of one bus cycle; ``command(..., cycle)`` arrives at cycle * cycle_s (s).
    hold_mode: "last_target" (hold the last valid target, default) or "measured" (hold the
        posture measured at the moment of the timeout; needs ``tick(t, q_measured_rad)``).
    mode: "hybrid" (default: PyBullet motors on the 13 leg and waist joints, explicit PD on
        the arms and hobby servos), "position" (PyBullet motors on all 28) or "pd" (explicit PD
        on all 28: cheapest, but the stance is under-damped, see the module doc).
    kp_nm_per_rad, kd_nms_per_rad: PD gains (mode "pd") before the per-joint stability cap.
    position_gain, velocity_gain: PyBullet POSITION_CONTROL gains (mode "position").
    torque_limit: "peak" (default) or "continuous": which of the facts' torque pair limits the
        motor force. With the continuous figures (1.5-2 N m) the bent-knee stance already uses
        75-90 % of the knee and waist torque at rest and the knees buckle once the ramp moves;
        the peak figures are what the servo amplifiers deliver, the continuous ones are the
        thermal rating (not modelled).
    torque_scale: multiplies the chosen torque limits (1.0 = as stated).
    """

    timeout_s: float = 0.020
    cycle_s: float = 0.001
    hold_mode: str = "last_target"
    mode: str = "hybrid"
    kp_nm_per_rad: float = 100.0
    kd_nms_per_rad: float = 1.0
    position_gain: float = 0.3
    velocity_gain: float = 1.0
    torque_limit: str = "peak"
    torque_scale: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"ServoConfig.timeout_s={self.timeout_s!r}: accepted > 0 s")
        if not (math.isfinite(self.cycle_s) and self.cycle_s > 0):
            raise ValueError(f"ServoConfig.cycle_s={self.cycle_s!r}: accepted > 0 s")
        if self.hold_mode not in ("last_target", "measured"):
            raise ValueError(
                f"ServoConfig.hold_mode={self.hold_mode!r}: accepted 'last_target', 'measured'"
            )
        if self.torque_limit not in ("peak", "continuous"):
            raise ValueError(
                f"ServoConfig.torque_limit={self.torque_limit!r}: accepted 'peak', 'continuous'"
            )
        if self.mode not in ("hybrid", "pd", "position"):
            raise ValueError(f"ServoConfig.mode={self.mode!r}: accepted 'hybrid', 'position', 'pd'")
        for name in (
            "kp_nm_per_rad",
            "kd_nms_per_rad",
            "position_gain",
            "velocity_gain",
            "torque_scale",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"ServoConfig.{name}={v!r}: accepted finite >= 0")


@dataclass(frozen=True)
class CommandResult:
    """Outcome of one command: accepted (bool), joints clamped in it, reason if rejected."""

    accepted: bool
    clamped: int
    reason: str = ""


class ServoBank:
    """Command handling of the 21 bus servos (Fujitsu ID order, robot_emu.hoap3.BUS_JOINTS).

    Counters: ``clamped`` (joint values clamped to limits, summed over commands), ``rejected``
    (commands refused: wrong length, NaN/inf), ``timeouts`` (entries into hold). ``hold`` is True
    while no valid command arrived for timeout_s.
    """

    def __init__(
        self,
        config: ServoConfig | None = None,
        initial_target_rad: np.ndarray | None = None,
    ) -> None:
        self.config = config or ServoConfig()
        self.lower_rad = hoap3.BUS_LOWER_RAD
        self.upper_rad = hoap3.BUS_UPPER_RAD
        init = hoap3.DEFAULT_POSTURE_BUS_RAD if initial_target_rad is None else initial_target_rad
        init = np.asarray(init, dtype=float)
        if init.shape != (hoap3.N_BUS,) or not np.all(np.isfinite(init)):
            raise ValueError(f"initial_target_rad: accepted {hoap3.N_BUS} finite values (rad)")
        self._target = np.clip(init, self.lower_rad, self.upper_rad)
        self._hold_target = self._target.copy()
        self._last_valid_t_s = 0.0
        self.hold = False
        self.clamped = 0
        self.rejected = 0
        self.timeouts = 0

    @property
    def target_rad(self) -> np.ndarray:
        """Last valid (clamped) target, rad (copy)."""
        return self._target.copy()

    def command(self, q_target_rad: np.ndarray, cycle: int) -> CommandResult:
        """Accept a 21-joint target (rad) arriving in bus cycle ``cycle``.

        Wrong length or non-finite values: rejected, last target kept. Values outside the joint
        limits: clamped (counted per joint). A valid command ends a hold.
        """
        q = np.asarray(q_target_rad, dtype=float)
        if q.shape != (hoap3.N_BUS,):
            self.rejected += 1
            return CommandResult(False, 0, f"expected {hoap3.N_BUS} values, got shape {q.shape}")
        if not np.isfinite(q).all():
            self.rejected += 1
            return CommandResult(False, 0, "non-finite value (NaN or inf)")
        clipped = np.minimum(np.maximum(q, self.lower_rad), self.upper_rad)  # np.clip, cheaper
        n = int(np.count_nonzero(clipped != q))
        self.clamped += n
        self._target = clipped
        self._last_valid_t_s = cycle * self.config.cycle_s
        self.hold = False
        return CommandResult(True, n)

    def command_counts(
        self,
        q_counts: np.ndarray,
        bus_idx: np.ndarray,
        counts_per_rad: float,
        base_rad: np.ndarray,
        cycle: int,
    ) -> int:
        """``command`` of a bus command in one compiled call: the 21-joint target is
        ``base_rad`` with joints ``bus_idx`` at ``q_counts / counts_per_rad`` (always finite).
        Returns the number of joint values clamped (as ``command(...).clamped``)."""
        target = np.empty(hoap3.N_BUS)
        n = _k.command_targets(
            np.asarray(q_counts, dtype=np.int64),
            bus_idx,
            counts_per_rad,
            base_rad,
            self.lower_rad,
            self.upper_rad,
            target,
        )
        self.clamped += n
        self._target = target
        self._last_valid_t_s = cycle * self.config.cycle_s
        self.hold = False
        return n

    def tick(self, t_s: float, q_measured_rad: np.ndarray | None = None) -> np.ndarray:
        """Targets (21,) rad to apply at time t_s; enters hold after timeout_s without commands.

        In hold, returns the held posture: the last valid target (hold_mode "last_target") or
        the measured posture at the moment of the timeout (hold_mode "measured", clamped).
        """
        if not self.hold and t_s - self._last_valid_t_s > self.config.timeout_s + 1e-12:
            self.hold = True
            self.timeouts += 1
            if self.config.hold_mode == "measured" and q_measured_rad is not None:
                q = np.asarray(q_measured_rad, dtype=float)
                self._hold_target = np.clip(q, self.lower_rad, self.upper_rad)
            else:
                self._hold_target = self._target.copy()
        return self._hold_target.copy() if self.hold else self._target.copy()
