"""Real-time thresholds and the early warning of a tight real-time run."""

from __future__ import annotations

from dataclasses import dataclass

#: A margin below this fraction of the cycle period is reported as thin.
THIN_MARGIN = 0.2
#: Deadline misses above this fraction of the cycles: real time does not hold.
MISS_LIMIT = 0.001


@dataclass(frozen=True)
class Target:
    """One part of a real-time run: a figure of the run, the value it should stay under (the
    target, with headroom) and the one it must stay under (the limit), both in cycle periods."""

    part: str
    figure: str
    target: float
    limit: float
    what: str


#: The parts `hil rt-check` judges (issue #24's targets at 1 kHz: robot work p99 <= 700 us,
#: SYNC period p99 <= 1050 us and max <= 2 ms, deadline misses < 0.05 %). Fractions of the
#: period, so that the classic profile's 2 ms cycle scales.
TARGETS = (
    Target("robot work", "emulator_busy_p99_us", 0.70, 1.0,
           "SYNC(k) to the next sensors ready, p99 (plus the timer's wake-up: the limit)"),
    Target("controller latency", "answer_latency_p99_us", 0.80, 1.0,
           "SYNC(k) to the answer on the bus, p99"),
    Target("timer wake-up", "wakeup_p99_us", 0.10, 0.30,
           "how late a timed sleep wakes on the robot's CPU, p99"),
    Target("SYNC jitter", "sync_period_p99_us", 1.05, 1.50, "the SYNC period, p99"),
)  # fmt: skip
#: Deadline misses: the target and the limit (fractions of the cycles).
MISS_TARGET = 0.0005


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
