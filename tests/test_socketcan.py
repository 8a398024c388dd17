"""SocketCAN for real: vcan0, python-can's socketcan interface, can-utils, `hil` on vcan0.

Marked `socketcan`. They need AF_CAN and vcan0 up with mtu 72; on a host without them the suite
runs them in a user-mode Linux guest (canlink/uml.py, tests/conftest.py), or skips them. The
guest is several times slower than the host: runs are 2 s of simulated time.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import cantools
import cantools.autosar
import numpy as np
import pytest
from can.io.canutils import CanutilsLogReader

import canlink
from canlink import CommandPacket, HeartbeatPacket, SensorPacket, StatusPacket, Sync, open_bus

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(600)]

HIL = [sys.executable, "-m", "hil.cli"]
BUS = "socketcan:vcan0"
KEY = "00112233445566778899aabbccddeeff"
RUN_S = 2.0
GARBAGE_RUN_S = 2.0


def _hil(*argv: str) -> subprocess.CompletedProcess:
    """`hil ARGV...` in this process (`hil.cli.main`: the guest is slow to start interpreters);
    the nodes' processes write to the real stdout/stderr, the command's own output is returned."""
    from hil.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(argv))
    return subprocess.CompletedProcess(["hil", *argv], rc, out.getvalue(), err.getvalue())


class _Candump:
    """`candump -L vcan0` into a file while the block runs (can-utils, not our code)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self):
        self._f = open(self.path, "w")
        self.proc = subprocess.Popen(["candump", "-L", "vcan0"], stdout=self._f)
        time.sleep(0.3)  # its socket is bound before anything is sent
        return self

    def __exit__(self, *exc) -> None:
        time.sleep(0.5)  # let it drain the last frames
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self._f.close()

    def frames(self) -> list[can.Message]:
        return list(CanutilsLogReader(str(self.path)))


def _wait_frames(n: int, timeout_s: float = 120) -> None:
    """Block until `n` frames have passed on vcan0 (candump -n), i.e. a run is under way."""
    subprocess.run(["candump", "-n", str(n), "vcan0"], stdout=subprocess.DEVNULL,
                   timeout=timeout_s, check=True)  # fmt: skip


def _e2e_replay(contract: canlink.Contract, frames: list[can.Message]):
    """Feed wire frames to fresh robot and controller receivers (canlink's E2E checks)."""
    rrx, crx = contract.robot_rx(), contract.controller_rx()
    for m in frames:
        (crx if contract.by_id[m.arbitration_id].sender == "ROBOT" else rrx).feed(m)
    return rrx.stats, crx.stats


# --- bus level ---------------------------------------------------------------------------


@pytest.mark.parametrize("profile", ["fd", "classic"])
def test_round_trip_on_vcan0(profile):
    """A robot and a controller bus on vcan0 exchange a cycle both ways, bit for bit."""
    c = canlink.load_contract(profile)
    robot, ctrl = open_bus(BUS, fd=c.is_fd), open_bus(BUS, fd=c.is_fd)
    try:
        rng = np.random.default_rng(5)
        n = len(c.bus_joints)
        rtx, rrx, ctx, crx = c.robot_tx(), c.robot_rx(), c.controller_tx(), c.controller_rx()
        for k in range(8):
            sp = SensorPacket(k, rng.integers(-9000, 9000, n), rng.integers(-400, 400, 3),
                              rng.integers(-250, 250, 3), rng.integers(0, 3000, 8))  # fmt: skip
            sent = rtx.sync(k) + rtx.sensors(sp)
            if k == 0:
                sent += rtx.status(StatusPacket(k, 0, False, False, False, 1, 2, 3, 4))
            for m in sent:
                robot.send(m)
            events = []
            for m in sent:
                got = ctrl.recv(2.0)
                assert got is not None, f"cycle {k}: frame {m.arbitration_id:#x} not received"
                assert got.arbitration_id == m.arbitration_id and bytes(got.data) == m.data
                assert got.is_fd == c.is_fd and got.bitrate_switch == c.is_fd
                ev = crx.feed(got)
                if ev is not None:
                    events.append(ev)
            assert events[0] == Sync(k)
            pkt = next(e for e in events if isinstance(e, SensorPacket))
            np.testing.assert_array_equal(pkt.q_counts, sp.q_counts)
            cmd = CommandPacket(k, rng.integers(-9000, 9000, n), 0)
            back = ctx.command(cmd) + ctx.heartbeat(HeartbeatPacket(k, 1, 0, 123))
            for m in back:
                ctrl.send(m)
            got_cmd = None
            for _ in back:
                got = robot.recv(2.0)
                assert got is not None and got.is_fd == c.is_fd
                got_cmd = rrx.feed(got) or got_cmd
            assert got_cmd is not None and got_cmd.cycle == k
            np.testing.assert_array_equal(got_cmd.q_counts, cmd.q_counts)
        assert crx.stats.total_rejected == 0 and rrx.stats.total_rejected == 0
        assert crx.stats.total_lost == 0 and rrx.stats.total_lost == 0
    finally:
        robot.shutdown()
        ctrl.shutdown()


def test_python_can_socketcan_interface_with_fd_flags():
    """python-can's own socketcan interface: FDF/BRS/ESI travel; a classic socket never sees
    FD frames (the kernel's CAN_RAW_FD_FRAMES), but sees classic ones."""
    c = canlink.load_contract("fd")
    stock = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    classic = can.Bus(interface="socketcan", channel="vcan0", fd=False)
    ours = open_bus(BUS)
    try:
        (cmd,) = c.controller_tx().command(CommandPacket(41, np.arange(21) * 10 - 100, 0))
        ours.send(cmd)
        got = stock.recv(2.0)
        assert got is not None and got.is_fd and got.bitrate_switch and not got.is_extended_id
        assert got.arbitration_id == 0x100 and len(got.data) == 64 and bytes(got.data) == cmd.data
        # the stock bus sends an FD frame with ESI set; our robot receiver decodes it
        stock.send(can.Message(arbitration_id=0x100, data=cmd.data, is_fd=True,
                               bitrate_switch=True, error_state_indicator=True,
                               is_extended_id=False))  # fmt: skip
        back = ours.recv(2.0)
        assert back is not None and back.is_fd and back.bitrate_switch
        assert back.error_state_indicator
        pkt = c.robot_rx().feed(back)
        assert pkt is not None and pkt.cycle == 41
        np.testing.assert_array_equal(pkt.q_counts, np.arange(21) * 10 - 100)
        # no BRS: still FD, flag off at the receiver
        stock.send(can.Message(arbitration_id=0x123, data=bytes(range(12)), is_fd=True,
                               bitrate_switch=False, is_extended_id=False))  # fmt: skip
        nobrs = ours.recv(2.0)
        assert nobrs.is_fd and not nobrs.bitrate_switch and len(nobrs.data) == 12
        assert classic.recv(0.5) is None  # three FD frames went by, none delivered
        stock.send(can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False))
        seen = classic.recv(2.0)
        assert seen is not None and not seen.is_fd and bytes(seen.data) == b"\x01\x02"
    finally:
        for b in (stock, classic, ours):
            b.shutdown()


# --- hil run on vcan0 --------------------------------------------------------------------


@pytest.fixture(scope="module")
def fd_run(tmp_path_factory):
    """`hil run --bus socketcan:vcan0` (fd, 2 s, logged) with `candump -L vcan0` beside it."""
    d = tmp_path_factory.mktemp("fd_run")
    log = d / "run.mcap"
    with _Candump(d / "run.candump") as dump:
        res = _hil("run", "--bus", BUS, "--duration", str(RUN_S), "--json", "--log", str(log))
    return {"res": res, "dump": dump, "log": log, "dir": d}


def test_hil_run_fd_on_vcan0_stands(fd_run):
    res = fd_run["res"]
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["fell"] is False and out["profile"] == "fd" and out["mode"] == "lockstep"
    assert out["sim_time_s"] == pytest.approx(RUN_S)
    assert out["frames_lost"] == 0 and out["frames_rejected"] == 0
    assert out["commands_timed_out"] == 0
    assert out["stability_margin_min_mm"] > 20


def test_candump_of_fd_run_decodes_with_hil_dbc_and_passes_e2e(fd_run, tmp_path):
    """Every frame can-utils saw decodes with the DBC `hil dbc` writes (cantools), carries a
    valid Profile 5 CRC (cantools' own) and passes canlink's E2E checks (counters, no loss)."""
    dbc = tmp_path / "fd.dbc"
    assert _hil("dbc", "-o", str(dbc), "--profile", "fd").returncode == 0
    db = cantools.database.load_file(str(dbc))
    frames = fd_run["dump"].frames()
    n_cycles = int(RUN_S * 1000)
    counts: dict[str, int] = {}
    sync_cycles = []
    for m in frames:
        msg = db.get_message_by_frame_id(m.arbitration_id)
        assert m.is_fd and m.bitrate_switch, f"{msg.name} not sent as FD with BRS"
        assert len(m.data) == msg.length
        sig = db.decode_message(m.arbitration_id, bytes(m.data), scaling=False)
        crc = cantools.autosar.compute_profile5_crc(bytes(m.data), m.arbitration_id)
        assert sig["CRC"] == crc, f"{msg.name}: CRC {sig['CRC']:#06x}, cantools {crc:#06x}"
        counts[msg.name] = counts.get(msg.name, 0) + 1
        if msg.name == "SYNC":
            sync_cycles.append(sig["cycle"])
    assert sync_cycles == list(range(n_cycles))
    for name in ("SYNC", "JOINT_CMD", "JOINT_FB", "IMU_GYRO", "IMU_ACCEL", "FOOT_FSR"):
        assert counts[name] == n_cycles, (name, counts)
    assert counts["CTRL_HEARTBEAT"] == n_cycles and counts["ROBOT_STATUS"] == n_cycles // 10
    robot_stats, ctrl_stats = _e2e_replay(canlink.load_contract("fd"), frames)
    for st in (robot_stats, ctrl_stats):
        assert st.total_rejected == 0 and st.total_lost == 0 and st.incomplete == 0


def test_hil_export_candump_replayed_by_canplayer_is_recorded_identically(fd_run, tmp_path):
    """`hil export --format candump` of the run's log -> `canplayer` onto vcan0 ->
    `hil record --bus socketcan:vcan0` -> the same frames (ID, FD flags, bytes), in order."""
    exported = tmp_path / "run.log"
    res = _hil("export", str(fd_run["log"]), "--format", "candump", "--out", str(exported))
    assert res.returncode == 0, res.stderr
    lines = [ln for ln in exported.read_text().splitlines() if ln.startswith("(")]
    assert len(lines) > 14000
    part = tmp_path / "part.log"  # the first 200 cycles: 1420 frames
    part.write_text("\n".join(lines[:1420]) + "\n")
    rec_log = tmp_path / "rec.mcap"
    with _roomy_socket_buffers():
        _record_replay(part, rec_log)
    back = tmp_path / "rec.log"
    res = _hil("export", str(rec_log), "--format", "candump", "--out", str(back))
    assert res.returncode == 0, res.stderr

    def key(m: can.Message) -> tuple:
        return m.arbitration_id, m.is_fd, m.bitrate_switch, bytes(m.data)

    want = [key(m) for m in CanutilsLogReader(str(part))]
    got = [key(m) for m in CanutilsLogReader(str(back))]
    assert len(want) == 1420 and got == want


@contextlib.contextmanager
def _roomy_socket_buffers(size: int = 16 << 20):
    """Raise net.core.rmem_default (root only, as in the guest) while the block opens sockets:
    the slow guest's recorder may fall behind canplayer for a while, and a full socket buffer
    drops frames (the kernel counts them; python-can never sees them)."""
    path = Path("/proc/sys/net/core/rmem_default")
    try:
        old = path.read_text()
        path.write_text(str(size))
    except OSError:  # not root: keep the default
        yield
        return
    try:
        yield
    finally:
        path.write_text(old)


def _record_replay(part: Path, rec_log: Path) -> None:
    """`hil record` on vcan0 while `canplayer` replays `part`; Ctrl-C ends the recording."""
    rec = subprocess.Popen(HIL + ["record", "--bus", BUS, "--log", str(rec_log), "--quiet"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        line = _readline(rec.stderr, 120)
        assert "listening on" in line, line
        # at the log's own pace (its timestamps); -t would send all at once, faster than the
        # slow guest's receivers drain their socket buffers
        subprocess.run(["canplayer", "-I", str(part), "vcan0=can0"], timeout=120, check=True)
        _wait_idle(rec.pid)  # the recorder has drained its socket buffer
        rec.send_signal(signal.SIGINT)
        out, err = rec.communicate(timeout=120)
    finally:
        if rec.poll() is None:
            rec.kill()
    assert rec.returncode == 0, err
    assert "recorded 1420 frames" in out, out


def _wait_idle(pid: int, window_s: float = 1.5, max_s: float = 120.0) -> None:
    """Wait until process `pid` used (almost) no CPU for `window_s`: nothing left to read."""
    tick = os.sysconf("SC_CLK_TCK")

    def cpu_ticks() -> int:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])  # utime + stime

    end = time.monotonic() + max_s
    last = cpu_ticks()
    while time.monotonic() < end:
        time.sleep(window_s)
        now = cpu_ticks()
        if now - last < 0.05 * tick:
            return
        last = now


def _readline(stream, timeout_s: float) -> str:
    """One line from a pipe, or '' after timeout_s (the reader thread is left to the EOF)."""
    box: list[str] = []
    t = threading.Thread(target=lambda: box.append(stream.readline()), daemon=True)
    t.start()
    t.join(timeout_s)
    return box[0] if box else ""


def test_hil_run_classic_on_vcan0_stands(tmp_path):
    """The classic profile on vcan0: the robot stands; every frame on the wire is a classic
    frame (no FDF) of at most 8 bytes that decodes with the classic DBC and passes E2E."""
    with _Candump(tmp_path / "classic.candump") as dump:
        # the classic profile's default ramp: roll only (its frontal controller balances roll)
        res = _hil("run", "--bus", BUS, "--profile", "classic", "--duration", str(RUN_S),
                   "--json", "--no-log")  # fmt: skip
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["fell"] is False and out["profile"] == "classic"
    assert out["frames_lost"] == 0 and out["frames_rejected"] == 0
    assert out["commands_timed_out"] == 0
    c = canlink.load_contract("classic")
    frames = dump.frames()
    assert frames and all(not m.is_fd and len(m.data) <= 8 for m in frames)
    syncs = [m for m in frames if m.arbitration_id == 0x080]
    assert len(syncs) == int(RUN_S / c.cycle_s)
    for m in frames:
        c.db.decode_message(m.arbitration_id, bytes(m.data))
    robot_stats, ctrl_stats = _e2e_replay(c, frames)
    for st in (robot_stats, ctrl_stats):
        assert st.total_rejected == 0 and st.total_lost == 0 and st.incomplete == 0


# --- bad frames and a bus going down --------------------------------------------------------


def _forged_joint_cmd(db: cantools.database.Database, counter: int, cycle: int) -> bytes:
    """A JOINT_CMD an attacker who knows the DBC and the E2E scheme can build: valid CRC,
    every joint at +5 deg, but no key (the MAC is zero)."""
    msg = db.get_message_by_name("JOINT_CMD")
    sig = {s.name: 0 for s in msg.signals}
    sig.update(CNT=counter, cycle=cycle)
    sig.update({s.name: 1045 for s in msg.signals if s.name.startswith("q_")})
    data = bytearray(msg.encode(sig, scaling=False, padding=True))
    crc = cantools.autosar.compute_profile5_crc(bytes(data), msg.frame_id)
    data[0:2] = crc.to_bytes(2, "little")
    return bytes(data)


def test_garbage_and_forged_frames_during_a_secoc_run(tmp_path):
    """cansend injects garbage and forged commands into a run with SecOC on: the robot stands,
    every bad frame is counted by reason at the receiver it reaches, and SecOC rejects every
    forged command (a valid E2E CRC is not enough)."""
    from hil.runner import RunConfig, run

    db = cantools.database.load_file(str(canlink.dbc_path("fd")))
    out_dir = tmp_path / "run"
    out_dir.mkdir()
    box: dict = {}

    def target() -> None:
        try:
            box["out"] = run(RunConfig(bus=BUS, duration_s=GARBAGE_RUN_S, secoc_key=KEY),
                             show_progress=False, out_dir=str(out_dir))  # fmt: skip
        except Exception as exc:  # reported by the assertion below
            box["error"] = exc

    th = threading.Thread(target=target)
    th.start()
    n = 4
    frames = []
    for i in range(n):
        frames += [
            "5A5#DEADBEEF00112233",  # unknown ID: both receivers, unknown_id
            "100##1" + "AB" * 12,  # JOINT_CMD of 12 bytes (DBC: 64): robot, bad_length
            "100##1" + "00" * 64,  # JOINT_CMD, CRC wrong: robot, corrupted
            "210##1" + "11" * 16,  # IMU_GYRO, CRC wrong: controller, corrupted
            "100##1" + _forged_joint_cmd(db, (17 * i) & 0xFF, 300 + i).hex().upper(),
        ]
    try:
        _wait_frames(300)  # the run is under way
        t0 = time.monotonic()
        for f in frames:
            subprocess.run(["cansend", "vcan0", f], check=True, timeout=30)
            time.sleep(0.02)  # paced: a burst of process starts starves the slow guest's nodes
        injected_while_running = th.is_alive()
        inject_s = time.monotonic() - t0
    finally:
        th.join(600)
    assert "error" not in box, box.get("error")
    assert injected_while_running, f"the run ended before the injection ({inject_s:.1f} s)"
    out = box["out"]
    assert out["fell"] is False and out["sim_time_s"] == pytest.approx(GARBAGE_RUN_S)
    assert out["frames_rejected"] > 0
    emu = json.loads((out_dir / "emulator.json").read_text())
    ctrl = json.loads((out_dir / "controller.json").read_text())
    by = emu["frames_rejected_by_reason"]
    assert (by["unknown_id"], by["bad_length"], by["corrupted"]) == (n, n, n), by
    assert emu["secoc"]["secoc_unauthenticated"] == n, emu["secoc"]
    diag = {k: emu[k] for k in ("commands_accepted", "commands_late", "commands_timed_out")}
    # every command the robot applied passed SecOC, and no genuine one was refused
    assert emu["secoc"]["accepted"] >= emu["commands_accepted"] > 0, diag
    assert emu["secoc"]["secoc_replayed"] == emu["secoc"]["secoc_stale"] == 0, emu["secoc"]
    cby = ctrl["frames_rejected_by_reason"]
    assert (cby["unknown_id"], cby["corrupted"]) == (n, n), cby  # the 0x5A5 and gyro frames
    assert out["frames_rejected"] == emu["frames_rejected"] + ctrl["frames_rejected"] >= 5 * n


def test_vcan0_going_down_mid_run_is_one_line_error_and_the_log_reads(tmp_path):
    """`ip link set vcan0 down` during `hil run`: exit 2 with one line, no traceback, no hang,
    and the log up to then is read by `hil analyze`."""
    log = tmp_path / "down.mcap"
    proc = subprocess.Popen(
        HIL + ["run", "--bus", BUS, "--duration", "3", "--json", "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        _wait_frames(1500)
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True, timeout=30)
        t_down = time.monotonic()
        out, err = proc.communicate(timeout=120)
        stop_s = time.monotonic() - t_down
    finally:
        if proc.poll() is None:
            proc.kill()
        subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True, timeout=30)
    assert proc.returncode == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("hil run: error: bus socketcan:vcan0 failed at"), lines[0]
    assert "Network is down" in lines[0] and str(log) in lines[0], lines[0]
    assert stop_s < 60, f"took {stop_s:.0f} s to stop"
    res = _hil("analyze", str(log), "--no-plots", "--json", "--out", str(tmp_path / "rep"))
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert 0 < summary["sim_time_s"] < 3 and summary["fell"] is False
    # vcan0 is back (mtu 72): later users of the bus see a working FD interface
    assert Path("/sys/class/net/vcan0/mtu").read_text().strip() == "72"
    assert os.path.exists("/sys/class/net/vcan0")
