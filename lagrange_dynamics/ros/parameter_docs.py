"""The parameter tables of doc/nodes.md, generated from the nodes' own declarations.

    python -m lagrange_dynamics.ros.parameter_docs            # print the tables
    python -m lagrange_dynamics.ros.parameter_docs --write doc/nodes.md   # refresh them in place

Each node is built once (in a private rclpy context, with its defaults) and every parameter it
declares is listed: name, type, default, read-only, and its descriptor's description and
constraints. A test compares doc/nodes.md with this output, so the tables cannot drift from the code.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

__all__ = ["NODES", "node_table", "refresh"]

# executable → (module, class)
NODES = {
    "lagrange_feedforward_node": ("lagrange_dynamics.ros.node", "FeedforwardNode"),
    "lagrange_trajectory_feedforward": ("lagrange_dynamics.ros.trajectory_feedforward_node", "TrajectoryFeedforwardNode"),
    "lagrange_device_sim": ("lagrange_dynamics.demo.sim_node", "DeviceSimNode"),
    "lagrange_setpoint_source": ("lagrange_dynamics.demo.setpoint_node", "SetpointSourceNode"),
}
_FOREIGN = ("use_sim_time", "start_type_description_service", "qos_overrides.")
_TYPES = {1: "bool", 2: "int", 3: "double", 4: "string", 5: "byte[]", 6: "bool[]", 7: "int[]", 8: "double[]",
          9: "string[]"}


def _default(value, name: str) -> str:
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return f"`{'true' if value else 'false'}`"
    text = str(value)
    if name == "model_file":
        return "the installed `config/master_arm.yaml`"
    if isinstance(value, str):
        return f"`\"{text}\"`" if text else '`""`'
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return "`[" + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) + "]`"
    return f"`{text}`"


def _constraints(descriptor) -> str:
    parts = []
    for r in descriptor.floating_point_range:
        parts.append(f"{r.from_value:g} … {r.to_value:g}")
    for r in descriptor.integer_range:
        parts.append(f"{r.from_value} … {r.to_value}")
    if descriptor.additional_constraints:
        parts.append(descriptor.additional_constraints)
    return f" ({'; '.join(parts)})" if parts else ""


def node_table(executable: str) -> str:
    """The markdown table of one node's parameters (node built with its defaults)."""
    import importlib

    import rclpy
    from rclpy.context import Context

    module, cls = NODES[executable]
    factory = getattr(importlib.import_module(module), cls)
    context = Context()
    rclpy.init(context=context, args=["--ros-args", "--log-level", "fatal"])
    try:
        node = factory(context=context)
        try:
            rows = ["| parameter | type | default | read-only | meaning |", "|---|---|---|---|---|"]
            for name in sorted(node._parameters):
                if name.startswith(_FOREIGN):
                    continue
                descriptor = node.describe_parameter(name)
                try:
                    value = node.get_parameter(name).value
                except rclpy.exceptions.ParameterUninitializedException:
                    value = None
                meaning = (descriptor.description or "").replace("|", "\\|") + _constraints(descriptor)
                rows.append(f"| `{name}` | {_TYPES.get(descriptor.type, '?')} | {_default(value, name)} | "
                            f"{'yes' if descriptor.read_only else 'no'} | {meaning} |")
            return "\n".join(rows) + "\n"
        finally:
            if hasattr(node, "close"):
                node.close()
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def refresh(text: str) -> str:
    """``text`` with every block between ``<!-- parameters: NAME -->`` and ``<!-- end parameters -->``
    replaced by the generated table of NAME."""
    def table(match: re.Match) -> str:
        return f"{match.group(1)}\n{node_table(match.group(2))}{match.group(3)}"
    return re.sub(r"(<!-- parameters: (\S+) -->)\n.*?(<!-- end parameters -->)", table, text, flags=re.S)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lagrange_dynamics.ros.parameter_docs",
                                     description="Print (or refresh in a file) the nodes' parameter tables.")
    parser.add_argument("--write", type=Path, metavar="FILE", help="refresh the tables inside FILE")
    args = parser.parse_args(argv)
    if args.write:
        args.write.write_text(refresh(args.write.read_text(encoding="utf-8")), encoding="utf-8")
        return 0
    for executable in NODES:
        print(f"## {executable}\n\n{node_table(executable)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
