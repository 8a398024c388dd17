"""Bounded per-cycle records of a bus node: rows spooled to an ``.npy`` file as the run goes.

A node appends one tuple per cycle (a list append: cheap on the hot path); :meth:`RowSpool.pack`
turns the waiting rows into a structured block and writes it out. Call it in the node's idle
time; it also runs by itself once ``max_pending`` rows wait. With a path the node's memory
stays flat however long it runs (the rows are on disk, in numpy's ``.npy`` format, readable
while the run goes and after a crash); without one the blocks are kept in memory, compactly.

The file's header is rewritten with the final row count at :meth:`close`; :func:`load_records`
also reads a file whose header was never rewritten (the node died), from its size.
"""

from __future__ import annotations

import ast
import os

import numpy as np

_MAGIC = b"\x93NUMPY\x01\x00"
#: Header bytes reserved (magic, length, dict): room for any row count (multiple of 64).
_HEADER_BYTES = 4096


def _header(dtype: np.dtype, rows: int) -> bytes:
    d = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": (rows,)}
    text = repr(d).encode("latin1")
    room = _HEADER_BYTES - len(_MAGIC) - 2
    if len(text) + 1 > room:
        raise ValueError(f"record dtype too long for the header ({len(text)} bytes)")
    text = text + b" " * (room - len(text) - 1) + b"\n"
    return _MAGIC + int(room).to_bytes(2, "little") + text


class RowSpool:
    """Rows of ``dtype`` (a structured numpy dtype), appended as tuples in field order."""

    def __init__(
        self,
        dtype: np.dtype,
        path: str | None = None,
        *,
        pack_rows: int = 64,
        max_pending: int = 4096,
    ) -> None:
        self.dtype = np.dtype(dtype)
        self.path = path
        self.pack_rows = max(1, int(pack_rows))
        self.max_pending = max(self.pack_rows, int(max_pending))
        self._pending: list[tuple] = []
        self._blocks: list[np.ndarray] = []  # without a path
        self._written = 0
        self._fd: int | None = None
        if path is not None:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.write(self._fd, _header(self.dtype, 0))

    def append(self, row: tuple) -> None:
        """One row (a tuple in field order)."""
        p = self._pending
        p.append(row)
        if len(p) >= self.max_pending:
            self.pack(len(p))

    def pack(self, rows: int | None = None) -> None:
        """Pack and write out ``rows`` waiting rows (default: ``pack_rows`` of them once that
        many wait, else nothing; for the node's idle time)."""
        p = self._pending
        if rows is None:
            if len(p) < self.pack_rows:
                return
            rows = self.pack_rows
        n = min(len(p), rows)
        if n <= 0:
            return
        block = np.array(p[:n], dtype=self.dtype)
        del p[:n]
        if self._fd is not None:
            os.write(self._fd, block.tobytes())
        else:
            self._blocks.append(block)
        self._written += n

    @property
    def pending(self) -> int:
        return len(self._pending)

    def __len__(self) -> int:
        return self._written + len(self._pending)

    def flush(self) -> None:
        """Write out every waiting row and fix the file's header (the file is complete)."""
        self.pack(len(self._pending))
        if self._fd is not None:
            os.pwrite(self._fd, _header(self.dtype, self._written), 0)

    def close(self) -> None:
        self.flush()
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def records(self) -> np.ndarray:
        """Every row so far as one structured array (read back from the file if spooled)."""
        if self.path is not None:
            self.flush()
            return np.array(load_records(self.path))
        blocks = list(self._blocks)
        if self._pending:
            blocks.append(np.array(self._pending, dtype=self.dtype))
        return np.concatenate(blocks) if blocks else np.zeros(0, dtype=self.dtype)


def load_records(path: str) -> np.ndarray:
    """The records of a spool file, memory-mapped (read only). The row count is the file's
    size, so a file whose writer died before fixing its header reads to its last whole row."""
    with open(path, "rb") as f:
        magic = f.read(len(_MAGIC))
        if magic != _MAGIC:
            raise ValueError(f"{path}: not a record spool (.npy version 1.0)")
        room = int.from_bytes(f.read(2), "little")
        d = ast.literal_eval(f.read(room).decode("latin1"))
    dtype = np.lib.format.descr_to_dtype(d["descr"])
    offset = len(_MAGIC) + 2 + room
    rows = (os.path.getsize(path) - offset) // dtype.itemsize
    if rows <= 0:
        return np.zeros(0, dtype=dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(rows,))


def columns(records: np.ndarray) -> dict[str, np.ndarray]:
    """A dict of column views of structured ``records``."""
    return {name: records[name] for name in records.dtype.names}
