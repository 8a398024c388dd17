"""`hil compare`: the four controllers on the same ramp and seed, and their static-slope limits.

Static slope: the ramp rises smoothly (minimum jerk, at most ``rise_rate_degps``) from level to
the slope on one axis, then holds it for ``hold_s``. The largest slope a controller survives is
found by bisection between 0 and 30 deg (the ramp's limit) to ``tolerance_deg``.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from hil.runner import RunConfig, run

CONTROLLERS = ("sesc-kf", "sesc-oracle", "sesc-flat", "none")
#: Controllers whose law uses the SESC model (`--sesc FILE` adds a row for each).
SESC_CONTROLLERS = ("sesc-kf", "sesc-oracle", "sesc-flat")


def sesc_row_name(controller: str, sesc_file: str) -> str:
    """Row name of ``controller`` run with an identified SESC file."""
    return f"{controller} + {os.path.basename(sesc_file)}"


METRICS = (
    ("fell", "fell", ""),
    ("com_error_rms_mm", "CoM error RMS", "mm"),
    ("com_error_max_mm", "CoM error max", "mm"),
    ("stability_margin_min_mm", "margin min", "mm"),
    ("slope_error_rms_deg", "slope error RMS", "deg"),
    ("foot_slip_max_mm", "foot slip max", "mm"),
    ("cycle_time_p99_us", "cycle p99", "us"),
)


@dataclass(frozen=True)
class StaticTrial:
    """One static-slope trial: ``axis`` is 'roll' or 'pitch', ``slope_deg`` signed."""

    axis: str
    slope_deg: float
    rise_rate_degps: float = 4.0
    hold_s: float = 3.0

    @property
    def rise_s(self) -> float:
        # Minimum jerk peaks at 1.875x the mean rate.
        return max(1.0, 1.875 * abs(self.slope_deg) / self.rise_rate_degps)

    @property
    def duration_s(self) -> float:
        return 0.5 + self.rise_s + self.hold_s

    def write_csv(self, folder: str) -> str:
        """The profile as a CSV ramp file (t_s, roll_deg, pitch_deg); returns its path."""
        t = np.arange(0.0, self.duration_s + 0.5, 0.02)
        x = np.clip((t - 0.5) / self.rise_s, 0.0, 1.0)
        angle = self.slope_deg * x**3 * (10.0 + x * (-15.0 + 6.0 * x))
        roll = angle if self.axis == "roll" else np.zeros_like(t)
        pitch = angle if self.axis == "pitch" else np.zeros_like(t)
        path = os.path.join(folder, f"static_{self.axis}_{self.slope_deg:+.3f}.csv")
        with open(path, "w") as f:
            f.write("t_s,roll_deg,pitch_deg\n")
            for row in zip(t, roll, pitch, strict=True):
                f.write("{:.3f},{:.6f},{:.6f}\n".format(*row))
        return path


def survives(base: RunConfig, controller: str, trial: StaticTrial, folder: str) -> bool:
    """Run one static-slope trial; True if the robot stayed up."""
    cfg = replace(
        base,
        controller=controller,
        ramp=f"csv:{trial.write_csv(folder)}",
        duration_s=trial.duration_s,
    )
    return not run(cfg, show_progress=False)["fell"]


def largest_static_slope(
    base: RunConfig,
    controller: str,
    axis: str,
    sign: float = 1.0,
    tolerance_deg: float = 1.0,
    max_deg: float = 30.0,
    on_trial: Callable[[str, str, float, bool], None] | None = None,
) -> float:
    """Largest |slope| (deg) survived on ``axis`` with the given sign, by bisection on
    [0, max_deg]: the result is within ``tolerance_deg`` below the true limit (a controller that
    survives everything reports max_deg - tolerance at most)."""
    lo, hi = 0.0, max_deg
    with tempfile.TemporaryDirectory(prefix="hil-compare-") as folder:
        while hi - lo > tolerance_deg:
            mid = 0.5 * (lo + hi)
            ok = survives(base, controller, StaticTrial(axis, sign * mid), folder)
            if on_trial:
                on_trial(controller, axis, sign * mid, ok)
            lo, hi = (mid, hi) if ok else (lo, mid)
    return lo


def within_pct(a: float | None, b: float | None, pct: float, floor: float) -> bool | None:
    """Is ``a`` within ``pct`` % of ``b`` (or within ``floor`` absolute, for tiny figures)?"""
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return None
    return abs(a - b) <= max(abs(b) * pct / 100.0, floor)


PROFILE_TITLES = {
    "fd": "CAN FD profile (`fd`): 21 joints, 1 ms cycle, roll and pitch",
    "classic": "classic CAN profile (`classic`): the paper's 6 frontal-plane joints, 2 ms cycle",
}
PAGE_TITLE = "# Results: the four controllers on the same ramp"


def _markers(profile: str) -> tuple[str, str]:
    return (
        f"<!-- hil compare --profile {profile}: generated, do not edit -->",
        f"<!-- end hil compare --profile {profile} -->",
    )


def update_page(old: str, profile: str, section: str) -> str:
    """The results page ``old`` with ``profile``'s generated section replaced by ``section``
    (appended if the page has none); the other profiles' sections and the text around them
    are kept."""
    start, end = _markers(profile)
    block = f"{start}\n{section.rstrip()}\n{end}"
    if start in old and end in old and old.index(start) < old.index(end):
        a, b = old.index(start), old.index(end) + len(end)
        return old[:a] + block + old[b:]
    head = old.rstrip() if old.strip() else PAGE_TITLE
    return f"{head}\n\n{block}\n"


def markdown(moving: dict[str, dict], limits: dict[str, dict], base: RunConfig, cmd: str) -> str:
    """The generated section of one profile on the results page (docs/results.md)."""
    from robot_emu.ramp import resolve_ramp_spec

    spec = resolve_ramp_spec(base.ramp, base.profile)
    ramp = f"`{base.ramp}` (`{spec}`)" if spec != base.ramp else f"`{spec}`"
    mode = "strict lockstep" if getattr(base, "strict_lockstep", False) else "lockstep"
    lines = [
        f"## {PROFILE_TITLES.get(base.profile, base.profile)}",
        "",
        f"Produced by `{cmd}` (seed {base.seed}, profile {base.profile}, {mode}"
        + (f", [world] {base.world}" if base.world else "")
        + ").",
        "",
        f"### Moving ramp {ramp}, {base.duration_s:g} s",
        "",
        "| controller | " + " | ".join(f"{t} [{u}]" if u else t for _, t, u in METRICS) + " |",
        "|---|" + "---|" * len(METRICS),
    ]
    for c, out in moving.items():
        cells = []
        for key, _, _ in METRICS:
            v = out.get(key)
            cells.append(f"{v:.3f}" if isinstance(v, float) else str(v))
        lines.append(f"| `{c}` | " + " | ".join(cells) + " |")
    if "sesc-kf" in moving and "sesc-oracle" in moving:
        kf, orc = moving["sesc-kf"], moving["sesc-oracle"]
        lines += ["", "`sesc-kf` against `sesc-oracle` (within 10 %, or 0.5 mm / 0.05 deg):", ""]
        for key, title, unit in METRICS[1:4] + METRICS[5:6]:
            ok = within_pct(kf.get(key), orc.get(key), 10.0, 0.5)
            lines.append(f"- {title}: {kf.get(key)} vs {orc.get(key)} {unit}: {ok}")
    cols = list(dict.fromkeys(k for row in limits.values() for k in row))
    if cols:
        lines += [
            "",
            "### Largest static slope survived (deg, bisection)",
            "",
            "| controller | " + " | ".join(cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        for c, row in limits.items():
            cells = [f"{row[k]:.1f}" if k in row else "" for k in cols]
            lines.append(f"| `{c}` | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def plot(moving: dict[str, dict], limits: dict[str, dict], path: str) -> None:
    """Bar charts of the moving-ramp CoM errors and the static limits (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    has_limits = any(limits.values())
    fig, axes = plt.subplots(1, 2 if has_limits else 1, figsize=(11 if has_limits else 6, 4))
    axes = np.atleast_1d(axes)
    names = list(moving)
    rms = [moving[c]["com_error_rms_mm"] or 0.0 for c in names]
    mx = [moving[c]["com_error_max_mm"] or 0.0 for c in names]
    x = np.arange(len(names))
    axes[0].bar(x - 0.2, rms, 0.4, label="RMS")
    axes[0].bar(x + 0.2, mx, 0.4, label="max")
    for i, c in enumerate(names):
        if moving[c]["fell"]:
            axes[0].text(i, max(mx[i], 1.0), "fell", ha="center", va="bottom", color="red")
    axes[0].set_xticks(x, names)
    axes[0].set_ylabel("CoM projection error [mm]")
    axes[0].set_yscale("symlog", linthresh=10.0)
    axes[0].legend()
    axes[0].set_title("moving ramp")
    cols = list(dict.fromkeys(k for row in limits.values() for k in row))
    if cols:
        w = 0.8 / len(cols)
        for j, col in enumerate(cols):
            vals = [limits.get(c, {}).get(col, 0.0) for c in names]
            axes[1].bar(x + (j - (len(cols) - 1) / 2) * w, vals, w, label=col)
        axes[1].set_xticks(x, names)
        axes[1].set_ylabel("largest static slope survived [deg]")
        axes[1].legend()
        axes[1].set_title("static slopes")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
