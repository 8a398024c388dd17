"""Ramp tilt profiles: roll and pitch of the platform (rad) and their rates (rad/s) over time.

Convention (shared with the estimator and controller): the platform orientation relative to the
world (gravity) frame is A0 = Rx(roll) @ Ry(pitch).

Profiles are parsed from a spec string (the CLI's ``--ramp``), degrees / seconds / Hz at that
edge, SI inside::

    constant:roll=5,pitch=-3
    sine:amp=15,period=10            (roll_amp=, pitch_amp=, roll_period=, pitch_period=, phase=)
    triangle:amp=10,period=8         (same keys, plus blend= corner rounding in s)
    steps:amp=5,hold=2               (roll_amp=, pitch_amp=, rise= transition time in s)
    chirp:amp=5,f0=0.05,f1=0.5,duration=30   (roll_amp=, pitch_amp=; continues at f1 after)
    random:amp=10,bandwidth=0.2      (roll_amp=, pitch_amp=, components=; seeded)
    csv:path/to/file.csv             (columns t_s,roll_deg,pitch_deg; PCHIP, held at the ends)

Every name except constant/csv also takes ``ramp_in=`` (s): a smooth time warp from rest that
never raises the peak rate. Limits (checked on construction, analytically or by sampling at 1 ms):
|angle| <= 30 deg, |rate| <= 60 deg/s, |acceleration| <= 200 deg/s^2.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MAX_ANGLE_DEG = 30.0
MAX_RATE_DEGPS = 60.0
MAX_ACCEL_DEGPS2 = 200.0
CHECK_DT_S = 0.001

_D = math.pi / 180.0


class RampSpecError(ValueError):
    """A ramp spec string or profile parameter is not accepted."""


# An axis is a vectorised function t_s (array) -> (angle_rad, rate_radps) arrays.
Axis = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class RampProfile:
    """Roll and pitch of the platform as functions of time.

    ``evaluate(t_s)`` takes an array of times (s, t >= 0) and returns
    ``(roll_rad, pitch_rad, roll_rate_radps, pitch_rate_radps)`` arrays of the same shape.
    """

    name: str
    roll: Axis
    pitch: Axis
    ramp_in_s: float = 0.0
    check_horizon_s: float = 20.0
    spec: str = ""

    def evaluate(self, t_s: np.ndarray | float) -> tuple[np.ndarray, ...]:
        t = np.asarray(t_s, dtype=float)
        if self.ramp_in_s > 0.0:
            tau, dtau = _time_warp(t, self.ramp_in_s)
        else:
            tau, dtau = t, 1.0
        r, rd = self.roll(tau)
        p, pd = self.pitch(tau)
        return r, p, rd * dtau, pd * dtau

    def __call__(self, t_s: float) -> tuple[float, float, float, float]:
        """Scalar convenience: (roll_rad, pitch_rad, roll_rate_radps, pitch_rate_radps)."""
        r, p, rd, pd = self.evaluate(np.array([t_s]))
        return float(r[0]), float(p[0]), float(rd[0]), float(pd[0])

    def check_limits(self, param: str = "amp") -> None:
        """Raise RampSpecError if the sampled profile exceeds the angle/rate/accel limits."""
        n = int(math.ceil(self.check_horizon_s / CHECK_DT_S)) + 1
        t = np.arange(n) * CHECK_DT_S
        r, p, rd, pd = self.evaluate(t)
        for axis, a, ad in (("roll", r, rd), ("pitch", p, pd)):
            peak = float(np.max(np.abs(a))) / _D
            if peak > MAX_ANGLE_DEG + 1e-9:
                raise RampSpecError(
                    f"ramp {self.name}: {axis} reaches {peak:.3g} deg; accepted |angle| <= "
                    f"{MAX_ANGLE_DEG:g} deg (reduce {param})"
                )
            peak_rate = float(np.max(np.abs(ad))) / _D
            if peak_rate > MAX_RATE_DEGPS + 1e-9:
                raise RampSpecError(
                    f"ramp {self.name}: {axis} rate reaches {peak_rate:.3g} deg/s; accepted "
                    f"|rate| <= {MAX_RATE_DEGPS:g} deg/s (reduce {param} or slow it down)"
                )
            if len(ad) > 1:
                peak_acc = float(np.max(np.abs(np.diff(ad)))) / CHECK_DT_S / _D
                if peak_acc > MAX_ACCEL_DEGPS2 + 1e-6:
                    raise RampSpecError(
                        f"ramp {self.name}: {axis} acceleration reaches {peak_acc:.3g} deg/s^2; "
                        f"accepted |acceleration| <= {MAX_ACCEL_DEGPS2:g} deg/s^2 "
                        f"(reduce {param} or slow it down)"
                    )


def _time_warp(t: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """tau(t) with tau' = smoothstep(t/T): starts at rest, tau' <= 1, tau = t - T/2 after T."""
    s = np.clip(t / T, 0.0, 1.0)
    tau = np.where(t < T, T * (s**3 - 0.5 * s**4), t - 0.5 * T)
    return tau, s * s * (3.0 - 2.0 * s)


# ---------------------------------------------------------------------------- axis functions


def _constant(angle_rad: float) -> Axis:
    def f(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.full_like(t, angle_rad), np.zeros_like(t)

    return f


def _sine(amp_rad: float, period_s: float, phase_rad: float) -> Axis:
    w = 2.0 * math.pi / period_s

    def f(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = w * t + phase_rad
        return amp_rad * np.sin(x), amp_rad * w * np.cos(x)

    return f


def _triangle(amp_rad: float, period_s: float, phase_rad: float, blend_s: float) -> Axis:
    """Triangle wave (starts at 0 rising) smoothed by a moving average of width blend_s.

    The average of the triangle over [t - b/2, t + b/2] has parabolic corners (finite
    acceleration 2 * slope / b) and the same slope elsewhere.
    """
    P, A, b = period_s, amp_rad, blend_s
    shift = phase_rad / (2.0 * math.pi) * P

    def tri(u: np.ndarray) -> np.ndarray:  # zero at u = 0 rising, peak A at P/4
        x = np.mod(u + P / 4.0, P)
        return np.where(x < P / 2.0, -A + 4.0 * A * x / P, 3.0 * A - 4.0 * A * x / P)

    def tri_int(u: np.ndarray) -> np.ndarray:  # antiderivative (zero-mean wave, so periodic)
        x = np.mod(u + P / 4.0, P)
        up = -A * x + 2.0 * A * x * x / P
        half = -A * P / 2.0 + 2.0 * A * P / 4.0  # value of `up` at x = P/2 (= 0)
        xd = x - P / 2.0
        down = half + A * xd - 2.0 * A * xd * xd / P
        return np.where(x < P / 2.0, up, down)

    def f(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = t + shift
        lo, hi = u - b / 2.0, u + b / 2.0
        return (tri_int(hi) - tri_int(lo)) / b, (tri(hi) - tri(lo)) / b

    return f


def _min_jerk(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1] and ds/dx."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 + x * (-15.0 + 6.0 * x)), 30.0 * x * x * (1.0 - x) ** 2


def _steps(levels_rad: np.ndarray, hold_s: float, rise_s: float) -> Axis:
    """Periodic sequence of levels, each held hold_s; min-jerk transition of rise_s into each."""
    n = len(levels_rad)
    prev = np.roll(levels_rad, 1)

    def f(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.floor(t / hold_s).astype(np.int64)
        idx = np.mod(k, n)
        local = t - k * hold_s
        s, ds = _min_jerk(local / rise_s)
        a0, a1 = prev[idx], levels_rad[idx]
        return a0 + (a1 - a0) * s, (a1 - a0) * ds / rise_s

    return f


def _chirp(amp_rad: float, f0_hz: float, f1_hz: float, duration_s: float) -> Axis:
    """Linear chirp amp * sin(phase), f0 -> f1 over duration_s, then continuing at f1."""
    k = (f1_hz - f0_hz) / duration_s

    def f(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tc = np.minimum(t, duration_s)
        phase = 2.0 * math.pi * (f0_hz * tc + 0.5 * k * tc * tc + f1_hz * (t - tc))
        freq = np.where(t < duration_s, f0_hz + k * t, f1_hz)
        return amp_rad * np.sin(phase), amp_rad * 2.0 * math.pi * freq * np.cos(phase)

    return f


def _sum_of_sines(amps: np.ndarray, freqs_hz: np.ndarray, phases: np.ndarray) -> Axis:
    w = 2.0 * math.pi * freqs_hz

    def f(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.multiply.outer(t, w) + phases
        return np.sin(x) @ amps, np.cos(x) @ (amps * w)

    return f


def _pchip(t_s: np.ndarray, angle_rad: np.ndarray) -> Axis:
    """Shape-preserving (PCHIP) interpolation with zero slope at both ends, so that holding
    the end values outside the data keeps the rate continuous (finite acceleration)."""
    from scipy.interpolate import CubicHermiteSpline, PchipInterpolator

    slopes = PchipInterpolator(t_s, angle_rad).derivative()(t_s)
    slopes[0] = slopes[-1] = 0.0
    spline = CubicHermiteSpline(t_s, angle_rad, slopes, extrapolate=False)
    deriv = spline.derivative()
    t0, t1 = float(t_s[0]), float(t_s[-1])

    def f(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tc = np.clip(t, t0, t1)
        inside = (t >= t0) & (t <= t1)
        return spline(tc), np.where(inside, deriv(tc), 0.0)

    return f


# ---------------------------------------------------------------------------- spec parsing

_KEYS: dict[str, tuple[str, ...]] = {
    "constant": ("roll", "pitch"),
    "sine": (
        "amp",
        "period",
        "roll_amp",
        "pitch_amp",
        "roll_period",
        "pitch_period",
        "phase",
        "ramp_in",
    ),
    "triangle": (
        "amp",
        "period",
        "roll_amp",
        "pitch_amp",
        "roll_period",
        "pitch_period",
        "phase",
        "blend",
        "ramp_in",
    ),
    "steps": ("amp", "hold", "roll_amp", "pitch_amp", "rise", "ramp_in"),
    "chirp": ("amp", "f0", "f1", "duration", "roll_amp", "pitch_amp", "ramp_in"),
    "random": ("amp", "bandwidth", "roll_amp", "pitch_amp", "components", "ramp_in"),
    "csv": (),
}
PROFILE_NAMES: tuple[str, ...] = tuple(_KEYS)


def _parse_kv(name: str, body: str) -> dict[str, float]:
    out: dict[str, float] = {}
    if not body.strip():
        return out
    for item in body.split(","):
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep:
            raise RampSpecError(f"ramp {name}: item {item!r} is not key=value")
        if key not in _KEYS[name]:
            raise RampSpecError(
                f"ramp {name}: unknown key {key!r}; accepted: {', '.join(_KEYS[name])}"
            )
        if key in out:
            raise RampSpecError(f"ramp {name}: key {key!r} given twice")
        try:
            v = float(val)
        except ValueError:
            raise RampSpecError(f"ramp {name}: {key}={val!r} is not a number") from None
        if not math.isfinite(v):
            raise RampSpecError(f"ramp {name}: {key}={val!r} must be finite")
        out[key] = v
    return out


def _positive(name: str, kv: dict[str, float], key: str, default: float | None) -> float:
    v = kv.get(key, default)
    if v is None:
        raise RampSpecError(f"ramp {name}: {key}= is required")
    if not v > 0.0:
        raise RampSpecError(f"ramp {name}: {key}={v:g} must be > 0")
    return v


def _nonneg(name: str, kv: dict[str, float], key: str, default: float) -> float:
    v = kv.get(key, default)
    if v < 0.0:
        raise RampSpecError(f"ramp {name}: {key}={v:g} must be >= 0")
    return v


def _amps(kv: dict[str, float], default: float) -> tuple[float, float]:
    amp = kv.get("amp", default)
    return kv.get("roll_amp", amp), kv.get("pitch_amp", amp)


def _check_angle(name: str, key: str, deg: float) -> None:
    if abs(deg) > MAX_ANGLE_DEG:
        raise RampSpecError(
            f"ramp {name}: {key}={deg:g} deg out of range; accepted |{key}| <= {MAX_ANGLE_DEG:g}"
        )


def parse_ramp(spec: str, seed: int = 0) -> RampProfile:
    """Parse a ramp spec string (see module doc) into a limit-checked RampProfile.

    ``seed`` drives the random profile (numpy Generator); other profiles ignore it.
    Raises RampSpecError (a ValueError) with a one-line message on bad input.
    """
    if not isinstance(spec, str):
        raise RampSpecError(f"ramp spec must be a string, got {type(spec).__name__}")
    name, _, body = spec.strip().partition(":")
    name = name.strip().lower()
    if name not in _KEYS:
        raise RampSpecError(f"ramp profile {name!r} unknown; accepted: {', '.join(PROFILE_NAMES)}")
    if name == "csv":
        return _from_csv(body.strip(), spec)
    kv = _parse_kv(name, body)
    ramp_in = _nonneg(name, kv, "ramp_in", 0.0)
    if name == "constant":
        r, p = kv.get("roll", 0.0), kv.get("pitch", 0.0)
        _check_angle(name, "roll", r)
        _check_angle(name, "pitch", p)
        prof = RampProfile(name, _constant(r * _D), _constant(p * _D), 0.0, 0.0, spec)
    elif name in ("sine", "triangle"):
        ra, pa = _amps(kv, 10.0)
        period = _positive(name, kv, "period", 10.0)
        rp = _positive(name, kv, "roll_period", period)
        pp = _positive(name, kv, "pitch_period", period)
        phase = kv.get("phase", 0.0) * _D
        if name == "sine":
            roll, pitch = _sine(ra * _D, rp, 0.0), _sine(pa * _D, pp, phase)
        else:
            blend = _positive(name, kv, "blend", min(0.5, min(rp, pp) / 4.0))
            if blend > min(rp, pp) / 2.0:
                raise RampSpecError(
                    f"ramp triangle: blend={blend:g} s; accepted 0 < blend <= period/2"
                )
            roll = _triangle(ra * _D, rp, 0.0, blend)
            pitch = _triangle(pa * _D, pp, phase, blend)
        prof = RampProfile(name, roll, pitch, ramp_in, max(rp, pp) + ramp_in + 0.01, spec)
    elif name == "steps":
        ra, pa = _amps(kv, 5.0)
        hold = _positive(name, kv, "hold", 2.0)
        rise = _positive(name, kv, "rise", min(0.5, hold))
        if rise > hold:
            raise RampSpecError(f"ramp steps: rise={rise:g} s; accepted 0 < rise <= hold")
        rl = np.array([0.0, ra, 0.0, -ra, 0.0, 0.0, 0.0, 0.0]) * _D
        pl = np.array([0.0, 0.0, 0.0, 0.0, 0.0, pa, 0.0, -pa]) * _D
        roll, pitch = _steps(rl, hold, rise), _steps(pl, hold, rise)
        prof = RampProfile(name, roll, pitch, ramp_in, 8 * hold + ramp_in, spec)
    elif name == "chirp":
        ra, pa = _amps(kv, 5.0)
        f0 = _positive(name, kv, "f0", 0.05)
        f1 = _positive(name, kv, "f1", 0.5)
        dur = _positive(name, kv, "duration", 30.0)
        roll, pitch = _chirp(ra * _D, f0, f1, dur), _chirp(pa * _D, f0, f1, dur)
        prof = RampProfile(name, roll, pitch, ramp_in, dur + 1.0 / f1 + ramp_in, spec)
    else:  # random
        ra, pa = _amps(kv, 10.0)
        bw = _positive(name, kv, "bandwidth", 0.2)
        k = kv.get("components", 8.0)
        if k != int(k) or not 1 <= k <= 64:
            raise RampSpecError(f"ramp random: components={k:g}; accepted integer 1..64")
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x52414D50]))
        axes = []
        for amp in (ra, pa):
            w = rng.uniform(0.2, 1.0, int(k))
            freqs = rng.uniform(0.1 * bw, bw, int(k))
            phases = math.pi * rng.integers(0, 2, int(k))  # sin(+-w t): starts level
            amps = amp * _D * w / w.sum()  # sum of amplitudes = amp: |angle| <= amp
            axes.append((amps, freqs, phases))
        for axis, (amps, freqs, _) in zip(("roll", "pitch"), axes, strict=True):
            _check_random_bounds(axis, amps, freqs)
        roll, pitch = (_sum_of_sines(*a) for a in axes)
        prof = RampProfile(name, roll, pitch, ramp_in, 0.0, spec)
        return prof  # bounds checked analytically above
    for key, deg in (
        ("roll_amp", kv.get("roll_amp")),
        ("pitch_amp", kv.get("pitch_amp")),
        ("amp", kv.get("amp")),
    ):
        if deg is not None:
            _check_angle(name, key, deg)
    prof.check_limits()
    return prof


def _check_random_bounds(axis: str, amps: np.ndarray, freqs_hz: np.ndarray) -> None:
    w = 2.0 * math.pi * freqs_hz
    bounds = (
        (float(np.abs(amps).sum()), MAX_ANGLE_DEG, "angle", "deg", "amp"),
        (float(np.abs(amps * w).sum()), MAX_RATE_DEGPS, "rate", "deg/s", "amp or bandwidth"),
        (
            float(np.abs(amps * w * w).sum()),
            MAX_ACCEL_DEGPS2,
            "acceleration",
            "deg/s^2",
            "amp or bandwidth",
        ),
    )
    for value, limit, what, unit, param in bounds:
        if value / _D > limit + 1e-9:
            raise RampSpecError(
                f"ramp random: {axis} {what} bound {value / _D:.3g} {unit}; accepted "
                f"|{what}| <= {limit:g} {unit} (reduce {param})"
            )


def _from_csv(path_str: str, spec: str) -> RampProfile:
    if not path_str:
        raise RampSpecError("ramp csv: give a file, e.g. csv:path/to/file.csv")
    path = Path(path_str)
    try:
        text = path.read_text()
    except OSError as e:
        raise RampSpecError(f"ramp csv: cannot read {path_str!r} ({e.strerror})") from None
    rows: list[tuple[float, float, float]] = []
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        try:
            vals = tuple(float(x) for x in row)
        except ValueError:
            if not rows and lineno == 1:
                continue  # header
            raise RampSpecError(
                f"ramp csv: {path_str}:{lineno}: expected numbers t_s,roll_deg,pitch_deg"
            ) from None
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            raise RampSpecError(
                f"ramp csv: {path_str}:{lineno}: expected 3 finite values t_s,roll_deg,pitch_deg"
            )
        if rows and vals[0] <= rows[-1][0]:
            raise RampSpecError(f"ramp csv: {path_str}:{lineno}: t_s must strictly increase")
        rows.append(vals)  # type: ignore[arg-type]
    if len(rows) < 2:
        raise RampSpecError(f"ramp csv: {path_str}: need at least 2 rows t_s,roll_deg,pitch_deg")
    a = np.array(rows)
    if a[0, 0] < 0.0:
        raise RampSpecError(f"ramp csv: {path_str}: t_s must be >= 0")
    for col, key in ((1, "roll_deg"), (2, "pitch_deg")):
        peak = float(np.max(np.abs(a[:, col])))
        if peak > MAX_ANGLE_DEG:
            raise RampSpecError(
                f"ramp csv: {path_str}: {key} reaches {peak:g}; accepted |angle| <= "
                f"{MAX_ANGLE_DEG:g} deg"
            )
    prof = RampProfile(
        "csv",
        _pchip(a[:, 0], a[:, 1] * _D),
        _pchip(a[:, 0], a[:, 2] * _D),
        0.0,
        float(a[-1, 0]) + 0.01,
        spec,
    )
    prof.check_limits(param="the file's angles")
    return prof


DEFAULT_RAMP_SPEC = (
    "sine:roll_amp=15,pitch_amp=15,roll_period=12,pitch_period=10,phase=180,ramp_in=1"
)
DEFAULT_RAMP: RampProfile = parse_ramp(DEFAULT_RAMP_SPEC)
"""Roll and pitch together up to +-15 deg (roll period 12 s, pitch period 10 s, pitch half a
cycle out of phase), peak rate 9.4 deg/s, 1 s smooth ramp-in from rest."""

CLASSIC_RAMP_SPEC = "sine:roll_amp=15,pitch_amp=0,roll_period=12,ramp_in=1"
"""The paper's frontal-plane experiment (its Fig. 13): the ground leans sideways only, +-15 deg.
The roll half of DEFAULT_RAMP_SPEC (period 12 s, peak rate 7.9 deg/s, 1 s ramp-in): the 6 roll
joints of the classic profile move the CoM sideways only, so a pitching ramp cannot be balanced
by them."""

#: The default ramp of each wire profile: one its controller's joints can balance.
DEFAULT_RAMP_SPECS: dict[str, str] = {"fd": DEFAULT_RAMP_SPEC, "classic": CLASSIC_RAMP_SPEC}

#: Pitch (deg) above which a ramp counts as pitching (see ``max_pitch_deg``).
PITCH_TOLERANCE_DEG = 0.05


def default_ramp_spec(profile: str) -> str:
    """The spec of ``profile``'s default ramp ('fd' or 'classic')."""
    try:
        return DEFAULT_RAMP_SPECS[profile]
    except KeyError:
        raise RampSpecError(
            f"profile {profile!r}: accepted are {', '.join(DEFAULT_RAMP_SPECS)}"
        ) from None


def resolve_ramp_spec(spec: str, profile: str) -> str:
    """``spec``, with ``"default"`` replaced by the profile's default ramp spec."""
    return default_ramp_spec(profile) if spec.strip() == "default" else spec


def max_pitch_deg(profile: RampProfile, duration_s: float) -> float:
    """Largest |pitch| (deg) of ``profile`` over [0, duration_s], sampled every 10 ms."""
    t = np.arange(0.0, max(float(duration_s), 0.0) + 0.01, 0.01)
    return float(np.max(np.abs(profile.evaluate(t)[1]))) / _D


LEVEL_RAMP: RampProfile = parse_ramp("constant:roll=0,pitch=0")
