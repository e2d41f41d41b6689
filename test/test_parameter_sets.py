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
