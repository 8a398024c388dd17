"""A bus that fails under a node (what `ip link set vcan0 down` does to SocketCAN): the node
stops at once with the error noted in its summary, instead of raising out of its loop.

Runs on any host with python-can's `virtual` bus, whose send and recv raise CanOperationError
once it is shut down. The SocketCAN case end to end (`hil run`, one-line error, the log) is in
tests/test_socketcan.py (in the guest).
"""

from __future__ import annotations

import os
import threading

from controller.node import ControllerConfig, ControllerNode
from robot_emu import HOAP3_URDF
from robot_emu.node import EmulatorConfig, EmulatorNode


def test_emulator_stops_when_its_bus_fails_mid_run():
    spec = f"virtual:busfail-emu-{os.getpid()}"
    node = EmulatorNode(EmulatorConfig(bus=spec, duration_s=1.0, lockstep_timeout_s=0.002,
                                       connect_timeout_s=0.002, lost_timeout_s=0.001))  # fmt: skip
    cycles = []

    def hook(k, *_):
        cycles.append(k)
        if k == 20:
            node.bus.shutdown()  # cycle 21's SYNC cannot be sent

    node.on_cycle = hook
    try:
        out = node.run()
    finally:
        node.close()
    assert out["bus_error"] == "Cannot operate on a closed bus"
    assert cycles[-1] == 21 and out["cycles"] == 22  # the failing cycle ends, then it stops
    assert out["frames_sent"] == 21 * 5 + 3  # SYNC + 4 sensor frames per cycle, 3 statuses


def test_controller_stops_when_its_bus_fails():
    spec = f"virtual:busfail-ctrl-{os.getpid()}"
    node = ControllerNode(ControllerConfig(urdf_path=HOAP3_URDF, bus=spec, idle_timeout_s=30))
    timer = threading.Timer(0.3, node.bus.shutdown)
    timer.start()
    try:
        out = node.run()  # would wait for the robot for 30 s; the bus fails after 0.3 s
    finally:
        timer.cancel()
        node.close()
    assert out["bus_error"] == "Cannot operate on a closed bus" and out["cycles"] == 0


def test_a_healthy_run_reports_no_bus_error():
    spec = f"virtual:busfail-ok-{os.getpid()}"
    node = EmulatorNode(EmulatorConfig(bus=spec, duration_s=0.01, lockstep_timeout_s=0.001,
                                       connect_timeout_s=0.001, lost_timeout_s=0.001))  # fmt: skip
    try:
        out = node.run()
    finally:
        node.close()
    assert out["bus_error"] is None and out["cycles"] == 10
