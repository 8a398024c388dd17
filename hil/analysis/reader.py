"""Streaming MCAP reader with recovery, for logs of hil/recording (and any JSON MCAP).

Reads record by record and one chunk at a time (constant memory), so a 1 h log streams in a
single pass. A file cut short (SIGKILL, full disk) or with a damaged chunk yields every
complete chunk before the damage and reports where it stopped (`LogReader.recovery`). A file
that is not MCAP at all raises LogError, a one-line UserError.
"""

from __future__ import annotations

import json
import os
import queue
import struct
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame
import numpy as np
import zstandard

from hil.errors import UserError

MAGIC = b"\x89MCAP0\r\n"
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 9, 12, 15
#: Largest record accepted (a corrupt length must not allocate gigabytes).
MAX_RECORD = 1 << 30


class LogError(UserError):
    """A log file that cannot be read at all; one line naming the file."""


@dataclass
class Recovery:
    """How a file ended: complete (footer read) or cut at `stopped_at` bytes, and why."""

    path: str
    size: int
    complete: bool = False
    chunks: int = 0
    messages: int = 0
    stopped_at: int | None = None
    reason: str = ""

    def line(self) -> str:
        if self.complete:
            return f"{self.path}: complete, {self.chunks} chunks, {self.messages} messages"
        return (
            f"{self.path}: not closed ({self.reason}); recovered {self.chunks} complete chunks "
            f"({self.messages} messages), stopped at byte {self.stopped_at} of {self.size}"
        )


@dataclass
class Channel:
    id: int
    topic: str
    encoding: str
    schema_name: str


@dataclass
class Block:
    """One chunk's messages: `topics[topic] = (log_time_ns, start, end)` int64 arrays, the
    data of message m being raw[start[m]:end[m]] (`buf` is the same bytes as uint8)."""

    raw: bytes
    buf: np.ndarray
    topics: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    #: topics whose channel was defined up to this chunk (in file order)
    known: frozenset = frozenset()

    def data(self, start: int, end: int) -> bytes:
        return self.raw[start:end]

    @staticmethod
    def join(blocks: list[Block]) -> Block:
        """One Block of several, in order."""
        if len(blocks) == 1:
            return blocks[0]
        raw = b"".join(b.raw for b in blocks)
        out = Block(raw, np.frombuffer(raw, dtype=np.uint8), known=blocks[-1].known)
        parts: dict[str, list] = {}
        off = 0
        for b in blocks:
            for topic, (t, s, e) in b.topics.items():
                parts.setdefault(topic, []).append((t, s + off, e + off))
            off += len(b.raw)
        for topic, ps in parts.items():
            out.topics[topic] = tuple(np.concatenate([p[i] for p in ps]) for i in range(3))
        return out


@dataclass
class LogReader:
    """Streams one or more MCAP files (a rolled-over log in order).

    messages(topics) yields (topic, log_time_ns, publish_time_ns, data bytes) in file order,
    chunks(topics) the same per chunk as numpy index arrays (Block);
    attachments {name: bytes} and metadata {name: {k: v}} fill in as the files are read
    (hil/recording writes them at the start of each file).
    """

    paths: list[str]
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    recovery: list[Recovery] = field(default_factory=list)
    channels: dict[str, Channel] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.paths:
            raise LogError("LOG: give at least one .mcap file")
        for p in self.paths:
            check_file(p)

    def preload(self) -> LogReader:
        """Read the attachments and metadata at the head of the first file (before its first
        chunk, where hil/recording writes them) without reading the messages."""
        path = self.paths[0]
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            pos = f.seek(len(MAGIC))
            while True:
                head = f.read(9)
                if len(head) < 9:
                    return self
                op, length = _REC.unpack(head)
                if op == OP_CHUNK or length > MAX_RECORD or pos + 9 + length > size:
                    return self
                body = f.read(length)
                pos += 9 + length
                try:
                    if op == OP_ATTACHMENT:
                        self._attachment(body)
                    elif op == OP_METADATA:
                        self._metadata(body)
                    elif op == OP_FOOTER:
                        return self
                except (struct.error, UnicodeDecodeError):
                    return self

    def messages(self, topics=None) -> Iterator[tuple[str, int, int, bytes]]:
        """Every message of `topics` (all if None), in file order."""
        want = None if topics is None else set(topics)
        self.recovery = []
        for p in self.paths:
            for block in self._file(p, want, False):
                yield from block

    def chunks(self, topics=None, prefetch: bool = True) -> Iterator[Block]:
        """Per chunk, a Block: the decompressed bytes and, per topic, numpy arrays of the log
        times and data offsets of its messages, in file order (the fast path of `hil
        analyze`: records are walked by a compiled kernel, no Python code per message).

        Consecutive small chunks (a recorder closes one every second of wall time) come
        merged into Blocks of about MERGE_BYTES, so the caller's per-block work is paid once
        per few MB, not per chunk. prefetch: read, decompress and index the next Blocks in a
        thread (the zstd, CRC and kernel calls release the GIL, so this overlaps with the
        caller's work on 2 cores); at most PREFETCH Blocks wait, so memory stays bounded."""
        want = None if topics is None else set(topics)
        self.recovery = []

        def produce():
            for p in self.paths:
                yield from self._file(p, want, True)

        merged = _merged(produce(), MERGE_BYTES)
        yield from _prefetched(merged, PREFETCH) if prefetch else merged

    def decoded(self, topics=None) -> Iterator[tuple[str, int, dict]]:
        """(topic, log_time_ns, JSON object) of JSON channels, in the current layout (a
        format-1 log's messages are upgraded: hil/analysis/compat.py)."""
        from hil.analysis.compat import CURRENT, log_format, upgrade

        for topic, t, _, data in self.messages(topics):
            m = json.loads(data)
            if log_format(self.metadata) != CURRENT:
                m = upgrade(topic, m)
            yield topic, t, m

    # -- one file -----------------------------------------------------------------------
    def _file(self, path: str, want, index: bool) -> Iterator:
        size = os.path.getsize(path)
        rec = Recovery(path=path, size=size)
        self.recovery.append(rec)
        chans: dict[int, tuple[str, bool]] = {}
        schemas: dict[int, str] = {}
        with open(path, "rb", buffering=1 << 20) as f:
            f.read(len(MAGIC))
            pos = len(MAGIC)
            while True:
                head = f.read(9)
                if len(head) < 9:
                    rec.stopped_at, rec.reason = pos, "file ends mid-record (truncated)"
                    return
                op, length = _REC.unpack(head)
                if length > MAX_RECORD or pos + 9 + length > size:
                    rec.stopped_at = pos
                    rec.reason = "file ends mid-record (truncated)"
                    if length > MAX_RECORD:
                        rec.reason = f"record length {length} at byte {pos} is corrupt"
                    return
                body = f.read(length)
                pos += 9 + length
                if op == OP_CHUNK:
                    try:
                        inner = _chunk_records(body)
                    except (ValueError, zstandard.ZstdError, RuntimeError, struct.error) as e:
                        rec.stopped_at, rec.reason = pos - 9 - length, f"damaged chunk ({e})"
                        return
                    rec.chunks += 1
                    try:
                        got = (self._index if index else self._records)(
                            inner, chans, schemas, want, rec
                        )
                    except struct.error as e:
                        rec.stopped_at, rec.reason = pos - 9 - length, f"damaged chunk ({e})"
                        return
                    yield got
                elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                    yield (self._index if index else self._records)(
                        head + body, chans, schemas, want, rec
                    )
                elif op == OP_ATTACHMENT:
                    self._attachment(body)
                elif op == OP_METADATA:
                    self._metadata(body)
                elif op == OP_FOOTER:
                    rec.complete = True
                    return
                elif op == OP_DATA_END:
                    pass

    def _records(self, buf, chans, schemas, want, rec) -> list:
        """The messages of one chunk, in order: (topic, log time, publish time, bytes)."""
        n, i = len(buf), 0
        unpack_rec, unpack_msg = _REC.unpack_from, _MSG.unpack_from
        out: list = []
        while i + 9 <= n:
            op, length = unpack_rec(buf, i)
            j = i + 9
            end = j + length
            if end > n:
                raise struct.error("record runs past the end of its chunk")
            if op == OP_MESSAGE:
                cid, _, t_log, t_pub = unpack_msg(buf, j)
                ch = chans.get(cid)
                if ch is not None and ch[1]:
                    out.append((ch[0], t_log, t_pub, buf[j + 22 : end]))
            elif op in (OP_CHANNEL, OP_SCHEMA):
                self._define(buf, op, j, chans, schemas, want)
            i = end
        rec.messages += len(out)
        return out

    def _index(self, buf, chans, schemas, want, rec) -> Block:
        """The messages of one chunk as a Block (see chunks)."""
        from hil.analysis import scan

        arr = np.frombuffer(buf, dtype=np.uint8)
        op, start, end, cid, tlog, status = scan.records(arr)
        if status:
            raise struct.error("record runs past the end of its chunk")
        for k in np.nonzero((op == OP_CHANNEL) | (op == OP_SCHEMA))[0].tolist():
            self._define(buf, int(op[k]), int(start[k]), chans, schemas, want)
        block = Block(buf, arr, known=frozenset(self.channels))
        msg = op == OP_MESSAGE
        if msg.any():
            for c, ch in chans.items():
                if not ch[1]:
                    continue
                sel = msg & (cid == c)
                if sel.any():
                    block.topics[ch[0]] = (tlog[sel], start[sel], end[sel])
                    rec.messages += int(sel.sum())
        return block

    def _define(self, buf, op: int, j: int, chans, schemas, want) -> None:
        if op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", buf, j)
            topic, k = _string(buf, j + 4)
            enc, _ = _string(buf, k)
            chans[cid] = (topic, want is None or topic in want)
            self.channels[topic] = Channel(cid, topic, enc, schemas.get(sid, ""))
        else:
            sid = _U16.unpack_from(buf, j)[0]
            name, _ = _string(buf, j + 2)
            schemas[sid] = name

    def _attachment(self, body: bytes) -> None:
        k = 16
        name, k = _string(body, k)
        _, k = _string(body, k)
        (n,) = _U64.unpack_from(body, k)
        self.attachments[name] = bytes(body[k + 8 : k + 8 + n])

    def _metadata(self, body: bytes) -> None:
        name, k = _string(body, 0)
        (n,) = _U32.unpack_from(body, k)
        k += 4
        end = k + n
        out = {}
        while k < end:
            key, k = _string(body, k)
            val, k = _string(body, k)
            out[key] = val
        self.metadata[name] = out


#: Blocks read ahead by LogReader.chunks.
PREFETCH = 2
#: LogReader.chunks merges consecutive chunks up to about this many uncompressed bytes.
MERGE_BYTES = 4 << 20


def _merged(blocks: Iterator[Block], min_bytes: int) -> Iterator[Block]:
    """Consecutive Blocks joined until they hold min_bytes (messages stay in file order)."""
    pending: list[Block] = []
    size = 0
    for b in blocks:
        if not b.topics:
            continue
        pending.append(b)
        size += len(b.raw)
        if size >= min_bytes:
            yield Block.join(pending)
            pending, size = [], 0
    if pending:
        yield Block.join(pending)


def _prefetched(gen: Iterator, depth: int) -> Iterator:
    """Items of `gen`, produced by a worker thread at most `depth` ahead; the worker's
    exceptions are raised here, and closing this generator stops the worker."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in gen:
                if not put((None, item)):
                    break
            else:
                put((end, None))
        except BaseException as exc:  # handed to the consumer
            put((end, exc))
        finally:
            gen.close()

    worker = threading.Thread(target=work, name="hil-log-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            tag, item = q.get()
            if tag is end:
                if item is not None:
                    raise item
                return
            yield item
    finally:
        stop.set()
        worker.join()


def _string(buf, k: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, k)
    return bytes(buf[k + 4 : k + 4 + n]).decode(), k + 4 + n


def _chunk_records(body: bytes) -> bytes:
    _, _, usize, crc = struct.unpack_from("<QQQI", body, 0)
    comp, k = _string(body, 28)
    (n,) = _U64.unpack_from(body, k)
    data = body[k + 8 : k + 8 + n]
    if len(data) != n:
        raise ValueError("chunk shorter than its length")
    if comp == "zstd":
        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    elif comp == "lz4":
        out = lz4.frame.decompress(data)
    elif comp == "":
        out = bytes(data)
    else:
        raise ValueError(f"unknown compression {comp!r}")
    if len(out) != usize:
        raise ValueError("uncompressed size differs from the chunk header")
    if crc and zlib.crc32(out) != crc:
        raise ValueError("CRC mismatch")
    return out


def check_file(path: str) -> None:
    """Raise LogError unless `path` is a readable file that starts like MCAP."""
    p = Path(path)
    if not p.exists():
        raise LogError(f"LOG {path!r}: no such file")
    if p.is_dir():
        raise LogError(f"LOG {path!r}: is a directory; give the .mcap file")
    try:
        with open(p, "rb") as f:
            head = f.read(len(MAGIC) + 9)
    except OSError as exc:
        raise LogError(f"LOG {path!r}: cannot read ({exc.strerror})") from None
    if len(head) < len(MAGIC):
        raise LogError(f"LOG {path!r}: empty or shorter than an MCAP header ({len(head)} bytes)")
    if head[: len(MAGIC)] != MAGIC:
        raise LogError(f"LOG {path!r}: not an MCAP file (bad magic bytes)")


def open_log(paths) -> LogReader:
    """A LogReader over one path, a list, or a rolled-over base path (run.mcap, run.001...)."""
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    out = []
    for p in paths:
        out.append(str(p))
    return LogReader(out)
