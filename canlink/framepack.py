"""Compiled encoding of a node's periodic frames: the frames of one cycle in one call.

`FramePack(contract, names)` compiles the DBC layout of the named messages (start bit, length,
sign of every signal; nothing here knows a bit position) into tables for a numba kernel that
writes, for a bus cycle, the payload of every message scheduled in it: `cycle` or `cycle_tag`,
the E2E counter (+1 per transmission), the array signals from one vector of raw counts, then
the Profile 5 CRC. It is the hot-path twin of the codec's per-message encoders (canlink.codec),
which stay the reference: the tests hold the two byte for byte, and the codec's to cantools.

Supported signals: CRC, CNT, cycle / cycle_tag, array fields (q, gyro, accel, fsr) and secoc_*
(left 0); a message with scalar attributes (status, command flags) is refused.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from canlink.contract import ARRAY_FIELDS, Contract

# message table columns
_M_PERIOD, _M_PHASE, _M_LEN, _M_ID, _M_CNT_START, _M_CYC_START, _M_CYC_LEN, _M_S0, _M_S1 = range(9)
# signal table columns
_S_START, _S_LEN, _S_VALUE, _S_LO, _S_HI = range(5)


def _crc_table() -> np.ndarray:
    """CRC-16/CCITT-FALSE table (poly 0x1021, MSB first): binascii.crc_hqx's polynomial."""
    table = np.zeros(256, dtype=np.int64)
    for b in range(256):
        crc = b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
        table[b] = crc & 0xFFFF
    return table


_CRC_TABLE = _crc_table()


@njit(cache=True)
def _put(buf, start, length, value):  # pragma: no cover - compiled
    """Write the low `length` bits of `value` at little-endian (Intel) bit `start`."""
    v = value & ((1 << length) - 1)
    bit = start
    end = start + length
    while bit < end:
        byte = bit >> 3
        off = bit & 7
        n = min(8 - off, end - bit)
        mask = ((1 << n) - 1) << off
        buf[byte] = (buf[byte] & ~mask) | ((v << off) & mask)
        v >>= n
        bit += n


@njit(cache=True)
def _crc(buf, length, id_lo, id_hi, table):  # pragma: no cover - compiled
    """crc_hqx(id bytes, crc_hqx(buf[2:length], 0xFFFF)): the E2E Profile 5 CRC."""
    crc = 0xFFFF
    for i in range(2, length):
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ buf[i]) & 0xFF]
    crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ id_lo) & 0xFF]
    crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ id_hi) & 0xFF]
    return crc


@njit(cache=True)
def encode_cycle(cycle, values, msgs, sigs, counters, out, which, table, mask):  # pragma: no cover
    """Payloads of the messages scheduled in `cycle` (and in bit mask `mask` of message
    indices) into `out` rows; `which[i]` = message index of row i. Values outside a signal's raw
    range are clipped. Returns (rows, clipped)."""
    n = 0
    clipped = 0
    for m in range(msgs.shape[0]):
        if not (mask >> m) & 1 or cycle % msgs[m, _M_PERIOD] != msgs[m, _M_PHASE]:
            continue
        buf = out[n]
        length = msgs[m, _M_LEN]
        for i in range(length):
            buf[i] = 0
        _put(buf, msgs[m, _M_CYC_START], msgs[m, _M_CYC_LEN], cycle)
        c = counters[m]
        _put(buf, msgs[m, _M_CNT_START], 8, c)
        counters[m] = (c + 1) & 0xFF
        for s in range(msgs[m, _M_S0], msgs[m, _M_S1]):
            v = values[sigs[s, _S_VALUE]]
            lo, hi = sigs[s, _S_LO], sigs[s, _S_HI]
            if v < lo:
                v = lo
                clipped += 1
            elif v > hi:
                v = hi
                clipped += 1
            _put(buf, sigs[s, _S_START], sigs[s, _S_LEN], v)
        fid = msgs[m, _M_ID]
        crc = _crc(buf, length, fid & 0xFF, fid >> 8, table)
        buf[0] = crc & 0xFF
        buf[1] = crc >> 8
        which[n] = m
        n += 1
    return n, clipped


class FramePack:
    """Compiled encoder of messages `names` of `contract` (see the module doc).

    values: int64 raw counts, the fields in ARRAY_FIELDS order, each `contract.field_sizes`
    long (`offsets[field]` gives where each starts). Counters start at 0, as the codec's.
    """

    def __init__(self, contract: Contract, names: list[str] | tuple[str, ...]) -> None:
        self.contract = contract
        self.offsets: dict[str, int] = {}
        pos = 0
        for f in ARRAY_FIELDS:
            self.offsets[f] = pos
            pos += contract.field_sizes[f]
        self.n_values = pos
        specs = [contract.specs[n] for n in names]
        # narrowest raw range per field over all messages (as the codec's _Tx._clip)
        field_range: dict[str, tuple[int, int]] = {}
        for s in contract.specs.values():
            for li, f, _ in s.arrays:
                key = f"{s.group}.{f}"
                lo, hi = s.layout.lo[li], s.layout.hi[li]
                old = field_range.get(key, (lo, hi))
                field_range[key] = (max(lo, old[0]), min(hi, old[1]))
        msgs, sigs = [], []
        for s in specs:
            if s.attrs:
                names_ = [n for _, n in s.attrs]
                raise ValueError(f"{s.name}: scalar signals {names_} are not supported here")
            fields = s.layout._fields  # (start, length, signed) in layout order
            cyc = s.cycle_index if s.cycle_index is not None else s.tag_index
            s0 = len(sigs)
            for li, f, e in s.arrays:
                start, length, _ = fields[li]
                lo, hi = field_range[f"{s.group}.{f}"]
                sigs.append((start, length, self.offsets[f] + e, lo, hi))
            msgs.append(
                (
                    s.period_cycles,
                    s.phase,
                    s.length,
                    s.frame_id,
                    fields[s.cnt_index][0],
                    fields[cyc][0],
                    fields[cyc][1],
                    s0,
                    len(sigs),
                )
            )
        self.specs = tuple(specs)
        self._msgs = np.array(msgs, dtype=np.int64).reshape(-1, 9)
        self._sigs = np.array(sigs, dtype=np.int64).reshape(-1, 5)
        self.counters = np.zeros(len(specs), dtype=np.int64)
        self._out = np.zeros((len(specs), max(s.length for s in specs)), dtype=np.uint8)
        self._which = np.zeros(len(specs), dtype=np.int64)
        self.saturated = 0
        """Raw values clipped to their signal range so far."""

    def encode(self, cycle: int, values: np.ndarray, mask: int = -1) -> list[tuple[int, bytearray]]:
        """(frame ID, payload) of every message scheduled in bus cycle `cycle`, in table order;
        `mask`: bit i selects message i of the table (default all)."""
        n, clipped = encode_cycle(
            cycle,
            values,
            self._msgs,
            self._sigs,
            self.counters,
            self._out,
            self._which,
            _CRC_TABLE,
            mask,
        )
        if clipped:
            self.saturated += clipped
        out, specs = self._out, self.specs
        rows = []
        for i in range(n):
            s = specs[self._which[i]]
            rows.append((s.frame_id, bytearray(out[i, : s.length].tobytes())))
        return rows

    def warm_up(self) -> None:
        """Compile the kernel now (numba caches it on disk), leaving the counters as they were."""
        saved = self.counters.copy()
        encode_cycle(
            0,
            np.zeros(self.n_values, dtype=np.int64),
            self._msgs,
            self._sigs,
            self.counters,
            self._out,
            self._which,
            _CRC_TABLE,
            -1,
        )
        self.counters[:] = saved
