"""The node's cycle without ROS: ``FeedforwardController.set_measured`` + ``cycle`` for one state, per mode.

Run: ``python benchmarks/cycle.py [--cycles 20000]``. The default device (two arms, 12 joints),
states at 1 kHz with velocities, each mode the node has: ``feedforward`` with ``state_source``
``setpoint`` and ``measured`` (a 2-point trajectory per arm, sampled every cycle), gravity only
(no setpoint), and ``compensation`` (gravity, Coriolis, inertia gains on) with a fresh wrench on
each arm. Printed per case: median, p99 and mean [µs] of one state taken and its cycle computed,
``perf_counter_ns``, and the median CPU time of the thread (``thread_time_ns``: on a loaded
machine the wall times include preemption), after 2000 warm-up cycles. Then the force feedback of
one arm, J(q)ᵀ w, two ways side by side: the cycle's (Python floats,
:mod:`lagrange_dynamics.dynamics.wrench_torques`) and the batched numpy Jacobian at N = 1 (what the
cycle called before), with their ratio. Nothing here is asserted; the node adds its own
costs (message conversion, serialisation, publication: ``benchmarks/node_latency.py``).
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.feedforward import FeedforwardController
from lagrange_dynamics.feedforward.compensation import CompensationGains
from lagrange_dynamics.feedforward.messages import TrajectoryFields, take_fields

PERIOD_NS = 1_000_000


def _case(device, name: str):
    """(controller, per-cycle input function) for one case."""
    n = device.n
    rng = np.random.default_rng(1)
    if name == "compensation + wrench":
        controller = FeedforwardController(device, mode="compensation",
                                           gains=CompensationGains(coriolis=1.0, inertia=0.5))
    else:
        controller = FeedforwardController(device, state_source="measured" if "measured" in name else "setpoint",
                                           setpoint_timeout=3600.0)
    q0 = np.clip(rng.uniform(-0.3, 0.3, n), device.position_limits[:, 0], device.position_limits[:, 1])
    qd0 = rng.uniform(-0.2, 0.2, n)
    t0 = 1_000_000_000
    controller.set_measured(q0.tolist(), qd0.tolist(), t0)
    if name.startswith("feedforward"):
        goal = np.clip(q0 + 0.1, device.position_limits[:, 0], device.position_limits[:, 1])
        take_fields(TrajectoryFields(0, list(device.joint_names), np.array([0.5, 1e4]), np.stack([q0, goal]),
                                     np.zeros((2, n)), np.zeros((2, n)), np.zeros((2, 0))), controller, t0)
    arms = list(device.arms.values())

    def step(k: int) -> None:
        now = t0 + k * PERIOD_NS
        q = (q0 + 1e-4 * np.sin(k * 1e-3)).tolist()
        if name == "compensation + wrench":
            for arm in arms:
                controller.set_wrench(arm.name, (1.0, 0.5, -2.0), (0.1, 0.0, 0.0), arm.spec.base_frame_name, now)
        controller.set_measured(q, qd0.tolist(), now, now)
        controller.cycle(now)

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cycles", type=int, default=20000)
    args = parser.parse_args()
    device = load_device(default_model_path())
    print(f"{device!r}; Python {platform.python_version()}, {platform.machine()}; {args.cycles} cycles per case")
    print(f"{'case':28s} {'median µs':>10s} {'p99 µs':>8s} {'mean µs':>8s} {'CPU median µs':>12s}")
    for name in ("feedforward, setpoint", "feedforward, measured", "gravity only (no setpoint)",
                 "compensation + wrench"):
        if name.startswith("gravity"):
            step = _case(device, "gravity measured")
        else:
            step = _case(device, name)
        for k in range(2000):
            step(k)
        times, cpu = np.empty(args.cycles), np.empty(args.cycles)
        for k in range(args.cycles):
            started, started_cpu = time.perf_counter_ns(), time.thread_time_ns()
            step(2000 + k)
            times[k], cpu[k] = time.perf_counter_ns() - started, time.thread_time_ns() - started_cpu
        times *= 1e-3
        cpu *= 1e-3
        print(f"{name:28s} {np.median(times):10.1f} {np.percentile(times, 99):8.1f} {times.mean():8.1f} "
              f"{np.median(cpu):12.1f}")
    arm = next(iter(device.arms.values()))
    q, w = [0.1] * arm.n, [1.0, 0.5, -2.0, 0.1, 0.0, 0.0]
    ways = {"J(q)ᵀ w, floats (the cycle)": lambda: arm.wrench_torques_list(q, w, "tool"),
            "J(q)ᵀ w, numpy N = 1": lambda: arm.jacobian(np.asarray(q), "tool").T @ np.asarray(w)}
    medians = {}
    for name, way in ways.items():
        times = np.empty(args.cycles)
        for k in range(args.cycles):
            started = time.perf_counter_ns()
            way()
            times[k] = time.perf_counter_ns() - started
        medians[name] = np.median(times) * 1e-3
        print(f"{name:28s} {medians[name]:10.1f} {np.percentile(times, 99) * 1e-3:8.1f} {times.mean() * 1e-3:8.1f}")
    floats, batched = medians.values()
    print(f"one arm's force feedback: the floats {batched / floats:.1f}x faster than numpy at N = 1")


if __name__ == "__main__":
    main()
