"""Real-time options for the whole process, as ros2_control's controller_manager offers them.

``thread_priority`` 1–99 puts every thread of the process (rclpy's, the middleware's, the
recorder's sender and the trajectory worker's; not the MCAP writer process, which stays at normal
scheduling) under SCHED_FIFO at that priority; ``cpu_affinity`` pins
them to the given cores; ``lock_memory`` calls mlockall(MCL_CURRENT | MCL_FUTURE) so the cycle
never waits for a page fault. Threads started later inherit both from the thread that starts
them. Linux only; where the OS refuses (no CAP_SYS_NICE / rtprio limit, no memlock limit) the
caller gets one message saying what to grant, and the node runs on without it.
"""

from __future__ import annotations

import ctypes
import os

__all__ = ["apply_realtime", "reserve_heap"]

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_HOW = ("grant it in /etc/security/limits.d (e.g. '@realtime - rtprio 99' and '@realtime - memlock unlimited', "
        "then add the user to the group and log in again), or run with CAP_SYS_NICE / CAP_IPC_LOCK")


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def apply_realtime(priority: int, cores: list[int], lock_memory: bool) -> tuple[list[str], list[str]]:
    """Apply the options to every current thread; returns (what was applied, what the OS refused)."""
    applied, refused = [], []
    if cores:
        try:
            for tid in _threads():
                os.sched_setaffinity(tid, cores)
            applied.append(f"cpu_affinity {sorted(cores)}")
        except (OSError, ValueError) as exc:
            refused.append(f"cpu_affinity {cores}: {exc}")
    if priority > 0:
        try:
            for tid in _threads():
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            applied.append(f"SCHED_FIFO priority {priority} on {len(_threads())} threads")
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
