"""`hil replay`: put logged robot frames back on a bus, or re-run the controller offline."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import deque

from hil.errors import UserError

EXAMPLES = """examples:
  hil replay logs/run.mcap --bus udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@43200
  hil replay logs/run.mcap --bus socketcan:vcan0 --speed 2     # twice as fast
  hil replay logs/run.mcap --check-controller                  # regression check, exit 1 on diff

--bus sends the ROBOT frames (by the log's DBC) with their original wall-clock spacing, like
python-can's player, to drive an external controller from a recording.
--check-controller feeds the logged robot frames through the current controller in-process
(ControllerNode on an in-memory python-can bus, the configuration from the log's attachments)
and compares every JOINT_CMD frame it sends with the logged one, bit for bit.

exit status: 0 replayed / no difference, 1 commands differ, 2 bad input.
"""


def register(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="replay logged robot frames on a bus, or check the controller against a log",
        description="Replay an MCAP log's ROBOT frames onto a bus with their original timing, "
        "or re-run the controller offline on them and compare its commands bit for bit.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", nargs="+", metavar="LOG", help="MCAP file(s); rolled-over parts in order")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--bus", metavar="SPEC", help="bus to replay the ROBOT frames on")
    g.add_argument(
        "--check-controller", action="store_true", help="re-run the controller offline and diff"
    )
    p.add_argument("--speed", type=float, default=1.0, help="--bus: time factor (default 1)")
    p.add_argument("--max-diffs", type=int, default=10, help="differences to print (default 10)")
    p.add_argument("--json", action="store_true", help="--check-controller: JSON report")
    p.set_defaults(func=run)


def _contract(reader):
    from hil.analysis.metrics import _contract as contract_of

    return contract_of(reader.preload())


def replay_bus(reader, spec: str, speed: float) -> int:
    """Send the ROBOT frames with their logged spacing; return the count."""
    import canlink
    from hil.commands.export import iter_can_messages

    if not (speed > 0):
        raise UserError(f"--speed {speed!r}: accepted is a positive factor")
    contract = _contract(reader)
    canlink.open_bus_check(spec)
    bus = canlink.open_bus(spec, fd=contract.is_fd)
    n = 0
    t_log0 = t_wall0 = None
    try:
        for msg in iter_can_messages(reader, sender="ROBOT"):
            if t_log0 is None:
                t_log0, t_wall0 = msg.timestamp, time.perf_counter()
            due = t_wall0 + (msg.timestamp - t_log0) / speed
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            msg.is_rx = False
            bus.send(msg)
            n += 1
    finally:
        bus.shutdown()
    return n


class _LogBus:
    """In-memory python-can bus for the offline controller: recv() yields the logged frames,
    send() collects what the controller answers (never on any real bus).

    As the lockstep robot that logged them, it puts out the next SYNC only after an answer
    (or once the controller waits for it): a poll (``timeout=0``) before then finds the bus
    empty, so a controller that skips a backlog (ControllerNode._newest) sees none."""

    def __init__(self, frames, sync_id: int) -> None:
        import can

        self._can = can
        self._frames = frames
        self._next = None
        self._sync_id = sync_id
        self._answered = True
        self.sent: list = []
        self.channel_info = "hil-replay"

    def recv(self, timeout=None):
        if self._next is None:
            self._next = next(self._frames, None)
        msg = self._next
        if msg is None:
            return None
        if msg.arbitration_id == self._sync_id:
            if not self._answered and timeout == 0.0:
                return None
            self._answered = False
        self._next = None
        return msg

    def send(self, msg, timeout=None) -> None:
        self._answered = True
        self.sent.append(msg)

    def shutdown(self) -> None:
        pass


#: Cycles of frames held until their truth is read (a chunk of <= 4 MiB holds ~2500 cycles).
PENDING_CYCLES = 20_000


def _robot_frames(reader, contract, truth: dict, oracle: bool):
    """Logged ROBOT frames as python-can Messages; with `oracle`, truth[cycle] is filled
    before the frames of that cycle are handed out."""
    import can

    senders = {s.frame_id: s.sender for s in contract.specs.values()}
    pending: deque = deque()
    topics = ["/can/frames", "/truth"] if oracle else ["/can/frames"]
    for topic, _, m in reader.decoded(topics):
        if topic == "/truth":
            truth[m["cycle"]] = (m["ramp_roll_rad"], m["ramp_pitch_rad"])
            while pending and (pending[0][0] <= m["cycle"]):
                yield from pending.popleft()[1]
            continue
        msgs = [
            can.Message(
                timestamp=(m["t_wall_ns"] + 1000 * f["t_us"]) * 1e-9,
                arbitration_id=f["id"],
                is_extended_id=False,
                data=bytes.fromhex(f["data"]),
                is_fd=f["fd"],
                bitrate_switch=f["brs"],
            )
            for f in m["frames"]
            if senders.get(f["id"]) == "ROBOT"
        ]
        if oracle:  # a chunk holds its /can/frames before its /truth (grouped by channel)
            pending.append((m["cycle"], msgs))
            while len(pending) > PENDING_CYCLES:
                yield from pending.popleft()[1]
        else:
            yield from msgs
    while pending:
        yield from pending.popleft()[1]


def offline_commands(reader, contract, cfg: dict) -> list:
    """Run the current controller on the logged robot frames; return its command frames."""
    from controller.law import LawConfig
    from controller.node import ControllerConfig, ControllerNode
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

    urdf = reader.attachments.get("robot.urdf")
    path = HOAP3_URDF
    tmp = None
    if urdf is not None:
        tmp = tempfile.NamedTemporaryFile("wb", suffix=".urdf", delete=False)
        tmp.write(urdf)
        tmp.close()
        path = tmp.name
    variant = cfg.get("controller", "sesc-kf")
    oracle = variant == "sesc-oracle"
    truth: dict = {}
    law = cfg.get("law") or None
    bus = _LogBus(
        _robot_frames(reader, contract, truth, oracle), contract.groups["sync"][0].frame_id
    )
    try:
        node = ControllerNode(
            ControllerConfig(
                urdf_path=path,
                bus="virtual:hil-replay",
                profile=contract.profile,
                variant=variant,
                law=LawConfig(**law) if law else None,
                idle_timeout_s=0.0,
                fixed_posture_rad=dict(DEFAULT_POSTURE_RAD),
            ),
            bus=bus,
            slope_source=(lambda k: truth.pop(k, None)) if oracle else None,
        )
        node.run()
    finally:
        if tmp is not None:
            os.unlink(tmp.name)
    cmd_ids = {s.frame_id for s in contract.groups["command"]}
    return [m for m in bus.sent if m.arbitration_id in cmd_ids]


def logged_commands(reader, contract) -> list[tuple[int, int, bytes]]:
    """(cycle group, id, payload) of the logged CONTROLLER command frames, in order."""
    cmd_ids = {s.frame_id for s in contract.groups["command"]}
    out = []
    for _, _, m in reader.decoded(["/can/frames"]):
        for f in m["frames"]:
            if f["id"] in cmd_ids:
                out.append((m["cycle"], f["id"], bytes.fromhex(f["data"])))
    return out


def check_controller(reader, max_diffs: int = 10, config_override: dict | None = None) -> dict:
    """Compare the logged commands with the current controller's; return a report dict.

    config_override: keys replacing the logged run configuration (e.g. {"law": {...}})."""
    contract = _contract(reader)
    cfg = {}
    if "config.json" in reader.attachments:
        cfg = json.loads(reader.attachments["config.json"])
    cfg.update(config_override or {})
    logged = logged_commands(reader, contract)
    got = offline_commands(reader, contract, cfg)
    names = {s.frame_id: s.name for s in contract.specs.values()}
    diffs = []
    for i in range(max(len(logged), len(got))):
        a = logged[i] if i < len(logged) else None
        b = got[i] if i < len(got) else None
        if a is not None and b is not None and a[1] == b.arbitration_id and a[2] == bytes(b.data):
            continue
        d = {"index": i}
        if a is not None:
            d.update(cycle=a[0], message=names.get(a[1], hex(a[1])), logged=a[2].hex())
        if b is not None:
            d.update(message=names.get(b.arbitration_id, hex(b.arbitration_id)))
            d["now"] = bytes(b.data).hex()
        if a is not None and b is not None:
            d["signals"] = _changed(contract, a[1], a[2], bytes(b.data))
        diffs.append(d)
    return {
        "logged_commands": len(logged),
        "replayed_commands": len(got),
        "differences": len(diffs),
        "first": diffs[:max_diffs],
        "controller": cfg.get("controller", "sesc-kf"),
    }


def _changed(contract, fid: int, a: bytes, b: bytes) -> list[str]:
    try:
        m = contract.db.get_message_by_frame_id(fid)
        da, db = m.decode(a, decode_choices=False), m.decode(b, decode_choices=False)
    except Exception:  # a frame that does not even decode: report the bytes only
        return []
    return [k for k in da if da[k] != db.get(k)]


def run(args) -> int:
    from hil.analysis import open_log

    reader = open_log(args.log)
    if args.bus:
        n = replay_bus(reader, args.bus, args.speed)
        print(f"replayed {n} ROBOT frames on {args.bus}")
        return 0
    if args.max_diffs < 0:
        raise UserError(f"--max-diffs {args.max_diffs}: accepted is >= 0")
    rep = check_controller(reader, args.max_diffs)
    for rec in reader.recovery:
        if not rec.complete:
            print(f"hil replay: recovery: {rec.line()}", file=sys.stderr)
    if args.json:
        print(json.dumps(rep))
    else:
        print(
            f"controller {rep['controller']}: {rep['logged_commands']} logged commands, "
            f"{rep['replayed_commands']} replayed, {rep['differences']} differ"
        )
        for d in rep["first"]:
            print(
                f"  #{d['index']} cycle {d.get('cycle')} {d.get('message')}: "
                f"signals {','.join(d.get('signals', [])) or '?'}\n"
                f"    logged {d.get('logged')}\n    now    {d.get('now')}"
            )
    return 1 if rep["differences"] else 0
