"""bench/closed_loop.py (the controller core closed on PyBullet in one process) for tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def closed_loop():
    """A fresh import of bench/closed_loop.py (tests may patch its names)."""
    spec = importlib.util.spec_from_file_location("closed_loop", ROOT / "bench" / "closed_loop.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
