"""MCAP writer with crash safety, rollover and disk checks.

Chunked (zstd) and fully indexed: a Message Index record per channel after each chunk (16
uncompressed bytes per message; the indexed reader of Foxglove and Lichtblick, @mcap/core's
McapIndexedReader, refuses a chunk without them), chunk, attachment and metadata indexes.
Inside a chunk the messages are grouped by channel (each channel's in log-time order; the
message indexes give readers the log-time order across channels), so the channels compress
apart: 5 % smaller than interleaved. A chunk is closed when it reaches `chunk_bytes`, or when
`flush_s` of wall time passed since the last one and it holds `min_chunk_log_s` of log time
(a slow lockstep run does not write small chunks, which compress worse), or after
`max_flush_s` of wall time in any case: a SIGKILL loses at most the open chunk, <= 1 s of wall
time or 0.5 s of log time, <= 5 s of wall time (the defaults). Files roll over every
`rollover_s` of log time: ``run.mcap``, ``run.001.mcap``, ``run.002.mcap``... each
self-contained (schemas, attachments, metadata and the once-per-run messages of
`schemas.LATCHED`, the robot's shape, repeated at its start).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import time
from pathlib import Path

import mcap.writer
import zstandard
from mcap.writer import CompressionType, IndexType, Writer

from hil.errors import UserError
from hil.recording import schemas as S

PROFILE = "hoap3-hil"
#: Free space required before a run starts, beyond the estimated log size (bytes).
MIN_FREE_BYTES = 64 * 1024 * 1024
#: Channels every file has from its start, even with no message: the apps list a topic only
#: from its channel, and a layout's panel on a missing topic waits forever (issue #23).
ALWAYS = ("/events",)


#: zstd parameters of the chunks. mcap's Writer calls zstandard.compress() at the default level
#: 3. An optimal parser (btopt) with 3-byte matches finds the short repeats of the hex payloads
#: and the JSON numbers from one cycle to the next: 9 % smaller logs than level 9 (whose lazy
#: matcher needs 5 bytes) for ~150 us more recorder CPU per 1 kHz cycle, off the control loop;
#: decompression is as fast. Measured in docs/logging.md ("Size and speed").
ZSTD_PARAMS = zstandard.ZstdCompressionParameters(
    window_log=20,  # 1 MiB: a chunk's cycles repeat each other within a few kB
    chain_log=16,
    hash_log=17,
    search_log=1,
    min_match=3,
    target_length=256,
    strategy=zstandard.STRATEGY_BTOPT,
)


class _Zstd:
    """Stand-in for the zstandard module inside mcap.writer, with chosen parameters."""

    def __init__(self, params: zstandard.ZstdCompressionParameters) -> None:
        self._c = zstandard.ZstdCompressor(compression_params=params)

    def compress(self, data: bytes) -> bytes:
        return self._c.compress(data)


mcap.writer.zstandard = _Zstd(ZSTD_PARAMS)


class LogWriteError(UserError):
    """The log cannot be written (unwritable path, full disk); one line."""


def rollover_path(path: str | os.PathLike, index: int) -> Path:
    """Path of the `index`-th file of a rolled-over log (0 is `path` itself)."""
    p = Path(path)
    if index == 0:
        return p
    return p.with_name(f"{p.stem}.{index:03d}{p.suffix}")


def preflight(path: str | os.PathLike, expected_bytes: int = 0) -> Path:
    """Check that `path` can be written and its disk has room; create its folder.

    Raises LogWriteError naming the path. `expected_bytes` is the estimated log size.
    """
    p = Path(path)
    if p.exists() and p.is_dir():
        raise LogWriteError(f"--log {str(p)!r}: is a directory; give a file path ending .mcap")
    if p.suffix != ".mcap":
        raise LogWriteError(f"--log {str(p)!r}: accepted is a file path ending in .mcap")
    folder = p.parent if str(p.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogWriteError(
            f"--log {str(p)!r}: cannot create {str(folder)!r} ({exc.strerror})"
        ) from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise LogWriteError(f"--log {str(p)!r}: folder {str(folder)!r} is not writable")
    probe = folder / f".hil-probe-{os.getpid()}"
    try:
        with open(probe, "wb") as f:
            f.write(b"x")
    except OSError as exc:
        raise LogWriteError(
            f"--log {str(p)!r}: cannot write in {str(folder)!r} ({exc.strerror})"
        ) from None
    finally:
        probe.unlink(missing_ok=True)
    free = shutil.disk_usage(folder).free
    need = int(expected_bytes) + MIN_FREE_BYTES
    if free < need:
        raise LogWriteError(
            f"--log {str(p)!r}: only {free / 1e6:.0f} MB free, the run needs about "
            f"{need / 1e6:.0f} MB (log + {MIN_FREE_BYTES // 2**20} MiB margin); free space, "
            "shorten --duration or use --no-log"
        )
    return p


def _fail(path: Path, exc: OSError) -> LogWriteError:
    if exc.errno == errno.ENOSPC:
        return LogWriteError(f"log {str(path)!r}: disk full; recording stopped, run stopped")
    return LogWriteError(f"log {str(path)!r}: write failed ({exc.strerror or exc})")


class LogWriter:
    """Writes JSON messages to MCAP, rolling over and flushing chunks on time.

    attachments: (name, media_type, bytes) written into every file. metadata: name -> {str: str}.
    `write(topic, log_time_ns, obj, publish_time_ns)` encodes obj as compact JSON. Topics of
    `schemas.TOPICS` get their schema; others need `add_schema(topic, name, schema)` first.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        attachments: list[tuple[str, str, bytes]] = (),
        metadata: dict[str, dict[str, str]] | None = None,
        chunk_bytes: int = 4 * 1024 * 1024,
        flush_s: float = 1.0,
        min_chunk_log_s: float = 0.5,
        max_flush_s: float = 5.0,
        message_index: bool = True,
        rollover_s: float | None = 600.0,
        opener=open,
    ) -> None:
        self.base = Path(path)
        self.attachments = list(attachments)
        self.metadata = dict(metadata or {})
        self.chunk_bytes = chunk_bytes
        self.flush_s = flush_s
        self.min_chunk_log_ns = int(min_chunk_log_s * 1e9)
        self.max_flush_s = max_flush_s
        #: False only to measure what the indexes cost (bench/bench_logging.py): the apps'
        #: indexed reader refuses such a file
        self.index_types = IndexType.ALL if message_index else IndexType.ALL & ~IndexType.MESSAGE
        self._chunk_t0: int | None = None  # log time of the open chunk's first message
        self.rollover_ns = None if not rollover_s else int(rollover_s * 1e9)
        self._opener = opener
        self._extra_schemas: dict[str, tuple[str, dict]] = {}
        self._latched: dict[str, bytes] = {}  # S.LATCHED topics: repeated in each file
        self.paths: list[Path] = []
        self.messages = 0
        self.bytes_closed = 0
        self._w: Writer | None = None
        self._f = None
        self._pending: dict[int, list] = {}  # channel id -> messages of the open chunk
        self._pending_bytes = 0
        self._file_t0: int | None = None
        self._open(0)

    # -- files --------------------------------------------------------------------------
    def _open(self, index: int) -> None:
        path = rollover_path(self.base, index)
        try:
            self._f = self._opener(path, "wb")
            self._w = Writer(
                self._f,
                chunk_size=1 << 62,  # chunks are closed here (flush), one group at a time
                compression=CompressionType.ZSTD,
                index_types=self.index_types,
            )
            self._w.start(profile=PROFILE, library="hoap3-hil recorder")
            now = time.time_ns()
            for name, media, data in self.attachments:
                self._w.add_attachment(now, now, name, media, data)
            for name, data in self.metadata.items():
                self._w.add_metadata(name, data)
            self._w.add_metadata("format", dict(S.FORMAT_METADATA))
            self._schema_ids: dict[str, int] = {}
            self._channels: dict[str, int] = {}
            for topic in ALWAYS:  # a channel of its own in every file, messages or not
                self._channel(topic)
            self._f.flush()
        except OSError as exc:
            raise _fail(path, exc) from None
        self.paths.append(path)
        self._file_t0 = None
        self._last_flush = time.monotonic()

    def add_schema(self, topic: str, name: str, schema: dict) -> None:
        self._extra_schemas[topic] = (name, schema)

    def _channel(self, topic: str) -> int:
        if topic in S.TOPICS:
            name = S.TOPICS[topic]
            schema = S.SCHEMAS[name]
        elif topic in self._extra_schemas:
            name, schema = self._extra_schemas[topic]
        else:
            raise KeyError(f"topic {topic!r} has no schema")
        sid = self._schema_ids.get(name)
        if sid is None:
            sid = self._w.register_schema(name, "jsonschema", S.encode(schema))
            self._schema_ids[name] = sid
        cid = self._w.register_channel(topic, "json", sid)
        self._channels[topic] = cid
        return cid

    def write(self, topic: str, log_time_ns: int, obj, publish_time_ns: int | None = None):
        """Append one message (obj encoded as compact JSON); roll over / flush when due."""
        data = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
        self.write_raw(topic, log_time_ns, data, publish_time_ns)

    def write_raw(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns=None):
        """Append one message already encoded (JSON bytes); roll over / flush when due."""
        if self._w is None:
            raise LogWriteError(f"log {str(self.base)!r}: writer closed")
        rolled = False
        if self.rollover_ns is not None:
            if self._file_t0 is None:
                self._file_t0 = log_time_ns
            elif log_time_ns - self._file_t0 >= self.rollover_ns:
                self._finish_file()
                self._open(len(self.paths))
                self._file_t0 = log_time_ns
                rolled = True
        if topic in S.LATCHED:
            self._latched[topic] = data
        elif rolled:  # each file stands alone: the once-per-run messages again, at its start
            for t, d in self._latched.items():
                self.write_raw(t, log_time_ns, d)
        cid = self._channels.get(topic)
        try:
            if cid is None:
                cid = self._channel(topic)
            pub = log_time_ns if publish_time_ns is None else publish_time_ns
            group = self._pending.get(cid)
            if group is None:
                group = self._pending[cid] = []
            group.append((log_time_ns, data, pub))
            self._pending_bytes += len(data) + 31
            self.messages += 1
            if self._chunk_t0 is None:
                self._chunk_t0 = log_time_ns
            if self._pending_bytes >= self.chunk_bytes:
                self.flush()
            else:
                wall = time.monotonic() - self._last_flush
                if wall >= self.flush_s and (
                    log_time_ns - self._chunk_t0 >= self.min_chunk_log_ns
                    or wall >= self.max_flush_s
                ):
                    self.flush()
        except OSError as exc:
            self._abandon()
            raise _fail(self.paths[-1], exc) from None

    def flush(self) -> None:
        """Close the open chunk and push it to the OS (a killed run keeps it)."""
        try:
            add = self._w.add_message
            for cid, group in self._pending.items():  # channel by channel
                for t_log, data, pub in group:
                    add(cid, t_log, data, pub)
            self._pending, self._pending_bytes, self._chunk_t0 = {}, 0, None
            self._w.flush()
        except OSError as exc:
            self._abandon()
            raise _fail(self.paths[-1], exc) from None
        self._last_flush = time.monotonic()

    def _finish_file(self) -> None:
        self.flush()
        try:
            self._w.finish()
            self._f.flush()
            self._f.close()
        except OSError as exc:
            self._abandon()
            raise _fail(self.paths[-1], exc) from None
        self.bytes_closed += self.paths[-1].stat().st_size
        self._w = None

    def _abandon(self) -> None:
        self._w = None
        try:
            self._f.close()
        except OSError:
            pass

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Metadata record in the current file (e.g. the run summary at the end)."""
        self.flush()
        try:
            self._w.add_metadata(name, {k: str(v) for k, v in data.items()})
        except OSError as exc:
            self._abandon()
            raise _fail(self.paths[-1], exc) from None

    def close(self) -> list[Path]:
        """Finish the last file (summary section, footer); return every path written."""
        if self._w is not None:
            self._finish_file()
        return self.paths

    @property
    def bytes_written(self) -> int:
        if self._w is None or self._f is None or self._f.closed:
            return self.bytes_closed
        try:
            return self.bytes_closed + self._f.tell()
        except (OSError, ValueError):
            return self.bytes_closed
