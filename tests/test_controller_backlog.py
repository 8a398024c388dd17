"""A controller that fell behind answers the robot's cycle of now, not every cycle it missed.

The real-time soak of 2026-12-24 fell after the controller stalled ~0.3 s and then answered
each queued SYNC in turn: every answer arrived after its tick, was dropped, and the servos held
for 365 ms. Here a real python-can virtual bus queues 40 cycles of the robot's frames before the
controller reads any (a stall), then the robot goes on one cycle at a time. Reference: the
frames on the bus, decoded by the robot's own receiver (canlink, from the DBC)."""

from __future__ import annotations

import os
import threading
import time

import numpy as np

import canlink
from canlink import SensorPacket
from controller.node import ControllerConfig, ControllerNode
from robot_emu import HOAP3_URDF
from robot_emu.hoap3 import DEFAULT_POSTURE_BUS_RAD

BACKLOG = 40


def _frames(tx, scales, cycle: int, rng) -> list:
    q = np.rint(np.asarray(DEFAULT_POSTURE_BUS_RAD) * scales.counts_per_rad).astype(np.int64)
    pitch = np.radians(10.0)  # the standing trunk leans 10 deg forward
    g = 9.80665 / scales.accel_mps2_per_count
    accel = np.rint(np.array([-np.sin(pitch), 0.0, np.cos(pitch)]) * g).astype(np.int64)
    pkt = SensorPacket(cycle, q, rng.integers(-3, 4, 3), accel, rng.integers(500, 3000, 8))
    return tx.sync(cycle) + tx.sensors(pkt)


def _answers(bus, rx, until_s: float, first: bool = False) -> list[int]:
    """Commands received until ``until_s`` (or, ``first``, until the first one)."""
    got = []
    while time.monotonic() < until_s and not (first and got):
        msg = bus.recv(timeout=0.01)
        if msg is None:
            continue
        ev = rx.feed(msg)
        if isinstance(ev, canlink.CommandPacket):
            got.append(ev.cycle)
    return got


def _pair(name: str, seed: int):
    """Our controller node and a robot's end of a virtual bus: (node, robot bus, tx, rx,
    scales, rng)."""
    spec = f"virtual:{name}-{os.getpid()}"
    contract = canlink.load_contract("fd")
    node = ControllerNode(ControllerConfig(urdf_path=HOAP3_URDF, bus=spec, idle_timeout_s=0.5))
    robot = canlink.open_bus(spec, fd=True)
    return (node, robot, contract.robot_tx(), contract.robot_rx(),
            canlink.sensor_scales(contract), np.random.default_rng(seed))  # fmt: skip


def test_a_stalled_controller_answers_the_newest_cycle_and_skips_the_backlog():
    node, robot, tx, rx, scales, rng = _pair("backlog", 0)
    try:
        for k in range(BACKLOG):  # queued while the controller is not reading (stalled)
            for m in _frames(tx, scales, k, rng):
                robot.send(m)
        out: dict = {}
        thread = threading.Thread(target=lambda: out.update(node.run()))
        thread.start()
        answers = _answers(robot, rx, time.monotonic() + 5.0, first=True)  # the backlog's
        answers += _answers(robot, rx, time.monotonic() + 0.2)
        for k in range(BACKLOG, BACKLOG + 20):  # then one cycle at a time, as the robot does
            for m in _frames(tx, scales, k, rng):
                robot.send(m)
            answers += _answers(robot, rx, time.monotonic() + 0.05)
        thread.join(timeout=10)
    finally:
        node.close()
        robot.shutdown()
    assert not thread.is_alive()
    # the backlog is answered once, at its newest cycle; every later cycle in turn
    assert answers == [BACKLOG - 1, *range(BACKLOG, BACKLOG + 20)]
    assert out["cycles_skipped"] == BACKLOG - 1 and out["cycles"] == 21
    assert out["frames_rejected"] == 0 and out["stale_cycles"] == 0


def test_a_servo_hold_on_robot_status_restarts_the_law_from_the_measured_posture():
    from canlink import StatusPacket

    node, robot, tx, rx, scales, rng = _pair("hold-resync", 1)
    calls = []
    restart = node.core.restart_law
    node.core.restart_law = lambda: (calls.append(node.core.law is not None), restart())
    try:
        out: dict = {}
        thread = threading.Thread(target=lambda: out.update(node.run()))
        thread.start()
        for k in range(30):
            frames = _frames(tx, scales, k, rng)
            if k % 10 == 0:  # the robot says it holds on cycle 20 only
                frames += tx.status(StatusPacket(k, 0, k == 20, k == 20, False, 0, 0, 0, 0))
            for m in frames:
                robot.send(m)
            _answers(robot, rx, time.monotonic() + 5.0, first=True)
        thread.join(timeout=10)
    finally:
        node.close()
        robot.shutdown()
    assert calls == [True] and out["hold_resyncs"] == 1 and out["cycles"] == 30
