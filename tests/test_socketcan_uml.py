"""canlink.uml: the user-mode Linux guest helper (boot, vcan0, command, exit status, cleanup).

Booting tests need `linux.uml` (apt-get install user-mode-linux kmod can-utils) and skip
without it; input checks and the "not installed" message are tested everywhere.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from canlink import uml
from canlink.uml import GuestError, run_in_guest

NEEDS_GUEST = pytest.mark.skipif(
    uml.unavailable_reason() is not None,
    reason=f"needs a user-mode Linux guest: {uml.unavailable_reason()}",
)


def _processes_mentioning(text: str) -> list[int]:
    """PIDs whose command line contains `text` (independent of the helper's own bookkeeping)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text.encode() in (d / "cmdline").read_bytes():
                    found.append(int(d.name))
            except OSError:
                pass
    return found


def test_without_linux_uml_the_reason_names_the_package(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))
    reason = uml.unavailable_reason()
    assert reason is not None and "apt-get install user-mode-linux kmod can-utils" in reason
    with pytest.raises(GuestError, match="user-mode-linux kmod can-utils") as info:
        run_in_guest("true")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"command": ""}, "empty"),
        ({"command": "true", "mem_mb": 10}, "memory 10 MB: accepted 256..65536"),
        ({"command": "true", "timeout_s": 0}, "timeout 0 s"),
        ({"command": "true", "timeout_s": float("inf")}, "timeout inf s"),
        ({"command": "true", "cwd": "/nonexistent/dir"}, "not a directory"),
        ({"command": "true", "venv": "/"}, "has no bin/"),
        ({"command": "true", "env": {"A B": "1"}}, "guest env 'A B': accepted names"),
    ],
)
def test_bad_inputs_are_one_line_errors(kwargs, match, tmp_path):
    if kwargs.get("venv") == "/":
        kwargs["venv"] = str(tmp_path)  # a directory without bin/
    with pytest.raises(GuestError, match=match) as info:
        run_in_guest(**kwargs)
    assert "\n" not in str(info.value)


@NEEDS_GUEST
def test_guest_has_vcan0_for_fd_and_runs_the_command_in_cwd_with_the_venv(tmp_path):
    script = "; ".join(
        [
            "echo type=$(cat /sys/class/net/vcan0/type) mtu=$(cat /sys/class/net/vcan0/mtu)",
            "echo flags=$(cat /sys/class/net/vcan0/operstate)",
            "echo python=$(command -v python)",
            "echo pwd=$(pwd) marker=$HIL_TEST_MARKER",
            "echo kernel=$(uname -r)",
            "grep -c ' /dev/shm tmpfs ' /proc/mounts | sed 's/^/shm=/'",
            "echo to-stderr >&2",
            "echo written > from_guest.txt",
            "exit 7",
        ]
    )
    res = run_in_guest(script, cwd=tmp_path, env={"HIL_TEST_MARKER": "a b'c"}, timeout_s=300)
    assert res.returncode == 7, res.output
    lines = dict(ln.split("=", 1) for ln in res.output.split() if "=" in ln)
    assert lines["type"] == "280" and lines["mtu"] == "72"  # ARPHRD_CAN, CANFD_MTU
    assert lines["flags"] in ("unknown", "up")  # vcan has no carrier state: up is "unknown"
    assert lines["python"] == str(Path(sys.prefix) / "bin" / "python")
    assert lines["pwd"] == str(tmp_path) and lines["shm"] == "1"
    assert (uml.MODULES_ROOT / lines["kernel"] / "kernel").is_dir()
    assert "to-stderr" in res.output and "a b'c" in res.output
    assert (tmp_path / "from_guest.txt").read_text() == "written\n"  # the host's file system
    assert "as init process" in res.console
    assert 0 < res.elapsed_s < 300 and res.cpu_s > 0


@NEEDS_GUEST
def test_timeout_kills_the_guest_and_keeps_the_output(tmp_path):
    work = tmp_path / "work"
    t0 = time.monotonic()
    with pytest.raises(GuestError, match="timed out after 25 s") as info:
        run_in_guest("echo started; sleep 600", timeout_s=25, workdir=work)
    assert time.monotonic() - t0 < 25 + 20
    assert "\n" not in str(info.value)
    assert info.value.output in ("", "started\n")  # "" only if the boot alone took 25 s
    assert _processes_mentioning(f"init={work}/init.sh") == []


@NEEDS_GUEST
def test_a_setup_failure_in_the_guest_is_reported_not_hung(tmp_path, monkeypatch):
    """Modules that are not modules: insmod fails in the guest; one line names the module."""
    fake = tmp_path / "modules"
    for d in uml.module_dirs():
        for m in uml.CAN_MODULES:
            (fake / d.parent.name / "kernel" / m).parent.mkdir(parents=True, exist_ok=True)
            (fake / d.parent.name / "kernel" / m).write_bytes(b"not an ELF module")
    monkeypatch.setattr(uml, "MODULES_ROOT", fake)
    with pytest.raises(GuestError, match=r"stage: error: insmod net/can/can.ko failed"):
        run_in_guest("echo never", timeout_s=300)


@NEEDS_GUEST
def test_command_line_passes_output_and_exit_status():
    cmd = [sys.executable, "-m", "canlink.uml", "--timeout", "300", "--", "echo hi; exit 3"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=330, cwd=os.getcwd())
    assert res.returncode == 3 and res.stdout == "hi\n", res
    assert "[guest: exit 3," in res.stderr


def test_command_line_refuses_bad_input_in_one_line():
    for argv in ([], ["--mem", "1", "--", "true"]):
        res = subprocess.run([sys.executable, "-m", "canlink.uml", *argv], capture_output=True,
                             text=True, timeout=60)  # fmt: skip
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    res = subprocess.run([sys.executable, "-m", "canlink.uml", "--help"], capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert res.returncode == 0 and "examples:" in res.stdout and "vcan0" in res.stdout
