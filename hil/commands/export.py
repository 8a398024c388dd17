"""`hil export`: tables (CSV, Parquet) and CAN logs (candump, ASC, BLF) from an MCAP log."""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

from hil.errors import UserError

FORMATS = ("csv", "parquet", "candump", "asc", "blf")
_CAN_EXT = {"candump": ".log", "asc": ".asc", "blf": ".blf"}

EXAMPLES = """examples:
  hil export logs/run.mcap --format csv                  # folder run_csv/ of CSV tables
  hil export logs/run.mcap --format parquet --out tables # needs pyarrow (pip install pyarrow)
  hil export logs/run.mcap --format candump              # run.log, `candump -l` format
  hil export logs/run.mcap --format asc --out run.asc    # Vector ASC; blf: Vector BLF

Tables: truth, controller, estimator, emulator, events, frames (raw) and one per DBC message
of signals decoded from every raw frame with the log's DBC (signals_<MESSAGE>, every bus
cycle; the log's /can/signals channel has them at a lower rate); arrays become columns
name_0, name_1, ...
CAN logs are written with python-can's writers (can.Logger), so candump/canplayer,
cantools (`python -m cantools decode`), python-can's player and vendor tools read them.
"""

TABLE_TOPICS = {
    "/truth": "truth",
    "/controller": "controller",
    "/estimator": "estimator",
    "/emulator": "emulator",
    "/events": "events",
}


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export an MCAP log to CSV/Parquet tables or candump/ASC/BLF CAN logs",
        description="Convert an MCAP log for pandas/polars or CAN tools.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", nargs="+", metavar="LOG", help="MCAP file(s); rolled-over parts in order")
    p.add_argument("--format", required=True, choices=FORMATS, help="output format")
    p.add_argument(
        "--out",
        metavar="PATH",
        help="output folder (csv, parquet) or file (candump .log, asc, blf); default beside LOG",
    )
    p.set_defaults(func=run)


def flatten(obj: dict, prefix: str = "") -> dict:
    """Nested dicts and lists -> flat columns (a_b, a_0, a_0_1...)."""
    out = {}
    for k, v in obj.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "_"))
        elif isinstance(v, list):
            for i, x in enumerate(v):
                if isinstance(x, list | dict):
                    out.update(flatten({str(i): x}, key + "_"))
                else:
                    out[f"{key}_{i}"] = x
        else:
            out[key] = v
    return out


class _Tables:
    """Streams rows into one sink per table (CSV writer or Parquet batches)."""

    def __init__(self, out_dir: Path, fmt: str) -> None:
        self.dir, self.fmt = out_dir, fmt
        self.sinks: dict[str, object] = {}
        self.rows = 0
        if fmt == "parquet":
            try:
                import pyarrow  # noqa: F401
                import pyarrow.parquet  # noqa: F401
            except ImportError:
                raise UserError(
                    "--format parquet needs pyarrow (pip install pyarrow, or the "
                    "'parquet' extra); --format csv needs nothing"
                ) from None

    def add(self, table: str, row: dict) -> None:
        sink = self.sinks.get(table)
        if sink is None:
            sink = self.sinks[table] = (_CsvSink if self.fmt == "csv" else _ParquetSink)(
                self.dir / f"{table}.{self.fmt}"
            )
        sink.add(row)
        self.rows += 1

    def close(self) -> list[str]:
        for s in self.sinks.values():
            s.close()
        return sorted(str(s.path) for s in self.sinks.values())


def _columns(rows: list[dict]) -> list[str]:
    """The keys of `rows` in first-seen order (a field left out of the first rows, such as
    /truth's timing of the cycle before cycle 0, still gets its column)."""
    return list(dict.fromkeys(k for r in rows for k in r))


class _CsvSink:
    HEAD_ROWS = 1000  # rows read before the header is written (its columns)

    def __init__(self, path: Path) -> None:
        self.path = path
        self.f = open(path, "w", newline="")
        self.w = None
        self.head: list[dict] = []

    def add(self, row: dict) -> None:
        if self.w is None:
            self.head.append(row)
            if len(self.head) >= self.HEAD_ROWS:
                self._start()
            return
        self.w.writerow(row)

    def _start(self) -> None:
        self.w = csv.DictWriter(self.f, fieldnames=_columns(self.head), extrasaction="ignore")
        self.w.writeheader()
        self.w.writerows(self.head)
        self.head = []

    def close(self) -> None:
        if self.w is None:
            self._start()
        self.f.close()


class _ParquetSink:
    BATCH = 50_000

    def __init__(self, path: Path) -> None:
        self.path = path
        self.buf: list[dict] = []
        self.writer = None
        self.cols: list[str] | None = None

    def add(self, row: dict) -> None:
        self.buf.append(row)
        if len(self.buf) >= self.BATCH:
            self._flush()

    def _flush(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not self.buf:
            return
        if self.cols is None:
            self.cols = _columns(self.buf)
        cols = {c: [r.get(c) for r in self.buf] for c in self.cols}
        table = pa.table(cols) if self.writer is None else pa.table(cols, schema=self.schema)
        if self.writer is None:
            self.schema = table.schema
            self.writer = pq.ParquetWriter(str(self.path), self.schema)
        self.writer.write_table(table)
        self.buf = []

    def close(self) -> None:
        self._flush()
        if self.writer is not None:
            self.writer.close()


def _tables(reader, out_dir: Path, fmt: str) -> list[str]:
    from hil.analysis.compat import CURRENT, log_format, upgrade
    from hil.analysis.metrics import _contract
    from hil.recording.encode import FrameDecoder

    tabs = _Tables(out_dir, fmt)
    dec = None
    for topic, t_ns, t_pub, raw in reader.messages():
        if topic not in TABLE_TOPICS and topic != "/can/frames":
            continue
        data = json.loads(raw)
        if log_format(reader.metadata) != CURRENT:  # same columns for old and new logs
            data = upgrade(topic, data)
        if topic in TABLE_TOPICS:
            row = {"log_time_ns": t_ns, **flatten(data)}
            if topic == "/controller" and "t_wall_ns" not in row:
                row = {"log_time_ns": t_ns, "t_wall_ns": t_pub, **flatten(data)}
            elif (
                topic == "/truth"
                and reader.metadata.get("format", {}).get("truth_publish_time") == "sync"
            ):  # when SYNC(cycle) went out (hil/recording/schemas.py)
                row = {"log_time_ns": t_ns, "t_sync_ns": t_pub, **flatten(data)}
            tabs.add(TABLE_TOPICS[topic], row)
            continue
        if dec is None:  # signals at full rate: every raw frame decoded with the log's DBC
            dec = FrameDecoder(_contract(reader.preload()))
        t0 = data.get("t_wall_ns", 0)
        for f in data.get("frames", []):
            payload = bytes.fromhex(f["data"])
            tabs.add(
                "frames",
                {
                    "log_time_ns": t_ns,
                    "cycle": data["cycle"],
                    "t_wall_ns": t0 + 1000 * f["t_us"],
                    "id": f["id"],
                    "dir": f["dir"],
                    "dlc": f.get("dlc", len(payload)),
                    "fd": f["fd"],
                    "brs": f["brs"],
                    "data": f["data"],
                },
            )
            name, _, sig = dec.decode(f["id"], payload)
            if sig:
                tabs.add(f"signals_{name}", {"log_time_ns": t_ns, "cycle": data["cycle"], **sig})
    return tabs.close()


def iter_can_messages(reader, sender: str | None = None):
    """python-can Messages of the logged frames (wall-clock timestamps), in log order.

    sender: 'ROBOT' or 'CONTROLLER' keeps only that node's frames (by the attached DBC)."""
    import can

    senders = _senders(reader) if sender else {}
    for _, _, data in reader.decoded(["/can/frames"]):
        t0 = data.get("t_wall_ns", 0)
        for f in data.get("frames", []):
            if sender and senders.get(f["id"]) != sender:
                continue
            yield can.Message(
                timestamp=(t0 + 1000 * f["t_us"]) * 1e-9,
                arbitration_id=f["id"],
                is_extended_id=False,
                data=bytes.fromhex(f["data"]),
                is_fd=f["fd"],
                bitrate_switch=f["brs"],
                is_rx=f["dir"] == "rx",
                channel="can0",
            )


def _senders(reader) -> dict[int, str]:
    """frame id -> sender node, from the DBC attached to the log (read on first use)."""
    import tempfile

    import cantools

    reader.preload()
    dbc = reader.attachments.get("contract.dbc")
    if dbc is None:
        raise UserError(f"LOG {reader.paths[0]!r}: no DBC attached; cannot tell frame senders")
    with tempfile.NamedTemporaryFile("wb", suffix=".dbc", delete=False) as f:
        f.write(dbc)
    db = cantools.database.load_file(f.name)
    os.unlink(f.name)
    return {m.frame_id: (m.senders[0] if m.senders else "") for m in db.messages}


def _can_log(reader, path: Path) -> int:
    import can

    n = 0
    with can.Logger(str(path)) as out:
        for msg in iter_can_messages(reader):
            out.on_message_received(msg)
            n += 1
    return n


def run(args) -> int:
    from hil.analysis import LogError, open_log

    reader = open_log(args.log)
    base = Path(args.log[0])
    try:
        if args.format in ("csv", "parquet"):
            out = Path(args.out) if args.out else base.with_name(f"{base.stem}_{args.format}")
            if out.exists() and not out.is_dir():
                raise UserError(f"--out {str(out)!r}: exists and is not a folder")
            os.makedirs(out, exist_ok=True)
            files = _tables(reader, out, args.format)
            print(f"wrote {len(files)} tables to {out}")
        else:
            ext = _CAN_EXT[args.format]
            out = Path(args.out) if args.out else base.with_suffix(ext)
            if out.suffix.lower() != ext:
                raise UserError(f"--out {str(out)!r}: --format {args.format} needs a {ext} file")
            n = _can_log(reader, out)
            print(f"wrote {n} frames to {out}")
    except (UserError, LogError):
        raise
    except OSError as exc:
        raise UserError(f"--out: cannot write ({exc.strerror or exc})") from None
    except (ValueError, KeyError, json.JSONDecodeError) as exc:
        raise LogError(f"LOG {args.log[0]!r}: cannot be exported ({exc})") from None
    for rec in reader.recovery:
        if not rec.complete:
            print(f"hil export: recovery: {rec.line()}", file=sys.stderr)
    return 0
