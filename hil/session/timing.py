"""Real-time thresholds and the early warning of a tight real-time run."""

from __future__ import annotations

#: A margin below this fraction of the cycle period is reported as thin.
THIN_MARGIN = 0.2
#: Deadline misses above this fraction of the cycles: real time does not hold.
MISS_LIMIT = 0.001


def tight_timing_warning(
    cycle_s: float, busy_p99_us: float, latency_p99_us: float, misses: float
) -> str | None:
    """A one-line warning when the first second of a real-time run leaves a thin margin
    (hil.rtcheck.THIN_MARGIN of the period), or None."""
    period_us = cycle_s * 1e6
    worst = max(v for v in (busy_p99_us, latency_p99_us, 0.0) if v == v)
    if misses or worst > (1.0 - THIN_MARGIN) * period_us:
        return (
            f"hil run: warning: real time is tight here: in the first second the robot's work "
            f"p99 is {busy_p99_us:.0f} us and the command latency p99 {latency_p99_us:.0f} us "
            f"of the {period_us:.0f} us cycle, {int(misses)} deadline misses (hil rt-check)"
        )
    return None
