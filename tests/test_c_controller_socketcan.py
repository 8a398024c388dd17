"""examples/c_controller on SocketCAN for real: vcan0 in a user-mode Linux guest, against
`hil emulate --bus socketcan:vcan0 --lockstep`, with can-utils beside it.

Marked `socketcan`: where the kernel has no AF_CAN the suite runs these in the guest that runs
tests/test_socketcan.py (one boot for all, tests/conftest.py). The binary is built with make
(tests/test_c_controller.py builds it on the host first; here make finds it up to date).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import can
import cantools
import cantools.autosar
import pytest
from test_c_controller_util import (
    BUILD,
    c_compiler,
    c_replay,
    make,
    no_compiler_reason,
)
from test_soak_external import EXT_PLAN
from test_socketcan import (
    _Candump,
    _hil,
    _readline,
    _roomy_socket_buffers,
    _wait_frames,
    _wait_idle,
)

import canlink

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(600)]

HIL = [sys.executable, "-m", "hil.cli"]
BUS = "socketcan:vcan0"
RAMP = "sine:roll_amp=0,pitch_amp=12,period=8"  # +-12 deg pitching, 9.4 deg/s at the peaks
STAND_S = 4.5  # the +12 deg peak at 2 s and the fastest pitching (9.4 deg/s) at 0 and 4 s
FALL_S = 3.0
BAD_S = 3.0
N_BAD = 3  # frames of each kind injected


@pytest.fixture(scope="module")
def ctl_bin() -> Path:
    if c_compiler() is None:
        pytest.skip(no_compiler_reason())
    res = make("all")
    assert res.returncode == 0, res.stdout + res.stderr
    return BUILD / "hoap3_ctl"


class _Ctl:
    """hoap3_ctl running in the background; .result() waits for its exit and JSON line."""

    def __init__(self, binary: Path, *args: str) -> None:
        # the default --idle-timeout (2 s) outlasts the robot's lockstep timeout (1 s)
        self.proc = subprocess.Popen([str(binary), "--bus", BUS, *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)  # fmt: skip
        line = _readline(self.proc.stderr, 30)
        assert "listening on vcan0" in line, line

    def result(self, timeout_s: float = 120) -> tuple[int, dict, str]:
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        lines = out.splitlines()
        assert len(lines) == 1, out
        return self.proc.returncode, json.loads(lines[0]), err


def _emulate(duration_s: float, *args: str) -> dict:
    res = _hil("emulate", "--bus", BUS, "--lockstep", "--duration", str(duration_s), "--json",
               "--no-log", *args)  # fmt: skip
    return json.loads(res.stdout)


def _commands(frames: list[can.Message]) -> list[bytes]:
    return [bytes(m.data) for m in frames if m.arbitration_id == 0x100]


def _record(log: Path) -> subprocess.Popen:
    rec = subprocess.Popen(HIL + ["record", "--bus", BUS, "--log", str(log), "--quiet"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    line = _readline(rec.stderr, 120)
    assert "listening on" in line, line
    return rec


def _stop(rec: subprocess.Popen) -> str:
    _wait_idle(rec.pid)  # it has drained its socket buffer
    rec.send_signal(signal.SIGINT)
    out, err = rec.communicate(timeout=120)
    assert rec.returncode == 0, err
    return out


# --- the robot stands with the feedback, falls without ----------------------------------------


@pytest.fixture(scope="module")
def stand_run(ctl_bin, tmp_path_factory):
    """hoap3_ctl against `hil emulate` on the pitching ramp for STAND_S, with candump and
    `hil record` on the bus."""
    d = tmp_path_factory.mktemp("c_stand")
    log = d / "rec.mcap"
    with _roomy_socket_buffers(), _Candump(d / "run.candump") as dump:
        rec = _record(log)
        try:
            ctl = _Ctl(ctl_bin)
            emu = _emulate(STAND_S, "--ramp", RAMP)
            rc, out, err = ctl.result()
        finally:
            rec_out = _stop(rec)
    return {"emu": emu, "rc": rc, "ctl": out, "err": err, "frames": dump.frames(), "log": log,
            "rec_out": rec_out, "dir": d}  # fmt: skip


def test_the_c_controller_keeps_the_robot_standing_on_a_pitching_ramp(stand_run):
    emu, out = stand_run["emu"], stand_run["ctl"]
    n = int(STAND_S * 1000)
    assert emu["fell"] is False and emu["sim_time_s"] == pytest.approx(STAND_S)
    assert emu["frames_rejected"] == 0 and emu["frames_lost"] == 0
    assert emu["commands_accepted"] >= n - 1 and emu["commands_timed_out"] == 0
    assert emu["commands_late"] == 0 and emu["commands_clamped"] == 0
    assert stand_run["rc"] == 0 and out["end"] == "robot quiet", stand_run["err"]
    assert out["cycles"] == out["syncs"] == n and out["late"] == 0
    assert out["frames_rejected"] == 0 and out["frames_lost"] == 0
    assert out["stale"] == out["incomplete"] == out["own_echo_ignored"] == 0
    assert out["robot_status"]["fell"] is False and out["robot_status"]["frames_rejected"] == 0


def test_posture_hold_alone_falls_on_the_same_ramp(ctl_bin):
    """The same binary with its feedback gains at 0 (--no-feedback): the robot falls."""
    ctl = _Ctl(ctl_bin, "--no-feedback")
    emu = _emulate(FALL_S, "--ramp", RAMP)
    rc, out, err = ctl.result()
    assert emu["fell"] is True and 1.0 < emu["fell_at_s"] < FALL_S
    assert rc == 0 and out["feedback"] is False, err
    assert out["gains"]["kp_pitch"] == out["gains"]["kp_roll"] == 0
    assert emu["frames_rejected"] == 0 and out["frames_rejected"] == 0
    assert out["cycles"] == int(FALL_S * 1000) and out["late"] == 0


def test_candump_of_the_run_decodes_with_cantools_and_passes_e2e(stand_run):
    """Every frame can-utils saw decodes with the DBC the build wrote (`hil dbc`), carries
    cantools' Profile 5 CRC, is FD with BRS; canlink's receivers reject none, lose none; and
    the C controller's commands are those of its logic run offline on the same frames."""
    db = cantools.database.load_file(str(BUILD / "hoap3_fd.dbc"))
    frames = stand_run["frames"]
    n = int(STAND_S * 1000)
    counts: dict[str, int] = {}
    cycles: list[int] = []
    for m in frames:
        msg = db.get_message_by_frame_id(m.arbitration_id)
        assert m.is_fd and m.bitrate_switch and len(m.data) == msg.length, msg.name
        sig = db.decode_message(m.arbitration_id, bytes(m.data), scaling=False)
        crc = cantools.autosar.compute_profile5_crc(bytes(m.data), m.arbitration_id)
        assert sig["CRC"] == crc, msg.name
        counts[msg.name] = counts.get(msg.name, 0) + 1
        if msg.name == "JOINT_CMD":
            cycles.append(sig["cycle"])
            assert sig["flags"] == 0 and sig["secoc_mac_lo"] == sig["secoc_mac_hi"] == 0
    for name in ("SYNC", "JOINT_FB", "IMU_GYRO", "IMU_ACCEL", "FOOT_FSR", "JOINT_CMD",
                 "CTRL_HEARTBEAT"):  # fmt: skip
        assert counts[name] == n, (name, counts)
    assert counts["ROBOT_STATUS"] == n // 10 and cycles == list(range(n))
    c = canlink.load_contract("fd")
    rrx, crx = c.robot_rx(), c.controller_rx()
    for m in frames:
        (crx if c.by_id[m.arbitration_id].sender == "ROBOT" else rrx).feed(m)
    for st in (rrx.stats, crx.stats):
        assert st.total_rejected == 0 and st.total_lost == 0 and st.incomplete == 0
    sent, _, _ = c_replay(frames, "fd")
    assert _commands(sent) == _commands(frames)


def test_hil_record_of_the_bus_opens_in_hil_analyze_with_the_controllers_commands(stand_run):
    from hil.analysis import open_log

    n = int(STAND_S * 1000)
    assert f"recorded {len(stand_run['frames'])} frames" in stand_run["rec_out"]
    rep = stand_run["dir"] / "report"
    res = _hil("analyze", str(stand_run["log"]), "--no-plots", "--json", "--out", str(rep))
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["fell"] is False and s["sim_time_s"] == pytest.approx(STAND_S, abs=0.02)
    assert s["frames_rejected"] == 0 and s["frames_lost"] == 0 and s["commands_late"] == 0
    # the heartbeats' compute times of the C controller, as analyze reads them
    assert s["cycle_time_p99_us"] is not None and s["cycle_time_p99_us"] > 0
    logged = [bytes.fromhex(f["data"]) for _, _, m in open_log(stand_run["log"]).decoded(
        ["/can/frames"]) for f in m["frames"] if f["id"] == 0x100]  # fmt: skip
    assert len(logged) == n and logged == _commands(stand_run["frames"])


# --- bad input while it runs ---------------------------------------------------------------


def _latest(bus: can.BusABC) -> can.Message:
    """The newest frame queued on `bus` (drains the queue; waits if it is empty)."""
    last = None
    while (m := bus.recv(0.0)) is not None:
        last = m
    return last if last is not None else bus.recv(10.0)


def _crc_ok(data: bytes) -> bool:
    return cantools.autosar.compute_profile5_crc(data, 0x210) == data[0] | (data[1] << 8)


def _gyro_frame(db, cnt: int, cycle: int, good_crc: bool) -> bytes:
    """IMU_GYRO of `cycle` at the sensor's full range (100 deg/s on every axis: a command
    computed from it would differ)."""
    msg = db.get_message_by_name("IMU_GYRO")
    data = bytearray(msg.encode({"CRC": 0, "CNT": cnt, "cycle": cycle, "gyro_x": 505,
                                 "gyro_y": 505, "gyro_z": -505}, scaling=False))  # fmt: skip
    crc = cantools.autosar.compute_profile5_crc(bytes(data), msg.frame_id)
    if not good_crc:
        crc ^= 0x5A5A
    data[0:2] = crc.to_bytes(2, "little")
    return bytes(data)


def test_garbage_wrong_crc_and_stale_counters_are_rejected_counted_and_never_used(
    ctl_bin, tmp_path
):
    """While it runs, cansend injects N_BAD each of: an unknown ID, a JOINT_FB of the wrong
    length, an IMU_GYRO with a wrong CRC and one with a valid CRC but a stale counter (one
    behind the last genuine one; full-scale rates). The C controller counts each under its
    reason (as canlink's receiver does on the capture), the robot stands, and every command
    it sent is what its logic computes from the capture without the injected frames."""
    db = cantools.database.load_file(str(BUILD / "hoap3_fd.dbc"))
    box: dict = {}
    injected: list[tuple[int, bytes]] = []
    # roomy socket buffers: candump in the slow guest must not drop a frame of the capture
    with _roomy_socket_buffers(), _Candump(tmp_path / "bad.candump") as dump:
        ctl = _Ctl(ctl_bin)
        th = threading.Thread(target=lambda: box.update(emu=_emulate(BAD_S, "--ramp", RAMP)))
        th.start()
        # the IMU_GYRO frames on vcan0, on a socket of this process (python-can)
        watch = can.Bus(interface="socketcan", channel="vcan0", fd=True,
                        can_filters=[{"can_id": 0x210, "can_mask": 0x7FF}])  # fmt: skip
        try:
            _wait_frames(2000)  # about 300 cycles in
            for _ in range(N_BAD):
                last = _latest(watch)  # the stale one is one behind it, sent right away
                cnt, cycle = last.data[2], int.from_bytes(last.data[3:7], "little")
                stale = _gyro_frame(db, (cnt - 1) & 0xFF, cycle, good_crc=True)
                bad_crc = _gyro_frame(db, (cnt + 1) & 0xFF, cycle + 1, good_crc=False)
                for ident, data, fd in ((0x210, stale, True), (0x210, bad_crc, True),
                                        (0x5A5, b"\xde\xad\xbe\xef", False),
                                        (0x200, bytes(range(32)), True)):  # fmt: skip
                    sep = "##1" if fd else "#"
                    subprocess.run(["cansend", "vcan0", f"{ident:03X}{sep}{data.hex()}"],
                                   check=True, timeout=30)  # fmt: skip
                    injected.append((ident, data))
            running = th.is_alive()
        finally:
            watch.shutdown()
            th.join(600)
        rc, out, err = ctl.result()
    assert running, "the run ended before the injection"
    frames = dump.frames()
    # the precondition: each stale frame was behind the last genuine IMU_GYRO before it on the
    # bus, by less than 128 (an 8-bit counter further behind looks ahead: Profile 5's design)
    bad = set(injected)
    genuine_cnt = None
    for m in frames:
        if m.arbitration_id != 0x210:
            continue
        if (0x210, bytes(m.data)) not in bad:
            genuine_cnt = m.data[2]
        elif _crc_ok(bytes(m.data)):
            behind = (genuine_cnt - m.data[2]) & 0xFF
            assert 1 <= behind < 128, f"the injection lagged the bus by {behind} frames"
    emu = box["emu"]
    diag = {k: emu[k] for k in ("fell", "fell_at_s", "commands_timed_out", "commands_late",
                                "frames_rejected_by_reason", "commands_accepted")}  # fmt: skip
    assert emu["fell"] is False and emu["frames_rejected"] == N_BAD, (diag, out)
    assert emu["frames_rejected_by_reason"]["unknown_id"] == N_BAD
    assert rc == 0, err
    want = {"unknown_id": N_BAD, "bad_length": N_BAD, "corrupted": N_BAD, "repeated": 0,
            "reordered": N_BAD}  # fmt: skip
    assert out["rejected"] == want and out["frames_rejected"] == 4 * N_BAD
    crx = canlink.load_contract("fd").controller_rx()
    for m in frames:
        crx.feed(m)
    ref = crx.stats.totals()
    assert {k: ref[k] for k in want} == want, ref
    assert ref["stale"] == ref["incomplete"] == ref["lost"] == 0, ref
    assert out["cycles"] == int(BAD_S * 1000) and out["late"] == 0
    # nothing commanded from them: the commands are those of the capture without them
    clean = [m for m in frames if (m.arbitration_id, bytes(m.data)) not in bad]
    assert len(frames) - len(clean) == 4 * N_BAD
    sent, counters, _ = c_replay(clean, "fd")
    assert counters["frames_rejected"] == 0
    assert _commands(sent) == _commands(frames)


# --- classic CAN, a restart, the bus and its errors -----------------------------------------


def test_classic_profile_and_a_restarted_controller_rejoins_the_running_robot(ctl_bin, tmp_path):
    """--profile classic (8-byte frames, 2 ms) on the classic default ramp (roll +-15 deg).
    Half way, SIGTERM stops the controller (its JSON, exit 0) and a new one takes over from
    the next SYNC, its E2E counters from 0: the robot stands through it."""
    c = canlink.load_contract("classic")
    n = int(2.0 / c.cycle_s)
    box: dict = {}
    with _roomy_socket_buffers(), _Candump(tmp_path / "classic.candump") as dump:
        first = _Ctl(ctl_bin, "--profile", "classic")
        th = threading.Thread(target=lambda: box.update(emu=_emulate(2.0, "--profile", "classic")))
        th.start()
        subprocess.run(["candump", "-n", "3000", "vcan0"], stdout=subprocess.DEVNULL,
                       timeout=120, check=True)  # fmt: skip
        first.proc.send_signal(signal.SIGTERM)
        rc1, out1, err1 = first.result()
        second = _Ctl(ctl_bin, "--profile", "classic")
        th.join(600)
        rc2, out2, err2 = second.result()
    emu = box["emu"]
    assert emu["fell"] is False and emu["cycles"] == n
    assert rc1 == 0 and out1["end"] == "SIGTERM" and out1["profile"] == "classic", err1
    assert rc2 == 0 and out2["end"] == "robot quiet", err2
    assert 0 < out1["cycles"] < n and out2["cycles"] > 0
    assert out1["cycles"] + out2["cycles"] >= n - 10
    assert out1["frames_rejected"] == out2["frames_rejected"] == 0
    # the robot drops at most the first frame of each controller ID after the restart
    assert emu["frames_rejected"] <= 4 and emu["commands_timed_out"] <= 10
    frames = dump.frames()
    assert frames and all(not m.is_fd and len(m.data) <= 8 for m in frames)
    db = cantools.database.load_file(str(BUILD / "hoap3_classic.dbc"))
    for m in frames:
        db.decode_message(m.arbitration_id, bytes(m.data))


def test_bus_errors_are_one_line_and_a_signal_ends_it_cleanly(ctl_bin):
    """No such interface, an FD profile on a classic (mtu 16) interface: exit 2, one line.
    No robot: --connect-timeout gives exit 1 and the JSON; SIGINT gives exit 0 and the JSON.
    The interface going down under it: exit 1, one line, the JSON names the error."""

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([str(ctl_bin), *args], capture_output=True, text=True, timeout=60)

    res = run("--bus", "vcan9")
    assert res.returncode == 2 and res.stdout == "" and len(res.stderr.splitlines()) == 1
    assert "--bus vcan9: no such interface" in res.stderr
    subprocess.run(["ip", "link", "add", "dev", "vcan1", "type", "vcan"], check=True)
    subprocess.run(["ip", "link", "set", "vcan1", "mtu", "16"], check=True)  # classic CAN only
    subprocess.run(["ip", "link", "set", "up", "vcan1"], check=True)
    try:
        res = run("--bus", "socketcan:vcan1")
        assert res.returncode == 2 and len(res.stderr.splitlines()) == 1
        assert "mtu 16, CAN FD (profile fd) needs 72" in res.stderr
        res = run("--bus", "vcan1", "--profile", "classic", "--connect-timeout", "0.3")
        assert res.returncode == 1 and json.loads(res.stdout)["end"] == "no robot", res.stderr
        p = subprocess.Popen([str(ctl_bin), "--bus", "vcan1", "--profile", "classic"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        assert "listening on vcan1" in _readline(p.stderr, 30)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=30)
        got = json.loads(out)
        assert p.returncode == 0 and got["end"] == "SIGINT" and got["cycles"] == 0
        p = subprocess.Popen([str(ctl_bin), "--bus", "vcan1", "--profile", "classic"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        assert "listening on vcan1" in _readline(p.stderr, 30)
        subprocess.run(["ip", "link", "set", "vcan1", "down"], check=True)
        out, err = p.communicate(timeout=30)
        assert p.returncode == 1 and len(err.splitlines()) == 1, err
        assert "bus vcan1 failed" in err and "Network is down" in err
        assert "Network is down" in json.loads(out)["bus_error"]
    finally:
        subprocess.run(["ip", "link", "del", "dev", "vcan1"], check=False)


# --- soaked through `hil soak --controller-cmd` on vcan0 -----------------------------------------

# the plan of tests/test_soak_external.py (its Python twin passes it); the slow guest gets
# more wall time before a stall counts
SOAK_PLAN = EXT_PLAN.replace("stall_s = 120.0", "stall_s = 300.0")


def test_the_c_controller_is_soaked_with_bus_faults_and_a_kill(ctl_bin, tmp_path):
    """The C binary as the soak's controller node on vcan0: killed and started again by the
    soak, its transmitter's faults applied where the robot receives its frames; judged from
    the robot's side like ours (issue 21, "Soak your own controller")."""
    plan = tmp_path / "c.toml"
    plan.write_text(SOAK_PLAN)
    res = subprocess.run(
        HIL + ["soak", "--bus", BUS, "--duration", "7.5", "--faults", str(plan), "--ramp",
               "sine:roll_amp=0,pitch_amp=12,period=20,ramp_in=2", "--no-log", "--json",
               "--controller-cmd", f"{ctl_bin} --bus {{bus}}"],
        capture_output=True, text=True, timeout=580,
    )  # fmt: skip
    rep = json.loads(res.stdout.strip().splitlines()[-1])
    assert rep["controller"] == "external", rep
    assert rep["passed"], ({k: v for k, v in rep["criteria"].items() if not v["passed"]},
                           [e for e in rep["episodes"] if not e["ok"]])  # fmt: skip
    assert res.returncode == 0
    inj = rep["counters"]
    assert inj["controller"]["dropped"] + inj["controller"]["corrupted"] > 0
    assert rep["reconciliation"]["ok"], rep["reconciliation"]
    (kill,) = [e for e in rep["episodes"] if e["fault"] == "kill"]
    assert kill["ok"] and kill["detected"], kill
    # the restarted binary's JSON line of counters (the killed one's never came)
    lines = [ln for ln in rep["controller_output"] if ln.startswith("{")]
    last = json.loads(lines[-1])
    assert 1800 < last["cycles"] < 3000, last  # it ran from 5.1 s to the end (7.5 s)
