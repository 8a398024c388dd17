"""`hil analyze`: metrics, plots and an HTML report from an MCAP log alone."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from hil.errors import UserError

EXAMPLES = """examples:
  hil analyze logs/run-20260101-120000-4242.mcap             # report in <log>_report/
  hil analyze logs/run.mcap --out /tmp/report --json         # one JSON object on stdout
  hil analyze logs/long.mcap logs/long.001.mcap logs/long.002.mcap   # a rolled-over log

Writes summary.json (the keys of `hil run --json`, recomputed from the log: deadline misses,
late commands, the SYNC period, robot work and command latency p50/p99/max included), slope.png,
com_time.png, com_xy.png, joints.png, cycle_time.png, sync_period.png (SYNC period jitter),
bus.png and report.html (self-contained). Logs recorded before the timing was logged analyse
too: those keys are null.
A log cut short (killed run, full disk) is analysed up to its last complete chunk and the
recovery is reported; a file that is not MCAP is refused with one line (exit 2).
"""


def register(sub) -> None:
    p = sub.add_parser(
        "analyze",
        help="metrics, plots and an HTML report from an MCAP log",
        description="Recompute the run summary from an MCAP log written by hil run/emulate/record "
        "and plot it (streams the log: constant memory).",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", nargs="+", metavar="LOG", help="MCAP file(s); rolled-over parts in order")
    p.add_argument("--out", metavar="DIR", help="output folder (default <first log>_report)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--no-plots", action="store_true", help="metrics only (no PNG, no HTML)")
    p.set_defaults(func=run)


def _print(summary: dict, file=None) -> None:
    file = file or sys.stdout
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        print(f"{k:<{width}}  {v}", file=file)


def run(args) -> int:
    from hil.analysis import LogError, analyse, open_log

    reader = open_log(args.log)
    try:
        an = analyse(reader)
    except (LogError, UserError):
        raise
    except Exception as exc:  # a damaged log must give one line, never a traceback
        raise LogError(
            f"LOG {args.log[0]!r}: cannot be analysed ({type(exc).__name__}: {exc})"
        ) from exc
    for rec in reader.recovery:
        if not rec.complete:
            print(f"hil analyze: recovery: {rec.line()}", file=sys.stderr)
    if not an.topics:
        print(f"hil analyze: warning: no messages in {args.log[0]!r}", file=sys.stderr)
    out_dir = (
        Path(args.out)
        if args.out
        else Path(args.log[0]).with_name(Path(args.log[0]).stem + "_report")
    )
    try:
        os.makedirs(out_dir, exist_ok=True)
        with open(out_dir / "summary.json", "w") as f:
            json.dump(an.summary, f, indent=1)
        if not args.no_plots:
            from hil.analysis.plots import plot_all
            from hil.analysis.report import write_html

            plots = plot_all(an, str(out_dir))
            write_html(an, plots, str(out_dir / "report.html"), reader)
    except OSError as exc:
        raise UserError(f"--out {str(out_dir)!r}: cannot write ({exc.strerror})") from None
    if args.json:
        print(json.dumps(an.summary))
    else:
        _print(an.summary)
        print(f"{'report':<{max(len(k) for k in an.summary)}}  {out_dir}")
    return 0
