"""The live view's layouts (issue 18 points 1–2), as the viewers read them.

Looked at in Lichtblick (the open-source fork of Foxglove Studio, built from its sources and run
in headless Chromium against ``lagrange-demo --live``, 2026-12-18; doc/live_view.md), the first
layout showed no plot line (Lichtblick draws only series that say ``enabled``) and the device as a
dot under its frames' labels (the apps' camera stands 20 m off); Lichtblick refused the Foxglove
app's file outright. These tests hold what that look showed; the rules checked for Lichtblick's
file are those of its ``validateLayoutData`` (packages/suite-base/src/util/layout.ts).
"""

import json

import numpy as np
import pytest

pytest.importorskip("foxglove.layouts")

from lagrange_dynamics import default_model_path, load_device  # noqa: E402
from lagrange_dynamics.live.layout import device_layout, device_points, lichtblick_layout, write_layout  # noqa: E402

DEVICE = load_device(default_model_path())
ARMS = {arm: list(chain.joint_names) for arm, chain in DEVICE.arms.items()}
LIMITS = dict(zip(DEVICE.joint_names, (float(v) for v in DEVICE.effort_limit)))


def panels(node: dict) -> list[dict]:
    if node["type"] == "panel":
        return [node]
    return [p for item in node["items"] for p in panels(item["content"])]


def layout_json(**kwargs) -> dict:
    return json.loads(device_layout(ARMS, LIMITS, points=device_points(DEVICE), **kwargs).to_json())


def test_every_plot_series_is_enabled_and_names_a_torque_or_a_limit():
    plots = [p for p in panels(layout_json()["content"]) if p["panelType"] == "Plot"]
    assert len(plots) == len(ARMS)
    series = [s for p in plots for s in p["config"]["paths"]]
    assert series and all(s["enabled"] is True for s in series)
    torques = [s for s in series if "/torques.effort[" in s["value"]]
    assert sorted(int(s["value"].split("[")[1].rstrip("]")) for s in torques) == list(range(DEVICE.n))


def test_the_3d_view_is_framed_on_the_device():
    points = device_points(DEVICE)
    assert points.shape == (sum(c.n + 2 for c in DEVICE.arms.values()), 3)
    for chain in DEVICE.arms.values():  # the tool points are the model's own, in the device frame
        tool = chain.tool_pose(np.zeros(chain.n))[:3, 3]
        assert np.min(np.linalg.norm(points - tool, axis=1)) < 1e-12
    view = next(p for p in panels(layout_json()["content"]) if p["panelType"] == "ThreeDee")["config"]
    camera = view["cameraState"]
    low, high = points.min(axis=0), points.max(axis=0)
    assert np.allclose(camera["targetOffset"], (low + high) / 2)
    diagonal = np.linalg.norm(high - low)
    assert diagonal < camera["distance"] < 5 * diagonal  # the whole device in view, not a dot 20 m off
    assert view["scene"]["transforms"]["showLabel"] is False
    assert view["scene"]["transforms"]["axisSize"] < diagonal
    assert view["layers"]["device"]["instanceId"] == "device"


def test_a_bigger_arm_gets_a_camera_further_off():
    points = device_points(DEVICE)
    near = json.loads(device_layout(ARMS, LIMITS, points=points).to_json())
    far = json.loads(device_layout(ARMS, LIMITS, points=10 * points).to_json())
    distance = [next(p for p in panels(d["content"]) if p["panelType"] == "ThreeDee")["config"]["cameraState"]["distance"]
                for d in (near, far)]
    assert distance[1] == pytest.approx(10 * distance[0])


def mosaic_leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) == {"first", "second", "direction", "splitPercentage"}
    assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
    return mosaic_leaves(node["first"]) + mosaic_leaves(node["second"])


def test_the_lichtblick_file_is_what_lichtblick_validates_and_holds_the_same_panels():
    layout = device_layout(ARMS, LIMITS, points=device_points(DEVICE))
    data = lichtblick_layout(layout)
    # validateLayoutData: configById and globalVariables objects, playbackConfig.speed a number,
    # userNodes an object, layout an object or a panel id
    assert isinstance(data["configById"], dict) and isinstance(data["globalVariables"], dict)
    assert isinstance(data["userNodes"], dict) and isinstance(data["playbackConfig"]["speed"], float)
    leaves = mosaic_leaves(data["layout"])
    assert sorted(leaves) == sorted(data["configById"])  # every panel placed once, nothing else
    assert sorted(i.split("!")[0] for i in leaves) == ["3D", "DiagnosticSummary", "Plot", "Plot"]
    source = {p["panelType"]: p["config"] for p in panels(json.loads(layout.to_json())["content"])}
    view = next(c for i, c in data["configById"].items() if i.startswith("3D!"))
    assert view["scene"]["transforms"]["axisScale"] == source["ThreeDee"]["scene"]["transforms"]["axisSize"]
    assert view["cameraState"] == source["ThreeDee"]["cameraState"]
    assert view["layers"] == source["ThreeDee"]["layers"]
    plots = [c for i, c in data["configById"].items() if i.startswith("Plot!")]
    assert [c["lichtblickPanelTitle"] for c in plots] == [f"{arm}: torque [N m | N] and effort limits" for arm in ARMS]
    # the split proportions survive: plots 3 : side 2, then 3D 2 : diagnostics 1
    assert data["layout"]["splitPercentage"] == pytest.approx(60.0)
    assert data["layout"]["second"]["splitPercentage"] == pytest.approx(100 * 2 / 3)


def test_write_layout_writes_both_files(tmp_path):
    path = write_layout(tmp_path / "view.json", device_layout(ARMS, LIMITS, points=device_points(DEVICE)))
    assert json.loads(path.read_text())["content"]["type"] == "split"
    assert "configById" in json.loads((tmp_path / "view.lichtblick.json").read_text())
