"""End to end: `hil run` writes a log that `hil analyze` reads back to the same summary, that
`hil replay --check-controller` reproduces bit for bit; a SIGKILLed run leaves a readable log;
a disk that fills up mid-run stops the run with one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from hil.analysis import analyse, open_log
from hil.commands.replay import check_controller

PORT0 = 20000 + (os.getpid() * 7) % 20000
GROUP = "udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"


def _hil(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("e2e")
    log = d / "run.mcap"
    # 2.4 s: past the 2 s warm-up of the slope error, so every metric is compared
    out = _hil("run", "--duration", "2.4", "--json", "--log", str(log),
               "--bus", f"{GROUP}@{PORT0}")  # fmt: skip
    assert out.returncode in (0, 1), out.stderr
    return log, json.loads(out.stdout)


def test_run_log_reproduces_the_run_summary(run_log):
    log, summary = run_log
    assert summary["log"] == str(log) and log.exists()
    got = analyse(open_log(log)).summary
    assert summary["slope_error_rms_deg"] is not None  # the run is past the warm-up
    for key in ("fell", "sim_time_s", "deadline_misses", "frames_lost", "frames_rejected",
                "bus_load_pct", "commands_late", "commands_timed_out"):  # fmt: skip
        assert got[key] == summary[key], key
    # the robot node's timing: one clock; the log keeps SYNC times to the ns, work and latency
    # to 1 us (tests/test_analysis_timing.py: real time, synthetic logs); the node's quantiles
    # are streaming (canlink.stats.LogHistogram: within 0.1 %), its maxima exact
    for name in ("sync_period", "emulator_busy", "command_latency"):
        for q in ("p50", "p99", "max"):
            key = f"{name}_{q}_us"
            tol = {"abs": 1.0} if q == "max" else {"rel": 2e-3, "abs": 1.0}
            assert summary[key] is not None and got[key] == pytest.approx(summary[key], **tol)
    for key, tol in (("com_error_rms_mm", 2e-3), ("com_error_max_mm", 2e-3),
                     ("stability_margin_min_mm", 2e-3), ("foot_slip_max_mm", 2e-3),
                     ("cycle_time_p50_us", 0.06), ("cycle_time_p99_us", 0.1),
                     ("fell_at_s", 1e-9),
                     # truth and estimate are logged to 1 urad (6e-5 deg); the run rounds to
                     # 1e-4 deg
                     ("slope_error_rms_deg", 2e-4), ("slope_error_max_deg", 2e-4)):  # fmt: skip
        if summary[key] is None:
            assert got[key] is None, key
        else:
            # the controller's compute quantiles are streaming too (within 0.1 %)
            rel = 2e-3 if key.startswith("cycle_time") else 0.0
            assert got[key] == pytest.approx(summary[key], abs=tol, rel=rel), key


def test_log_has_every_channel_and_the_run_config(run_log):
    log, summary = run_log
    r = open_log(log)
    topics = {t for t, _, _, _ in r.messages()}
    need = {"/can/frames", "/can/signals", "/truth", "/emulator", "/controller", "/estimator",
            "/tf", "/scene"}  # fmt: skip
    assert need <= topics
    cfg = json.loads(r.attachments["config.json"])
    assert cfg["duration_s"] == 2.4 and cfg["controller"] == summary["controller"]
    assert r.metadata["scenario"]["seed"] == "0"
    assert r.metadata["build"]["git_revision"]
    dirs = {f["dir"] for _, _, m in r.decoded(["/can/frames"]) for f in m["frames"]}
    assert dirs == {"tx", "rx"}  # both directions, seen from the robot
    # /events in every log: its first message says what ran, at cycle 0's time
    t0 = min(t for _, t, _ in r.decoded(["/truth"]))
    first = next(iter(r.decoded(["/events"])))
    assert first[1] == t0 and first[2]["level"] == 2 and first[2]["name"] == "recorder"
    ctrl = summary["controller"]
    assert first[2]["message"] == (
        f"hil run started: profile fd, controller {ctrl}, ramp default, seed 0, lockstep"
    )


def test_stability_margin_in_every_truth_message_follows_the_robots(run_log):
    """Every /truth message has the margin (issue #23); between the robot's own values
    (contact cycles, every 10th) the recorder's stay within 1 mm of them: the CoM moves
    little in 9 ms."""
    log, summary = run_log
    truth = [m for _, _, m in open_log(log).decoded(["/truth"])]
    assert len(truth) == 2400 and all("stability_margin_m" in m for m in truth)
    robot = {m["cycle"]: m["stability_margin_m"] for m in truth if "fell" in m}
    assert sorted(robot) == list(range(0, 2400, 10))
    for m in truth:
        k = m["cycle"]
        if k not in robot:
            near = [robot[k - k % 10]] + ([robot[k - k % 10 + 10]] if k < 2390 else [])
            assert min(abs(m["stability_margin_m"] - v) for v in near) < 1e-3, k
    assert min(robot.values()) * 1e3 == pytest.approx(summary["stability_margin_min_mm"], abs=2e-3)


def test_controller_replays_bit_for_bit_and_deterministically(run_log):
    log, _ = run_log
    a = check_controller(open_log(log))
    assert a["logged_commands"] > 1000 and a["differences"] == 0, a["first"]
    b = check_controller(open_log(log))
    assert b == a
    # a changed controller is caught: another gain gives other commands
    c = check_controller(open_log(log), config_override={"law": {"com_gain_per_s": 9.0}})
    assert c["differences"] > 0 and c["first"][0]["signals"]
    out = _hil("replay", str(log), "--check-controller")
    assert out.returncode == 0 and "0 differ" in out.stdout


def test_replay_on_a_bus_sends_the_robot_frames(run_log, tmp_path):
    import canlink

    log, _ = run_log
    spec = f"{GROUP}@{PORT0 + 1}"
    rec = subprocess.Popen([sys.executable, "-m", "hil.cli", "record", "--bus", spec,
                            "--duration", "60", "--log", str(tmp_path / "rec.mcap"), "--quiet"],
                           stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert "listening" in rec.stderr.readline()
    out = _hil("replay", str(log), "--bus", spec, "--speed", "2")
    assert out.returncode == 0, out.stderr
    n_sent = int(out.stdout.split()[1])
    time.sleep(1.0)
    rec.send_signal(signal.SIGINT)
    rec.wait(60)
    r = open_log(tmp_path / "rec.mcap")
    ids = [f["id"] for _, _, m in r.decoded(["/can/frames"]) for f in m["frames"]]
    assert r.recovery[0].complete
    robot = {s.frame_id for s in canlink.load_contract().specs.values() if s.sender == "ROBOT"}
    # udp_multicast on a loaded host may drop a few frames; none may be the controller's
    assert 0.8 * n_sent <= len(ids) <= n_sent and set(ids) <= robot
    sig = [m for _, _, m in r.decoded(["/can/signals"])]
    assert sig and any("JOINT_FB" in m for m in sig)
    assert not any("JOINT_CMD" in m for m in sig)


def test_sigkill_mid_run_leaves_an_analysable_log(tmp_path):
    log = tmp_path / "killed.mcap"
    p = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--duration", "60", "--log",
                          str(log), "--json", "--bus", f"{GROUP}@{PORT0 + 2}"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if log.exists() and log.stat().st_size > 150_000:  # a few chunks are on disk
                break
            time.sleep(0.5)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(30)
    out = _hil("analyze", str(log), "--json", "--no-plots", "--out", str(tmp_path / "rep"))
    assert out.returncode == 0, out.stderr
    assert "not closed" in out.stderr
    s = json.loads(out.stdout)
    assert 0 < s["sim_time_s"] < 60 and s["com_error_rms_mm"] is not None


def test_disk_full_mid_run_stops_it_with_one_line(tmp_path, monkeypatch):
    from hil import runner
    from hil.recording import LogWriteError, recorder, writer

    mnt = tmp_path / "tiny"
    mnt.mkdir()
    # roomy enough for the first chunk: the writer closes one after 1 s of wall time, and a run
    # at 2x real time fills 400 kB before that (the test then found no /truth at all)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1600k", "tmpfs", str(mnt)],
                      capture_output=True).returncode:  # fmt: skip
        pytest.skip("cannot mount a tmpfs here (not root)")
    monkeypatch.setattr(writer, "MIN_FREE_BYTES", 0)  # let it start: the check is the test
    monkeypatch.setattr(recorder, "BYTES_PER_SIM_S", 1)
    try:
        cfg = runner.RunConfig(duration_s=30.0, bus=f"{GROUP}@{PORT0 + 3}")
        t0 = time.monotonic()
        with pytest.raises(LogWriteError, match="disk full") as exc:
            runner.run(cfg, show_progress=False, log_path=str(mnt / "x.mcap"))
        assert len(str(exc.value).splitlines()) == 1
        assert time.monotonic() - t0 < 200  # stopped early, not after 30 s of simulation
        r = open_log(mnt / "x.mcap")
        assert sum(1 for _ in r.decoded(["/truth"])) > 0  # what fitted is readable
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
