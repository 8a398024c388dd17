"""examples/c_controller on any host (no CAN needed): the build, its E2E code and DBC glue
against canlink and cantools (vectors generated here from the Python codec), its protocol
logic and law (build/ctl_replay: the controller without a socket) against canlink's receiver
and the Python controller of examples/python_controller, and its command line's bad input.
On SocketCAN in a user-mode Linux guest: tests/test_c_controller_socketcan.py."""

from __future__ import annotations

import math
import socket
import subprocess

import can
import cantools
import cantools.autosar
import numpy as np
import pytest
from test_c_controller_util import (
    BUILD,
    EXAMPLE,
    c_compiler,
    c_replay,
    make,
    no_compiler_reason,
    python_replay,
)

import canlink
from canlink import CommandPacket, HeartbeatPacket, SensorPacket, StatusPacket
from canlink.e2e import apply_crc, profile5_crc
from canlink.joints import FSR_NAMES, JOINT_TO_SHORT

pytestmark = pytest.mark.skipif(c_compiler() is None, reason=no_compiler_reason())

PROFILES = ("fd", "classic")
E2E_COUNTS = ("received", "lost", "repeated", "reordered", "corrupted", "bad_length")


@pytest.fixture(scope="module")
def built():
    """A clean build of the example (the in-tree build/, which the guest tests reuse)."""
    res = make("clean", "all")
    assert res.returncode == 0, res.stdout + res.stderr
    return res


def _vectors(lines: list[str]) -> list[str]:
    res = subprocess.run([str(BUILD / "vectors")], input="\n".join(lines) + "\n",
                         capture_output=True, text=True, timeout=120, check=True)  # fmt: skip
    out = res.stdout.splitlines()
    assert len(out) == len(lines) and "error" not in out
    return out


def _dbc(profile: str) -> cantools.database.Database:
    return cantools.database.load_file(str(BUILD / f"hoap3_{profile}.dbc"))


# --- build ---------------------------------------------------------------------------------


def test_make_generates_the_frame_code_from_the_dbc_and_builds_with_werror(built):
    out = built.stdout
    for profile in PROFILES:
        assert f"hil.cli dbc -o {BUILD}/hoap3_{profile}.dbc --profile {profile}" in out
        assert (
            f"cantools generate_c_source --use-round -o {BUILD} {BUILD}/hoap3_{profile}.dbc" in out
        )
        # the DBC the build wrote is the contract's, signal for signal
        assert (BUILD / f"hoap3_{profile}.dbc").read_text() == canlink.dbc_path(profile).read_text()
    compiles = [ln for ln in out.splitlines() if " -c " in ln]
    assert len(compiles) >= 12
    for ln in compiles:
        assert "-std=c99" in ln and "-Wall -Wextra -Werror" in ln, ln
    assert any("build/hoap3_fd.c" in ln or f"{BUILD}/hoap3_fd.c" in ln for ln in compiles)
    for binary in ("hoap3_ctl", "vectors", "ctl_replay"):
        assert (BUILD / binary).is_file()
    res = subprocess.run([str(BUILD / "hoap3_ctl"), "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "examples:" in res.stdout and "--no-feedback" in res.stdout


def test_make_without_hil_says_what_is_missing(tmp_path):
    """A build with a wrong HIL fails at the DBC step with make's error, nothing half-built."""
    res = subprocess.run(["make", "-C", str(EXAMPLE), f"B={tmp_path / 'b'}",
                          "HIL=/nonexistent/hil"], capture_output=True, text=True)  # fmt: skip
    assert res.returncode != 0
    assert "/nonexistent/hil" in res.stdout + res.stderr
    assert not (tmp_path / "b" / "hoap3_ctl").exists()


# --- E2E against canlink and cantools ------------------------------------------------------


def test_crc_equals_the_python_codec_and_cantools(built):
    rng = np.random.default_rng(21)
    cases = [(0x080, bytes.fromhex("000005E8030000"))]  # docs/protocol.md's worked example
    for _ in range(400):
        n = int(rng.integers(4, 65))  # cantools computes none below 4 bytes
        cases.append(
            (int(rng.integers(0, 0x800)), rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        )
    got = _vectors([f"crc {i} {d.hex()}" for i, d in cases])
    assert got[0] == "fb59"
    for (i, d), g in zip(cases, got, strict=True):
        want = cantools.autosar.compute_profile5_crc(d, i)
        assert want == profile5_crc(d, i)
        assert int(g, 16) == want, (hex(i), d.hex())


def _frame(db, name: str, cnt: int, cycle: int, **sig) -> bytearray:
    msg = db.get_message_by_name(name)
    vals = {s.name: 0 for s in msg.signals}
    vals.update(CNT=cnt, **sig)
    vals["cycle" if "cycle" in vals else "cycle_tag"] = cycle % (1 << 32 if "cycle" in vals else 64)
    return apply_crc(bytearray(msg.encode(vals, scaling=False)), msg.frame_id)


def _canlink_verdicts(contract, frames: list[can.Message]) -> list[str]:
    """canlink's controller receiver on each frame: 'ok LOST' or the reason it was ignored."""
    rx = contract.controller_rx()
    out = []
    for m in frames:
        name = contract.by_id[m.arbitration_id].name
        before = dict(vars(rx.stats.messages[name]))
        rx.feed(m)
        after = vars(rx.stats.messages[name])
        changed = [k for k in E2E_COUNTS if k != "lost" and after[k] != before[k]]
        assert len(changed) == 1, changed
        v = "ok" if changed[0] == "received" else changed[0]
        out.append(f"{v} {after['lost'] - before['lost']}")
    return out


@pytest.mark.parametrize("profile", PROFILES)
def test_receive_checks_give_canlinks_verdict_frame_for_frame(built, profile):
    """Length, CRC and the counter rule (gaps, repeats, frames behind, a sender restart) on
    random sequences of real DBC frames: the C verdict and frames lost equal canlink's."""
    c = canlink.load_contract(profile)
    db = _dbc(profile)
    rng = np.random.default_rng(5)
    names = ["SYNC", "IMU_GYRO"] + (["JOINT_FB"] if profile == "fd" else ["JOINT_FB_B"])
    cnt = dict.fromkeys(names, 0)
    frames, lines = [], []
    for k in range(3000):
        name = names[int(rng.integers(0, len(names)))]
        r = rng.random()
        step = 1 if r < 0.6 else 0 if r < 0.68 else int(rng.integers(2, 128)) if r < 0.8 else (
            int(rng.integers(128, 256)))  # fmt: skip
        cnt[name] = (cnt[name] + step) & 0xFF
        data = _frame(db, name, cnt[name], k)
        if rng.random() < 0.05:  # a sender restart: two frames one apart, far behind
            cnt[name] = (cnt[name] - 100) & 0xFF
            data = _frame(db, name, cnt[name], k)
        r = rng.random()
        if r < 0.04:
            data[int(rng.integers(2, len(data)))] ^= 1 << int(rng.integers(0, 8))  # bit flip
        elif r < 0.07:
            data = data[:-1] if rng.random() < 0.5 else data + b"\x00"  # wrong length
        msg = db.get_message_by_name(name)
        frames.append(can.Message(arbitration_id=msg.frame_id, data=bytes(data),
                                  is_fd=c.is_fd, is_extended_id=False, check=False))  # fmt: skip
        lines.append(f"rx {names.index(name)} {msg.frame_id} {msg.length} {bytes(data).hex()}")
    want = _canlink_verdicts(c, frames)
    got = _vectors(lines)
    assert got == want
    kinds = {v.split()[0] for v in want}
    assert kinds == {"ok", "repeated", "reordered", "corrupted", "bad_length"}
    assert any(v.startswith("ok") and v != "ok 0" for v in want)  # gaps were counted


@pytest.mark.parametrize("profile", PROFILES)
def test_command_and_heartbeat_frames_equal_canlinks_encoder(built, profile):
    """The generated pack code + the C E2E give canlink's frames byte for byte, 300 cycles
    (counters wrap), random joint targets over the whole int16 range."""
    c = canlink.load_contract(profile)
    tx = c.controller_tx()
    rng = np.random.default_rng(11)
    n = len(c.bus_joints)
    lines, want = [], []
    for k in range(300):
        cycle = int(rng.integers(0, 1 << 32)) if k % 50 == 7 else 1000 + k
        q = rng.integers(-32768, 32768, n)
        flags, state, hb_flags, us = int(k % 2), int(k % 5), int(k % 4), int(rng.integers(0, 65536))
        msgs = tx.command(CommandPacket(cycle, q, flags))
        msgs += tx.heartbeat(HeartbeatPacket(cycle, state, hb_flags, us))
        want.append(" ".join(f"{m.arbitration_id:X}:{bytes(m.data).hex().upper()}" for m in msgs))
        lines.append(f"pack {profile} {cycle} {flags} {state} {hb_flags} {us} "
                     + " ".join(str(int(v)) for v in q))  # fmt: skip
    assert _vectors(lines) == want


@pytest.mark.parametrize("profile", PROFILES)
def test_unpack_glue_puts_each_signal_where_the_dbc_names_it(built, profile):
    """Robot frames from canlink -> the C unpack: every joint, IMU axis, FSR and status field
    lands at the index its DBC signal name gives (cantools decodes the reference)."""
    c = canlink.load_contract(profile)
    tx = c.robot_tx()
    db = _dbc(profile)
    rng = np.random.default_rng(3)
    shorts = [JOINT_TO_SHORT[j] for j in c.bus_joints]
    frames = []
    for k in range(8):
        frames += tx.sync(k) + tx.sensors(SensorPacket(
            k, rng.integers(-32768, 32768, len(shorts)), rng.integers(-505, 506, 3),
            rng.integers(-299, 300, 3), rng.integers(0, 65536, 8)))  # fmt: skip
        a = [int(v) for v in rng.integers(0, 65536, 5)]
        frames += tx.status(StatusPacket(k, int(k % 2), bool(k % 2), bool(k % 3 == 0), k == 5, *a))
    got = _vectors([f"unpack {profile} {m.arbitration_id} {bytes(m.data).hex()}" for m in frames])
    for m, line in zip(frames, got, strict=True):
        raw, q, gyro, accel, fsr, status = (p.split() for p in line.split("|"))
        sig = db.decode_message(m.arbitration_id, bytes(m.data), scaling=False,
                                decode_choices=False)  # fmt: skip
        want_q = [sig.get(f"q_{s}", 0) for s in shorts]
        want_fsr = [sig.get(f"fsr_{s}", 0) for s in FSR_NAMES]
        want_st = [sig.get(f, 0) for f in ("mode", "servo_hold", "cmd_timeout", "fell",
                                           "commands_clamped", "commands_rejected",
                                           "frames_rejected", "deadline_misses",
                                           "commands_late")]  # fmt: skip
        assert int(raw[0]) == sig.get("cycle", sig.get("cycle_tag"))
        assert [int(v) for v in q] == want_q
        assert [int(v) for v in gyro] == [sig.get(f"gyro_{a}", 0) for a in "xyz"]
        assert [int(v) for v in accel] == [sig.get(f"accel_{a}", 0) for a in "xyz"]
        assert [int(v) for v in fsr] == want_fsr
        assert [int(v) for v in status] == want_st


# --- the controller without a socket -------------------------------------------------------


def _robot_stream(profile: str, n: int, seed: int, faults: bool, tilt=None) -> list[can.Message]:
    """Frames a robot sends over n cycles (standing posture, noisy IMU), from canlink's robot
    transmitter; with faults: garbage, wrong lengths and CRCs, repeats, stale copies, lost
    frames, another controller's frames and a robot restart. tilt(k) -> (roll, pitch) rad of
    the trunk adds that tilt to the accelerometer."""
    from robot_emu.hoap3 import DEFAULT_POSTURE_BUS_RAD, N_BUS

    c = canlink.load_contract(profile)
    rng = np.random.default_rng(seed)
    per_rad = canlink.sensor_scales(c).counts_per_rad
    bus_full = list(canlink.load_contract("fd").bus_joints)
    q0 = np.array([DEFAULT_POSTURE_BUS_RAD[bus_full.index(j)] for j in c.bus_joints]) * per_rad
    assert len(bus_full) == N_BUS
    g_counts = 9.80665 / canlink.sensor_scales(c).accel_mps2_per_count
    out: list[can.Message] = []
    history: list[can.Message] = []
    tx = c.robot_tx()
    start = 0
    other = canlink.load_contract(profile).controller_tx()
    for k in range(n):
        cycle = k - start
        if faults and k == n // 2:  # the robot restarts: cycles and counters from 0 again
            tx, start, cycle = c.robot_tx(), k, 0
        roll, pitch = tilt(k) if tilt else (0.0, 0.0)
        pitch += math.radians(10.0)  # the trunk leans 10 deg forward in the standing posture
        f = np.array([-math.sin(pitch) * math.cos(roll), math.sin(roll),
                      math.cos(pitch) * math.cos(roll)]) * g_counts  # fmt: skip
        q = np.rint(q0 + rng.normal(0, 2, len(q0))).astype(np.int64)
        accel = np.rint(f + rng.normal(0, 1, 3)).astype(np.int64)
        pkt = SensorPacket(cycle, q, rng.integers(-6, 7, 3), accel, rng.integers(500, 3000, 8))
        frames = tx.sync(cycle) + tx.sensors(pkt)
        if c.status_due(cycle):
            frames += tx.status(StatusPacket(cycle, 0, False, False, False, 0, 0, 0, 0))
        for m in frames:
            if faults and k > 5:
                r = rng.random()
                if r < 0.004:
                    continue  # lost on the wire
                if r < 0.008:
                    out.append(m)  # delivered twice
                elif r < 0.012 and history:
                    out.append(history[int(rng.integers(max(0, len(history) - 300), len(history)))])
                elif r < 0.016:
                    bad = bytearray(m.data)
                    bad[int(rng.integers(0, len(bad)))] ^= 0x10
                    out.append(can.Message(arbitration_id=m.arbitration_id, data=bytes(bad),
                                           is_fd=m.is_fd, bitrate_switch=m.bitrate_switch,
                                           is_extended_id=False, check=False))  # fmt: skip
                elif r < 0.018:
                    out.append(can.Message(arbitration_id=m.arbitration_id, data=bytes(m.data)[:-1],
                                           is_fd=m.is_fd, is_extended_id=False,
                                           check=False))  # fmt: skip
                elif r < 0.020:  # unknown IDs, standard and extended (the same number)
                    ext = bool(rng.random() < 0.3)
                    ident = m.arbitration_id if ext else 0x5A5
                    out.append(can.Message(arbitration_id=ident, data=b"\xde\xad",
                                           is_extended_id=ext, check=False))  # fmt: skip
                elif r < 0.021:
                    out += other.command(CommandPacket(cycle, np.zeros(len(q0), np.int64), 0))
            out.append(m)
            history.append(m)
    return out


def _canlink_counts(profile: str, frames: list[can.Message]) -> dict[str, int]:
    rx = canlink.load_contract(profile).controller_rx()
    for m in frames:
        rx.feed(m)
    return rx.stats.totals()


@pytest.mark.parametrize("profile", PROFILES)
def test_controller_equals_the_python_controller_and_counts_what_canlink_counts(built, profile):
    """A robot stream with every kind of bad frame and a robot restart: ctl_replay (the C
    controller's logic, law and generated code) sends exactly the frames the Python
    controller sends, counts each bad frame under the reason canlink gives it, answers every
    SYNC whose sensors are complete, and counts the others late."""
    frames = _robot_stream(profile, 1500 if profile == "fd" else 800, 7, faults=True)
    sent, counters, trace = c_replay(frames, profile)
    py_sent, py = python_replay(frames, profile, BUILD / f"hoap3_{profile}.dbc")
    assert len(sent) > 1000
    assert [(m.arbitration_id, bytes(m.data)) for m in sent] == [
        (m.arbitration_id, bytes(m.data)) for m in py_sent
    ]
    assert all(m.is_fd == (profile == "fd") for m in sent)
    ref = _canlink_counts(profile, frames)
    for key in ("unknown_id", "bad_length", "corrupted", "repeated", "reordered", "stale",
                "incomplete", "own_echo_ignored"):  # fmt: skip
        got = counters["rejected"].get(key, counters.get(key))
        assert got == ref[key] == py.counts[key], (key, got, ref[key], py.counts[key])
        assert ref[key] > 0 or key in ("stale",), key
    assert counters["frames_received"] == ref["received"] and counters["frames_lost"] == ref["lost"]
    assert counters["frames_rejected"] == sum(counters["rejected"].values())
    # the restart; a stale copy of an old SYNC can look like one more (its counter ahead)
    assert counters["robot_restarts"] == py.counts["robot_restarts"] >= 1
    assert counters["cycles"] == py.counts["cycles"] and counters["late"] == py.counts["late"] > 0
    # one command per answered cycle, each for a cycle whose sensors canlink saw complete,
    # in order (the cycle numbers start over once, at the robot's restart)
    c = canlink.load_contract(profile)
    crx = c.controller_rx()
    complete = {p.cycle for m in frames if isinstance(p := crx.feed(m), SensorPacket)}
    cmd = [int.from_bytes(bytes(m.data)[3:7], "little") if profile == "fd" else None
           for m in sent if m.arbitration_id == 0x100]  # fmt: skip
    assert len(cmd) == counters["cycles"]
    if profile == "fd":
        assert set(cmd) <= complete
        drops = sum(1 for a, b in zip(cmd, cmd[1:], strict=False) if b <= a)
        assert drops == counters["robot_restarts"]
    np.testing.assert_array_equal(np.array(trace), np.array(py.trace))  # the law, bit for bit


def _afe_aaa_laa(profile: str):
    c = canlink.load_contract(profile)
    shorts = [JOINT_TO_SHORT[j] for j in c.bus_joints]
    return {s: shorts.index(s) for s in ("R_AFE", "L_AFE", "R_AAA", "L_AAA", "R_LAA", "L_LAA")
            if s in shorts}  # fmt: skip


def _offsets_deg(profile: str, sent: list[can.Message]) -> dict[str, float]:
    """Last command minus the first (deg) of the ankle and hip joints, from the frames."""
    c = canlink.load_contract(profile)
    rx = c.robot_rx()
    cmds = [p for m in sent if (p := rx.feed(m)) is not None]
    per_deg = canlink.sensor_scales(c).counts_per_rad * math.pi / 180
    idx = _afe_aaa_laa(profile)
    return {s: (int(cmds[-1].q_counts[i]) - int(cmds[0].q_counts[i])) / per_deg
            for s, i in idx.items()}  # fmt: skip


@pytest.mark.parametrize(("profile", "roll_deg", "pitch_deg"),
                         [("fd", 0.0, 8.0), ("fd", -6.0, 0.0), ("classic", 8.0, 0.0)])  # fmt: skip
def test_law_counters_a_tilt_with_the_ankles_and_feedback_off_holds(built, profile, roll_deg,
                                                                    pitch_deg):  # fmt: skip
    """The trunk tilts (the ramp under still joints): with kp = 1 the ankle pitch joints turn
    by the pitch (a positive ankle pitch leans the legs back), the ankle roll joints by the
    roll and the hip roll joints by minus the roll (the legs lean left for a roll to the
    left); with --no-feedback the posture of the first packet is held, joint for joint.

    The reference is the slope of the first packet, from its one accelerometer sample (0.73
    deg per count, noise 1 count here): the offsets are the tilt plus that sample's error,
    which the test computes from the sample (decoded by canlink) and the true lean."""
    n = 3000 if profile == "fd" else 1500  # the filters settle (tau 0.5 s, slope 0.3 s)

    def tilt(k):
        s = min(1.0, max(0.0, (k - 100) / 300))
        return math.radians(roll_deg) * s, math.radians(pitch_deg) * s

    frames = _robot_stream(profile, n, 2, faults=False, tilt=tilt)
    sent, counters, _ = c_replay(frames, profile)
    assert counters["cycles"] == n and counters["frames_rejected"] == 0
    first = canlink.load_contract(profile).controller_rx()
    pkt = next(p for m in frames if isinstance(p := first.feed(m), SensorPacket))
    ax, ay, az = (int(v) for v in pkt.accel_counts)
    err_pitch = 10.0 - math.degrees(math.atan2(-ax, az))  # the trunk leans 10 deg at start
    err_roll = 0.0 - math.degrees(math.atan2(ay, math.hypot(ax, az)))
    assert max(abs(err_pitch), abs(err_roll)) < 3  # it is one noisy sample, no more
    off = _offsets_deg(profile, sent)
    p, r = pitch_deg + err_pitch, roll_deg + err_roll
    want = {"R_AFE": p, "L_AFE": p, "R_AAA": r, "L_AAA": r, "R_LAA": -r, "L_LAA": -r}
    assert set(off) == ({"R_AAA", "L_AAA", "R_LAA", "L_LAA"} | (
        {"R_AFE", "L_AFE"} if profile == "fd" else set()))  # fmt: skip
    for s, v in off.items():
        assert v == pytest.approx(want[s], abs=0.25), (s, off, want)
    held, counters, _ = c_replay(frames, profile, "--no-feedback")
    rx = canlink.load_contract(profile).robot_rx()
    cmds = [p.q_counts.tolist() for m in held if (p := rx.feed(m)) is not None]
    assert len(cmds) == n and all(q == pkt.q_counts.tolist() for q in cmds)


# --- command line --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        ([], "--bus is required"),
        (["--bus"], "--bus (missing): accepted a SocketCAN interface"),
        (["--bus", "udp_multicast:ff11::1@18801"], "this controller speaks SocketCAN only"),
        (["--bus", "vcan0", "--profile", "fdx"], "--profile fdx: accepted fd or classic"),
        (["--bus", "vcan0", "--kp-pitch", "abc"], "--kp-pitch abc: accepted a number from 0"),
        (["--bus", "vcan0", "--kp-roll", "-1"], "--kp-roll -1: accepted a number from 0 to 10"),
        (["--bus", "vcan0", "--tau", "nan"], "--tau nan: accepted 0.001 to 100"),
        (["--bus", "vcan0", "--max-cycles", "1.5"], "--max-cycles 1.5: accepted a whole number"),
        (["--bus", "vcan0", "--idle-timeout"], "--idle-timeout (missing)"),
        (["--bus", "vcan0", "--frobnicate"], "unknown option --frobnicate"),
        (["--bus", "x" * 40], "not an interface name"),
    ],
)
def test_bad_arguments_are_one_line_errors_exit_2(built, args, needle):
    res = subprocess.run([str(BUILD / "hoap3_ctl"), *args], capture_output=True, text=True,
                         timeout=30)  # fmt: skip
    assert res.returncode == 2 and res.stdout == ""
    first = res.stderr.splitlines()[0]
    assert first.startswith("hoap3_ctl: ") and needle in first, res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--dbc", "{bad}", "--bus", "virtual:x"], "cannot read it"),
        (["--dbc", "{other}", "--bus", "virtual:x"], "not a HOAP-3 HIL DBC"),
        (["--dbc", "{missing}", "--bus", "virtual:x"], "cannot read it"),
        (["--dbc", "{fd}", "--bus", "vcan0"], "accepted INTERFACE:CHANNEL"),
        (["--dbc", "{fd}", "--bus", "udp_multicast:ff11::1@abc"], "port 'abc'; accepted 1..65535"),
        (["--dbc", "{fd}", "--bus", "udp_multicast:::1@18830"], "interface-local IPv6"),
        (["--dbc", "{fd}", "--bus", "udp_multicast:127.0.0.1@18830"], "interface-local IPv6"),
        (["--dbc", "{fd}", "--bus", "nosuchinterface:x"], "nosuchinterface"),
    ],
)
def test_python_controller_bad_arguments_are_one_line_errors(built, tmp_path, args, needle):
    """The Python twin refuses bad input in one line (exit 2), and never opens a multicast
    group that is not interface-local."""
    import sys

    from test_c_controller_util import PYCTL

    (tmp_path / "bad.dbc").write_text("garbage\n")
    (tmp_path / "other.dbc").write_text(
        'VERSION ""\nNS_ :\nBS_:\nBU_: A\nBO_ 1 X: 8 A\n SG_ s : 0|8@1+ (1,0) [0|255] "" A\n'
    )
    paths = {"bad": tmp_path / "bad.dbc", "other": tmp_path / "other.dbc",
             "missing": tmp_path / "none.dbc", "fd": BUILD / "hoap3_fd.dbc"}  # fmt: skip
    argv = [a.format(**paths) for a in args]
    res = subprocess.run([sys.executable, str(PYCTL), *argv], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert res.returncode == 2 and res.stdout == "", res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hoap3_ctl.py: ") and needle in lines[0]


def _kernel_has_socketcan() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (AttributeError, OSError):
        return False
    return True


@pytest.mark.skipif(_kernel_has_socketcan(), reason="this kernel has SocketCAN")
def test_without_socketcan_the_error_names_the_cause(built):
    res = subprocess.run([str(BUILD / "hoap3_ctl"), "--bus", "vcan0"], capture_output=True,
                         text=True, timeout=30)  # fmt: skip
    assert res.returncode == 2 and len(res.stderr.splitlines()) == 1
    assert "no CAN" in res.stderr and "canlink.uml" in res.stderr
