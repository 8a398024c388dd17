"""One campaign cell where it runs (a Dask worker, or a thread of `hil campaign`): a soak.

The soak is reached only through its command line, run by this machine's interpreter
(`sys.executable -m hil.cli soak` here is the worker's own environment, the one that imported
this module, never the client's path):

    hil soak ARGS --json --bus BUS --report W/NAME.json --junit W/NAME.junit.xml
             (--log W/NAME.mcap | --no-log)

W is a scratch folder of this machine (the Dask worker's local directory, else TMPDIR), so a
worker needs no access to the client's disk. The report and the JUnit text go back to the
client in the result; the MCAP log(s) either go back as bytes (the client writes them under
its --out) or, when the client names a store (an fsspec URL both can reach), are written there
by this worker.

Process tree, so that a dead worker leaves no soak running (an orphaned soak keeps two cores
busy until its end):

    worker thread -> guard (`python -m hil.campaign_run guard PID -- ...`, own session)
                          -> hil soak -> emulator, controller, recorder (spawned by the soak)

The guard is the leader of its own process group, which every process of the soak inherits.
It asks the kernel for SIGTERM when the thread that started it dies (PR_SET_PDEATHSIG, Linux)
and also polls its parent pid (any POSIX); either way it SIGKILLs its whole group. A timeout or
a cancel on the worker side SIGKILLs the same group. After a normal end it reaps what the soak
left in the group.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

#: the Dask worker resource one soak holds (`dask worker --resources soak=N`, N = cores // 2)
SOAK_RESOURCE = "soak"
#: Dask event topic: one event per attempt of a cell (`Client.get_events(TOPIC)`)
TOPIC = "hil-campaign"
#: `hil soak` flags that the campaign sets itself, never a cell
RESERVED_FLAGS = ("--bus", "--json", "--report", "--junit", "--log", "--no-log")
#: placeholder of a shipped file's worker-side path in a cell's arguments
FILE_MARK = "{hil-file:%d}"


@dataclass
class CellTask:
    """One cell as sent to the machine that runs it (plain data, picklable).

    args: extra `hil soak` arguments (shipped files as FILE_MARK placeholders); bus: the
    cell's own bus spec; name: stem of the artefact files; store: fsspec URL or local folder
    where this machine writes the MCAP log itself (None: send the log back as bytes); marker:
    a file the client wrote in the store (the worker must see it, else the store is not
    shared); files: (basename, content, client path) per placeholder; timeout_s: wall limit of
    the soak; expect: the client's contract_versions() (None: do not check); scratch: folder
    for the soak's working folder (None: the Dask worker's local directory, else TMPDIR).
    """

    index: int
    name: str
    args: list[str]
    bus: str
    log: bool = False
    store: str | None = None
    marker: str | None = None
    files: list[tuple[str, bytes, str]] = field(default_factory=list)
    timeout_s: float = 3600.0
    expect: dict[str, str] | None = None
    token: str = ""
    scratch: str | None = None


def contract_versions() -> dict[str, str]:
    """What two machines must share to be in one campaign: the package version and the DBCs
    (sha256 of each profile's DBC file, first 16 hex digits)."""
    from importlib.metadata import PackageNotFoundError, version

    from canlink.contract import dbc_path

    try:
        pkg = version("hoap3-hil")
    except PackageNotFoundError:
        pkg = "not installed"
    out = {"hoap3-hil": pkg}
    for profile in ("fd", "classic"):
        out[f"dbc {profile}"] = hashlib.sha256(dbc_path(profile).read_bytes()).hexdigest()[:16]
    return out


def worker_info() -> dict:
    """contract_versions() plus where this process runs (host, pid, interpreter)."""
    return {
        **contract_versions(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "python": sys.executable,
    }


def version_mismatch(expect: dict[str, str], got: dict[str, str]) -> str:
    """'' if equal, else 'hoap3-hil 0.2.0 (client 0.1.0); dbc fd 12ab.. (client 34cd..)'."""
    return "; ".join(f"{k} {got.get(k)} (client {v})" for k, v in expect.items() if got.get(k) != v)


def soak_command(args: list[str], bus: str, workdir: str, name: str, log: bool) -> list[str]:
    """The soak's argv on this machine (this interpreter), artefacts in `workdir`."""
    argv = [sys.executable, "-m", "hil.cli", "soak", *args, "--json", "--bus", bus]
    argv += ["--report", os.path.join(workdir, f"{name}.json")]
    argv += ["--junit", os.path.join(workdir, f"{name}.junit.xml")]
    argv += ["--log", os.path.join(workdir, f"{name}.mcap")] if log else ["--no-log"]
    return argv


def _dask_worker():
    try:
        from distributed import get_worker

        return get_worker()
    except (ImportError, ValueError):
        return None


class _Cancel:
    """Polls the cancel signal: a threading.Event (local) or a Dask Event name."""

    def __init__(self, cancel) -> None:
        self.cancel, self.event, self.next_s = cancel, None, 0.0

    def __call__(self) -> bool:
        if self.cancel is None:
            return False
        if isinstance(self.cancel, threading.Event):
            return self.cancel.is_set()
        now = time.monotonic()
        if now < self.next_s:
            return False
        self.next_s = now + 2.0
        try:
            if self.event is None:
                from distributed import Event

                self.event = Event(self.cancel)
            return bool(self.event.is_set())
        except Exception:  # the scheduler is away: keep running, Dask decides
            return False


def _kill_group(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def run_cell(task: CellTask, cancel=None) -> dict:
    """Run one cell; never raises for the soak's own failures (they are rows, not reruns).

    Returns index, name, worker (Dask address or 'local'), host, python, pid (of the guard),
    exit_code (None if it did not end by itself), error ('' or one line), report (the full
    --report JSON, its 'log' rewritten to the final paths or basenames), junit (text),
    files ({basename: bytes}, the logs when no store), log (final paths in the store),
    start_unix_s / end_unix_s (the soak process's wall-clock interval).
    """
    w = _dask_worker()
    res: dict = {
        "index": task.index,
        "name": task.name,
        "worker": w.address if w is not None else "local",
        "host": socket.gethostname(),
        "python": sys.executable,
        "pid": None,
        "exit_code": None,
        "error": "",
        "report": None,
        "junit": None,
        "files": {},
        "log": [],
        "start_unix_s": None,
        "end_unix_s": None,
    }
    workdir = None
    try:
        if task.expect is not None:
            bad = version_mismatch(task.expect, contract_versions())
            if bad:
                res["error"] = f"worker {res['worker']} runs another contract: {bad}"
                return res
        fs = root = None
        if task.store is not None:
            import fsspec

            fs, root = fsspec.core.url_to_fs(task.store)
            if task.marker is not None and not fs.exists(task.marker):
                res["error"] = (
                    f"worker {res['worker']} ({res['host']}) cannot see the store "
                    f"{task.store!r} the client wrote to (a file:// folder must be shared)"
                )
                return res
        scratch = task.scratch or (w.local_directory if w is not None else None)
        workdir = tempfile.mkdtemp(prefix=f".hil-{task.name}-", dir=scratch)
        args, shipped = list(task.args), {}
        for k, (base, data, client_path) in enumerate(task.files):
            here = os.path.join(workdir, f"in{k}", base)
            os.makedirs(os.path.dirname(here))
            with open(here, "wb") as f:
                f.write(data)
            args = [a.replace(FILE_MARK % k, here) for a in args]
            shipped[here] = client_path
        argv = soak_command(args, task.bus, workdir, task.name, task.log)
        _run_guarded(argv, workdir, task, res, _Cancel(cancel), w)
        _collect(task, workdir, res, fs, root, shipped)
    except Exception as exc:  # this machine's trouble (disk, store): one line, not a rerun
        text = str(exc).strip().splitlines()
        res["error"] = f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")
    finally:
        if workdir is not None:
            shutil.rmtree(workdir, ignore_errors=True)
    return res


def _run_guarded(argv, workdir, task, res, cancelled, w) -> None:
    out_path, err_path = os.path.join(workdir, "stdout"), os.path.join(workdir, "stderr")
    guard = [sys.executable, "-m", "hil.campaign_run", "guard", str(os.getpid()), "--", *argv]
    with open(out_path, "wb") as fo, open(err_path, "wb") as fe:
        res["start_unix_s"] = time.time()
        p = subprocess.Popen(
            guard, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe, cwd=workdir,
            start_new_session=True,
        )  # fmt: skip
        res["pid"] = p.pid
        if w is not None:
            w.log_event(
                TOPIC,
                {"token": task.token, "cell": task.index, "worker": w.address, "pid": p.pid,
                 "t_unix_s": res["start_unix_s"]},
            )  # fmt: skip
        deadline = time.monotonic() + task.timeout_s
        while True:
            try:
                rc = p.wait(timeout=0.5)
                break
            except subprocess.TimeoutExpired:
                why = None
                if time.monotonic() > deadline:
                    why = f"timed out after {task.timeout_s:.0f} s (timeout_s)"
                elif cancelled():
                    why = "cancelled"
                if why is not None:
                    _kill_group(p.pid)
                    p.wait()
                    _wait_gone(p.pid)
                    res["end_unix_s"] = time.time()
                    res["error"] = why
                    return
    res["end_unix_s"] = time.time()
    res["exit_code"] = rc
    with open(out_path, "rb") as f:
        lines = f.read().decode(errors="replace").strip().splitlines()
    rep_path = os.path.join(workdir, f"{task.name}.json")
    rep = None
    if os.path.exists(rep_path):
        with open(rep_path) as f:
            rep = json.load(f)
    elif lines:
        try:
            rep = json.loads(lines[-1])
        except json.JSONDecodeError:
            rep = None
    res["report"] = rep
    if rep is None:
        with open(err_path, "rb") as f:
            err = f.read().decode(errors="replace").strip().splitlines()
        err = [e for e in err if e.strip()]
        if rc >= 128 and not err:
            res["error"] = f"soak killed by signal {rc - 128}"
        else:
            res["error"] = err[-1].strip() if err else f"soak exited {rc} with no report"


def _collect(task: CellTask, workdir: str, res: dict, fs, root, shipped: dict) -> None:
    rep = res["report"]
    junit = os.path.join(workdir, f"{task.name}.junit.xml")
    if os.path.exists(junit):
        with open(junit) as f:
            res["junit"] = f.read()
    if rep is None:
        return
    for here, client_path in shipped.items():  # the report names the client's files
        for k in ("ramp", "faults"):
            if isinstance(rep.get(k), str):
                rep[k] = rep[k].replace(here, client_path)
    logs = rep.get("log") or []
    logs = [logs] if isinstance(logs, str) else logs
    final = []
    for p in logs:
        if not (isinstance(p, str) and os.path.exists(p)):
            continue
        base = os.path.basename(p)
        if fs is None:
            with open(p, "rb") as f:
                res["files"][base] = f.read()
            final.append(base)
        else:
            dest = f"{root.rstrip('/')}/{base}"
            fs.makedirs(root, exist_ok=True)
            if "://" in str(task.store):
                fs.put_file(p, dest)
                final.append(fs.unstrip_protocol(dest))
            else:  # a local folder: a rename when the scratch folder is inside it
                shutil.move(p, dest)
                final.append(dest)
    rep["log"] = final
    res["log"] = final if fs is not None else []


# -- the guard ---------------------------------------------------------------------------


def _pdeathsig(sig: int) -> None:
    """Ask Linux for `sig` when the thread that started this process dies (else: no-op)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(sig), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _group_members(pgid: int) -> list[int]:
    """Pids in process group `pgid` (Linux /proc), this process excluded."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            out.append(int(d))
    return out


def _wait_gone(pgid: int, timeout_s: float = 10.0) -> None:
    """Wait until no live process is left in group `pgid` (SIGKILLed ones take a moment)."""
    t0 = time.monotonic()
    while os.path.isdir("/proc") and _group_members(pgid) and time.monotonic() - t0 < timeout_s:
        time.sleep(0.05)


def guard_main(argv: list[str]) -> int:
    """`guard PARENT_PID -- CMD...`: run CMD in this process group; the group dies with us."""
    if len(argv) < 4 or argv[0] != "guard" or argv[2] != "--" or not argv[1].isdigit():
        print("usage: python -m hil.campaign_run guard PARENT_PID -- CMD...", file=sys.stderr)
        return 2
    parent, cmd = int(argv[1]), argv[3:]
    pgid = os.getpgrp()

    def die(*_):
        os.killpg(pgid, signal.SIGKILL)  # the soak, its children and this guard

    for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        signal.signal(s, die)
    _pdeathsig(signal.SIGTERM)
    if os.getppid() != parent:  # the parent died before the line above
        die()
    child = subprocess.Popen(cmd)
    while True:
        try:
            rc = child.wait(timeout=0.5)
            break
        except subprocess.TimeoutExpired:
            if os.getppid() != parent:
                die()
    for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        signal.signal(s, signal.SIG_IGN)
    if os.path.isdir("/proc"):
        for pid in _group_members(pgid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    else:
        os.killpg(pgid, signal.SIGTERM)
    return rc if rc >= 0 else 128 - rc


if __name__ == "__main__":
    sys.exit(guard_main(sys.argv[1:]))
