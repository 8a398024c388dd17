"""The compiled sensor path (robot_emu._kernels) against the Python sensor models, bit for bit,
on a moving ramp in PyBullet; with and without fault wrappers."""

from __future__ import annotations

import numpy as np
import pytest

from robot_emu.faults import FaultySensor, Window
from robot_emu.world import World, WorldConfig

RAMP = "sine:roll_amp=5,pitch_amp=3,roll_period=2,pitch_period=1.5,ramp_in=0.2"


def _readings(compiled: bool, faults: bool, n: int = 400) -> list[tuple]:
    w = World(WorldConfig(seed=9, ramp=RAMP))
    try:
        w.sensors.compiled = compiled
        if faults:
            clock = lambda: w.t_s  # noqa: E731
            g = FaultySensor(w.sensors.gyro, clock, name="gyro")
            g.add(Window("spike", 0.05, 0.08, axis=1, value=40))
            g.add(Window("stuck", 0.15, 0.2))
            w.sensors.gyro = g
            f = FaultySensor(w.sensors.fsr, clock, name="fsr")
            f.add(Window("dead", 0.1, 0.3, axis=2))
            w.sensors.fsr = f
        out = []
        q0 = w.bus_joint_positions_rad()
        for k in range(n):
            r = w.sense()
            out.append(
                tuple(
                    np.asarray(a).copy()
                    for a in (r.encoder_counts, r.gyro_counts, r.accel_counts, r.fsr_counts)
                )
            )
            w.set_joint_targets(q0 + 0.05 * np.sin(0.02 * k))
            w.step()
        return out
    finally:
        w.close()


@pytest.mark.parametrize("faults", [False, True], ids=["stock", "fault-wrapped"])
def test_compiled_sensors_equal_the_python_models_bit_for_bit(faults):
    fast, ref = _readings(True, faults), _readings(False, faults)
    for k, (a, b) in enumerate(zip(fast, ref, strict=True)):
        for name, x, y in zip(("encoders", "gyro", "accel", "fsr"), a, b, strict=True):
            assert x.dtype == y.dtype == np.int64, name
            np.testing.assert_array_equal(x, y, err_msg=f"cycle {k} {name}")
    # the run moved every channel (a test on constant readings would prove little)
    for i in range(4):
        assert len({tuple(r[i]) for r in fast}) > 20


def test_a_replaced_model_runs_its_own_sample():
    w = World(WorldConfig(seed=1))
    try:

        class Fixed:
            config = w.sensors.gyro.config

            def sample(self, true, dt_s):
                return np.array([1, 2, 3], dtype=np.int64)

        w.sensors.gyro = Fixed()
        r = w.sense()
        np.testing.assert_array_equal(r.gyro_counts, [1, 2, 3])
        assert r.accel_counts.shape == (3,)
    finally:
        w.close()
