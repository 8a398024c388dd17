"""`hil soak`: a long lockstep run with fault injection and pass/fail criteria."""

from __future__ import annotations

import argparse
import json
import sys

from hil.commands._common import (
    CONTROLLERS,
    add_log_args,
    add_secoc_arg,
    add_wire_args,
    live_from_args,
    log_path_from_args,
    notify,
    secoc_key_from_args,
    warn_pitch,
    wire_from_args,
)
from hil.units import parse_duration, seed_arg

EXAMPLES = """examples:
  hil soak --duration 2h                      # default fault plan, progress bar, table
  hil soak --duration 30m --faults none --json
  hil soak --duration 90 --faults my_plan.toml --seed 7 --junit soak.xml
  hil soak --duration 60 --secoc-key 00112233445566778899aabbccddeeff --rogue
  hil soak --duration 60 --no-log
  hil soak --duration 60 --wire-timing        # frames take their wire time (ID arbitration)
  hil soak --duration 1h --strict-lockstep    # zero-delay lockstep (the nodes take turns)
  hil soak --profile classic --duration 20    # classic CAN, its roll-only ramp
  hil soak --duration 10m --live 8765         # watch it in Foxglove/Lichtblick as it goes
  hil soak --duration 10m --realtime          # 1 kHz on the wall clock, as on a HIL rig
  hil soak --duration 60 --controller-cmd "./my_ctrl --bus {bus}"   # soak YOUR controller
  hil soak --bus socketcan:vcan0 --controller-cmd "examples/c_controller/hoap3_ctrl {interface}"

criteria (one JUnit testcase each): never_fell, com_error, slope_error, frames_reconciled,
fault_responses, no_crash_no_hang, log_intact; with --realtime also deadline_misses (ticks
without a command outside the fault windows, < 0.1 %). Bounds are in the plan's [criteria] table.
exit status: 0 all criteria passed, 1 a criterion failed, 2 bad input.
"""


def register(sub) -> None:
    import canlink

    p = sub.add_parser(
        "soak",
        help="long lockstep run with fault injection, judged pass/fail (JUnit for CI)",
        description="Run the emulator and the controller in lockstep for a long simulated time "
        "while a seeded fault plan injects bus, sensor, actuator and node faults; reconcile "
        "what was injected with what the receivers saw and check every criterion.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--duration",
        default="60",
        metavar="D",
        help="simulated time: seconds or with a unit (90, 30m, 2h) (default 60)",
    )
    p.add_argument(
        "--ramp",
        default="default",
        metavar="PROFILE",
        help="ramp profile spec (default: the wire profile's default ramp)",
    )
    p.add_argument(
        "--profile",
        default="fd",
        choices=("fd", "classic"),
        help="wire profile: CAN FD with 21 joints, or classic CAN with 6 (default fd)",
    )
    p.add_argument(
        "--faults",
        default="default",
        metavar="PLAN",
        help="fault plan: default, none, or a TOML file (default: default)",
    )
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N", help="seed (default 0)")
    p.add_argument("--controller", default="sesc-kf", choices=CONTROLLERS)
    p.add_argument("--bus", default=canlink.DEFAULT_BUS_SPEC, metavar="SPEC", help="bus spec")
    add_secoc_arg(p)
    p.add_argument(
        "--rogue",
        action="store_true",
        help="add a rogue node injecting forged and replayed joint commands",
    )
    p.add_argument(
        "--controller-cmd",
        metavar="CMD",
        help="run this program as the controller node instead of ours (its output goes to the "
        "run folder); {bus} is replaced by the bus spec, {interface} by what follows its kind "
        "(vcan0), {port} by the udp_multicast port, {profile} by fd/classic. The soak kills "
        "and restarts it for the plan's kill episodes and judges it from the robot's side "
        "and the bus (the slope estimate is not judged)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="run at 1 kHz on the wall clock with real-time scheduling (as hil run --realtime); "
        "a killed controller is replaced at the planned instant by one started ahead, while "
        "the robot keeps its clock (servo hold after 20 ms)",
    )
    p.add_argument("--junit", metavar="FILE", help="write JUnit XML (one testcase per criterion)")
    p.add_argument("--report", metavar="FILE", help="write the full JSON report (with events)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    add_wire_args(p)
    add_log_args(p)
    p.set_defaults(func=run)


def print_table(rep: dict, file=sys.stdout) -> None:
    m = rep["metrics"]
    print(
        f"soak {rep['faults']}: {'PASS' if rep['passed'] else 'FAIL'}  sim {rep['sim_time_s']} s"
        f"  wall {rep['wall_time_s']} s  x{rep['realtime_factor']}",
        file=file,
    )
    for name, v in rep["criteria"].items():
        print(f"  {'ok  ' if v['passed'] else 'FAIL'} {name:<18} {v['detail']}", file=file)
    inj = {
        k: rep["counters"]["robot"][k] + rep["counters"]["controller"][k]
        for k in (
            "dropped",
            "burst_dropped",
            "corrupted",
            "duplicated",
            "reordered",
            "delayed",
            "silenced",
            "babble",
        )
    }
    print(f"  injected: {inj}", file=file)
    print(
        f"  frames lost / rejected: {m['frames_lost']} / {m['frames_rejected']}; "
        f"episodes {len(rep['episodes'])}, kills {len(rep['kills'])}",
        file=file,
    )
    print(f"  log: {rep['log']}", file=file)
    if rep.get("live"):
        lv = rep["live"]
        print(f"  live view: {lv['url']}: {lv['viewers']} viewers, {lv['messages_served']} "
              f"messages, {lv['outbox_overflows']} outbox overflows", file=file)  # fmt: skip


def run(args) -> int:
    from hil.faultplan import load_plan
    from hil.session import RunConfig
    from hil.soak import SoakConfig, junit_xml, run_soak

    duration = parse_duration(args.duration)
    warn_pitch(
        "soak",
        RunConfig(
            duration_s=duration, ramp=args.ramp, seed=args.seed, profile=args.profile,
            bus=args.bus,
        ),
    )  # fmt: skip
    plan = load_plan(args.faults)
    cfg = SoakConfig(
        duration_s=duration,
        ramp=args.ramp,
        seed=args.seed,
        plan=plan,
        controller=args.controller,
        bus=args.bus,
        secoc_key=secoc_key_from_args(args),
        rogue=args.rogue,
        wire_timing=wire_from_args(args),
        strict_lockstep=args.strict_lockstep,
        pipeline=args.pipeline,
        deadline_us=args.deadline_us,
        profile=args.profile,
        realtime=args.realtime,
        controller_cmd=args.controller_cmd,
    )
    log = log_path_from_args(args, "soak")
    rep = run_soak(
        cfg,
        show_progress=not args.json,
        log_path=log,
        log_rollover_min=args.log_rollover or None,
        live=live_from_args(args),
        notify=notify,
    )
    if args.junit:
        with open(args.junit, "w") as f:
            f.write(junit_xml(rep))
    if args.report:
        with open(args.report, "w") as f:
            json.dump(rep, f, indent=1)
    for w in rep["metrics"].get("warnings") or []:
        print(f"hil soak: warning: {w}", file=sys.stderr)
    if args.json:
        print(json.dumps({k: v for k, v in rep.items() if k != "events"}))
    else:
        print_table(rep)
    return 0 if rep["passed"] else 1
