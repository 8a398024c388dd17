"""What travels on the bus, as plain dataclasses of raw integer counts (no scaling).

Scaling to SI is given by the DBC factors (see docs/protocol.md): joint positions
pi/(180*209) rad per count, gyro 0.198 deg/s per count, accelerometer 0.0127 g per count,
FSR 0.01 N per count.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

HOLD_REQUEST = 0x01
"""CommandPacket.flags bit0: the controller asks the servos to hold their posture."""


class Mode(IntEnum):
    """ROBOT_STATUS.mode: how the robot steps its cycles."""

    LOCKSTEP = 0
    REALTIME = 1


class ControllerState(IntEnum):
    """CTRL_HEARTBEAT.state values (VAL_ table of the DBC)."""

    STARTING = 0
    RUNNING = 1
    HOLD = 2
    STOPPING = 3
    FAULT = 4


@dataclass
class Sync:
    """Start of bus cycle `cycle` (sent by the robot)."""

    cycle: int


@dataclass
class SensorPacket:
    """What the robot publishes in one cycle, raw counts.

    q_counts: int64 (len(bus_joints),) encoder counts, 209 per degree.
    gyro_counts: int64 (3,) 0.198 deg/s per count, trunk axes; None if not carried this cycle.
    accel_counts: int64 (3,) 0.0127 g per count (specific force); None if not carried.
    fsr_counts: int64 (8,) 0.01 N per count, order `canlink.joints.FSR_NAMES`; None if not carried.
    """

    cycle: int
    q_counts: np.ndarray
    gyro_counts: np.ndarray | None = None
    accel_counts: np.ndarray | None = None
    fsr_counts: np.ndarray | None = None


@dataclass
class CommandPacket:
    """Joint position targets answering SYNC(cycle). flags bit0 = hold_request, others reserved."""

    cycle: int
    q_counts: np.ndarray
    flags: int = 0


@dataclass
class StatusPacket:
    """Robot device status. Counters are uint16 on the wire and saturate at 65535."""

    cycle: int
    mode: int
    servo_hold: bool
    cmd_timeout: bool
    fell: bool
    commands_clamped: int
    commands_rejected: int
    frames_rejected: int
    deadline_misses: int
    #: Commands that arrived after their deadline; on the wire only where the profile's
    #: status frames carry it (fd), else 0.
    commands_late: int = 0


@dataclass
class HeartbeatPacket:
    """Controller liveness. state: ControllerState; flags bit0 sensors_stale, bit1 overrun."""

    cycle: int
    state: int
    flags: int
    compute_time_us: int
