"""Sensor and actuator fault wrappers for the emulated robot (no special cases in the node).

`FaultySensor(inner, clock)` wraps one sensor model of `world.sensors` (anything with
`sample(true, dt_s) -> counts`) and changes its counts inside scheduled windows of `clock()`
seconds (simulated time):

- 'spike': `value` counts added on `axis` (gyro spike);
- 'stuck': the counts frozen at their value when the window opens;
- 'invalid': every axis reports the invalid code `value` (default -32768 = 0x8000 on the int16
  wire: the wire carries integers, so a sensor's NaN is modelled as this out-of-range code);
- 'saturation': `axis` pegged at the model's +saturation_counts;
- 'bias': `value` counts added on `axis` (bias jump, for the window);
- 'dead': channel `axis` reads 0 (a dead FSR).

`FaultyServos(inner, world, clock)` wraps the ServoBank: 'stuck' freezes the target of bus joint
`joint` at its measured position when the window opens (a seized servo), 'weak' scales that
joint's torque limit by `value` for the window. Both report `on_event(kind, info)` when a
window opens and closes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robot_emu import hoap3

SENSOR_KINDS = ("spike", "stuck", "invalid", "saturation", "bias", "dead")
ACTUATOR_KINDS = ("stuck", "weak")
INVALID_CODE = -32768


@dataclass(frozen=True)
class Window:
    """A fault window [start_s, end_s) of simulated time. axis: channel index (sensor) or bus
    joint index (actuator); value: counts (sensor) or torque scale (actuator 'weak')."""

    kind: str
    start_s: float
    end_s: float
    axis: int = 0
    value: float = 0.0


class _Windows:
    def __init__(self, kinds, clock, on_event, name) -> None:
        self.kinds, self.clock, self.on_event, self.name = kinds, clock, on_event, name
        self.windows: list[Window] = []
        self._open: dict[int, object] = {}

    def add(self, window: Window) -> None:
        if window.kind not in self.kinds:
            raise ValueError(
                f"{self.name} fault kind {window.kind!r}: accepted are {', '.join(self.kinds)}"
            )
        if not window.end_s > window.start_s:
            raise ValueError(f"{self.name} fault {window.kind}: end_s must be after start_s")
        self.windows.append(window)

    def transitions(self) -> tuple[list[tuple[int, Window]], list[tuple[int, Window]]]:
        """(opened, closed) windows since the last call, at the current clock."""
        t = self.clock()
        opened, closed = [], []
        for i, w in enumerate(self.windows):
            inside = w.start_s <= t < w.end_s
            if inside and i not in self._open:
                opened.append((i, w))
            elif not inside and i in self._open:
                closed.append((i, w))
        for i, w in closed:
            del self._open[i]
            self._event(w, "closed", t)
        for i, w in opened:
            self._open[i] = None
            self._event(w, "open", t)
        return opened, closed

    def _event(self, w: Window, state: str, t: float) -> None:
        if self.on_event is not None:
            self.on_event(
                self.name,
                {
                    "kind": w.kind,
                    "state": state,
                    "t_s": t,
                    "start_s": w.start_s,
                    "end_s": w.end_s,
                    "axis": w.axis,
                    "value": w.value,
                },
            )


class FaultySensor:
    """Wraps a sensor model; other attributes pass through (reset, to_si, config, ...)."""

    def __init__(
        self,
        inner,
        clock: Callable[[], float],
        *,
        name: str = "sensor",
        on_event: Callable[[str, dict], None] | None = None,
    ) -> None:
        self.inner = inner
        self._w = _Windows(SENSOR_KINDS, clock, on_event, name)

    def add(self, window: Window) -> None:
        self._w.add(window)

    def sample(self, true_value, dt_s: float) -> np.ndarray:
        return self.apply(self.inner.sample(true_value, dt_s))

    def apply(self, counts: np.ndarray) -> np.ndarray:
        """The inner model's counts of this sample, with the open windows' faults applied."""
        opened, _ = self._w.transitions()
        for i, _w in opened:
            self._w._open[i] = counts.copy()  # value frozen by 'stuck'
        if not self._w._open:
            return counts
        out = np.array(counts, dtype=np.int64)
        sat = int(getattr(self.inner.config, "saturation_counts", 32767))
        for i, frozen in self._w._open.items():
            w = self._w.windows[i]
            if w.kind in ("spike", "bias"):
                v = int(out[w.axis]) + int(round(w.value))
                out[w.axis] = max(-sat, min(sat, v))
            elif w.kind == "stuck":
                out[:] = frozen
            elif w.kind == "invalid":
                out[:] = int(w.value) if w.value else INVALID_CODE
            elif w.kind == "saturation":
                out[w.axis] = sat
            elif w.kind == "dead":
                out[w.axis] = 0
        return out

    def __getattr__(self, name):
        return getattr(self.inner, name)


class FaultyServos:
    """Wraps a ServoBank; 'stuck' and 'weak' joint windows (bus joint index in `axis`)."""

    def __init__(
        self,
        inner,
        world,
        clock: Callable[[], float],
        *,
        on_event: Callable[[str, dict], None] | None = None,
    ) -> None:
        self.inner = inner
        self.world = world
        self._w = _Windows(ACTUATOR_KINDS, clock, on_event, "actuator")

    def add(self, window: Window) -> None:
        if not 0 <= window.axis < hoap3.N_BUS:
            raise ValueError(f"actuator fault joint {window.axis}: accepted 0..{hoap3.N_BUS - 1}")
        if window.kind == "weak" and not 0.0 <= window.value <= 1.0:
            raise ValueError(f"actuator fault weak value {window.value}: accepted scale 0..1")
        self._w.add(window)

    def command(self, q_target_rad, cycle: int):
        return self.inner.command(q_target_rad, cycle)

    def command_counts(self, *args) -> int:
        return self.inner.command_counts(*args)

    def tick(self, t_s: float, q_measured_rad=None) -> np.ndarray:
        targets = self.inner.tick(t_s, q_measured_rad)
        opened, closed = self._w.transitions()
        for i, w in opened:
            if w.kind == "stuck":
                self._w._open[i] = float(self.world.bus_joint_positions_rad()[w.axis])
            else:
                _scale_torque(self.world, w.axis, w.value)
        for _, w in closed:
            if w.kind == "weak":
                _scale_torque(self.world, w.axis, 1.0)
        for i, frozen in self._w._open.items():
            if self._w.windows[i].kind == "stuck":
                targets[self._w.windows[i].axis] = frozen
        return targets

    def __getattr__(self, name):
        return getattr(self.inner, name)


def _scale_torque(world, bus_index: int, scale: float) -> None:
    """Set the force limit of one bus joint to scale x its configured limit (World internals)."""
    joint = hoap3.BUS_JOINTS[bus_index]
    m = world._movable.index(joint)
    base = getattr(world, "_forces_nominal", None)
    if base is None:
        base = world._forces_nominal = list(world._forces)
    world._forces[m] = base[m] * scale
    world._force_arr[m] = base[m] * scale
    pos = np.nonzero(world._motor_pos == m)[0]
    if pos.size:
        world._motor_forces[int(pos[0])] = base[m] * scale
        world._targets_dirty = True
    pd = np.nonzero(world._pd_pos == m)[0]
    if pd.size:
        world._pd_force[int(pd[0])] = base[m] * scale
