"""Shared pytest hooks."""

from __future__ import annotations

# --- socketcan: tests marked `socketcan` run in a user-mode Linux guest (canlink/uml.py) -------
#
# Where AF_CAN and vcan0 exist (a Linux host with vcan, or inside the guest) the tests run as
# usual. Elsewhere, when `linux.uml` and can-utils are installed, each one is replaced by a
# GuestItem of the same node id: the first to run boots ONE guest that runs all of them with
# pytest (results as JSON lines on the host's file system); each GuestItem then passes or fails
# with its test's result and output from the guest. With neither, they skip with a reason that
# names the packages.
import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

GUEST_ENV = "HIL_UML_GUEST"  # set inside the guest: never boot another one from there
REPORT_ENV = "HIL_UML_REPORT"  # inside the guest: JSON-lines file of per-test results
TIMEOUT_ENV = "HIL_UML_TIMEOUT_S"  # wall-clock limit of the whole guest (default 900 s)
CAN_UTILS = ("candump", "canplayer", "cansend")
_WARM_PORT = 20000 + (os.getpid() * 17 + 11000) % 20000
_GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"


def _local_socketcan() -> bool:
    return hasattr(socket, "AF_CAN") and os.path.exists("/sys/class/net/vcan0")


def _guest_unavailable() -> str | None:
    from canlink.uml import INSTALL_HINT, unavailable_reason

    reason = unavailable_reason()
    if reason is None:
        missing = [t for t in CAN_UTILS if shutil.which(t) is None]
        if missing:
            reason = f"no {', '.join(missing)} (can-utils; {INSTALL_HINT})"
    return reason


class GuestItem(pytest.Item):
    """Stands for a `socketcan` test on the host; its result comes from the guest."""

    def runtest(self) -> None:
        run = _guest_run(self.session)
        if run["error"]:
            pytest.fail(f"{run['error']}\n{run['tail']}", pytrace=False)
        res = run["results"].get(self.nodeid)
        if res is None or (res["outcome"] == "passed" and not res["called"]):
            pytest.fail(f"no result from the guest for {self.nodeid}\n{run['tail']}", False)
        if res["outcome"] == "failed":
            pytest.fail(f"failed in the user-mode Linux guest:\n{res['text']}", pytrace=False)
        if res["outcome"] == "skipped":
            pytest.fail(f"skipped in the guest (must run there): {res['text']}", pytrace=False)

    def reportinfo(self):
        return self.path, None, f"{self.name} [in a user-mode Linux guest]"


@pytest.hookimpl(trylast=True)  # after -m/-k deselection: the guest runs only what is selected
def pytest_collection_modifyitems(config, items):
    marked = [i for i, it in enumerate(items) if it.get_closest_marker("socketcan")]
    if not marked or _local_socketcan() or os.environ.get(GUEST_ENV):
        return
    reason = _guest_unavailable()
    if reason is not None:
        skip = pytest.mark.skipif(
            True, reason=f"SocketCAN tests need AF_CAN and vcan0, or a user-mode Linux guest: "
            f"{reason}"
        )  # fmt: skip
        for i in marked:
            items[i].add_marker(skip, append=False)  # before the tests' own skipif marks
        return
    timeout_s = float(os.environ.get(TIMEOUT_ENV, "900"))
    for i in marked:
        old = items[i]
        new = GuestItem.from_parent(old.parent, name=old.name)
        new.add_marker("socketcan")
        new.add_marker(pytest.mark.timeout(timeout_s + 120))  # the first one waits for all
        items[i] = new


def _warm_numba_caches(root: Path, work: Path) -> None:
    """Compile the project's numba kernels on the host first (cache=True writes them beside the
    sources): the guest, several times slower, would otherwise spend minutes compiling."""
    log = work / "warm.mcap"
    spec = f"udp_multicast:{_GROUP}@{_WARM_PORT}"
    hil = [sys.executable, "-m", "hil.cli"]
    for argv in (
        ["run", "--duration", "0.1", "--bus", spec, "--log", str(log), "--json"],
        ["analyze", str(log), "--no-plots", "--json", "--out", str(work / "warm_report")],
    ):
        subprocess.run(hil + argv, cwd=root, capture_output=True, timeout=600, check=False)


def _guest_run(session) -> dict:
    """Boot the guest once per session and run every GuestItem there; cached on the config."""
    config = session.config
    cached = getattr(config, "_hil_guest_run", None)
    if cached is not None:
        return cached
    from canlink.uml import GuestError, run_in_guest

    root = Path(config.rootpath)
    nodeids = [it.nodeid for it in session.items if isinstance(it, GuestItem)]
    work = Path(tempfile.mkdtemp(prefix="hil-guest-"))
    report = work / "results.jsonl"
    run = {"error": None, "tail": "", "results": {}, "elapsed_s": None, "n": len(nodeids)}
    t0 = time.monotonic()
    try:
        _warm_numba_caches(root, work)
        run["warm_s"] = time.monotonic() - t0
        cmd = " ".join(
            [f"{sys.executable} -m pytest -q -p no:cacheprovider -o addopts=-ra"]
            + [f"--basetemp={work / 'basetemp'}"]
            + [shlex.quote(n) for n in nodeids]
        )
        timeout_s = float(os.environ.get(TIMEOUT_ENV, "900"))
        env = {GUEST_ENV: "1", REPORT_ENV: str(report), "PYTHONDONTWRITEBYTECODE": "1"}
        try:
            res = run_in_guest(cmd, cwd=root, env=env, timeout_s=timeout_s)
            out, console = res.output, res.console
            run["elapsed_s"], run["cpu_s"] = res.elapsed_s, res.cpu_s
        except GuestError as exc:
            run["error"] = f"user-mode Linux guest: {exc}"
            out, console = exc.output, exc.console
        run["tail"] = (
            "--- guest pytest output (tail) ---\n" + "\n".join(out.splitlines()[-60:])
            + "\n--- guest console (tail) ---\n" + "\n".join(console.splitlines()[-15:])
        )  # fmt: skip
        run["results"] = _collect(report)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    config._hil_guest_run = run
    return run


def _collect(report: Path) -> dict:
    """{nodeid: {"outcome", "text", "duration_s"}} from the guest's JSON lines (one per phase)."""
    results: dict[str, dict] = {}
    try:
        lines = report.read_text().splitlines()
    except OSError:
        return results
    for line in lines:
        r = json.loads(line)
        cur = results.setdefault(
            r["nodeid"], {"outcome": "passed", "text": "", "duration_s": 0.0, "called": False}
        )
        cur["duration_s"] += r["duration_s"]
        cur["called"] |= r["when"] == "call"
        if r["outcome"] == "failed" or (r["outcome"] == "skipped" and cur["outcome"] != "failed"):
            cur["outcome"] = r["outcome"]
            cur["text"] += f"[{r['when']}] {r['text']}\n"
    return results


def pytest_runtest_logreport(report):
    path = os.environ.get(REPORT_ENV)
    if not path:
        return
    text = report.longreprtext if report.outcome != "passed" else ""
    if report.outcome == "skipped" and isinstance(report.longrepr, tuple):
        text = str(report.longrepr[2])
    for name, content in report.sections:
        if report.outcome == "failed" and content.strip():
            text += f"\n--- {name} ---\n{content}"
    line = {"nodeid": report.nodeid, "when": report.when, "outcome": report.outcome}
    line.update(text=text, duration_s=report.duration)
    with open(path, "a") as f:
        f.write(json.dumps(line) + "\n")


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    run = getattr(config, "_hil_guest_run", None)
    if run is None or run["elapsed_s"] is None:
        return
    w = terminalreporter.write_line
    w(f"socketcan: {run['n']} tests ran in a user-mode Linux guest: {run['elapsed_s']:.0f} s wall, "
      f"{run['cpu_s']:.0f} s host CPU (boot and power-off included; numba warm-up on the host "
      f"before: {run.get('warm_s', 0):.0f} s); wall time of each test in the guest:")  # fmt: skip
    for nodeid, r in sorted(run["results"].items(), key=lambda kv: -kv[1]["duration_s"]):
        w(f"  {r['duration_s']:6.1f} s  {r['outcome']:<7}  {nodeid}")


# --- end socketcan ---------------------------------------------------------------------------
