"""Ending a command-line program cleanly on a signal: SIGINT (Ctrl-C), SIGTERM (``kill``,
systemd) or SIGHUP (the terminal closed), the first of them: it raises :class:`Stopped` in the main
thread, or is noted for a loop to end at its next boundary.

The program's own ``finally`` blocks then stop what it started and finish what it writes; the
signals that come after the first are ignored until the program ends, so that clean-up is not cut
short. A signal the program was started with ignored stays ignored (``nohup`` ignores SIGHUP, a
non-interactive shell's background job SIGINT). Exit with ``128 + signum``, the shell's convention.
Nodes use :func:`lagrange_dynamics.ros.process.stop_on_signals` instead (their spin loop polls).
"""

from __future__ import annotations

import signal
from typing import Callable

__all__ = ["Stopped", "stop_on_signals_once"]

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Stopped(BaseException):
    """The program was told to stop; ``signum`` says by which signal. A BaseException, as
    KeyboardInterrupt is: no ``except Exception`` on the way takes it for an error."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def stop_on_signals_once(raise_stopped: bool = True) -> Callable[[], int | None]:
    """From now on, the first of SIGINT, SIGTERM, SIGHUP stops the program; later ones are ignored.

    ``raise_stopped``: raise :class:`Stopped` where the main thread is (the demo: its runs' own
    ``finally`` blocks clean up); False: only note it, for a loop that ends at a boundary of its own
    (replay: after a whole chunk, so that every output holds the same states). Returns a function
    that says which signal came (None: none yet).
    """
    signals = [sig for sig in SIGNALS if signal.getsignal(sig) is not signal.SIG_IGN]
    came: list[int] = []

    def stop(signum: int, _frame) -> None:
        for sig in signals:
            signal.signal(sig, signal.SIG_IGN)
        came.append(signum)
        if raise_stopped:
            raise Stopped(signum)
    for sig in signals:
        signal.signal(sig, stop)
    return lambda: came[0] if came else None
