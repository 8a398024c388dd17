"""`hil rt-check`: will 1 kHz real time hold here, and with what margin (hil/rtcheck.py)."""

from __future__ import annotations

import argparse
import json
import sys

from hil.errors import UserError
from hil.units import duration_type

EXAMPLES = """examples:
  hil rt-check                       # timer wake-up probe + a 3 s real-time run, plain verdict
  hil rt-check --seconds 10 --json   # longer, one JSON object
  hil rt-check --profile classic     # the 2 ms classic-CAN cycle

exit status: 0 if real time holds (even with a thin margin), 1 if it does not, 2 on bad input.
"""


def register(sub) -> None:
    import canlink

    p = sub.add_parser(
        "rt-check",
        help="measure timer jitter and the loop's cost: will 1 kHz real time hold here?",
        description="Measure this machine's timer wake-up jitter and the emulator's and the "
        "controller's cycle cost in real-time scheduling, and say whether real time holds "
        "and with what margin.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--seconds",
        type=duration_type("--seconds"),
        default=3.0,
        metavar="S",
        help="length of the real-time run (default 3)",
    )
    p.add_argument("--profile", choices=canlink.PROFILES, default="fd", help="wire profile")
    p.add_argument("--bus", metavar="SPEC", help="bus spec (default: a port of its own)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _us(v) -> str:
    return "-" if v is None else f"{v:.0f} us"


def print_report(rep: dict, file=sys.stdout) -> None:
    t, lp = rep["timer"], rep["loop"]
    head = f"1 kHz real time on this machine: {rep['answer'].upper()}"
    if rep.get("why"):
        head += ": " + "; ".join(rep["why"])
    print(head, file=file)
    print(f"  machine     : {rep['machine']}, load {rep['load_avg_1min']}; speed: 1e6 Python "
          f"additions in {rep['python_loop_ms']:.0f} ms", file=file)  # fmt: skip
    print(f"  scheduling  : {t['scheduling']}", file=file)
    print(f"  {'part':<20} {'measured':>10} {'target':>10} {'limit':>10} {'headroom':>10}  status",
          file=file)  # fmt: skip
    for p in rep["parts"]:
        print(
            f"  {p['part']:<20} {_us(p['measured_us']):>10} {_us(p.get('target_us')):>10} "
            f"{_us(p.get('limit_us')):>10} {_us(p.get('headroom_us')):>10}  {p['status']}",
            file=file,
        )
    print(
        f"  timer       : wake-up late by p50 {_us(t['wakeup_p50_us'])}, p99 "
        f"{_us(t['wakeup_p99_us'])}, max {_us(t['wakeup_max_us'])}",
        file=file,
    )
    print(
        f"  robot       : work per cycle p50 {_us(lp['emulator_busy_p50_us'])}, p99 "
        f"{_us(lp['emulator_busy_p99_us'])}; margin {_us(rep['robot_margin_us'])} of "
        f"{rep['period_us']:.0f} us",
        file=file,
    )
    print(
        f"  controller  : answer latency p50 {_us(lp.get('answer_latency_p50_us'))}, p99 "
        f"{_us(lp.get('answer_latency_p99_us'))} (compute p99 {_us(lp['cycle_time_p99_us'])}); "
        f"margin {_us(rep['controller_margin_us'])}",
        file=file,
    )
    print(
        f"  run         : {lp['sim_time_s']:g} s, realtime_factor {lp['realtime_factor']}, "
        f"deadline misses {rep['deadline_misses']} ({rep['deadline_miss_pct']:.3f} %), fell "
        f"{lp['fell']}; SYNC period p99 {_us(lp['sync_period_p99_us'])}, max "
        f"{_us(lp['sync_period_max_us'])}",
        file=file,
    )


def run(args) -> int:
    from hil.rtcheck import rt_check

    if not 0.5 <= args.seconds <= 600:
        raise UserError(f"--seconds {args.seconds!r}: accepted 0.5..600 s")
    if args.bus is not None:
        import canlink

        canlink.open_bus_check(args.bus)
    rep = rt_check(args.seconds, profile=args.profile, bus=args.bus)
    if args.json:
        print(json.dumps(rep))
    else:
        print_report(rep)
    return 0 if rep["answer"] != "does not hold" else 1
