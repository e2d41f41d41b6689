"""The Foxglove layout the live view ships (built with foxglove-sdk's ``foxglove.layouts``).

One torque plot per arm — each joint's ``~/torques`` effort [N m | N] against time, its effort
limits dashed in the same colour — beside a 3D view of the device (the URDF on
``/robot_description``, posed by the measured joint states; the tool poses) and the diagnostics
summary (the node's and the simulator's status). Import the written JSON in the Foxglove app
(Layouts → Import from file) once; it names only topics the bridge serves (:mod:`.bridge`).
"""

from __future__ import annotations

from pathlib import Path

import foxglove.layouts as fl

from lagrange_dynamics.live.bridge import DESCRIPTION_TOPIC, EFFORT_LIMITS_TOPIC

__all__ = ["device_layout", "write_layout"]

COLOURS = ["#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7", "#9c755f"]


def _torque_plot(arm: str, joints: list[str], offset: int, node_base: str, limited: set[str]) -> fl.PlotPanel:
    series = []
    for k, joint in enumerate(joints):
        colour = COLOURS[k % len(COLOURS)]
        series.append(fl.PlotSeries(value=f"{node_base}/torques.effort[{offset + k}]", label=joint, color=colour,
                                    timestamp_method="headerStamp"))
        if joint in limited:
            for side in ("upper", "lower"):
                series.append(fl.PlotSeries(value=f"{EFFORT_LIMITS_TOPIC}.{side}.{joint}", label=f"{joint} limit",
                                            color=colour, line_style="dashed", line_size=1.0,
                                            timestamp_method="receiveTime"))
    return fl.PlotPanel(title=f"{arm}: torque [N m | N] and effort limits", config=fl.PlotConfig(
        paths=series, show_legend=True, legend_display="left", x_axis_val="timestamp", following_view_width=10.0,
        y_axis_label="N m | N"))


def device_layout(arms: dict[str, list[str]], effort_limits: dict[str, float], node_name: str = "feedforward",
                  joint_states: str = "/joint_states") -> fl.Layout:
    """The layout for a device: ``arms`` arm → its joints (device order), ``effort_limits`` joint →
    limit (inf: none, no dashed line); ``node_name`` the feedforward node's (its topics' prefix)."""
    node_base = "/" + node_name.strip("/")
    limited = {joint for joint, limit in effort_limits.items() if limit != float("inf")}
    plots, offset = [], 0
    for arm, joints in arms.items():
        plots.append(fl.SplitItem(content=_torque_plot(arm, joints, offset, node_base, limited)))
        offset += len(joints)
    urdf = fl.BaseRendererUrdfLayerSettings(
        layer_id="foxglove.Urdf", label="device", source_type="topic", topic=DESCRIPTION_TOPIC,
        control_mode="jointStates", joint_states_topic=joint_states, display_mode="visual", show_axis=False)
    poses = {f"{node_base}/{arm}/tool_pose": fl.BaseRendererPoseTopicSettings(visible=True, type="axis", axis_scale=0.5)
             for arm in arms}
    view = fl.ThreeDeePanel(title="device", config=fl.ThreeDeeConfig(
        layers={"device": urdf}, topics=poses, follow_tf="world", follow_mode="follow-pose"))
    status = fl.DiagnosticsSummaryPanel(title="diagnostics", config=fl.DiagnosticsSummaryConfig(sort_by_level=True))
    side = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=2, content=view),
                                                         fl.SplitItem(proportion=1, content=status)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="column", items=plots)),
        fl.SplitItem(proportion=2, content=side)]))


def write_layout(path: str | Path, layout: fl.Layout) -> Path:
    """Write ``layout`` as the JSON the Foxglove app imports; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(layout.to_json())
    return path
