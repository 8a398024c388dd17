"""Self-contained HTML report: summary table, plots as base64 PNGs, metadata, events."""

from __future__ import annotations

import base64
import html
import json

from hil.analysis.metrics import Analysis

_LEVELS = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}
_CSS = """body{font-family:sans-serif;max-width:1000px;margin:auto;padding:1em}
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}
img{max-width:100%;border:1px solid #eee;margin:6px 0}.warn{color:#b00}"""


_CAPTIONS = {
    "sync_period": "The robot node's clock: the spacing of its SYNC frames against the cycle "
    "period (real time: the timer's jitter and the robot's overruns; lockstep: the pace of the "
    "two nodes), the robot's work per cycle and the latency of the controller's answer, both "
    "from SYNC(k). An answer later than the next SYNC is a deadline miss in real time. Axes are "
    "linear within +-100 us and logarithmic beyond.",
}


def _table(rows) -> str:
    body = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows
    )
    return f"<table>{body}</table>"


def write_html(an: Analysis, plots: dict[str, str], path: str, reader) -> None:
    """Write the report to `path` (one file, no external references)."""
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><style>{_CSS}</style>"]
    parts.append(f"<title>hil analyze: {html.escape(reader.paths[0])}</title></head><body>")
    parts.append(f"<h1>Run report</h1><p>{html.escape(', '.join(reader.paths))}</p>")
    for rec in reader.recovery:
        cls = "" if rec.complete else " class='warn'"
        parts.append(f"<p{cls}>{html.escape(rec.line())}</p>")
    parts.append("<h2>Summary</h2>" + _table(an.summary.items()))
    titles = {
        "slope": "True vs estimated slope",
        "com_time": "CoM projection vs support polygon, over time",
        "com_xy": "CoM projection, XY trace",
        "joints": "Joint targets and positions",
        "cycle_time": "Cycle time and deadline misses",
        "sync_period": "SYNC period jitter, robot work and command latency",
        "bus": "Bus load and frame loss",
    }
    for name, p in plots.items():
        with open(p, "rb") as f:
            b64 = base64.b64encode(f.read()).decode()
        parts.append(f"<h2>{html.escape(titles.get(name, name))}</h2>")
        if name in _CAPTIONS:
            parts.append(f"<p>{html.escape(_CAPTIONS[name])}</p>")
        parts.append(f"<img alt='{name}' src='data:image/png;base64,{b64}'>")
    parts.append(f"<h2>Events ({an.n_events})</h2>")
    if an.events:
        rows = "".join(
            f"<tr><td>{t:.3f}</td><td>{_LEVELS.get(lv, lv)}</td><td>{html.escape(n)}</td>"
            f"<td>{html.escape(m)}</td></tr>"
            for t, lv, n, m in an.events
        )
        parts.append(f"<table><tr><th>t (s)</th><th>level</th><th>node</th><th>message</th></tr>"
                     f"{rows}</table>")  # fmt: skip
    for name, md in reader.metadata.items():
        parts.append(f"<h2>Metadata: {html.escape(name)}</h2>" + _table(sorted(md.items())))
    parts.append("<h2>Channels</h2>" + _table(sorted(an.topics.items())))
    parts.append(
        "<h2>Attachments</h2>"
        + _table((k, f"{len(v)} bytes") for k, v in sorted(reader.attachments.items()))
    )
    parts.append("</body></html>")
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(parts))


def summary_json(an: Analysis) -> str:
    return json.dumps(an.summary)
