"""Every number of a model can be NaN, every model text can be a trap (issue 17, points 4 and 5).

A URDF (file, parameter, topic) or YAML with a non-finite number is refused when it is loaded,
naming the element; robot_description text is never opened as a path; a model file that is a
device or a FIFO is refused before it is read; the last guards (chain parameters, cycle policy)
refuse a hand-built spec with a NaN; both nodes exit 2 naming the element instead of sending torques.
"""

import dataclasses
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.dynamics.chain import Chain
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.feedforward.policy import CyclePolicy
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.model_text import MAX_MODEL_BYTES, read_text_file, urdf_text
from lagrange_dynamics.urdf import device_from_urdf, spec_to_urdf

BIN = Path(sys.executable).parent
SPEC = read_device_file(default_model_path())
URDF = spec_to_urdf(SPEC)
ARMS = [("left", "world", "left_link_6"), ("right", "world", "right_link_6")]


def _first_number(text: str, marker: str, value: str = "nan", after: str = "") -> str:
    """``text`` with the first number after ``marker`` (searched from ``after``) replaced by ``value``."""
    start = text.index(after) if after else 0
    k = text.index(marker, start) + len(marker)
    end = min(i for i in (text.find(" ", k), text.find('"', k)) if i >= 0)
    return text[:k] + value + text[end:]


def _with_effort_nan(text: str) -> str:
    return _first_number(text, 'effort="', after='<joint name="left_joint_2"')


def _with_effort_zero(text: str) -> str:
    """URDF effort="0": once read as "unlimited", refused now as the YAML refuses 0 (issue 27, item 7)."""
    return _first_number(text, 'effort="', "0", after='<joint name="left_joint_2"')


HOSTILE = {
    "limit/effort": _with_effort_nan,
    "axis/xyz": lambda t: _first_number(t, '<axis xyz="'),
    "inertial/origin/xyz": lambda t: _first_number(t, '<origin xyz="', after="<inertial>"),
    "inertial/inertia/izz": lambda t: _first_number(t, 'izz="'),
    "inertial/mass": lambda t: _first_number(t, '<mass value="'),
    "origin/rpy": lambda t: _first_number(t, 'rpy="', "inf", after="<joint "),
}


@pytest.mark.parametrize("element", sorted(HOSTILE))
def test_a_non_finite_urdf_number_is_refused_naming_the_element(element):
    text = HOSTILE[element](URDF)
    with pytest.raises(ModelError) as info:
        device_from_urdf(text, ARMS)
    message = str(info.value)
    assert element in message and ("joint '" in message or "link '" in message), message


def test_a_negative_urdf_effort_limit_is_refused():
    text = _first_number(URDF, 'effort="', "-5")
    with pytest.raises(ModelError, match="limit/effort"):
        device_from_urdf(text, ARMS)


def test_robot_description_text_is_never_a_path(tmp_path):
    path = tmp_path / "device.urdf"
    path.write_text(URDF)
    with pytest.raises(ModelError, match="not URDF text"):
        device_from_urdf(str(path), ARMS)
    with pytest.raises(ModelError, match="not URDF text"):
        device_from_urdf("/dev/zero", ARMS)
    assert device_from_urdf(path, ARMS).arms[0].joint_names == SPEC.arms[0].joint_names  # a Path is a file


def test_a_byte_order_mark_is_accepted_and_size_is_bounded(tmp_path):
    assert Device(device_from_urdf("\ufeff" + URDF, ARMS)).n == 12
    (tmp_path / "bom.urdf").write_bytes(b"\xef\xbb\xbf" + URDF.encode())
    assert Device(device_from_urdf(tmp_path / "bom.urdf", ARMS)).n == 12
    with pytest.raises(ModelError, match="more than"):
        urdf_text("<" + " " * MAX_MODEL_BYTES)


def test_a_model_file_that_is_a_device_or_fifo_is_refused_unread(tmp_path):
    with pytest.raises(ModelError, match="not a regular file"):
        read_device_file("/dev/zero")
    fifo = tmp_path / "model.yaml"
    os.mkfifo(fifo)
    result: list = []
    reader = threading.Thread(target=lambda: result.append(pytest.raises(ModelError, read_text_file, fifo, "x")),
                              daemon=True)
    reader.start()
    reader.join(timeout=5)
    assert not reader.is_alive(), "reading a FIFO hung"
    assert "not a regular file" in str(result[0].value)
    with pytest.raises(ModelError, match="not a regular file"):
        read_device_file(tmp_path)


def test_a_hand_built_spec_with_nan_never_reaches_the_dynamics_or_the_clamp():
    arm = SPEC.arms[0]
    bad_axis = dataclasses.replace(arm, links=(dataclasses.replace(arm.links[0], axis=(float("nan"), 1.0, 0.0)),)
                                   + arm.links[1:])
    with pytest.raises(ModelError, match="field 'axis'"):
        Chain(bad_axis)
    bad_limit = dataclasses.replace(arm, links=(dataclasses.replace(arm.links[0], effort_limit=float("nan")),)
                                    + arm.links[1:])
    device = Device(dataclasses.replace(SPEC, arms=(bad_limit, SPEC.arms[1])))
    with pytest.raises(ModelError, match="effort_limit"):
        CyclePolicy(device)


def test_clamped_commands_are_finite_even_with_an_infinite_scale_product():
    device = load_device(default_model_path())
    policy = CyclePolicy(device, torque_scale=2.0)
    big = [1e308] * device.n  # finite P, P * 2 overflows to inf: the clamp makes it the limit, finite
    result = policy.command(big)
    assert all(np.isfinite(result.command))
    command, _, finite = policy.commands(np.full((3, device.n), 1e308))
    assert np.isfinite(command).all()


# --- both nodes, as processes: exit 2 naming the element, never a command ---------------------------
@pytest.mark.parametrize("executable", ["lagrange_feedforward_node", "lagrange_trajectory_feedforward"])
def test_nodes_exit_2_on_a_nan_robot_description(executable):
    arms = ["-p", "arm_names:=[left,right]", "-p", "arm_base_links:=[world,world]",
            "-p", "arm_tip_links:=[left_link_6,right_link_6]"]
    for text, expected in ((_with_effort_nan(URDF), "limit/effort"), ("/dev/zero", "not URDF text"),
                           (_with_effort_zero(URDF), "joint 'left_joint_2': field 'limit/effort': must be > 0")):
        done = subprocess.run([str(BIN / executable), "--ros-args", "-p", f"robot_description:={text}", *arms],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
        assert "robot_description" in done.stderr and expected in done.stderr, done.stderr[-2000:]


@pytest.mark.parametrize("executable, gravity, expected", [
    ("lagrange_feedforward_node", "[0.0, -9.81]", "expected 3 numbers [m/s²], got 2"),
    ("lagrange_trajectory_feedforward", "[1.0e300, 0.0, 0.0]", "|g| = 1e+300 m/s²"),
])
def test_nodes_exit_2_on_a_bad_gravity_parameter(executable, gravity, expected):
    """The gravity parameter is checked at start, whatever the model (here the default YAML): exit 2
    naming it. It is read-only, so it cannot change at run time."""
    done = subprocess.run([str(BIN / executable), "--ros-args", "-p", f"gravity:={gravity}"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
    assert f"parameter 'gravity': {expected}" in done.stderr, done.stderr[-2000:]


@pytest.mark.parametrize("hostile, expected", [(_with_effort_nan, "limit/effort"),
                                               (_with_effort_zero, "field 'limit/effort': must be > 0")])
def test_node_exits_2_on_a_bad_urdf_on_the_topic(hostile, expected):
    """robot_state_publisher's latched topic carries a URDF with a NaN or zero effort limit: refused, exit 2."""
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    from lagrange_dynamics.ros.model_source import ROBOT_DESCRIPTION_QOS

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("description_publisher", context=context)
    pub = node.create_publisher(String, "/hostile_description", ROBOT_DESCRIPTION_QOS)
    pub.publish(String(data=hostile(URDF)))
    try:
        process = subprocess.Popen([str(BIN / "lagrange_feedforward_node"), "--ros-args", "-p",
                                    "robot_description_topic:=/hostile_description", "-p",
                                    "robot_description_timeout:=20.0", "-p", "arm_names:=[left,right]",
                                    "-p", "arm_base_links:=[world,world]",
                                    "-p", "arm_tip_links:=[left_link_6,right_link_6]"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)  # the latched sample is served by DDS, no spinning needed
        _, err = process.communicate(timeout=30)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert process.returncode == 2, err[-2000:]
    assert "robot_description_topic" in err and "left_joint_2" in err and expected in err, err[-2000:]
