"""SocketCAN where the host has none: boot a user-mode Linux guest with vcan0 and run commands.

Debian's ``user-mode-linux`` package is a Linux kernel that runs as an ordinary process
(``linux.uml``) and ships the SocketCAN modules. The guest's root file system is the host's own
(hostfs, ``/``), so the checkout and its venv run in it unchanged. The guest's init script:

1. mounts proc, sysfs, and a tmpfs on /run and /dev/shm (multiprocessing needs /dev/shm; /tmp
   stays the host's, so files written there are seen by both);
2. insmods can, can-raw, can-dev and vcan from ``/usr/lib/uml/modules/<version>/kernel/``;
3. brings ``vcan0`` up with mtu 72 (CAN FD) and ``lo`` up;
4. runs the command with ``/bin/sh -c`` in the given directory, the venv's ``bin`` first on PATH,
   stdout and stderr into one file on the host, then its exit status into another;
5. powers off (``echo o > /proc/sysrq-trigger``).

The host waits with a timeout and kills the guest's process group on every path. The guest runs
as root inside itself; on the host it has the rights of the user who started it. Time inside the
guest is the host's wall clock, but the guest runs several times slower than the host.

Command line (docs/protocol.md, "vcan without AF_CAN")::

    python -m canlink.uml -- 'candump -L -n 1 vcan0 & sleep 1; cansend vcan0 123#00; wait'
    python -m canlink.uml --timeout 300 -- hil run --bus socketcan:vcan0 --duration 3
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

INSTALL_HINT = "apt-get install user-mode-linux kmod can-utils"
"""What a Debian/Ubuntu user runs to get the guest kernel, insmod and can-utils."""

KERNEL = "linux.uml"
MODULES_ROOT = Path("/usr/lib/uml/modules")
CAN_MODULES = (
    "net/can/can.ko",
    "net/can/can-raw.ko",
    "drivers/net/can/dev/can-dev.ko",
    "drivers/net/can/vcan.ko",
)
"""insmod order (dependencies first), relative to <MODULES_ROOT>/<version>/kernel/."""

_GUEST_TOOLS = ("insmod", "ip")
_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_STAGES = ("booted", "mounted", "modules", "vcan0", "running", "done")


class GuestError(RuntimeError):
    """The guest could not be started, did not set up vcan0, or timed out; one-line message.

    ``output`` holds what the command printed so far and ``console`` the kernel console."""

    def __init__(self, message: str, *, output: str = "", console: str = "") -> None:
        super().__init__(message)
        self.output = output
        self.console = console


class GuestInputError(GuestError, ValueError):
    """A bad argument to run_in_guest (names the input and what is accepted)."""


@dataclass(frozen=True)
class GuestResult:
    """What a command run in the guest left: exit status, output, and the guest's console."""

    returncode: int
    output: str
    """stdout and stderr of the command, interleaved as written."""
    console: str
    """the guest kernel's console (boot messages, oopses)."""
    elapsed_s: float
    """wall time from starting the guest to its exit, boot and power-off included."""
    cpu_s: float
    """host CPU time (user + system) the guest used: about its wall time on an idle machine."""


def kernel_path() -> str | None:
    """Path of ``linux.uml`` on PATH, or None."""
    return shutil.which(KERNEL)


def module_dirs() -> list[Path]:
    """<MODULES_ROOT>/<version>/kernel directories that hold all of CAN_MODULES."""
    if not MODULES_ROOT.is_dir():
        return []
    found = []
    for d in sorted(MODULES_ROOT.iterdir()):
        k = d / "kernel"
        if all((k / m).is_file() for m in CAN_MODULES):
            found.append(k)
    return found


def unavailable_reason() -> str | None:
    """Why a guest cannot be booted here (one line naming the packages), or None if it can."""
    if kernel_path() is None:
        return f"no {KERNEL} on PATH ({INSTALL_HINT})"
    if not module_dirs():
        return f"no CAN modules under {MODULES_ROOT}/<version>/kernel ({INSTALL_HINT})"
    for tool in _GUEST_TOOLS:
        if shutil.which(tool, path=os.pathsep.join(("/usr/sbin", "/sbin", "/usr/bin", "/bin"))):
            continue
        return f"no {tool} for the guest ({INSTALL_HINT})"
    return None


def _init_script(
    work: Path, command: str, cwd: Path, venv: Path | None, env: Mapping[str, str]
) -> str:
    q = shlex.quote
    stage, out, rc = q(str(work / "stage")), q(str(work / "output")), q(str(work / "rc"))
    path = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
    lines = [
        "#!/bin/sh",
        "# init of a canlink.uml guest (pid 1): set up vcan0, run one command, power off",
        f"stage() {{ echo $1 >> {stage}; }}",
        'fail() { echo "$1" >> ' + stage + "; sync; echo o > /proc/sysrq-trigger; sleep 60; }",
        f"export PATH={q(path)} HOME=/root LANG=C.UTF-8",
        "stage booted",
        "mount -t proc proc /proc && mount -t sysfs sys /sys && mount -t tmpfs tmpfs /run "
        "&& mkdir -p /dev/shm && mount -t tmpfs tmpfs /dev/shm "
        "|| fail 'error: mounting proc, sys, /run, /dev/shm'",
        "stage mounted",
        f"M={q(str(MODULES_ROOT))}/$(uname -r)/kernel",
    ]
    for m in CAN_MODULES:
        lines.append(f"insmod $M/{m} 2>>{stage} || fail 'error: insmod {m} failed'")
    lines += [
        "stage modules",
        "ip link set lo up",
        "ip link add dev vcan0 type vcan && ip link set vcan0 mtu 72 && ip link set up vcan0 "
        f"2>>{stage} || fail 'error: bringing vcan0 up failed'",
        "stage vcan0",
    ]
    if venv is not None:
        lines.append(f"export VIRTUAL_ENV={q(str(venv))} PATH={q(str(venv / 'bin'))}:$PATH")
    for k, v in env.items():
        lines.append(f"export {k}={q(v)}")
    lines += [
        f"cd {q(str(cwd))} || fail {q(f'error: no directory {cwd}')}",
        "stage running",
        f"/bin/sh -c {q(command)} > {out} 2>&1 < /dev/null",
        f"echo $? > {rc}.part && mv {rc}.part {rc}",
        "stage done",
        "sync",
        "echo o > /proc/sysrq-trigger",
        "sleep 60",  # the power-off is asynchronous; init must not exit before it (panic)
    ]
    return "\n".join(lines) + "\n"


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the guest's whole process group (its host threads and helpers), then reap."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)


def run_in_guest(
    command: str,
    *,
    cwd: str | os.PathLike | None = None,
    venv: str | os.PathLike | None = None,
    env: Mapping[str, str] | None = None,
    timeout_s: float = 600.0,
    mem_mb: int = 2048,
    on_output: Callable[[str], None] | None = None,
    workdir: str | os.PathLike | None = None,
) -> GuestResult:
    """Boot a guest with vcan0 up, run `command` (``/bin/sh -c``) in it, power it off.

    cwd: directory to run in (default: the current one); it must be on the host's file system,
    which the guest sees at the same path. venv: a virtual environment whose ``bin`` goes first
    on PATH (default: the one running this Python, if any). env: extra environment variables.
    timeout_s: wall-clock limit for boot + command + power-off; past it the guest is killed and
    GuestError raised (with the output so far). mem_mb: guest memory (taken from the host only
    as the guest touches it). on_output: called with each new piece of the command's output
    while it runs. workdir: where the init script and result files go (default: a fresh
    temporary directory, removed afterwards).

    Returns the command's exit status and output. Raises GuestError (one line) when no guest
    can be booted, the guest fails to set up vcan0, or the timeout passes.
    """
    if not isinstance(command, str) or not command.strip():
        raise GuestInputError(f"guest command {command!r}: empty; give a shell command line")
    if not (isinstance(mem_mb, int) and 256 <= mem_mb <= 65536):
        raise GuestInputError(f"guest memory {mem_mb!r} MB: accepted 256..65536")
    if not (isinstance(timeout_s, int | float) and 0 < timeout_s < math.inf):
        raise GuestInputError(f"guest timeout {timeout_s!r} s: accepted a finite number > 0")
    cwd_p = Path(cwd if cwd is not None else os.getcwd()).resolve()
    if not cwd_p.is_dir():
        raise GuestInputError(f"guest directory {str(cwd_p)!r}: not a directory")
    if venv is None and sys.prefix != sys.base_prefix:
        venv = sys.prefix
    venv_p = Path(venv).resolve() if venv is not None else None
    if venv_p is not None and not (venv_p / "bin").is_dir():
        raise GuestInputError(f"venv {str(venv_p)!r}: has no bin/ directory")
    bad = [k for k in (env or {}) if not (isinstance(k, str) and _ENV_NAME.fullmatch(k))]
    if bad:
        raise GuestInputError(f"guest env {bad[0]!r}: accepted names [A-Za-z_][A-Za-z0-9_]*")
    reason = unavailable_reason()
    if reason is not None:
        raise GuestError(f"cannot boot a user-mode Linux guest: {reason}")

    own_dir = workdir is None
    work = Path(tempfile.mkdtemp(prefix="canlink-uml-") if own_dir else workdir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    for name in ("stage", "output", "rc", "console"):
        with contextlib.suppress(FileNotFoundError):
            (work / name).unlink()
    init = work / "init.sh"
    init.write_text(_init_script(work, command, cwd_p, venv_p, dict(env or {})))
    init.chmod(0o755)
    (work / "uml").mkdir(exist_ok=True)
    argv = [
        kernel_path() or KERNEL,
        f"mem={mem_mb}M",
        "root=/dev/root",
        "rootfstype=hostfs",
        "rootflags=/",
        "rw",
        f"init={init}",
        f"uml_dir={work / 'uml'}",
        "con=null",
        "con0=fd:0,fd:1",
    ]
    t0 = time.monotonic()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = None
    try:
        with open(work / "console", "wb") as console:
            proc = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=console,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                cwd=work,
            )
        _wait(proc, work / "output", t0 + timeout_s, on_output)
        elapsed = time.monotonic() - t0
        output, console_text = _read(work / "output"), _read(work / "console")
        if proc.returncode is None:
            _kill_group(proc)
            raise GuestError(
                f"guest timed out after {timeout_s:.0f} s (stage: {_stage(work)}); killed",
                output=output,
                console=console_text,
            )
        rc_text = _read(work / "rc").strip()
        if not rc_text.isdigit():
            raise GuestError(
                f"guest exited (status {proc.returncode}) without running the command "
                f"(stage: {_stage(work)})",
                output=output,
                console=console_text,
            )
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        return GuestResult(int(rc_text), output, console_text, elapsed, cpu)
    finally:
        if proc is not None and proc.poll() is None:
            _kill_group(proc)
        elif proc is not None:
            # the guest's helper processes share its group; none must outlive it
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
        if own_dir:
            shutil.rmtree(work, ignore_errors=True)


def _stage(work: Path) -> str:
    lines = [s for s in _read(work / "stage").splitlines() if s.strip()]
    if not lines:
        return "kernel did not start init"
    errors = [s for s in lines if s.startswith("error:")]
    return errors[0] if errors else lines[-1]


def _wait(
    proc: subprocess.Popen,
    output: Path,
    deadline: float,
    on_output: Callable[[str], None] | None,
) -> None:
    """Wait for the guest until `deadline` (monotonic), feeding new output to on_output."""
    if on_output is None:
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        return
    pos = 0
    stop = threading.Event()

    def pump() -> None:
        nonlocal pos
        try:
            with open(output, "rb") as f:
                f.seek(pos)
                chunk = f.read()
        except OSError:
            return
        if chunk:
            pos += len(chunk)
            on_output(chunk.decode(errors="replace"))

    while not stop.is_set():
        try:
            proc.wait(timeout=min(0.5, max(0.0, deadline - time.monotonic())))
            stop.set()
        except subprocess.TimeoutExpired:
            if time.monotonic() >= deadline:
                stop.set()
        pump()


def _checkout() -> Path:
    return Path(__file__).resolve().parent.parent


EXAMPLES = """examples:
  python -m canlink.uml -- ip -details link show vcan0
  python -m canlink.uml -- 'candump -L -n 1 vcan0 & sleep 1; cansend vcan0 123##1.0011; wait'
  python -m canlink.uml --timeout 300 -- hil run --bus socketcan:vcan0 --duration 3
  python -m canlink.uml -- python -m pytest -q -m socketcan tests/test_socketcan.py

The command runs with /bin/sh -c in the current directory (it must be on the host's file system;
the guest sees the host's / as its root), the venv of this Python first on PATH. The exit status
is the command's; 2 if the guest could not run it (the reason on one line). Needs
`apt-get install user-mode-linux kmod can-utils`.
"""


def main(argv: list[str] | None = None) -> int:
    """``python -m canlink.uml [--timeout S] [--mem MB] -- COMMAND...``."""
    p = argparse.ArgumentParser(
        prog="python -m canlink.uml",
        description="Boot a user-mode Linux guest with vcan0 up (SocketCAN, CAN FD mtu 72) and "
        "run a command in it, in this checkout with this venv; print its output, exit with its "
        "status.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--timeout", type=float, default=600.0, metavar="S",
                   help="wall-clock limit for boot + command, seconds (default 600)")  # fmt: skip
    p.add_argument("--mem", type=int, default=2048, metavar="MB",
                   help="guest memory in MB (default 2048)")  # fmt: skip
    p.add_argument("--cwd", default=None, metavar="DIR",
                   help="directory to run in (default: the current one)")  # fmt: skip
    p.add_argument("command", nargs=argparse.REMAINDER, help="command and arguments")
    args = p.parse_args(argv)
    cmd = list(args.command)
    if cmd and cmd[0] == "--":
        cmd = cmd[1:]
    if not cmd:
        print(
            "python -m canlink.uml: no command given; e.g. -- ip link show vcan0", file=sys.stderr
        )
        return 2
    command = cmd[0] if len(cmd) == 1 else shlex.join(cmd)

    def echo(text: str) -> None:
        sys.stdout.write(text)
        sys.stdout.flush()

    try:
        res = run_in_guest(
            command, cwd=args.cwd, timeout_s=args.timeout, mem_mb=args.mem, on_output=echo
        )
    except GuestError as exc:
        print(f"python -m canlink.uml: {exc}", file=sys.stderr)
        return 2
    print(f"[guest: exit {res.returncode}, {res.elapsed_s:.1f} s wall, {res.cpu_s:.1f} s host CPU]",
          file=sys.stderr)  # fmt: skip
    return res.returncode


if __name__ == "__main__":
    sys.exit(main())
