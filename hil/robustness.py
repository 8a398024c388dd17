"""`hil robustness`: where does the controller break? Faults swept over the ramp's phases.

One short soak per (fault, magnitude, phase) cell, run through the campaign machinery
(hil.campaign.run_cells: local workers or a Dask cluster), each judged by the soak's own
criteria (no fall, CoM error max, recovered within recovery_s). Output: a table (CSV, JSON), a
heat map (fault x magnitude against phase: pass/fail, CoM error max) and an HTML report.

A cell's soak starts level and at rest, like every soak, and blends into the default ramp's
trajectory so that the fault meets the ramp exactly at its phase, moving as it does in a long
soak: ramp(t) = b(t) * DEFAULT(t + phase - T_FAULT_S), with b a smoothstep from 0 to 1 over
BLEND_S, then the true trajectory for T_FAULT_S - BLEND_S before the fault. The ramp is a
csv: file sampled every 10 ms (PCHIP-interpolated by the robot), so the cell needs no new ramp
kind. The phase is the default ramp's time modulo its period (60 s on fd: roll 12 s, pitch
10 s): phase 10.447 s is where a 1 h soak's robot silence made it fall.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hil.errors import UserError

#: Simulated time of the fault in each cell's soak (s), and the blend into the trajectory.
T_FAULT_S = 6.0
BLEND_S = 3.0
#: After the fault: the soak's recovery window (criteria.recovery_s) plus a margin (s).
RECOVERY_S = 2.0
TAIL_S = 0.3
#: Period of the default ramp of each profile (lcm of its roll and pitch periods, s).
PERIOD_S = {"fd": 60.0, "classic": 12.0}

#: kind -> (default magnitudes, unit, what one cell injects). Magnitudes are durations in ms,
#: except command_burst (commands lost) and gyro_spike (counts of the gyro signal).
KINDS: dict[str, tuple[tuple[float, ...], str, str]] = {
    "robot_silence": ((15, 30, 60, 100, 200), "ms", "the robot sends nothing (no SYNC)"),
    "controller_silence": ((30, 60, 100, 200, 500, 1000), "ms", "the controller sends nothing"),
    "controller_kill": ((30, 100, 200, 500, 1000), "ms", "the controller process killed"),
    "command_burst": ((5, 20, 50), "commands", "consecutive joint commands lost"),
    "gyro_frozen": ((500,), "ms", "the gyro repeats one value"),
    "gyro_spike": ((300,), "counts", "+59 deg/s on the gyro's x axis for 5 ms"),
    "accel_stuck": ((500,), "ms", "the accelerometer repeats one value"),
}
#: The targets of issue #20: these pass at every phase (larger magnitudes are informative).
TARGETS = {"robot_silence": 200, "controller_silence": 200, "controller_kill": 1000}


@dataclass(frozen=True)
class Cell:
    kind: str
    magnitude: float
    phase_s: float

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.magnitude:g}-{self.phase_s:06.2f}".replace(".", "p")

    @property
    def duration_s(self) -> float:
        """How long the fault lasts (s)."""
        if self.kind in ("robot_silence", "controller_silence", "controller_kill"):
            return self.magnitude / 1000.0
        if self.kind == "command_burst":
            return self.magnitude / 1000.0  # one command per 1 ms cycle (fd)
        if self.kind == "gyro_spike":
            return 0.005
        return self.magnitude / 1000.0

    @property
    def target(self) -> bool:
        """Whether issue #20's targets include this cell."""
        lim = TARGETS.get(self.kind)
        return lim is not None and self.magnitude <= lim


def parse_faults(text: str | None) -> list[tuple[str, tuple[float, ...]]]:
    """``KIND[:M1/M2/...],...`` (None: every kind with its default magnitudes); one-line
    UserError naming what is accepted."""
    if text is None or not text.strip():
        return [(k, v[0]) for k, v in KINDS.items()]
    out = []
    for part in text.split(","):
        kind, _, mags = part.strip().partition(":")
        if kind not in KINDS:
            raise UserError(f"--faults {kind!r}: accepted kinds are {', '.join(KINDS)}")
        if mags:
            try:
                vals = tuple(float(m) for m in mags.split("/"))
            except ValueError:
                raise UserError(
                    f"--faults {part!r}: magnitudes are numbers separated by '/', e.g. {kind}:30/60"
                ) from None
            if not all(0 < v <= 10_000 and math.isfinite(v) for v in vals):
                raise UserError(f"--faults {part!r}: accepted magnitudes 0 < m <= 10000")
        else:
            vals = KINDS[kind][0]
        out.append((kind, vals))
    return out


def phases(n: int, profile: str = "fd") -> list[float]:
    """``n`` phases (s) evenly over the default ramp's period, from 0.5 s: on fd, 12 of them
    fall on the pitch's fastest instants (every 5 s, alternating direction) and two on the
    roll's (0.5 s and 30.5 s); 10.5 s is the 1 h soak's fall."""
    if not isinstance(n, int) or not 1 <= n <= 240:
        raise UserError(f"--phases {n!r}: accepted 1..240")
    period = PERIOD_S[profile]
    return [round(0.5 + k * period / n, 3) for k in range(n)]


def cells_of(faults: list[tuple[str, tuple[float, ...]]], phase_list: list[float]) -> list[Cell]:
    return [Cell(k, m, p) for k, mags in faults for m in mags for p in phase_list]


def episode_toml(cell: Cell, t_s: float = T_FAULT_S) -> str:
    """A fault plan with the cell's one episode at ``t_s`` (the soak's default criteria)."""
    head = (
        f'name = "{cell.name}"\n'
        f'description = "hil robustness cell: {KINDS[cell.kind][2]}"\n'
        "[criteria]\ncom_error_max_mm = 25.0\nslope_error_max_deg = 6.0\n"
        f"recovery_s = {RECOVERY_S}\nstall_s = 120.0\n[[episode]]\n"
    )
    d = cell.duration_s
    body = {
        "robot_silence": 'kind = "bus"\nfault = "silence"\nnode = "robot"\n',
        "controller_silence": 'kind = "bus"\nfault = "silence"\nnode = "controller"\n',
        "controller_kill": 'kind = "node"\nfault = "kill"\nnode = "controller"\n',
        "command_burst": 'kind = "bus"\nfault = "drop"\nnode = "controller"\nframe = "JOINT_CMD"\n',
        "gyro_frozen": 'kind = "sensor"\nsensor = "gyro"\nfault = "stuck"\n',
        "gyro_spike": f'kind = "sensor"\nsensor = "gyro"\nfault = "spike"\naxis = 0\n'
        f"value = {cell.magnitude:g}\n",
        "accel_stuck": 'kind = "sensor"\nsensor = "accel"\nfault = "stuck"\n',
    }[cell.kind]
    return head + body + f"duration_s = {d:.6g}\nat_s = [{t_s:.6g}]\n"


def ramp_csv(
    phase_s: float, path: str, end_s: float, profile: str = "fd", dt_s: float = 0.01
) -> None:
    """Write the cell's ramp (see the module doc) to ``path``: past ``end_s`` (the soak's
    end) it comes to rest and level over 2 s, as a csv: ramp must end (its last rate is 0)."""
    from robot_emu.ramp import DEFAULT_RAMP_SPECS, parse_ramp

    ramp = parse_ramp(DEFAULT_RAMP_SPECS[profile])
    t = np.arange(0.0, end_s + 2.0 + 1e-9, dt_s)
    shift = phase_s - T_FAULT_S + PERIOD_S[profile] * math.ceil(T_FAULT_S / PERIOD_S[profile])
    r, p, _, _ = ramp.evaluate(t + shift)
    s = np.clip(t / BLEND_S, 0.0, 1.0) * np.clip((end_s + 2.0 - t) / 2.0, 0.0, 1.0)
    b = s * s * (3.0 - 2.0 * s)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "roll_deg", "pitch_deg"])
        for row in zip(t, np.degrees(b * r), np.degrees(b * p), strict=True):
            w.writerow([f"{row[0]:.3f}", f"{row[1]:.6f}", f"{row[2]:.6f}"])


def cell_args(cell: Cell, folder: str, profile: str, extra: list[str]) -> list[str]:
    """The `hil soak` arguments of ``cell`` (its plan and ramp files written into folder)."""
    plan = os.path.join(folder, f"{cell.name}.toml")
    with open(plan, "w") as f:
        f.write(episode_toml(cell))
    ramp = os.path.join(folder, f"{cell.name}.ramp.csv")
    duration = T_FAULT_S + cell.duration_s + RECOVERY_S + TAIL_S
    ramp_csv(cell.phase_s, ramp, duration, profile)
    return [
        "--faults", plan, "--ramp", f"csv:{ramp}", "--duration", f"{duration:.3f}",
        "--profile", profile, *extra,
    ]  # fmt: skip


def row(cell: Cell, res: dict | None) -> dict:
    """One table row of a cell's result (run_cells' dict)."""
    rep = (res or {}).get("report") or {}
    ep = (rep.get("episodes") or [{}])[0]
    crit = rep.get("criteria") or {}
    failed = [k for k, v in crit.items() if not v["passed"]]
    m = rep.get("metrics") or {}
    return {
        "kind": cell.kind,
        "magnitude": cell.magnitude,
        "unit": KINDS[cell.kind][1],
        "phase_s": cell.phase_s,
        "target": cell.target,
        "passed": None if res is None else bool(res.get("passed")),  # None: not run
        "fell": m.get("fell"),
        "com_error_max_mm": ep.get("com_error_max_mm", m.get("com_error_max_mm")),
        "recovered": ep.get("recovered"),
        "servo_hold_s": ep.get("servo_hold_s"),
        "failed_criteria": ";".join(failed),
        "why": ep.get("why") if ep.get("ok") is False else "",
        "error": (res or {}).get("error") or ("not run" if res is None else ""),
        "wall_s": round(res["end_unix_s"] - res["start_unix_s"], 1)
        if res and res.get("end_unix_s") and res.get("start_unix_s")
        else None,
    }


COLUMNS = (
    "kind", "magnitude", "unit", "phase_s", "target", "passed", "fell", "com_error_max_mm",
    "recovered", "servo_hold_s", "failed_criteria", "why", "error", "wall_s",
)  # fmt: skip


def summarise(rows: list[dict]) -> dict:
    """Pass counts: all cells, the target cells, and the failing cells by kind."""
    tgt = [r for r in rows if r["target"]]
    return {
        "cells": len(rows),
        "passed": sum(r["passed"] is True for r in rows),
        "not_run": sum(r["passed"] is None for r in rows),
        "target_cells": len(tgt),
        "target_passed": sum(r["passed"] is True for r in tgt),
        "failed": [
            {k: r[k] for k in ("kind", "magnitude", "phase_s", "com_error_max_mm", "why")}
            for r in rows
            if r["passed"] is False
        ],
    }


def write_outputs(rows: list[dict], out_dir: str, title: str) -> dict[str, str]:
    """robustness.csv, robustness.json, robustness.png (heat map) and robustness.html."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {k: os.path.join(out_dir, f"robustness.{k}") for k in ("csv", "json", "png", "html")}
    with open(paths["csv"], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    summary = summarise(rows)
    with open(paths["json"], "w") as f:
        json.dump({"title": title, "summary": summary, "rows": rows}, f, indent=1)
    heat_map(rows, paths["png"], title)
    _html(rows, summary, paths, title)
    return paths


def heat_map(rows: list[dict], path: str, title: str) -> None:
    """Fault x magnitude (rows) against phase (columns): green pass, red fail, the CoM
    error max (mm) written in each cell; target cells framed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({(r["kind"], r["magnitude"]) for r in rows}, key=_kind_order)
    cols = sorted({r["phase_s"] for r in rows})
    grid = np.full((len(keys), len(cols)), np.nan)
    text = [["" for _ in cols] for _ in keys]
    framed = np.zeros(grid.shape, dtype=bool)
    for r in rows:
        i, j = keys.index((r["kind"], r["magnitude"])), cols.index(r["phase_s"])
        v = r["com_error_max_mm"]
        if r["passed"] is None:  # not run (interrupted): blank
            continue
        grid[i, j] = 1.0 if r["passed"] else 0.0
        text[i][j] = "-" if v is None else ("F" if r["fell"] else f"{v:.0f}")
        framed[i, j] = r["target"]
    fig, ax = plt.subplots(figsize=(1.2 + 0.55 * len(cols), 1.0 + 0.32 * len(keys)))
    cmap = matplotlib.colors.ListedColormap(["#d9534f", "#5cb85c"])
    ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0, vmax=1, aspect="auto")
    for i in range(len(keys)):
        for j in range(len(cols)):
            ax.text(j, i, text[i][j], ha="center", va="center", fontsize=7)
            if framed[i, j]:
                ax.add_patch(
                    plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=0.6, ec="black")
                )
    ax.set_xticks(range(len(cols)), [f"{c:g}" for c in cols], fontsize=7, rotation=90)
    ax.set_yticks(range(len(keys)), [f"{k} {m:g} {KINDS[k][1]}" for k, m in keys], fontsize=7)
    ax.set_xlabel("phase of the default ramp [s] (fault starts there)")
    ax.set_title(
        f"{title}: green pass, red fail, blank not run; CoM error max [mm] (F fell); "
        "framed: #20 targets",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _kind_order(key: tuple[str, float]) -> tuple[int, float]:
    return (list(KINDS).index(key[0]), key[1])


def _html(rows: list[dict], summary: dict, paths: dict, title: str) -> None:
    from html import escape

    fails = "".join(
        f"<tr><td>{escape(f['kind'])}</td><td>{f['magnitude']:g}</td><td>{f['phase_s']:g}</td>"
        f"<td>{f['com_error_max_mm']}</td><td>{escape(str(f['why'] or ''))}</td></tr>"
        for f in summary["failed"]
    )
    html = (
        f"<!doctype html><meta charset='utf-8'><title>{escape(title)}</title>"
        f"<h1>{escape(title)}</h1><p>{summary['passed']} of {summary['cells']} cells passed; "
        f"target cells (#20): {summary['target_passed']} of {summary['target_cells']}"
        + (f"; {summary['not_run']} not run (interrupted)" if summary["not_run"] else "")
        + ".</p>"
        f"<img src='{os.path.basename(paths['png'])}' style='max-width:100%'>"
        "<h2>Cells that failed</h2><table border=1 cellpadding=3><tr><th>fault</th>"
        "<th>magnitude</th><th>phase [s]</th><th>CoM max [mm]</th><th>why</th></tr>"
        f"{fails}</table><p>Every cell: {os.path.basename(paths['csv'])}, "
        f"{os.path.basename(paths['json'])}.</p>"
    )
    with open(paths["html"], "w") as f:
        f.write(html)


def run_robustness(
    faults: list[tuple[str, tuple[float, ...]]],
    n_phases: int,
    out_dir: str,
    *,
    profile: str = "fd",
    extra_args: list[str] | None = None,
    workers: int = 1,
    address: str | None = None,
    port_base: int = 36000,
    show_progress: bool = True,
    on_row: Callable[[dict], None] | None = None,
) -> dict:
    """Run the sweep; write its outputs into ``out_dir``; the summary with the paths.

    extra_args: more `hil soak` arguments for every cell (--seed, --controller,
    --controller-cmd, --realtime, ...). workers: soaks at a time locally (a soak needs two
    cores: 1 on a 2-core machine); address: a Dask scheduler (hil campaign's)."""
    from hil.campaign import CampaignInterrupted, run_cells

    if profile not in PERIOD_S:
        raise UserError(f"--profile {profile!r}: accepted {', '.join(PERIOD_S)}")
    cells = cells_of(faults, phases(n_phases, profile))
    folder = os.path.join(out_dir, "cells")
    os.makedirs(folder, exist_ok=True)
    args = [cell_args(c, folder, profile, list(extra_args or [])) for c in cells]
    interrupted = False
    try:
        results = run_cells(
            args,
            address=address,
            workers=workers,
            port_base=port_base,
            out=folder,
            names=[c.name for c in cells],
            show_progress=show_progress,
            on_result=(lambda r: on_row(row(cells[r["cell"]], r))) if on_row else None,
        )
    except CampaignInterrupted as exc:  # keep what finished
        results, interrupted = exc.results, True
    rows = [row(c, r) for c, r in zip(cells, results, strict=True)]
    paths = write_outputs(rows, out_dir, f"hil robustness ({profile})")
    out = {**summarise(rows), "paths": paths, "interrupted": interrupted}
    return out
