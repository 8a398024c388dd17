"""The child entry points of a session: the robot node and our controller node, each in its
own process, with what the session wraps around them (recording tap, fault injection, wire
timing, the oracle cell, the early timing report). Both write their summary (JSON) and trace
into the session's folder."""

from __future__ import annotations

import glob
import json
import math
import os

import canlink
from hil import oracle

#: The robot's truth trace in the session's folder (canlink.records spool).
TRUTH_FILE = "truth.npy"
#: Our controller's trace, one file per incarnation n (a soak restarts it).
CONTROLLER_FILE = "controller-{n}.npy"


def die_with_parent() -> None:
    """Linux: have the kernel SIGKILL this node process when the session's process (the thread
    that started it) dies, so that a killed `hil run` or `hil soak` leaves no node running."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before we asked
        os._exit(1)


def controller_trace_files(out_dir: str) -> list[str]:
    """The controller trace files of a session's folder, in incarnation order."""
    files = glob.glob(os.path.join(out_dir, CONTROLLER_FILE.format(n="*")))
    return sorted(files, key=lambda f: int(f.rsplit("-", 1)[1].split(".")[0]))


def emulator_main(
    cfg: dict, out_dir: str, progress, cell, ready, rec=None, inject=None, wire=None, timing=None
) -> None:
    from robot_emu.node import EmulatorConfig, EmulatorNode

    die_with_parent()
    contract = canlink.load_contract(profile=cfg["profile"])
    tel = bus = None
    # --- faults of a controller program's transmitter (hil soak --controller-cmd): applied
    # where the robot receives its frames, below the tap (the log shows what the wire carried)
    peer_inj = None
    if inject is not None and inject.get("peer") is not None:
        from hil.faultplan import NodeInjection

        peer = inject["peer"]
        peer_inj = NodeInjection("controller", inject["spec"], peer["shared"])
        holder_p: list = []
        ids = [s.frame_id for s in contract.specs.values() if s.sender != "ROBOT"]
        bus = peer_inj.wrap_receive(
            canlink.open_bus(cfg["bus"], fd=contract.is_fd),
            lambda: holder_p[0].world.t_s if holder_p else 0.0,
            ids,
        )
    # --- recording (hil/recording): tap the robot's bus and its cycle hook ---
    if rec is not None:
        from hil.recording import TapBus, Telemetry, emulator_hook

        tel = Telemetry(rec[0], rec[1], source="emulator", blocking=cfg["mode"] == "lockstep")
        own = [s.frame_id for s in contract.specs.values() if s.sender == "ROBOT"]
        raw = bus if bus is not None else canlink.open_bus(cfg["bus"], fd=contract.is_fd)
        bus = TapBus(raw, tel, own)
    # --- faults (hil/faultplan): wrap the bus, the sensor models and the servos ---
    inj = None
    if inject is not None:
        from hil.faultplan import NodeInjection

        inj = NodeInjection(
            "robot",
            inject["spec"],
            inject.get("shared"),
            gate=inject.get("gate"),
            gate_blocking=inject.get("gate_blocking", True),
        )
        raw = bus if bus is not None else canlink.open_bus(cfg["bus"], fd=cfg["profile"] == "fd")
        holder: list = []
        bus = inj.wrap_bus(raw, lambda: holder[0].world.t_s if holder else 0.0)
    # --- end faults ---
    # --- wire timing (canlink.wiretime): the robot replays each cycle on a wire model. Outside
    # the fault wrappers, so it sees every frame the node sends (a dropped SYNC would leave it
    # on the wrong cycle) and the frames the faults let through.
    wire_bus = None
    if wire is not None:
        from canlink.wiretime import LockstepWireBus

        raw = bus if bus is not None else canlink.open_bus(cfg["bus"], fd=contract.is_fd)
        bus = wire_bus = LockstepWireBus(raw, contract, **wire)
    # the truth trace is spooled into the session's folder as the run goes (flat memory)
    cfg = {**cfg, "trace_path": cfg.get("trace_path") or os.path.join(out_dir, TRUTH_FILE)}
    node = EmulatorNode(EmulatorConfig(**cfg), bus=bus)
    if tel is not None:
        node.on_cycle = emulator_hook(node, tel)
    # --- end recording ---
    if inj is not None:  # faults
        holder.append(node)
        inj.attach_robot(node)
        node.on_cycle = inj.cycle_hook(node, node.on_cycle)
        if peer_inj is not None:  # a controller program restarted by the soak: SYNC and
            holder_p.append(node)  # sensors again until its first answer (EmulatorNode.rejoin)
            inj.on_restart = node.rejoin
    if cell is not None:
        node.on_truth = oracle.writer(cell)
    if timing is not None:  # the early timing report (runner.warn_if_tight)

        def on_timing(t: dict) -> None:
            timing[1] = t["emulator_busy_p99_us"] or math.nan
            timing[2] = t["command_latency_p99_us"] or math.nan
            timing[3] = node.stats.deadline_misses
            timing[0] = 1.0

        node.on_timing = on_timing
    ready.set()

    def tick(k: int, n: int) -> None:
        if k % 50 == 0 or k == n:
            progress.value = k

    try:
        summary = node.run(progress=tick)
    finally:
        node.trace.close()
        with open(os.path.join(out_dir, "emulator.json"), "w") as f:
            emu_summary = node.summary()
            if wire_bus is not None:
                emu_summary["wire"] = wire_bus.report()
            json.dump(emu_summary, f)
        node.close()
        if inj is not None:  # faults
            inj.publish_rx(node.rx, node.stats.cycles)  # the frames of the last period too
            inj.save(os.path.join(out_dir, "faults_robot.json"))
            inj.close(own_inner=tel is None)
        if peer_inj is not None:
            peer_inj.save(os.path.join(out_dir, "faults_controller.json"))
        if tel is not None:  # recording
            tel.close()
            bus.shutdown()
        if wire_bus is not None and tel is None:  # (with recording, bus is the wire bus)
            wire_bus.shutdown()
    progress.value = summary["cycles"]


def controller_main(cfg: dict, out_dir: str, cell, ready, rec=None, inject=None, go=None) -> None:
    """Our controller node. ``go`` (an Event, real-time soak restarts): a standby, fully
    started (bus open, kernels compiled) while another controller still runs; it waits for
    ``go``, drops what its socket queued meanwhile and joins the running robot at once, as a
    board that boots in the plan's down time."""
    from controller.law import LawConfig
    from controller.node import ControllerConfig, ControllerNode

    die_with_parent()
    law = cfg.pop("law", None)
    if law is not None:
        cfg["law"] = LawConfig(**law)
    source = oracle.reader(cell) if cell is not None else None
    inj = bus = None
    if inject is not None:  # faults (hil/faultplan): wrap the controller's bus
        from hil.faultplan import NodeInjection

        inj = NodeInjection("controller", inject["spec"], inject.get("shared"), inject.get("base"))
        holder: list = []
        bus = inj.wrap_bus(
            canlink.open_bus(cfg["bus"], fd=cfg["profile"] == "fd"),
            lambda: max(holder[0]._last_sync, 0) * holder[0].contract.cycle_s if holder else 0.0,
        )
    node = ControllerNode(ControllerConfig(**cfg), bus=bus, slope_source=source)
    tel = None
    if rec is not None:  # recording (hil/recording)
        from hil.recording import Telemetry, controller_hook

        tel = Telemetry(rec[0], rec[1], source="controller", blocking=not cfg["realtime"])
        node.on_cycle = controller_hook(node, tel)
    if inj is not None:  # faults
        holder.append(node)
        node.on_cycle = inj.cycle_hook(node, node.on_cycle)
    ready.set()

    def wait_for_go() -> None:
        """A standby, scheduled as the controller (one step below its real-time priority, so
        it never delays the running one), until its turn; it drops what its socket queues
        every 20 ms, so that joining costs almost nothing."""
        fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
        prio = os.sched_getparam(0).sched_priority
        if fifo:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, prio - 10)))
        while not go.wait(0.02):
            node.drop_queued()
        if fifo:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        try:  # it started niced (hil.session.Session.start_controller)
            os.setpriority(os.PRIO_PROCESS, 0, 0)
        except OSError:
            pass
        node.drop_queued()
        if inj is not None:  # its receiver counts continue those of the ones before
            inj.base = list(inj.shared)

    try:
        summary = node.run(before=wait_for_go if go is not None else None)
    finally:
        node.trace.close()
        node.close()
        if inj is not None:  # faults
            inj.publish_rx(node.rx, node.stats.cycles)  # the last cycles' counts too
            inj.save(os.path.join(out_dir, "faults_controller.json"))
            inj.close(own_inner=True)
        if tel is not None:
            tel.close()
    with open(os.path.join(out_dir, "controller.json"), "w") as f:
        json.dump(summary, f)
