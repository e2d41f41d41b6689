"""``lagrange-demo``: load a device model and print its torques for a sample state.

(The closed-loop demo over ROS replaces this body in a later step; the command stays.)
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from lagrange_dynamics import LagrangeError, default_model_path, load_device


def sample_state(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A reproducible, moderate state: q [rad | m], q̇ [rad/s | m/s], q̈ [rad/s² | m/s²], each (n,)."""
    k = np.arange(n)
    return 0.4 * np.sin(k + 1.0), 0.5 * np.cos(k + 0.5), 1.0 * np.sin(2.0 * k + 0.3)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lagrange-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(default_model_path()), help="device model YAML (default: %(default)s)")
    args = parser.parse_args(argv)
    try:
        device = load_device(args.model)
    except LagrangeError as exc:
        print(f"lagrange-demo: {exc}", file=sys.stderr)
        return 2
    q, qd, qdd = sample_state(device.n)
    gravity = device.gravity_forces(q)
    effort = device.inverse_dynamics(q, qd, qdd)
    print(f"device '{device.name}' from {args.model}: arms {', '.join(device.arms)}, {device.n} joints")
    print(f"{'joint':16} {'q':>9} {'qd':>9} {'qdd':>9} {'U(q,0)':>11} {'P':>11} {'limit':>8}")
    for k, name in enumerate(device.joint_names):
        print(f"{name:16} {q[k]:9.4f} {qd[k]:9.4f} {qdd[k]:9.4f} {gravity[k]:11.5f} {effort[k]:11.5f} "
              f"{device.effort_limit[k]:8.1f}")
    print("units: rad, rad/s, rad/s² and N m (m, m/s, m/s² and N for prismatic joints); P = M(q) q̈ + U(q, q̇)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
