"""Per-cycle ground-truth trace of the emulator (kept apart from the bus).

Columns are SI. The trace is what the run summary and the recorder read; it never feeds the
robot's bus.
"""

from __future__ import annotations

import math
import time

import numpy as np

from canlink.records import RowSpool, columns

COLUMNS = (
    "cycle",
    "t_s",
    "ramp_roll_rad",
    "ramp_pitch_rad",
    "com_x_m",
    "com_y_m",
    "com_z_m",
    "com_proj_x_m",
    "com_proj_y_m",
    "support_x_m",
    "support_y_m",
    "stability_margin_m",
    "foot_slip_m",
    "fell",
    "command_ok",
    "servo_hold",
    "wall_s",
)
_NAN = float("nan")
_BOOL = ("fell", "command_ok", "servo_hold")
#: One row of the trace (a structured dtype of COLUMNS).
ROW_DTYPE = np.dtype(
    [(c, np.int64 if c == "cycle" else np.bool_ if c in _BOOL else np.float64) for c in COLUMNS]
)


class EmulatorTrace:
    """Column store of the per-cycle truth, bounded in memory (canlink.records.RowSpool:
    spooled to an .npy file of ROW_DTYPE records when ``path`` is given).

    The contact-derived columns (support centre, stability margin) cost a convex hull per
    sample, so they are sampled every ``contact_every`` cycles (NaN in between); everything else
    is sampled every cycle. ``wall_s`` is the wall time (perf_counter, s) when SYNC(k) went out:
    its differences are the SYNC period (the jitter in real-time mode).

    A row is written in two halves, so the truth half can be computed while the node waits
    for its command: ``begin(cycle, truth)``, then ``end(command_ok, hold)``; ``append`` does
    both at once.
    """

    def __init__(self, contact_every: int = 10, path: str | None = None) -> None:
        #: the rows, bounded in memory: spooled to ``path`` (.npy) if given
        self._rows = RowSpool(ROW_DTYPE, path)
        self.path = path
        self._foot0: list[list[float]] | None = None
        self.contact_every = max(1, int(contact_every))
        self._centre = (_NAN, _NAN)
        self._head: tuple | None = None
        self._pending = None  # the truth of a contact cycle whose columns are still to do

    def begin(self, cycle: int, truth) -> None:
        """Truth half of the row of ``cycle`` (reads the GroundTruth fields it needs)."""
        tv = getattr(truth, "trace_values", None)  # feet (platform frame) and CoM (world)
        v = tv() if tv is not None else [*np.ravel(truth.foot_pos_ramp_m), *truth.com_world_m]
        if self._foot0 is None:
            self._foot0 = v[:6]
        f0 = self._foot0
        dx, dy, ex, ey = v[0] - f0[0], v[1] - f0[1], v[3] - f0[3], v[4] - f0[4]
        slip2 = max(dx * dx + dy * dy, ex * ex + ey * ey)
        if cycle % self.contact_every == 0:
            self._pending = truth  # its contact columns: complete() (idle time) or end()
        else:
            self._pending = None
        com = v[6:9]
        self._head = (
            cycle,
            truth.t_s,
            truth.ramp_roll_rad,
            truth.ramp_pitch_rad,
            *com,
            com[0],
            com[1],
            *self._centre,
            _NAN,
            math.sqrt(slip2),
            False,
        )

    def complete(self) -> None:
        """The contact-derived columns of the row begun last, if it is a contact cycle (the
        convex hull of the soles: for the robot's idle time; end() does it otherwise)."""
        truth, self._pending = self._pending, None
        if truth is None or self._head is None:
            return
        # Centre of the support: the mean of the sole corners in contact (world XY). With both
        # feet down it is the midpoint of the sole centres, the controller's target.
        corners = truth.sole_corners_xy_m
        self._centre = tuple(corners.mean(axis=0).tolist()) if len(corners) else (_NAN, _NAN)
        h = self._head
        self._head = (*h[:9], *self._centre, truth.stability_margin_m, h[12], bool(truth.fell))

    def end(self, command_ok: bool, hold: bool, wall_s: float | None = None) -> None:
        """Command half: closes the row begun last, stamped with ``wall_s`` (perf_counter s;
        default now)."""
        if self._head is None:
            raise RuntimeError("EmulatorTrace.end: no row begun")
        if self._pending is not None:
            self.complete()
        wall = time.perf_counter() if wall_s is None else wall_s
        self._rows.append((*self._head, command_ok, hold, wall))
        self._head = None

    def append(self, cycle: int, truth, targets_rad: np.ndarray, command_ok: bool, hold: bool):
        """One whole row (``targets_rad`` is not stored; kept for callers)."""
        self.begin(cycle, truth)
        self.end(command_ok, hold)

    def pack(self) -> None:
        """Write out a block of the rows that wait (idle time; see canlink.records)."""
        self._rows.pack()

    def __len__(self) -> int:
        return len(self._rows)

    def arrays(self) -> dict[str, np.ndarray]:
        """The trace as a dict of column arrays."""
        return columns(self._rows.records())

    def close(self) -> None:
        """Write out every row (the spool file is then complete)."""
        self._rows.close()

    def save(self, path: str) -> None:
        np.savez_compressed(path, **self.arrays())
