"""`hil campaign SPEC.toml`: a matrix of soaks, locally in parallel or on a Dask cluster."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

EXAMPLES = """examples:
  hil campaign nightly.toml                       # local, `workers` runs at a time
  hil campaign nightly.toml --out results/ --workers 1
  hil campaign nightly.toml --address tcp://scheduler:8786   # Dask (pip install '.[campaign]')
  hil campaign nightly.toml --address tcp://scheduler:8786 --out s3://bucket/nightly/

Dask cluster (docs/soak.md "Campaigns"): on one machine `dask scheduler`, on each machine
  dask worker tcp://scheduler:8786 --resources soak=N     # N = cores // 2
Every run asks for soak=1, so a worker runs N soaks at a time whatever its --nthreads (a soak
needs two cores: emulator and controller); a worker without the resource gets no run. Workers
need hoap3-hil installed (the same version and DBC as here, checked) and no shared disk: each
soak runs with the worker's own interpreter in the worker's scratch folder and its report,
JUnit and log come back here. With --out on an fsspec URL every worker can also reach, the
workers write the logs there themselves (for logs too big to send through Dask). A worker that
dies has its run rerun elsewhere (column attempts); its soak processes die with it.

spec (TOML): name, duration, ramps, seeds, faults, controllers, secoc_key, workers, port_base,
log, timeout_s (see hil/campaign.py). Every run is `hil soak` on its own udp_multicast port.
outputs in --out: results.csv, results.parquet (if pyarrow), summary.png, runNNNN.json (full
report), runNNNN.junit.xml (+ runNNNN.mcap with log = true); results.csv is rewritten as runs
finish, so an interrupted campaign keeps its finished rows.
exit status: 0 every run passed, 1 a run failed, 2 bad input, 130 interrupted.
"""


def register(sub) -> None:
    p = sub.add_parser(
        "campaign",
        help="run a matrix of soaks (ramps x seeds x fault plans x controllers)",
        description="Run every combination of the spec's ramps, seeds, fault plans and "
        "controllers as `hil soak` runs, each on its own bus port, locally or on a Dask "
        "cluster; gather one results table, the reports, JUnit files, logs and a summary plot.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("spec", metavar="SPEC.toml", help="campaign spec")
    p.add_argument(
        "--out",
        metavar="DIR|URL",
        help="output folder or fsspec URL (file:///shared/x, s3://bucket/prefix) "
        "(default campaign-<name>-<time>)",
    )
    p.add_argument("--workers", type=int, metavar="N", help="local parallel runs (spec: workers)")
    p.add_argument(
        "--address",
        metavar="tcp://HOST:PORT",
        help="run on this Dask scheduler (workers started with --resources soak=N)",
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="with --address: seconds to wait for the scheduler and for a worker offering the "
        "soak resource, and how long the cluster may have none mid-campaign (default 30)",
    )
    p.add_argument("--json", action="store_true", help="print the result rows as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from hil.campaign import CampaignInterrupted, load_campaign, run_campaign
    from hil.errors import UserError

    c = load_campaign(args.spec)
    if args.workers is not None and not 1 <= args.workers <= 256:
        raise UserError(f"--workers {args.workers}: accepted is 1..256")
    if not args.connect_timeout > 0:
        raise UserError(f"--connect-timeout {args.connect_timeout:g}: accepted is > 0 s")
    out = args.out or f"campaign-{c.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    n = len(c.runs())
    if args.address and c.log and "://" not in out and c.duration_s > 600:
        tqdm.write(
            f"hil campaign: note: each log (~{0.32 * c.duration_s:.0f} MB) comes back through "
            "Dask; --out on a URL the workers reach lets them write it there",
            file=sys.stderr,
        )

    def progress(r: dict) -> None:
        if not args.json:
            tqdm.write(
                f"run {r['run'] + 1}/{n} {'PASS' if r['passed'] else 'FAIL'} ramp={r['ramp']} "
                f"seed={r['seed']} faults={os.path.basename(r['faults'])} "
                f"controller={r['controller']} com_max={r['com_error_max_mm']} mm "
                f"worker={r['worker']} attempts={r['attempts']} "
                f"{r['failed_criteria'] or ''}{r['error'] or ''}"
            )

    try:
        rows = run_campaign(
            c,
            out,
            address=args.address,
            workers=args.workers,
            progress=progress,
            show_progress=not args.json,
            connect_timeout_s=args.connect_timeout,
        )
    except CampaignInterrupted as exc:
        done = sum(r is not None for r in exc.results)
        print(f"hil campaign: {done} of {n} runs finished, kept in {out}", file=sys.stderr)
        raise KeyboardInterrupt from None
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{sum(r['passed'] for r in rows)}/{len(rows)} passed; results in {out}")
    return 0 if rows and all(r["passed"] for r in rows) else 1
