"""Parsing of CLI quantities (degrees and durations at the edge, SI inside)."""

from __future__ import annotations

import math
import re

from hil.errors import UserError

_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(ms|s|m|min|h)?\s*$")
_FACTORS = {None: 1.0, "s": 1.0, "ms": 1e-3, "m": 60.0, "min": 60.0, "h": 3600.0}


def parse_duration(text: str, what: str = "--duration", allow_zero: bool = False) -> float:
    """'90', '90s', '30m', '2h', '250ms' -> seconds (> 0; >= 0 with ``allow_zero``)."""
    m = _DURATION.match(str(text))
    if not m:
        raise UserError(
            f"{what} {text!r}: accepted are seconds or a number with a unit, e.g. 90, 30m, 2h"
        )
    value = float(m.group(1)) * _FACTORS[m.group(2)]
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise UserError(f"{what} {text!r}: must be {'>= 0' if allow_zero else 'positive'}")
    return value


def duration_arg(text: str) -> float:
    """argparse ``type=`` for --duration: a bad duration becomes an argparse error."""
    return duration_type("--duration")(text)


def duration_type(flag: str, allow_zero: bool = False):
    """argparse ``type=`` for a duration flag: its errors name ``flag``."""
    import argparse

    def parse(text: str) -> float:
        try:
            return parse_duration(text, flag, allow_zero)
        except UserError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = flag  # argparse names the type in its messages
    return parse


def seed_arg(text: str) -> int:
    """argparse ``type=`` for --seed: a non-negative integer."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed {text!r}: accepted is an integer >= 0") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed {text!r}: accepted is an integer >= 0")
    return value
