"""Transmitters and receivers of the two nodes: packets <-> E2E-protected CAN frames.

Raw counts go into the DBC signals unscaled (what cantools calls scaling=False). Each transmitter
owns one 8-bit E2E counter per message; each receiver checks length, CRC and counter per
message and ignores bad frames (counted in `stats`). See docs/protocol.md.
"""

from __future__ import annotations

import math
from binascii import crc_hqx

import can
import numpy as np

from canlink.contract import CONTROLLER, ROBOT, Contract, MessageSpec, as_counts
from canlink.packets import CommandPacket, HeartbeatPacket, SensorPacket, StatusPacket, Sync
from canlink.stats import MessageStats, RxStats

_CYCLE_MAX = (1 << 32) - 1
_TAG_AHEAD = 7  # a cycle tag unwraps into [ref - (modulus - 8), ref + 7]
_RESTART_CYCLES = 64  # a frame this many cycles behind the assembly means a sender restart


def unwrap_tag(tag: int, modulus: int, ref: int) -> int:
    """Full cycle number c with c % modulus == tag, nearest below-or-around `ref`.

    c lies in [ref - (modulus - 1 - 7), ref + 7]; negative results (start-up) wrap up.
    """
    base = ref - (modulus - 1 - _TAG_AHEAD)
    c = base + ((tag - base) % modulus)
    return c + modulus if c < 0 else c


def _check_cycle(cycle: int) -> int:
    c = int(cycle)
    if not 0 <= c <= _CYCLE_MAX:
        raise ValueError(f"cycle: {cycle} outside 0..{_CYCLE_MAX}")
    return c


class _Tx:
    """Common transmitter: per-message counters, E2E, frame construction."""

    def __init__(self, contract: Contract, node: str) -> None:
        self.contract = contract
        self.node = node
        self._fd = contract.is_fd
        self._encoders = {
            s.name: self._make_encoder(s) for s in contract.specs.values() if s.sender == node
        }
        # per field, the raw range every signal of that field accepts (narrowest wins)
        self._field_range: dict[str, tuple[int, int]] = {}
        for s in contract.specs.values():
            for li, f, _ in s.arrays:
                lo, hi = s.layout.lo[li], s.layout.hi[li]
                key = f"{s.group}.{f}"
                old = self._field_range.get(key, (lo, hi))
                self._field_range[key] = (max(lo, old[0]), min(hi, old[1]))
        self.saturated = 0
        """Count of array values and counters clipped to their signal range so far."""

    def _clip(self, key: str, arr: np.ndarray) -> list[int]:
        vals = arr.tolist()
        lo, hi = self._field_range[key]
        if vals and (min(vals) < lo or max(vals) > hi):
            self.saturated += sum(1 for v in vals if v < lo or v > hi)
            vals = [lo if v < lo else hi if v > hi else v for v in vals]
        return vals

    def _attr_value(self, spec: MessageSpec, li: int, name: str, pkt) -> int:
        raw = getattr(pkt, name)
        v = int(raw)
        lo, hi = spec.layout.lo[li], spec.layout.hi[li]
        if name in _SAT:
            if v < 0:
                raise ValueError(f"{name}: {raw} is negative; counters are >= 0")
            if v > hi:
                self.saturated += 1
                v = hi
        elif not lo <= v <= hi:
            raise ValueError(
                f"{name}: {raw} does not fit {spec.name}.{name} ({lo}..{hi} in profile "
                f"{self.contract.profile})"
            )
        return v

    def _frame(self, spec: MessageSpec, cycle: int, arrays: dict, pkt) -> can.Message:
        return self._encoders[spec.name](cycle, arrays, pkt)

    def _make_encoder(self, spec: MessageSpec):
        """A closure encoding one message, with everything it needs bound locally."""
        n_fields = len(spec.layout.names)
        cycle_index, tag_index, modulus = spec.cycle_index, spec.tag_index, spec.tag_modulus
        runs, attrs, cnt_index = spec.runs, spec.attrs, spec.cnt_index
        pack, frame_id, fd = spec.layout.pack, spec.frame_id, self._fd
        id_bytes = bytes((frame_id & 0xFF, frame_id >> 8))
        attr_value = self._attr_value
        message = can.Message
        counter = [0]

        def encode(cycle: int, arrays: dict, pkt) -> can.Message:
            vals = [0] * n_fields
            if cycle_index is not None:
                vals[cycle_index] = cycle
            else:
                vals[tag_index] = cycle % modulus
            for li, f, e, n in runs:
                vals[li : li + n] = arrays[f][e : e + n]
            for li, name in attrs:
                vals[li] = attr_value(spec, li, name, pkt)
            cnt = counter[0]
            vals[cnt_index] = cnt
            counter[0] = (cnt + 1) & 0xFF
            data = pack(vals)
            crc = crc_hqx(id_bytes, crc_hqx(data[2:], 0xFFFF))
            data[0] = crc & 0xFF
            data[1] = crc >> 8
            return message(
                arbitration_id=frame_id,
                data=data,
                is_extended_id=False,
                is_fd=fd,
                bitrate_switch=fd,
                check=False,
            )

        return encode

    def _group(self, group: str, cycle: int, arrays: dict, pkt, only_due: bool):
        return [
            self._frame(s, cycle, arrays, pkt)
            for s in self.contract.groups[group]
            if not only_due or s.due(cycle)
        ]


_FIELD_ATTR = {f: f"{f}_counts" for f in ("q", "gyro", "accel", "fsr")}
_SENSOR_KEY = {f: f"sensors.{f}" for f in ("q", "gyro", "accel", "fsr")}
_SAT = frozenset(
    (
        "commands_clamped",
        "commands_rejected",
        "frames_rejected",
        "deadline_misses",
        "commands_late",
        "compute_time_us",
    )
)


class RobotTx(_Tx):
    """ROBOT transmitter: SYNC, sensor frames, status.

    SYNC and the sensor frames go through one compiled encoder each (canlink.framepack); the
    per-message Python encoders of `_Tx` are their reference (`reference_encoder`)."""

    def __init__(self, contract: Contract) -> None:
        from canlink.framepack import FramePack

        super().__init__(contract, ROBOT)
        self.last_sync_cycle: int | None = None
        self._sync_spec = contract.groups["sync"][0]
        # SYNC (message 0) and the sensor frames in one compiled encoder
        self._pack = FramePack(
            contract, [self._sync_spec.name, *(s.name for s in contract.groups["sensors"])]
        )
        self._sensor_pack = self._pack
        self._no_values = np.zeros(self._pack.n_values, dtype=np.int64)
        self.sensor_offsets: dict[str, int] = dict(self._sensor_pack.offsets)
        """Where each sensor field starts in the raw-count vector of `sensor_frames`."""
        self.n_sensor_values: int = self._sensor_pack.n_values

    def _messages(self, rows: list[tuple[int, bytearray]]) -> list[can.Message]:
        fd, message = self._fd, can.Message
        return [
            message(
                arbitration_id=fid,
                data=data,
                is_extended_id=False,
                is_fd=fd,
                bitrate_switch=fd,
                check=False,
            )
            for fid, data in rows
        ]

    def warm_up(self) -> None:
        """Compile the encoders now (before a 1 kHz loop starts)."""
        self._pack.warm_up()

    @property
    def saturated(self) -> int:
        """Array values and counters clipped to their signal range so far (all encoders)."""
        pack = self.__dict__.get("_sensor_pack")
        return self._py_saturated + (pack.saturated if pack is not None else 0)

    @saturated.setter
    def saturated(self, value: int) -> None:  # the Python encoders count with +=
        pack = self.__dict__.get("_sensor_pack")
        self._py_saturated = value - (pack.saturated if pack is not None else 0)

    def sync(self, cycle: int) -> list[can.Message]:
        """SYNC frame opening bus cycle `cycle` (0..2**32-1)."""
        c = _check_cycle(cycle)
        self.last_sync_cycle = c
        return self._messages(self._pack.encode(c, self._no_values, 1))

    def sensor_frames(self, cycle: int, values: np.ndarray) -> list[can.Message]:
        """Sensor frames scheduled in `cycle`, from one int64 vector of raw counts (fields in
        ARRAY_FIELDS order, each starting at `sensor_offsets[field]`; the fields not scheduled
        in `cycle` are not read). Values outside a signal's range are clipped (`saturated`)."""
        return self._messages(self._pack.encode(_check_cycle(cycle), self._values(values), ~1))

    def cycle_frames(self, cycle: int, values: np.ndarray) -> list[can.Message]:
        """SYNC(cycle) and the sensor frames scheduled in it (as ``sync`` then
        ``sensor_frames``, in one compiled call)."""
        c = _check_cycle(cycle)
        rows = self._pack.encode(c, self._values(values))
        self.last_sync_cycle = c
        return self._messages(rows)

    def _values(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values)
        if v.dtype != np.int64 or v.shape != (self.n_sensor_values,):
            raise ValueError(
                f"values: expected int64 counts of shape ({self.n_sensor_values},), got "
                f"{v.dtype} {v.shape}"
            )
        return v

    def sensors(self, pkt: SensorPacket) -> list[can.Message]:
        """Sensor frames of cycle pkt.cycle scheduled by the profile (fields not scheduled in
        that cycle are not sent; a scheduled field that is None raises ValueError)."""
        c = _check_cycle(pkt.cycle)
        contract = self.contract
        _, due = contract.sensor_schedule(c)
        values = np.zeros(self.n_sensor_values, dtype=np.int64)
        for f in due:
            value = getattr(pkt, _FIELD_ATTR[f])
            if value is None:
                raise ValueError(
                    f"{f}_counts: None, but profile {contract.profile} carries {f} in cycle {c}"
                )
            a = self.sensor_offsets[f]
            values[a : a + contract.field_sizes[f]] = as_counts(
                _FIELD_ATTR[f], value, contract.field_sizes[f]
            )
        return self.sensor_frames(c, values)

    def reference_encoder(self, name: str):
        """The per-message Python encoder of message `name` (the compiled path's reference:
        `encode(cycle, arrays, pkt) -> can.Message`, with its own E2E counter)."""
        return self._make_encoder(self.contract.specs[name])

    def status(self, pkt: StatusPacket) -> list[can.Message]:
        """ROBOT_STATUS frame(s); the caller decides when (nominally every 10th cycle)."""
        c = _check_cycle(pkt.cycle)
        return self._group("status", c, {}, pkt, only_due=False)


class ControllerTx(_Tx):
    """CONTROLLER transmitter: joint command and heartbeat."""

    def __init__(self, contract: Contract) -> None:
        super().__init__(contract, CONTROLLER)
        #: optional canlink.secoc.Authenticator (SecOC, off by default)
        self.secoc = None

    def command(self, pkt: CommandPacket) -> list[can.Message]:
        """Command frame(s) answering SYNC(pkt.cycle). Out-of-range counts saturate."""
        c = _check_cycle(pkt.cycle)
        q = as_counts("q_counts", pkt.q_counts, len(self.contract.bus_joints))
        flags = int(pkt.flags)
        if flags < 0:
            raise ValueError(f"flags: {pkt.flags} is negative")
        msgs = self._group("command", c, {"q": self._clip("command.q", q)}, pkt, only_due=False)
        if self.secoc is not None:  # SecOC: freshness + MAC, then the CRC again
            self.secoc.protect(msgs, c)
        return msgs

    def heartbeat(self, pkt: HeartbeatPacket) -> list[can.Message]:
        """Heartbeat frame if scheduled in pkt.cycle (fd: every cycle), else []."""
        c = _check_cycle(pkt.cycle)
        return self._group("heartbeat", c, {}, pkt, only_due=True)


class _Assembler:
    """Collects the frames of one multi-frame packet (one cycle) until the due set is complete."""

    def __init__(
        self, specs: tuple[MessageSpec, ...], stats: RxStats, scheduled: bool = False
    ) -> None:
        self.specs = specs
        self.scheduled = scheduled  # False: every message of the group is needed each time
        self._all = frozenset(s.name for s in specs)
        self.stats = stats
        self.cycle: int | None = None
        self.parts: dict[str, tuple[MessageSpec, tuple]] = {}
        self.done = False
        self._due_cache: dict[int, frozenset[str]] = {}
        self._hyper = math.lcm(*(s.period_cycles for s in specs))

    def _due(self, cycle: int) -> frozenset[str]:
        if not self.scheduled:
            return self._all
        key = cycle % self._hyper
        names = self._due_cache.get(key)
        if names is None:
            names = frozenset(s.name for s in self.specs if s.due(cycle))
            self._due_cache[key] = names
        return names

    def add(self, cycle: int, spec: MessageSpec, vals: tuple) -> dict | None:
        # far behind the cycle being assembled: the sender restarted its cycle count
        if self.cycle is None or cycle > self.cycle or cycle < self.cycle - _RESTART_CYCLES:
            if self.parts and not self.done:
                self.stats.incomplete += 1
            self.cycle, self.parts, self.done = cycle, {}, False
        elif cycle < self.cycle:
            self.stats.stale += 1
            return None
        if self.done:  # a second complete set for the same cycle is delivered again
            self.parts, self.done = {}, False
        self.parts[spec.name] = (spec, vals)
        if self._due(cycle) <= self.parts.keys():
            self.done = True
            return self.parts
        return None


def _collect(parts: dict, sizes: dict[str, int]) -> tuple[dict[str, np.ndarray], dict]:
    """Gather array fields and scalar attributes from assembled parts."""
    buf: dict[str, list] = {}
    attrs: dict[str, int] = {}
    for spec, vals in parts.values():
        for li, f, e, n in spec.runs:
            b = buf.get(f)
            if b is None:
                b = buf[f] = [None] * sizes[f]
            b[e : e + n] = vals[li : li + n]
        for li, name in spec.attrs:
            attrs[name] = vals[li]
    arrays = {f: np.array(b, dtype=np.int64) for f, b in buf.items() if None not in b}
    return arrays, attrs


class _Slot:
    """Per-ID receive state: the spec, its stats and the E2E counter state."""

    __slots__ = (
        "spec",
        "stats",
        "own",
        "length",
        "unpack",
        "cnt_index",
        "id_bytes",
        "last",
        "back",
    )

    def __init__(self, spec: MessageSpec, stats: MessageStats, own: bool) -> None:
        self.spec, self.stats, self.own = spec, stats, own
        self.length, self.cnt_index = spec.length, spec.cnt_index
        self.unpack = spec.layout.unpack_fast
        self.id_bytes = bytes((spec.frame_id & 0xFF, spec.frame_id >> 8))
        self.last: int | None = None
        self.back: int | None = None


class _Rx:
    """Common receiver: frame checks (echo, id, length, CRC, counter) and statistics."""

    def __init__(self, contract: Contract, node: str) -> None:
        self.contract = contract
        self.node = node
        self.stats = RxStats(messages={name: MessageStats() for name in contract.specs})
        self._slots = {
            s.frame_id: _Slot(s, self.stats.messages[s.name], s.sender == node)
            for s in contract.specs.values()
        }
        #: optional canlink.secoc.Verifier (robot side; SecOC, off by default)
        self.secoc = None

    @property
    def secoc_counts(self) -> dict[str, int]:
        """Frames rejected by SecOC by reason (empty when SecOC is off)."""
        return dict(self.secoc.counts) if self.secoc is not None else {}

    def _check(self, msg: can.Message) -> tuple[MessageSpec, tuple] | None:
        slot = self._slots.get(msg.arbitration_id)
        if slot is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.stats.unknown_id += 1
            return None
        st = slot.stats
        if slot.own:
            st.own_echo_ignored += 1
            self._own_echo(slot.spec, msg)
            return None
        data = msg.data
        if len(data) != slot.length:
            st.bad_length += 1
            return None
        if crc_hqx(slot.id_bytes, crc_hqx(data[2:], 0xFFFF)) != data[0] | (data[1] << 8):
            st.corrupted += 1
            return None
        # SecOC before the E2E counter, so rejected frames never disturb the counter state
        if self.secoc is not None and not self.secoc.verify(msg.arbitration_id, data):
            return None
        vals = slot.unpack(data)
        cnt = vals[slot.cnt_index]
        last = slot.last
        if last is not None:
            d = (cnt - last) & 0xFF
            if d == 0:
                st.repeated += 1
                return None
            if d >= 128:
                back = slot.back
                # two consecutive frames behind: the sender restarted, resynchronise
                if back is None or ((cnt - back) & 0xFF) != 1:
                    slot.back = cnt
                    st.reordered += 1
                    return None
            else:
                st.lost += d - 1
        slot.last = cnt
        slot.back = None
        st.received += 1
        return slot.spec, vals

    def _own_echo(self, spec: MessageSpec, msg: can.Message) -> None:
        """Hook: own frames are ignored, but a node may learn from them."""

    def _reference(self) -> int:
        raise NotImplementedError

    def _cycle(self, spec: MessageSpec, vals: tuple) -> int:
        if spec.cycle_index is not None:
            return vals[spec.cycle_index]
        return unwrap_tag(vals[spec.tag_index], spec.tag_modulus, self._reference())


class RobotRx(_Rx):
    """ROBOT receiver: returns a CommandPacket once all its frames arrived; the latest
    heartbeat is kept in `last_heartbeat`. Own frames (udp_multicast echo) are ignored."""

    def __init__(self, contract: Contract, tx: RobotTx | None = None) -> None:
        super().__init__(contract, ROBOT)
        self._tx = tx
        self._seen_sync: int | None = None
        self._last_cmd: int | None = None
        self._cmd = _Assembler(contract.groups["command"], self.stats)
        self.last_heartbeat: HeartbeatPacket | None = None

    def _own_echo(self, spec: MessageSpec, msg: can.Message) -> None:
        if spec.group == "sync" and len(msg.data) == spec.length:
            self._seen_sync = spec.layout.unpack(bytes(msg.data))[spec.cycle_index]

    def _reference(self) -> int:
        tx = self._tx or self.contract._last_robot_tx
        if tx is not None and tx.last_sync_cycle is not None:
            return tx.last_sync_cycle
        if self._seen_sync is not None:
            return self._seen_sync
        return self._last_cmd or 0

    def feed(self, msg: can.Message) -> CommandPacket | None:
        """Check one received frame; return a complete CommandPacket or None."""
        got = self._check(msg)
        if got is None:
            return None
        spec, vals = got
        cycle = self._cycle(spec, vals)
        if spec.group == "heartbeat":
            attrs = {name: vals[li] for li, name in spec.attrs}
            self.last_heartbeat = HeartbeatPacket(cycle=cycle, **attrs)
            return None
        if spec.group != "command":
            return None
        parts = self._cmd.add(cycle, spec, vals)
        if parts is None:
            return None
        arrays, attrs = _collect(parts, self.contract.field_sizes)
        self._last_cmd = cycle
        return CommandPacket(cycle=cycle, q_counts=arrays["q"], flags=attrs.get("flags", 0))


class ControllerRx(_Rx):
    """CONTROLLER receiver: returns Sync, a complete SensorPacket, a complete StatusPacket, or
    None. Own frames (udp_multicast echo) are ignored."""

    def __init__(self, contract: Contract) -> None:
        super().__init__(contract, CONTROLLER)
        self._sync: int | None = None
        self._sensors = _Assembler(contract.groups["sensors"], self.stats, scheduled=True)
        self._status = _Assembler(contract.groups["status"], self.stats)

    def _reference(self) -> int:
        return self._sync or 0

    def feed(self, msg: can.Message) -> Sync | SensorPacket | StatusPacket | None:
        """Check one received frame; return what it completes, or None."""
        got = self._check(msg)
        if got is None:
            return None
        spec, vals = got
        cycle = self._cycle(spec, vals)
        group = spec.group
        if group == "sync":
            self._sync = cycle
            return Sync(cycle=cycle)
        if group == "sensors":
            parts = self._sensors.add(cycle, spec, vals)
            if parts is None:
                return None
            a, _ = _collect(parts, self.contract.field_sizes)
            return SensorPacket(
                cycle=cycle,
                q_counts=a["q"],
                gyro_counts=a.get("gyro"),
                accel_counts=a.get("accel"),
                fsr_counts=a.get("fsr"),
            )
        if group == "status":
            parts = self._status.add(cycle, spec, vals)
            if parts is None:
                return None
            _, at = _collect(parts, self.contract.field_sizes)
            return StatusPacket(
                cycle=cycle,
                mode=at["mode"],
                servo_hold=bool(at["servo_hold"]),
                cmd_timeout=bool(at["cmd_timeout"]),
                fell=bool(at["fell"]),
                commands_clamped=at["commands_clamped"],
                commands_rejected=at["commands_rejected"],
                frames_rejected=at["frames_rejected"],
                deadline_misses=at["deadline_misses"],
                commands_late=at.get("commands_late", 0),
            )
        return None
