"""`hil compare` building blocks: the static-slope profile and the results page."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.compare import StaticTrial, markdown, within_pct
from hil.runner import RunConfig
from robot_emu.ramp import parse_ramp


@pytest.mark.parametrize("axis,slope", [("pitch", 20.0), ("pitch", -12.5), ("roll", 28.0)])
def test_static_trial_profile_rises_smoothly_and_holds(tmp_path, axis, slope):
    trial = StaticTrial(axis, slope)
    prof = parse_ramp(f"csv:{trial.write_csv(str(tmp_path))}")  # also checks the ramp limits
    t = np.arange(0.0, trial.duration_s, 0.001)
    roll, pitch, roll_rate, pitch_rate = prof.evaluate(t)
    angle, rate = (roll, roll_rate) if axis == "roll" else (pitch, pitch_rate)
    other = pitch if axis == "roll" else roll
    assert np.all(other == 0.0)
    assert angle[0] == pytest.approx(0.0, abs=1e-9)
    hold = t >= 0.5 + trial.rise_s + 0.05
    np.testing.assert_allclose(np.degrees(angle[hold]), slope, atol=1e-3)
    # Mean rise rate within the requested one (minimum jerk peaks at 1.875x the mean).
    assert np.max(np.abs(np.degrees(rate))) <= 1.875 * trial.rise_rate_degps + 0.05
    assert np.all(np.diff(np.sign(slope) * angle) >= -1e-9)  # monotonic rise


def test_within_pct_uses_the_floor_for_tiny_figures():
    assert within_pct(1.05, 1.0, 10.0, 0.0)
    assert not within_pct(1.2, 1.0, 10.0, 0.0)
    assert within_pct(0.3, 0.1, 10.0, 0.5)  # both tiny: the absolute floor decides
    assert within_pct(None, 1.0, 10.0, 0.5) is None
    assert within_pct(math.nan, 1.0, 10.0, 0.5) is None


def test_markdown_lists_every_controller_and_limit():
    row = {
        "fell": False,
        "com_error_rms_mm": 2.0,
        "com_error_max_mm": 5.0,
        "stability_margin_min_mm": 40.0,
        "slope_error_rms_deg": 0.1,
        "foot_slip_max_mm": 0.1,
        "cycle_time_p99_us": 250.0,
    }
    moving = {"sesc-kf": row, "sesc-oracle": dict(row, com_error_rms_mm=1.9)}
    limits = {
        "sesc-kf": {"roll +": 24.0, "pitch +": 21.0},
        "sesc-oracle": {"roll +": 26.0, "pitch +": 22.0},
    }
    text = markdown(moving, limits, RunConfig(), "hil compare")
    for needle in ("`sesc-kf`", "`sesc-oracle`", "roll +", "24.0", "22.0", "hil compare"):
        assert needle in text


def test_plot_with_partial_static_limits(tmp_path):
    from hil.compare import plot

    row = {"fell": False, "com_error_rms_mm": 2.0, "com_error_max_mm": 5.0}
    moving = {"sesc-kf": row, "none": dict(row, fell=True)}
    path = tmp_path / "r.png"
    plot(moving, {"sesc-kf": {"pitch +": 26.2}}, str(path))  # 'none' not searched yet
    assert path.stat().st_size > 1000


def test_each_profile_writes_only_its_own_section_of_the_results_page():
    from hil.compare import update_page

    row = {"fell": True, "com_error_rms_mm": 60.0, "com_error_max_mm": 187.0}
    fd = markdown({"none": row}, {}, RunConfig(), "hil compare")
    classic = markdown({"none": row}, {}, RunConfig(profile="classic"), "hil compare --profile c")
    assert "sine:roll_amp=15,pitch_amp=0" in classic  # the profile's default ramp, resolved
    page = update_page("", "fd", fd)
    assert page.startswith("# Results") and page.count("profile fd: generated") == 1
    end = "<!-- end hil compare --profile fd -->"
    page = page.replace(end, end + "\n\nBy hand (fd).")
    page = update_page(page, "classic", classic)
    again = update_page(page, "fd", fd.replace("60.000", "61.000"))
    assert "By hand (fd)." in again and again.count("profile classic: generated") == 1
    assert "61.000" in again and again.count("60.000") == 1  # classic's row kept, fd's replaced
    assert again.index("profile fd: generated") < again.index("By hand (fd).")
    assert again.index("By hand (fd).") < again.index("profile classic: generated")
