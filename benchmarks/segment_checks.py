"""What checking every segment costs (issue 27 point 2): at take, at activation, and per cycle.

Run: ``python benchmarks/segment_checks.py [--points 20000] [--repeats 5]``. In this process, no
ROS: the master device (12 joints), trajectories of quintic segments.

* ``prepare``: :func:`prepare_trajectory` (points checked, polynomials built, segments checked: the
  trajectory worker's part, off the cycle's lock), and of it the segment check alone
  (:func:`check_point_segments`), for a smooth trajectory well inside the limits (the Bernstein
  hull decides every segment), for one at 95 % of the velocity limit (many segments' hulls touch a
  bound: exact extrema there), and for the worst case: every segment needing exact extrema.
* ``activate``: :func:`activate_trajectory` of a one-point trajectory (the start state, the lead
  segment's check: under the cycle's lock), with and without its lead check.
* ``sample check``: :meth:`CyclePolicy.setpoint_violation` for one arm (each cycle, per arm).

Medians over ``--repeats`` [ms or µs]. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.feedforward import FeedforwardController
from lagrange_dynamics.feedforward.messages import TrajectoryFields, activate_trajectory, check_point_segments, \
    prepare_trajectory

DEVICE = load_device(default_model_path())
NAMES = list(DEVICE.joint_names)


def fields(times, q, qd, qdd) -> TrajectoryFields:
    return TrajectoryFields(0, NAMES, np.asarray(times, float), q, qd, qdd, np.zeros((len(times), 0)))


def smooth(points: int, speed: float) -> TrajectoryFields:
    """q = A sin(ω t + φ) sampled every 1 ms: ``speed`` of the velocity limit at its peak (ω = 5 rad/s)."""
    t = np.arange(points)[:, None] * 0.001
    omega = 5.0
    amplitude = speed * DEVICE.velocity_limit / omega
    phase = np.linspace(0.0, 3.0, 12)
    return fields(t[:, 0], amplitude * np.sin(omega * t + phase), amplitude * omega * np.cos(omega * t + phase),
                  -amplitude * omega ** 2 * np.sin(omega * t + phase))


def median_ms(fn, repeats: int) -> str:
    """'wall / CPU ms', medians (on a shared machine the CPU time says more)."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return f"{np.median(wall) * 1e3:.1f} / {np.median(cpu) * 1e3:.1f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"{platform.node()}, Python {platform.python_version()}, numpy {np.__version__}; "
          f"{args.points} quintic points, 12 joints; medians of {args.repeats}")
    c = FeedforwardController(DEVICE)
    store, policy = c.setpoints, c.policy
    cases = {"inside (hull decides)": smooth(args.points, 0.5), "at 95 % of the velocity limit": smooth(args.points, 0.95)}
    for name, f in cases.items():
        prepared = prepare_trajectory(f, store, policy)
        whole = median_ms(lambda: prepare_trajectory(f, store, policy), args.repeats)
        check = median_ms(lambda: check_point_segments(prepared.points, prepared.indices, policy), args.repeats)
        without = median_ms(lambda: prepare_trajectory(f, store, None), args.repeats)
        print(f"prepare, {name} (wall / CPU): {whole}, of it the segment check {check}; "
              f"without any limit check {without}")
    # Worst case: every segment's hull leaves a bound and none is outside: exact extrema everywhere.
    f = smooth(args.points, 0.5)
    prepared = prepare_trajectory(f, store, policy)
    from lagrange_dynamics.feedforward.segment_extrema import extrema
    coefficients, durations = prepared.points.coefficients, np.diff(prepared.points.times)
    every = median_ms(lambda: [extrema(coefficients, durations, r) for r in range(3)], args.repeats)
    print(f"exact extrema of every segment and joint (the worst case of the check): {every}")
    q = np.where(np.arange(12) % 6 == 2, 0.1, 0.3)
    c.set_measured(q.tolist(), [0.0] * 12, 10 ** 12)
    one = prepare_trajectory(fields([0.5], (q + 0.1)[None], np.zeros((1, 12)), np.zeros((1, 12))), store, policy)
    runs = 2000
    for label, p in (("with its lead check", policy), ("without", None)):
        start, start_cpu = time.perf_counter(), time.process_time()
        for _ in range(runs):
            activate_trajectory(one, store, 10 ** 12, c.measured, p)
        print(f"activate a one-point trajectory, {label} (wall / CPU): {(time.perf_counter() - start) / runs * 1e6:.1f}"
              f" / {(time.process_time() - start_cpu) / runs * 1e6:.1f} µs")
    arm = list(range(6))
    sp = ([0.3] * 6, [0.5] * 6, [1.0] * 6)
    start = time.perf_counter()
    for _ in range(runs * 10):
        policy.setpoint_violation(arm, *sp)
    print(f"sample check, one arm of 6 joints: {(time.perf_counter() - start) / (runs * 10) * 1e6:.2f} µs")


if __name__ == "__main__":
    main()
