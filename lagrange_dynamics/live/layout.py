"""The Foxglove layout the live view ships (built with foxglove-sdk's ``foxglove.layouts``).

One torque plot per arm — each joint's ``~/torques`` effort [N m | N] against time, its effort
limits dashed in the same colour — beside a 3D view of the device (the URDF on
``/robot_description``, posed by the measured joint states; the tool poses) and the diagnostics
summary (the node's and the simulator's status). Import the written JSON in the Foxglove app
(Layouts → Import from file) once; it names only topics the bridge serves (:mod:`.bridge`).

The 3D view is framed on the device: Lichtblick's default camera (Studio's code) stands 20 m
off, with frame axes of 0.2 m and labels, where the master device spans 0.5 m (seen in
Lichtblick, doc/live_view.md: the device was a dot behind its frames' labels). Every plot series
says ``enabled`` (Lichtblick draws none that does not). :func:`lichtblick_layout` writes the same layout in the format of Lichtblick, the
open-source fork of Foxglove Studio 1.x (``configById`` and a binary mosaic tree; it refuses the
Foxglove app's ``content`` tree): the panel configurations are the same keys, except the frame
axes' size (``axisScale`` there, ``axisSize`` here).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

import foxglove.layouts as fl

from lagrange_dynamics.live.bridge import DESCRIPTION_TOPIC, EFFORT_LIMITS_TOPIC

__all__ = ["device_layout", "device_points", "lichtblick_layout", "write_layout"]

COLOURS = ["#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7", "#9c755f"]
URDF_LAYER = "device"  # the URDF layer's key and instance id


def _torque_plot(arm: str, joints: list[str], offset: int, node_base: str, limited: set[str]) -> fl.PlotPanel:
    series = []
    for k, joint in enumerate(joints):
        colour = COLOURS[k % len(COLOURS)]
        series.append(fl.PlotSeries(value=f"{node_base}/torques.effort[{offset + k}]", label=joint, color=colour,
                                    timestamp_method="headerStamp", enabled=True))
        if joint in limited:
            for side in ("upper", "lower"):
                series.append(fl.PlotSeries(value=f"{EFFORT_LIMITS_TOPIC}.{side}.{joint}", label=f"{joint} limit",
                                            color=colour, line_style="dashed", line_size=1.0,
                                            timestamp_method="receiveTime", enabled=True))
    return fl.PlotPanel(title=f"{arm}: torque [N m | N] and effort limits", config=fl.PlotConfig(
        paths=series, show_legend=True, legend_display="left", x_axis_val="timestamp", following_view_width=10.0,
        y_axis_label="N m | N"))


def device_points(device) -> np.ndarray:
    """(k, 3) [m]: every arm's base origin, joint points and tool point at q = 0, in the device
    frame (``world``): what the 3D view frames. ``device``: a :class:`~lagrange_dynamics.dynamics.device.Device`."""
    from lagrange_dynamics.dynamics.kinematics import forward_kinematics
    points = []
    for chain in device.arms.values():
        base = np.asarray(chain.spec.base_xyz, float)
        zero = np.zeros((1, chain.n))
        points += [base[None], forward_kinematics(chain.params, zero).joint_point[0] + base,
                   chain.tool_pose(zero[0])[None, :3, 3]]
    return np.concatenate(points)


def _camera(points: np.ndarray) -> tuple[fl.ThreeDeeCameraState, float]:
    """A camera on the centre of ``points`` (k, 3) [m], far enough to see them all (4 × the
    radius of their box, at least 0.5 m), looking down at 60° from the +x+y side; and that radius."""
    low, high = points.min(axis=0), points.max(axis=0)
    radius = max(float(np.linalg.norm(high - low)) / 2.0, 0.1)
    camera = fl.ThreeDeeCameraState(distance=max(4.0 * radius, 0.5), perspective=True, phi=60.0, theta_offset=45.0,
                                    target=(0.0, 0.0, 0.0), target_offset=tuple(float(v) for v in (low + high) / 2),
                                    target_orientation=(0.0, 0.0, 0.0, 1.0), fovy=45.0, near=0.01, far=100.0)
    return camera, radius


def device_layout(arms: dict[str, list[str]], effort_limits: dict[str, float], node_name: str = "feedforward",
                  joint_states: str = "/joint_states", points: np.ndarray | None = None) -> fl.Layout:
    """The layout for a device: ``arms`` arm → its joints (device order), ``effort_limits`` joint →
    limit (inf: none, no dashed line); ``node_name`` the feedforward node's (its topics' prefix);
    ``points`` (k, 3) [m] in the device frame (:func:`device_points`): the 3D view is framed on
    them, with frame axes a tenth of their size (none given: the app's default camera)."""
    node_base = "/" + node_name.strip("/")
    limited = {joint for joint, limit in effort_limits.items() if limit != float("inf")}
    plots, offset = [], 0
    for arm, joints in arms.items():
        plots.append(fl.SplitItem(content=_torque_plot(arm, joints, offset, node_base, limited)))
        offset += len(joints)
    urdf = fl.BaseRendererUrdfLayerSettings(
        layer_id="foxglove.Urdf", instance_id=URDF_LAYER, label="device", visible=True, source_type="topic",
        topic=DESCRIPTION_TOPIC, control_mode="jointStates", joint_states_topic=joint_states, display_mode="visual",
        show_axis=False)
    camera, scene, pose_scale = None, None, 0.5
    if points is not None:
        camera, radius = _camera(np.asarray(points, float).reshape(-1, 3))
        axis = 0.1 * radius / 0.2  # the apps' axes are 0.2 m long at scale 1
        scene = fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(show_label=False, axis_size=axis))
        pose_scale = 2.0 * axis  # the tool poses twice the frames' size
    poses = {f"{node_base}/{arm}/tool_pose": fl.BaseRendererPoseTopicSettings(visible=True, type="axis",
                                                                               axis_scale=pose_scale)
             for arm in arms}
    view = fl.ThreeDeePanel(title="device", config=fl.ThreeDeeConfig(
        layers={URDF_LAYER: urdf}, topics=poses, follow_tf="world", follow_mode="follow-pose", camera_state=camera,
        scene=scene))
    status = fl.DiagnosticsSummaryPanel(title="diagnostics", config=fl.DiagnosticsSummaryConfig(sort_by_level=True))
    side = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=2, content=view),
                                                         fl.SplitItem(proportion=1, content=status)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="column", items=plots)),
        fl.SplitItem(proportion=2, content=side)]))


_LICHTBLICK_PANELS = {"ThreeDee": "3D", "DiagnosticsSummary": "DiagnosticSummary"}


def lichtblick_layout(layout: fl.Layout) -> dict:
    """``layout`` in Lichtblick's format: ``configById`` (panel id ``<type>!<k>`` → its config,
    the title as ``lichtblickPanelTitle``), ``layout`` (a binary mosaic: ``first``, ``second``,
    ``direction``, ``splitPercentage``), ``globalVariables``, ``userNodes``, ``playbackConfig``."""
    counter = itertools.count(1)
    config_by_id: dict[str, dict] = {}

    def node(item: dict):
        if item["type"] == "panel":
            panel_id = f"{_LICHTBLICK_PANELS.get(item['panelType'], item['panelType'])}!{next(counter)}"
            config = json.loads(json.dumps(item.get("config", {})))
            transforms = config.get("scene", {}).get("transforms", {})
            if "axisSize" in transforms:
                transforms["axisScale"] = transforms.pop("axisSize")
            if "title" in item:
                config["lichtblickPanelTitle"] = item["title"]  # Studio 1.x: foxglovePanelTitle
            config_by_id[panel_id] = config
            return panel_id
        return split(item["direction"], item["items"])

    def split(direction: str, items: list[dict]):
        if len(items) == 1:
            return node(items[0]["content"])
        total = sum(i.get("proportion", 1.0) for i in items)
        return {"first": node(items[0]["content"]), "second": split(direction, items[1:]), "direction": direction,
                "splitPercentage": 100.0 * items[0].get("proportion", 1.0) / total}

    tree = node(json.loads(layout.to_json())["content"])
    return {"configById": config_by_id, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1.0},
            "layout": tree}


def write_layout(path: str | Path, layout: fl.Layout) -> Path:
    """Write ``layout`` as the JSON the Foxglove app imports, and beside it (``<stem>.lichtblick.json``)
    the same for Lichtblick; returns the Foxglove file's path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(layout.to_json())
    path.with_name(f"{path.stem}.lichtblick.json").write_text(json.dumps(lichtblick_layout(layout), indent=1))
    return path
