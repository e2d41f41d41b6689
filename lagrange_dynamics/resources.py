"""Where the package's installed data files are (config/*.yaml)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["config_path", "default_model_path"]

PACKAGE = "lagrange_dynamics"


def config_path(filename: str) -> Path:
    """Path of an installed ``config/<filename>``.

    Looked up, in order: the ament index (a colcon/ROS install, AMENT_PREFIX_PATH), this
    interpreter's prefix (a pip install puts data files in ``<prefix>/share``), and the source
    tree next to this package (a checkout). Returns the first that exists, else the source-tree path.
    """
    candidates = [Path(prefix) / "share" / PACKAGE / "config" / filename
                  for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if prefix]
    candidates.append(Path(sys.prefix) / "share" / PACKAGE / "config" / filename)
    source = Path(__file__).resolve().parent.parent / "config" / filename
    candidates.insert(0, source) if (source.parent.parent / "package.xml").exists() else candidates.append(source)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return source


def default_model_path() -> Path:
    """The default device model: the seed's dual-arm master device (config/master_arm.yaml)."""
    return config_path("master_arm.yaml")
