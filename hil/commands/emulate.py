"""`hil emulate`: the emulated robot alone on a bus, for an external controller."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

from hil.commands._common import add_deadline_arg
from hil.errors import UserError
from hil.units import duration_arg, duration_type, seed_arg

EXAMPLES = """examples:
  hil emulate                              # lockstep on the default bus, waits for a controller
  hil emulate --realtime --duration 60 --ramp sine:amp=10,period=12
  hil emulate --bus socketcan:vcan0 --json
  hil emulate --trace truth.npz            # keep the ground truth (never on the robot's bus)
  hil emulate --live 8765                  # serve its channels to Foxglove/Lichtblick live
  hil emulate --lockstep --deadline-us 1000   # your controller judged as real time would
  hil emulate --realtime --connect-timeout 0  # start the clock at once (a bus monitor alone)

Start your controller (or `hil control`) on the same bus, best before the robot. The robot
waits up to --connect-timeout for the first command, the world still (in real time the 1 kHz
clock starts at that command); then lockstep waits up to 100 ms per cycle.
"""


def register(sub) -> None:
    import canlink

    p = sub.add_parser(
        "emulate",
        help="run the emulated robot alone, for an external controller",
        description="Run the emulated HOAP-3 on a moving ramp as a CAN device node.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--bus",
        default=canlink.DEFAULT_BUS_SPEC,
        metavar="SPEC",
        help=f"bus spec (default {canlink.DEFAULT_BUS_SPEC})",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--lockstep",
        dest="realtime",
        action="store_false",
        help="advance a cycle when its command arrived or timed out (default)",
    )
    mode.add_argument(
        "--realtime",
        dest="realtime",
        action="store_true",
        help="wall-clock 1 kHz; late commands are deadline misses",
    )
    p.add_argument(
        "--duration",
        type=duration_arg,
        default=30.0,
        metavar="S",
        help="simulated time (default 30 s)",
    )
    p.add_argument(
        "--ramp",
        default="default",
        metavar="PROFILE",
        help="ramp profile spec (default: the wire profile's default ramp)",
    )
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N", help="seed (default 0)")
    p.add_argument("--profile", default="fd", choices=("fd", "classic"), help="wire profile")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI")
    p.add_argument(
        "--connect-timeout",
        type=duration_type("--connect-timeout", allow_zero=True),
        default=10.0,
        metavar="S",
        help="wait this long for the first command, the world still (default 10 s; 0: start "
        "the clock at once, e.g. for a bus monitor or logger without a controller)",
    )
    add_deadline_arg(p)
    p.add_argument("--trace", metavar="FILE", help="write the ground-truth trace (.npz)")
    p.add_argument("--json", action="store_true", help="print a machine-readable summary")
    from hil.commands._common import add_secoc_arg  # SecOC

    add_secoc_arg(p)
    from hil.commands._common import add_log_args  # recording (hil/recording)

    add_log_args(p)
    p.set_defaults(func=run, realtime=False)


def run(args) -> int:
    # --- recording (hil/recording): recorder process, tap on the robot's bus ---
    import canlink
    from hil.commands._common import (
        live_from_args,
        log_path_from_args,
        print_live,
        secoc_key_from_args,
    )
    from hil.session.config import check_deadline
    from robot_emu.node import EmulatorConfig, EmulatorNode

    check_deadline(args.deadline_us, args.realtime)
    log = log_path_from_args(args, "emulate")
    live = live_from_args(args)
    recorder = tel = bus = None
    if log is not None or live is not None:
        import multiprocessing as mp

        from hil.recording import Recorder, TapBus, Telemetry
        from robot_emu import HOAP3_URDF
        from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

        canlink.open_bus_check(args.bus)
        contract = canlink.load_contract(profile=args.profile)
        recorder = Recorder(
            mp.get_context("spawn"),
            log,
            kind="emulate",
            profile=args.profile,
            config={k: v for k, v in vars(args).items() if k != "func"},
            expected_s=args.duration,
            urdf_path=HOAP3_URDF,
            fixed_posture_rad=dict(DEFAULT_POSTURE_RAD),
            rollover_min=args.log_rollover or None,
            seed=args.seed,
            live=live,
        )
        recorder.start()
        print_live(recorder.live_url)
        tel = Telemetry(recorder.queue, recorder.failed, source="emulator",
                        blocking=not args.realtime)  # fmt: skip
        own = [s.frame_id for s in contract.specs.values() if s.sender == "ROBOT"]
        bus = TapBus(canlink.open_bus(args.bus, fd=contract.is_fd), tel, own)
    # --- end recording ---
    fd, spool = tempfile.mkstemp(prefix="hil-emulate-truth-", suffix=".npy")
    os.close(fd)
    node = EmulatorNode(
        EmulatorConfig(
            bus=args.bus,
            profile=args.profile,
            mode="realtime" if args.realtime else "lockstep",
            duration_s=args.duration,
            ramp=args.ramp,
            seed=args.seed,
            gui=args.gui,
            connect_timeout_s=args.connect_timeout,
            deadline_s=None if args.deadline_us is None else args.deadline_us * 1e-6,
            secoc_key=secoc_key_from_args(args),  # SecOC
            trace_path=spool,  # the truth on disk as it goes: flat memory over hours
        ),
        bus=bus,
    )
    if tel is not None:  # recording
        from hil.recording import emulator_hook

        node.on_cycle = emulator_hook(node, tel)
    n = int(round(args.duration / node.contract.cycle_s))  # bus cycles (2 ms in classic)
    bar = None
    if not args.json:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="cyc", unit_scale=True, desc="hil emulate", leave=False)

    def tick(k: int, total: int) -> None:
        if bar is not None and (k % 100 == 0 or k == total):
            bar.n = k
            bar.refresh()

    try:
        summary = node.run(progress=tick)
    except KeyboardInterrupt:
        summary = node.summary()
    finally:
        if bar is not None:
            bar.close()
        node.trace.close()
        if args.trace:
            node.trace.save(args.trace)
        os.unlink(spool)
        node.close()
        if tel is not None:  # recording: ship the rest, close the log
            tel.close()
            bus.shutdown()
    if recorder is not None:
        res = recorder.close(dict(summary))
        summary["log"] = res["paths"][0] if res["paths"] else None
        if "live" in res:
            summary["live"] = res["live"]
        from hil.recording.recorder import recording_report

        summary["recording"], dropped = recording_report(res)
        if dropped:
            summary.setdefault("warnings", []).append(dropped)
    for w in summary.get("warnings") or []:
        print(f"hil emulate: warning: {w}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        width = max(len(k) for k in summary)
        for k, v in summary.items():
            print(f"{k:<{width}}  {v}", file=sys.stdout)
    if summary.get("bus_error"):  # e.g. SocketCAN interface down: the node stopped
        raise UserError(f"bus {args.bus} failed ({summary['bus_error']}); stopped after "
                        f"{summary['cycles']} cycles")  # fmt: skip
    return 1 if summary["fell"] else 0
