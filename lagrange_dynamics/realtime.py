"""Real-time options, as ros2_control's controller_manager offers them — and no priority inversion through the GIL.

``thread_priority`` 1–99 puts every Python thread of the node process under SCHED_FIFO: the
executor thread (joint states, the cycle, its publication), the state watchdog and the middleware
threads of the node's own participant that deliver the states at that priority, and the auxiliary
Python threads — the trajectory worker, the trajectory intake's reading thread — one below it
(``priority − 1``, at least 1). Why the auxiliary Python threads under SCHED_FIFO (issue 27): a
Python thread holds the GIL while it runs, and the cycle needs the GIL; an auxiliary thread at
normal priority that a busy process preempts while it holds the GIL keeps the cycle waiting for a
whole time slice of that process (priority inversion: measured, recording on, p99 2.85× the echo
floor). Above every normal process, nothing but the cycle's own threads preempts it, and it gives
the GIL back within the switch interval (``sys.setswitchinterval(0.0005)``, set by the node). Why
one below and not at the cycle's: threads of equal SCHED_FIFO priority never preempt each other,
so a CPU-bound validation at the cycle's priority kept the cycle from even waking on its core
(65–164 ms with ``cpu_affinity`` on one core, a 20,000-point trajectory; review of issue 27); one
below, the cycle preempts it at once and waits at most the switch interval for the GIL. Heavy work
stays out of the node process (the MCAP writer, the trajectory and wrench intakes are processes of
their own, at normal priority); what remains in its Python threads is short or gives the GIL back
every 0.5 ms. Each auxiliary Python thread calls :func:`mark_auxiliary` as it starts (it names
itself, and takes the cycle's priority if :func:`apply_realtime` already ran; else apply_realtime
raises it with the others). The one kind of thread kept at normal scheduling: native middleware
threads registered by id (:func:`register_auxiliary`; a second participant's,
:mod:`lagrange_dynamics.ros.side_participant` — the node has none since issue 27): they never run
Python, so they cannot hold the GIL.
``cpu_affinity`` pins every thread to the given cores; ``lock_memory`` calls
mlockall(MCL_CURRENT | MCL_FUTURE) so the cycle never waits for a page fault. Threads started
later inherit policy and affinity from the thread that starts them. Threads are named (Linux
``/proc/self/task/<tid>/comm``, at most 15 characters) so that ``top -H``, ``ps -L`` and the
tests can tell them apart. Linux only; where the OS refuses (no CAP_SYS_NICE / rtprio limit, no
memlock limit) the caller gets one message saying what to grant, and the node runs on without it.
"""

from __future__ import annotations

import ctypes
import os
import threading

__all__ = ["apply_realtime", "auxiliary_priority", "auxiliary_threads", "mark_auxiliary", "name_thread", "register_auxiliary",
           "reserve_heap", "thread_ids"]

_auxiliary: set[int] = set()  # native thread ids kept at normal scheduling (middleware threads that never run Python)
_python: set[int] = set()  # auxiliary Python threads (mark_auxiliary): never kept below the cycle
_auxiliary_lock = threading.Lock()
_cycle_priority = 0  # the SCHED_FIFO priority apply_realtime gave the cycle; 0: none

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_HOW = ("grant it in /etc/security/limits.d (e.g. '@realtime - rtprio 99' and '@realtime - memlock unlimited', "
        "then add the user to the group and log in again), or run with CAP_SYS_NICE / CAP_IPC_LOCK")


def thread_ids() -> set[int]:
    """The native ids of this process's threads now (Linux; else an empty set)."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _threads() -> list[int]:
    return sorted(thread_ids()) or [0]


def name_thread(name: str) -> None:
    """Name the calling thread for the OS (``top -H``, ``ps -L``; first 15 characters). Best effort."""
    try:
        with open(f"/proc/self/task/{threading.get_native_id()}/comm", "w") as comm:
            comm.write(name[:15])
    except OSError:
        pass


def register_auxiliary(tids) -> None:
    """Keep these threads (native ids of middleware threads that never run Python) at normal
    scheduling in :func:`apply_realtime`; Python threads among them (:func:`mark_auxiliary`) are not kept."""
    with _auxiliary_lock:
        _auxiliary.update(int(t) for t in tids)


def auxiliary_threads() -> set[int]:
    """The native ids kept at normal scheduling (registered, less the Python threads; some may have ended)."""
    with _auxiliary_lock:
        return _auxiliary - _python


def mark_auxiliary(name: str) -> None:
    """Called by an auxiliary Python thread as it starts: name it, and run it at the cycle's priority
    (module docstring: it holds the GIL while it runs, so it must not be preempted by what the cycle
    preempts). Before :func:`apply_realtime` ran, that call raises it with the others."""
    name_thread(name)
    with _auxiliary_lock:
        _python.add(threading.get_native_id())
        priority = auxiliary_priority(_cycle_priority)
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError):
            pass  # apply_realtime was granted it; a refusal here leaves the inherited policy


def auxiliary_priority(cycle_priority: int) -> int:
    """The SCHED_FIFO priority of the auxiliary Python threads: one below the cycle's, at least 1
    (0: the cycle runs at normal scheduling, and so do they)."""
    return 0 if cycle_priority <= 0 else max(1, cycle_priority - 1)


def apply_realtime(priority: int, cores: list[int], lock_memory: bool) -> tuple[list[str], list[str]]:
    """Apply the options: affinity to every current thread, SCHED_FIFO ``priority`` to every current
    thread but the registered middleware ones (module docstring); returns (what was applied, what the
    OS refused)."""
    global _cycle_priority
    applied, refused = [], []
    if cores:
        try:
            for tid in _threads():
                os.sched_setaffinity(tid, cores)
            applied.append(f"cpu_affinity {sorted(cores)}")
        except (OSError, ValueError) as exc:
            refused.append(f"cpu_affinity {cores}: {exc}")
    if priority > 0:
        auxiliary = auxiliary_threads()
        raised = [tid for tid in _threads() if tid not in auxiliary]
        with _auxiliary_lock:
            python = set(_python)
        try:
            for tid in raised:
                own = auxiliary_priority(priority) if tid in python else priority
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(own))
            with _auxiliary_lock:
                _cycle_priority = priority
            kept = len(set(_threads()) & auxiliary)
            applied.append(f"SCHED_FIFO priority {priority} on {len(raised)} threads (every Python thread)"
                           + (f"; {kept} registered middleware threads at normal scheduling" if kept else ""))
        except (OSError, AttributeError) as exc:
            refused.append(f"thread_priority {priority} (SCHED_FIFO): {exc}; {_HOW}")
    if lock_memory:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            applied.append("lock_memory (mlockall)")
        else:
            refused.append(f"lock_memory (mlockall): {os.strerror(ctypes.get_errno())}; {_HOW}")
    return applied, refused


# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_MAX = 32 << 20  # glibc's ceiling on 64-bit; larger blocks are always mmap'ed


def reserve_heap(nbytes: int) -> str | None:
    """Keep ``nbytes`` of heap resident for the calling thread's large allocations.

    A fresh 6.5 MB buffer comes from mmap and faults in page by page on first touch; rclpy copies
    a serialised message into two such buffers while holding the GIL, which held up the cycle
    10 ms per 20,000-point trajectory (3 ms with this reserve; measured, doc/safety.md). So: blocks
    up to 32 MB come from the heap (M_MMAP_THRESHOLD), freed heap is not handed back below
    ``nbytes`` (M_TRIM_THRESHOLD), and ``nbytes`` are touched once, now, in this thread's arena —
    the usual real-time Linux habit (prefault the heap, do not trim it). Process-wide settings;
    call it from the thread that will make the allocations.

    Returns None, or why it could not be done (not glibc).
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        if not (libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX)
                and libc.mallopt(_M_TRIM_THRESHOLD, max(int(nbytes), _MMAP_THRESHOLD_MAX) * 2)):
            return "mallopt refused"
    except (OSError, AttributeError) as exc:
        return f"no glibc mallopt: {exc}"
    block = bytearray(min(int(nbytes), _MMAP_THRESHOLD_MAX - (1 << 20)))  # zero-filled: every page touched
    del block
    return None
