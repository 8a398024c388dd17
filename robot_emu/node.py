"""The emulated robot as a CAN device node.

Each 1 ms cycle k: sense the world, send SYNC(k) and the sensor frames of cycle k, wait for the
JOINT_CMD answering k (lockstep: until it arrives or a timeout passes; real time: until the next
1 kHz tick on a monotonic clock, a late command being a deadline miss), hand it to the servo
bank, and step the physics to k+1. Ground truth stays in this process (the trace), never on the
robot's bus.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

import canlink
from robot_emu import hoap3
from robot_emu.actuators import ServoBank, ServoConfig
from robot_emu.ramp import DEFAULT_RAMP, parse_ramp
from robot_emu.trace import EmulatorTrace
from robot_emu.world import SolverConfig, World, WorldConfig

MODES = ("lockstep", "realtime")


@dataclass
class EmulatorConfig:
    """Run configuration of the emulated robot node."""

    bus: str = canlink.DEFAULT_BUS_SPEC
    profile: str = "fd"
    mode: str = "lockstep"
    duration_s: float = 30.0
    ramp: str = "default"
    seed: int = 0
    gui: bool = False
    #: Lockstep: longest wait for the command of a cycle before stepping anyway.
    #: Long on purpose: lockstep is deterministic only while commands beat it, and a loaded
    #: machine can stall a process for well over 100 ms (measured: runs that stay up in
    #: process fell over udp_multicast under load 5 with 0.1 s).
    lockstep_timeout_s: float = 1.0
    #: After this many timeouts in a row the controller is taken as gone: wait only
    #: ``lost_timeout_s`` per cycle until a command comes back.
    missed_before_fast: int = 3
    lost_timeout_s: float = 0.02
    #: Lockstep: longest wait for the first command (the handshake), then run on without one.
    connect_timeout_s: float = 10.0
    status_every: int = 10
    servo_timeout_s: float = 0.020
    stop_on_fall: bool = False
    world_overrides: dict = field(default_factory=dict)
    #: SecOC key (hex, docs/security.md): accept only authenticated, fresh commands (fd only).
    secoc_key: str | None = None
    #: Lockstep: 0 = the command answering cycle k's sensors is applied from cycle k (strict);
    #: 1 = from cycle k + 1 (pipelined lockstep: the robot steps its physics while the controller
    #: computes, one cycle of transport delay as on a real bus; still deterministic).
    command_delay_cycles: int = 0

    def __post_init__(self) -> None:
        if self.command_delay_cycles not in (0, 1):
            raise ValueError(
                f"command_delay_cycles={self.command_delay_cycles!r}: accepted 0 (strict "
                "lockstep) or 1 (pipelined)"
            )


@dataclass
class EmulatorStats:
    cycles: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    commands_accepted: int = 0
    commands_late: int = 0
    commands_timed_out: int = 0
    deadline_misses: int = 0
    connected: bool = False
    fell: bool = False
    fell_at_s: float | None = None


class EmulatorNode:
    """The robot on the bus. ``bus`` may be given (tests, wrappers); else opened from the spec."""

    def __init__(self, config: EmulatorConfig, bus: can.BusABC | None = None) -> None:
        if config.mode not in MODES:
            raise ValueError(f"mode {config.mode!r}: accepted are {', '.join(MODES)}")
        if not np.isfinite(config.duration_s) or config.duration_s <= 0:
            raise ValueError(f"duration {config.duration_s!r}: must be a positive number of s")
        self.cfg = config
        self.contract = canlink.load_contract(profile=config.profile)
        canlink.check_bus_load(canlink.bus_load(self.contract))
        ramp = (
            DEFAULT_RAMP if config.ramp == "default" else parse_ramp(config.ramp, seed=config.seed)
        )
        overrides = dict(config.world_overrides)
        if isinstance(overrides.get("solver"), dict):
            overrides["solver"] = SolverConfig(**overrides["solver"])
        self.world = World(WorldConfig(seed=config.seed, ramp=ramp, gui=config.gui, **overrides))
        # A bus cycle may span several 1 ms physics steps (the classic profile runs at 2 ms).
        self._steps_per_cycle = max(1, int(round(self.contract.cycle_s / self.world.config.dt_s)))
        if abs(self._steps_per_cycle * self.world.config.dt_s - self.contract.cycle_s) > 1e-9:
            raise ValueError(
                f"profile {config.profile}: bus cycle {self.contract.cycle_s} s is not a multiple "
                f"of the physics step {self.world.config.dt_s} s"
            )
        self.bus_joints = list(self.contract.bus_joints)
        names = list(hoap3.BUS_JOINTS)
        unknown = [j for j in self.bus_joints if j not in names]
        if unknown:
            raise ValueError(
                f"profile {config.profile}: joints {unknown} are not HOAP-3 bus joints"
            )
        # Joints of the profile within the robot's 21 motor joints (classic carries 6).
        self._bus_idx = np.array([names.index(j) for j in self.bus_joints], dtype=np.intp)
        self.counts_per_rad = hoap3.COUNTS_PER_RAD
        self.servos = ServoBank(
            ServoConfig(timeout_s=config.servo_timeout_s),
            initial_target_rad=hoap3.DEFAULT_POSTURE_BUS_RAD,
        )
        # Joints the profile does not carry keep their default posture.
        self._cmd_full = np.asarray(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float).copy()
        self._own_bus = bus is None
        self.bus = bus or canlink.open_bus(config.bus, fd=self.contract.is_fd)
        self.tx = self.contract.robot_tx()
        self.rx = self.contract.robot_rx()
        if config.secoc_key is not None:  # SecOC (canlink/secoc.py)
            from canlink.secoc import Verifier

            tx = self.tx
            self.rx.secoc = Verifier(
                self.contract, config.secoc_key, reference=lambda: tx.last_sync_cycle
            )
        self.stats = EmulatorStats()
        self.trace = EmulatorTrace()
        self._stop = False
        self._missed_in_row = 0
        self._early: canlink.CommandPacket | None = None  # pipelined: next cycle's command
        #: Optional hook ``on_truth(cycle, truth)`` (orchestration only; never on the bus).
        self.on_truth: Callable[[int, object], None] | None = None
        #: Optional hook ``on_cycle(cycle, truth, readings, targets_rad, command_or_None)``
        #: called after each cycle's command is applied (recording taps here; keep it cheap).
        self.on_cycle: Callable[..., None] | None = None

    # -- bus helpers ----------------------------------------------------------------------
    def _send(self, msgs: list[can.Message]) -> None:
        send = self.bus.send
        for msg in msgs:
            send(msg)
        self.stats.frames_sent += len(msgs)

    def _poll(self, timeout_s: float, cycle: int) -> canlink.CommandPacket | None:
        """Receive until the command for ``cycle`` arrives or ``timeout_s`` passes."""
        early = self._early
        if early is not None and early.cycle <= cycle:
            self._early = None
            if early.cycle == cycle:
                return early
            self.stats.commands_late += 1
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            msg = self.bus.recv(timeout=max(remaining, 0.0))
            if msg is not None:
                self.stats.frames_received += 1
                cmd = self.rx.feed(msg)
                if cmd is not None:
                    if cmd.cycle == cycle:
                        return cmd
                    if cmd.cycle > cycle:  # pipelined: the next cycle's, while this one is lost
                        self._early = cmd
                        return None
                    self.stats.commands_late += 1
                    continue
            if remaining <= 0:
                return None

    def _publish(self, cycle: int, readings) -> None:
        frames = self.tx.sync(cycle)
        pkt = canlink.SensorPacket(
            cycle=cycle,
            q_counts=np.asarray(readings.encoder_counts)[self._bus_idx],
            gyro_counts=readings.gyro_counts,
            accel_counts=readings.accel_counts,
            fsr_counts=readings.fsr_counts,
        )
        frames += self.tx.sensors(pkt)
        if cycle % self.cfg.status_every == 0:
            hold = self.servos.hold
            status = canlink.StatusPacket(
                cycle=cycle,
                mode=MODES.index(self.cfg.mode),
                servo_hold=hold,
                cmd_timeout=hold,
                fell=self.stats.fell,
                commands_clamped=self.servos.clamped,
                commands_rejected=self.servos.rejected,
                frames_rejected=self.rx.stats.total_rejected,
                deadline_misses=self.stats.deadline_misses,
            )
            frames += self.tx.status(status)
        self._send(frames)

    def _command_rad(self, q_counts: np.ndarray) -> np.ndarray:
        """Full 21-joint target (rad) of a command's counts; joints off the profile keep the
        default posture."""
        q = self._cmd_full.copy()
        q[self._bus_idx] = np.asarray(q_counts, dtype=float) / self.counts_per_rad
        return q

    # -- main loop ------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end after the current cycle (thread- and signal-safe)."""
        self._stop = True

    def run(self, progress: Callable[[int, int], None] | None = None) -> dict:
        """Run for the configured duration; return the summary (see :meth:`summary`)."""
        cfg, world, stats, trace = self.cfg, self.world, self.stats, self.trace
        n_cycles = int(round(cfg.duration_s / self.contract.cycle_s))
        dt = self.contract.cycle_s
        t0_wall = time.perf_counter()
        next_tick = time.monotonic()
        for k in range(n_cycles):
            if self._stop:
                break
            readings = world.sense()
            truth = None
            if self.on_truth is not None:  # the oracle reads it when it handles cycle k
                truth = world.truth()
                self.on_truth(k, truth)
            self._publish(k, readings)
            # While the controller computes: the truth of cycle k (the world does not move
            # until the command is in) and the truth half of its trace row.
            if truth is None:
                truth = world.truth()
            trace.begin(k, truth)
            if cfg.mode == "lockstep" and k < cfg.command_delay_cycles:
                cmd = None  # pipelined: no command answers a cycle before 0
            elif cfg.mode == "lockstep":
                wait = cfg.lockstep_timeout_s if stats.connected else cfg.connect_timeout_s
                if self._missed_in_row >= cfg.missed_before_fast:
                    wait = min(wait, cfg.lost_timeout_s)  # the controller is gone, not slow
                cmd = self._poll(wait, k - cfg.command_delay_cycles)
                if cmd is None:
                    stats.commands_timed_out += 1
                    self._missed_in_row += 1
                else:
                    self._missed_in_row = 0
            else:
                next_tick += dt
                cmd = self._poll(max(next_tick - time.monotonic(), 0.0), k)
                if cmd is None:
                    stats.deadline_misses += 1
            servos = self.servos
            if cmd is not None:
                stats.connected = True
                stats.commands_accepted += 1
                servos.command(self._command_rad(cmd.q_counts), cmd.cycle)
            targets = servos.tick(k * dt)
            world.set_joint_targets(targets)
            trace.end(cmd is not None, servos.hold)
            if self.on_cycle is not None:
                self.on_cycle(k, truth, readings, targets, cmd)
            # Fall detection reads contacts: every contact_every cycles (10 ms) is enough.
            if k % trace.contact_every == 0 and not stats.fell and truth.fell:
                stats.fell = True
                stats.fell_at_s = truth.t_s
                if cfg.stop_on_fall:
                    stats.cycles = k + 1
                    break
            for _ in range(self._steps_per_cycle):
                world.step()
            stats.cycles = k + 1
            if progress is not None:
                progress(k + 1, n_cycles)
        self.wall_time_s = time.perf_counter() - t0_wall
        return self.summary()

    def summary(self) -> dict:
        """Machine-readable summary of the run so far."""
        rx = self.rx.stats
        s = self.stats
        sim_time_s = s.cycles * self.contract.cycle_s
        wall = getattr(self, "wall_time_s", float("nan"))
        return {
            "cycles": s.cycles,
            "sim_time_s": sim_time_s,
            "wall_time_s": wall,
            "realtime_factor": sim_time_s / wall if wall and wall > 0 else None,
            "mode": self.cfg.mode,
            "profile": self.contract.profile,
            "frames_sent": s.frames_sent,
            "frames_received": s.frames_received,
            "frames_rejected": rx.total_rejected,
            "frames_rejected_by_reason": rx.totals(),
            "frames_lost": rx.total_lost,
            "commands_accepted": s.commands_accepted,
            "commands_late": s.commands_late,
            "commands_timed_out": s.commands_timed_out,
            "commands_clamped": self.servos.clamped,
            "commands_rejected": self.servos.rejected,
            "deadline_misses": s.deadline_misses,
            "connected": s.connected,
            "fell": s.fell,
            "fell_at_s": s.fell_at_s,
            "secoc": None
            if self.rx.secoc is None
            else {
                "accepted": self.rx.secoc.accepted,
                **self.rx.secoc.counts,
                "log": self.rx.secoc.log[:100],
            },
        }

    def close(self) -> None:
        if self._own_bus:
            self.bus.shutdown()
        self.world.close()
