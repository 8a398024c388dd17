"""`hil run --live`: the recorder serves the log's channels over the Foxglove WebSocket protocol.

A client speaking that protocol (the `websockets` package; it offers the subprotocols that
Lichtblick offers, "foxglove.websocket.v1" and "foxglove.sdk.v1", and the official SDK's server
answers "foxglove.sdk.v1", the same protocol v1) subscribes to /scene and /truth during a
lockstep run and must receive them at their logged rates (every 1 ms and every 100 ms of
simulated time, none missing), with the log's schemas and the log's bytes. A second viewer that
never reads costs the run nothing and what the SDK drops for it is counted.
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


async def _advertised(ws, want: int) -> dict:
    chans: dict = {}
    t0 = time.monotonic()
    while len(chans) < want and time.monotonic() - t0 < 30:
        m = json.loads(await asyncio.wait_for(ws.recv(), 30))
        if m["op"] == "advertise":
            chans.update({c["topic"]: c for c in m["channels"]})
    return chans


async def _viewer(url: str, topics: list[str]) -> tuple[str, dict, dict]:
    """Subscribe to `topics`; return (subprotocol, advertised channels, topic -> [(t, data)])."""
    got: dict = {t: [] for t in topics}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        chans = await _advertised(ws, 9)
        subs = [{"id": i, "channelId": chans[t]["id"]} for i, t in enumerate(topics)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        while True:
            try:
                m = await asyncio.wait_for(ws.recv(), 20)
            except (TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(m, bytes) and m[0] == 1:  # Message Data: op, subscription, time
                sid, t_ns = struct.unpack_from("<IQ", m, 1)
                got[topics[sid]].append((t_ns, m[13:]))
        return ws.subprotocol, chans, got


async def _stalled(url: str) -> None:
    """A viewer that subscribes to every channel and never reads (a tiny receive buffer)."""
    host, port = re.match(r"ws://([^:]+):(\d+)", url).groups()
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, int(port)))
    async with websockets.connect(url, sock=sock, subprotocols=SUBPROTOCOLS, max_size=None,
                                  max_queue=1) as ws:  # fmt: skip
        chans = await _advertised(ws, 9)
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

    async def both():
        stall = asyncio.create_task(_stalled(url))
        try:
            return await _viewer(url, ["/truth", "/scene"])
        finally:
            stall.cancel()

    sub, chans, got = asyncio.run(both())
    out, err = proc.communicate(timeout=300)
    assert proc.returncode in (0, 1), err
    return log, json.loads(out), sub, chans, got


def test_viewer_gets_truth_and_scene_at_their_logged_rates(live_run):
    log, summary, sub, chans, got = live_run
    assert sub == "foxglove.sdk.v1"
    for topic, name in (("/truth", "hil.GroundTruth"), ("/scene", "foxglove.SceneUpdate")):
        c = chans[topic]
        assert c["encoding"] == "json" and c["schemaName"] == name
        assert c["schemaEncoding"] == "jsonschema" and json.loads(c["schema"]) == SCHEMAS[name]
    assert {"/can/frames", "/can/signals", "/controller", "/estimator", "/tf",
            "/emulator", "/events"} <= set(chans)  # fmt: skip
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
    log, summary, _, _, got = live_run
    assert summary["fell"] is False and summary["frames_lost"] == 0
    assert summary["deadline_misses"] == 0 and summary["commands_timed_out"] == 0
    live = summary["live"]
    assert live["viewers"] == 2 and live["messages_served"] >= len(got["/truth"])
    assert live["outbox_overflows"] >= 1  # the stalled viewer's outbox filled: counted...
    events = [m["message"] for _, _, m in open_log(log).decoded(["/events"])]
    assert any("live view: a viewer fell behind" in e for e in events)  # ...and in the log
    assert len(got["/truth"]) >= 2000  # the reading viewer was not held back by the other
