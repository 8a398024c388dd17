"""ServoBank: clamping, rejection of bad commands, timeout hold; ServoConfig validation."""

import numpy as np
import pytest

from robot_emu import hoap3
from robot_emu.actuators import ServoBank, ServoConfig

Q0 = hoap3.DEFAULT_POSTURE_BUS_RAD


def test_valid_command_passes_through():
    bank = ServoBank()
    q = Q0 + 0.01
    res = bank.command(q, cycle=1)
    assert res.accepted and res.clamped == 0
    assert np.array_equal(bank.tick(0.001), q)
    assert not bank.hold


def test_clamps_to_joint_limits_and_counts():
    bank = ServoBank()
    q = Q0.copy()
    knee = hoap3.BUS_JOINTS.index("R_LFE_R_KN_joint")
    waist = hoap3.BUS_JOINTS.index("WAIST_CHEST_joint")
    q[knee] = 0.0  # below the 5 deg lower limit
    q[waist] = 3.0  # above 35 deg
    res = bank.command(q, cycle=1)
    assert res.accepted and res.clamped == 2
    out = bank.tick(0.001)
    assert out[knee] == hoap3.BUS_LOWER_RAD[knee] == pytest.approx(np.radians(5))
    assert out[waist] == hoap3.BUS_UPPER_RAD[waist]
    assert np.all(out >= hoap3.BUS_LOWER_RAD) and np.all(out <= hoap3.BUS_UPPER_RAD)
    bank.command(q, cycle=2)
    assert bank.clamped == 4


@pytest.mark.parametrize(
    "bad",
    [
        np.full(21, np.nan),
        np.concatenate([Q0[:20], [np.inf]]),
        Q0[:20],
        np.zeros(22),
        np.zeros((21, 1)),
    ],
)
def test_rejects_nan_inf_and_wrong_length_keeping_last_target(bad):
    bank = ServoBank()
    good = Q0 + 0.02
    bank.command(good, cycle=1)
    res = bank.command(bad, cycle=2)
    assert not res.accepted and res.reason
    assert bank.rejected == 1
    assert np.array_equal(bank.tick(0.002), good)


def test_timeout_holds_last_target_and_recovers():
    cfg = ServoConfig(timeout_s=0.020, cycle_s=0.001)
    bank = ServoBank(cfg)
    q = Q0 + 0.03
    bank.command(q, cycle=5)
    for k in range(6, 26):  # 20 ms after the command: not yet
        assert not np.any(np.isnan(bank.tick(k * 0.001)))
        assert not bank.hold
    held = bank.tick(0.026)
    assert bank.hold and bank.timeouts == 1
    assert np.array_equal(held, q)
    bank.command(np.full(21, np.nan), cycle=27)  # invalid commands do not end a hold
    bank.tick(0.027)
    assert bank.hold
    q2 = Q0 - 0.01
    bank.command(q2, cycle=28)
    assert not bank.hold
    assert np.array_equal(bank.tick(0.028), q2)


def test_timeout_from_start_without_any_command():
    bank = ServoBank()
    bank.tick(0.010)
    assert not bank.hold
    assert np.array_equal(bank.tick(0.021), Q0)
    assert bank.hold


def test_hold_measured_mode_uses_posture_at_timeout():
    bank = ServoBank(ServoConfig(hold_mode="measured"))
    bank.command(Q0, cycle=0)
    measured = Q0 + 0.05
    out = bank.tick(0.030, q_measured_rad=measured)
    assert bank.hold and np.array_equal(out, np.clip(measured, bank.lower_rad, bank.upper_rad))
    # later measurements do not move the held posture
    assert np.array_equal(bank.tick(0.031, q_measured_rad=Q0), out)


def test_returned_targets_are_copies():
    bank = ServoBank()
    out = bank.tick(0.0)
    out[:] = 0.0
    assert np.array_equal(bank.tick(0.0), Q0)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"timeout_s": 0.0}, "timeout_s"),
        ({"timeout_s": float("nan")}, "timeout_s"),
        ({"cycle_s": -1.0}, "cycle_s"),
        ({"hold_mode": "freeze"}, "hold_mode"),
        ({"mode": "torque"}, "mode"),
        ({"kp_nm_per_rad": -1.0}, "kp_nm_per_rad"),
        ({"torque_scale": float("inf")}, "torque_scale"),
    ],
)
def test_bad_servo_config(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        ServoConfig(**kwargs)


def test_bad_initial_target():
    with pytest.raises(ValueError, match="initial_target_rad"):
        ServoBank(initial_target_rad=np.zeros(3))


def test_command_counts_equals_command_of_the_converted_target():
    """The compiled bus-command path against ServoBank.command of the rad target (bit for bit),
    with values far outside the limits so that clamping counts too."""
    from robot_emu.hoap3 import COUNTS_PER_RAD, DEFAULT_POSTURE_BUS_RAD

    rng = np.random.default_rng(3)
    base = np.asarray(DEFAULT_POSTURE_BUS_RAD, dtype=float)
    for bus_idx in (np.arange(21), np.array([0, 1, 5, 6, 7, 11])):
        fast, ref = ServoBank(), ServoBank()
        for cycle in range(50):
            counts = rng.integers(-32768, 32768, bus_idx.size)
            n = fast.command_counts(counts, bus_idx.astype(np.intp), COUNTS_PER_RAD, base, cycle)
            q = base.copy()
            q[bus_idx] = counts.astype(float) / COUNTS_PER_RAD
            res = ref.command(q, cycle)
            assert n == res.clamped
            np.testing.assert_array_equal(fast.target_rad, ref.target_rad)
            t = 0.001 * cycle
            np.testing.assert_array_equal(fast.tick(t), ref.tick(t))
        assert fast.clamped == ref.clamped > 0
