"""`hil run --live`: the recorder serves the log's channels over the Foxglove WebSocket protocol.

Clients speaking that protocol (the `websockets` package) connect during a lockstep run: one
offering only `foxglove.websocket.v1` (what Lichtblick 1.10.8 offers) and one offering only
`foxglove.sdk.v1` (the official SDK's name of the same protocol v1) must both be answered with
the name they offered (hil/recording/bridge.py), get a Time message with the run's clock right
after the Server Info (before any subscription), and receive /scene and /truth at their logged
rates (every 1 ms and every 100 ms of simulated time, none missing), with the log's schemas and
the log's bytes; /robot (the robot's shape, written once) comes to each viewer that subscribes.
A client offering neither name gets the SDK's 400. A viewer that never reads costs the run
nothing and what the SDK drops for it is counted. tests/test_lichtblick_browser.py connects the
real Lichtblick app.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from hil.analysis import open_log
from hil.cli import main as hil_main
from hil.errors import UserError
from hil.recording import SCHEMAS
from hil.recording.live import parse_live

websockets = pytest.importorskip("websockets")

GROUP = "udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
PORT = 20000 + (os.getpid() * 19 + 7000) % 20000
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
N_CHANNELS = 10  # TOPICS and /can/signals


def test_live_spec_is_checked(capsys):
    assert parse_live("8765") == ("127.0.0.1", 8765)
    assert parse_live("0.0.0.0:0") == ("0.0.0.0", 0)
    assert parse_live("[::1]:9000") == ("::1", 9000)
    for bad in ("", "http://x:1", "70000", "host:", "a b:1", "1:2:3"):
        with pytest.raises(UserError, match="accepted is \\[HOST:\\]PORT"):
            parse_live(bad)
    assert hil_main(["run", "--live", "nope", "--no-log"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--live 'nope'" in err[0]


async def _advertised(ws, want: int, first: list | None = None) -> dict:
    """The advertised channels; `first` gets the ops of the messages before them in order
    (text: its op, binary: ("time", t_ns) for a Time message)."""
    chans: dict = {}
    t0 = time.monotonic()
    while len(chans) < want and time.monotonic() - t0 < 30:
        raw = await asyncio.wait_for(ws.recv(), 30)
        if isinstance(raw, bytes):
            if first is not None and raw[0] == 2:
                first.append(("time", struct.unpack_from("<Q", raw, 1)[0]))
            continue
        m = json.loads(raw)
        if first is not None and not chans:
            first.append(m["op"])
        if m["op"] == "advertise":
            chans.update({c["topic"]: c for c in m["channels"]})
    return chans


async def _viewer(url: str, topics: list[str], offer: list[str]) -> dict:
    """Subscribe to `topics`: subprotocol, first messages, channels, topic -> [(t, data)]."""
    got: dict = {t: [] for t in topics}
    first: list = []
    async with websockets.connect(url, subprotocols=offer, max_size=None) as ws:
        chans = await _advertised(ws, N_CHANNELS, first)
        subs = [{"id": i, "channelId": chans[t]["id"]} for i, t in enumerate(topics)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        clock = []
        while True:
            try:
                m = await asyncio.wait_for(ws.recv(), 20)
            except (TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(m, bytes) and m[0] == 1:  # Message Data: op, subscription, time
                sid, t_ns = struct.unpack_from("<IQ", m, 1)
                got[topics[sid]].append((t_ns, m[13:]))
            elif isinstance(m, bytes) and m[0] == 2:
                clock.append(struct.unpack_from("<Q", m, 1)[0])
        return {"subprotocol": ws.subprotocol, "first": first, "chans": chans, "got": got,
                "clock": clock}  # fmt: skip


async def _refused(url: str) -> str:
    try:
        async with websockets.connect(url, subprotocols=["some.other.v1"]):
            return "accepted"
    except websockets.InvalidStatus as exc:
        return f"{exc.response.status_code} {exc.response.body.decode(errors='replace')}"


async def _stalled(url: str) -> None:
    """A viewer that subscribes to every channel and never reads (a tiny receive buffer)."""
    host, port = re.match(r"ws://([^:]+):(\d+)", url).groups()
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, int(port)))
    async with websockets.connect(url, sock=sock, subprotocols=SUBPROTOCOLS, max_size=None,
                                  max_queue=1) as ws:  # fmt: skip
        chans = await _advertised(ws, N_CHANNELS)
        subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(chans.values())]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        await asyncio.sleep(3600)  # until cancelled


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    log = tmp_path_factory.mktemp("live") / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", "--duration", "6", "--json", "--log", str(log),
         "--live", "127.0.0.1:0", "--bus", f"{GROUP}@{PORT}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    url = None
    t0 = time.monotonic()
    while url is None and time.monotonic() - t0 < 120:
        line = proc.stderr.readline()
        if not line:
            break
        m = re.search(r"live view: (ws://127\.0\.0\.1:\d+)", line)
        url = m.group(1) if m else None
    assert url, "no live view URL on stderr"

    async def all_viewers():
        refused = await _refused(url)
        stall = asyncio.create_task(_stalled(url))
        try:
            old, new = await asyncio.gather(
                _viewer(url, ["/truth", "/scene", "/robot"], ["foxglove.websocket.v1"]),
                _viewer(url, ["/robot"], ["foxglove.sdk.v1"]),
            )
        finally:
            stall.cancel()
        return refused, old, new

    refused, old, new = asyncio.run(all_viewers())
    out, err = proc.communicate(timeout=300)
    assert proc.returncode in (0, 1), err
    return log, json.loads(out), old, new, refused


def test_both_subprotocols_are_served_and_the_clock_comes_first(live_run):
    log, summary, old, new, refused = live_run
    assert old["subprotocol"] == "foxglove.websocket.v1"  # Lichtblick <= 1.21
    assert new["subprotocol"] == "foxglove.sdk.v1"
    assert refused.startswith("400 ") and "sec-websocket-protocol" in refused
    r = open_log(log)
    t_first = min(t for _, t, _ in r.decoded(["/truth"]))
    t_last = max(t for _, t, _ in r.decoded(["/truth"]))
    for v in (old, new):
        # Server Info, then the run's clock, before the channels are advertised: the apps
        # start their timeline at the clock they have then
        assert v["first"][0] == "serverInfo" and v["first"][1][0] == "time", v["first"][:3]
        assert t_first <= v["first"][1][1] <= t_last
        # then the clock follows the run, never backwards, every 10 ms of simulated time
        clock = np.array([v["first"][1][1], *v["clock"]], dtype=np.int64)
        assert len(clock) > 100 and (np.diff(clock) >= 0).all() and clock[-1] <= t_last
        assert np.median(np.diff(clock)) == 10_000_000
        # the robot's shape, written once per run, comes to each viewer that subscribes (the
        # SDK sends it to every subscriber of /robot then: the same message again)
        logged = [(t, bytes(d)) for _, t, _, d in r.messages(["/robot"])]
        assert len(logged) == 1 and logged[0][0] == t_first
        assert v["got"]["/robot"] and set(v["got"]["/robot"]) == set(logged)


def test_viewer_gets_truth_and_scene_at_their_logged_rates(live_run):
    log, summary, old, _, _ = live_run
    chans, got = old["chans"], old["got"]
    for topic, name in (("/truth", "hil.GroundTruth"), ("/scene", "foxglove.SceneUpdate")):
        c = chans[topic]
        assert c["encoding"] == "json" and c["schemaName"] == name
        assert c["schemaEncoding"] == "jsonschema" and json.loads(c["schema"]) == SCHEMAS[name]
    assert set(chans) == {"/can/frames", "/can/signals", "/controller", "/estimator", "/tf",
                          "/emulator", "/events", "/truth", "/scene", "/robot"}  # fmt: skip
    # every 1 ms and every 100 ms of simulated time, with no gap, for seconds of the run
    for topic, dt_ns, at_least in (("/truth", 1_000_000, 2000), ("/scene", 100_000_000, 20)):
        t = np.array([x[0] for x in got[topic]], dtype=np.int64)
        assert len(t) >= at_least, topic
        assert set(np.diff(t).tolist()) == {dt_ns}, topic
    # the same messages as the log, byte for byte, at the same log times
    logged = {
        (topic, t): bytes(d) for topic, t, _, d in open_log(log).messages(["/truth", "/scene"])
    }
    for topic in ("/truth", "/scene"):
        for t, data in got[topic]:
            assert logged[(topic, t)] == data


def test_a_viewer_that_never_reads_costs_the_run_nothing_and_is_counted(live_run):
    log, summary, old, _, _ = live_run
    got = old["got"]
    assert summary["fell"] is False and summary["frames_lost"] == 0
    assert summary["deadline_misses"] == 0 and summary["commands_timed_out"] == 0
    live = summary["live"]
    assert live["viewers"] == 3 and live["messages_served"] >= len(got["/truth"])
    assert live["outbox_overflows"] >= 1  # the stalled viewer's outbox filled: counted...
    events = [m["message"] for _, _, m in open_log(log).decoded(["/events"])]
    assert any("live view: a viewer fell behind" in e for e in events)  # ...and in the log
    assert len(got["/truth"]) >= 2000  # the reading viewer was not held back by the other


def test_a_port_in_use_is_one_clear_error():
    from hil.recording.live import LiveServer

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(UserError) as exc:
            LiveServer("127.0.0.1", port, {})
    msg = str(exc.value)
    assert msg.startswith(f"--live 127.0.0.1:{port}: cannot serve there (") and "\n" not in msg
    assert "address already in use" in msg.lower() and msg.endswith(
        "give a free port, or 0 for any"
    )


def test_the_bridge_rewrites_only_an_old_only_handshake():
    from hil.recording.bridge import rewrite_request, rewrite_response

    def req(protocols: str) -> bytes:
        head = "GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n"
        head += f"Sec-WebSocket-Protocol: {protocols}\r\n"
        return (head + "Sec-WebSocket-Extensions: permessage-deflate\r\n\r\n").encode()

    head, old = rewrite_request(req("foxglove.websocket.v1"))
    assert old and b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n" in head
    assert b"Extensions" not in head and head.endswith(b"\r\n\r\n")
    for both in ("foxglove.websocket.v1, foxglove.sdk.v1", "foxglove.sdk.v1"):
        head, old = rewrite_request(req(both))
        assert not old and f"Sec-WebSocket-Protocol: {both}\r\n".encode() in head
    head, old = rewrite_request(req("other.v1"))  # the SDK answers it (400)
    assert not old and b"Sec-WebSocket-Protocol: other.v1\r\n" in head
    answer = b"HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n"
    assert rewrite_response(answer) == answer.replace(b"foxglove.sdk.v1", b"foxglove.websocket.v1")
