"""Figures print rounded (issue 24 section 3): no float with binary-conversion noise such as
0.047015215997816995 in `hil emulate`'s JSON or table. Reference: the printed text itself."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
PORT = 47590 + os.getpid() % 7
NOISY = re.compile(r"\d\.\d{7,}")  # more than 6 decimals (mantissas too: 5.551115123125783e-17)


def _emulate(*extra: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "hil.cli", "emulate", "--connect-timeout", "0", "--duration",
         "0.05", "--no-log", "--bus", f"udp_multicast:{GROUP}@{PORT}", *extra],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return out.stdout


def _floats(obj):
    if isinstance(obj, float):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _floats(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _floats(v)


def test_emulate_json_and_table_print_rounded_figures():
    text = _emulate("--json")
    rep = json.loads(text)
    assert rep["cycles"] == 50 and rep["wall_time_s"] > 0
    noisy = [v for v in _floats(rep) if NOISY.match(repr(abs(v)))]
    assert not noisy, noisy
    table = _emulate()
    assert not NOISY.search(table), [ln for ln in table.splitlines() if NOISY.search(ln)]
