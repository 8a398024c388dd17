"""Compiled scanning kernels of `hil analyze` (numba, cached on disk).

`records` walks the records of one decompressed MCAP chunk; `fields` reads named numeric
fields out of many JSON messages in one call; `dlc_busy` sums the bus time of the frames of
/can/frames messages; `publish_times` reads the messages' publish times. A 1 h log has ~11
million messages, so nothing here runs Python code per message.

Numbers are parsed like Python's `float()` for every literal json.dumps writes: the mantissa
and the decimal exponent are read as integers and combined with one correctly rounded
multiplication or division by an exact power of ten (Clinger's fast path: mantissa < 2**53,
|exponent| <= 22). A literal outside the fast path, or a value that is not a number, flags
its message (`flags` != 0) so the caller re-reads that message with `json.loads`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

OP_MESSAGE = 5
#: flags bits of `fields`
INEXACT = 1  # a number outside the exact fast path
NOT_NUMBER = 2  # a string, object or array where a number was expected

_POW10 = np.array([10.0**i for i in range(23)])
_POW10_K = _POW10  # a global array: numba freezes it into the compiled code
#: Largest mantissa that still takes a digit without overflowing int64 (19-digit ns times).
_MANT_MAX = 900_000_000_000_000_000


@njit(cache=True, nogil=True)
def _u64(buf, i) -> int:
    v = 0
    for b in range(7, -1, -1):
        v = (v << 8) | np.int64(buf[i + b])
    return v


@njit(cache=True, nogil=True)
def records(buf):
    """Records of a chunk: (op, start, end, channel id, log time ns, status).

    start/end delimit a record's body; for a message (op 5) start is its data (after the
    22-byte message header) and channel id / log time are filled. status is 0, or 1 if a
    record runs past the end of the buffer (records before it are returned).
    """
    n = buf.size
    cap = max(64, n // 128)
    op = np.empty(cap, np.uint8)
    start = np.empty(cap, np.int64)
    end = np.empty(cap, np.int64)
    cid = np.zeros(cap, np.int32)
    tlog = np.zeros(cap, np.int64)
    i = 0
    k = 0
    status = 0
    while i + 9 <= n:
        if buf[i + 8] >= 0x80:  # a length >= 2**63 is corrupt
            status = 1
            break
        length = _u64(buf, i + 1)
        j = i + 9
        e = j + length
        if length > n or e > n:
            status = 1
            break
        if k == cap:
            cap *= 2
            op = _grow_u8(op, cap)
            start = _grow_i64(start, cap)
            end = _grow_i64(end, cap)
            cid = _grow_i32(cid, cap)
            tlog = _grow_i64(tlog, cap)
        o = buf[i]
        op[k] = o
        end[k] = e
        if o == OP_MESSAGE and length < 22:
            op[k] = 255  # a message shorter than its header: not a message
            start[k] = j
        elif o == OP_MESSAGE:
            cid[k] = np.int32(buf[j]) | (np.int32(buf[j + 1]) << 8)
            tlog[k] = _u64(buf, j + 6)
            start[k] = j + 22
        else:
            start[k] = j
        k += 1
        i = e
    return op[:k], start[:k], end[:k], cid[:k], tlog[:k], status


@njit(cache=True, nogil=True)
def _grow_u8(a, cap):
    b = np.empty(cap, np.uint8)
    b[: a.size] = a
    return b


@njit(cache=True, nogil=True)
def _grow_i64(a, cap):
    b = np.empty(cap, np.int64)
    b[: a.size] = a
    return b


@njit(cache=True, nogil=True)
def _grow_i32(a, cap):
    b = np.zeros(cap, np.int32)
    b[: a.size] = a
    return b


@njit(cache=True, nogil=True)
def _element(buf, p, hi, idx) -> int:
    """Position of element `idx` of the flat JSON array starting at buf[p] ('['), or -1."""
    if p >= hi or buf[p] != 91:  # '['
        return -1
    p += 1
    for _ in range(idx):
        while p < hi and buf[p] != 44 and buf[p] != 93:  # ',' ']'
            if buf[p] == 91 or buf[p] == 123 or buf[p] == 34:  # nested or string: give up
                return -1
            p += 1
        if p >= hi or buf[p] == 93:
            return -1
        p += 1
    while p < hi and buf[p] == 32:
        p += 1
    return p


@njit(cache=True, nogil=True)
def _number(buf, p, hi, pow10):
    """Parse the JSON value at buf[p]: (float value, int value, is_int, flags, end)."""
    c = buf[p]
    if c == 110:  # null
        return np.nan, 0, False, 0, p + 4
    if c == 116:  # true
        return 1.0, 1, True, 0, p + 4
    if c == 102:  # false
        return 0.0, 0, True, 0, p + 5
    neg = False
    if c == 45:  # '-'
        neg = True
        p += 1
    mant = 0
    digits = 0
    frac = 0
    exact = True
    is_int = True
    q = p
    while q < hi and 48 <= buf[q] <= 57:
        if mant < _MANT_MAX:
            mant = mant * 10 + np.int64(buf[q] - 48)
        else:
            exact = False
            frac -= 1  # digit dropped from an integer part: scale up
        digits += 1
        q += 1
    if q < hi and buf[q] == 46:  # '.'
        is_int = False
        q += 1
        while q < hi and 48 <= buf[q] <= 57:
            if mant < _MANT_MAX:
                mant = mant * 10 + np.int64(buf[q] - 48)
                frac += 1
            else:
                exact = False
            digits += 1
            q += 1
    e10 = 0
    if q < hi and (buf[q] == 101 or buf[q] == 69):  # 'e' 'E'
        is_int = False
        q += 1
        eneg = False
        if q < hi and (buf[q] == 45 or buf[q] == 43):
            eneg = buf[q] == 45
            q += 1
        while q < hi and 48 <= buf[q] <= 57:
            if e10 < 10000:
                e10 = e10 * 10 + np.int64(buf[q] - 48)
            q += 1
        if eneg:
            e10 = -e10
    if digits == 0:
        return np.nan, 0, False, 2, q  # not a number (a string, object or array)
    if is_int and exact:
        v = -mant if neg else mant
        return float(v), v, True, 0, q
    p10 = e10 - frac
    if mant == 0:
        v = 0.0
    elif exact and mant < 9007199254740992 and -22 <= p10 <= 22:
        v = mant * pow10[p10] if p10 >= 0 else mant / pow10[-p10]
    else:
        v = mant * 10.0**p10
        exact = False
    if neg:
        v = -v
    return v, 0, False, 0 if exact else 1, q


@njit(cache=True, nogil=True)
def _ws(buf, p, hi) -> int:
    while p < hi and (buf[p] == 32 or buf[p] == 10 or buf[p] == 13 or buf[p] == 9):
        p += 1
    return p


@njit(cache=True, nogil=True)
def _string_end(buf, p, hi) -> int:
    """Index of the closing quote of the string whose opening quote is buf[p], or -1."""
    p += 1
    while p < hi:
        c = buf[p]
        if c == 92:  # backslash: skip the escaped character
            p += 2
            continue
        if c == 34:
            return p
        p += 1
    return -1


@njit(cache=True, nogil=True)
def _skip_value(buf, p, hi) -> int:
    """Index just after the JSON value starting at buf[p], or -1 if it does not end."""
    c = buf[p]
    if c == 34:
        e = _string_end(buf, p, hi)
        return -1 if e < 0 else e + 1
    if c == 91 or c == 123:  # array or object: count the brackets, skip the strings
        depth = 0
        while p < hi:
            c = buf[p]
            if c == 34:
                p = _string_end(buf, p, hi)
                if p < 0:
                    return -1
            elif c == 91 or c == 123:
                depth += 1
            elif c == 93 or c == 125:
                depth -= 1
                if depth == 0:
                    return p + 1
            p += 1
        return -1
    while p < hi and buf[p] != 44 and buf[p] != 125 and buf[p] != 93 and buf[p] != 32:
        p += 1
    return p


@njit(cache=True, nogil=True)
def fields(buf, start, end, keys, kbounds, elem, bylen, out_f, out_i, present, flags, pow10):
    """Read top-level fields of the JSON objects buf[start[m]:end[m]] into row m.

    keys: the key names concatenated, kbounds[q]:kbounds[q+1] the q-th; elem[q]: element index
    of an array value, or -1 for a scalar (several q may name the same key); bylen[n]: bit q
    set if key q has n bytes. One pass over the object's top level, stopping once every field
    is found. Outputs: out_f float values (NaN for null, a missing key or a value that is not
    a number), out_i the integer of integer literals, present 1 where the key exists, flags
    per message (INEXACT; NOT_NUMBER for a message that is not a well-formed object, which
    the caller re-reads with json).
    """
    nk = elem.size
    everything = (1 << nk) - 1
    for m in range(start.size):
        hi = end[m]
        fl = 0
        got = 0
        p = _ws(buf, start[m], hi)
        if p >= hi or buf[p] != 123:
            fl = 2
            p = hi
        else:
            p += 1
        while got != everything and not fl & 2:
            p = _ws(buf, p, hi)
            if p >= hi:
                fl |= 2
                break
            c = buf[p]
            if c == 125:  # '}'
                break
            if c == 44:  # ','
                p = _ws(buf, p + 1, hi)
                if p >= hi:
                    fl |= 2
                    break
            if buf[p] != 34:
                fl |= 2
                break
            ke = _string_end(buf, p, hi)
            if ke < 0:
                fl |= 2
                break
            ks = p + 1
            p = _ws(buf, ke + 1, hi)
            if p >= hi or buf[p] != 58:  # ':'
                fl |= 2
                break
            p = _ws(buf, p + 1, hi)
            if p >= hi:
                fl |= 2
                break
            n = ke - ks
            cand = bylen[min(n, bylen.size - 1)] & ~got
            q = 0
            while cand:
                if not cand & 1:
                    cand >>= 1
                    q += 1
                    continue
                cand >>= 1
                a = kbounds[q]
                same = kbounds[q + 1] - a == n
                if same:
                    for t in range(n):
                        if buf[ks + t] != keys[a + t]:
                            same = False
                            break
                if same:
                    got |= 1 << q
                    x = np.nan
                    iv = 0
                    v = p
                    if elem[q] >= 0:
                        v = _element(buf, v, hi, elem[q]) if buf[v] == 91 else -1
                    if 0 <= v < hi:
                        c = buf[v]
                        if c == 45 or 48 <= c <= 57 or c == 110 or c == 116 or c == 102:
                            x, iv, _, f, _ = _number(buf, v, hi, pow10)
                            fl |= f & 1
                    out_f[m, q] = x
                    out_i[m, q] = iv
                q += 1
            p = _skip_value(buf, p, hi)
            if p < 0:
                fl |= 2
                break
        for q in range(nk):
            if got >> q & 1:
                present[m, q] = 1
            else:
                present[m, q] = 0
                out_f[m, q] = np.nan
                out_i[m, q] = 0
        flags[m] = fl


@njit(cache=True, nogil=True)
def first_number(buf, start, end, pat, out, present):
    """The first number after the bytes `pat` (e.g. b'"compute_time_us":') in each message."""
    n = pat.size
    for m in range(start.size):
        present[m] = 0
        out[m] = np.nan
        i = start[m]
        hi = end[m]
        while i + n < hi:
            same = True
            for t in range(n):
                if buf[i + t] != pat[t]:
                    same = False
                    break
            if same:
                x, _, _, _, _ = _number(buf, i + n, hi, _POW10_K)
                out[m] = x
                present[m] = 1
                break
            i += 1


@njit(cache=True, nogil=True)
def publish_times(buf, start):
    """publish_time (ns) of the messages whose data starts at buf[start[m]] (the last 8 bytes
    of the message header, little-endian)."""
    out = np.empty(start.size, np.int64)
    for m in range(start.size):
        out[m] = _u64(buf, start[m] - 8)
    return out


@njit(cache=True, nogil=True)
def dlc_busy(buf, start, end, lut) -> float:
    """Sum of lut[dlc] over every '"dlc":N' of the messages buf[start[m]:end[m]] (s)."""
    total = 0.0
    for m in range(start.size):
        i = start[m]
        hi = end[m]
        while i + 6 < hi:
            if buf[i] == 34 and buf[i + 1] == 100 and buf[i + 2] == 108 and buf[i + 3] == 99:
                if buf[i + 4] == 34 and buf[i + 5] == 58:
                    j = i + 6
                    d = 0
                    while j < hi and 48 <= buf[j] <= 57:
                        d = d * 10 + np.int64(buf[j] - 48)
                        j += 1
                    total += lut[min(d, lut.size - 1)]
                    i = j
                    continue
            i += 1
    return total


class FieldSpec:
    """A compiled list of fields to read: [("cycle", -1), ("com_world_m", 0), ...]."""

    def __init__(self, spec: list[tuple[str, int]]) -> None:
        self.spec = list(spec)
        enc = [k.encode() for k, _ in self.spec]
        self.keys = np.frombuffer(b"".join(enc), dtype=np.uint8).copy()
        self.bounds = np.concatenate([[0], np.cumsum([len(e) for e in enc])]).astype(np.int64)
        self.elem = np.array([e for _, e in self.spec], dtype=np.int64)
        if len(self.spec) > 62:
            raise ValueError(f"FieldSpec: at most 62 fields, got {len(self.spec)}")
        self.bylen = np.zeros(256, dtype=np.int64)
        for q, e in enumerate(enc):
            self.bylen[min(len(e), 255)] |= 1 << q
        self.index = {(k if e < 0 else f"{k}[{e}]"): i for i, (k, e) in enumerate(self.spec)}

    def read(self, buf: np.ndarray, start: np.ndarray, end: np.ndarray) -> Fields:
        n, k = start.size, self.elem.size
        out = Fields(
            self,
            np.empty((n, k)),
            np.empty((n, k), np.int64),
            np.empty((n, k), np.uint8),
            np.empty(n, np.uint8),
        )
        if n:
            fields(buf, start, end, self.keys, self.bounds, self.elem, self.bylen, out.f,
                   out.i, out.present, out.flags, _POW10)  # fmt: skip
        return out


class Fields:
    """Columns read by FieldSpec.read: f (float), i (int), present, flags per message."""

    def __init__(self, spec: FieldSpec, f, i, present, flags) -> None:
        self.spec, self.f, self.i, self.present, self.flags = spec, f, i, present, flags

    def col(self, name: str) -> np.ndarray:
        return self.f[:, self.spec.index[name]]

    def icol(self, name: str) -> np.ndarray:
        return self.i[:, self.spec.index[name]]

    def has(self, name: str) -> np.ndarray:
        return self.present[:, self.spec.index[name]].astype(bool)

    def fix(self, rows: np.ndarray, messages) -> None:
        """Re-read the flagged `rows` from their JSON objects (`messages`: dicts)."""
        for r, m in zip(rows.tolist(), messages, strict=True):
            for q, (key, e) in enumerate(self.spec.spec):
                v = m.get(key) if isinstance(m, dict) else None
                self.present[r, q] = isinstance(m, dict) and key in m
                if e >= 0:
                    v = v[e] if isinstance(v, list) and len(v) > e else None
                if isinstance(v, bool):
                    self.f[r, q], self.i[r, q] = float(v), int(v)
                elif isinstance(v, int):
                    self.f[r, q], self.i[r, q] = float(v), v if abs(v) < 1 << 63 else 0
                elif isinstance(v, float):
                    self.f[r, q], self.i[r, q] = v, 0
                else:
                    self.f[r, q], self.i[r, q] = np.nan, 0
            self.flags[r] = 0
