"""`hil campaign`: spec parsing, bad input, results table and plot, a tiny real campaign."""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import pytest

from hil.campaign import (
    COLUMNS,
    CampaignError,
    parse_campaign,
    row,
    run_campaign,
    soak_argv,
    summary_png,
    write_results,
)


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
    argv = soak_argv(c, runs[3], "/tmp/x")
    i = argv.index("--bus")
    assert argv[i + 1] == f"udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@{runs[3].port}"
    assert "--no-log" in argv and argv[argv.index("--seed") + 1] == str(runs[3].seed)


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


def test_a_campaign_runs_on_a_dask_cluster(tmp_path):
    """A real dask.distributed scheduler and worker on 127.0.0.1 run a 2-cell matrix."""
    distributed = pytest.importorskip("dask.distributed")
    port = 20000 + (os.getpid() * 11 + 3000) % 20000
    c = parse_campaign(f'duration = "1"\nseeds = [0, 1]\nfaults = ["none"]\nport_base = {port}\n')
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        rows = run_campaign(c, str(tmp_path / "out"), address=cluster.scheduler_address)
    assert [r["seed"] for r in rows] == [0, 1]
    assert all(r["error"] == "" and r["sim_time_s"] == 1.0 for r in rows), rows
    with open(tmp_path / "out" / "results.csv") as f:
        assert [g["seed"] for g in csv.DictReader(f)] == ["0", "1"]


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


@pytest.mark.slow
def test_a_tiny_campaign_runs_two_soaks_in_parallel(tmp_path):
    spec = tmp_path / "c.toml"
    port = 20000 + (os.getpid() * 7 + 9000) % 20000
    spec.write_text(
        f'duration = "2"\nseeds = [0, 1]\nfaults = ["none"]\nworkers = 2\nport_base = {port}\n'
    )
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, "-m", "hil.cli", "campaign", str(spec), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode in (0, 1), p.stderr
    with open(out / "results.csv") as f:
        got = list(csv.DictReader(f))
    assert [g["seed"] for g in got] == ["0", "1"]
    assert all(g["error"] == "" and float(g["sim_time_s"]) == 2.0 for g in got), got
    assert (out / "summary.png").exists() and (out / "run0000.json").exists()
    assert p.returncode == (0 if all(g["passed"] == "True" for g in got) else 1)
