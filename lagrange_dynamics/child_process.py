"""The command line of a child process of our own: one of this package's modules in a fresh interpreter.

The node, the recorder and replay each run part of their work in a child (the trajectory intake,
the recording writers, the bag reader). ``python -m <module>`` would look for the package in the
working directory first: a node started from a source checkout, or from any directory holding a
``lagrange_dynamics`` folder, would run that code in its child while it runs the installed code
itself (in the process that commands motors, code picked up from wherever the user stood). The
child here imports the very package its parent imported: the parent's package root replaces the
working directory as the first entry of the child's ``sys.path`` (``PYTHONPATH`` and the
environment stay, as colcon workspaces need them).

``normal_scheduling=True`` gives the child normal scheduling (SCHED_OTHER) and the CPU affinity this
process started with (:data:`START_AFFINITY`, taken when this module is first imported, before any
real-time option is applied) as the first statement the new interpreter runs, before its heavy
imports: a child forked from a SCHED_FIFO thread pinned by ``cpu_affinity`` would otherwise run
its ~160 ms of imports, and whatever it does later, above the busy loops of the machine and on the
cycle's core. Done by the child itself (no ``preexec_fn``, unsafe in a threaded process), with
the standard library only. What runs before that first statement (the interpreter's own start,
``site`` and the venv's ``.pth`` files: 58–110 ms measured at the node's restarts of a child) is
covered by :func:`start_child`: the starting thread drops to SCHED_OTHER on START_AFFINITY for the
fork and exec (the child inherits that), and takes its own policy back when the exec is done.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

__all__ = ["PACKAGE_ROOT", "START_AFFINITY", "module_command", "start_child"]

PACKAGE_ROOT = str(Path(__file__).resolve().parent.parent)
"""The directory this process imported ``lagrange_dynamics`` from."""

START_AFFINITY: tuple[int, ...] = tuple(sorted(os.sched_getaffinity(0))) if hasattr(os, "sched_getaffinity") else ()
"""The CPUs this process was allowed to run on when it imported this module (its default affinity)."""


def module_command(module: str, *args: str, normal_scheduling: bool = False) -> list[str]:
    """argv that runs ``module`` (``lagrange_dynamics.…``, as ``__main__``) with ``args`` as its
    ``sys.argv[1:]``; with ``normal_scheduling``, at SCHED_OTHER on :data:`START_AFFINITY` (module docstring)."""
    if not module.startswith("lagrange_dynamics."):
        raise ValueError(f"module: not one of this package's, got {module!r}")
    reset = ""
    if normal_scheduling and hasattr(os, "sched_setscheduler"):
        # best effort: lowering one's own policy is always allowed; an affinity the cpuset no longer
        # allows is refused (the child then keeps what it inherited)
        reset = ("import os\ntry: os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\nexcept OSError: pass\n"
                 f"try: os.sched_setaffinity(0, {list(START_AFFINITY)!r})\nexcept OSError: pass\n")
    # ``python -c`` puts the working directory first, as "" (not under -P or PYTHONSAFEPATH): drop it.
    code = reset + (f"import runpy, sys; sys.path[:1] = [] if sys.path[:1] == [''] else sys.path[:1]; "
            f"sys.path.insert(0, {PACKAGE_ROOT!r}); runpy.run_module({module!r}, run_name='__main__', alter_sys=True)")
    return [sys.executable, "-c", code, *args]


_spawning = threading.Lock()  # one start at a time changes its thread's policy (and restores it)


def _can_take_back(policy: int, priority: int) -> bool:
    """Whether this process may raise a thread back to ``policy`` at ``priority`` once it left it:
    SCHED_OTHER always; a real-time policy with CAP_SYS_NICE or an RLIMIT_RTPRIO of at least
    ``priority`` (a policy given from outside — ``chrt`` as root, systemd's CPUSchedulingPolicy — may
    have neither: then it is never left)."""
    if policy not in (getattr(os, "SCHED_FIFO", -1), getattr(os, "SCHED_RR", -1)):
        return True
    try:
        import resource
        soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        if soft == resource.RLIM_INFINITY or soft >= priority:
            return True
    except (ImportError, AttributeError, OSError, ValueError):
        pass
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                return bool(int(line.split()[1], 16) >> 23 & 1)  # CAP_SYS_NICE
    except (OSError, ValueError):
        pass
    return False


def start_child(command: list[str], **popen_arguments) -> subprocess.Popen:
    """``subprocess.Popen(command, **popen_arguments)``, forked and exec'd at SCHED_OTHER on
    :data:`START_AFFINITY` whatever the calling thread runs at (module docstring): the caller's
    policy, priority and affinity are dropped for the start and restored once ``Popen`` returns
    (after the exec). Only where the caller may take its policy back (:func:`_can_take_back`); else
    a plain Popen (the child still leaves the policy at its first statement, with
    ``module_command(normal_scheduling=True)``). A restore the OS refuses anyway is said on stderr."""
    if not hasattr(os, "sched_setscheduler"):
        return subprocess.Popen(command, **popen_arguments)
    with _spawning:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        affinity = os.sched_getaffinity(0)
        lower_policy = policy != os.SCHED_OTHER and _can_take_back(policy, param.sched_priority)
        move = bool(START_AFFINITY) and affinity != set(START_AFFINITY)
        try:
            if move:
                os.sched_setaffinity(0, START_AFFINITY)
        except OSError:
            move = False
        try:
            if lower_policy:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            lower_policy = False
        try:
            return subprocess.Popen(command, **popen_arguments)
        finally:
            if lower_policy:
                try:
                    os.sched_setscheduler(0, policy, param)
                except OSError as exc:  # never silent: the thread that started the child lost its policy
                    print(f"lagrange_dynamics: thread {threading.get_native_id()} could not take its scheduling "
                          f"policy {policy} priority {param.sched_priority} back after starting a child: {exc}",
                          file=sys.stderr, flush=True)
            if move:
                try:
                    os.sched_setaffinity(0, affinity)
                except OSError as exc:
                    print(f"lagrange_dynamics: thread {threading.get_native_id()} could not take its CPU affinity "
                          f"{sorted(affinity)} back after starting a child: {exc}", file=sys.stderr, flush=True)


if __name__ == "__main__":  # where a child imports the package from (test/test_child_process.py)
    import lagrange_dynamics

    print(Path(lagrange_dynamics.__file__).resolve().parent.parent, sys.argv[1:])
    print(os.sched_getscheduler(0), sorted(os.sched_getaffinity(0)))  # what it runs at (normal_scheduling)
