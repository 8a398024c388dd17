"""The classic profile's configuration (issue 16): its default ramp, the warning for pitch, the
emulator at a 2 ms bus cycle (sensor filters, servo targets, arm servos), the estimator with a
250 Hz accelerometer, and a short run of the whole stack on the frontal ramp."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from estimator import SlopeEstimator
from estimator.config import DEG
from estimator.simulate import SimConfig, simulate
from hil.session import RunConfig, pitch_warning
from robot_emu import hoap3
from robot_emu.ramp import (
    DEFAULT_RAMP_SPEC,
    RampSpecError,
    default_ramp_spec,
    max_pitch_deg,
    parse_ramp,
    resolve_ramp_spec,
)
from robot_emu.sensors import GyroConfig, SensorConfig
from robot_emu.world import World, WorldConfig

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
PITCHED = "sine:roll_amp=10,pitch_amp=5,roll_period=12,pitch_period=10"


def bus_spec(offset: int) -> str:
    """A port of this test process's own, so concurrent test runs never hear each other."""
    return f"udp_multicast:{GROUP}@{20000 + (os.getpid() * 7 + offset) % 20000}"


# ------------------------------------------------------------------ default ramps, warning


def test_each_profile_has_a_default_ramp_its_joints_can_balance():
    assert default_ramp_spec("fd") == DEFAULT_RAMP_SPEC
    classic = parse_ramp(default_ramp_spec("classic"))
    t = np.arange(0.0, 30.0, 0.01)
    roll, pitch, roll_rate, _ = classic.evaluate(t)
    assert np.degrees(np.abs(roll).max()) == pytest.approx(15.0, abs=1e-3)
    assert np.abs(pitch).max() == 0.0
    assert roll[0] == 0.0 and roll_rate[0] == 0.0  # starts level and at rest
    assert max_pitch_deg(parse_ramp(DEFAULT_RAMP_SPEC), 30.0) == pytest.approx(15.0, abs=1e-2)
    assert resolve_ramp_spec("default", "classic") == default_ramp_spec("classic")
    assert resolve_ramp_spec(PITCHED, "classic") == PITCHED
    with pytest.raises(RampSpecError, match="accepted are fd, classic"):
        default_ramp_spec("can-xl")


def test_a_pitched_ramp_on_classic_gets_a_one_line_warning(capsys):
    from hil.commands._common import warn_pitch

    msg = pitch_warning(PITCHED, "classic", 30.0)
    assert msg is not None and "\n" not in msg
    assert "pitches up to 5 deg" in msg and "roll joints" in msg
    assert pitch_warning("default", "fd", 30.0) is None  # fd balances pitch
    assert pitch_warning("default", "classic", 30.0) is None  # roll only
    assert pitch_warning("sine:roll_amp=15,pitch_amp=0", "classic", 30.0) is None
    assert pitch_warning("constant:roll=3,pitch=2", "classic", 5.0) is not None
    assert pitch_warning("constant:roll=3,pitch=0.01", "classic", 5.0) is None  # tolerance
    warn_pitch("run", RunConfig(ramp=PITCHED, profile="classic", duration_s=10.0))
    err = capsys.readouterr().err
    assert err.startswith("hil run: warning: ramp ") and err.count("\n") == 1
    warn_pitch("run", RunConfig(ramp="default", profile="classic", duration_s=10.0))
    assert capsys.readouterr().err == ""


def test_soak_and_compare_take_the_profile_and_warn_before_starting():
    """Through the real command line; a bad value after the warning stops it before any run."""
    for cmd in (
        ["soak", "--profile", "classic", "--ramp", PITCHED, "--faults", "nosuchplan"],
        ["compare", "--profile", "classic", "--ramp", PITCHED, "--static-controllers", "x"],
    ):
        proc = subprocess.run(
            [sys.executable, "-m", "hil.cli", *cmd], capture_output=True, text=True, timeout=120
        )
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2, proc.stderr
        assert any(line.startswith(f"hil {cmd[0]}: warning: ramp ") for line in lines), lines
        assert lines[-1].startswith(f"hil {cmd[0]}: error: "), lines


# ------------------------------------------------------------------ the emulator at 2 ms


def _nyquist_amplitude(x: np.ndarray) -> np.ndarray:
    """Amplitude of the alternating (period-2-steps) component of each column."""
    sign = (-1.0) ** np.arange(len(x))
    return np.abs((x * sign[:, None]).mean(axis=0))


def test_sensor_filters_advance_by_the_time_since_the_last_sample():
    """A world sensed every second step (the classic bus cycle) must read what a world sensed
    every step reads at the same instants: the gyro's 10 Hz filter advances by the elapsed
    2 ms, not by one 1 ms step per sample (that would make it a 5 Hz filter)."""
    quiet = SensorConfig(gyro=GyroConfig(noise_counts=0.0, bias_rw_radps_sqrt_s=0.0))
    cfg = WorldConfig(seed=4, ramp="sine:roll_amp=5,pitch_amp=0,roll_period=2", sensors=quiet)
    every, second = World(cfg), World(cfg)
    a, b = [], []
    for k in range(600):
        for w in (every, second):
            w.set_joint_targets(hoap3.DEFAULT_POSTURE_BUS_RAD)
        ra = every.sense()
        rb = second.sense() if k % 2 == 0 else None
        if rb is not None:
            a.append(ra.gyro_counts)
            b.append(rb.gyro_counts)
        every.step()
        second.step()
    a, b = np.array(a), np.array(b)
    assert np.abs(a[:, 0]).max() > 50  # the roll rate is there: up to 15.7 deg/s = 79 counts
    assert np.abs(a - b).max() <= 1


def test_servo_targets_ramp_over_the_steps_of_a_bus_cycle():
    """Targets that jump once per 2 ms shake the body at 500 Hz (which a 2 ms sample aliases
    into a constant); ramped over the cycle's two physics steps they do not."""
    q0 = np.asarray(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float)
    names = list(hoap3.BUS_JOINTS)
    legs = [names.index(j) for j in hoap3.FRONTAL_JOINTS if "SAA" not in j]
    sign = np.array([-1.0 if "LAA" in names[i] else 1.0 for i in legs])  # hips -a, ankles +a
    amp = {}
    for over in (1, 2):
        w = World(WorldConfig(seed=0, ramp="constant:roll=0,pitch=0"))
        rates = []
        for k in range(800):  # the legs lean sideways at 10 deg/s, new targets every 2 ms
            if k % 2 == 0:
                q = q0.copy()
                q[legs] += sign * np.radians(10.0) * min(k * 1e-3, 1.5)
                w.set_joint_targets(q, over_steps=over)
            w.step()
            if k >= 400:
                rates.append(w.truth().gyro_true_radps)
        amp[over] = np.degrees(_nyquist_amplitude(np.array(rates))).max()
    assert amp[1] > 0.3  # deg/s at 500 Hz: the artefact is real ...
    assert amp[2] < 0.3 * amp[1]  # ... and the ramp removes most of it


def test_a_raised_arm_does_not_chatter():
    """The explicit PD of the arm servos is capped for the arm's current posture: with the left
    arm raised sideways the shoulder pitch has 7 % of its default inertia, and caps computed at
    the default posture made the arm (and the chest gyro) chatter at 500 Hz."""
    w = World(WorldConfig(seed=0, ramp="constant:roll=0,pitch=0"))
    q0 = np.asarray(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float)
    j = list(hoap3.BUS_JOINTS).index("L_SFE_L_SAA_joint")
    rates = []
    for k in range(1600):
        q = q0.copy()
        q[j] += np.radians(75.0) * min(k * 1e-3, 1.0)
        w.set_joint_targets(q)
        w.step()
        if k >= 1100:
            rates.append(w.truth().gyro_true_radps)
    assert abs(math.degrees(w.bus_joint_positions_rad()[j] - q0[j]) - 75.0) < 3.0
    assert np.degrees(_nyquist_amplitude(np.array(rates))).max() < 0.3  # was 18 deg/s


# ------------------------------------------------------------------ estimator at classic rates


def test_lever_arm_with_a_250_hz_accelerometer_on_a_500_hz_cycle():
    """The classic schedule: gyro every 2 ms cycle, accelerometer every second cycle. The
    lever-arm model differences the IMU position every cycle; it must not take the position
    step of two cycles for one (2x the velocity, 4x the acceleration)."""
    d = simulate(
        SimConfig(
            seed=5, dt_s=0.002, duration_s=12.0, sway_amp_rad=10 * DEG, sway_hz=1.0,
            gyro_bias0_radps=(0.5 * DEG, -0.5 * DEG, 0.3 * DEG),
        )
    )  # fmt: skip
    errs = {}
    for every in (1, 2):
        est = SlopeEstimator()
        e = np.zeros(len(d.t_s))
        for k in range(len(d.t_s)):
            accel = d.accel_mps2[k] if k % every == 0 else None
            out = est.step(
                d.gyro_radps[k], accel, d.R_ramp_imu[k], d.dt_s, p_ramp_imu_m=d.p_ramp_imu_m[k]
            )
            e[k] = max(abs(out.roll_rad - d.roll_rad[k]), abs(out.pitch_rad - d.pitch_rad[k]))
        errs[every] = float(np.degrees(np.sqrt(np.mean(e[d.t_s > 2.0] ** 2))))
    assert errs[2] < 0.25  # deg RMS
    assert errs[2] < 1.5 * errs[1] + 0.02  # half the samples, not a biased model


# ------------------------------------------------------------------ the whole stack


@pytest.mark.slow
def test_short_classic_run_on_the_frontal_ramp_stands():
    """hil run --profile classic on its default ramp up to its +-15 deg peak (3.5 s)."""
    proc = subprocess.run(
        [
            sys.executable, "-m", "hil.cli", "run", "--json", "--no-log", "--profile",
            "classic", "--duration", "4", "--bus", bus_spec(16),
        ],
        capture_output=True, text=True, timeout=400,
    )  # fmt: skip
    assert "pitches" not in proc.stderr  # the roll-only ramp draws no pitch warning
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0 and out["fell"] is False, out
    assert out["ramp_spec"] == default_ramp_spec("classic")
    assert out["sim_time_s"] == pytest.approx(4.0)
    assert out["frames_lost"] == 0 and out["frames_rejected"] == 0
    assert out["slope_error_rms_deg"] < 0.3
    # at 15 deg the joints' reach leaves ~20 mm (tests/test_controller_law.py), the oracle too
    assert out["com_error_max_mm"] < 25.0
    assert out["stability_margin_min_mm"] > 30.0


def test_classic_servos_do_not_time_out_on_a_2_ms_cycle():
    """The servo bank stamps commands in bus cycles: on classic a cycle is 2 ms, and stamping
    cycle k at k ms made every command look stale after 40 ms (servo_hold set every cycle)."""
    import canlink
    from robot_emu.node import EmulatorConfig, EmulatorNode

    node = EmulatorNode(EmulatorConfig(profile="classic", bus="virtual:classic-servo-test"))
    try:
        assert node.world.ramp.spec == default_ramp_spec("classic")  # hil emulate's default
        q = np.asarray(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float)
        dt = canlink.load_contract(profile="classic").cycle_s
        for k in range(100):  # one command per cycle
            node.servos.command(q, k)
            node.servos.tick(k * dt)
            assert not node.servos.hold, k
        node.servos.tick(100 * dt + 0.021)  # and a real silence still holds
        assert node.servos.hold
    finally:
        node.close()
