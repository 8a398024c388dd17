"""Fault plans: a TOML file of bus fault rates and scheduled fault episodes, seeded.

A plan has `[bus.robot]` / `[bus.controller]` tables (canlink.faults.BusFaultConfig fields:
per-frame faults on the frames that node sends), a `[criteria]` table (soak pass bounds) and
`[[episode]]` entries, each one of:

- kind = "bus", fault = "silence" | "babble" | "drop", node = "robot" | "controller" (babble:
  `rate` random frames per frame sent; drop: the node's frames of message `frame`, e.g.
  "JOINT_CMD", are lost: a burst of lost commands);
- kind = "sensor", sensor = "gyro" | "accel" | "fsr" | "encoders", fault = "spike" | "stuck" |
  "invalid" | "saturation" | "bias" | "dead", `axis`, `value` (counts);
- kind = "actuator", fault = "stuck" | "weak", `joint` (URDF short name, e.g. "R_KN"), `value`
  (torque scale for "weak");
- kind = "node", fault = "kill", node = "controller": the controller process is killed and a new
  one started `down_s` wall seconds later.

Each episode has `duration_s` and either `at_s = [...]` (simulated seconds) or `every_s` (mean
interval of a Poisson process, seeded) with an optional `first_s`. `realise(plan, duration_s,
seed)` turns the plan into a sorted, reproducible list of `Episode`s.

The child side (`NodeInjection`) wraps a node's bus, sensors and servos, counts what it injected
into a shared array (so a killed process loses nothing) and writes its events to JSON.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path

import numpy as np

from canlink.faults import KINDS as BUS_KINDS
from canlink.faults import BusFaultConfig, FaultWindow
from hil.errors import UserError

NODES = ("robot", "controller")
SENSORS = ("gyro", "accel", "fsr", "encoders")
EPISODE_FAULTS = {
    "bus": ("silence", "babble", "drop"),
    "sensor": ("spike", "stuck", "invalid", "saturation", "bias", "dead"),
    "actuator": ("stuck", "weak"),
    "node": ("kill",),
}
CRITERIA_DEFAULTS = {
    "com_error_max_mm": 25.0,
    "slope_error_max_deg": 6.0,
    "recovery_s": 2.0,
    "stall_s": 120.0,
}
RX_FIELDS = (
    "received",
    "lost",
    "repeated",
    "reordered",
    "corrupted",
    "bad_length",
    "unknown_id",
    "incomplete",
    "stale",
    "own_echo_ignored",
    "secoc_unauthenticated",
    "secoc_replayed",
    "secoc_stale",
)
COUNTERS = (
    *BUS_KINDS,
    "sensor_windows",
    "actuator_windows",
    *(f"rx_{n}" for n in RX_FIELDS),
    "cycles",
)
"""Slots of the shared per-node counter array."""
SLOT = {n: i for i, n in enumerate(COUNTERS)}
#: Cycles between two copies of a node's receiver counts to the shared array (and at each
#: kill gate and at the end): a killed controller loses at most this many cycles of counts,
#: which the reconciliation's upper bounds allow.
PUBLISH_EVERY = 10
GATE_OPEN, GATE_KILL, GATE_RESTART = 0, 1, 2
"""Controller-kill gate states: the robot sets KILL/RESTART (in lockstep it waits until the
parent reopens; in real time it goes on: its clock is the wall's)."""


class FaultPlanError(UserError, ValueError):
    """A fault plan that cannot be used (message names the file, table and key)."""


@dataclass(frozen=True)
class Episode:
    """One scheduled fault: start_s, duration_s in simulated seconds (kill: down_s wall)."""

    kind: str
    fault: str
    start_s: float
    duration_s: float
    node: str = "robot"
    sensor: str = ""
    axis: int = 0
    value: float = 0.0
    rate: int = 0
    joint: str = ""
    frame: str = ""
    down_s: float = 0.0

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    @property
    def label(self) -> str:
        what = {"bus": self.node, "sensor": self.sensor, "actuator": self.joint}.get(
            self.kind, self.node
        )
        return f"{self.kind}.{self.fault}[{what}]@{self.start_s:.3f}s"


@dataclass(frozen=True)
class FaultPlan:
    """A parsed plan (see the module doc). `episodes` are specs, not yet scheduled."""

    name: str
    bus: dict[str, BusFaultConfig]
    episodes: tuple[dict, ...]
    criteria: dict[str, float] = field(default_factory=lambda: dict(CRITERIA_DEFAULTS))
    description: str = ""

    @property
    def enabled(self) -> bool:
        return bool(self.episodes) or any(c.enabled for c in self.bus.values())


NONE_PLAN = FaultPlan(name="none", bus={}, episodes=())


def builtin_plans() -> list[str]:
    """Names of the plans packaged in hil/faultplans/."""
    d = resources.files("hil") / "faultplans"
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml"))


def load_plan(spec: str | None) -> FaultPlan:
    """'none' (no injection), a built-in plan name ('default'), or a path to a TOML file."""
    if spec is None or spec == "default":
        spec = "default"
    if spec == "none":
        return NONE_PLAN
    path = Path(spec)
    if not path.suffix and spec in builtin_plans():
        text = (resources.files("hil") / "faultplans" / f"{spec}.toml").read_text()
        return parse_plan(text, source=spec)
    if not path.is_file():
        raise FaultPlanError(
            f"--faults {spec!r}: no such file; accepted: none, a TOML file, or one of "
            f"{', '.join(builtin_plans())}"
        )
    return parse_plan(path.read_text(), source=str(path))


def _num(src: str, where: str, key: str, v, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise FaultPlanError(f"{src}: {where}.{key} = {v!r}: accepted a number {lo}..{hi}")
    if not lo <= v <= hi:
        raise FaultPlanError(f"{src}: {where}.{key} = {v!r}: accepted {lo}..{hi}")
    return float(v)


def parse_plan(text: str, source: str = "plan") -> FaultPlan:
    """Parse and validate plan TOML text; raise FaultPlanError (one line) on bad content."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FaultPlanError(f"{source}: not valid TOML ({exc})") from None
    unknown = set(data) - {"name", "description", "bus", "episode", "criteria"}
    if unknown:
        raise FaultPlanError(
            f"{source}: unknown keys {sorted(unknown)}; accepted: name, description, bus, "
            "episode, criteria"
        )
    bus: dict[str, BusFaultConfig] = {}
    bus_fields = {f.name for f in fields(BusFaultConfig)} - {"windows"}
    for node, table in data.get("bus", {}).items():
        if node not in NODES:
            raise FaultPlanError(f"{source}: [bus.{node}]: accepted nodes {', '.join(NODES)}")
        bad = set(table) - bus_fields
        if bad:
            raise FaultPlanError(
                f"{source}: [bus.{node}] unknown keys {sorted(bad)}; accepted {sorted(bus_fields)}"
            )
        kw = dict(table)
        if "burst_len_frames" in kw:
            kw["burst_len_frames"] = tuple(kw["burst_len_frames"])
        try:
            bus[node] = BusFaultConfig(**kw)
        except (TypeError, ValueError) as exc:
            raise FaultPlanError(f"{source}: [bus.{node}] {exc}") from None
    criteria = dict(CRITERIA_DEFAULTS)
    for k, v in data.get("criteria", {}).items():
        if k not in CRITERIA_DEFAULTS:
            raise FaultPlanError(
                f"{source}: [criteria] unknown key {k!r}; accepted {sorted(CRITERIA_DEFAULTS)}"
            )
        criteria[k] = _num(source, "criteria", k, v, 0.0, 1e6)
    episodes = []
    for i, ep in enumerate(data.get("episode", [])):
        episodes.append(_check_episode(source, i, ep))
    return FaultPlan(
        name=str(data.get("name", Path(source).stem)),
        bus=bus,
        episodes=tuple(episodes),
        criteria=criteria,
        description=str(data.get("description", "")),
    )


_EP_KEYS = {
    "kind",
    "fault",
    "node",
    "sensor",
    "axis",
    "value",
    "rate",
    "joint",
    "frame",
    "down_s",
    "duration_s",
    "at_s",
    "every_s",
    "first_s",
}


def _check_episode(src: str, i: int, ep: dict) -> dict:
    where = f"episode[{i}]"
    bad = set(ep) - _EP_KEYS
    if bad:
        raise FaultPlanError(
            f"{src}: {where} unknown keys {sorted(bad)}; accepted {sorted(_EP_KEYS)}"
        )
    kind, fault = ep.get("kind"), ep.get("fault")
    if kind not in EPISODE_FAULTS:
        raise FaultPlanError(f"{src}: {where}.kind {kind!r}: accepted {', '.join(EPISODE_FAULTS)}")
    if fault not in EPISODE_FAULTS[kind]:
        raise FaultPlanError(
            f"{src}: {where}.fault {fault!r} for kind {kind}: accepted "
            f"{', '.join(EPISODE_FAULTS[kind])}"
        )
    out = dict(ep)
    out["duration_s"] = _num(src, where, "duration_s", ep.get("duration_s", 0.1), 1e-3, 3600.0)
    if kind in ("bus", "node"):
        node = ep.get("node", "controller" if kind == "node" else "robot")
        if node not in NODES or (kind == "node" and node != "controller"):
            ok = "controller" if kind == "node" else ", ".join(NODES)
            raise FaultPlanError(f"{src}: {where}.node {node!r}: accepted {ok}")
        out["node"] = node
    if kind == "bus" and fault == "babble":
        out["rate"] = int(_num(src, where, "rate", ep.get("rate", 1), 1, 100))
    if kind == "bus" and fault == "drop":
        if not isinstance(ep.get("frame"), str) or not ep["frame"]:
            raise FaultPlanError(
                f"{src}: {where}.frame: accepted a message name of the node, e.g. JOINT_CMD"
            )
        try:
            _frame_ids(ep["frame"], out["node"], None)
        except FaultPlanError as exc:
            raise FaultPlanError(f"{src}: {where}.frame: {exc}") from None
    if kind == "sensor":
        if ep.get("sensor") not in SENSORS:
            raise FaultPlanError(
                f"{src}: {where}.sensor {ep.get('sensor')!r}: accepted {', '.join(SENSORS)}"
            )
        size = {"gyro": 3, "accel": 3, "fsr": 8, "encoders": 21}[ep["sensor"]]
        out["axis"] = int(_num(src, where, "axis", ep.get("axis", 0), 0, size - 1))
        out["value"] = _num(src, where, "value", ep.get("value", 0), -32768, 32767)
    if kind == "actuator":
        from canlink.joints import SHORT_TO_JOINT
        from robot_emu import hoap3

        joint = ep.get("joint")
        full = SHORT_TO_JOINT.get(joint, joint)
        if full not in hoap3.BUS_JOINTS:
            raise FaultPlanError(
                f"{src}: {where}.joint {joint!r}: accepted a bus joint short name, e.g. R_KN"
            )
        out["axis"] = list(hoap3.BUS_JOINTS).index(full)
        value = ep.get("value", 0.3 if fault == "weak" else 0.0)
        out["value"] = _num(src, where, "value", value, 0.0, 1.0)
    if kind == "node":
        out["down_s"] = _num(src, where, "down_s", ep.get("down_s", 0.0), 0.0, 600.0)
    if ("at_s" in ep) == ("every_s" in ep):
        raise FaultPlanError(f"{src}: {where}: give exactly one of at_s (list) or every_s")
    if "at_s" in ep:
        at = ep["at_s"] if isinstance(ep["at_s"], list) else [ep["at_s"]]
        out["at_s"] = [_num(src, where, "at_s", t, 0.0, 1e7) for t in at]
    else:
        out["every_s"] = _num(src, where, "every_s", ep["every_s"], 0.01, 1e7)
        if "first_s" in ep:
            out["first_s"] = _num(src, where, "first_s", ep["first_s"], 0.0, 1e7)
    return out


def realise(plan: FaultPlan, duration_s: float, seed: int) -> list[Episode]:
    """Schedule the plan's episodes over [0, duration_s): sorted, reproducible by seed.

    Episodes that would not end `criteria.recovery_s` before the end are left out (their
    recovery could not be checked)."""
    last = duration_s - plan.criteria["recovery_s"]
    out: list[Episode] = []
    for i, spec in enumerate(plan.episodes):
        rng = np.random.default_rng([int(seed), i, 0x50AC])
        if "at_s" in spec:
            times = list(spec["at_s"])
        else:
            times, every = [], spec["every_s"]
            t = spec.get("first_s", float(rng.exponential(every)))
            while t < duration_s:
                times.append(t)
                t += float(rng.exponential(every))
        kw = {
            k: spec[k]
            for k in ("node", "sensor", "axis", "value", "rate", "joint", "frame", "down_s")
            if k in spec
        }
        for t in times:
            if t + spec["duration_s"] <= last:
                out.append(Episode(spec["kind"], spec["fault"], float(t), spec["duration_s"], **kw))
    out.sort(key=lambda e: (e.start_s, e.kind, e.fault))
    return out


def bus_config(
    plan: FaultPlan, node: str, episodes: list[Episode], profile: str | None = None
) -> BusFaultConfig | None:
    """The node's BusFaultConfig with its silence/babble/drop windows, or None if nothing to
    do. A drop episode's ``frame`` is a message name of the node: its IDs (every frame of it;
    classic: JOINT_CMD is JOINT_CMD_A..C) come from the ``profile``'s contract (None: both)."""
    base = plan.bus.get(node, BusFaultConfig())
    windows = tuple(
        FaultWindow(
            e.fault, e.start_s, e.end_s, rate=e.rate, ids=_frame_ids(e.frame, node, profile)
        )
        for e in episodes
        if e.kind == "bus" and e.node == node
    )
    cfg = BusFaultConfig(
        **{f.name: getattr(base, f.name) for f in fields(BusFaultConfig) if f.name != "windows"},
        windows=windows,
    )
    return cfg if cfg.enabled else None


def _frame_ids(name: str, node: str, profile: str | None) -> tuple[int, ...]:
    """IDs of the messages called ``name`` (or ``name``_A, _B, ...) sent by ``node``, in the
    profile's DBC (None: both); () for no name."""
    if not name:
        return ()
    import canlink

    sender = "ROBOT" if node == "robot" else "CONTROLLER"
    ids = set()
    for p in (profile,) if profile else canlink.PROFILES:
        for spec in canlink.load_contract(profile=p).specs.values():
            base = spec.name.rsplit("_", 1)[0] if spec.name[-2:-1] == "_" else spec.name
            if spec.sender == sender and name in (spec.name, base):
                ids.add(spec.frame_id)
    if not ids:
        raise FaultPlanError(f"episode frame {name!r}: not a message the {node} sends")
    return tuple(sorted(ids))


# ---- child side ------------------------------------------------------------------------------
class NodeInjection:
    """Injection inside one node process: bus wrapper, sensor/actuator wrappers, counters.

    spec: {"plan": FaultPlan as dict, "episodes": [Episode dicts], "seed": int}. shared: an
    mp.Array('q', len(COUNTERS)) this node's counters go to; base: counts of earlier
    incarnations of this node to add to its receiver counts (controller restarts).
    """

    MAX_EVENTS = 20_000

    def __init__(
        self,
        node: str,
        spec: dict,
        shared=None,
        base: list[int] | None = None,
        gate=None,
        gate_blocking: bool = True,
    ) -> None:
        self.node = node
        #: robot side: mp.Array('q', 1) shared with the soak parent for controller kills
        #: (GATE_* states), so a kill lasts its duration_s in simulated time whatever the wall
        #: time of the restart. ``gate_blocking`` False (real time): the robot only raises the
        #: gate at the kill's start and end cycles and keeps its clock.
        self.gate = gate
        self.gate_blocking = gate_blocking
        self.plan = plan_from_dict(spec["plan"])
        self.episodes = [Episode(**e) for e in spec["episodes"]]
        self.seed = int(spec["seed"])
        self.profile = spec.get("profile")
        self.shared = shared
        self.base = list(base) if base else [0] * len(COUNTERS)
        self.counts = dict.fromkeys(COUNTERS, 0)
        self.events: list[dict] = []
        self.events_dropped = 0
        self.fbus = None
        self.raw_bus = None
        self._clock = None
        self.record_targets = bool(spec.get("record_targets", False))
        #: robot side: called after a controller restart's gate opened (lockstep)
        self.on_restart = None
        self.targets: list | None = None

    def _rng(self, stream: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, NODES.index(self.node), stream])

    def on_event(self, kind: str, info: dict) -> None:
        if kind in SLOT:
            self.counts[kind] += 1
            if self.shared is not None:
                self.shared[SLOT[kind]] += 1
        if kind in ("window", "sensor", "actuator") or kind in ("gyro", "accel", "fsr", "encoders"):
            key = "actuator_windows" if kind == "actuator" else "sensor_windows"
            if kind != "window" and info.get("state") == "open":
                self.counts[key] += 1
                if self.shared is not None:
                    self.shared[SLOT[key]] += 1
        if kind in BUS_KINDS and kind != "babble" and len(self.events) > self.MAX_EVENTS // 2:
            self.events_dropped += 1
            return
        if len(self.events) < self.MAX_EVENTS:
            t = self._clock() if self._clock is not None else None
            self.events.append({"node": self.node, "event": kind, "t_s": t, **info})
        else:
            self.events_dropped += 1

    def wrap_bus(self, bus, clock):
        """Wrap `bus` in a FaultyBus if the plan faults this node's frames; else return it."""
        from canlink.faults import FaultyBus

        self._clock = clock
        self.raw_bus = bus
        cfg = bus_config(self.plan, self.node, self.episodes, self.profile)
        if cfg is None:
            return bus
        self.fbus = FaultyBus(bus, cfg, self._rng(1), clock=clock, on_event=self.on_event)
        return self.fbus

    def wrap_receive(self, bus, clock, ids):
        """Apply this node's transmitter faults to its frames (``ids``) where another node
        receives them (canlink.faults.ReceiveFaults): for a node that runs a program we cannot
        wrap (``hil soak --controller-cmd``). Returns ``bus`` if the plan faults none."""
        from canlink.faults import FaultyBus, ReceiveFaults

        self._clock = clock
        cfg = bus_config(self.plan, self.node, self.episodes, self.profile)
        if cfg is None:
            return bus

        def make(sink):
            self.fbus = FaultyBus(sink, cfg, self._rng(1), clock=clock, on_event=self.on_event)
            return self.fbus

        return ReceiveFaults(bus, ids, make)

    def attach_robot(self, node) -> None:
        """Wrap the robot's sensor models and servo bank with this plan's episodes."""
        from robot_emu.faults import FaultySensor, FaultyServos, Window

        world = node.world

        def clock() -> float:
            return world.t_s

        self._clock = self._clock or clock
        for name in SENSORS:
            eps = [e for e in self.episodes if e.kind == "sensor" and e.sensor == name]
            if eps:
                w = FaultySensor(
                    getattr(world.sensors, name), clock, name=name, on_event=self.on_event
                )
                for e in eps:
                    w.add(Window(e.fault, e.start_s, e.end_s, e.axis, e.value))
                setattr(world.sensors, name, w)
        eps = [e for e in self.episodes if e.kind == "actuator"]
        if eps:
            s = FaultyServos(node.servos, world, clock, on_event=self.on_event)
            for e in eps:
                s.add(Window(e.fault, e.start_s, e.end_s, e.axis, e.value))
            node.servos = s
        fb = getattr(self, "fbus", None)
        if fb is not None and any(e.kind == "bus" and e.fault == "silence" for e in self.episodes):
            seen = [fb.counts["silenced"]]

            def sync_silenced() -> bool:
                # frames silenced since the last call: the cycle just sent (its SYNC) never
                # went out (one clock value per cycle's frames: all of them or none)
                n = fb.counts["silenced"]
                hit, seen[0] = n != seen[0], n
                return hit

            node.sync_silenced = sync_silenced

    def publish_rx(self, rx, cycles: int) -> None:
        """Copy the node's receiver counts (plus earlier incarnations) to the shared array."""
        if self.shared is None:
            return
        t = rx.stats.totals()
        t.update(getattr(rx, "secoc_counts", {}))
        sh, base = self.shared, self.base
        for n in RX_FIELDS:
            i = SLOT[f"rx_{n}"]
            sh[i] = base[i] + int(t.get(n, 0))
        sh[SLOT["cycles"]] = base[SLOT["cycles"]] + cycles

    def cycle_hook(self, node, prev=None):
        """An on_cycle hook (either node) publishing the receiver counts, then `prev`."""
        rx, stats = node.rx, node.stats
        targets = self.targets = [] if self.record_targets else None

        gates: dict[int, int] = {}
        if self.gate is not None and self.node == "robot":
            cyc = node.contract.cycle_s
            for e in self.episodes:
                if e.kind == "node" and e.fault == "kill":
                    k0 = int(round(e.start_s / cyc))
                    gates[k0] = GATE_KILL
                    gates[max(k0 + 1, int(round(e.end_s / cyc)) - 1)] = GATE_RESTART

        calls = [0]

        def hook(*args) -> None:
            if prev is not None:
                prev(*args)
            if targets is not None and len(args) == 5:
                targets.append(np.asarray(args[3], dtype=np.float32))
            calls[0] += 1
            at_gate = bool(gates) and args[0] in gates
            if at_gate or calls[0] % PUBLISH_EVERY == 0:
                self.publish_rx(rx, stats.cycles)
            if at_gate:
                self._wait_gate(gates[args[0]])
                if gates[args[0]] == GATE_RESTART and self.on_restart is not None:
                    self.on_restart()

        return hook

    def _wait_gate(self, state: int) -> None:
        """Ask the soak parent to kill (or restart) the controller; wait until it did (in
        lockstep only)."""
        import time

        self.gate[0] = state
        if not self.gate_blocking:
            return
        t0 = time.monotonic()
        while self.gate[0] != GATE_OPEN and time.monotonic() - t0 < 300.0:
            time.sleep(0.002)

    def close(self, own_inner: bool) -> None:
        """Send out held frames; shut the raw bus down if this side opened it."""
        if self.fbus is not None:
            if own_inner:
                self.fbus.shutdown()  # flushes held frames, then shuts the raw bus down
                return
            self.fbus._flush(math.inf)
            self.fbus._is_shutdown = True  # the raw bus belongs to the caller
        if own_inner and self.raw_bus is not None:
            self.raw_bus.shutdown()

    def save(self, path: str) -> None:
        out = {
            "node": self.node,
            "counts": self.counts,
            "bus_counts": dict(self.fbus.counts) if self.fbus is not None else {},
            "events": self.events,
            "events_dropped": self.events_dropped,
        }
        with open(path, "w") as f:
            json.dump(out, f)
        if self.targets:
            np.save(path.replace(".json", "_targets.npy"), np.stack(self.targets))


def plan_to_dict(plan: FaultPlan) -> dict:
    """JSON-ready plan (for process arguments and reports)."""
    return {
        "name": plan.name,
        "description": plan.description,
        "bus": {n: asdict(c) for n, c in plan.bus.items()},
        "episodes": [dict(e) for e in plan.episodes],
        "criteria": dict(plan.criteria),
    }


def plan_from_dict(d: dict) -> FaultPlan:
    bus = {}
    for n, c in d.get("bus", {}).items():
        c = dict(c)
        c["burst_len_frames"] = tuple(c.get("burst_len_frames", (2, 8)))
        c["windows"] = tuple(FaultWindow(**w) for w in c.get("windows", ()))
        bus[n] = BusFaultConfig(**c)
    return FaultPlan(
        name=d["name"],
        bus=bus,
        episodes=tuple(d.get("episodes", ())),
        criteria=dict(d.get("criteria", CRITERIA_DEFAULTS)),
        description=d.get("description", ""),
    )
