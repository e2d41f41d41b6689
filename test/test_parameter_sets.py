"""A parameter set is applied whole or not at all (issue 17, point 3).

``set_parameters_atomically`` with one valid and one invalid value used to apply the valid one
(``configure`` ran before ``set_mode`` validated), so a refused set changed the watchdog. The rule
is tested on the controller with injected time, and as a process over DDS through the node's own
parameter service.
"""

import time

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParametersAtomically
from ros_harness import joint_state
from std_msgs.msg import Float64MultiArray
from test_safety_process import NAMES, Q, answered, running_node

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.feedforward import FeedforwardController
from lagrange_dynamics.feedforward.controller import RUNTIME_PARAMETERS

DEVICE = load_device(default_model_path())
MS = 1_000_000

# one valid change beside one invalid one: (name, value) pairs
HALF_VALID = [
    ({"state_timeout": 5.0}, {"mode": "bogus"}),
    ({"torque_scale": 0.5}, {"mode": "bogus"}),
    ({"check_state_stamps": False}, {"mode": "bogus"}),
    ({"state_timeout": 5.0}, {"compensation_gravity": 3.0}),
    ({"mode": "compensation"}, {"force_feedback_scale": -1.0}),
    ({"compensation_gravity": 0.5}, {"state_source": "guess"}),
]


def _snapshot(controller: FeedforwardController) -> tuple:
    return (controller.state_timeout, controller.torque_scale, controller.check_stamps, controller.mode,
            controller.gains, controller.force_feedback_scale, controller.state_source, controller.setpoint_timeout)


@pytest.mark.parametrize("good, bad", HALF_VALID)
def test_a_half_valid_set_changes_nothing(good, bad):
    controller = FeedforwardController(DEVICE)
    before = _snapshot(controller)
    with pytest.raises(ValueError, match=next(iter(bad))):
        controller.set_parameters({**good, **bad})
    assert _snapshot(controller) == before
    controller.set_parameters(good)  # alone, the valid one is applied
    assert _snapshot(controller) != before


def test_the_watchdog_keeps_its_timeout_after_a_refused_set():
    """Injected time: a state at t = 0; after the refused set the zero command still comes at 50 ms."""
    controller = FeedforwardController(DEVICE)
    q = np.clip(np.zeros(12), controller.policy.lower, controller.policy.upper).tolist()
    controller.set_measured(q, [0.0] * 12, 0)
    assert controller.cycle(0) is not None
    with pytest.raises(ValueError):
        controller.set_parameters({"state_timeout": 5.0, "mode": "bogus"})
    assert controller.watchdog(49 * MS) is None
    out = controller.watchdog(51 * MS)
    assert out is not None and out.zero


def test_every_run_time_parameter_is_declared_by_the_node_and_not_read_only():
    from lagrange_dynamics.ros.parameter_docs import node_table
    rows = {line.split("|")[1].strip(" `"): line.split("|")[4].strip() for line in
            node_table("lagrange_feedforward_node").splitlines()[2:]}
    for name in RUNTIME_PARAMETERS:
        assert rows.get(name) == "no", name


def test_each_settings_range_is_the_descriptors_and_the_librarys():
    """One home for a range (review of issue 27: wrench_timeout, max_wrench_force and friction_band
    had one range in the descriptor and another in the library): every numeric run-time parameter's
    descriptor range is SETTING_RANGES', and the library takes each bound and refuses just outside."""
    import math

    import rclpy
    from rclpy.context import Context

    from lagrange_dynamics.feedforward.checks import SETTING_RANGES
    from lagrange_dynamics.ros.node import FeedforwardNode

    context = Context()
    rclpy.init(context=context, args=["--ros-args", "--log-level", "fatal"])
    try:
        node = FeedforwardNode(context=context)
        try:
            declared = {name: node.describe_parameter(name) for name in RUNTIME_PARAMETERS}
        finally:
            node.close()
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    numeric = {name for name, d in declared.items() if d.type == ParameterType.PARAMETER_DOUBLE}
    assert numeric == set(SETTING_RANGES), numeric ^ set(SETTING_RANGES)
    for name in numeric:
        (r,) = declared[name].floating_point_range
        low, high, _ = SETTING_RANGES[name]
        assert (r.from_value, r.to_value) == (low, high), name
        inside = [low, high, high * (1 + 0.5e-6), low * (1 - 0.5e-6)]  # rclpy takes an edge within its tolerance
        outside = [high * (1 + 2e-6) if high else math.nextafter(high, math.inf),
                   low * (1 - 2e-6) if low else math.nextafter(low, -math.inf)]
        for value in inside:
            FeedforwardController(DEVICE).set_parameters({name: value})
        for value in outside:
            with pytest.raises(ValueError, match=name):
                FeedforwardController(DEVICE).set_parameters({name: value})
    from lagrange_dynamics.feedforward.checks import EDGE_REL_TOL
    assert EDGE_REL_TOL == rclpy.node.Node.PARAM_REL_TOL  # the descriptors' edge rule, mirrored


def _value(value) -> ParameterValue:
    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)


def _call(peer, client, request):
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(request)
    assert peer.spin_until(future.done, timeout=10)
    return future.result()


def test_node_process_refuses_a_half_valid_atomic_set_and_keeps_its_watchdog(tmp_path, peer):
    """Over DDS: set_parameters_atomically(state_timeout 5.0, mode bogus) is refused; get_parameters
    still says 0.05; and when the states stop, the zero command comes within about 0.05 s, not 5 s."""
    with running_node(tmp_path, peer, "trigger: joint_states\nstate_timeout: 0.05\ndiagnostics_period: 0.2"):
        setter = peer.node.create_client(SetParametersAtomically, "/feedforward/set_parameters_atomically")
        getter = peer.node.create_client(GetParameters, "/feedforward/get_parameters")
        request = SetParametersAtomically.Request(parameters=[
            ParameterMsg(name="state_timeout", value=_value(5.0)), ParameterMsg(name="mode", value=_value("bogus"))])
        result = _call(peer, setter, request).result
        assert not result.successful and "mode" in result.reason, result.reason
        values = _call(peer, getter, GetParameters.Request(names=["state_timeout", "mode"])).values
        assert values[0].double_value == 0.05 and values[1].string_value == "feedforward"
        times: list[float] = []
        peer.node.create_subscription(Float64MultiArray, "/feedforward/effort_commands",
                                      lambda m: times.append((time.monotonic(), list(m.data))), 50)
        answered(peer)
        for _ in range(50):
            peer.state_pub.publish(joint_state(NAMES, Q, np.zeros(12)))
            peer.spin_for(0.004)
        last = time.monotonic()
        peer.spin_for(1.0)
        zeros = [t for t, data in times if t > last and not any(data)]
        assert zeros, "no zero command after the states stopped"
        delay = zeros[0] - last
        print(f"\nstates stop -> zero command after the refused set: {delay * 1e3:.1f} ms")
        assert delay < 0.5, delay  # a regression guard: 5 s if the refused state_timeout had been applied


# --- every value a parameter set can carry (issue 27 point 6) ---------------------------------------------------

def test_an_infinite_timeout_beside_a_valid_scale_is_refused_before_anything_is_applied():
    """It raised OverflowError (int(inf * 1e9)) after torque_scale had been applied."""
    controller = FeedforwardController(DEVICE)
    before = _snapshot(controller)
    with pytest.raises(ValueError, match="wrench_timeout"):
        controller.set_parameters({"torque_scale": 0.5, "wrench_timeout": float("inf")})
    assert _snapshot(controller) == before and controller.wrench_timeout_ns == 100 * MS


@pytest.mark.parametrize("name", ["max_wrench_force", "max_wrench_torque", "state_timeout", "setpoint_timeout",
                                  "wrench_timeout", "friction_band", "acceleration_cutoff_hz"])
@pytest.mark.parametrize("value", [float("inf"), float("nan"), -1.0, "0.5", True])
def test_no_setting_takes_an_infinite_nan_negative_or_non_number(name, value):
    with pytest.raises(ValueError, match=name):
        FeedforwardController(DEVICE).set_parameters({name: value})


def test_the_constructor_refuses_what_a_parameter_set_refuses():
    """Replay and the command-line tools build the controller from their settings: the same rule."""
    with pytest.raises(ValueError, match="wrench_timeout"):
        FeedforwardController(DEVICE, wrench_timeout=float("inf"))
    with pytest.raises(ValueError, match="max_wrench_force"):
        FeedforwardController(DEVICE, max_wrench_force=float("inf"))
    with pytest.raises(ValueError, match="setpoint_timeout"):
        FeedforwardController(DEVICE, setpoint_timeout=float("nan"))


from hypothesis import given, strategies as st  # noqa: E402

_NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10),
                     st.sampled_from([0.0, 1e-3, 0.05, 0.5, 1.0, 2.0, 3.0, 60.0, 1e7, 1e300]))
_VALUES = {name: _NUMBERS for name in RUNTIME_PARAMETERS}
_VALUES.update(state_source=st.sampled_from(["setpoint", "measured", "guess", ""]),
               mode=st.sampled_from(["feedforward", "compensation", "bogus"]),
               check_state_stamps=st.one_of(st.booleans(), st.sampled_from([0, 1.0, "yes"])))


def _settings(controller: FeedforwardController) -> dict:
    """Every run-time setting as the controller holds it, by parameter name."""
    g = controller.gains
    return {"state_source": controller.state_source, "setpoint_timeout": controller.setpoint_timeout,
            "state_timeout": controller.state_timeout, "torque_scale": controller.torque_scale,
            "limit_margin": controller.policy.limit_margin, "check_state_stamps": controller.check_stamps,
            "mode": controller.mode, "compensation_gravity": g.gravity, "compensation_friction": g.friction,
            "compensation_coriolis": g.coriolis, "compensation_inertia": g.inertia, "friction_band": g.friction_band,
            "acceleration_cutoff_hz": g.cutoff_hz, "wrench_timeout": controller.wrench_timeout_ns * 1e-9,
            "force_feedback_scale": controller.force_feedback_scale, "max_wrench_force": controller.max_wrench_force,
            "max_wrench_torque": controller.max_wrench_torque}


@given(st.dictionaries(st.sampled_from(RUNTIME_PARAMETERS), st.none(), min_size=1).flatmap(
    lambda names: st.fixed_dictionaries({name: _VALUES[name] for name in names})))
def test_any_parameter_set_is_applied_whole_or_refused_with_nothing_changed(changes):
    """Generated sets of valid, invalid, infinite, NaN and ill-typed values: only ValueError is ever
    raised, and then nothing changed; otherwise every value was applied."""
    controller = FeedforwardController(DEVICE)
    before = _settings(controller)
    try:
        controller.set_parameters(changes)
    except ValueError:
        assert _settings(controller) == before
        return
    after = _settings(controller)
    for name, value in changes.items():
        if isinstance(value, str) or isinstance(value, bool):
            assert after[name] == value, name
        else:  # wrench_timeout is held in ns
            assert after[name] == pytest.approx(value, rel=1e-9, abs=1e-9), name
    assert all(after[name] == before[name] for name in before if name not in changes)
