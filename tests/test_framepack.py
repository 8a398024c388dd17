"""The compiled frame encoder (canlink.framepack) against the codec's per-message encoders and
cantools, byte for byte, over whole schedules."""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from canlink import load_contract
from canlink.contract import ARRAY_FIELDS
from canlink.framepack import FramePack

PROFILES = ("fd", "classic")


def _arrays(contract, values: np.ndarray, offsets: dict[str, int]) -> dict[str, list[int]]:
    """The codec encoders' per-field lists (clipped as _Tx._clip does)."""
    tx = contract.robot_tx()
    out = {}
    for f in ARRAY_FIELDS:
        a = offsets[f]
        out[f] = tx._clip(f"sensors.{f}", values[a : a + contract.field_sizes[f]])
    return out


@pytest.mark.parametrize("profile", PROFILES)
def test_every_cycle_of_a_schedule_matches_the_reference_encoders(profile):
    c = load_contract(profile)
    names = [s.name for s in c.groups["sensors"]] + [c.groups["sync"][0].name]
    pack = FramePack(c, names)
    tx = c.robot_tx()
    ref = {n: tx.reference_encoder(n) for n in names}
    rng = np.random.default_rng(7)
    db = cantools.database.load_file(str(c.path))
    for cycle in [*range(40), 255, 256, 1000, 2**32 - 1]:
        # raw counts well beyond every signal's range, so clipping is exercised too
        values = rng.integers(-40000, 70000, pack.n_values).astype(np.int64)
        got = pack.encode(cycle, values)
        due = [s for s in pack.specs if s.due(cycle)]
        assert [fid for fid, _ in got] == [s.frame_id for s in due]
        arrays = _arrays(c, values, pack.offsets)
        for (fid, data), spec in zip(got, due, strict=True):
            want = ref[spec.name](cycle, arrays, None)
            assert bytes(data) == bytes(want.data), (cycle, spec.name)
            db.decode_message(fid, bytes(data))  # cantools reads it


def test_clipped_values_are_counted():
    c = load_contract("fd")
    pack = FramePack(c, ["IMU_GYRO"])
    v = np.zeros(pack.n_values, dtype=np.int64)
    v[pack.offsets["gyro"]] = 10**6
    v[pack.offsets["gyro"] + 1] = -(10**6)
    pack.encode(0, v)
    assert pack.saturated == 2


def test_messages_with_scalar_signals_are_refused():
    c = load_contract("fd")
    with pytest.raises(ValueError, match="ROBOT_STATUS: scalar signals"):
        FramePack(c, ["ROBOT_STATUS"])


def test_robot_tx_sensor_frames_checks_its_vector():
    tx = load_contract("fd").robot_tx()
    with pytest.raises(ValueError, match="values: expected int64 counts of shape"):
        tx.sensor_frames(0, np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="values: expected int64"):
        tx.sensor_frames(0, np.zeros(tx.n_sensor_values))
