"""The controller as a CAN node: it talks only through the DBC contract.

On each complete sensor packet of cycle k (after SYNC(k)) it runs the core (estimator + SESC +
law) and sends JOINT_CMD stamped k and a heartbeat with the compute time. It holds no reference to
the emulator, so any robot (or a user's controller in its place) can sit on the other side.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

import canlink
from canlink.records import RowSpool, columns
from canlink.rt import frozen_gc, node_scheduling
from canlink.stats import LogHistogram
from controller.core import (
    FLAG_STALE_SENSORS,
    STATE_HOLD,
    ControllerCore,
    CoreConfig,
    CycleResult,
)
from controller.law import LawConfig


@dataclass
class ControllerConfig:
    """Run configuration of the controller node."""

    urdf_path: str
    bus: str = canlink.DEFAULT_BUS_SPEC
    profile: str = "fd"
    variant: str = "sesc-kf"
    law: LawConfig | None = None
    #: Stop after this long without any frame from the robot (s).
    idle_timeout_s: float = 2.0
    #: Stop after this many cycles (None: until the robot goes quiet).
    max_cycles: int | None = None
    #: Sensor packets missing for this many consecutive received SYNCs -> hold, flag stale.
    stale_cycles: int = 5
    realtime: bool = False
    fixed_posture_rad: dict = field(default_factory=dict)
    #: SecOC key (hex, docs/security.md): authenticate every joint command (fd only).
    secoc_key: str | None = None
    #: Restart warm-up (s): hold the posture measured at the first sensor packet while the
    #: estimator converges, then start the law from there. 0 = off (a start on a level, still
    #: ramp needs none); the soak uses it for a controller restarted mid-run on a tilted ramp.
    warmup_s: float = 0.0
    #: An identified SESC file (`hil identify`) in place of the URDF's SESC (CoreConfig).
    sesc_path: str | None = None
    #: Spool the per-cycle trace to this .npy file as the run goes (memory stays flat over
    #: hours); None: kept in memory (compact blocks).
    trace_path: str | None = None


@dataclass
class ControllerStats:
    cycles: int = 0
    commands_sent: int = 0
    stale_cycles: int = 0
    hold_cycles: int = 0
    frames_received: int = 0
    #: complete sensor packets left unanswered because a newer one was already waiting (the
    #: node fell behind: answering each in turn would make every answer late)
    cycles_skipped: int = 0
    #: ROBOT_STATUS frames reporting a servo hold (each restarts the law from the measured
    #: posture: ControllerCore.restart_law)
    hold_resyncs: int = 0
    rt_scheduling: str = "not requested"


class ControllerTrace:
    """Per-cycle record of the controller's internals (SI units; t_sent_s on the monotonic
    clock of time.perf_counter, the emulator trace's wall_s clock). Bounded in memory: spooled
    to ``path`` (.npy) if given (canlink.records.RowSpool). The commands themselves are on the
    bus (and in the MCAP log), not here."""

    COLUMNS = (
        "cycle",
        "compute_us",
        "state",
        "flags",
        "roll_est_rad",
        "pitch_est_rad",
        "target_x_m",
        "target_y_m",
        "com_x_m",
        "com_y_m",
        "t_sent_s",
    )

    def __init__(self, path: str | None = None) -> None:
        ints = ("cycle", "state", "flags")
        dtype = np.dtype([(c, np.int64 if c in ints else np.float64) for c in self.COLUMNS])
        self._rows = RowSpool(dtype, path, pack_rows=16)
        #: streaming quantiles of compute_us (> 0: cycles that computed)
        self.compute_us = LogHistogram(lo=0.01, hi=1e7)

    def append(self, res: CycleResult, compute_us: float, t_sent_s: float = math.nan) -> None:
        """One cycle; ``t_sent_s``: perf_counter (s) after its command went out."""
        self._rows.append(
            (
                res.cycle,
                compute_us,
                res.state,
                res.flags,
                res.roll_est_rad,
                res.pitch_est_rad,
                *res.target_xy_m,
                *res.com_xy_m,
                t_sent_s,
            )
        )
        if compute_us > 0:
            self.compute_us.add(compute_us)

    def pack(self) -> None:
        """Write out a block of the rows that wait (idle time)."""
        self._rows.pack()

    def __len__(self) -> int:
        return len(self._rows)

    def close(self) -> None:
        self._rows.close()

    def arrays(self) -> dict[str, np.ndarray]:
        return columns(self._rows.records())


class ControllerNode:
    """The controller on the bus. ``slope_source`` is only for the ``sesc-oracle`` variant."""

    def __init__(
        self,
        config: ControllerConfig,
        bus: can.BusABC | None = None,
        slope_source: Callable[[int], tuple[float, float] | None] | None = None,
    ) -> None:
        self.cfg = config
        self.contract = canlink.load_contract(profile=config.profile)
        law = config.law or LawConfig(mode="full3d" if config.profile == "fd" else "frontal")
        self.core = ControllerCore(
            CoreConfig(
                urdf_path=config.urdf_path,
                bus_joints=tuple(self.contract.bus_joints),
                variant=config.variant,
                law=law,
                fixed_posture_rad=tuple(sorted(config.fixed_posture_rad.items())),
                dt_s=self.contract.cycle_s,
                sesc_path=config.sesc_path,
            ),
            slope_source=slope_source,
        )
        self.scales = canlink.sensor_scales(self.contract)
        self._own_bus = bus is None
        self.bus = bus or canlink.open_bus(config.bus, fd=self.contract.is_fd)
        self.tx = self.contract.controller_tx()
        if config.secoc_key is not None:  # SecOC (canlink/secoc.py)
            from canlink.secoc import Authenticator

            self.tx.secoc = Authenticator(self.contract, config.secoc_key)
        self.rx = self.contract.controller_rx()
        self.stats = ControllerStats()
        self.trace = ControllerTrace(config.trace_path)
        self._last_sync = -1
        self._last_sensor_cycle = -1
        self._syncs_without_sensors = 0
        self._warmup_left = int(round(config.warmup_s / self.contract.cycle_s))
        self._warmup_q: np.ndarray | None = None
        self._stop = False
        self._behind_s = 0.5 * self.contract.cycle_s  # see _serve: when to look for newer packets
        #: First error the bus raised (one line), or None; the node stops serving.
        self.bus_error: str | None = None
        #: Optional hook ``on_cycle(result, compute_us, core)`` after each command is sent
        #: (recording taps here: ``core.last_estimate``, ``core.law``; keep it cheap).
        self.on_cycle: Callable[..., None] | None = None

    def stop(self) -> None:
        self._stop = True

    def drop_queued(self, max_frames: int = 100_000) -> int:
        """Drop the frames waiting on the bus (unread, uncounted): a node started ahead and
        kept waiting joins with the frames of now. The number dropped."""
        n = 0
        while n < max_frames and self.bus.recv(timeout=0.0) is not None:
            n += 1
        return n

    def _send(self, res: CycleResult, compute_us: float) -> None:
        q_counts = np.rint(res.q_cmd_rad * self.scales.counts_per_rad).astype(np.int64)
        flags = 1 if res.state == STATE_HOLD else 0
        msgs = self.tx.command(canlink.CommandPacket(res.cycle, q_counts, flags))
        msgs += self.tx.heartbeat(
            canlink.HeartbeatPacket(
                res.cycle, res.state, res.flags, int(min(max(compute_us, 0), 65535))
            )
        )
        try:
            for m in msgs:
                self.bus.send(m)
        except can.CanError as exc:  # e.g. SocketCAN interface down: stop serving
            self._bus_failed(exc)
            return
        self.stats.commands_sent += 1

    def _bus_failed(self, exc: can.CanError) -> None:
        if self.bus_error is None:
            self.bus_error = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        self._stop = True

    def _on_sensors(self, pkt: canlink.SensorPacket, t0: int) -> None:
        """Run the cycle; ``t0`` (perf_counter_ns) is when its last frame began decoding."""
        sc = self.scales
        q = pkt.q_counts / sc.counts_per_rad
        gyro = None if pkt.gyro_counts is None else pkt.gyro_counts * sc.gyro_radps_per_count
        accel = None if pkt.accel_counts is None else pkt.accel_counts * sc.accel_mps2_per_count
        res = self.core.step(pkt.cycle, q, gyro, accel)
        if self._warmup_left > 0:  # restart warm-up: estimator runs, the robot holds
            self._warmup_left -= 1
            if self._warmup_q is None:
                self._warmup_q = np.clip(q, self.core.lo, self.core.hi)
            res = CycleResult(
                res.cycle,
                self._warmup_q.copy(),
                STATE_HOLD,
                res.flags,
                res.roll_est_rad,
                res.pitch_est_rad,
            )
            if self._warmup_left == 0:
                self.core.law = None  # the next step starts the law from the held posture
        # Heartbeat carries the compute time up to encoding; the trace includes encode + send.
        self._send(res, (time.perf_counter_ns() - t0) / 1e3)
        t1 = time.perf_counter_ns()
        compute_us = (t1 - t0) / 1e3
        self.trace.append(res, compute_us, t1 * 1e-9)
        if self.on_cycle is not None:
            self.on_cycle(res, compute_us, self.core)
        self._last_sensor_cycle = pkt.cycle
        self._syncs_without_sensors = 0
        self.stats.cycles += 1
        if res.state == STATE_HOLD:
            self.stats.hold_cycles += 1
        self.trace.pack()  # idle time: the command is out

    def _on_sync(self, sync: canlink.Sync) -> None:
        self._last_sync = sync.cycle
        # Stale = this many SYNCs *received* without a sensor packet. Counting SYNCs, not cycle
        # numbers, lets the controller resume at once after a robot silence (no SYNC either).
        self._syncs_without_sensors += 1
        if self._last_sensor_cycle >= 0 and self._syncs_without_sensors > self.cfg.stale_cycles:
            self.stats.stale_cycles += 1
            res = self.core.hold_command(sync.cycle, FLAG_STALE_SENSORS)
            self._send(res, 0.0)
            self.trace.append(res, 0.0)
            if self.on_cycle is not None:  # the log shows the hold cycles too
                self.on_cycle(res, 0.0, self.core)

    def run(self, before: Callable[[], None] | None = None) -> dict:
        """Serve until the robot goes quiet (idle timeout) or ``max_cycles``.

        ``before``: called once the node has its scheduling (CPU, priority, locked memory),
        just before it serves: a standby waits there, so that joining costs no set-up."""
        # lockstep pins to the same core as real time (canlink.rt.request_cpu)
        with node_scheduling("controller", self.cfg.realtime) as sched, frozen_gc():
            self.stats.rt_scheduling = sched.granted
            if before is not None:
                before()
            return self._serve()

    def _serve(self) -> dict:
        last_rx = time.monotonic()
        while not self._stop:
            try:
                msg = self.bus.recv(timeout=0.05)
            except can.CanError as exc:
                self._bus_failed(exc)
                break
            now = time.monotonic()
            if msg is None:
                if now - last_rx > self.cfg.idle_timeout_s and self.stats.frames_received:
                    break
                if now - last_rx > 10 * self.cfg.idle_timeout_s + 30.0:
                    break
                continue
            t0 = time.perf_counter_ns()
            ev = self.rx.feed(msg)
            if ev is None:
                continue
            last_rx = now
            self.stats.frames_received += 1
            if isinstance(ev, canlink.Sync):
                self._on_sync(ev)
            elif isinstance(ev, canlink.StatusPacket):
                self._on_status(ev)
            elif isinstance(ev, canlink.SensorPacket):
                # behind only if the packet's last frame waited half a cycle or more (its
                # receive time on the epoch clock): else no extra receive on the hot path
                if time.time() - msg.timestamp > self._behind_s:
                    ev = self._newest(ev)
                    if ev is None:
                        break
                self._on_sensors(ev, t0)
            if self.cfg.max_cycles is not None and self.stats.cycles >= self.cfg.max_cycles:
                break
        self.trace.close()
        return self.summary()

    def _newest(self, pkt: canlink.SensorPacket) -> canlink.SensorPacket | None:
        """The newest complete sensor packet among ``pkt`` and the frames already queued
        behind it (None if the bus failed). A node that stalled (a page fault, a blocked
        write, a descheduled core) answers the robot's cycle of now, not each cycle it missed:
        in real time an answer after its tick is dropped, so answering the backlog in order
        keeps every answer late. Skipped cycles reach the estimator as a gap (gap_s).
        In lockstep nothing is queued behind a packet: the robot waits for its answer."""
        recv, feed = self.bus.recv, self.rx.feed
        while True:
            try:
                msg = recv(timeout=0.0)
            except can.CanError as exc:
                self._bus_failed(exc)
                return None
            if msg is None:
                return pkt
            ev = feed(msg)
            if ev is None:
                continue
            self.stats.frames_received += 1
            if isinstance(ev, canlink.SensorPacket):  # the last to arrive is the newest
                self.stats.cycles_skipped += 1  # (a restarted robot counts from 0 again)
                pkt = ev
                self._syncs_without_sensors = 0
            elif isinstance(ev, canlink.Sync):
                self._on_sync(ev)
            elif isinstance(ev, canlink.StatusPacket):
                self._on_status(ev)

    def _on_status(self, status: canlink.StatusPacket) -> None:
        """ROBOT_STATUS: while the robot reports a servo hold, our commands are not acting
        (our transmitter is off the bus, or they arrive late): the law restarts from the
        measured posture (ControllerCore.restart_law), so that the first command to act again
        continues from where the robot is, not from the posture the law has drifted to."""
        if status.servo_hold:
            self.stats.hold_resyncs += 1
            self.core.restart_law()

    def summary(self) -> dict:
        ct = self.trace.compute_us

        def p(q):
            v = ct.quantile(q / 100.0)
            return None if v is None else round(v, 1)

        return {
            "variant": self.cfg.variant,
            "cycles": self.stats.cycles,
            "commands_sent": self.stats.commands_sent,
            "stale_cycles": self.stats.stale_cycles,
            "hold_cycles": self.stats.hold_cycles,
            "cycles_skipped": self.stats.cycles_skipped,
            "hold_resyncs": self.stats.hold_resyncs,
            "frames_rejected": self.rx.stats.total_rejected,
            "frames_rejected_by_reason": self.rx.stats.totals(),
            "frames_lost": self.rx.stats.total_lost,
            "cycle_time_p50_us": p(50),
            "cycle_time_p99_us": p(99),
            "cycle_time_max_us": round(ct.max, 1) if ct.count else None,
            "rt_scheduling": self.stats.rt_scheduling,
            "bus_error": self.bus_error,
        }

    def close(self) -> None:
        if self._own_bus:
            self.bus.shutdown()
