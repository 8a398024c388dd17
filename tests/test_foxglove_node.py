"""A fresh `hil run` log read the way Foxglove and Lichtblick read it, in Node.js.

tests/foxglove/check_log.mjs uses Foxglove's own TypeScript MCAP library (@mcap/core 2.2.2,
@mcap/support), the official schemas (@foxglove/schemas 2.1.0) and ajv, pinned in
tests/foxglove/package-lock.json and installed with `npm ci` into a cache outside the repo
(~/.cache/hoap3-hil/node/<hash of the lock file>, or $HOAP3_HIL_NODE_CACHE). It reads the log
with both the indexed and the streaming reader, checks every schema against the apps'
JSON-schema rules and validates sampled messages. Skipped where node or npm is missing.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent / "foxglove"
OLD_LOG = Path(__file__).parent / "data" / "log-v1-run-2.5s.mcap"
GROUP = "udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
PORT = 20000 + (os.getpid() * 17 + 5000) % 20000

pytestmark = pytest.mark.skipif(
    shutil.which("node") is None or shutil.which("npm") is None,
    reason="node and npm are needed to read logs with @mcap/core (Foxglove's MCAP library)",
)


def _cache_root() -> Path:
    env = os.environ.get("HOAP3_HIL_NODE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hoap3-hil" / "node"


@pytest.fixture(scope="module")
def node_modules() -> Path:
    """node_modules of tests/foxglove/package-lock.json, installed once per lock file."""
    lock = (HERE / "package-lock.json").read_bytes()
    dest = _cache_root() / hashlib.sha256(lock).hexdigest()[:16]
    dest.mkdir(parents=True, exist_ok=True)
    done = dest / "installed.ok"
    with open(dest / ".lock", "w") as guard:  # one install at a time (parallel test runs)
        fcntl.flock(guard, fcntl.LOCK_EX)
        if not done.exists():
            for name in ("package.json", "package-lock.json"):
                shutil.copy(HERE / name, dest / name)
            out = subprocess.run(
                ["npm", "ci", "--ignore-scripts", "--no-audit", "--no-fund", "--loglevel=error"],
                cwd=dest,
                capture_output=True,
                text=True,
                timeout=600,
            )
            assert out.returncode == 0, f"npm ci failed in {dest}:\n{out.stderr[-3000:]}"
            done.write_text("ok\n")
    return dest / "node_modules"


def _check(log: Path, modules: Path) -> tuple[int, dict]:
    out = subprocess.run(
        ["node", str(HERE / "check_log.mjs"), str(log), "--modules", str(modules)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode in (0, 1), out.stderr
    return out.returncode, json.loads(out.stdout)


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    log = tmp_path_factory.mktemp("fox") / "run.mcap"
    # 3 s lockstep: past the 2 s slope warm-up; 30 scene messages
    out = subprocess.run(
        [sys.executable, "-m", "hil.cli", "run", "--duration", "3", "--json", "--log", str(log),
         "--bus", f"{GROUP}@{PORT}"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode in (0, 1), out.stderr
    return log


def test_fresh_log_reads_in_the_apps_with_no_problem(run_log, node_modules):
    rc, rep = _check(run_log, node_modules)
    assert rep["problems"] == [] and rc == 0
    assert rep["versions"] == {"@mcap/core": "2.2.2", "@mcap/support": "1.1.0",
                               "@foxglove/schemas": "2.1.0", "ajv": "8.20.0"}  # fmt: skip
    topics = rep["topics"]
    for topic in ("/truth", "/controller", "/estimator", "/can/frames", "/can/signals",
                  "/emulator", "/tf", "/scene"):  # fmt: skip
        t = topics[topic]
        assert t["indexed"] > 0 and t["indexed"] == t["stream"], topic
        assert t["validated"] > 0 and t["schema_rule_problems"] == [], topic
    assert topics["/truth"]["indexed"] == 3000 and topics["/can/frames"]["indexed"] >= 3000
    for topic in ("/tf", "/scene"):
        assert topics[topic]["validated_official"] == topics[topic]["validated"] > 0
    assert topics["/scene"]["schema_name"] == "foxglove.SceneUpdate"


def test_the_check_finds_what_the_apps_refuse_in_an_old_log(node_modules):
    """The format-1 log (tests/data) fails in the three ways issue #15 reported: the indexed
    reader refuses its chunks, nullable fields and arrays of arrays break the schema rules,
    and its foxglove.SceneUpdate schema is not the official one."""
    rc, rep = _check(OLD_LOG, node_modules)
    assert rc == 1
    text = "\n".join(rep["problems"])
    assert "chunk index without message indexes" in text
    assert 'hil.GroundTruth.t_s: unsupported type ["number","null"]' in text
    assert "hil.SlopeEstimate.P: unsupported type" in text
    assert "hil.GroundTruth.support_polygon_xy_m: unsupported type" in text
    assert "embedded foxglove.SceneUpdate differs" in text
    # the streaming reader (the apps' fallback) still reads it all
    assert rep["topics"]["/truth"]["stream"] == 2500
