"""Logs of the first layout (format 1) read like the current one (format 2).

Format 1 (recorders before the `format` metadata record) wrote `null` for a value that was
not finite, `/estimator.P` as an N x N array of arrays and `/truth.support_polygon_xy_m` as an
array of [x, y] pairs. Format 2 leaves such a field out, writes `P` row-major with `P_shape`
beside it and the polygon as `{x, y}` objects (docs/logging.md, "Log format"). `upgrade`
turns a format-1 message into its format-2 form, so `hil export` writes the same columns for
both and every reader sees one layout.
"""

from __future__ import annotations

import numpy as np

CURRENT = 2


def log_format(metadata: dict[str, dict[str, str]]) -> int:
    """The format of a log from its metadata records (1 if it has no `format` record)."""
    try:
        return int(metadata.get("format", {}).get("version", 1))
    except ValueError:
        return 1


def polygon_xy(value) -> np.ndarray:
    """(n, 2) vertices (m) of a logged polygon: [{x, y}, ...] (format 2) or [[x, y], ...]."""
    if not value:
        return np.zeros((0, 2))
    if isinstance(value[0], dict):
        return np.array([[p["x"], p["y"]] for p in value], dtype=float)
    return np.asarray(value, dtype=float).reshape(-1, 2)


def _drop_nulls(obj):
    if isinstance(obj, dict):
        return {k: _drop_nulls(v) for k, v in obj.items() if v is not None and not _has_null(v)}
    return obj


def _has_null(v) -> bool:
    return isinstance(v, list) and any(x is None for x in v)


def upgrade(topic: str, msg: dict) -> dict:
    """A format-1 message in its format-2 layout (a format-2 message comes back unchanged)."""
    if topic == "/estimator" and msg.get("P") and isinstance(msg["P"][0], list):
        rows = msg["P"]
        msg = dict(msg, P=[x for r in rows for x in r], P_shape=[len(rows), len(rows[0])])
    elif topic == "/truth" and msg.get("support_polygon_xy_m"):
        poly = msg["support_polygon_xy_m"]
        if isinstance(poly[0], list):
            msg = dict(msg, support_polygon_xy_m=[{"x": p[0], "y": p[1]} for p in poly])
    return _drop_nulls(msg)
