"""The emulator device node against a minimal controller thread on a python-can virtual bus."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

import canlink
from robot_emu.hoap3 import COUNTS_PER_RAD, DEFAULT_POSTURE_RAD
from robot_emu.node import EmulatorConfig, EmulatorNode
from robot_emu.trace import COLUMNS

RAMP = "sine:roll_amp=5,pitch_amp=3,roll_period=2,pitch_period=1.5,ramp_in=0.2"


class Peer(threading.Thread):
    """Answers each complete SensorPacket with a posture that depends on what it read."""

    def __init__(self, spec: str, profile: str = "fd") -> None:
        super().__init__(daemon=True)
        c = canlink.load_contract(profile)
        self.bus = canlink.open_bus(spec, fd=c.is_fd)
        self.rx, self.tx = c.controller_rx(), c.controller_tx()
        self.q0 = np.rint(
            np.array([DEFAULT_POSTURE_RAD[j] for j in c.bus_joints]) * COUNTS_PER_RAD
        ).astype(np.int64)
        self.heard: list[tuple[int, bytes]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(0.02)
            if msg is None:
                continue
            self.heard.append((msg.arbitration_id, bytes(msg.data)))
            ev = self.rx.feed(msg)
            if isinstance(ev, canlink.SensorPacket):
                q = self.q0 + (ev.q_counts - self.q0) // 3
                if ev.gyro_counts is not None:
                    q[0] += int(ev.gyro_counts[0])
                for m in self.tx.command(canlink.CommandPacket(ev.cycle, q, 0)):
                    self.bus.send(m)

    def close(self) -> None:
        self.stop.set()
        self.join(5.0)
        self.bus.shutdown()


def _run(
    seed: int,
    tag: str,
    profile: str = "fd",
    duration_s: float = 0.3,
    peer: bool = True,
    delay: int = 1,
):
    spec = f"virtual:emu-node-{os.getpid()}-{tag}"
    p = Peer(spec, profile) if peer else None
    node = EmulatorNode(
        EmulatorConfig(
            bus=spec,
            profile=profile,
            duration_s=duration_s,
            ramp=RAMP,
            seed=seed,
            lockstep_timeout_s=0.02 if not peer else 2.0,
            connect_timeout_s=0.02 if not peer else 10.0,
            missed_before_fast=3,
            lost_timeout_s=0.001,
            command_delay_cycles=delay,
        )
    )
    seen: list = []
    node.on_cycle = lambda k, truth, readings, targets, cmd: seen.append(
        (k, truth.com_world_m.copy(), truth.foot_pos_ramp_m.copy(), cmd)
    )
    if p is not None:
        p.start()
    try:
        out = node.run()
        # the robot does not wait for the answer to its last cycle: let the peer read it all
        deadline = time.monotonic() + 5.0
        while p is not None and len(p.heard) < out["frames_sent"] and time.monotonic() < deadline:
            time.sleep(0.005)
    finally:
        node.close()
        if p is not None:
            p.close()
    return out, node.trace.arrays(), (p.heard if p else []), seen


def test_same_seed_same_frames_bit_for_bit_other_seed_differs():
    out_a, tr_a, heard_a, _ = _run(3, "a")
    out_b, tr_b, heard_b, _ = _run(3, "b")
    _, _, heard_c, _ = _run(4, "c")
    assert out_a["commands_timed_out"] == out_b["commands_timed_out"] == 0
    # (no command answers a cycle before 0: the answer to k acts at tick k + 1)
    assert out_a["commands_accepted"] == out_a["cycles"] - 1 == 299
    assert len(heard_a) == out_a["frames_sent"] > 5 * 300
    assert heard_a == heard_b
    for col in COLUMNS:
        if col != "wall_s":
            np.testing.assert_array_equal(tr_a[col], tr_b[col], err_msg=col)
    # sensor noise is seeded: another seed gives other frames from the first cycle on
    assert heard_c[:6] != heard_a[:6] and len(heard_c) == len(heard_a)


def test_trace_rows_are_the_truth_the_node_saw():
    out, tr, _, seen = _run(0, "t")
    n = out["cycles"]
    assert set(tr) == set(COLUMNS) and all(len(tr[c]) == n for c in COLUMNS)
    np.testing.assert_array_equal(tr["cycle"], np.arange(n))
    np.testing.assert_allclose(tr["t_s"], np.arange(n) * 0.001, rtol=0, atol=1e-12)
    com = np.array([c for _, c, _, _ in seen])
    np.testing.assert_array_equal(np.stack([tr["com_x_m"], tr["com_y_m"], tr["com_z_m"]], 1), com)
    np.testing.assert_array_equal(tr["com_proj_x_m"], com[:, 0])
    feet = np.array([f for _, _, f, _ in seen])
    slip = np.sqrt(((feet[:, :, :2] - feet[0, :, :2]) ** 2).sum(axis=2).max(axis=1))
    np.testing.assert_allclose(tr["foot_slip_m"], slip, rtol=0, atol=1e-15)
    every = 10
    sampled = np.arange(n) % every == 0
    assert np.isfinite(tr["stability_margin_m"][sampled]).all()
    assert np.isnan(tr["stability_margin_m"][~sampled]).all()
    assert (tr["stability_margin_m"][sampled] > 0.02).all()  # standing, CoM well inside
    assert not tr["command_ok"][0] and tr["command_ok"][1:].all()  # the answer to k at k + 1
    assert not tr["servo_hold"].any() and not tr["fell"].any()
    assert (np.diff(tr["wall_s"]) > 0).all()


def test_classic_profile_two_physics_steps_per_cycle():
    out, tr, heard, _ = _run(1, "classic", profile="classic", duration_s=0.2)
    assert out["cycles"] == 100 and out["commands_accepted"] == 99
    np.testing.assert_allclose(np.diff(tr["t_s"]), 0.002, rtol=0, atol=1e-12)
    assert out["frames_rejected"] == 0 and len(heard) == out["frames_sent"]


def test_without_controller_commands_time_out_and_servos_hold():
    out, tr, _, seen = _run(0, "alone", duration_s=0.06, peer=False)
    assert out["cycles"] == 60 and out["commands_accepted"] == 0
    assert out["commands_timed_out"] == 60 and not out["connected"]  # every period closes
    assert not tr["command_ok"].any() and tr["servo_hold"][-1]  # hold after 20 ms
    assert all(cmd is None for *_, cmd in seen)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"mode": "fast"}, "mode"),
        ({"duration_s": 0.0}, "duration"),
        ({"duration_s": np.nan}, "duration"),
    ],
)
def test_bad_config_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        EmulatorNode(EmulatorConfig(bus=f"virtual:emu-bad-{os.getpid()}", **kw))


def test_trace_row_needs_its_truth_half_first():
    from robot_emu.trace import EmulatorTrace

    with pytest.raises(RuntimeError, match="no row begun"):
        EmulatorTrace().end(True, False)


def test_default_lockstep_applies_each_command_at_the_next_tick_deterministically():
    out_a, tr_a, heard_a, seen = _run(5, "pipe-a")
    out_b, tr_b, heard_b, _ = _run(5, "pipe-b")
    _, tr_strict, _, seen_strict = _run(5, "pipe-strict", delay=0)
    # (the peer may stop before it has read the last cycle's frames: compare what both heard)
    n = min(len(heard_a), len(heard_b))
    assert n > len(heard_a) - 10 and heard_a[:n] == heard_b[:n]
    for col in COLUMNS:
        if col != "wall_s":
            assert np.array_equal(tr_a[col], tr_b[col], equal_nan=True), col
    assert seen[0][3] is None  # no command answers a cycle before 0
    assert all(cmd is not None and cmd.cycle == k - 1 for k, _, _, cmd in seen[1:])
    assert out_a["commands_timed_out"] == 0 and out_a["commands_late"] == 0
    assert not np.array_equal(tr_a["com_x_m"], tr_strict["com_x_m"])  # the delay is real
    assert all(cmd is not None and cmd.cycle == k for k, _, _, cmd in seen_strict)


def test_frames_show_the_delay_command_k_arrives_before_sync_k_plus_1():
    """On the wire: SYNC(k), sensors(k), then the answer to k, then SYNC(k+1): the robot waits
    for the answer to k before it opens k+1, and applies it at that tick."""
    c = canlink.load_contract("fd")
    sync_id = c.specs["SYNC"].frame_id
    cmd_id = c.specs["JOINT_CMD"].frame_id
    spec = f"virtual:emu-node-{os.getpid()}-order"
    tap = canlink.open_bus(spec, fd=True)
    out, _, _, seen = _run(2, "order", duration_s=0.05)
    order = []
    while (m := tap.recv(0.0)) is not None:
        if m.arbitration_id in (sync_id, cmd_id):
            cyc = int.from_bytes(bytes(m.data[3:7]), "little")
            order.append(("S" if m.arbitration_id == sync_id else "C", cyc))
    tap.shutdown()
    syncs = [k for t, k in order if t == "S"]
    assert syncs == list(range(out["cycles"]))
    for k in range(out["cycles"] - 1):  # the answer to k lies between SYNC(k) and SYNC(k+1)
        i, j = order.index(("S", k)), order.index(("S", k + 1))
        assert ("C", k) in order[i:j]
    assert [cmd.cycle for _, _, _, cmd in seen[1:]] == list(range(out["cycles"] - 1))


def test_command_delay_other_than_0_or_1_is_refused():
    with pytest.raises(ValueError, match="command_delay_cycles"):
        EmulatorConfig(command_delay_cycles=2)
