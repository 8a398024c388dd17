"""docs/foxglove-layout.json imports in Lichtblick/Foxglove and shows what the log has.

The checks follow Lichtblick's code: `validateLayoutData` (packages/suite-base/src/util/
layout.ts: configById and globalVariables objects, playbackConfig.speed a number, layout a
mosaic), panel ids `<type>!<id>` with the types of packages/suite-base/src/panels/index.ts, the
3D panel's RendererConfig (followTf, topics), PlotConfig paths, the Log panel's topicToRender.
Every plotted message path must name a numeric field of that topic's schema. A plot's y bounds
(`minYValue`, `maxYValue`), when given, must be numbers with min < max: the app converts them
with `+value` (packages/suite-base/src/panels/Plot), so `""` becomes 0 and a `""`/`""` pair is
the y range 0..0 on which no data shows (issue #23). tests/test_lichtblick_browser.py checks the
rendered plots in the real app.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hil.recording import SCHEMAS, TOPICS

LAYOUT = Path(__file__).parents[1] / "docs" / "foxglove-layout.json"
PANEL_TYPES = {"3D", "Plot", "RawMessages", "RawMessagesVirtual", "RosOut", "StateTransitions",
               "Table", "Tab", "Image", "Gauge", "Indicator"}  # fmt: skip


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text())


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"direction", "first", "second"}, node
    assert node["direction"] in ("row", "column")
    return _leaves(node["first"]) + _leaves(node["second"])


def _field(topic: str, path: str) -> dict:
    """The schema of `field[.field][index]` in `topic`'s schema."""
    sch = SCHEMAS[TOPICS[topic]]
    for part in path.split("."):
        m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", part)
        assert m, path
        sch = sch["properties"][m.group(1)]
        if m.group(2) is not None:
            assert sch["type"] == "array"
            if "maxItems" in sch:
                assert int(m.group(2)) < sch["maxItems"], path
            sch = sch["items"]
    return sch


def test_layout_passes_lichtblicks_import_check(layout):
    assert isinstance(layout["configById"], dict) and isinstance(layout["globalVariables"], dict)
    assert isinstance(layout["playbackConfig"]["speed"], int | float)
    assert isinstance(layout.get("userNodes", {}), dict)
    leaves = _leaves(layout["layout"])
    assert sorted(leaves) == sorted(layout["configById"])
    assert {p.split("!")[0] for p in leaves} <= PANEL_TYPES


def test_layout_panels_show_the_logged_channels(layout):
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "world"
    visible = {t for t, s in three_d["topics"].items() if s.get("visible")}
    assert visible == {"/robot", "/scene", "/tf"}  # the robot's shape, the scene, the frames
    assert {TOPICS[t] for t in visible} == {"foxglove.SceneUpdate", "foxglove.FrameTransforms"}
    plotted = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    for value in plotted:
        topic, _, path = value[1:].partition(".")
        assert _field("/" + topic, path)["type"] in ("number", "integer"), value
    assert {"/truth.ramp_roll_rad", "/controller.roll_est_rad", "/truth.ramp_pitch_rad",
            "/controller.pitch_est_rad", "/controller.error_xy_m[0]",
            "/controller.compute_us"} <= set(plotted)  # fmt: skip
    raw = next(v for k, v in panels.items() if k.startswith("RawMessages!"))
    assert raw["topicPath"] == "/can/frames"
    log = next(v for k, v in panels.items() if k.startswith("RosOut!"))
    assert TOPICS[log["topicToRender"]] == "foxglove.Log"
    for v in panels.values():
        for p in v.get("paths", []):
            assert p["timestampMethod"] == "receiveTime" and p["enabled"] is True


def y_range_problems(plot: dict) -> list[str]:
    """What is wrong with a plot config's y bounds as the app reads them (`+value`)."""
    out = []
    bounds = {}
    for key in ("minYValue", "maxYValue"):
        if key not in plot or plot[key] is None:
            continue  # absent: the app fits the range to the data
        v = plot[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            out.append(f"{key} is {v!r}: the app reads it as {key} = +{v!r}, give a number or "
                       "leave it out")  # fmt: skip
        else:
            bounds[key] = v
    if len(bounds) == 2 and not bounds["minYValue"] < bounds["maxYValue"]:
        out.append(f"minYValue {bounds['minYValue']} is not below maxYValue {bounds['maxYValue']}")
    return out


def test_plots_y_range_is_fitted_to_the_data_or_valid(layout):
    plots = {k: v for k, v in layout["configById"].items() if k.startswith("Plot!")}
    assert len(plots) == 3
    for key, plot in plots.items():
        assert y_range_problems(plot) == [], key


def test_the_y_range_check_finds_the_empty_plots_of_issue_23():
    """The layout as shipped before: "" bounds, the y range 0..0 in the app."""
    assert len(y_range_problems({"minYValue": "", "maxYValue": ""})) == 2
    assert y_range_problems({"minYValue": "-1"}) != []  # a string, even of a number
    assert y_range_problems({"minYValue": 1, "maxYValue": 1}) != []
    assert y_range_problems({"minYValue": -0.3, "maxYValue": 0.3}) == []
    assert y_range_problems({}) == [] and y_range_problems({"maxYValue": 2.5}) == []
