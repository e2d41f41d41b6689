"""Our child processes run the package their parent imported, never one in the working directory."""

import subprocess
import sys

import pytest

from lagrange_dynamics.child_process import PACKAGE_ROOT, module_command


@pytest.fixture
def decoy(tmp_path):
    """A working directory holding a ``lagrange_dynamics`` package of its own (a checkout, or planted)."""
    package = tmp_path / "lagrange_dynamics"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "child_process.py").write_text("print('decoy')\n")
    return tmp_path


def test_a_child_imports_its_parents_package_wherever_it_is_started(decoy):
    done = subprocess.run(module_command("lagrange_dynamics.child_process", "a", "b c"), cwd=decoy,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[0] == f"{PACKAGE_ROOT} ['a', 'b c']"
    # what ``python -m`` (the spawn before) runs from there: the decoy
    plain = subprocess.run([sys.executable, "-m", "lagrange_dynamics.child_process"], cwd=decoy,
                           capture_output=True, text=True, timeout=60)
    assert plain.stdout.strip() == "decoy"


def test_only_this_packages_modules_are_run():
    with pytest.raises(ValueError, match="module: not one of this package's"):
        module_command("os")


def test_a_child_with_normal_scheduling_leaves_the_real_time_policy_and_cores_behind():
    """Issue 27 point 5: a child started from a SCHED_FIFO thread pinned to one core runs, from its
    interpreter's first statement on, at SCHED_OTHER on the cores this process started with (not
    the ones it inherited); without normal_scheduling it keeps what it inherited."""
    import os
    import threading
    from lagrange_dynamics.child_process import START_AFFINITY
    seen = {}

    def spawn_from_a_real_time_thread():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except OSError as exc:
            seen["refused"] = str(exc)
            return
        os.sched_setaffinity(0, [min(START_AFFINITY)])
        for normal in (True, False):
            done = subprocess.run(module_command("lagrange_dynamics.child_process", normal_scheduling=normal),
                                  capture_output=True, text=True, timeout=60)
            seen[normal] = done.stdout.splitlines()[1]

    thread = threading.Thread(target=spawn_from_a_real_time_thread)
    thread.start()
    thread.join()
    if "refused" in seen:
        pytest.skip(f"this machine refuses SCHED_FIFO: {seen['refused']}")
    assert seen[True] == f"{os.SCHED_OTHER} {sorted(START_AFFINITY)}"
    assert seen[False] == f"{os.SCHED_FIFO} {[min(START_AFFINITY)]}"


def test_start_child_forks_and_execs_at_normal_scheduling_and_gives_the_caller_its_policy_back():
    """Review of issue 27: what runs before a child's first statement (the interpreter's start,
    site, .pth files) ran at the caller's SCHED_FIFO on its core. ``start_child`` from a SCHED_FIFO
    thread pinned to one core: the child, caught before it runs any code of ours (a bare sleep),
    already runs at SCHED_OTHER on the start cores; the caller has its policy and core back."""
    import os
    import threading
    from pathlib import Path

    from lagrange_dynamics.child_process import START_AFFINITY, start_child
    seen = {}

    def policy_and_cpus(pid: int) -> tuple[int, list[int]]:
        stat = Path(f"/proc/{pid}/stat").read_text()
        policy = int(stat[stat.rindex(")") + 2:].split()[41 - 3])  # field 41: policy (fields after comm from 3)
        return policy, sorted(os.sched_getaffinity(pid))

    def spawn_from_a_real_time_thread():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except OSError as exc:
            seen["refused"] = str(exc)
            return
        os.sched_setaffinity(0, [min(START_AFFINITY)])
        for how in ("start_child", "Popen"):
            spawn = start_child if how == "start_child" else subprocess.Popen
            child = spawn([sys.executable, "-c", "import time; time.sleep(30)"])
            try:
                seen[how] = policy_and_cpus(child.pid)
            finally:
                child.kill()
                child.wait()
            seen[how + " caller"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
                                     sorted(os.sched_getaffinity(0)))

    thread = threading.Thread(target=spawn_from_a_real_time_thread)
    thread.start()
    thread.join()
    if "refused" in seen:
        pytest.skip(f"this machine refuses SCHED_FIFO: {seen['refused']}")
    assert seen["start_child"] == (os.SCHED_OTHER, sorted(START_AFFINITY)), seen
    assert seen["Popen"] == (os.SCHED_FIFO, [min(START_AFFINITY)]), seen  # what it cuts
    assert seen["start_child caller"] == (os.SCHED_FIFO, 10, [min(START_AFFINITY)]), seen


def test_start_child_never_leaves_a_policy_it_could_not_take_back():
    """Review of issue 27: under a SCHED_FIFO given from outside (``chrt`` as root, systemd's
    CPUSchedulingPolicy) without CAP_SYS_NICE or an rtprio limit, dropping the caller's policy for the
    fork could not be undone: the node's cycle thread ran at SCHED_OTHER for the whole run, silently.
    There, start_child keeps the caller's policy (the child leaves it at its first statement)."""
    import shutil
    import textwrap

    from lagrange_dynamics.child_process import PACKAGE_ROOT
    if not (shutil.which("chrt") and shutil.which("setpriv")):
        pytest.skip("needs chrt and setpriv (util-linux)")
    probe = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {PACKAGE_ROOT!r})
        from lagrange_dynamics.child_process import start_child
        before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        start_child(["/bin/true"]).wait()
        print(before, (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))
    """)
    done = subprocess.run(["chrt", "-f", "10", "setpriv", "--bounding-set=-sys_nice", "--inh-caps=-sys_nice",
                           sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    if done.returncode != 0 and ("Operation not permitted" in done.stderr or "failed" in done.stderr):
        pytest.skip(f"this machine refuses chrt/setpriv here: {done.stderr[-300:]}")
    assert done.returncode == 0, done.stderr
    import os
    fifo = f"({os.SCHED_FIFO}, 10)"
    assert done.stdout.strip() == f"{fifo} {fifo}", done.stdout + done.stderr
