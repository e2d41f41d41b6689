"""Real-time options, as ros2_control's controller_manager offers them — priority only where the cycle is.

``thread_priority`` 1–99 puts the threads that make and feed the cycle under SCHED_FIFO at that
priority: the executor thread (joint states, the cycle, its publication), the state watchdog, and
the middleware threads of the node's own participant that deliver the states. The auxiliary
threads stay at normal scheduling (SCHED_OTHER), below every real-time thread: the trajectory
worker (60 ms of validation for 20,000 points), the trajectory intake's reading thread, the
recorder's sender and report threads, and the second participant (wrenches) with its middleware
threads. Each auxiliary thread calls :func:`mark_auxiliary` as it starts (it lowers itself if it
inherited SCHED_FIFO, and :func:`apply_realtime` leaves it alone); the second participant's
middleware threads are registered by id when it is created (:func:`register_auxiliary`). The MCAP
writer and the trajectory intake are processes of their own at normal scheduling.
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

__all__ = ["apply_realtime", "auxiliary_threads", "mark_auxiliary", "name_thread", "register_auxiliary",
           "reserve_heap", "thread_ids"]

_auxiliary: set[int] = set()  # native thread ids kept at normal scheduling
_auxiliary_lock = threading.Lock()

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
    """Keep these threads (native ids) at normal scheduling in :func:`apply_realtime`."""
    with _auxiliary_lock:
        _auxiliary.update(int(t) for t in tids)


def auxiliary_threads() -> set[int]:
    """The native ids registered as auxiliary (some may have ended)."""
    with _auxiliary_lock:
        return set(_auxiliary)


def mark_auxiliary(name: str) -> None:
    """Called by an auxiliary thread as it starts: name it, register it, and drop it to normal
    scheduling if it inherited a real-time policy (a thread may always lower its own)."""
    name_thread(name)
    register_auxiliary([threading.get_native_id()])
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def apply_realtime(priority: int, cores: list[int], lock_memory: bool) -> tuple[list[str], list[str]]:
    """Apply the options: affinity to every current thread, SCHED_FIFO ``priority`` to every current
    thread but the auxiliary ones (module docstring); returns (what was applied, what the OS refused)."""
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
        try:
            for tid in raised:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            applied.append(f"SCHED_FIFO priority {priority} on {len(raised)} threads; {len(set(_threads()) & auxiliary)} "
                           "auxiliary threads at normal scheduling")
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
