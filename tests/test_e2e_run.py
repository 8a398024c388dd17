"""End to end: `hil run` starts the emulator and the controller as processes over udp_multicast."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
KEYS = (
    "fell sim_time_s wall_time_s realtime_factor com_error_rms_mm com_error_max_mm "
    "stability_margin_min_mm slope_error_rms_deg slope_error_max_deg cycle_time_p50_us "
    "cycle_time_p99_us deadline_misses frames_lost frames_rejected bus_load_pct "
    "foot_slip_max_mm log"
).split()


def bus_spec(offset: int) -> str:
    """A port of this test process's own, so concurrent test runs never hear each other."""
    return f"udp_multicast:{GROUP}@{20000 + (os.getpid() * 7 + offset) % 20000}"


def hil_run(*args: str, timeout: float = 300) -> tuple[int, dict | None, str]:
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "run", "--json", "--no-log", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    out = None
    if proc.stdout.strip():
        out = json.loads(proc.stdout.strip().splitlines()[-1])
    return proc.returncode, out, proc.stderr


@pytest.mark.slow
def test_hil_run_default_ramp_stays_up_with_the_kalman_controller():
    rc, out, err = hil_run("--duration", "5", "--bus", bus_spec(1))
    assert out is not None, err
    assert rc == 0 and out["fell"] is False, out
    for key in KEYS:
        assert key in out
    assert out["sim_time_s"] == pytest.approx(5.0)
    assert out["frames_lost"] == 0 and out["frames_rejected"] == 0
    assert out["com_error_max_mm"] < 15.0
    assert out["stability_margin_min_mm"] > 20.0
    assert out["foot_slip_max_mm"] < 1.0
    assert out["cycle_time_p50_us"] > 0


@pytest.mark.slow
def test_none_falls_on_a_slope_that_sesc_kf_survives():
    # 12 deg of pitch reached smoothly: the uncontrolled robot tips at about 7 deg.
    ramp = "sine:roll_amp=0,pitch_amp=12,pitch_period=24,ramp_in=1"
    rc_none, none, err = hil_run(
        "--duration", "7", "--ramp", ramp, "--controller", "none", "--bus", bus_spec(2)
    )
    assert none is not None, err
    assert rc_none == 1 and none["fell"] is True
    rc_kf, kf, err = hil_run("--duration", "7", "--ramp", ramp, "--bus", bus_spec(3))
    assert kf is not None, err
    assert rc_kf == 0 and kf["fell"] is False
    assert kf["com_error_max_mm"] < none["com_error_max_mm"]


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--duration", "-1"], "--duration"),
        (["--ramp", "wobble:amp=3"], "wobble"),
        (["--ramp", "sine:amp=45"], "amp"),
        (["--bus", "udp_multicast:" + ".".join(("239", "0", "0", "1"))], "ff11"),  # refused
        (["--config", "/nonexistent/run.toml"], "--config"),
        (["--wire-timing", "--realtime"], "lockstep only"),
        (["--wire-data-bitrate", "10"], "--wire-data-bitrate"),
        (["--wire-latency-us", "-5"], "--wire-latency-us"),
        (["--strict-lockstep", "--realtime"], "--strict-lockstep"),
        (["--strict-lockstep", "--pipeline"], "--strict-lockstep and --pipeline"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle):
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "run", "--no-log", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert "Traceback" not in proc.stderr
    assert needle in lines[-1]
    assert proc.stdout.strip() == ""


def test_bad_config_table_is_named(tmp_path):
    cfg = tmp_path / "run.toml"
    cfg.write_text("[law]\ncom_gain_per_s = 3.0\nwobble = 1\n")
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "run", "--no-log", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "[law]" in proc.stderr and "wobble" in proc.stderr
