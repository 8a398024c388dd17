"""A log and the live view in the real Lichtblick web app, in headless Chromium (issue #23).

The app is the static build in `../shared/lichtblick/web` beside the repository (or
$HOAP3_HIL_LICHTBLICK/web); tests/lichtblick/drive.mjs serves it with
docs/foxglove-layout.json as its default layout (the index.html placeholder) and drives Debian's
Chromium with puppeteer-core (pinned in tests/lichtblick/package-lock.json, installed with
`npm ci` into ~/.cache/hoap3-hil/node/<hash of the lock file>, or $HOAP3_HIL_NODE_CACHE). One
browser for the module; each page has fresh storage. On a short `hil run` log:

- the Problems tab lists nothing and the console has no error (nor an uncaught exception);
- every channel of the log (its MCAP summary) is in the Topics tab with its schema, and its
  message shows decoded in a Raw Messages panel (a layout of one per channel);
- each plot of the layout is not degenerate: its series' pixels span most of the plot's width
  as curves (a y range that misses the data draws vertical lines or nothing; a time axis that
  starts at the epoch squashes the data into the right edge), read from a screenshot;
- the 3D panel's settings show no error marker and list a frame for every URDF link.

The same for `hil run --live`: the app connects with its own subprotocol, the topics appear,
data flows (the Raw Messages panel's cycle grows), the plots start at the run's time. The
layout of before (its "" y bounds) with a frame that does not exist fails the plot and 3D
checks: they can fail. Skipped, with the reason, without the app, Chromium, or node and npm.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).parents[1]
HERE = Path(__file__).parent / "lichtblick"
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
GROUP = "udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
PORT = 18700 + (os.getpid() * 13) % 50  # the log's run; the live run takes PORT + 50


def _app_dir() -> Path:
    env = os.environ.get("HOAP3_HIL_LICHTBLICK")
    return (Path(env) if env else ROOT.parent / "shared" / "lichtblick") / "web"


def _chromium() -> str | None:
    env = os.environ.get("HOAP3_HIL_CHROMIUM")
    for c in (env, "/usr/lib/chromium/chromium", shutil.which("chromium")):
        if c and os.access(c, os.X_OK):
            return c
    return None


def _skip_reason() -> str | None:
    if not (_app_dir() / "index.html").exists():
        return (f"no Lichtblick web build at {_app_dir()} (../shared/lichtblick/web beside the "
                "repository, or set HOAP3_HIL_LICHTBLICK)")  # fmt: skip
    if _chromium() is None:
        return "no Chromium (apt-get install chromium, or set HOAP3_HIL_CHROMIUM)"
    if shutil.which("node") is None or shutil.which("npm") is None:
        return "node and npm are needed to drive Chromium with puppeteer-core"
    return None


pytestmark = pytest.mark.skipif(_skip_reason() is not None, reason=str(_skip_reason()))


def _cache_root() -> Path:
    env = os.environ.get("HOAP3_HIL_NODE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hoap3-hil" / "node"


@pytest.fixture(scope="module")
def node_modules() -> Path:
    """node_modules of tests/lichtblick/package-lock.json, installed once per lock file."""
    lock = (HERE / "package-lock.json").read_bytes()
    dest = _cache_root() / hashlib.sha256(lock).hexdigest()[:16]
    dest.mkdir(parents=True, exist_ok=True)
    with open(dest / ".lock", "w") as guard:  # one install at a time (parallel test runs)
        fcntl.flock(guard, fcntl.LOCK_EX)
        if not (dest / "installed.ok").exists():
            for name in ("package.json", "package-lock.json"):
                shutil.copy(HERE / name, dest / name)
            out = subprocess.run(
                ["npm", "ci", "--ignore-scripts", "--no-audit", "--no-fund", "--loglevel=error"],
                cwd=dest, capture_output=True, text=True, timeout=600,
            )  # fmt: skip
            assert out.returncode == 0, f"npm ci failed in {dest}:\n{out.stderr[-3000:]}"
            (dest / "installed.ok").write_text("ok\n")
    return dest / "node_modules"


class Browser:
    """tests/lichtblick/drive.mjs: one JSON command in, one JSON answer out."""

    def __init__(self, modules: Path) -> None:
        self.proc = subprocess.Popen(
            ["node", str(HERE / "drive.mjs"), "--app", str(_app_dir()), "--chromium",
             str(_chromium()), "--modules", str(modules)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        self._lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.ready = self._answer(60)

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._lines.put(line)
        self._lines.put(None)

    def _answer(self, timeout_s: float) -> dict:
        try:
            line = self._lines.get(timeout=timeout_s)
        except queue.Empty:
            raise AssertionError(f"drive.mjs: no answer in {timeout_s:.0f} s") from None
        if line is None:
            raise AssertionError(f"drive.mjs ended: {self.proc.stderr.read()[-2000:]}")
        return json.loads(line)

    def __call__(self, op: str, **kw) -> dict:
        """kw: the command's fields (timeout_s: the page wait's, in the driver)."""
        self.proc.stdin.write(json.dumps({"op": op, **kw}) + "\n")
        self.proc.stdin.flush()
        out = self._answer(kw.get("timeout_s", 30) + 90)
        assert "error" not in out, f"{op}: {out['error']}"
        return out

    def close(self) -> None:
        try:
            self("quit")
        finally:
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def checks_layout(text: str, topics: list[str]) -> str:
    """The layout as shipped before issue #23 ("" y bounds) with a display frame that no
    message has (what the plot and 3D checks must catch), beside one Raw Messages panel per
    topic (each channel decoded)."""
    layout = json.loads(text)
    for key, panel in layout["configById"].items():
        if key.startswith("Plot!"):
            panel["minYValue"] = panel["maxYValue"] = ""
        if key.startswith("3D!"):
            panel["followTf"] = "no_such_frame"
    ids = [f"RawMessages!t{i}" for i in range(len(topics))]
    raw_config = {"diffTopicPath": "", "diffMethod": "custom", "diffEnabled": False,
                  "showFullMessageForDiff": False}  # fmt: skip
    for i, t in zip(ids, topics, strict=True):
        layout["configById"][i] = {"topicPath": t, **raw_config}

    def mosaic(items: list[str]):
        if len(items) == 1:
            return items[0]
        half = len(items) // 2
        return {"direction": "column", "first": mosaic(items[:half]),
                "second": mosaic(items[half:]),
                "splitPercentage": 100 * half / len(items)}  # fmt: skip

    raw = {"direction": "row", "first": mosaic(ids[: len(ids) // 2]),
           "second": mosaic(ids[len(ids) // 2 :])}  # fmt: skip
    layout["layout"] = {"direction": "row", "first": layout["layout"], "second": raw,
                        "splitPercentage": 50}  # fmt: skip
    return json.dumps(layout)


@pytest.fixture(scope="module")
def browser(node_modules):
    b = Browser(node_modules)
    b("layout", name="shipped", text=LAYOUT.read_text())
    yield b
    b.close()


def _summary_channels(path: Path) -> dict[str, str]:
    """topic -> schema name, from the log's MCAP summary (the mcap library)."""
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return {c.topic: s.schemas[c.schema_id].name for c in s.channels.values()}


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    log = tmp_path_factory.mktemp("lichtblick") / "run.mcap"
    out = subprocess.run(
        [sys.executable, "-m", "hil.cli", "run", "--duration", "1.5", "--json", "--log", str(log),
         "--bus", f"{GROUP}@{PORT}"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode in (0, 1), out.stderr
    return log


RAW = '[data-testid="panel-mouseenter-container RawMessages!hil-frames"]'
PANEL = '[data-testid="panel-mouseenter-container {}"]'


def _open(browser, layout: str, query: str) -> int:
    page = browser("open", layout=layout, query=query)["page"]
    # loaded: the raw frames decoded, the plots' legends with values
    browser("wait_text", page=page, selector=RAW, text="hil.CanFrames @", timeout_s=120)
    browser("wait_text", page=page, selector=PANEL.format("Plot!hil-slope"), text="0.",
            timeout_s=60)  # fmt: skip
    time.sleep(1.0)  # the plots' worker draws what it has
    return page


@pytest.fixture(scope="module")
def log_page(browser, short_log):
    url = browser("file", name="run.mcap", path=str(short_log))["url"]
    page = _open(browser, "shipped", f"ds=remote-file&ds.url={url}")
    yield page, url
    browser("close", page=page)


# -- what the checks read ------------------------------------------------------------------
def problems(browser, page: int) -> str:
    browser("click", page=page, selector='[data-testid="problems-left"]')
    browser("wait_text", page=page, selector='[data-testid="sidebar-left"]', text="Problems")
    time.sleep(0.3)
    return browser("text", page=page, selector='[data-testid="sidebar-left"]')["texts"][0]


def topics_listed(browser, page: int) -> dict[str, str]:
    """topic -> schema name, as the Topics tab lists them."""
    browser("click", page=page, selector='[data-testid="topics-left"]')
    time.sleep(0.5)
    text = browser("text", page=page, selector='[data-testid="sidebar-left"]')["texts"][0]
    lines = [x.strip() for x in text.splitlines() if x.strip()]
    return {a: b for a, b in zip(lines, lines[1:], strict=False) if a.startswith("/")}


def console_errors(browser, page: int) -> list[str]:
    log = browser("console", page=page)
    return [m["text"] for m in log["console"] if m["type"] == "error"] + log["pageerrors"]


def three_d(browser, page: int) -> tuple[list[str], list[str]]:
    """(frames listed, error/warning markers) of the 3D panel's settings tree."""
    browser(
        "click", page=page, selector=PANEL.format("3D!hil-scene") + ' [data-testid="SettingsIcon"]'
    )
    browser("click", page=page, selector='[data-testid="settings__nodeHeaderToggle__transforms"]')
    time.sleep(0.5)
    ids = browser(
        "eval",
        page=page,
        js="""[...document.querySelectorAll(
        '[data-testid="sidebar-left"] [data-testid]')].map((e) => e.dataset.testid)""",
    )["value"]
    prefix = "settings__nodeHeaderToggle__transforms-frame:"
    frames = [i[len(prefix) :] for i in ids if i.startswith(prefix)]
    return frames, [i for i in ids if i in ("ErrorIcon", "WarningIcon")]


PLOTS = ("Plot!hil-slope", "Plot!hil-com", "Plot!hil-compute")


def plot_extent(canvas: dict) -> tuple[float, float]:
    """(fraction of the chart's pixel columns holding a series pixel, median fraction of its
    rows such a column holds), from the chart canvas's pixels: a curve across the chart is
    about (1, small); vertical lines, a series squashed into an edge or nothing give few
    columns. Series are the saturated colours (axes, grid and labels are grey; the legend and
    the playback bar are not drawn on the canvas)."""
    per_col = np.asarray(canvas["columns"])[2:-2]
    cols = per_col > 0
    if not cols.any():
        return 0.0, 0.0
    return float(cols.mean()), float(np.median(per_col[cols]) / canvas["height"])


def plot_extents(browser, page: int) -> dict[str, tuple[float, float]]:
    """plot_extent of each Plot panel's chart (panel id -> extent), in one read."""
    sel = '[data-testid^="panel-mouseenter-container Plot!"] canvas'
    return {c["panel"]: plot_extent(c) for c in browser("columns", page=page, selector=sel)
            ["canvases"]}  # fmt: skip


def good_plot(extent: tuple[float, float]) -> bool:
    cols, rows = extent
    return cols >= 0.5 and rows <= 0.3


# -- the log --------------------------------------------------------------------------------
def test_log_opens_with_no_problem_and_no_console_error(browser, log_page):
    page, _ = log_page
    text = problems(browser, page)
    assert "No problems found" in text, text
    assert console_errors(browser, page) == []


def test_every_channel_is_listed_with_its_schema(browser, log_page, short_log):
    page, _ = log_page
    want = _summary_channels(short_log)
    assert len(want) == 10 and "/events" in want and "/robot" in want
    assert topics_listed(browser, page) == want


def test_each_plot_shows_its_data(browser, log_page, tmp_path):
    page, _ = log_page
    ext = plot_extents(browser, page)
    assert set(ext) == set(PLOTS)
    for k, e in ext.items():
        assert good_plot(e), (k, e)


def test_3d_panel_has_no_error_and_shows_the_robot_frames(browser, log_page):
    import sesc
    from robot_emu import HOAP3_URDF

    page, _ = log_page
    frames, markers = three_d(browser, page)
    links = set(sesc.KinematicTree.from_urdf(HOAP3_URDF).link_names)
    assert markers == []
    assert set(frames) == links | {"world", "ramp"} and len(frames) == len(set(frames))


@pytest.fixture(scope="module")
def checks_page(browser, log_page, short_log):
    """The log in checks_layout: (page, topic -> Raw Messages text, plot extents, 3D markers)."""
    _, url = log_page
    want = _summary_channels(short_log)
    topics = sorted(want)
    browser("layout", name="checks", text=checks_layout(LAYOUT.read_text(), topics))
    page = browser("open", layout="checks", query=f"ds=remote-file&ds.url={url}")["page"]
    try:
        for i, topic in enumerate(topics):
            sel = PANEL.format(f"RawMessages!t{i}")
            # the panel's header names the schema and the message's time: it decoded
            browser("wait_text", page=page, selector=sel, text=f"{want[topic]} @ ", timeout_s=120)
        texts = {t: browser("text", page=page, selector=PANEL.format(f"RawMessages!t{i}"))
                 ["texts"][0] for i, t in enumerate(topics)}  # fmt: skip
        browser("wait_text", page=page, selector=PANEL.format("Plot!hil-slope"), text="0.")
        time.sleep(1.0)
        ext = plot_extents(browser, page)
        _, markers = three_d(browser, page)
        errors = console_errors(browser, page)
    finally:
        browser("close", page=page)
    return texts, ext, markers, errors


def test_every_channel_decodes_in_raw_messages(checks_page, short_log):
    texts, _, _, errors = checks_page
    assert set(texts) == set(_summary_channels(short_log)) and errors == []
    # a field of each message shows: the decoded content, not only the header
    fields = {"/can/frames": "frames", "/can/signals": "cycle", "/controller": "compute_us",
              "/emulator": "deadline_misses", "/estimator": "roll_std_rad", "/events": "message",
              "/robot": "entities", "/scene": "entities", "/tf": "transforms",
              "/truth": "stability_margin_m"}  # fmt: skip
    for topic, text in texts.items():
        assert re.search(rf"(^|\n)\s*{fields[topic]}\b", text), (topic, text[:300])
    assert "hil run started" in texts["/events"]


def test_the_checks_fail_on_the_layout_of_before(checks_page):
    _, ext, markers, _ = checks_page
    assert set(ext) == set(PLOTS)
    assert not any(good_plot(e) for e in ext.values()), ext
    assert "ErrorIcon" in markers


# -- the live view ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def live_page(browser, tmp_path_factory):
    # lockstep takes every core it gets: niced, it leaves the browser what it needs (the run
    # goes slower, data still flows); a session of its own: the run and its node processes
    # are stopped together at the end
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", "--duration", "120", "--json", "--no-log",
         "--live", "127.0.0.1:0", "--bus", f"{GROUP}@{PORT + 50}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: os.nice(15),
    )  # fmt: skip
    try:
        url, t0 = None, time.monotonic()
        while url is None and time.monotonic() - t0 < 120:
            line = proc.stderr.readline()
            if not line:
                break
            m = re.search(r"live view: (ws://127\.0\.0\.1:\d+)", line)
            url = m.group(1) if m else None
        assert url, "no live view URL on stderr"
        threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep it flowing
        page = _open(browser, "shipped", f"ds=foxglove-websocket&ds.url={url}")
        yield browser, page, proc
        browser("close", page=page)
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):  # no log to keep
            try:
                os.killpg(proc.pid, sig)
                proc.wait(10)
                break
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue


def _cycle(browser, page: int) -> int:
    text = browser("text", page=page, selector=RAW)["texts"][0]
    return int(re.search(r"cycle\s+(\d+)", text).group(1))


def test_live_view_connects_and_shows_the_run_as_it_goes(live_page, tmp_path):
    browser, page, proc = live_page
    assert proc.poll() is None, "the run ended before the checks"
    text = problems(browser, page)
    assert "No problems found" in text, text
    assert console_errors(browser, page) == []
    listed = topics_listed(browser, page)
    assert listed == {"/can/frames": "hil.CanFrames", "/can/signals": "hil.CanSignals.fd",
                      "/controller": "hil.ControllerCycle", "/emulator": "hil.EmulatorCycle",
                      "/estimator": "hil.SlopeEstimate", "/events": "foxglove.Log",
                      "/robot": "foxglove.SceneUpdate", "/scene": "foxglove.SceneUpdate",
                      "/tf": "foxglove.FrameTransforms", "/truth": "hil.GroundTruth"}  # fmt: skip
    a = _cycle(browser, page)
    time.sleep(1.0)
    b = _cycle(browser, page)
    assert b > a, "no data flows"
    # the time axis is the run's: each plot's series spans its width
    ext = plot_extents(browser, page)
    for k, e in ext.items():
        assert good_plot(e), (k, e)
    frames, markers = three_d(browser, page)
    assert markers == [] and {"world", "ramp", "WAIST", "R_FOOT", "HEAD"} <= set(frames)
