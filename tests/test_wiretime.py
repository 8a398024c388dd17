"""Wire timing (canlink/wiretime.py): transmission time, ID arbitration, overload."""

from __future__ import annotations

import itertools

import can
import pytest

import canlink
from canlink.wiretime import WireModel, WireTimeBus, WireTimeError

_chan = itertools.count()


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _virtual():
    ch = f"wiretime-{next(_chan)}"
    return can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)


def _msg(frame_id: int, n: int, fd: bool = True) -> can.Message:
    return can.Message(
        arbitration_id=frame_id,
        data=bytes(n),
        is_extended_id=False,
        is_fd=fd,
        bitrate_switch=fd,
    )


@pytest.fixture(scope="module")
def fd():
    return canlink.load_contract("fd")


def test_a_frame_takes_its_busload_time_on_an_idle_bus(fd):
    clock = FakeClock()
    wire = WireModel.for_contract(fd, clock=clock)
    tx, rx = _virtual()
    bus = WireTimeBus(tx, wire)
    report = {m.name: m for m in canlink.bus_load(fd).messages}
    spec = fd.specs["JOINT_CMD"]
    bus.send(_msg(spec.frame_id, spec.length))
    frame_s = report["JOINT_CMD"].frame_us * 1e-6
    clock.t = frame_s * 0.999
    bus.poll()
    assert rx.recv(timeout=0) is None  # not all bits sent yet
    clock.t = frame_s * 1.001
    bus.poll()
    got = rx.recv(timeout=0)
    assert got is not None and got.arbitration_id == spec.frame_id
    assert wire.stats.by_id[spec.frame_id].latency_max_s == pytest.approx(frame_s, rel=1e-9)
    tx.shutdown(), rx.shutdown()


def test_lowest_id_wins_arbitration_and_a_started_frame_is_not_preempted():
    clock = FakeClock()
    wire = WireModel(1_000_000, fd=False, clock=clock)
    tx, rx = _virtual()
    bus = WireTimeBus(tx, wire)
    bus.send(_msg(0x700, 8, fd=False))  # starts at once: 135 us
    clock.t = 10e-6
    bus.send(_msg(0x300, 8, fd=False))
    bus.send(_msg(0x100, 8, fd=False))
    bus.send(_msg(0x100, 1, fd=False))
    clock.t = 1.0
    bus.poll()
    order = [(m.arbitration_id, len(m.data)) for m in iter(lambda: rx.recv(timeout=0), None)]
    assert order == [(0x700, 8), (0x100, 8), (0x100, 1), (0x300, 8)]
    t = wire.stats.by_id
    assert t[0x700].latency_max_s == pytest.approx(135e-6)
    # 0x300 waited for the 0x700 frame's remainder and both 0x100 frames: 135 - 10 + 135 + 65
    assert t[0x300].latency_max_s == pytest.approx((135 - 10 + 135 + 65 + 135) * 1e-6)
    tx.shutdown(), rx.shutdown()


def _run_schedule(contract, wire, clock, cycles):
    """Queue every frame the contract schedules at the start of each cycle, both nodes."""
    tx, rx = _virtual()
    robot, ctrl = WireTimeBus(tx, wire), WireTimeBus(tx, wire)
    for k in range(cycles):
        clock.t = k * contract.cycle_s
        robot.poll()
        for s in sorted(contract.specs.values(), key=lambda s: s.frame_id):
            if s.group == "status" and not contract.status_due(k):
                continue
            if s.group in ("sync", "sensors", "status") and (s.group != "sensors" or s.due(k)):
                robot.send(_msg(s.frame_id, s.length))
            elif s.group in ("command", "heartbeat") and s.due(k):
                ctrl.send(_msg(s.frame_id, s.length))
    clock.t = (cycles + 1000) * contract.cycle_s
    robot.flush()
    n = sum(1 for _ in iter(lambda: rx.recv(timeout=0), None))
    tx.shutdown(), rx.shutdown()
    return n


def test_the_nominal_schedule_meets_every_deadline(fd):
    clock = FakeClock()
    wire = WireModel.for_contract(fd, deadline_s=fd.cycle_s, clock=clock)
    n = _run_schedule(fd, wire, clock, 200)
    assert n == wire.stats.frames > 0
    assert wire.stats.deadline_misses == 0
    # the busiest cycle uses 76.8 % of 1 ms (the status cycle): no frame waits longer than that
    worst = max(t.latency_max_s for t in wire.stats.by_id.values())
    assert worst <= canlink.bus_load(fd).peak_cycle_pct / 100 * fd.cycle_s + 1e-9


def test_an_overloaded_bus_shows_latency_and_missed_deadlines_low_ids_first(fd):
    clock = FakeClock()
    # same frames at half the data rate: the cycle needs about 1.3 ms of a 1 ms cycle
    wire = WireModel(
        fd.nominal_bitrate, fd.data_bitrate / 2, deadline_s=fd.cycle_s, fd=True, clock=clock
    )
    _run_schedule(fd, wire, clock, 200)
    by = wire.stats.by_id
    assert wire.stats.deadline_misses > 0
    sync = fd.groups["sync"][0].frame_id
    status = fd.groups["status"][0].frame_id
    assert by[sync].deadline_misses == 0  # the highest priority still gets through in time
    assert by[status].latency_max_s > by[sync].latency_max_s
    # the backlog grows cycle by cycle: the lowest-priority frames wait far beyond one cycle
    assert max(t.latency_max_s for t in by.values()) > 10 * fd.cycle_s


@pytest.mark.parametrize(
    "kw",
    [
        {"nominal_bitrate": 0},
        {"nominal_bitrate": float("nan")},
        {"nominal_bitrate": 1e6, "data_bitrate": 1e12},
        {"nominal_bitrate": 1e6, "deadline_s": -1.0},
    ],
    ids=str,
)
def test_bad_configuration_is_refused(kw):
    with pytest.raises(WireTimeError):
        WireModel(**kw)


def test_bad_frame_length_is_refused():
    wire = WireModel(1e6, fd=False, clock=FakeClock())
    with pytest.raises(WireTimeError, match="0x123"):
        wire.frame_s(can.Message(arbitration_id=0x123, data=bytes(12), is_fd=True))


# --- LockstepWireBus: the robot-side wire model of lockstep runs (simulated time) ---------


def _lockstep_cycles(data_bitrate, cycles=50, peer_latency_s=2e-4, status=False):
    """Robot (behind LockstepWireBus) and an instant controller on a virtual bus."""
    import numpy as np

    import canlink
    from canlink.wiretime import LockstepWireBus

    con = canlink.load_contract("fd")
    chan = f"lockstep-wire-{data_bitrate}-{peer_latency_s}-{status}"
    robot = can.Bus(interface="virtual", channel=chan)
    peer = can.Bus(interface="virtual", channel=chan)
    wb = LockstepWireBus(robot, con, data_bitrate=data_bitrate, peer_latency_s=peer_latency_s)
    rtx, crx, ctx = con.robot_tx(), con.controller_rx(), con.controller_tx()
    q = np.zeros(len(con.bus_joints), dtype=np.int64)
    z3, z8 = np.zeros(3, dtype=np.int64), np.zeros(8, dtype=np.int64)
    sent, got = [], 0
    for k in range(cycles):
        msgs = rtx.sync(k) + rtx.sensors(canlink.SensorPacket(k, q, z3, z3, z8))
        for m in msgs:
            wb.send(m)
        sent.append(msgs)
        cmd = []
        while (m := peer.recv(0)) is not None:
            if isinstance(crx.feed(m), canlink.SensorPacket):
                cmd = ctx.command(canlink.CommandPacket(k, q, 0))
                cmd += ctx.heartbeat(canlink.HeartbeatPacket(k, 0, 0, 100))
                for c in cmd:
                    peer.send(c)
        for _ in cmd:
            got += wb.recv(0.01) is not None
    rep = wb.report()
    wb.shutdown()
    peer.shutdown()
    return rep, sent[0], cmd, got


def test_lockstep_wire_latency_is_the_hand_computed_schedule():
    """Nominal fd bus: the controller's last frame ends after the cycle's robot frames, the
    controller's compute time and its own frames, each at its busload bit count."""
    from canlink.busload import fd_frame_bits

    rep, robot_msgs, cmd_msgs, got = _lockstep_cycles(5e6)

    def t(m):
        nom, dat = fd_frame_bits(len(m.data))
        return nom / 1e6 + dat / 5e6

    expect = sum(t(m) for m in robot_msgs) + 2e-4 + sum(t(m) for m in cmd_msgs)
    assert rep["peer_latency_max_s"] == pytest.approx(expect, rel=1e-9)
    assert expect < 1e-3 and rep["peer_frames_late"] == 0
    assert got == rep["peer_frames"] == 50 * len(cmd_msgs)


def test_lockstep_wire_overload_drops_late_commands_and_backlog_grows():
    rep, _, cmd_msgs, got = _lockstep_cycles(1.5e6)
    assert rep["load_pct"] > 100
    assert rep["peer_frames_late"] == rep["peer_frames"] and got == 0
    nominal, *_ = _lockstep_cycles(5e6)
    assert rep["peer_latency_max_s"] > 10 * nominal["peer_latency_max_s"]  # carried over


def test_lockstep_wire_refuses_bad_settings():
    import canlink
    from canlink.wiretime import LockstepWireBus, WireTimeError

    con = canlink.load_contract("fd")
    bus = can.Bus(interface="virtual", channel="lockstep-wire-bad")
    with pytest.raises(WireTimeError, match="peer_latency_s"):
        LockstepWireBus(bus, con, peer_latency_s=-1.0)
    with pytest.raises(WireTimeError, match="data_bitrate"):
        LockstepWireBus(bus, con, data_bitrate=10.0)
    bus.shutdown()
