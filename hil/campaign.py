"""`hil campaign`: a matrix of soaks (ramps x seeds x fault plans x controllers), and
`run_cells`, the library call under it (a list of `hil soak` argument lists).

Each cell is a `hil soak` subprocess on its own udp_multicast port (a fresh interpreter: the
soak spawns the emulator and controller processes). Where it runs, hil/campaign_run.py starts
it with that machine's own interpreter in a scratch folder, under a guard process whose group
dies with the worker, and sends back the report, the JUnit text and the MCAP log (or writes
the log to the store the user named). This module writes them under `out`: a local folder or
an fsspec URL (file:///shared/..., s3://bucket/prefix with s3fs installed).

Locally the cells go through a thread pool (the threads only wait for their subprocess); with
an address they go to a Dask cluster: one task per cell asking for the worker resource
`soak=1` (start workers with `dask worker ADDRESS --resources soak=N`, N = cores // 2), so a
2-core worker runs one soak at a time whatever its thread count. A worker that dies has its
cell rerun by Dask (the `attempts` column); a cell that fails on its own is a row, never a
rerun. The client refuses a cluster whose workers run another package version or DBC.

Results of `hil campaign`: one row per run in results.csv (and results.parquet if pyarrow is
installed, rewritten as rows finish, kept when interrupted), summary.png, and per run
runNNNN.json (the soak's full report), runNNNN.junit.xml and, with `log = true`, runNNNN.mcap.

Spec (TOML), every key optional except a non-empty matrix:

    name = "nightly"
    duration = "60"            # per run: seconds or with a unit (hil.units.parse_duration)
    ramps = ["default"]
    seeds = [0, 1, 2]
    faults = ["none", "default"]   # plan names or TOML paths (relative to the spec file)
    controllers = ["sesc-kf"]
    controller_cmd = "./my_ctrl --bus {bus}"   # instead of controllers: soak your program
                               # (hil soak --controller-cmd; on Dask, a path on the worker)
    secoc_key = "00..ff"       # optional, every run
    workers = 2                # local parallel runs
    port_base = 32000          # run i uses port_base + i
    log = false                # one MCAP log per run (hil.recording)
    timeout_s = 3600           # per run, wall
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import os
import re
import threading
import time
import tomllib
import uuid
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

from hil.campaign_run import (
    FILE_MARK,
    RESERVED_FLAGS,
    SOAK_RESOURCE,
    TOPIC,
    CellTask,
    contract_versions,
    run_cell,
    version_mismatch,
    worker_info,
)
from hil.errors import UserError

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
COLUMNS = (
    "run",
    "ramp",
    "seed",
    "faults",
    "controller",
    "port",
    "passed",
    "exit_code",
    "failed_criteria",
    "fell",
    "com_error_max_mm",
    "com_error_rms_mm",
    "slope_error_max_deg",
    "frames_lost",
    "frames_rejected",
    "sim_time_s",
    "wall_time_s",
    "realtime_factor",
    "log",
    "error",
    "worker",
    "attempts",
    "start_unix_s",
    "end_unix_s",
)
_KEYS = {
    "name",
    "duration",
    "ramps",
    "seeds",
    "faults",
    "controllers",
    "controller_cmd",
    "secoc_key",
    "workers",
    "port_base",
    "log",
    "timeout_s",
}


class CampaignError(UserError, ValueError):
    """A campaign spec that cannot be used (message names the file and key)."""


class CampaignAborted(UserError):
    """The cluster went away mid-campaign; `.results` holds the cells that finished."""

    def __init__(self, msg: str, results: list) -> None:
        super().__init__(msg)
        self.results = results


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl-C during run_cells; `.results` holds the cells that finished (None elsewhere)."""

    def __init__(self, results: list) -> None:
        super().__init__("interrupted")
        self.results = results


@dataclass(frozen=True)
class RunSpec:
    run: int
    ramp: str
    seed: int
    faults: str
    controller: str
    port: int

    @property
    def bus(self) -> str:
        return f"udp_multicast:{GROUP}@{self.port}"


@dataclass
class Campaign:
    name: str = "campaign"
    duration_s: float = 60.0
    ramps: list[str] = field(default_factory=lambda: ["default"])
    seeds: list[int] = field(default_factory=lambda: [0])
    faults: list[str] = field(default_factory=lambda: ["default"])
    controllers: list[str] = field(default_factory=lambda: ["sesc-kf"])
    controller_cmd: str | None = None
    secoc_key: str | None = None
    workers: int = 2
    port_base: int = 32000
    log: bool = False
    timeout_s: float = 3600.0

    def runs(self) -> list[RunSpec]:
        combos = itertools.product(self.ramps, self.seeds, self.faults, self.controllers)
        return [RunSpec(i, r, s, f, c, self.port_base + i) for i, (r, s, f, c) in enumerate(combos)]


def _list(src: str, d: dict, key: str, kind: type, default: list) -> list:
    v = d.get(key, default)
    if not isinstance(v, list) or not v or not all(isinstance(x, kind) for x in v):
        raise CampaignError(f"{src}: {key} must be a non-empty list of {kind.__name__}")
    if kind is int and any(isinstance(x, bool) or not 0 <= x < 2**32 for x in v):
        raise CampaignError(f"{src}: {key}: seeds are integers 0..2**32-1")
    return list(v)


def parse_campaign(text: str, source: str = "campaign", base_dir: str = ".") -> Campaign:
    """Parse and check a campaign spec (see the module doc)."""
    from controller.core import VARIANTS
    from hil.faultplan import builtin_plans, load_plan
    from hil.units import parse_duration

    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{source}: not valid TOML ({exc})") from None
    bad = sorted(set(d) - _KEYS)
    if bad:
        raise CampaignError(f"{source}: unknown keys {bad}; accepted are {sorted(_KEYS)}")
    c = Campaign()
    c.name = str(d.get("name", os.path.splitext(os.path.basename(source))[0]))
    try:
        c.duration_s = parse_duration(str(d.get("duration", "60")), f"{source}: duration")
    except UserError as exc:
        raise CampaignError(str(exc)) from None
    c.ramps = _list(source, d, "ramps", str, c.ramps)
    c.seeds = _list(source, d, "seeds", int, c.seeds)
    cmd = d.get("controller_cmd")
    if cmd is not None:
        if "controllers" in d:
            raise CampaignError(f"{source}: give controllers or controller_cmd, not both")
        if not isinstance(cmd, str) or not cmd.strip():
            raise CampaignError(f"{source}: controller_cmd must be a command line (a string)")
        from hil.session.external import controller_argv

        try:
            controller_argv(cmd, "udp_multicast:ff11::1@1", "fd")  # its placeholders
        except UserError as exc:
            raise CampaignError(f"{source}: controller_cmd: {exc}") from None
        c.controller_cmd, c.controllers = cmd, ["external"]
    c.controllers = _list(source, d, "controllers", str, c.controllers)
    for ctl in c.controllers:
        if ctl not in VARIANTS and not (cmd is not None and ctl == "external"):
            raise CampaignError(f"{source}: controller {ctl!r}; accepted are {', '.join(VARIANTS)}")
    plans = []
    for f in _list(source, d, "faults", str, c.faults):
        if f not in builtin_plans() and f != "none":
            f = os.path.normpath(os.path.join(base_dir, f))
        try:
            load_plan(f)
        except UserError as exc:
            raise CampaignError(f"{source}: faults: {exc}") from None
        plans.append(f)
    c.faults = plans
    for ramp in c.ramps:
        if ramp != "default":
            from robot_emu.ramp import parse_ramp

            try:
                parse_ramp(ramp, seed=0)
            except ValueError as exc:
                raise CampaignError(f"{source}: ramp {ramp!r}: {exc}") from None
    w, pb, to = d.get("workers", 2), d.get("port_base", 32000), d.get("timeout_s", 3600.0)
    if not isinstance(w, int) or isinstance(w, bool) or not 1 <= w <= 256:
        raise CampaignError(f"{source}: workers {w!r}; accepted is an integer 1..256")
    n = len(c.ramps) * len(c.seeds) * len(c.faults) * len(c.controllers)
    if not isinstance(pb, int) or isinstance(pb, bool) or not 1024 <= pb <= 65535 - n:
        raise CampaignError(f"{source}: port_base {pb!r}; accepted is 1024..{65535 - n}")
    if not isinstance(to, int | float) or isinstance(to, bool) or not to > 0:
        raise CampaignError(f"{source}: timeout_s {to!r}; accepted is > 0 s")
    c.workers, c.port_base, c.timeout_s = w, pb, float(to)
    c.log = bool(d.get("log", False))
    key = d.get("secoc_key")
    if key is not None:
        from canlink.secoc import SecOCError, parse_key

        try:
            parse_key(str(key))
        except SecOCError as exc:
            raise CampaignError(f"{source}: secoc_key: {exc}") from None
        c.secoc_key = str(key)
    return c


def load_campaign(path: str) -> Campaign:
    try:
        with open(path, "rb") as f:
            text = f.read().decode()
    except OSError as exc:
        raise CampaignError(f"campaign {path!r}: cannot read ({exc.strerror})") from None
    return parse_campaign(text, path, os.path.dirname(os.path.abspath(path)))


def cell_args(c: Campaign, r: RunSpec) -> list[str]:
    """The `hil soak` arguments of one run of the matrix (run_cells adds bus and outputs)."""
    args = ["--duration", str(c.duration_s), "--ramp", r.ramp, "--seed", str(r.seed)]
    args += ["--faults", r.faults]
    if c.controller_cmd is not None:
        args += ["--controller-cmd", c.controller_cmd]
    else:
        args += ["--controller", r.controller]
    if c.secoc_key:
        args += ["--secoc-key", c.secoc_key]
    return args


def _flag_value(args: list[str], i: int) -> tuple[str, str | None, int]:
    """(flag, value, index of the value: -1 if `--flag=value`) at args[i]."""
    a = args[i]
    if a.startswith("--") and "=" in a:
        flag, value = a.split("=", 1)
        return flag, value, -1
    return a, (args[i + 1] if i + 1 < len(args) else None), i + 1


def ship_files(args: Sequence[str], where: str) -> tuple[list[str], list[tuple[str, bytes, str]]]:
    """Replace the client files a soak reads (`--faults FILE`, `--ramp csv:FILE`,
    `--secoc-key @FILE`) by placeholders; return the new args and (basename, bytes, path)."""
    from hil.faultplan import builtin_plans

    args, files = [str(a) for a in args], []
    for i in range(len(args)):
        flag, value, vi = _flag_value(args, i)
        if value is None:
            continue
        if flag == "--faults" and value != "none" and value not in builtin_plans():
            prefix, path = "", value
        elif flag == "--ramp" and value.startswith("csv:"):
            prefix, path = "csv:", value[4:]
        elif flag == "--secoc-key" and value.startswith("@"):
            prefix, path = "@", value[1:]
        else:
            continue
        try:
            with open(path, "rb") as f:
                data = f.read()
        except OSError as exc:
            raise CampaignError(
                f"{where}: {flag} {value!r}: cannot read ({exc.strerror})"
            ) from None
        new = prefix + FILE_MARK % len(files)
        files.append((os.path.basename(path), data, os.path.abspath(path)))
        if vi < 0:
            args[i] = f"{flag}={new}"
        else:
            args[vi] = new
    return args, files


def _check_cells(cells: Sequence[Sequence[str]], names: Sequence[str]) -> None:
    if len(names) != len(cells) or len(set(names)) != len(names):
        raise CampaignError(f"names: {len(cells)} distinct names needed, got {len(names)}")
    for i, cell in enumerate(cells):
        if isinstance(cell, str) or not all(isinstance(a, str) for a in cell):
            raise CampaignError(f"cell {i}: a list of `hil soak` arguments (strings) expected")
        for a in cell:
            if a.split("=", 1)[0] in RESERVED_FLAGS:
                raise CampaignError(
                    f"cell {i}: {a.split('=', 1)[0]} is set by the campaign (one bus port per "
                    f"cell, outputs under out); accepted are the other `hil soak` flags"
                )


def _is_url(out: str) -> bool:
    return "://" in out


class _Out:
    """The output folder or fsspec URL, written through fsspec."""

    def __init__(self, out: str) -> None:
        import fsspec

        self.out, self.url = out, _is_url(out)
        try:
            self.fs, self.root = fsspec.core.url_to_fs(out)
            self.fs.makedirs(self.root, exist_ok=True)
        except (ImportError, ValueError, OSError) as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CampaignError(
                f"--out {out!r}: cannot write there ({msg}); accepted: a folder or an fsspec "
                "URL (file:///shared/..., s3://bucket/prefix with s3fs installed)"
            ) from None
        self.root = self.root.rstrip("/") or "/"

    def path(self, name: str) -> str:
        return f"{self.root}/{name}"

    def show(self, name: str) -> str:
        """What a user reads (and opens): the URL, or the local path."""
        p = self.path(name)
        return self.fs.unstrip_protocol(p) if self.url else p

    def write(self, name: str, data: bytes | str) -> str:
        if isinstance(data, str):
            data = data.encode()
        self.fs.pipe_file(self.path(name), data)
        return self.show(name)

    def remove(self, name: str) -> None:
        try:
            self.fs.rm_file(self.path(name))
        except (OSError, FileNotFoundError):
            pass


def _dask_client(address: str, timeout_s: float):
    try:
        from dask.distributed import Client
    except ImportError:
        raise UserError(
            "--address needs dask.distributed, which is not installed: "
            "pip install 'hoap3-hil[campaign]'"
        ) from None
    m = re.fullmatch(r"(tcp|tls|ws|wss|ucx)://([^/\s]+):(\d{1,5})", address)
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise UserError(
            f"--address {address!r}: cannot connect (not a scheduler address); accepted: "
            "tcp://HOST:PORT (`dask scheduler` prints it; tls://, ws://, wss:// too)"
        )
    try:
        return Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(
            f"--address {address!r}: cannot connect ({msg}); accepted: the scheduler's "
            "tcp://HOST:PORT (`dask scheduler` prints it)"
        ) from None


def _soak_workers(client) -> tuple[list[str], int]:
    """Addresses of the workers offering the soak resource, and the number of workers."""
    ws = client.scheduler_info()["workers"]
    soak = [a for a, w in ws.items() if (w.get("resources") or {}).get(SOAK_RESOURCE, 0) >= 1]
    return sorted(soak), len(ws)


HOW_TO_START = "start workers with `dask worker {address} --resources soak=N` (N = cores // 2)"


def _check_cluster(client, address: str, timeout_s: float, expect: dict) -> list[str]:
    """Wait for a worker with the soak resource; refuse workers with another contract."""
    t0 = time.monotonic()
    while True:
        soak, n = _soak_workers(client)
        if soak:
            break
        if time.monotonic() - t0 > timeout_s:
            raise UserError(
                f"--address {address!r}: no worker offers the {SOAK_RESOURCE} resource after "
                f"{timeout_s:g} s ({n} workers without it); " + HOW_TO_START.format(address=address)
            )
        time.sleep(0.5)
    infos = client.run(worker_info, workers=soak, on_error="return")
    bad = []
    for a in soak:
        got = infos.get(a)
        if isinstance(got, BaseException):
            msg = str(got).strip().splitlines()[0] if str(got).strip() else ""
            bad.append(f"{a}: cannot run hil.campaign_run ({type(got).__name__}: {msg})")
        elif got is not None and version_mismatch(expect, got):
            bad.append(f"{a} ({got['host']}): {version_mismatch(expect, got)}")
    if bad:
        mine = ", ".join(f"{k} {v}" for k, v in expect.items())
        raise UserError(
            f"--address {address!r}: {len(bad)} of {len(soak)} workers run another contract "
            f"than this client ({mine}): {'; '.join(bad)}; a campaign does not mix contracts"
        )
    return soak


def run_cells(
    cells: Sequence[Sequence[str]],
    *,
    address: str | None = None,
    workers: int = 2,
    port_base: int = 32000,
    out: str | None = None,
    log: bool = False,
    names: Sequence[str] | None = None,
    timeout_s: float = 3600.0,
    connect_timeout_s: float = 30.0,
    show_progress: bool = True,
    on_result: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Run soak cells locally (`workers` at a time) or on the Dask scheduler at `address`.

    cells: one list of extra `hil soak` arguments per cell, e.g. `["--faults", "plan.toml",
        "--duration", "20", "--ramp", "sine:amp=5,period=8", "--seed", "3"]`. Files named by
        `--faults FILE`, `--ramp csv:FILE`, `--secoc-key @FILE` are read here and sent to
        the worker. --bus, --json, --report, --junit, --log, --no-log are set here (refused
        in a cell): cell i runs on udp_multicast port `port_base + i`.
    address: `tcp://HOST:PORT` of a `dask scheduler` whose workers offer the `soak` resource
        (`dask worker ADDRESS --resources soak=1`); None runs locally with `workers` threads.
    out: folder or fsspec URL for NAME.json (full report), NAME.junit.xml and, with `log`,
        NAME.mcap; None writes nothing (then `log` must be False). On Dask with a local
        folder the artefacts come back through Dask; with a URL the workers write the logs
        there themselves (the URL must reach the same store from every worker).
    names: artefact stems, default `cell0000`...; timeout_s: wall limit per cell;
    connect_timeout_s: wait for the scheduler and for a worker with the soak resource, and
        how long the cluster may have none mid-campaign before CampaignAborted.
    show_progress: a tqdm bar (stderr) with an ETA, fed as cells complete (as_completed).
    on_result: called with each result as it completes (in completion order).

    Returns one dict per cell, in cell order: cell, name, args, bus, port, passed,
    exit_code (soak exit status: 0 pass, 1 a criterion failed, 2 bad input; None if it did
    not end by itself), error ('' or one line), report (the soak's --report JSON, or None),
    worker ('local' or the Dask worker address that produced it), host, python (the
    interpreter that ran the soak), guard_pid (on that host; also the session id of every
    process of the soak), attempts (Dask: times a worker started it; 2 = rerun once
    after a worker died), start_unix_s / end_unix_s (wall-clock interval of the soak
    process), artefacts ({'report', 'junit': path or None, 'log': [paths]}).
    Raises CampaignError on bad input (nothing run), UserError if the cluster cannot be used,
    CampaignInterrupted (Ctrl-C) and CampaignAborted (cluster gone): both carry `.results`,
    the finished cells kept (None for the others).
    """
    names = list(names) if names is not None else [f"cell{i:04d}" for i in range(len(cells))]
    _check_cells(cells, names)
    if not isinstance(workers, int) or not 1 <= workers <= 256:
        raise CampaignError(f"workers {workers!r}: accepted is an integer 1..256")
    if not 1024 <= port_base <= 65535 - len(cells):
        raise CampaignError(f"port_base {port_base!r}: accepted is 1024..{65535 - len(cells)}")
    if log and out is None:
        raise CampaignError("log = true needs out (a folder or an fsspec URL)")
    shipped = [ship_files(c, f"cell {i}") for i, c in enumerate(cells)]
    local = address is None
    expect = None if local else contract_versions()
    client = None if local else _dask_client(address, connect_timeout_s)
    try:
        if client is not None:
            _check_cluster(client, address, connect_timeout_s, expect)
        return _run(cells, shipped, names, client, address, workers, port_base, out, log,
                    timeout_s, connect_timeout_s, expect, show_progress, on_result)  # fmt: skip
    finally:
        if client is not None:
            client.close()


def _run(cells, shipped, names, client, address, workers, port_base, out, log, timeout_s,
         connect_timeout_s, expect, show_progress, on_result) -> list:  # fmt: skip
    dest = _Out(out) if out is not None else None
    token = uuid.uuid4().hex[:12]
    local = client is None
    store = marker = None
    if dest is not None and (local or dest.url):
        store = out
        if dest.url:
            marker = dest.path(f".hil-campaign-{token}")
            dest.write(f".hil-campaign-{token}", token)
    tasks = [
        CellTask(
            index=i, name=names[i], args=a, files=f, bus=f"udp_multicast:{GROUP}@{port_base + i}",
            log=log, store=store, marker=marker, timeout_s=timeout_s, expect=expect, token=token,
            scratch=dest.root if local and dest is not None and not dest.url else None,
        )
        for i, (a, f) in enumerate(shipped)
    ]  # fmt: skip
    results: list[dict | None] = [None] * len(cells)
    bar = _Bar(len(cells), show_progress)

    def finish(i: int, res: dict, attempts: int) -> None:
        results[i] = r = _result(tasks[i], cells[i], res, attempts, dest, port_base + i)
        bar.update(results)
        if on_result is not None:
            on_result(r)

    try:
        if local:
            bar.start()
            _run_local(tasks, workers, finish)
        else:
            _run_dask(client, address, tasks, connect_timeout_s, token, finish, results, bar)
    except KeyboardInterrupt:
        raise CampaignInterrupted(results) from None
    finally:
        bar.close()
        if marker is not None and dest is not None:
            dest.remove(f".hil-campaign-{token}")
    return results  # type: ignore[return-value]


class _Bar:
    """The campaign's tqdm bar (stderr), started once the cells are submitted."""

    def __init__(self, total: int, show: bool) -> None:
        self.total, self.show, self.bar = total, show, None

    def start(self) -> None:
        if self.bar is None and self.show:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc="hil campaign", unit="run", smoothing=0,
                            dynamic_ncols=True)  # fmt: skip

    def update(self, results: list) -> None:
        self.start()
        if self.bar is not None:
            ok = sum(1 for x in results if x is not None and x["passed"])
            done = sum(x is not None for x in results)
            self.bar.set_postfix(passed=ok, failed=done - ok, refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _result(t: CellTask, cell, res: dict, attempts: int, dest: _Out | None, port: int) -> dict:
    rep = res.get("report")
    art: dict = {"report": None, "junit": None, "log": list(res.get("log") or [])}
    if dest is not None:
        for base, data in (res.get("files") or {}).items():
            art["log"].append(dest.write(base, data))
        if rep is not None:
            if res.get("files"):
                rep["log"] = art["log"]
            elif rep.get("log") and not dest.url:
                art["log"] = list(rep["log"])
            art["report"] = dest.write(f"{t.name}.json", json.dumps(rep, indent=1))
        if res.get("junit"):
            art["junit"] = dest.write(f"{t.name}.junit.xml", res["junit"])
    return {
        "cell": t.index,
        "name": t.name,
        "args": list(cell),
        "bus": t.bus,
        "port": port,
        "passed": bool(rep and rep.get("passed")),
        "exit_code": res.get("exit_code"),
        "error": res.get("error") or "",
        "report": rep,
        "worker": res.get("worker"),
        "host": res.get("host"),
        "python": res.get("python"),
        "guard_pid": res.get("pid"),
        "attempts": attempts,
        "start_unix_s": res.get("start_unix_s"),
        "end_unix_s": res.get("end_unix_s"),
        "artefacts": art,
    }


def _lost(t: CellTask, exc: BaseException) -> dict:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return {"index": t.index, "name": t.name, "error": f"lost: {type(exc).__name__}: {msg}"}


def _run_local(tasks: list[CellTask], workers: int, finish) -> None:
    from concurrent.futures import ThreadPoolExecutor, as_completed

    cancel = threading.Event()
    ex = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="hil-campaign")
    try:
        futs = {ex.submit(run_cell, t, cancel): t for t in tasks}
        for fut in as_completed(futs):
            t = futs[fut]
            try:
                res = fut.result()
            except Exception as exc:  # a bug here, not the soak's: still one row
                res = _lost(t, exc)
            finish(t.index, res, 1)
    finally:
        cancel.set()  # running soaks are killed (their process group) within 0.5 s
        ex.shutdown(wait=True, cancel_futures=True)


def _run_dask(client, address, tasks, timeout_s, token, finish, results, bar) -> None:
    from dask.distributed import Event, as_completed

    cancel = f"hil-cancel-{token}"
    futs: dict = {}
    try:
        for t in tasks:
            f = client.submit(
                run_cell, t, cancel, key=f"hil-soak-{token}-{t.index:04d}",
                resources={SOAK_RESOURCE: 1}, pure=False,
            )  # fmt: skip
            futs[f.key] = (f, t)
        bar.start()
        ac = as_completed([f for f, _ in futs.values()], loop=client.loop)
        seen_s = last_check = time.monotonic()
        while not ac.is_empty():
            if not ac.has_ready():
                time.sleep(0.2)
                now = time.monotonic()
                if now - last_check > 5.0:
                    last_check = now
                    if _soak_workers(client)[0]:
                        seen_s = now
                    elif now - seen_s > timeout_s:
                        done = sum(r is not None for r in results)
                        raise CampaignAborted(
                            f"--address {address!r}: no worker has offered the "
                            f"{SOAK_RESOURCE} resource for {now - seen_s:.0f} s; {done} of "
                            f"{len(tasks)} runs finished (kept)", results,
                        )  # fmt: skip
                continue
            fut = next(ac)
            _f, t = futs.pop(fut.key)
            try:
                res = fut.result()
            except Exception as exc:  # KilledWorker (died allowed-failures times), cancelled
                res = _lost(t, exc)
            finish(t.index, res, _attempts(client, token, t.index))
    except BaseException:
        try:
            Event(cancel, client=client).set()  # running soaks are killed within 2 s
            client.cancel([f for f, _ in futs.values()])
        except Exception:
            pass
        raise


def _attempts(client, token: str, index: int) -> int:
    """How many times workers started this cell (Dask events logged by run_cell)."""
    try:
        evs = client.get_events(TOPIC)
    except Exception:
        return 1
    n = sum(1 for _t, m in evs if isinstance(m, dict) and m.get("token") == token
            and m.get("cell") == index)  # fmt: skip
    return max(n, 1)


def run_campaign(
    c: Campaign,
    out_dir: str,
    *,
    address: str | None = None,
    workers: int | None = None,
    progress: Callable[[dict], None] | None = None,
    show_progress: bool = True,
    connect_timeout_s: float = 30.0,
) -> list[dict]:
    """Run every cell of the matrix (run_cells); write results.csv (+ .parquet) and summary.png
    under out_dir (folder or fsspec URL), the finished rows kept if interrupted.

    progress: called with each row (COLUMNS) as it completes. Returns the rows in run order.
    """
    runs = c.runs()
    rows: list[dict | None] = [None] * len(runs)

    def on_result(res: dict) -> None:
        rows[res["cell"]] = r = row(runs[res["cell"]], res)
        write_results([x for x in rows if x is not None], out_dir, parquet=False)
        if progress is not None:
            progress(r)

    try:
        run_cells(
            [cell_args(c, r) for r in runs],
            address=address,
            workers=workers or c.workers,
            port_base=c.port_base,
            out=out_dir,
            log=c.log,
            names=[f"run{r.run:04d}" for r in runs],
            timeout_s=c.timeout_s,
            connect_timeout_s=connect_timeout_s,
            show_progress=show_progress,
            on_result=on_result,
        )
    finally:
        done = [r for r in rows if r is not None]
        if done:
            write_results(done, out_dir)
            summary_png(done, _Out(out_dir).show("summary.png"), c.name)
    return [r for r in rows if r is not None]


def row(r: RunSpec, res: dict) -> dict:
    """One results.csv row (COLUMNS) from a run and its run_cells result."""
    rep = res.get("report") or {}
    m = rep.get("metrics", {})
    crit = rep.get("criteria", {})
    out = {**asdict(r)}
    logs = (res.get("artefacts") or {}).get("log") or rep.get("log")
    out.update(
        passed=bool(rep.get("passed", False)),
        exit_code=res.get("exit_code"),
        failed_criteria=" ".join(k for k, v in crit.items() if not v["passed"]),
        fell=m.get("fell"),
        com_error_max_mm=m.get("com_error_max_mm"),
        com_error_rms_mm=m.get("com_error_rms_mm"),
        slope_error_max_deg=m.get("slope_error_max_deg"),
        frames_lost=m.get("frames_lost"),
        frames_rejected=m.get("frames_rejected"),
        sim_time_s=rep.get("sim_time_s"),
        wall_time_s=rep.get("wall_time_s"),
        realtime_factor=rep.get("realtime_factor"),
        log=";".join(logs) if isinstance(logs, list) else logs,
        error=res.get("error", ""),
        worker=res.get("worker"),
        attempts=res.get("attempts"),
        start_unix_s=res.get("start_unix_s"),
        end_unix_s=res.get("end_unix_s"),
    )
    return {k: out.get(k) for k in COLUMNS}


def write_results(rows: list[dict], out_dir: str, parquet: bool = True) -> list[str]:
    """results.csv (and results.parquet if pyarrow is installed) under a folder or URL."""
    dest = _Out(out_dir)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS)
    w.writeheader()
    w.writerows(rows)
    paths = [dest.write("results.csv", buf.getvalue())]
    if not parquet:
        return paths
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return paths
    b = io.BytesIO()
    pq.write_table(pa.Table.from_pylist(rows), b)
    paths.append(dest.write("results.parquet", b.getvalue()))
    return paths


def summary_png(rows: list[dict], path: str, title: str) -> None:
    """Max CoM error per run (green pass, red fail) and the real-time factor (path or URL)."""
    import fsspec
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(max(6, 0.5 * len(rows) + 2), 6), sharex=True)
    x = list(range(len(rows)))
    com = [r["com_error_max_mm"] if r["com_error_max_mm"] is not None else 0 for r in rows]
    a1.bar(x, com, color=["tab:green" if r["passed"] else "tab:red" for r in rows])
    a1.set_ylabel("CoM error max [mm]")
    a1.set_title(f"{title}: {sum(r['passed'] for r in rows)}/{len(rows)} passed")
    a2.bar(x, [r["realtime_factor"] or 0 for r in rows], color="tab:blue")
    a2.set_ylabel("sim / wall")
    a2.set_xticks(x)
    a2.set_xticklabels(
        [f"{r['run']}:{r['faults'][-12:]}\n{r['ramp'][:12]} s{r['seed']}" for r in rows],
        fontsize=7,
        rotation=90,
    )
    fig.tight_layout()
    b = io.BytesIO()
    fig.savefig(b, format="png", dpi=100)
    plt.close(fig)
    with fsspec.open(path, "wb") as f:
        f.write(b.getvalue())
