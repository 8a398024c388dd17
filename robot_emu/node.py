"""The emulated robot as a CAN device node.

Each 1 ms cycle k: sense the world, send SYNC(k) and the sensor frames of cycle k, wait for the
JOINT_CMD answering k (lockstep: until it arrives or a timeout passes; real time: until the next
1 kHz tick on a monotonic clock, a late command being a deadline miss), hand it to the servo
bank, and step the physics to k+1. Ground truth stays in this process (the trace), never on the
robot's bus.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

import canlink
from canlink.rt import frozen_gc, node_scheduling
from canlink.stats import LogHistogram
from robot_emu import hoap3
from robot_emu.actuators import ServoBank, ServoConfig
from robot_emu.ramp import parse_ramp, resolve_ramp_spec
from robot_emu.trace import EmulatorTrace
from robot_emu.world import SolverConfig, World, WorldConfig

MODES = ("lockstep", "realtime")
#: Real time, before the first answer: SYNC(0) and its sensors are sent again this often.
START_RESEND_S = 0.1
#: Real time: idle-time work (EmulatorNode._housekeeping) is done while waiting for a tick only
#: when at least this long remains before it (s); else the trace and the world do it inline.
HOUSEKEEPING_SLACK_S = 0.0003
#: Cycles after which ``EmulatorNode.on_timing`` reports the timing so far (1 s at 1 kHz).
TIMING_AFTER_CYCLES = 1000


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
    #: 1 (default) = the command answering SYNC(k) is applied at tick k + 1, as on a
    #: synchronous bus (one cycle of actuation delay; the robot steps its physics while the
    #: controller computes); 0 = strict lockstep: applied at once, the nodes take turns (no
    #: delay; lockstep only).
    command_delay_cycles: int = 1
    #: Real time: the wait for a tick sleeps until this long before it, then polls (s).
    spin_s: float = 0.0
    #: Spool the ground-truth trace to this .npy file as the run goes (memory stays flat over
    #: hours); None: kept in memory (compact blocks; fine for short runs).
    trace_path: str | None = None
    #: Lockstep: a command that reaches the bus more than this long after its SYNC (wall s,
    #: by the frame's receive timestamp) is dropped as late and counted as a deadline miss,
    #: as real time would (`--deadline-us`); None: every command is applied.
    deadline_s: float | None = None

    def __post_init__(self) -> None:
        if self.command_delay_cycles not in (0, 1):
            raise ValueError(
                f"command_delay_cycles={self.command_delay_cycles!r}: accepted 0 (strict "
                "lockstep) or 1 (one cycle of actuation delay)"
            )
        if self.mode == "realtime" and self.command_delay_cycles != 1:
            raise ValueError(
                "command_delay_cycles=0 (strict lockstep): accepted only with mode 'lockstep'; "
                "real time always applies a command at the tick after its SYNC"
            )
        if not (math.isfinite(self.spin_s) and 0.0 <= self.spin_s <= 0.001):
            raise ValueError(f"spin_s={self.spin_s!r}: accepted 0..0.001 s")
        if self.deadline_s is not None:
            if self.mode != "lockstep":
                raise ValueError(
                    "deadline_s: lockstep only (in real time the deadline is the next tick)"
                )
            if not (math.isfinite(self.deadline_s) and 1e-5 <= self.deadline_s <= 1.0):
                raise ValueError(f"deadline_s={self.deadline_s!r}: accepted 10 us .. 1 s")


@dataclass
class EmulatorStats:
    cycles: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    commands_accepted: int = 0
    commands_late: int = 0  # arrived after their deadline (real time) or their cycle (lockstep)
    commands_timed_out: int = 0
    deadline_misses: int = 0
    connected: bool = False
    fell: bool = False
    fell_at_s: float | None = None
    rt_scheduling: str = "not requested"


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
        ramp = parse_ramp(resolve_ramp_spec(config.ramp, config.profile), seed=config.seed)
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
        self.servos = ServoBank(  # cycle_s: commands are stamped in bus cycles (classic: 2 ms)
            ServoConfig(timeout_s=config.servo_timeout_s, cycle_s=self.contract.cycle_s),
            initial_target_rad=hoap3.DEFAULT_POSTURE_BUS_RAD,
        )
        # Joints the profile does not carry keep their default posture.
        self._cmd_full = np.asarray(hoap3.DEFAULT_POSTURE_BUS_RAD, dtype=float).copy()
        self._own_bus = bus is None
        self.bus = bus or canlink.open_bus(config.bus, fd=self.contract.is_fd)
        self.tx = self.contract.robot_tx()
        self.tx.warm_up()
        self._values = np.zeros(self.tx.n_sensor_values, dtype=np.int64)
        self._offsets = tuple(self.tx.sensor_offsets[f] for f in ("q", "gyro", "accel", "fsr"))
        self.rx = self.contract.robot_rx()
        if config.secoc_key is not None:  # SecOC (canlink/secoc.py)
            from canlink.secoc import Verifier

            tx = self.tx
            self.rx.secoc = Verifier(
                self.contract, config.secoc_key, reference=lambda: tx.last_sync_cycle
            )
        self.stats = EmulatorStats()
        self.trace = EmulatorTrace(path=config.trace_path)
        self._stop = False
        #: First error the bus raised (one line), or None; the run stops after that cycle.
        self.bus_error: str | None = None
        self._missed_in_row = 0
        self._early: canlink.CommandPacket | None = None  # pipelined: next cycle's command
        self._early_arrived_s = self._arrived_s = math.nan
        self._status_ready: tuple[int, list] = (-1, [])  # ROBOT_STATUS encoded ahead
        self._rejoin = False  # see rejoin()
        self._last_frames: list[can.Message] = []  # SYNC(k) and its frames, as last sent
        #: streaming timing of every cycle k (s): the robot's work from SYNC(k) to the next
        #: sensors ready, the arrival of the answer to SYNC(k) after it (NaN: none), and the
        #: SYNC period; bounded memory however long the run (canlink.stats.LogHistogram)
        self._busy_s = LogHistogram()
        self._latency_s = LogHistogram()
        self._period_s = LogHistogram()
        #: perf_counter (s) when the last SYNC went out
        self.sync_wall_s = math.nan
        #: the last two SYNCs' (cycle, epoch s), for the answers' latency (receive timestamps
        #: are on the epoch clock); their streaming quantiles; a command dropped as late
        self._sync_epoch_ring: list[tuple[int, float]] = [(-1, math.nan)] * 2
        self._answer_s = LogHistogram()
        self._late_drop = False
        # the last two cycles' (cycle, work) and (cycle, latency of the answer to its SYNC),
        # for the recording tap (timing_of)
        self._busy_ring: list[tuple[int, float]] = [(-1, math.nan)] * 2
        self._latency_ring: list[tuple[int, float]] = [(-1, math.nan)] * 2
        #: Optional hook ``on_truth(cycle, truth)`` (orchestration only; never on the bus).
        self.on_truth: Callable[[int, object], None] | None = None
        #: Optional hook ``on_timing(timing)`` called once, after TIMING_AFTER_CYCLES cycles,
        #: with :meth:`timing` so far (a run can warn early that real time is tight).
        self.on_timing: Callable[[dict], None] | None = None
        #: Optional hook ``on_cycle(cycle, truth, readings, targets_rad, command_or_None)``
        #: called after each cycle's command is applied (recording taps here; keep it cheap).
        self.on_cycle: Callable[..., None] | None = None
        #: Optional hook (fault injection, lockstep): True when the SYNC whose answer is awaited
        #: never reached the wire (a silence of this node's frames). No answer can come, so the
        #: robot does not wait for one: a 200 ms silence costs no more wall time than 200 ms
        #: (200 lockstep timeouts would be 2 s of quiet bus, a controller's idle timeout).
        self.sync_silenced: Callable[[], bool] | None = None

    # -- bus helpers ----------------------------------------------------------------------
    def _bus_failed(self, exc: can.CanError) -> None:
        """The bus raised (e.g. SocketCAN interface down): note it and end the run."""
        if self.bus_error is None:
            self.bus_error = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        self._stop = True

    def _bus_call(self, fn: Callable, *args):
        """``fn(*args)`` (a receive loop), or None once the bus has failed (noted)."""
        if self.bus_error is not None:  # nothing more will come: never wait for it
            return None
        try:
            return fn(*args)
        except can.CanError as exc:
            self._bus_failed(exc)
            return None

    def _send(self, msgs: list[can.Message]) -> None:
        send = self.bus.send
        try:
            for msg in msgs:
                send(msg)
        except can.CanError as exc:
            self._bus_failed(exc)
            return
        self.stats.frames_sent += len(msgs)

    def _handle(self, msg: can.Message, cycle: int) -> canlink.CommandPacket | None:
        """Feed one received frame; the command answering ``cycle`` if it completes one.

        A command for an earlier cycle is late (counted, dropped); one for a later cycle is kept
        for its turn (the wait for ``cycle`` then gave up on it)."""
        self.stats.frames_received += 1
        cmd = self.rx.feed(msg)
        if cmd is None:
            return None
        if cmd.cycle >= cycle:
            # the answer's latency from its SYNC by the frame's receive timestamp (the kernel's
            # where the bus gives one): what real time would judge, however busy the robot was
            now_e = time.time()
            ts = msg.timestamp if now_e - 1.0 < msg.timestamp <= now_e + 0.01 else now_e
            sync = self._sync_epoch_ring[cmd.cycle & 1]
            answer = ts - sync[1] if sync[0] == cmd.cycle else math.nan
            self._answer_s.add(answer)
            if self.cfg.deadline_s is not None and answer > self.cfg.deadline_s:
                self.stats.commands_late += 1  # dropped, as real time drops it
                self.stats.deadline_misses += 1
                self._late_drop = True
                return None
        if cmd.cycle == cycle:
            self._arrived_s = time.perf_counter()
            return cmd
        if cmd.cycle > cycle:
            self._early = cmd
            self._early_arrived_s = time.perf_counter()
        else:
            self.stats.commands_late += 1
        return None

    def _early_for(self, cycle: int) -> canlink.CommandPacket | None:
        early = self._early
        if early is None or early.cycle > cycle:
            return None
        self._early = None
        if early.cycle == cycle:
            self._arrived_s = self._early_arrived_s
            return early
        self.stats.commands_late += 1
        return None

    def _wait_command(self, cycle: int, timeout_s: float) -> canlink.CommandPacket | None:
        """Lockstep: receive until the command answering ``cycle`` arrives or the timeout."""
        self._housekeeping(cycle + 1)  # the next SYNC, in either timing
        cmd = self._early_for(cycle)
        if cmd is not None:
            return cmd
        recv = self.bus.recv
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            msg = recv(timeout=max(remaining, 0.0))
            if msg is not None:
                cmd = self._handle(msg, cycle)
                if cmd is not None:
                    return cmd
                if self._early is not None or self._late_drop:  # this one is lost
                    return None
            elif remaining <= 0:
                return None

    def _housekeeping(self, next_cycle: int) -> None:
        """Work that no frame needs before the tick of ``next_cycle`` (idle time): the trace's
        contact columns, the world's (World.housekeeping), and ROBOT_STATUS of the next cycle
        when it is due (its counters then are those before that tick's command)."""
        self.trace.complete()
        self.trace.pack()
        self.world.housekeeping()
        if next_cycle % self.cfg.status_every == 0 and self._status_ready[0] != next_cycle:
            self._status_ready = (next_cycle, self._status_frames(next_cycle))

    def _until_tick(self, cycle: int, tick_s: float) -> canlink.CommandPacket | None:
        """Real time: receive until the monotonic clock reaches ``tick_s``; the command
        answering ``cycle`` if it arrived before the tick (after it, it is late)."""
        if tick_s - time.monotonic() > HOUSEKEEPING_SLACK_S:
            self._housekeeping(cycle + 1)
        cmd = self._early_for(cycle)
        recv, clock, spin = self.bus.recv, time.monotonic, self.cfg.spin_s
        while True:
            remaining = tick_s - clock()
            if remaining <= 0:  # what arrived before the tick counts, even if the robot is late
                while (msg := recv(timeout=0.0)) is not None:
                    got = self._handle(msg, cycle)
                    if got is not None:
                        cmd = got
                return cmd
            # sleep in the receive until just before the tick, then poll: the kernel's wake-up
            # after a timed sleep is late by tens of microseconds
            msg = recv(timeout=remaining - spin if remaining > spin else 0.0)
            if msg is not None:
                got = self._handle(msg, cycle)
                if got is not None:
                    cmd = got

    def _await_command(self, cycle: int, tick_s: float) -> canlink.CommandPacket | None:
        """The command answering SYNC(``cycle``), counted: real time until ``tick_s``,
        lockstep until it arrives (or the lockstep timeout)."""
        cfg, stats = self.cfg, self.stats
        if cfg.mode == "realtime":
            cmd = self._bus_call(self._until_tick, cycle, tick_s)
            if cmd is None:
                stats.deadline_misses += 1
            return cmd
        wait = cfg.lockstep_timeout_s if stats.connected else cfg.connect_timeout_s
        if self._missed_in_row >= cfg.missed_before_fast:
            wait = min(wait, cfg.lost_timeout_s)  # the controller is gone, not slow
        if self.sync_silenced is not None and self.sync_silenced():
            wait = 0.0  # its SYNC never went out: only what already arrived
        self._late_drop = False
        if self._rejoin:
            self._rejoin = False
            cmd = self._bus_call(self._await_rejoin, cycle)
        else:
            cmd = self._bus_call(self._wait_command, cycle, wait)
        if cmd is None and not self._late_drop:
            stats.commands_timed_out += 1
            self._missed_in_row += 1
        else:
            self._missed_in_row = 0
        return cmd

    def rejoin(self) -> None:
        """Lockstep: a controller (re)starts now. The next wait for a command sends the last
        SYNC and its sensor frames again every START_RESEND_S until it answers (up to the
        connect timeout), as at the start: a program that takes a while to listen finds the
        robot where it left it, whatever its start-up time."""
        self._rejoin = True

    def _await_rejoin(self, cycle: int) -> canlink.CommandPacket | None:
        deadline = time.monotonic() + self.cfg.connect_timeout_s
        while True:
            wait = min(START_RESEND_S, deadline - time.monotonic())
            cmd = self._wait_command(cycle, max(wait, 0.0))
            if cmd is not None or self._stop or time.monotonic() >= deadline:
                return cmd
            self._send(self._last_frames)

    def _await_start(self, frames: list[can.Message]) -> tuple[canlink.CommandPacket | None, float]:
        """Real time, tick 1: wait (up to the connect timeout) for the answer to SYNC(0), as
        lockstep does, and start the clock there; (the command, how long past tick 1 it came).

        Until then the world has not moved: a controller that is slow to answer its first SYNC,
        or started a few seconds after the robot, finds the robot where it began, not leaning
        after seconds of ramp without commands. SYNC(0) and its sensor ``frames`` are sent
        again, unchanged, every START_RESEND_S, so that a controller started later still gets
        them (one that saw them already drops the copy as repeated). Without an answer by the
        timeout the robot runs on (a miss), like lockstep."""
        cfg, stats = self.cfg, self.stats
        tick1 = self._tick0_s + self.contract.cycle_s
        deadline = time.monotonic() + cfg.connect_timeout_s
        while True:
            wait = min(START_RESEND_S, deadline - time.monotonic())
            cmd = self._bus_call(self._wait_command, 0, max(wait, 0.0))
            if cmd is not None or self._stop or time.monotonic() >= deadline:
                break
            self._send(frames)
        if cmd is None:
            stats.deadline_misses += 1
        if time.monotonic() < tick1:  # in time: tick 1 stays where the clock put it
            self._bus_call(self._until_tick, 0, tick1)
            return cmd, 0.0
        return cmd, time.monotonic() - tick1

    def _drain(self, cycle: int, quiet_s: float = 0.02, max_s: float = 0.2) -> None:
        """At the end: check and count the frames still arriving (until ``quiet_s`` without
        one, at most ``max_s``), so that the counters account for everything sent in the run."""
        end = time.monotonic() + max_s
        while time.monotonic() < end:
            msg = self.bus.recv(timeout=quiet_s)
            if msg is None:
                return
            self._handle(msg, cycle)

    def _frames(self, cycle: int, readings) -> list[can.Message]:
        """SYNC(``cycle``) and its sensor frames (the fields its schedule carries)."""
        v, (oq, og, oa, of), nq = self._values, self._offsets, len(self._bus_idx)
        v[oq : oq + nq] = readings.encoder_counts[self._bus_idx]
        v[og : og + 3] = readings.gyro_counts
        v[oa : oa + 3] = readings.accel_counts
        v[of : of + 8] = readings.fsr_counts
        return self.tx.cycle_frames(cycle, v)

    def _status_frames(self, cycle: int) -> list[can.Message]:
        if cycle % self.cfg.status_every:
            return []
        hold = self.servos.hold
        return self.tx.status(
            canlink.StatusPacket(
                cycle=cycle,
                mode=MODES.index(self.cfg.mode),
                servo_hold=hold,
                cmd_timeout=hold,
                fell=self.stats.fell,
                commands_clamped=self.servos.clamped,
                commands_rejected=self.servos.rejected,
                frames_rejected=self.rx.stats.total_rejected,
                deadline_misses=self.stats.deadline_misses,
                commands_late=self.stats.commands_late,
            )
        )

    def _command_rad(self, q_counts: np.ndarray) -> np.ndarray:
        """Full 21-joint target (rad) of a command's counts; joints off the profile keep the
        default posture."""
        q = self._cmd_full.copy()
        q[self._bus_idx] = np.asarray(q_counts, dtype=float) / self.counts_per_rad
        return q

    def _observe(self, cycle: int):
        """Sample the sensors of the state the world is in (cycle ``cycle``), snapshot its
        truth, hand it to the oracle and begin its trace row; (readings, frames, truth)."""
        readings, frames = self._sense(cycle)
        return readings, frames, self._snapshot(cycle)

    def _sense(self, cycle: int):
        """The sensors of the state the world is in and the frames of cycle ``cycle``: all the
        next tick needs (the robot's work ends here)."""
        readings = self.world.sense()
        return readings, self._frames(cycle, readings)

    def _snapshot(self, cycle: int):
        """The truth of the same state, to the oracle and the trace: after the frames are
        ready, in the time left before the tick (the controller needs it only after SYNC)."""
        truth = self.world.truth()
        if self.on_truth is not None:  # the oracle reads it when it handles this cycle
            self.on_truth(cycle, truth)
        self.trace.begin(cycle, truth)
        return truth

    # -- main loop ------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end after the current cycle (thread- and signal-safe)."""
        self._stop = True

    def run(self, progress: Callable[[int, int], None] | None = None) -> dict:
        """Run for the configured duration; return the summary (see :meth:`summary`).

        Cycle k, as on a synchronous bus (docs/protocol.md, "Timing"): at tick k the robot
        sends SYNC(k) and the sensor frames of state x_k (sampled during the previous period),
        applies the command that answered SYNC(k-1), steps x_k -> x_k+1 and samples the next
        sensors while the controller computes its answer to k. Tick k is the 1 kHz clock in
        real time, and the arrival of the command answering k-1 in lockstep. Strict lockstep
        (``command_delay_cycles = 0``) instead waits after SYNC(k) for the answer to k and
        applies it at once: no actuation delay, and the two nodes take turns.
        """
        # lockstep pins to the same core as real time (canlink.rt.request_cpu)
        with node_scheduling("robot", self.cfg.mode == "realtime") as sched, frozen_gc():
            self.stats.rt_scheduling = sched.granted
            return self._run(progress)

    def _run(self, progress: Callable[[int, int], None] | None) -> dict:
        cfg, world, stats, trace = self.cfg, self.world, self.stats, self.trace
        n_cycles = int(round(cfg.duration_s / self.contract.cycle_s))
        dt = self.contract.cycle_s
        delay = cfg.command_delay_cycles
        t0_wall = time.perf_counter()
        readings, frames, truth = self._observe(0)
        tick0 = self._tick0_s = time.monotonic()
        start_on_answer = cfg.mode == "realtime" and cfg.connect_timeout_s > 0
        start_frames: list[can.Message] = []
        add_busy, add_period = self._busy_s.add, self._period_s.add
        busy_ring, add_latency = self._busy_ring, self._add_latency
        sync_epochs = self._sync_epoch_ring
        clock = time.perf_counter
        sync_wall = math.nan
        for k in range(n_cycles):
            if self._stop:
                break
            cmd = None
            if delay and k > 0:  # tick k: the answer to SYNC(k-1)
                self._arrived_s = math.nan
                if k == 1 and start_on_answer:
                    cmd, waited_s = self._await_start(start_frames)
                    tick0 += waited_s  # the clock starts at the controller's first answer
                    t0_wall += waited_s
                    sync_wall += waited_s  # nor is the wait a SYNC period
                else:
                    cmd = self._await_command(k - 1, tick0 + k * dt)
                add_latency(k - 1, self._arrived_s - sync_wall)
            now = clock()
            if k > 0:
                add_period(now - sync_wall)
            sync_wall = self.sync_wall_s = now
            sync_epochs[k & 1] = (k, time.time())
            if k % self.cfg.status_every == 0:
                ready = self._status_ready
                frames = frames + (ready[1] if ready[0] == k else self._status_frames(k))
            self._send(frames)
            self._last_frames = frames
            if k == 0:
                start_frames = frames
            if not delay:  # strict lockstep: the answer to SYNC(k), applied at once
                self._arrived_s = math.nan
                cmd = self._await_command(k, math.inf)
                add_latency(k, self._arrived_s - sync_wall)
            servos = self.servos
            if cmd is not None:
                stats.connected = True
                stats.commands_accepted += 1
                servos.command_counts(
                    cmd.q_counts, self._bus_idx, self.counts_per_rad, self._cmd_full, cmd.cycle
                )
            targets = servos.tick(k * dt)
            world.set_joint_targets(targets, over_steps=self._steps_per_cycle)
            trace.end(cmd is not None, servos.hold, sync_wall)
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
            if k + 1 < n_cycles:
                readings, frames = self._sense(k + 1)
            work = clock() - sync_wall  # the robot's work of this cycle: the next tick is ready
            add_busy(work)
            busy_ring[k & 1] = (k, work)
            if k + 1 < n_cycles:
                truth = self._snapshot(k + 1)
            if k == TIMING_AFTER_CYCLES and self.on_timing is not None:
                self.on_timing(self.timing())
            if progress is not None:
                progress(k + 1, n_cycles)
        if delay and stats.cycles == n_cycles and n_cycles:
            # Close the last period at its tick: the answer to the last SYNC is due (and counted)
            # like any other, though no step is left to apply it to.
            self._arrived_s = math.nan
            self._await_command(n_cycles - 1, tick0 + n_cycles * dt)
            add_latency(n_cycles - 1, self._arrived_s - sync_wall)
        self.wall_time_s = time.perf_counter() - t0_wall
        self._bus_call(self._drain, n_cycles)
        self.trace.close()
        return self.summary()

    def _add_latency(self, cycle: int, latency_s: float) -> None:
        self._latency_s.add(latency_s)
        self._latency_ring[cycle & 1] = (cycle, latency_s)

    def timing_of(self, cycle: int) -> tuple[float, float]:
        """(work, command latency) of ``cycle`` in s, while it is one of the last two cycles
        (NaN otherwise or not yet known): the recording tap reads them one cycle late."""
        b = self._busy_ring[cycle & 1]
        lat = self._latency_ring[cycle & 1]
        return (b[1] if b[0] == cycle else math.nan, lat[1] if lat[0] == cycle else math.nan)

    def timing(self) -> dict:
        """The robot's work per cycle (SYNC(k) to the sensors of k+1 ready), the command
        latency (SYNC(k) to the answer's arrival) and the SYNC period, p50/p99/max in us (None
        before any)."""
        out = {}
        for name, h in (
            ("emulator_busy", self._busy_s),
            ("command_latency", self._latency_s),
            ("sync_period", self._period_s),
            ("answer_latency", self._answer_s),
        ):
            for q, v in (
                ("p50", h.quantile(0.5)),
                ("p99", h.quantile(0.99)),
                ("max", h.max if h.count else None),
            ):
                out[f"{name}_{q}_us"] = None if v is None else round(v * 1e6, 1)
        return out

    @property
    def latency_budget_s(self) -> float:
        """How long after its SYNC an answer may reach the bus: the deadline (lockstep
        ``deadline_s``), else one cycle period (real time's deadline is the next tick)."""
        return self.cfg.deadline_s or self.contract.cycle_s

    def budget_report(self) -> dict:
        """The answers' share over the latency budget, and a one-line warning when in real
        time that share would be deadline misses above 0.1 % of the cycles."""
        h, budget = self._answer_s, self.latency_budget_s
        over = h.count_above(budget)
        pct = 100.0 * over / h.count if h.count else None
        out = {
            "latency_budget_us": round(budget * 1e6, 1),
            "answer_over_budget_pct": None if pct is None else round(pct, 3),
            "warnings": [],
        }
        if self.cfg.mode == "lockstep" and pct is not None and pct >= 0.1:
            p99 = h.quantile(0.99)
            out["warnings"].append(
                f"{pct:.2g} % of the controller's answers reached the bus more than "
                f"{budget * 1e6:.0f} us after their SYNC (p99 {p99 * 1e6:.0f} us): in real "
                "time each is a deadline miss (lockstep --deadline-us drops them as real time "
                "would; docs/protocol.md, 'Latency budget')"
            )
        return out

    def summary(self) -> dict:
        """Machine-readable summary of the run so far."""
        rx = self.rx.stats
        s = self.stats
        sim_time_s = s.cycles * self.contract.cycle_s
        wall = getattr(self, "wall_time_s", float("nan"))
        return {
            "cycles": s.cycles,
            "sim_time_s": round(sim_time_s, 6),
            "wall_time_s": round(wall, 3),
            "realtime_factor": round(sim_time_s / wall, 3) if wall and wall > 0 else None,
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
            **self.timing(),
            **self.budget_report(),
            "truth_com_check_m": float(f"{self.world.truth_com_check_m:.3g}"),
            "rt_scheduling": s.rt_scheduling,
            "connected": s.connected,
            "fell": s.fell,
            "fell_at_s": s.fell_at_s,
            "bus_error": self.bus_error,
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
