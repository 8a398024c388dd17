"""`hil campaign --address` / run_cells on a real Dask cluster, as on machines sharing no disk.

`dask scheduler` and `dask worker` run as separate subprocesses on 127.0.0.1 (the worker as
`python -m distributed.cli.dask_worker`, the program behind `dask worker`, so that it runs
under its relocated interpreter path: the `dask` script's shebang names the client's). Every
worker runs in its own mount namespace (`unshare -m`) where a tmpfs hides the folder holding
the client's --out, and where the client's interpreter path (sys.prefix) is hidden too, the
environment being bind-mounted at another path: the worker has its own working directory,
TMPDIR, Dask local directory and interpreter path, and cannot read or write the client's files.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET

import pytest

distributed = pytest.importorskip("dask.distributed")

from hil.campaign import run_cells  # noqa: E402
from hil.campaign_run import contract_versions  # noqa: E402

_SLOT = os.getpid() % 9
DASK_PORT = 18900 + 10 * _SLOT  # 10 ports per session: 2 schedulers, 4 workers x (worker, nanny)
SOAK_PORT = 33000 + 20 * (os.getpid() % 90)  # 20 udp ports per session
VENV = sys.prefix if sys.prefix != sys.base_prefix else None


def _unshare_reason() -> str | None:
    if shutil.which("unshare") is None:
        return "unshare (util-linux) is not installed"
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = subprocess.run(
            ["unshare", "-m", "sh", "-c", f'mount -t tmpfs tmpfs "{d}"'],
            capture_output=True, text=True,
        )  # fmt: skip
    if p.returncode != 0:
        return f"unshare -m with a tmpfs mount is not permitted here ({p.stderr.strip()})"
    return None


_REASON = _unshare_reason()
pytestmark = pytest.mark.skipif(_REASON is not None, reason=_REASON or "")


# -- processes ----------------------------------------------------------------------------


def _stat(pid: int) -> tuple[int, int, int] | None:
    """(ppid, session id, start time in ticks) of a live pid, None if gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    if fields[0] == "Z":
        return None
    return int(fields[1]), int(fields[3]), int(fields[19])


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _pids() -> list[int]:
    return [int(d) for d in os.listdir("/proc") if d.isdigit()]


def _in_session(sid: int) -> list[int]:
    return [p for p in _pids() if (s := _stat(p)) is not None and s[1] == sid]


def _ancestors(pid: int) -> list[int]:
    out = []
    while pid > 1 and (s := _stat(pid)) is not None:
        pid = s[0]
        out.append(pid)
    return out


def _wait_port(port: int, proc: subprocess.Popen, what: str, timeout_s: float = 60) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited with {proc.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"{what} did not listen on {port} within {timeout_s} s")


def _scheduler(port: int, logdir) -> subprocess.Popen:
    log = open(logdir / f"scheduler-{port}.log", "wb")
    p = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
         "--port", str(port), "--no-dashboard"],
        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    _wait_port(port, p, "dask scheduler")
    return p


def _worker(
    address: str,
    name: str,
    ports: tuple[int, int],
    hide: str,
    logdir,
    *,
    pythonpath=None,
    binds: tuple[tuple[str, str], ...] = (),
) -> tuple[subprocess.Popen, str]:
    """A `dask worker --nthreads 2 --resources soak=1` in its own mount namespace, where a
    tmpfs over `hide` hides the client's folder and, if the client runs in a venv, its path
    (the venv bind-mounted at HOME/env). `binds`: (file, target) bind mounts, applied after.
    Returns the process (the nanny) and the worker's interpreter path."""
    home = os.path.join(hide, name)
    py = sys.executable
    script = [f'mount -t tmpfs tmpfs "{hide}"', f'mkdir -p "{home}/tmp" "{home}/env"']
    if VENV is not None:
        py = os.path.join(home, "env", os.path.relpath(sys.executable, VENV))
        script += [f'mount --bind "{VENV}" "{home}/env"', f'mount -t tmpfs tmpfs "{VENV}"']
    script += [f'mount --bind "{src}" "{dst}"' for src, dst in binds]
    script += [
        f'cd "{home}"',
        f'export TMPDIR="{home}/tmp"',
        f'exec "{py}" -m distributed.cli.dask_worker {address} --host 127.0.0.1 --nthreads 2 '
        f'--resources soak=1 --local-directory "{home}/dask" --no-dashboard --name {name} '
        f"--worker-port {ports[0]} --nanny-port {ports[1]}",
    ]
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join([pythonpath, env.get("PYTHONPATH", "")]).strip(":")
    log = open(logdir / f"{name}.log", "wb")
    p = subprocess.Popen(
        ["unshare", "-m", "sh", "-ec", "\n".join(script)],
        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    return p, py


def _wait_workers(address: str, n: int, procs, timeout_s: float = 90) -> dict:
    with distributed.Client(address, timeout=30) as c:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            ws = c.scheduler_info()["workers"]
            if len(ws) >= n:
                return {w["name"]: a for a, w in ws.items()}
            for p in procs:
                assert p.poll() is None, f"a dask worker exited with {p.returncode}"
            time.sleep(0.3)
    raise RuntimeError(f"{n} workers did not join {address} within {timeout_s} s")


def _stop(*procs: subprocess.Popen, kill: bool = False) -> None:
    """End processes this module started (SIGKILL for workers: their soaks die with them)."""
    for p in procs:
        if p.poll() is None:
            p.kill() if kill else p.terminate()
    for p in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two workers (w0, w1), each worker with the client's folder hidden."""
    base = tmp_path_factory.mktemp("cluster")
    (base / "client").mkdir()
    logs = tmp_path_factory.mktemp("cluster-logs")
    sched = _scheduler(DASK_PORT, logs)
    address = f"tcp://127.0.0.1:{DASK_PORT}"
    workers, pythons = {}, {}
    try:
        for k, name in enumerate(("w0", "w1")):
            ports = (DASK_PORT + 2 + 2 * k, DASK_PORT + 3 + 2 * k)
            workers[name], pythons[name] = _worker(address, name, ports, str(base), logs)
        addrs = _wait_workers(address, 2, list(workers.values()))
        yield {
            "address": address,
            "client": base / "client",
            "procs": workers,
            "python": pythons,
            "addrs": addrs,
            "logs": logs,
        }
    finally:
        _stop(*workers.values(), kill=True)
        _stop(sched)


def _run_cli(args, cwd, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", "campaign", *args],
        capture_output=True, text=True, timeout=timeout, cwd=cwd,
    )  # fmt: skip


def _intervals_do_not_overlap(rows) -> None:
    by_worker: dict[str, list[tuple[float, float]]] = {}
    for r in rows:
        by_worker.setdefault(r["worker"], []).append(
            (float(r["start_unix_s"]), float(r["end_unix_s"]))
        )
    for w, iv in by_worker.items():
        iv.sort()
        for (a0, a1), (b0, _b1) in zip(iv, iv[1:], strict=False):
            assert a1 <= b0, f"{w} ran two soaks at once: {a0}-{a1} and {b0}"


# -- tests -------------------------------------------------------------------------------


def test_unreachable_address_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    spec = tmp_path / "c.toml"
    spec.write_text('duration = "2"\nfaults = ["none"]\n')
    address = f"tcp://127.0.0.1:{DASK_PORT + 1}"  # nothing listens there
    p = _run_cli([str(spec), "--address", address, "--connect-timeout", "1"], tmp_path)
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1, p.stderr
    assert f"--address {address!r}: cannot connect (Timed out" in err[0], err
    from hil.cli import main

    monkeypatch.chdir(tmp_path)  # where the default --out would go
    for bad in ("nonsense", "tcp://127.0.0.1", "http://127.0.0.1:8786", "tcp://h:99999"):
        assert main(["campaign", str(spec), "--address", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--address {bad!r}: cannot connect" in err[0], err
    assert not [q for q in tmp_path.iterdir() if q.name.startswith("campaign-")]  # no output


def test_no_workers_then_workers_of_another_contract_are_refused(tmp_path, tmp_path_factory):
    """A scheduler alone times out with a clear error; then one worker with another package
    version and one with another DBC join it: the client refuses both, naming them."""
    port = DASK_PORT + 1
    logs = tmp_path_factory.mktemp("contract-logs")
    sched = _scheduler(port, logs)
    address = f"tcp://127.0.0.1:{port}"
    spec = tmp_path / "client" / "c.toml"
    spec.parent.mkdir()
    spec.write_text(f'duration = "2"\nfaults = ["none"]\nport_base = {SOAK_PORT + 18}\n')
    workers = []
    try:
        t0 = time.monotonic()
        p = _run_cli([str(spec), "--address", address, "--connect-timeout", "3"], tmp_path)
        err = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(err) == 1, p.stderr
        assert "no worker offers the soak resource after 3 s" in err[0], err
        assert "--resources soak=" in err[0] and time.monotonic() - t0 < 60
        # another version: a hoap3-hil 9.9.9 distribution first on the worker's path
        fake = tmp_path_factory.mktemp("fake-dist")  # outside the folder workers cannot see
        (fake / "hoap3_hil-9.9.9.dist-info").mkdir(parents=True)
        (fake / "hoap3_hil-9.9.9.dist-info" / "METADATA").write_text(
            "Metadata-Version: 2.1\nName: hoap3-hil\nVersion: 9.9.9\n"
        )
        # another DBC: the fd DBC with a signal widened, mounted over the packaged one
        from canlink.contract import dbc_path

        dbc = dbc_path("fd").read_text()
        other = dbc.replace("SG_ CNT : 16|8@1+ (1,0) [0|255]", "SG_ CNT : 16|8@1+ (1,0) [0|15]", 1)
        assert other != dbc
        other_dbc = tmp_path_factory.mktemp("other-dbc") / "hoap3_fd.dbc"
        other_dbc.write_text(other)
        for k, (name, kw) in enumerate(
            (
                ("vers", {"pythonpath": str(fake)}),
                ("dbc", {"binds": ((str(other_dbc), str(dbc_path("fd"))),)}),
            )
        ):
            ports = (DASK_PORT + 6 + 2 * k, DASK_PORT + 7 + 2 * k)
            workers.append(_worker(address, name, ports, str(tmp_path), logs, **kw)[0])
        addrs = _wait_workers(address, 2, workers)
        p = _run_cli([str(spec), "--address", address, "--connect-timeout", "10"], tmp_path)
        err = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(err) == 1, p.stderr
        mine = contract_versions()
        assert "2 of 2 workers run another contract" in err[0], err
        assert f"{addrs['vers']} " in err[0] and "hoap3-hil 9.9.9" in err[0], err
        assert f"{addrs['dbc']} " in err[0], err
        assert f"dbc fd {mine['dbc fd']}" not in err[0].split(addrs["dbc"])[1], err
        assert not (tmp_path / "client" / "results.csv").exists()
        # a worker that joins after the check: the run itself refuses, a row and no soak
        from hil.campaign_run import CellTask, run_cell

        with distributed.Client(address, timeout=30) as c:
            task = CellTask(index=0, name="cell0000", args=["--duration", "2"], bus="virtual:x",
                            expect=mine)  # fmt: skip
            fut = c.submit(run_cell, task, workers=[addrs["vers"]], resources={"soak": 1})
            r = fut.result(timeout=60)
        assert r["error"] == (
            f"worker {addrs['vers']} runs another contract: hoap3-hil 9.9.9 "
            f"(client {mine['hoap3-hil']})"
        ), r
        assert r["start_unix_s"] is None and r["report"] is None  # no soak was started
    finally:
        _stop(*workers, kill=True)
        _stop(sched)


def test_a_cluster_left_without_workers_aborts_with_one_line(tmp_path, tmp_path_factory):
    """The only worker dies mid-soak and none comes back: after --connect-timeout the client
    stops with a one-line error instead of waiting forever (exit 2)."""
    port = DASK_PORT + 1
    logs = tmp_path_factory.mktemp("abort-logs")
    sched = _scheduler(port, logs)
    address = f"tcp://127.0.0.1:{port}"
    spec = tmp_path / "client" / "c.toml"
    spec.parent.mkdir()
    soak_port = SOAK_PORT + 17
    spec.write_text(f'duration = "60"\nfaults = ["none"]\nport_base = {soak_port}\n')
    w = None
    try:
        w = _worker(address, "alone", (DASK_PORT + 6, DASK_PORT + 7), str(tmp_path), logs)[0]
        _wait_workers(address, 1, [w])
        p = subprocess.Popen(
            [sys.executable, "-m", "hil.cli", "campaign", str(spec), "--address", address,
             "--connect-timeout", "3", "--out", str(tmp_path / "client" / "out")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        )  # fmt: skip
        try:
            t0, found = time.monotonic(), None
            while found is None and time.monotonic() - t0 < 120 and p.poll() is None:
                found = _soak_on(soak_port, {w.pid})
                time.sleep(0.3)
            assert found is not None, p.poll()
            os.kill(w.pid, signal.SIGKILL)
            t_kill = time.monotonic()
            _out, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
        assert time.monotonic() - t_kill < 20
        lines = [e for e in err.strip().splitlines() if "hil campaign:" in e and "|" not in e]
        assert p.returncode == 2 and len(lines) == 1, err
        assert "no worker has offered the soak resource for" in lines[0], lines
        assert "0 of 1 runs finished (kept)" in lines[0], lines
    finally:
        _stop(*([w] if w else []), kill=True)
        _stop(sched)


@pytest.mark.slow
def test_a_2x2_campaign_without_shared_disk(cluster, tmp_path):
    """Four runs (2 fault plans x 2 seeds, 2 s each) on the two workers: every report, JUnit
    file and log arrives under the client's --out, which no worker can see; a worker with
    --nthreads 2 --resources soak=1 never runs two soaks at once."""
    client_dir = cluster["client"] / "a"
    client_dir.mkdir()
    (client_dir / "lossy.toml").write_text('name = "lossy"\n[bus.robot]\nloss_prob = 1e-3\n')
    spec = client_dir / "c.toml"
    spec.write_text(
        'name = "twobytwo"\nduration = "2"\nseeds = [0, 1]\nfaults = ["none", "lossy.toml"]\n'
        f"port_base = {SOAK_PORT}\nlog = true\n"
    )
    out = client_dir / "out"
    t0 = time.monotonic()
    p = _run_cli([str(spec), "--address", cluster["address"], "--out", str(out)], client_dir)
    wall = time.monotonic() - t0
    assert p.returncode in (0, 1), p.stderr
    assert "4/4" in p.stderr  # the progress bar
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["faults"].split("/")[-1], r["seed"]) for r in rows] == [
        ("none", "0"), ("lossy.toml", "0"), ("none", "1"), ("lossy.toml", "1"),
    ]  # fmt: skip
    assert all(r["error"] == "" and float(r["sim_time_s"]) == 2.0 for r in rows), rows
    assert {r["worker"] for r in rows} == set(cluster["addrs"].values()), rows
    assert all(r["attempts"] == "1" for r in rows)
    _intervals_do_not_overlap(rows)
    from mcap.reader import make_reader

    for r in rows:
        name = f"run{int(r['run']):04d}"
        rep = json.loads((out / f"{name}.json").read_text())
        assert rep["sim_time_s"] == 2.0 and rep["seed"] == int(r["seed"]) and "events" in rep
        assert rep["faults"] == ("none" if r["faults"] == "none" else "lossy")
        assert rep["log"] == [str(out / f"{name}.mcap")] == r["log"].split(";")
        suite = ET.parse(out / f"{name}.junit.xml").getroot()
        cases = {c.get("name"): c.find("failure") is None for c in suite.iter("testcase")}
        assert cases == {k: v["passed"] for k, v in rep["criteria"].items()}, (cases, rep)
        assert (r["passed"] == "True") == rep["passed"] == all(cases.values())
        with open(out / f"{name}.mcap", "rb") as f:
            stats = make_reader(f).get_summary().statistics
        assert stats.message_count > 1000
        assert rep["wall_time_s"] <= float(r["end_unix_s"]) - float(r["start_unix_s"])
    lossy = [r for r in rows if r["faults"] != "none"]
    assert all(int(r["frames_lost"]) > 0 for r in lossy), lossy
    assert (out / "summary.png").stat().st_size > 1000
    assert p.returncode == (0 if all(r["passed"] == "True" for r in rows) else 1)
    print(f"2x2 campaign on 2 workers: {wall:.1f} s wall; load {os.getloadavg()}")


def _soak_on(port: int, nannies) -> tuple[int, int] | None:
    """(soak pid, nanny pid) of the soak on `port` once its emulator and controller run."""
    for pid in _pids():
        cmd = _cmdline(pid)
        if "hil.cli soak" in cmd and "guard" not in cmd and f"@{port} " in cmd:
            kids = [q for q in _pids() if (s := _stat(q)) is not None and s[0] == pid]
            up = [n for n in _ancestors(pid) if n in nannies]
            if len(kids) >= 2 and up:
                return pid, up[0]
    return None


def test_ctrl_c_of_the_client_stops_the_soaks_on_the_workers(cluster):
    """SIGINT to `hil campaign --address` mid-soak: exit 130, and the worker kills the soak's
    process group (Dask cancels the task; the running soak sees the campaign's cancel event)."""
    client_dir = cluster["client"] / "ctrl-c"
    client_dir.mkdir()
    port = SOAK_PORT + 6
    spec = client_dir / "c.toml"
    spec.write_text(f'duration = "60"\nfaults = ["none"]\nport_base = {port}\n')
    p = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "campaign", str(spec), "--address", cluster["address"],
         "--out", str(client_dir / "out")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=client_dir,
    )  # fmt: skip
    nannies = {q.pid for q in cluster["procs"].values()}
    try:
        t0, found = time.monotonic(), None
        while found is None and time.monotonic() - t0 < 120 and p.poll() is None:
            found = _soak_on(port, nannies)
            time.sleep(0.3)
        assert found is not None, p.poll()
        sid = _stat(_stat(found[0])[0])[1]
        p.send_signal(signal.SIGINT)
        _out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "0 of 1 runs finished" in err, err
    t1 = time.monotonic()
    while _in_session(sid) and time.monotonic() - t1 < 15:
        time.sleep(0.2)
    assert not _in_session(sid), [_cmdline(q) for q in _in_session(sid)]
    assert all(q.poll() is None for q in cluster["procs"].values())  # the workers stay up


@pytest.mark.slow
def test_a_killed_worker_costs_one_rerun_and_leaves_no_soak(cluster, tmp_path_factory):
    """run_cells on Dask with a file:// store both sides see; one worker is SIGKILLed while it
    runs a soak: every cell has its row, the lost cell ran twice (rerun once, on the other
    worker), the cell that failed on its own (bad ramp) ran once, and no process of the dead
    worker's soak is left."""
    store = tmp_path_factory.mktemp("store")
    url = f"file://{store}/campaign"
    cells = [
        ["--duration", "4", "--faults", "none", "--seed", "0"],  # killed: runs >= 3 s wall
        ["--duration", "2", "--faults", "none", "--seed", "1"],
        ["--duration", "2", "--faults", "none", "--ramp", "nonsense:"],
    ]
    port_base = SOAK_PORT + 8
    box: dict = {}

    def go():
        try:
            box["res"] = run_cells(
                cells, address=cluster["address"], port_base=port_base, out=url, log=True,
                show_progress=False, timeout_s=300,
            )  # fmt: skip
        except BaseException as exc:  # reported by the main thread
            box["exc"] = exc

    th = threading.Thread(target=go)
    th.start()
    nannies = {p.pid: name for name, p in cluster["procs"].items()}
    victim = soak = None
    t0 = time.monotonic()
    while victim is None and time.monotonic() - t0 < 180 and th.is_alive():
        if (found := _soak_on(port_base, nannies)) is not None:
            soak, victim = found
        time.sleep(0.3)
    assert victim is not None, box
    time.sleep(0.3)  # mid-soak: the 4 s soak has seconds of wall time to go
    guard = _stat(soak)[0]
    sid = _stat(guard)[1]
    assert sid == guard, "the guard leads its own session"
    before = {q: _stat(q)[2] for q in _in_session(sid) if _stat(q) is not None}
    assert len(before) >= 4, before  # guard, soak, emulator, controller (+ recorder)
    os.kill(victim, signal.SIGKILL)
    t_kill = time.monotonic()
    left = before
    while time.monotonic() - t_kill < 2.5:  # well before the soak could end by itself
        left = {q: t for q, t in before.items() if (s := _stat(q)) is not None and s[2] == t}
        if not left and not _in_session(sid):
            break
        time.sleep(0.2)
    assert not left and not _in_session(sid), {q: _cmdline(q) for q in left}
    gone = time.monotonic() - t_kill
    th.join(300)
    assert not th.is_alive() and "exc" not in box, box
    res = box["res"]
    dead = cluster["addrs"][nannies[victim]]
    names = {a: n for n, a in cluster["addrs"].items()}
    alive = [a for a in cluster["addrs"].values() if a != dead]
    assert [r["cell"] for r in res] == [0, 1, 2]
    assert res[0]["attempts"] == 2 and res[0]["worker"] == alive[0], res[0]
    assert res[1]["attempts"] == 1 and res[2]["attempts"] == 1
    for r in res[:2]:
        assert r["error"] == "" and r["report"]["sim_time_s"] == [4.0, 2.0][r["cell"]], r
        py = cluster["python"][names[r["worker"]]]  # the worker's own interpreter path
        assert r["python"] == py and (py != sys.executable or VENV is None), (r, py)
        name = r["name"]
        assert r["artefacts"]["log"] == [f"{url}/{name}.mcap"] == r["report"]["log"]
        assert (store / "campaign" / f"{name}.mcap").stat().st_size > 10000
        assert json.loads((store / "campaign" / f"{name}.json").read_text())["seed"] == r["cell"]
        assert (store / "campaign" / f"{name}.junit.xml").exists()
    bad = res[2]
    assert bad["exit_code"] == 2 and bad["report"] is None
    assert bad["error"].startswith("hil soak: error: ") and "nonsense" in bad["error"], bad
    assert "\n" not in bad["error"] and not (store / "campaign" / "cell0002.mcap").exists()
    assert not list((store / "campaign").glob(".hil-campaign-*"))  # the marker is removed
    print(f"soak processes of the killed worker gone {gone:.1f} s after SIGKILL")
