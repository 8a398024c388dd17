"""The live view's front door: both WebSocket subprotocols of the Foxglove protocol on one port.

The official foxglove-sdk server (0.30) accepts only the subprotocol ``foxglove.sdk.v1`` and
answers a client offering only ``foxglove.websocket.v1`` (Lichtblick before its PR 819,
December 2025; Foxglove Studio before the SDK) with HTTP 400. The two names are the same
protocol (v1, the ws-protocol spec). `Bridge` listens on the live view's port, rewrites the
handshake of a ``foxglove.websocket.v1``-only client to ``foxglove.sdk.v1`` for the SDK's
server (on a loopback port of its own), rewrites the SDK's answer back, and then copies bytes
both ways unchanged. A client offering ``foxglove.sdk.v1`` is passed through as it is; one
offering neither gets the SDK's own 400 answer.

One thing is added: right after the SDK's first message (Server Info) the bridge sends the
client one Time message with the run's current log time (`now_ns`). The apps take the start of
their timeline from their clock at the first update after the channels are advertised, and the
SDK has no hook to send time on a connection: without it a viewer's plots start at the Unix
epoch (issue #23). The handshake's compression offer is dropped (the SDK takes none either) so
frames stay plain.

Back-pressure is kept: the bridge reads from the SDK only as fast as the viewer takes the
bytes, through small socket buffers, so the SDK's per-viewer outbox still fills and drops (and
counts) for a slow viewer as it would without the bridge.
"""

from __future__ import annotations

import asyncio
import socket
import struct
import threading
from collections.abc import Callable

SDK_SUBPROTOCOL = "foxglove.sdk.v1"
OLD_SUBPROTOCOL = "foxglove.websocket.v1"
#: Socket buffer bytes each way (the viewer's and the SDK's side): 4 ms of a full 1 kHz run.
SOCKET_BUFFER = 64 * 1024
_MAX_HEAD = 16 * 1024
_HANDSHAKE_TIMEOUT_S = 10.0
_OP_TIME = 0x02  # binary opcode of a Time message (ws-protocol spec)


def time_frame(t_ns: int) -> bytes:
    """A WebSocket binary frame (server side, unmasked) holding one Time message."""
    payload = struct.pack("<BQ", _OP_TIME, int(t_ns))
    return bytes((0x82, len(payload))) + payload


def _headers(head: bytes) -> tuple[str, list[tuple[str, str]]]:
    lines = head.decode("latin-1").split("\r\n")
    out = []
    for line in lines[1:]:
        if ":" in line:
            k, v = line.split(":", 1)
            out.append((k.strip(), v.strip()))
    return lines[0], out


def _head(first: str, headers: list[tuple[str, str]]) -> bytes:
    return ("\r\n".join([first, *(f"{k}: {v}" for k, v in headers)]) + "\r\n\r\n").encode("latin-1")


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """(request head for the SDK, whether the answer must name the old subprotocol)."""
    first, headers = _headers(head)
    offered = [
        p.strip()
        for k, v in headers
        if k.lower() == "sec-websocket-protocol"
        for p in v.split(",")
        if p.strip()
    ]
    old = OLD_SUBPROTOCOL in offered and SDK_SUBPROTOCOL not in offered
    kept = []
    for k, v in headers:
        low = k.lower()
        if low == "sec-websocket-extensions":
            continue  # plain frames (the SDK negotiates no compression anyway)
        if low == "sec-websocket-protocol" and old:
            v = SDK_SUBPROTOCOL
        kept.append((k, v))
    return _head(first, kept), old


def rewrite_response(head: bytes) -> bytes:
    """The SDK's 101 answer naming the old subprotocol the client offered."""
    first, headers = _headers(head)
    out = [(k, OLD_SUBPROTOCOL if k.lower() == "sec-websocket-protocol" else v) for k, v in headers]
    return _head(first, out)


async def _read_head(reader: asyncio.StreamReader) -> bytes:
    return await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), _HANDSHAKE_TIMEOUT_S)


async def _frame(reader: asyncio.StreamReader) -> tuple[bytes, bool]:
    """One whole WebSocket frame as bytes, and its FIN bit."""
    h = await reader.readexactly(2)
    n = h[1] & 0x7F
    ext = b""
    if n == 126:
        ext = await reader.readexactly(2)
        n = struct.unpack(">H", ext)[0]
    elif n == 127:
        ext = await reader.readexactly(8)
        n = struct.unpack(">Q", ext)[0]
    mask = await reader.readexactly(4) if h[1] & 0x80 else b""
    return h + ext + mask + await reader.readexactly(n), bool(h[0] & 0x80)


async def _pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while True:
            data = await reader.read(SOCKET_BUFFER)
            if not data:
                break
            writer.write(data)
            await writer.drain()
    except (ConnectionError, asyncio.IncompleteReadError, OSError):
        pass
    finally:
        writer.close()


class Bridge:
    """Listens on (host, port) in a thread of its own and bridges each client to the SDK's
    server at 127.0.0.1:`upstream_port`. now_ns: the run's current log time (ns), sent to
    each client as its first Time message. `port` is the bound port (port 0: any free)."""

    def __init__(self, host: str, port: int, upstream_port: int, now_ns: Callable[[], int]) -> None:
        self.upstream_port = upstream_port
        self.now_ns = now_ns
        self.viewers = 0  # clients connected now (the SDK's handshake passed)
        self.connections = 0  # clients seen
        self._loop = asyncio.new_event_loop()
        self._server: asyncio.AbstractServer | None = None
        started = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            asyncio.set_event_loop(self._loop)
            try:
                self._server = self._loop.run_until_complete(
                    asyncio.start_server(self._client, host, port, reuse_address=True)
                )
            except OSError as exc:
                failure.append(exc)
                self._loop.close()
                started.set()
                return
            started.set()
            self._loop.run_forever()

        self._thread = threading.Thread(target=run, name="hil-live-bridge", daemon=True)
        self._thread.start()
        started.wait()
        if failure:
            raise failure[0]
        self.port = self._server.sockets[0].getsockname()[1]

    async def _client(self, creader, cwriter) -> None:
        sock = cwriter.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER)
        up = None
        try:
            head, old = rewrite_request(await _read_head(creader))
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER)
            s.setblocking(False)
            await self._loop.sock_connect(s, ("127.0.0.1", self.upstream_port))
            ureader, up = await asyncio.open_connection(sock=s)
            up.write(head)
            await up.drain()
            answer = await _read_head(ureader)
            switched = answer.split(b"\r\n", 1)[0].split(b" ")[1:2] == [b"101"]
            cwriter.write(rewrite_response(answer) if switched and old else answer)
            if not switched:  # the SDK's refusal (400 and its reason), then close
                cwriter.write(await ureader.read(_MAX_HEAD))
                await cwriter.drain()
                return
            self.connections += 1
            self.viewers += 1
            try:
                fin = False
                while not fin:  # the SDK's Server Info (one frame), then the clock
                    frame, fin = await _frame(ureader)
                    cwriter.write(frame)
                cwriter.write(time_frame(self.now_ns()))
                await cwriter.drain()
                await asyncio.gather(_pump(creader, up), _pump(ureader, cwriter))
            finally:
                self.viewers -= 1
        except (
            ConnectionError,
            asyncio.IncompleteReadError,
            asyncio.LimitOverrunError,
            TimeoutError,
            OSError,
            ValueError,
        ):
            pass
        finally:
            for w in (cwriter, up):
                if w is not None:
                    w.close()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop listening and drop the connections."""

        async def stop() -> None:
            if self._server is not None:
                self._server.close()
            for task in asyncio.all_tasks():
                if task is not asyncio.current_task():
                    task.cancel()

        if self._loop.is_running():
            fut = asyncio.run_coroutine_threadsafe(stop(), self._loop)
            try:
                fut.result(timeout_s)
            except Exception:  # stopping anyway
                pass
            self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout_s)
