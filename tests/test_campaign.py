"""`hil campaign` and run_cells: spec parsing, bad input, results table and plot, a tiny real
local campaign interrupted (tests/test_campaign_dask.py: the Dask cluster)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest

from hil.campaign import (
    COLUMNS,
    GROUP,
    CampaignError,
    cell_args,
    parse_campaign,
    row,
    run_cells,
    ship_files,
    summary_png,
    write_results,
)
from hil.campaign_run import FILE_MARK, soak_command


def test_matrix_is_the_product_with_one_port_per_run():
    c = parse_campaign(
        'ramps = ["default", "sine:roll_amp=5"]\nseeds = [0, 1, 2]\nfaults = ["none", "default"]\n'
        "port_base = 40000\n"
    )
    runs = c.runs()
    assert len(runs) == 2 * 3 * 2
    assert len({r.port for r in runs}) == len(runs) == len({r.bus for r in runs})
    assert {(r.ramp, r.seed, r.faults) for r in runs} == {
        (a, b, f)
        for a in ("default", "sine:roll_amp=5")
        for b in (0, 1, 2)
        for f in ("none", "default")
    }
    args = cell_args(c, runs[3])
    assert args[args.index("--seed") + 1] == str(runs[3].seed)
    assert args[args.index("--faults") + 1] == runs[3].faults
    argv = soak_command(args, runs[3].bus, "/tmp/x", "run0003", log=False)
    assert argv[:4] == [sys.executable, "-m", "hil.cli", "soak"]  # this machine's interpreter
    i = argv.index("--bus")
    assert argv[i + 1] == f"udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@{runs[3].port}"
    assert argv[argv.index("--report") + 1] == "/tmp/x/run0003.json" and "--no-log" in argv
    assert argv[argv.index("--junit") + 1] == "/tmp/x/run0003.junit.xml"


def test_client_files_are_shipped_with_the_cell(tmp_path):
    """--faults FILE, --ramp csv:FILE, --secoc-key @FILE are read on the client."""
    (tmp_path / "p.toml").write_text('name = "p"\n')
    (tmp_path / "r.csv").write_text("t_s,roll_deg,pitch_deg\n0,0,0\n")
    (tmp_path / "k").write_text("00" * 16)
    args = ["--faults", str(tmp_path / "p.toml"), f"--ramp=csv:{tmp_path / 'r.csv'}",
            "--secoc-key", f"@{tmp_path / 'k'}", "--faults", "default", "--seed", "3"]  # fmt: skip
    new, files = ship_files(args, "cell 0")
    assert new == ["--faults", FILE_MARK % 0, f"--ramp=csv:{FILE_MARK % 1}", "--secoc-key",
                   "@" + FILE_MARK % 2, "--faults", "default", "--seed", "3"]  # fmt: skip
    assert [(b, d) for b, d, _ in files] == [
        ("p.toml", b'name = "p"\n'), ("r.csv", b"t_s,roll_deg,pitch_deg\n0,0,0\n"),
        ("k", b"00" * 16),
    ]  # fmt: skip
    with pytest.raises(CampaignError, match="cell 0: --faults '/no/plan.toml': cannot read"):
        ship_files(["--faults", "/no/plan.toml"], "cell 0")


@pytest.mark.parametrize(
    "kw, what",
    [
        ({"cells": [["--bus", "x"]]}, "cell 0: --bus is set by the campaign"),
        ({"cells": [["--duration", "2"], ["--log=a.mcap"]]}, "cell 1: --log is set"),
        ({"cells": ["--duration 2"]}, "cell 0: a list of `hil soak` arguments"),
        ({"cells": [[], []], "names": ["a", "a"]}, "names: 2 distinct names"),
        ({"cells": [[]], "log": True}, "log = true needs out"),
        ({"cells": [[]], "workers": 0}, "workers 0"),
        ({"cells": [[]], "port_base": 80}, "port_base 80"),
        ({"cells": [[]], "out": "nosuchproto://x/y"}, "--out 'nosuchproto://x/y': cannot write"),
    ],
)
def test_run_cells_refuses_bad_input_before_running_anything(kw, what, tmp_path):
    with pytest.raises(CampaignError) as exc:
        run_cells(**kw, show_progress=False)
    assert what in str(exc.value) and "\n" not in str(exc.value), exc.value


def test_a_failing_cell_is_a_row_with_the_soaks_one_line_error(tmp_path):
    """A cell the soak itself refuses: its row has exit code 2 and the soak's error line."""
    port = 33000 + 20 * (os.getpid() % 90) + 19
    got = []
    res = run_cells(
        [["--duration", "2", "--ramp", "nonsense:"]], port_base=port, out=str(tmp_path / "o"),
        show_progress=False, on_result=got.append,
    )  # fmt: skip
    assert got == res and len(res) == 1
    r = res[0]
    assert r["exit_code"] == 2 and r["report"] is None and r["attempts"] == 1, r
    assert r["error"].startswith("hil soak: error: ") and "nonsense" in r["error"], r
    assert "\n" not in r["error"] and r["bus"] == f"udp_multicast:{GROUP}@{port}"
    assert r["worker"] == "local" and r["python"] == sys.executable
    assert not [p for p in (tmp_path / "o").iterdir() if p.name.startswith(".hil-")]


def test_a_cell_over_its_timeout_is_killed_with_its_processes(tmp_path):
    """timeout_s kills the soak's whole process group: a row with the error, nothing left."""
    import time

    port = 33000 + 20 * (os.getpid() % 90) + 18
    t0 = time.monotonic()
    (r,) = run_cells([["--duration", "60", "--faults", "none"]], port_base=port, timeout_s=4,
                     show_progress=False)  # fmt: skip
    assert 4 <= time.monotonic() - t0 < 30
    assert r["error"] == "timed out after 4 s (timeout_s)" and r["exit_code"] is None, r
    assert r["report"] is None and r["end_unix_s"] - r["start_unix_s"] >= 4
    assert r["guard_pid"] and not _session(r["guard_pid"])


def test_fault_plan_paths_are_relative_to_the_spec(tmp_path):
    (tmp_path / "p.toml").write_text('name = "p"\n')
    c = parse_campaign('faults = ["p.toml"]\n', "spec.toml", str(tmp_path))
    assert c.faults == [str(tmp_path / "p.toml")]


@pytest.mark.parametrize(
    "text, what",
    [
        ("seeds = []", "seeds"),
        ("seeds = [-1]", "seeds"),
        ('seeds = ["a"]', "seeds"),
        ('controllers = ["magic"]', "controller"),
        ('faults = ["/no/such/plan.toml"]', "plan"),
        ('duration = "2x"', "duration"),
        ("workers = 0", "workers"),
        ("port_base = 80", "port_base"),
        ("colour = 1", "unknown keys"),
        ('secoc_key = "zz"', "secoc_key"),
        ("seeds = [", "TOML"),
        ('ramps = ["nonsense:"]', "ramp"),
        ('controller_cmd = "ctl {nope}"', "unknown placeholder"),
        ('controller_cmd = ""', "controller_cmd"),
        ('controller_cmd = "ctl {bus}"\ncontrollers = ["sesc-kf"]', "not both"),
    ],
)
def test_bad_specs_are_refused_with_one_line(text, what):
    with pytest.raises(CampaignError) as exc:
        parse_campaign(text, "spec.toml")
    msg = str(exc.value)
    assert isinstance(exc.value, ValueError) and "\n" not in msg
    assert what.lower() in msg.lower(), msg


def test_cli_bad_spec_exits_2(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text("workers = 0\n")
    for args in ([str(spec)], [str(tmp_path / "missing.toml")]):
        p = subprocess.run(
            [sys.executable, "-m", "hil.cli", "campaign", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_address_without_dask_is_a_one_line_error(tmp_path):
    """dask.distributed made unimportable in the child: --address names the missing extra."""
    spec = tmp_path / "c.toml"
    spec.write_text('faults = ["none"]\nduration = "1"\n')
    code = (
        "import sys; sys.modules['dask'] = sys.modules['dask.distributed'] = None; "
        "from hil.cli import main; "
        f"sys.exit(main(['campaign', {str(spec)!r}, '--address', 'tcp://127.0.0.1:1']))"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert p.returncode == 2 and "dask" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_results_table_and_plot_are_written(tmp_path):
    c = parse_campaign('seeds = [0, 1]\nfaults = ["none"]\n')
    reps = [
        {"passed": True, "metrics": {"com_error_max_mm": 4.0, "fell": False}, "criteria": {}},
        {
            "passed": False,
            "metrics": {"com_error_max_mm": 40.0, "fell": True},
            "criteria": {"never_fell": {"passed": False}, "com_error": {"passed": True}},
        },
    ]
    rows = [row(r, {"exit_code": 0, "report": rep}) for r, rep in zip(c.runs(), reps, strict=True)]
    paths = write_results(rows, str(tmp_path))
    with open(paths[0]) as f:
        got = list(csv.DictReader(f))
    assert list(got[0]) == list(COLUMNS)
    assert [g["passed"] for g in got] == ["True", "False"]
    assert got[1]["failed_criteria"] == "never_fell"
    if len(paths) > 1:
        import pyarrow.parquet as pq

        assert pq.read_table(paths[1]).num_rows == 2
    summary_png(rows, str(tmp_path / "s.png"), "t")
    assert os.path.getsize(tmp_path / "s.png") > 1000


def _soak_session(port: int) -> int | None:
    """Session id of the guard of the soak on `port` once its emulator and controller run."""
    for d in os.listdir("/proc"):
        try:
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode()
            with open(f"/proc/{d}/stat") as f:
                sid = int(f.read().rsplit(")", 1)[1].split()[3])
        except (OSError, ValueError):
            continue
        if "hil.cli soak" in cmd and "guard" not in cmd and f"@{port} " in cmd:
            return sid if len(_session(sid)) >= 4 else None
    return None


def _session(sid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, ValueError):
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            out.append(int(d))
    return out


@pytest.mark.slow
def test_a_local_campaign_interrupted_keeps_its_finished_rows(tmp_path):
    """Two 2 s runs one at a time, Ctrl-C during the second: exit 130, the finished row with
    its report, JUnit and log kept, the second soak's processes gone."""
    import signal
    import time
    import xml.etree.ElementTree as ET

    spec = tmp_path / "c.toml"
    port = 33000 + 20 * (os.getpid() % 90) + 15
    spec.write_text(
        f'duration = "2"\nseeds = [0, 1]\nfaults = ["none"]\nworkers = 1\nport_base = {port}\n'
        "log = true\n"
    )
    out = tmp_path / "out"
    p = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "campaign", str(spec), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        t0, sid = time.monotonic(), None
        while sid is None and time.monotonic() - t0 < 300 and p.poll() is None:
            sid = _soak_session(port + 1)
            time.sleep(0.3)
        assert sid is not None, p.poll()
        with open(out / "results.csv") as f:
            assert [g["seed"] for g in csv.DictReader(f)] == ["0"]
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    t1 = time.monotonic()
    while _session(sid) and time.monotonic() - t1 < 5:
        time.sleep(0.2)
    assert not _session(sid), "the interrupted soak left processes"
    assert p.returncode == 130, stderr
    assert "1/2" in stderr and "1 of 2 runs finished, kept in" in stderr, stderr
    with open(out / "results.csv") as f:
        got = list(csv.DictReader(f))
    assert [g["seed"] for g in got] == ["0"]
    assert all(g["error"] == "" and float(g["sim_time_s"]) == 2.0 for g in got), got
    assert all(g["worker"] == "local" and g["attempts"] == "1" for g in got)
    assert (out / "summary.png").exists()
    for g in got:
        name = f"run{int(g['run']):04d}"
        rep = json.loads((out / f"{name}.json").read_text())
        assert rep["seed"] == int(g["seed"]) and g["log"] == str(out / f"{name}.mcap")
        assert os.path.getsize(out / f"{name}.mcap") > 10000
        cases = [c.get("name") for c in ET.parse(out / f"{name}.junit.xml").iter("testcase")]
        assert cases == list(rep["criteria"])
        assert f"run {int(g['run']) + 1}/2 " in stdout
    assert not (out / "run0001.json").exists()
    assert not [q for q in out.iterdir() if q.name.startswith(".hil-")]  # scratch removed


def test_a_controller_program_is_the_controller_of_every_run():
    c = parse_campaign('controller_cmd = "my_ctl --bus {bus}"\nseeds = [0, 1]\n', "spec.toml")
    runs = c.runs()
    assert [r.controller for r in runs] == ["external", "external"]
    args = cell_args(c, runs[0])
    assert args[args.index("--controller-cmd") + 1] == "my_ctl --bus {bus}"
    assert "--controller" not in args
