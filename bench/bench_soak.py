"""Soak cost against `hil run`: the robot's (and the controller's) CPU time per cycle in a
soak with the default fault plan and in a plain run of the same ramp, seed and length, side by
side in one process, and the soak's speed (target: soak robot <= 1.2x the run's robot; a 1 h
default soak in <= 40 min wall, i.e. >= 1.5x real time).

    .venv/bin/python bench/bench_soak.py [--duration 30] [--repeat 2] [--faults default] [--log]

CPU time (user + system, from /proc, sampled by the session from 10 s of simulated time to
the end) is what a node costs whatever else the machine runs, so the ratio holds on a loaded
host; the wall-time figures need an idle one. Run by hand (not part of the test suite).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import tempfile

from hil.faultplan import load_plan
from hil.runner import RunConfig, run
from hil.soak import SoakConfig, run_soak

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"


def _cpu(mem: dict, node: str) -> float:
    m = mem.get(node) or {}
    return float(m.get("cpu_us_per_cycle") or float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s per run")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each, interleaved")
    ap.add_argument("--faults", default="default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log", action="store_true", help="both write their MCAP log")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="bench-soak-")
    port = 20000 + (os.getpid() * 17) % 20000
    bus = f"udp_multicast:{GROUP}@{port}"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}")  # fmt: skip
    rows: dict[str, list[tuple[float, ...]]] = {"run": [], "soak": []}
    for i in range(a.repeat):
        out = run(
            RunConfig(duration_s=a.duration, seed=a.seed, bus=bus, lockstep_timeout_s=0.01),
            show_progress=False,
            log_path=os.path.join(tmp, f"run{i}.mcap") if a.log else None,
        )
        rows["run"].append(
            (
                _cpu(out["memory"], "robot"),
                _cpu(out["memory"], "controller"),
                out["realtime_factor"],
                _cpu(out["memory"], "recorder"),
            )
        )
        rep = run_soak(
            SoakConfig(duration_s=a.duration, seed=a.seed, plan=load_plan(a.faults), bus=bus),
            show_progress=False,
            log_path=os.path.join(tmp, f"soak{i}.mcap") if a.log else None,
        )
        rows["soak"].append(
            (
                _cpu(rep["memory"], "robot"),
                _cpu(rep["memory"], "controller"),
                rep["realtime_factor"],
                _cpu(rep["memory"], "recorder"),
            )
        )
        print(
            f"  #{i}: run robot {rows['run'][-1][0]:.0f} us/cycle, controller "
            f"{rows['run'][-1][1]:.0f}, x{rows['run'][-1][2]}; soak robot {rows['soak'][-1][0]:.0f}"
            f", controller {rows['soak'][-1][1]:.0f}, x{rows['soak'][-1][2]} "
            f"(passed {rep['passed']}); recorder run {rows['run'][-1][3]:.0f} soak "
            f"{rows['soak'][-1][3]:.0f} us/cycle; load {os.getloadavg()[0]:.2f}"
        )
    med = {k: [statistics.median(c) for c in zip(*v, strict=True)] for k, v in rows.items()}
    r_robot = med["soak"][0] / med["run"][0]
    print(f"robot CPU per cycle: run {med['run'][0]:.0f} us, soak {med['soak'][0]:.0f} us, "
          f"soak/run {r_robot:.3f} (target <= 1.2)")  # fmt: skip
    print(f"controller CPU per cycle: run {med['run'][1]:.0f} us, soak {med['soak'][1]:.0f} us, "
          f"soak/run {med['soak'][1] / med['run'][1]:.3f}")  # fmt: skip
    # soak speed includes start-up: the 1 h figure uses the steady cost instead
    print(f"soak speed x{med['soak'][2]:.3f} real time; a 1 h soak at this speed: "
          f"{60 / med['soak'][2]:.0f} min wall (target <= 40)")  # fmt: skip
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
