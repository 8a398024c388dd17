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

from robot_emu import _kernels as _k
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
    """Standard normal draws in blocks (one Generator call per _BLOCK samples).

    Deterministic for a given Generator, whatever the block size (the Generator fills blocks
    in order). Rows as lists for the Python models (numpy call overhead per sample would
    dominate there), as array rows for the compiled path; small blocks keep each refill short
    (no stall in a 1 kHz loop).
    """

    _BLOCK = 64

    def __init__(self, rng: np.random.Generator, width: int) -> None:
        self.rng, self.width = rng, width
        self._block = np.zeros((0, width))
        self._rows: list[list[float]] | None = None
        self._i = 0

    def _refill(self) -> None:
        self._block = self.rng.standard_normal((self._BLOCK, self.width))
        self._rows = None
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._block):
            self._refill()
        if self._rows is None:
            self._rows = self._block.tolist()
        row = self._rows[self._i]
        self._i += 1
        return row

    def next_array(self) -> np.ndarray:
        """The next row as a read-only array view (the compiled path)."""
        if self._i >= len(self._block):
            self._refill()
        row = self._block[self._i]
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
        # state (float64 arrays: the compiled path of SensorSuite updates them in place)
        self._bias = self.turn_on_bias_radps.copy()
        self._scale = self.scale.copy()
        self._y = np.zeros(3)
        self._noise = _NormalStream(rng, 6)  # 3 bias-walk steps, 3 white-noise samples
        self._alpha_dt = (None, 1.0)

    @property
    def bias_radps(self) -> np.ndarray:
        """Current bias (turn-on + random walk), rad/s, IMU frame."""
        return self._bias.copy()

    def reset(self, true_radps) -> None:
        """Set the filter state as if the input had been constant for a long time."""
        for i in range(3):
            self._y[i] = self._scale[i] * float(true_radps[i]) + self._bias[i]

    def alpha(self, dt_s: float) -> float:
        """Low-pass coefficient at sample period ``dt_s`` (cached)."""
        if self._alpha_dt[0] != dt_s:
            self._alpha_dt = (dt_s, _lowpass_alpha(self.config.cutoff_hz, dt_s))
        return self._alpha_dt[1]

    def sample(self, true_radps, dt_s: float) -> np.ndarray:
        """True angular velocity (3,) rad/s in the IMU frame -> counts (3,) int64."""
        c = self.config
        alpha = self.alpha(dt_s)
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
        self._off = self.offset_mps2.copy()
        self._y = np.zeros(3)  # state (updated in place by the compiled path too)
        self._noise = _NormalStream(rng, 3)
        self._alpha_dt = (None, 1.0)

    def reset(self, true_mps2) -> None:
        for i in range(3):
            self._y[i] = float(true_mps2[i]) + self._off[i]

    def alpha(self, dt_s: float) -> float:
        """Low-pass coefficient at sample period ``dt_s`` (cached)."""
        if self._alpha_dt[0] != dt_s:
            self._alpha_dt = (dt_s, _lowpass_alpha(self.config.cutoff_hz, dt_s))
        return self._alpha_dt[1]

    def sample(self, true_mps2, dt_s: float) -> np.ndarray:
        """True specific force (3,) m/s^2 in the IMU frame -> counts (3,) int64."""
        c = self.config
        alpha = self.alpha(dt_s)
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


def fsr_positions_m(config: FsrConfig, side: str) -> np.ndarray:
    """(4, 3) FSR positions of foot ``side`` ("R" or "L") in its foot frame (m): front-outer,
    front-inner, rear-outer, rear-inner, on the sole (x = 0). Foot frame: x = sole normal,
    y = lateral (world -y at q = 0), z = forward; its origin is 0.014 m forward of the ankle
    and 0.005 m outward."""
    if side not in ("R", "L"):
        raise ValueError(f"side {side!r}: accepted 'R' or 'L'")
    front, rear = config.front_from_ankle_m - 0.014, config.rear_from_ankle_m - 0.014
    inner_edge, outer_edge = 0.0315, 0.0415  # ankle to sole edges
    out_y = outer_edge - 0.005 - config.edge_inset_m  # right foot outer = foot +y
    in_y = -(inner_edge + 0.005 - config.edge_inset_m)
    if side == "L":
        out_y, in_y = -out_y, -in_y
    return np.array(
        [[0.0, out_y, front], [0.0, in_y, front], [0.0, out_y, rear], [0.0, in_y, rear]]
    )


class FootForceSensors:
    """8 FSRs: R foot (front-outer, front-inner, rear-outer, rear-inner), then L foot likewise.

    ``distribute`` turns contact points (foot frame) and normal forces into the 8 true sensor
    forces; ``sample`` adds noise, clips at 0 and quantises. ``positions_m`` gives the sensor
    positions (foot frame), from which the CoP of the forces is the true CoP of the contacts.
    """

    def __init__(self, config: FsrConfig, rng: np.random.Generator) -> None:
        self.config, self.rng = config, rng
        self._pos = {side: fsr_positions_m(config, side) for side in ("R", "L")}
        self.front_m, self.rear_m = float(self._pos["R"][0, 2]), float(self._pos["R"][2, 2])
        self.lateral_m = {  # (outer, inner) foot-frame y of each foot
            side: (float(p[0, 1]), float(p[1, 1])) for side, p in self._pos.items()
        }
        self._noise = _NormalStream(rng, 8)

    def positions_m(self, side: str) -> np.ndarray:
        """(4, 3) sensor positions of foot ``side`` in its foot frame (fsr_positions_m)."""
        return self._pos[side].copy()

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
    """All sensor models of the robot, seeded from one SeedSequence.

    ``sample`` runs the four stock models in one compiled call (robot_emu._kernels, held to
    the models' own ``sample`` bit for bit by the tests). A model replaced by another object
    runs its own ``sample``; a wrapper with ``inner`` and ``apply(counts)`` (the fault
    injection of robot_emu.faults) gets the compiled counts of its stock inner model.
    """

    def __init__(self, config: SensorConfig, seed_seq: np.random.SeedSequence) -> None:
        rngs = [np.random.Generator(np.random.PCG64(s)) for s in seed_seq.spawn(4)]
        self.config = config
        self.encoders = Encoders(config.encoder, rngs[0])
        self.gyro = Gyro(config.gyro, rngs[1])
        self.accel = Accelerometer(config.accel, rngs[2])
        self.fsr = FootForceSensors(config.fsr, rngs[3])
        self._par = np.zeros(_k.N_PARAMS)
        self._par_dt: float | None = None
        self.compiled = True
        """False: every model runs its Python ``sample`` (the reference)."""

    def _params(self, dt_s: float) -> np.ndarray:
        if self._par_dt != dt_s:
            g, a, f, p = self.config.gyro, self.config.accel, self.config.fsr, self._par
            p[_k.P_CPR] = self.config.encoder.counts_per_rad
            p[_k.P_G_ALPHA] = self._stock("gyro").alpha(dt_s)
            p[_k.P_G_RW] = g.bias_rw_radps_sqrt_s * math.sqrt(dt_s)
            p[_k.P_G_Q], p[_k.P_G_SIGMA], p[_k.P_G_SAT] = (
                g.radps_per_count,
                g.noise_counts,
                g.saturation_counts,
            )
            p[_k.P_A_ALPHA] = self._stock("accel").alpha(dt_s)
            p[_k.P_A_Q], p[_k.P_A_SIGMA], p[_k.P_A_SAT] = (
                a.mps2_per_count,
                a.noise_counts,
                a.saturation_counts,
            )
            p[_k.P_F_SIGMA], p[_k.P_F_Q], p[_k.P_F_SAT] = (
                f.noise_sigma_n,
                f.n_per_count,
                f.saturation_counts,
            )
            self._par_dt = dt_s
        return self._par

    _STOCK = {"encoders": Encoders, "gyro": Gyro, "accel": Accelerometer, "fsr": FootForceSensors}

    def _stock(self, name: str):
        """The stock model under `name`'s wrappers, or None if it is not one."""
        m = getattr(self, name)
        while type(m) is not self._STOCK[name]:
            if not (hasattr(m, "inner") and hasattr(m, "apply")):
                return None
            m = m.inner
        return m

    def _plan(self):
        """(gyro, accel, fsr stock models, per-model wrapper chains outermost last) for the
        compiled path, or None; recomputed only when a model object is replaced."""
        key = (self.compiled, self.encoders, self.gyro, self.accel, self.fsr)
        if key != self.__dict__.get("_plan_key"):
            plan = None
            stock = {n: self._stock(n) for n in self._STOCK}
            if (
                self.compiled
                and self.encoders.config.noise_counts == 0  # encoder noise draws per call
                and all(m is not None for m in stock.values())
            ):
                chains = []
                for n in self._STOCK:
                    m, chain = getattr(self, n), []
                    while m is not stock[n]:
                        chain.append(m)
                        m = m.inner
                    chains.append(tuple(reversed(chain)))
                plan = (stock["gyro"], stock["accel"], stock["fsr"], tuple(chains))
            self._plan_key, self._plan_val = key, plan
        return self._plan_val

    def sample(
        self,
        t_s: float,
        q_bus_rad: np.ndarray,
        omega_imu_radps,
        specific_force_imu_mps2,
        fsr_true_n,
        dt_s: float,
    ) -> SensorReadings:
        plan = self._plan()
        if plan is None:
            return SensorReadings(
                t_s,
                self.encoders.sample(q_bus_rad, dt_s),
                self.gyro.sample(omega_imu_radps, dt_s),
                self.accel.sample(specific_force_imu_mps2, dt_s),
                self.fsr.sample(fsr_true_n, dt_s),
                self,
            )
        g, a, f, chains = plan
        out = np.empty(_k.N_OUT, dtype=np.int64)
        _k.sample_sensors(
            np.asarray(q_bus_rad, dtype=float),
            np.asarray(omega_imu_radps, dtype=float),
            np.asarray(specific_force_imu_mps2, dtype=float),
            np.asarray(fsr_true_n, dtype=float),
            self._par if self._par_dt == dt_s else self._params(dt_s),
            g._bias,
            g._scale,
            g._y,
            a._off,
            a._y,
            g._noise.next_array(),
            a._noise.next_array(),
            f._noise.next_array(),
            out,
        )
        counts = [
            out[: _k.N_ENC],
            out[_k.O_GYRO : _k.O_ACCEL],
            out[_k.O_ACCEL : _k.O_FSR],
            out[_k.O_FSR :],
        ]
        for i, chain in enumerate(chains):
            for w in chain:  # fault wrappers, innermost first
                counts[i] = w.apply(counts[i])
        return SensorReadings(t_s, *counts, self)
