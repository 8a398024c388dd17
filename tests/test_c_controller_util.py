"""Helpers of the examples/c_controller tests (no tests here): build, frames, references."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "c_controller"
BUILD = EXAMPLE / "build"
PYCTL = ROOT / "examples" / "python_controller" / "hoap3_ctl.py"


def c_compiler() -> str | None:
    """The C compiler make would use (CC, else cc), or None."""
    return shutil.which(os.environ.get("CC", "cc"))


def no_compiler_reason() -> str:
    return f"no C compiler ({os.environ.get('CC', 'cc')} not on PATH): cannot build the example"


def make(*targets: str, build_dir: Path = BUILD) -> subprocess.CompletedProcess:
    """`make TARGETS` in examples/c_controller with this venv's hil and python."""
    cmd = ["make", "-C", str(EXAMPLE), f"B={build_dir}", f"PYTHON={sys.executable}",
           f"HIL={sys.executable} -m hil.cli", *targets]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)


def python_controller():
    """examples/python_controller/hoap3_ctl.py as a module (the same controller in Python)."""
    spec = importlib.util.spec_from_file_location("hoap3_ctl", PYCTL)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["hoap3_ctl"] = mod
    spec.loader.exec_module(mod)
    return mod


def candump_line(m: can.Message, t_s: float, iface: str = "vcan0") -> str:
    """One frame in `candump -L` format."""
    sep = "##" + ("1" if m.bitrate_switch else "0") if m.is_fd else "#"
    ident = f"{m.arbitration_id:08X}" if m.is_extended_id else f"{m.arbitration_id:03X}"
    return f"({t_s:.6f}) {iface} {ident}{sep}{bytes(m.data).hex().upper()}"


def read_candump(text: str) -> list[can.Message]:
    """Frames of `candump -L` text (as can-utils writes them), with timestamps."""
    out = []
    for line in text.splitlines():
        if not line.startswith("("):
            continue
        ts, _, frame = line.split(" ", 2)
        ident, sep, rest = frame.strip().partition("#")
        fd = rest.startswith("#")
        flags = int(rest[1], 16) if fd else 0
        payload = rest[2:] if fd else rest
        out.append(
            can.Message(
                timestamp=float(ts.strip("()")),
                arbitration_id=int(ident, 16),
                is_extended_id=len(ident) > 3,
                is_fd=fd,
                bitrate_switch=bool(flags & 1),
                data=bytes.fromhex(payload),
                check=False,
            )
        )
    return out


def python_replay(frames: list[can.Message], profile: str, dbc: Path, **gains):
    """Feed `frames` to the Python controller: (frames it sends, its Controller)."""
    mod = python_controller()
    ctl = mod.Controller(mod.Profile(str(dbc)), mod.Gains(**gains))
    ctl.trace = []
    sent = []
    for m in frames:
        _, out = ctl.feed(m)
        sent += out
    return sent, ctl


def c_replay(frames: list[can.Message], profile: str, *args: str, build_dir: Path = BUILD):
    """Feed `frames` to the C controller without a socket (build/ctl_replay): (frames it
    sends, its JSON counters, its law trace rows)."""
    import json

    text = "\n".join(candump_line(m, i * 1e-4) for i, m in enumerate(frames)) + "\n"
    res = subprocess.run([str(build_dir / "ctl_replay"), "--profile", profile, "--trace", *args],
                         input=text, capture_output=True, text=True, timeout=300,
                         check=True)  # fmt: skip
    lines = res.stdout.splitlines()
    sent = read_candump("\n".join(ln for ln in lines if ln.startswith("(")))
    trace = [tuple(float(v) for v in ln.split()[1:]) for ln in lines if ln.startswith("#law ")]
    counters = json.loads(next(ln for ln in lines if ln.startswith("#json "))[6:])
    return sent, counters, trace
