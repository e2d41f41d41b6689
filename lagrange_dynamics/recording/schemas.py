"""ros2msg schemas (MCAP ``ros2`` profile) built from the installed ``.msg`` files, as rosbag2 does.

The schema of ``pkg/msg/Type`` is its ``.msg`` text followed, for each nested type (depth first,
each once), by a line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` text.
``.msg`` files are found under ``<prefix>/share/<pkg>/msg/`` for each prefix on AMENT_PREFIX_PATH
and this interpreter's prefix (where the PyPI ROS wheels put them).
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

from lagrange_dynamics.errors import RecordingError

__all__ = ["find_msg_file", "ros2msg_schema", "type_description_hash"]

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
              "uint32", "int64", "uint64", "string", "wstring"}
SEPARATOR = "=" * 80
_FIELD = re.compile(r"^\s*([A-Za-z][\w/]*)(?:<=\d+)?(?:\[[^\]]*\])?\s+\w+")


def _prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return prefixes + [Path(sys.prefix)]


def find_msg_file(type_name: str) -> Path:
    """Path of the installed ``.msg`` of ``pkg/msg/Type`` (or ``pkg/Type``).

    Raises:
        RecordingError: no prefix has it.
    """
    package, name = _split(type_name)
    for prefix in _prefixes():
        path = prefix / "share" / package / "msg" / f"{name}.msg"
        if path.is_file():
            return path
    raise RecordingError(f"{package}/msg/{name}: no .msg file under {[str(p) for p in _prefixes()]}")


def _split(type_name: str) -> tuple[str, str]:
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise RecordingError(f"{type_name!r} is not a message type name (pkg/msg/Type)")


def _nested_types(text: str, package: str) -> list[str]:
    """Message types (``pkg/Type``) used by the fields of one ``.msg`` text, in order."""
    found: list[str] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0]
        match = _FIELD.match(line)
        if not match or match.group(1) in PRIMITIVES:
            continue  # blank, comment, primitive field or constant (constants are always primitive)
        field_type = match.group(1)
        if field_type == "Header":
            field_type = "std_msgs/Header"
        elif "/" not in field_type:
            field_type = f"{package}/{field_type}"
        else:
            field_type = "/".join(p for p in field_type.split("/") if p != "msg")
        if field_type not in found:
            found.append(field_type)
    return found


@lru_cache(maxsize=None)
def ros2msg_schema(type_name: str) -> str:
    """The ros2msg schema text of ``pkg/msg/Type``, with its nested definitions."""
    package, name = _split(type_name)
    top = find_msg_file(type_name).read_text(encoding="utf-8")
    parts = [top.rstrip("\n")]
    seen: set[str] = set()
    stack = list(reversed(_nested_types(top, package)))
    while stack:
        nested = stack.pop()
        if nested in seen:
            continue
        seen.add(nested)
        text = find_msg_file(nested).read_text(encoding="utf-8")
        parts.append(f"{SEPARATOR}\nMSG: {nested}\n{text.rstrip(chr(10))}")
        stack.extend(reversed([t for t in _nested_types(text, nested.split('/')[0]) if t not in seen]))
    return "\n".join(parts) + "\n"


@lru_cache(maxsize=None)
def type_description_hash(type_name: str) -> str:
    """The RIHS01 type hash of ``pkg/msg/Type``, from the ``.json`` type description installed beside
    its ``.msg`` (what the DDS graph reports for a publisher, and rosbag2 records as
    ``topic_type_hash``); "" when none is installed (rosbag2 too writes "" when it cannot tell)."""
    package, name = _split(type_name)
    for prefix in _prefixes():
        path = prefix / "share" / package / "msg" / f"{name}.json"
        if path.is_file():
            hashes = json.loads(path.read_text(encoding="utf-8")).get("type_hashes", [])
            wanted = f"{package}/msg/{name}"
            return next((h["hash_string"] for h in hashes if h.get("type_name") == wanted), "")
    return ""
