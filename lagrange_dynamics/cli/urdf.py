"""lagrange-urdf: a device model as URDF on standard output, for robot_state_publisher and RViz.

    lagrange-urdf config/master_arm.yaml > device.urdf

Every arm hangs from the root link ``world`` through its base frame (``<arm>_base``) and ends in its
tool frame (``<arm>_tool``): the frames the feedforward node's wrenches and tool poses name.
"""

from __future__ import annotations

import argparse
import sys

from lagrange_dynamics.errors import LagrangeError
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.resources import default_model_path
from lagrange_dynamics.urdf import spec_to_urdf

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="lagrange-urdf", description="Write a device model (YAML) as URDF to standard output: every arm "
        "from the root link world through <arm>_base to <arm>_tool, with masses, inertias and limits.")
    parser.add_argument("model", nargs="?", default=str(default_model_path()),
                        help="device model YAML (default: the installed config/master_arm.yaml)")
    args = parser.parse_args(argv)
    try:
        text = spec_to_urdf(read_device_file(args.model))
    except LagrangeError as exc:
        print(f"lagrange-urdf: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
