"""HOAP-3 sensor models: encoders, chest gyro, chest accelerometer, foot FSRs.

Each model is a small object with ``sample(true_value, dt_s) -> raw counts`` (numpy int64 array)
and ``to_si(counts)``; the world feeds it true values every cycle. Each has its own
numpy Generator (spawned from the world seed via SeedSequence) so that fault-injection wrappers
can wrap one model without changing the random streams of the others. A figure set to 0 turns
that effect off.

Frames: the IMU frame is the CHEST link frame (x forward, y left, z up along the trunk at
q = 0), origin at IMU_POS_CHEST_M [EST].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robot_emu import hoap3

G_MPS2 = 9.80665
DEG = math.pi / 180.0
IMU_POS_CHEST_M: tuple[float, float, float] = (-0.035, 0.0, 0.09)  # [EST] from the waist axis


def _lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Discrete first-order low-pass coefficient (exact for a step); 1.0 = no filtering."""
    if cutoff_hz <= 0.0:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


def _check_nonneg(obj: object, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"{type(obj).__name__}.{n}={v!r}: accepted finite >= 0")


@dataclass(frozen=True)
class EncoderConfig:
    """Relative encoders, zero at q = 0: counts = round(q * counts_per_rad) (+ noise)."""

    counts_per_rad: float = hoap3.COUNTS_PER_RAD
    noise_counts: float = 0.0  # white noise RMS per sample (counts)

    def __post_init__(self) -> None:
        _check_nonneg(self, "noise_counts")
        if not self.counts_per_rad > 0:
            raise ValueError(f"EncoderConfig.counts_per_rad={self.counts_per_rad!r}: > 0")


@dataclass(frozen=True)
class GyroConfig:
    """Chest rate gyro, 3 axes, IMU frame. Pipeline: scale error -> turn-on bias + bias random
    walk -> first-order low-pass -> white noise -> quantise -> saturate."""

    scale_sigma: float = 0.005  # relative, per axis, drawn at turn-on
    bias_sigma_radps: float = 0.5 * DEG  # turn-on bias, per axis
    bias_rw_radps_sqrt_s: float = 2e-5  # bias random walk density
    cutoff_hz: float = 10.0
    noise_counts: float = 1.5  # white noise RMS per sample
    radps_per_count: float = 0.198 * DEG
    saturation_counts: int = 505  # +-100 deg/s

    def __post_init__(self) -> None:
        _check_nonneg(
            self,
            "scale_sigma",
            "bias_sigma_radps",
            "bias_rw_radps_sqrt_s",
            "cutoff_hz",
            "noise_counts",
        )
        if not self.radps_per_count > 0 or self.saturation_counts < 1:
            raise ValueError("GyroConfig: radps_per_count > 0 and saturation_counts >= 1")


@dataclass(frozen=True)
class AccelConfig:
    """Chest accelerometer, specific force (a - g) in the IMU frame. Pipeline: + offset ->
    first-order low-pass -> white noise -> quantise -> saturate.

    offset_sigma_mps2 default 2 mg assumes a calibrated unit; raw MEMS offsets reach 50 mg
    (about 2.9 deg of apparent tilt).
    """

    offset_sigma_mps2: float = 0.002 * G_MPS2
    cutoff_hz: float = 125.0
    noise_counts: float = 1.0
    mps2_per_count: float = 0.0127 * G_MPS2
    saturation_counts: int = 299  # round(3.8 g / 0.0127 g)

    def __post_init__(self) -> None:
        _check_nonneg(self, "offset_sigma_mps2", "cutoff_hz", "noise_counts")
        if not self.mps2_per_count > 0 or self.saturation_counts < 1:
            raise ValueError("AccelConfig: mps2_per_count > 0 and saturation_counts >= 1")


@dataclass(frozen=True)
class FsrConfig:
    """Foot force sensors (4 per foot, calibrated to newtons), no negative values.

    Positions in the foot frame are given as fore-aft offsets from the ankle and an inset from
    each sole edge. Default: the four corners of the sole plate (ankle +68 / -40 mm, inset 0),
    which is where the emulator's sole box touches the platform, so the CoP of the 8 forces is
    the true CoP (docs/hoap3.md). The real HOAP-3 pads sit at +55.5 / -27.5 mm with a 13 mm
    inset [DER]; with those, a foot whose own CoP leaves the sensor rectangle would need a
    negative (pulling) sensor, which is clipped to 0 and biases that CoP.
    """

    noise_sigma_n: float = 0.05
    n_per_count: float = 0.01  # [EST] bus resolution
    front_from_ankle_m: float = 0.068
    rear_from_ankle_m: float = -0.040
    edge_inset_m: float = 0.0
    saturation_counts: int = 65535  # unsigned 16 bit [EST]

    def __post_init__(self) -> None:
        _check_nonneg(self, "noise_sigma_n", "edge_inset_m")
        if not self.n_per_count > 0:
            raise ValueError(f"FsrConfig.n_per_count={self.n_per_count!r}: accepted > 0")
        if not self.front_from_ankle_m > self.rear_from_ankle_m:
            raise ValueError(
                f"FsrConfig: front_from_ankle_m={self.front_from_ankle_m!r} must be > "
                f"rear_from_ankle_m={self.rear_from_ankle_m!r}"
            )
        if not self.edge_inset_m < hoap3.SOLE_WIDTH_M / 2:
            raise ValueError(
                f"FsrConfig.edge_inset_m={self.edge_inset_m!r}: accepted 0 <= m < "
                f"{hoap3.SOLE_WIDTH_M / 2} (half the sole width)"
            )


@dataclass(frozen=True)
class SensorConfig:
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    gyro: GyroConfig = field(default_factory=GyroConfig)
    accel: AccelConfig = field(default_factory=AccelConfig)
    fsr: FsrConfig = field(default_factory=FsrConfig)


class Encoders:
    """21 relative encoders (bus order)."""

    def __init__(self, config: EncoderConfig, rng: np.random.Generator) -> None:
        self.config, self.rng = config, rng

    def sample(self, q_rad: np.ndarray, dt_s: float) -> np.ndarray:
        c = np.asarray(q_rad, dtype=float) * self.config.counts_per_rad
        if self.config.noise_counts > 0:
            c = c + self.rng.normal(0.0, self.config.noise_counts, c.shape)
        return np.rint(c).astype(np.int64)

    def to_si(self, counts: np.ndarray) -> np.ndarray:
        return np.asarray(counts, dtype=float) / self.config.counts_per_rad


class _NormalStream:
    """Standard normal draws in blocks (one Generator call per _BLOCK samples), rows as lists.

    Deterministic for a given Generator; numpy call overhead per sample would dominate here.
    """

    _BLOCK = 512

    def __init__(self, rng: np.random.Generator, width: int) -> None:
        self.rng, self.width = rng, width
        self._rows: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._rows):
            self._rows = self.rng.standard_normal((self._BLOCK, self.width)).tolist()
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row


def _round_sat(x: float, sat: int) -> int:
    c = round(x)  # round half to even, like numpy.rint
    return sat if c > sat else -sat if c < -sat else c


class Gyro:
    """3-axis rate gyro. State: scale (3,), bias (3,) rad/s, low-pass state (3,) rad/s."""

    def __init__(self, config: GyroConfig, rng: np.random.Generator) -> None:
        self.config, self.rng = config, rng
        self.scale = 1.0 + rng.normal(0.0, 1.0, 3) * config.scale_sigma
        self.turn_on_bias_radps = rng.normal(0.0, 1.0, 3) * config.bias_sigma_radps
        self._bias = self.turn_on_bias_radps.tolist()
        self._scale = self.scale.tolist()
        self._y = [0.0, 0.0, 0.0]
        self._noise = _NormalStream(rng, 6)  # 3 bias-walk steps, 3 white-noise samples
        self._alpha_dt = (None, 1.0)

    @property
    def bias_radps(self) -> np.ndarray:
        """Current bias (turn-on + random walk), rad/s, IMU frame."""
        return np.array(self._bias)

    def reset(self, true_radps) -> None:
        """Set the filter state as if the input had been constant for a long time."""
        self._y = [self._scale[i] * float(true_radps[i]) + self._bias[i] for i in range(3)]

    def sample(self, true_radps, dt_s: float) -> np.ndarray:
        """True angular velocity (3,) rad/s in the IMU frame -> counts (3,) int64."""
        c = self.config
        if self._alpha_dt[0] != dt_s:
            self._alpha_dt = (dt_s, _lowpass_alpha(c.cutoff_hz, dt_s))
        alpha = self._alpha_dt[1]
        n = self._noise.next()
        rw = c.bias_rw_radps_sqrt_s * math.sqrt(dt_s)
        bias, y, scale = self._bias, self._y, self._scale
        q, sigma, sat = c.radps_per_count, c.noise_counts, c.saturation_counts
        out = [0, 0, 0]
        for i in range(3):
            bias[i] += rw * n[i]
            x = scale[i] * float(true_radps[i]) + bias[i]
            y[i] += alpha * (x - y[i])
            out[i] = _round_sat(y[i] / q + sigma * n[3 + i], sat)
        return np.array(out, dtype=np.int64)

    def to_si(self, counts: np.ndarray) -> np.ndarray:
        return np.asarray(counts, dtype=float) * self.config.radps_per_count


class Accelerometer:
    """3-axis accelerometer (specific force, m/s^2, IMU frame)."""

    def __init__(self, config: AccelConfig, rng: np.random.Generator) -> None:
        self.config, self.rng = config, rng
        self.offset_mps2 = rng.normal(0.0, 1.0, 3) * config.offset_sigma_mps2
        self._off = self.offset_mps2.tolist()
        self._y = [0.0, 0.0, 0.0]
        self._noise = _NormalStream(rng, 3)
        self._alpha_dt = (None, 1.0)

    def reset(self, true_mps2) -> None:
        self._y = [float(true_mps2[i]) + self._off[i] for i in range(3)]

    def sample(self, true_mps2, dt_s: float) -> np.ndarray:
        """True specific force (3,) m/s^2 in the IMU frame -> counts (3,) int64."""
        c = self.config
        if self._alpha_dt[0] != dt_s:
            self._alpha_dt = (dt_s, _lowpass_alpha(c.cutoff_hz, dt_s))
        alpha = self._alpha_dt[1]
        n = self._noise.next()
        y, off = self._y, self._off
        q, sigma, sat = c.mps2_per_count, c.noise_counts, c.saturation_counts
        out = [0, 0, 0]
        for i in range(3):
            y[i] += alpha * (float(true_mps2[i]) + off[i] - y[i])
            out[i] = _round_sat(y[i] / q + sigma * n[i], sat)
        return np.array(out, dtype=np.int64)

    def to_si(self, counts: np.ndarray) -> np.ndarray:
        return np.asarray(counts, dtype=float) * self.config.mps2_per_count


class FootForceSensors:
    """8 FSRs: R foot (front-outer, front-inner, rear-outer, rear-inner), then L foot likewise.

    ``distribute`` turns contact points (foot frame) and normal forces into the 8 true sensor
    forces; ``sample`` adds noise, clips at 0 and quantises. ``positions_m`` gives the sensor
    positions (foot frame), from which the CoP of the forces is the true CoP of the contacts.
    """

    def __init__(self, config: FsrConfig, rng: np.random.Generator) -> None:
        self.config, self.rng = config, rng
        # Foot frame: x = sole normal, y = lateral (world -y at q = 0), z = forward. The foot
        # frame origin is 0.014 m forward of the ankle.
        self.front_m = config.front_from_ankle_m - 0.014
        self.rear_m = config.rear_from_ankle_m - 0.014
        inner_edge, outer_edge = 0.0315, 0.0415  # ankle to sole edges; foot origin 5 mm out
        # lateral coordinate (foot y) of outer/inner rows; right foot outer = world -y = foot +y
        out_r = outer_edge - 0.005 - config.edge_inset_m
        in_r = -(inner_edge + 0.005 - config.edge_inset_m)
        self.lateral_m = {"R": (out_r, in_r), "L": (-out_r, -in_r)}  # (outer, inner)
        self._noise = _NormalStream(rng, 8)

    def positions_m(self, side: str) -> np.ndarray:
        """(4, 3) sensor positions of foot ``side`` ("R" or "L") in its foot frame (m), in
        sensor order: front-outer, front-inner, rear-outer, rear-inner (on the sole, x = 0)."""
        out_y, in_y = self.lateral_m[side]
        f, r = self.front_m, self.rear_m
        return np.array([[0.0, out_y, f], [0.0, in_y, f], [0.0, out_y, r], [0.0, in_y, r]])

    def distribute(self, side: str, points_foot_m, normal_n) -> list[float]:
        """Linear (bilinear, not clamped) split of contact normal forces onto the 4 sensors of
        one foot: each point's force goes to the sensors with weights that sum to 1 and whose
        centroid is the point, so the sum and the moments (the CoP) are preserved exactly.

        points_foot_m: k contact points (x, y, z) in the foot frame; normal_n: k forces, N >= 0.
        A point outside the sensor rectangle gives some sensor a negative share (a pulling
        sensor); ``sample`` clips the reading at 0. With the default positions (the sole
        corners) every sole point is inside. Returns 4 forces (N): front-outer, front-inner,
        rear-outer, rear-inner. (Pure Python: k <= 4 points per foot.)
        """
        out_y, in_y = self.lateral_m[side]
        rear, span_u, span_v = self.rear_m, self.front_m - self.rear_m, out_y - in_y
        fo = fi = ro = ri = 0.0
        for (_, y, z), f in zip(points_foot_m, normal_n, strict=True):
            u = (z - rear) / span_u  # 1 = front row
            v = (y - in_y) / span_v  # 1 = outer row
            fo += f * u * v
            fi += f * u * (1.0 - v)
            ro += f * (1.0 - u) * v
            ri += f * (1.0 - u) * (1.0 - v)
        return [fo, fi, ro, ri]

    def sample(self, true_n, dt_s: float) -> np.ndarray:
        """True sensor forces (8,) N -> counts (8,) int64, never negative."""
        c = self.config
        n = self._noise.next()
        sigma, q, sat = c.noise_sigma_n, c.n_per_count, c.saturation_counts
        out = [0] * 8
        for i in range(8):
            k = round((float(true_n[i]) + sigma * n[i]) / q)
            out[i] = 0 if k < 0 else sat if k > sat else k
        return np.array(out, dtype=np.int64)

    def to_si(self, counts: np.ndarray) -> np.ndarray:
        return np.asarray(counts, dtype=float) * self.config.n_per_count


class SensorReadings:
    """One sample of every sensor: raw counts (ints, what goes on the bus) and SI values.

    encoder_counts (21,) bus order; gyro_counts (3,), accel_counts (3,) IMU frame;
    fsr_counts (8,) R foot (front-outer, front-inner, rear-outer, rear-inner) then L foot.
    SI: joint_pos_rad (21,), gyro_radps (3,), accel_mps2 (3,) specific force, fsr_n (8,): each
    converted by its model's ``to_si`` on first access (the device node only sends counts).
    Read-only; FIELDS lists the public fields.
    """

    FIELDS = (
        "t_s",
        "encoder_counts",
        "gyro_counts",
        "accel_counts",
        "fsr_counts",
        "joint_pos_rad",
        "gyro_radps",
        "accel_mps2",
        "fsr_n",
    )
    __slots__ = (
        "t_s",
        "encoder_counts",
        "gyro_counts",
        "accel_counts",
        "fsr_counts",
        "_suite",
        "_si",
    )

    def __init__(self, t_s, encoder_counts, gyro_counts, accel_counts, fsr_counts, suite) -> None:
        setattr_ = object.__setattr__
        setattr_(self, "t_s", t_s)
        setattr_(self, "encoder_counts", encoder_counts)
        setattr_(self, "gyro_counts", gyro_counts)
        setattr_(self, "accel_counts", accel_counts)
        setattr_(self, "fsr_counts", fsr_counts)
        setattr_(self, "_suite", suite)
        setattr_(self, "_si", {})

    def __setattr__(self, name: str, value) -> None:
        raise AttributeError(f"SensorReadings is read-only ({name})")

    def __reduce__(self):
        counts = (self.encoder_counts, self.gyro_counts, self.accel_counts, self.fsr_counts)
        return (SensorReadings, (self.t_s, *counts, self._suite))

    def _to_si(self, name: str, model: str, counts: np.ndarray) -> np.ndarray:
        v = self._si.get(name)
        if v is None:
            v = self._si[name] = getattr(self._suite, model).to_si(counts)
        return v

    @property
    def joint_pos_rad(self) -> np.ndarray:
        return self._to_si("q", "encoders", self.encoder_counts)

    @property
    def gyro_radps(self) -> np.ndarray:
        return self._to_si("gyro", "gyro", self.gyro_counts)

    @property
    def accel_mps2(self) -> np.ndarray:
        return self._to_si("accel", "accel", self.accel_counts)

    @property
    def fsr_n(self) -> np.ndarray:
        return self._to_si("fsr", "fsr", self.fsr_counts)

    def __repr__(self) -> str:
        return (
            f"SensorReadings(t_s={self.t_s!r}, encoder_counts={self.encoder_counts!r}, "
            f"gyro_counts={self.gyro_counts!r}, accel_counts={self.accel_counts!r}, "
            f"fsr_counts={self.fsr_counts!r})"
        )


class SensorSuite:
    """All sensor models of the robot, seeded from one SeedSequence."""

    def __init__(self, config: SensorConfig, seed_seq: np.random.SeedSequence) -> None:
        rngs = [np.random.Generator(np.random.PCG64(s)) for s in seed_seq.spawn(4)]
        self.config = config
        self.encoders = Encoders(config.encoder, rngs[0])
        self.gyro = Gyro(config.gyro, rngs[1])
        self.accel = Accelerometer(config.accel, rngs[2])
        self.fsr = FootForceSensors(config.fsr, rngs[3])

    def sample(
        self,
        t_s: float,
        q_bus_rad: np.ndarray,
        omega_imu_radps: np.ndarray,
        specific_force_imu_mps2: np.ndarray,
        fsr_true_n: np.ndarray,
        dt_s: float,
    ) -> SensorReadings:
        return SensorReadings(
            t_s,
            self.encoders.sample(q_bus_rad, dt_s),
            self.gyro.sample(omega_imu_radps, dt_s),
            self.accel.sample(specific_force_imu_mps2, dt_s),
            self.fsr.sample(fsr_true_n, dt_s),
            self,
        )
