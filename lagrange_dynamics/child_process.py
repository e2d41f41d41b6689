"""The command line of a child process of our own: one of this package's modules in a fresh interpreter.

The node, the recorder and replay each run part of their work in a child (the trajectory intake,
the recording writers, the bag reader). ``python -m <module>`` would look for the package in the
working directory first: a node started from a source checkout, or from any directory holding a
``lagrange_dynamics`` folder, would run that code in its child while it runs the installed code
itself (in the process that commands motors, code picked up from wherever the user stood). The
child here imports the very package its parent imported: the parent's package root replaces the
working directory as the first entry of the child's ``sys.path`` (``PYTHONPATH`` and the
environment stay, as colcon workspaces need them).
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["PACKAGE_ROOT", "module_command"]

PACKAGE_ROOT = str(Path(__file__).resolve().parent.parent)
"""The directory this process imported ``lagrange_dynamics`` from."""


def module_command(module: str, *args: str) -> list[str]:
    """argv that runs ``module`` (``lagrange_dynamics.…``, as ``__main__``) with ``args`` as its ``sys.argv[1:]``."""
    if not module.startswith("lagrange_dynamics."):
        raise ValueError(f"module: not one of this package's, got {module!r}")
    # ``python -c`` puts the working directory first, as "" (not under -P or PYTHONSAFEPATH): drop it.
    code = (f"import runpy, sys; sys.path[:1] = [] if sys.path[:1] == [''] else sys.path[:1]; "
            f"sys.path.insert(0, {PACKAGE_ROOT!r}); runpy.run_module({module!r}, run_name='__main__', alter_sys=True)")
    return [sys.executable, "-c", code, *args]


if __name__ == "__main__":  # where a child imports the package from (test/test_child_process.py)
    import lagrange_dynamics

    print(Path(lagrange_dynamics.__file__).resolve().parent.parent, sys.argv[1:])
