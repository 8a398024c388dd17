"""Ground-truth slope side channel for the ``sesc-oracle`` controller.

Not part of the robot's bus: a shared-memory cell that the emulator process writes before it
publishes cycle k, and the oracle controller reads when it handles cycle k. Only the
orchestrator (which knows both sides) wires it up.
"""

from __future__ import annotations

import multiprocessing as mp

#: Cycles the cell keeps: a pipelined robot (command_delay_cycles 1) publishes up to two cycles
#: ahead of the controller, so the cycle the controller asks for must still be there.
SLOTS = 8


def make_cell(ctx=None):
    """A shared ring of SLOTS (cycle, roll, pitch, roll_rate, pitch_rate) records (rad, rad/s);
    cycle -1 at first."""
    ctx = ctx or mp.get_context("spawn")
    cell = ctx.Array("d", 5 * SLOTS, lock=False)
    for i in range(SLOTS):
        cell[5 * i] = -1.0
    return cell


def writer(cell):
    """Emulator-side hook: ``on_truth(cycle, truth)``."""

    def on_truth(cycle: int, truth) -> None:
        b = 5 * (cycle % SLOTS)
        cell[b] = -1.0  # invalid while it is rewritten
        cell[b + 1] = float(truth.ramp_roll_rad)
        cell[b + 2] = float(truth.ramp_pitch_rad)
        cell[b + 3] = float(truth.ramp_roll_rate_radps)
        cell[b + 4] = float(truth.ramp_pitch_rate_radps)
        cell[b] = float(cycle)

    return on_truth


def reader(cell):
    """Controller-side slope source: ``(roll, pitch, roll_rate, pitch_rate)`` for ``cycle``, or
    None if the cell does not hold that cycle."""

    def slope(cycle: int):
        b = 5 * (cycle % SLOTS)
        if int(cell[b]) != cycle:
            return None
        out = float(cell[b + 1]), float(cell[b + 2]), float(cell[b + 3]), float(cell[b + 4])
        return out if int(cell[b]) == cycle else None

    return slope
