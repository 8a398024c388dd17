"""Sensor models against their configuration, alone and inside the world."""

import math
import pickle

import numpy as np
import pytest

from robot_emu import hoap3
from robot_emu.sensors import (
    DEG,
    G_MPS2,
    AccelConfig,
    Accelerometer,
    EncoderConfig,
    Encoders,
    FootForceSensors,
    FsrConfig,
    Gyro,
    GyroConfig,
    SensorConfig,
    SensorSuite,
)
from robot_emu.world import World, WorldConfig

DT = 0.001
QUIET_GYRO = GyroConfig(scale_sigma=0, bias_sigma_radps=0, bias_rw_radps_sqrt_s=0, cutoff_hz=0,
                        noise_counts=0)  # fmt: skip


def rng(seed=0):
    return np.random.default_rng(seed)


def test_encoder_counts_are_209_per_degree_zero_at_zero():
    enc = Encoders(EncoderConfig(), rng())
    q = np.radians(np.linspace(-90, 90, 21))
    c = enc.sample(q, DT)
    assert c.dtype == np.int64
    assert np.array_equal(c, np.rint(np.degrees(q) * 209).astype(np.int64))
    assert np.array_equal(enc.sample(np.zeros(21), DT), np.zeros(21, dtype=np.int64))
    assert np.max(np.abs(enc.to_si(c) - q)) <= 0.5 / hoap3.COUNTS_PER_RAD + 1e-15


def test_gyro_white_noise_sigma_on_still_input():
    cfg = GyroConfig(scale_sigma=0, bias_sigma_radps=0, bias_rw_radps_sqrt_s=0)
    g = Gyro(cfg, rng(1))
    c = np.array([g.sample(np.zeros(3), DT) for _ in range(20000)])
    sigma = c.std(axis=0)
    expected = math.sqrt(1.5**2 + 1 / 12)  # noise plus quantisation
    assert np.all(np.abs(sigma - expected) < 0.05 * expected)
    assert np.all(np.abs(c.mean(axis=0)) < 0.05)


def test_gyro_turn_on_bias_statistics():
    cfg = GyroConfig()
    biases = np.array([Gyro(cfg, rng(s)).turn_on_bias_radps for s in range(600)])
    assert abs(biases.mean()) < 4 * 0.5 * DEG / math.sqrt(biases.size)
    assert biases.std() == pytest.approx(0.5 * DEG, rel=0.08)
    # the output of a still gyro averages to its bias (in counts)
    g = Gyro(GyroConfig(bias_rw_radps_sqrt_s=0, scale_sigma=0), rng(7))
    g.reset(np.zeros(3))
    c = np.array([g.sample(np.zeros(3), DT) for _ in range(4000)])
    assert np.allclose(c.mean(axis=0), g.bias_radps / cfg.radps_per_count, atol=0.1)


def test_gyro_bias_random_walk_grows_as_sqrt_time():
    cfg = GyroConfig(bias_sigma_radps=0, bias_rw_radps_sqrt_s=1e-3)
    ends = []
    for s in range(200):
        g = Gyro(cfg, rng(s))
        for _ in range(1000):  # 1 s
            g.sample(np.zeros(3), DT)
        ends.append(g.bias_radps)
    assert np.std(ends) == pytest.approx(1e-3 * math.sqrt(1.0), rel=0.1)


def test_gyro_quantisation_step_and_saturation():
    g = Gyro(QUIET_GYRO, rng())
    step = 0.198 * DEG
    rates = np.linspace(0, 20 * step, 500)
    c = np.array([g.sample(np.array([r, -r, 0.0]), DT)[0:2] for r in rates])
    assert set(np.diff(c[:, 0])) <= {0, 1} and set(np.diff(c[:, 1])) <= {0, -1}
    assert c[-1, 0] == 20
    assert g.to_si(np.array([1]))[0] == pytest.approx(step)
    sat = g.sample(np.radians([200.0, -200.0, 99.0]), DT)
    assert list(sat) == [505, -505, round(99 / 0.198)]


def test_gyro_scale_error_and_lowpass_time_constant():
    g = Gyro(GyroConfig(scale_sigma=0.1, bias_sigma_radps=0, bias_rw_radps_sqrt_s=0,
                        noise_counts=0), rng(3))  # fmt: skip
    assert np.std(g.scale - 1) > 0  # drawn per axis
    g.reset(np.zeros(3))
    x = np.full(3, 50 * DEG)
    tau_steps = round(1 / (2 * math.pi * 10) / DT)  # 16 ms
    out = [g.sample(x, DT) for _ in range(200)]
    final = g.scale * x / g.config.radps_per_count
    frac = out[tau_steps - 1] / final
    assert np.allclose(frac, 1 - math.exp(-1), atol=0.03)
    assert np.allclose(out[-1], np.rint(final), atol=1)


def test_accel_noise_offset_quantisation_and_saturation():
    cfg = AccelConfig(offset_sigma_mps2=0.0, cutoff_hz=0.0)
    a = Accelerometer(cfg, rng(2))
    f = np.array([0.0, 0.0, G_MPS2])
    c = np.array([a.sample(f, DT) for _ in range(20000)])
    assert c.std(axis=0) == pytest.approx(math.sqrt(1 + 1 / 12), rel=0.05)
    assert c[:, 2].mean() == pytest.approx(1 / 0.0127, abs=0.05)
    assert a.to_si(np.array([1]))[0] == pytest.approx(0.0127 * G_MPS2)
    quiet = Accelerometer(AccelConfig(offset_sigma_mps2=0, noise_counts=0, cutoff_hz=0), rng())
    assert list(quiet.sample(np.array([5 * G_MPS2, -5 * G_MPS2, 0.0]), DT)) == [299, -299, 0]
    offs = np.array([Accelerometer(AccelConfig(), rng(s)).offset_mps2 for s in range(500)])
    assert offs.std() == pytest.approx(0.002 * G_MPS2, rel=0.1)


def _moment_check(fsr, side, pts, f):
    got = np.array(fsr.distribute(side, pts, f))
    pos = fsr.positions_m(side)
    assert got.sum() == pytest.approx(sum(f))
    cop = np.array(f) @ np.array(pts)[:, 1:] / sum(f)  # (y, z) of the contacts' own CoP
    np.testing.assert_allclose(got @ pos[:, 1:] / got.sum(), cop, rtol=0, atol=1e-12)
    return got


def test_fsr_linear_distribution_preserves_force_and_moment():
    fsr = FootForceSensors(FsrConfig(), rng())
    front, rear = fsr.front_m, fsr.rear_m
    out_y, in_y = fsr.lateral_m["R"]
    # default: the sensors are the sole corners (where the sole box touches the platform)
    half_l, half_w = hoap3.SOLE_LENGTH_M / 2, hoap3.SOLE_WIDTH_M / 2
    assert front == pytest.approx(half_l) and rear == pytest.approx(-half_l)
    assert out_y == pytest.approx(half_w) and in_y == pytest.approx(-half_w)
    assert fsr.lateral_m["L"] == (-out_y, -in_y)  # mirrored: the foot frames share axes
    np.testing.assert_allclose(fsr.positions_m("R")[0], [0, out_y, front])
    np.testing.assert_allclose(fsr.positions_m("L")[3], [0, -in_y, rear])
    # a point on a sensor loads only that sensor
    assert fsr.distribute("R", [(0, out_y, front)], [10.0]) == pytest.approx([10, 0, 0, 0])
    assert fsr.distribute("R", [(0, in_y, rear)], [10.0]) == pytest.approx([0, 0, 0, 10])
    assert fsr.distribute("L", [(0, -out_y, rear)], [10.0]) == pytest.approx([0, 0, 10, 0])
    mid = ((front + rear) / 2, (out_y + in_y) / 2)
    assert fsr.distribute("R", [(0, mid[1], mid[0])], [8.0]) == pytest.approx([2, 2, 2, 2])
    # any points on the sole: sum and CoP kept, no negative share
    r = rng(3)
    for side in ("R", "L"):
        pts = [(0.0, r.uniform(-half_w, half_w), r.uniform(-half_l, half_l)) for _ in range(4)]
        f = r.uniform(0.5, 20.0, 4).tolist()
        assert min(_moment_check(fsr, side, pts, f)) >= 0


def test_fsr_real_pad_positions_are_linear_not_clamped():
    # The [DER] pad positions of the real robot: a sole corner lies outside the rectangle; the
    # split is still exact in force and moment (one share goes negative, no clamping).
    fsr = FootForceSensors(FsrConfig(front_from_ankle_m=0.0555, rear_from_ankle_m=-0.0275,
                                     edge_inset_m=0.013), rng())  # fmt: skip
    assert fsr.front_m == pytest.approx(0.0555 - 0.014)
    assert fsr.lateral_m["R"][0] == pytest.approx(0.0365 - 0.013)
    got = _moment_check(fsr, "R", [(0, 0.0365, 0.054), (0, -0.0365, -0.054), (0, 0.01, 0.02)],
                        [3.0, 4.0, 5.0])  # fmt: skip
    assert min(got) < 0
    with pytest.raises(ValueError, match="rear_from_ankle_m"):
        FsrConfig(front_from_ankle_m=-0.05)
    with pytest.raises(ValueError, match="edge_inset_m"):
        FsrConfig(edge_inset_m=0.05)


def test_fsr_noise_and_no_negative_values():
    fsr = FootForceSensors(FsrConfig(noise_sigma_n=0.05), rng(4))
    c = np.array([fsr.sample(np.array([0.0] * 4 + [20.0] * 4), DT) for _ in range(5000)])
    assert c.min() >= 0
    si = fsr.to_si(c)
    assert si[:, 4:].std() == pytest.approx(0.05, rel=0.1)
    assert si[:, 4:].mean() == pytest.approx(20.0, abs=0.005)


@pytest.mark.parametrize(
    ("factory", "needle"),
    [
        (lambda: GyroConfig(noise_counts=-1), "noise_counts"),
        (lambda: GyroConfig(cutoff_hz=float("nan")), "cutoff_hz"),
        (lambda: GyroConfig(radps_per_count=0), "radps_per_count"),
        (lambda: AccelConfig(offset_sigma_mps2=-0.1), "offset_sigma_mps2"),
        (lambda: FsrConfig(n_per_count=0), "n_per_count"),
        (lambda: EncoderConfig(counts_per_rad=-1), "counts_per_rad"),
    ],
)
def test_bad_sensor_configs(factory, needle):
    with pytest.raises(ValueError, match=needle):
        factory()


def test_suite_seeding():
    def run(seed):
        s = SensorSuite(SensorConfig(), np.random.SeedSequence(seed))
        return [s.sample(0.0, np.zeros(21), np.zeros(3), np.array([0, 0, G_MPS2]),
                         np.full(8, 10.0), DT) for _ in range(20)]  # fmt: skip

    a, b, c = run(1), run(1), run(2)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.gyro_counts, y.gyro_counts)
        assert np.array_equal(x.fsr_counts, y.fsr_counts)
    assert any(not np.array_equal(x.gyro_counts, y.gyro_counts) for x, y in zip(a, c, strict=True))


def test_readings_si_values_are_the_models_conversions_and_read_only():
    s = SensorSuite(SensorConfig(), np.random.SeedSequence(3))
    q = np.linspace(-1.0, 1.0, 21)
    r = s.sample(0.25, q, np.array([0.1, -0.2, 0.3]), np.array([0.5, 0, G_MPS2]),
                 np.arange(8) * 3.0, DT)  # fmt: skip
    assert r.t_s == 0.25
    for si, counts, scale in (
        (r.joint_pos_rad, r.encoder_counts, 1.0 / s.config.encoder.counts_per_rad),
        (r.gyro_radps, r.gyro_counts, s.config.gyro.radps_per_count),
        (r.accel_mps2, r.accel_counts, s.config.accel.mps2_per_count),
        (r.fsr_n, r.fsr_counts, s.config.fsr.n_per_count),
    ):
        assert counts.dtype == np.int64
        np.testing.assert_allclose(si, counts * scale, rtol=1e-15, atol=0)
    assert r.joint_pos_rad is r.joint_pos_rad  # converted once
    np.testing.assert_allclose(r.joint_pos_rad, q, rtol=0, atol=0.5 / (209 * 180 / math.pi))
    with pytest.raises(AttributeError, match="read-only"):
        r.gyro_counts = np.zeros(3, dtype=np.int64)
    assert "gyro_counts" in repr(r)
    r2 = pickle.loads(pickle.dumps(r))
    for name in r.FIELDS:
        np.testing.assert_array_equal(getattr(r2, name), getattr(r, name))


# ----------------------------------------------------------------------------- in the world


@pytest.fixture(scope="module")
def tilted():
    w = World(WorldConfig(seed=5, ramp="constant:roll=8,pitch=-5"))
    yield w
    w.close()


@pytest.fixture(scope="module")
def level():
    w = World(WorldConfig(seed=6, ramp="constant:roll=0,pitch=0"))
    yield w
    w.close()


def _run(w, n):
    reads, truths = [], []
    q = hoap3.DEFAULT_POSTURE_BUS_RAD
    for _ in range(n):
        w.set_joint_targets(q)
        w.step()
        reads.append(w.sense())
        truths.append(w.truth())
    return reads, truths


def test_accel_measures_gravity_direction_on_tilted_ramp(tilted):
    reads, truths = _run(tilted, 400)
    assert not truths[-1].fell
    f = np.mean([r.accel_mps2 for r in reads], axis=0)
    g_imu = truths[-1].chest_R.T @ np.array([0.0, 0.0, 9.81])
    cosang = f @ g_imu / np.linalg.norm(f) / np.linalg.norm(g_imu)
    assert math.degrees(math.acos(min(1.0, cosang))) < 1.0
    assert np.linalg.norm(f) == pytest.approx(9.81, rel=0.02)
    # the ramp tilt is visible: lateral component from the 8 deg roll
    assert abs(f[1]) > 0.5 * 9.81 * math.sin(math.radians(8))


def test_still_robot_gyro_noise_and_fsr_weight(level):
    reads, truths = _run(level, 1500)
    assert not truths[-1].fell
    g = np.array([r.gyro_counts for r in reads], dtype=float)
    true_w = np.array([t.gyro_true_radps for t in truths])
    assert np.max(np.abs(true_w)) < 0.03  # standing still (small settling sway)
    # white noise: first differences remove the slow (filtered) true signal
    sigma = np.diff(g, axis=0).std(axis=0) / math.sqrt(2)
    assert np.all(np.abs(sigma - math.sqrt(1.5**2 + 1 / 12)) < 0.12)
    q = GyroConfig().radps_per_count
    bias = level.sensors.gyro.bias_radps
    assert np.allclose(g.mean(axis=0), (bias + true_w.mean(axis=0)) / q, atol=0.3)
    fsr = np.array([r.fsr_n for r in reads])
    weight = level.total_mass_kg * 9.81
    assert fsr.sum(axis=1).mean() == pytest.approx(weight, rel=0.01)
    assert fsr.min() >= 0.0
    assert np.all(fsr.mean(axis=0) > 2.0)  # every sensor carries load when standing
    enc = np.array([r.encoder_counts for r in reads[-1:]])[0]
    q = truths[-1].q_rad
    assert np.array_equal(enc, np.rint(q * hoap3.COUNTS_PER_RAD).astype(np.int64))
