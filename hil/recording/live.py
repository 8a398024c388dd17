"""Live view: the recorder's channels served over the Foxglove WebSocket protocol.

`hil run --live [HOST:]PORT` (and `hil emulate`, `hil soak`) start a server of the official
`foxglove-sdk` in the recorder process (hil/recording/recorder.py): the same topics, the same
JSON schemas and the same bytes as the MCAP log, with the log's (simulated) times, so a
Foxglove or Lichtblick "Foxglove WebSocket" connection (ws://127.0.0.1:8765 by default) shows
the run as it goes, with docs/foxglove-layout.json. The port is served by `Bridge`
(hil/recording/bridge.py), which takes both subprotocol names of the protocol
(`foxglove.websocket.v1`, which Lichtblick releases before December 2025 offer alone, and the
SDK's `foxglove.sdk.v1`) and hands each viewer to the SDK's server on a loopback port, with
the run's time as its first Time message. It is never in the control path: the nodes hand
their records to the recorder as for the log, and the recorder hands each message to the SDK
only when a viewer subscribed to its topic (no viewer: nothing is done). The SDK queues
`BACKLOG` messages per viewer and drops the oldest when a viewer falls behind; it says so in a
warning (at most one per 30 s), which is counted here and written to /events. Messages of the
`LATCHED` topics (the robot's shape, /robot, written once per run) are kept and sent again to
each viewer that subscribes.
"""

from __future__ import annotations

import logging
import re

from hil.errors import UserError
from hil.recording.schemas import LATCHED  # topics sent again to each new subscriber

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
#: Messages the SDK queues per viewer (about 1 s of a 1 kHz run) before dropping the oldest.
BACKLOG = 4096
#: Server time is broadcast every this many ns of log time while a viewer is connected (the
#: viewer's clock follows the run; messages take their receive time from it).
TIME_EVERY_NS = 10_000_000
_LOSSY = "foxglove.websocket.connected_client.send_lossy"
_SPEC = re.compile(r"^(?:(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):)?(?P<port>\d{1,5})$")


def parse_live(spec: str) -> tuple[str, int]:
    """(host, port) of `--live [HOST:]PORT`; host defaults to 127.0.0.1, port 0 = any free."""
    m = _SPEC.match(str(spec).strip())
    port = int(m.group("port")) if m else -1
    if m is None or not 0 <= port <= 65535:
        raise UserError(
            f"--live {spec!r}: accepted is [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765 "
            "(port 0..65535, 0 = any free port; the host defaults to 127.0.0.1)"
        )
    host = m.group("host") or DEFAULT_HOST
    return host.strip("[]"), port


class _OverflowCounter(logging.Handler):
    """Counts the SDK's 'outbox for client ... full' warnings (its drops of old messages)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "full" in record.getMessage():
            self.count += 1


class LiveServer:
    """A foxglove-sdk WebSocket server carrying the recorder's channels, behind a `Bridge`.

    schemas: topic -> (schema name, JSON schema) of the channels known at the start; more
    can be added with `add_channel` (e.g. /can/signals, whose schema comes from the DBC).
    start_ns: log time of the run's cycle 0 (a viewer's clock before any message).
    """

    def __init__(
        self, host: str, port: int, schemas: dict[str, tuple[str, dict]], start_ns: int = 0
    ) -> None:
        import foxglove
        from foxglove import Capability, Channel, Schema

        from hil.recording.bridge import Bridge

        self._Channel, self._Schema = Channel, Schema
        self.ctx = foxglove.Context()
        self.subscribers: dict[str, int] = {}
        self.clients: set[int] = set()
        self.clients_seen = 0
        self.latched: dict[str, tuple[int, bytes]] = {}
        self._clock = int(start_ns)  # latest log time seen (ns)
        self._sent = -(1 << 62)  # last time broadcast
        listener = self._listener()
        self.overflow = _OverflowCounter()
        # the SDK logs through Python logging: its INFO lines stay quiet, but the one saying a
        # viewer's outbox is full is counted
        logging.getLogger("foxglove").setLevel(logging.WARNING)
        lg = logging.getLogger(_LOSSY)
        lg.addHandler(self.overflow)
        lg.setLevel(logging.INFO)
        lg.propagate = False
        foxglove.set_log_level("INFO")
        self.channels: dict[str, object] = {}
        for topic, (name, schema) in schemas.items():
            self.add_channel(topic, name, schema)
        try:
            # the SDK's own server, for the bridge only
            self.server = foxglove.start_server(
                name="hoap3-hil",
                host="127.0.0.1",
                port=0,
                context=self.ctx,
                server_listener=listener,
                capabilities=[Capability.Time],
                message_backlog_size=BACKLOG,
            )
        except Exception as exc:  # the SDK raises its own error type for a bind failure
            raise UserError(f"--live {host}:{port}: cannot start the server ({exc})") from None
        try:
            self.bridge = Bridge(host, port, self.server.port, self.now_ns)
        except OSError as exc:
            self.server.stop()
            raise UserError(
                f"--live {host}:{port}: cannot serve there ({exc.strerror or exc}); "
                "give a free port, or 0 for any"
            ) from None
        self.host, self.port = host, self.bridge.port
        self.served = 0

    def now_ns(self) -> int:
        """The run's current log time (ns): the clock a new viewer starts from."""
        return self._clock

    def _listener(self):
        live = self

        class Listener:
            def on_subscribe(self, client, channel) -> None:
                live.subscribers[channel.topic] = live.subscribers.get(channel.topic, 0) + 1
                if client.id not in live.clients:
                    live.clients.add(client.id)
                    live.clients_seen += 1
                got = live.latched.get(channel.topic)
                if got is not None:  # the SDK delivers it to the new subscriber (and others)
                    live.channels[channel.topic].log(got[1], log_time=got[0])

            def on_unsubscribe(self, client, channel) -> None:
                n = live.subscribers.get(channel.topic, 0) - 1
                live.subscribers[channel.topic] = max(n, 0)

        return Listener()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def add_channel(self, topic: str, name: str, schema: dict) -> None:
        import json

        data = json.dumps(schema, separators=(",", ":")).encode()
        self.channels[topic] = self._Channel(
            topic,
            message_encoding="json",
            schema=self._Schema(name=name, encoding="jsonschema", data=data),
            context=self.ctx,
        )

    def log(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Hand one message (JSON bytes) to the viewers subscribed to `topic`, if any, and the
        run's time to every connected viewer every TIME_EVERY_NS of log time."""
        if log_time_ns > self._clock:
            self._clock = log_time_ns
            if self._clock - self._sent >= TIME_EVERY_NS and self.bridge.viewers:
                self._sent = self._clock
                self.server.broadcast_time(self._clock)
        if topic in LATCHED:
            self.latched[topic] = (log_time_ns, data)
        if not self.subscribers.get(topic):
            return
        self.channels[topic].log(data, log_time=log_time_ns)
        self.served += 1

    def report(self) -> dict:
        """What the live view did: its URL, viewers, messages served, SDK outbox overflows."""
        return {
            "url": self.url,
            "viewers": self.clients_seen,
            "messages_served": self.served,
            "outbox_overflows": self.overflow.count,
        }

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop serving. The SDK's stop waits for each viewer's socket; a viewer that stopped
        reading would hold it forever, so it gets `timeout_s` (the process is ending)."""
        import threading

        self.bridge.close(timeout_s)
        t = threading.Thread(target=self.server.stop, name="hil-live-stop", daemon=True)
        t.start()
        t.join(timeout_s)
        logging.getLogger(_LOSSY).removeHandler(self.overflow)


class LiveTee:
    """A LogWriter stand-in that writes to the log (if any) and serves the same messages live.

    writer: the LogWriter, or None (live view without a log)."""

    def __init__(self, writer, live: LiveServer) -> None:
        self.w = writer
        self.live = live
        self._overflows = 0

    def add_schema(self, topic: str, name: str, schema: dict) -> None:
        if self.w is not None:
            self.w.add_schema(topic, name, schema)
        if topic not in self.live.channels:
            self.live.add_channel(topic, name, schema)

    def write(self, topic: str, log_time_ns: int, obj, publish_time_ns: int | None = None):
        import json

        data = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
        self.write_raw(topic, log_time_ns, data, publish_time_ns)

    def write_raw(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns=None):
        if self.w is not None:
            self.w.write_raw(topic, log_time_ns, data, publish_time_ns)
        self.live.log(topic, log_time_ns, data)

    def overflowed(self) -> int:
        """New SDK outbox overflows since the last call."""
        n = self.live.overflow.count - self._overflows
        self._overflows = self.live.overflow.count
        return n

    # -- the rest of LogWriter's interface (no-ops without a log) ------------------------
    def flush(self) -> None:
        if self.w is not None:
            self.w.flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        if self.w is not None:
            self.w.add_metadata(name, data)

    def close(self) -> list:
        return self.w.close() if self.w is not None else []

    @property
    def messages(self) -> int:
        return self.w.messages if self.w is not None else 0

    @property
    def bytes_closed(self) -> int:
        return self.w.bytes_closed if self.w is not None else 0
