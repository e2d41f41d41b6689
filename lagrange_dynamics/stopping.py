"""Ending a command-line program cleanly on a signal: SIGINT (Ctrl-C), SIGTERM (``kill``,
systemd) or SIGHUP (the terminal closed), the first of them: it raises :class:`Stopped` in the main
thread, or is noted for a loop to end at its next boundary.

The program's own ``finally`` blocks then stop what it started and finish what it writes; the
signals that come after the first are ignored until the program ends, so that clean-up is not cut
short. A signal the program was started with ignored stays ignored (``nohup`` ignores SIGHUP, a
non-interactive shell's background job SIGINT). Exit with ``128 + signum``, the shell's convention.
The handlers are the program's only inside ``with stop_on_signals_once()``: a ``main`` called
in-process (a test, a script) leaves its caller's handlers as they were. Nodes use
:func:`lagrange_dynamics.ros.process.stop_on_signals` instead (their spin loop polls).
"""

from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

__all__ = ["Stopped", "stop_on_signals_once", "stopped_before_writing"]

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Stopped(BaseException):
    """The program was told to stop; ``signum`` says by which signal. A BaseException, as
    KeyboardInterrupt is: no ``except Exception`` on the way takes it for an error."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextmanager
def stop_on_signals_once(raise_stopped: bool = True) -> Iterator[Callable[[], int | None]]:
    """Inside the ``with``, the first of SIGINT, SIGTERM, SIGHUP stops the program; later ones are
    ignored; on leaving it, the handlers before it are back.

    ``raise_stopped``: raise :class:`Stopped` where the main thread is (the demo: its runs' own
    ``finally`` blocks clean up); False: only note it, for a loop that ends at a boundary of its own
    (replay: after a whole chunk, so that every output holds the same states) or for files to be
    written whole. Yields a function that says which signal came (None: none yet). Outside the
    main thread (where Python takes no handler) nothing is installed and nothing is noted.
    """
    came: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return
    previous = {sig: signal.getsignal(sig) for sig in SIGNALS}
    signals = [sig for sig in SIGNALS if previous[sig] is not signal.SIG_IGN]

    def stop(signum: int, _frame) -> None:
        for sig in signals:
            signal.signal(sig, signal.SIG_IGN)
        came.append(signum)
        if raise_stopped:
            raise Stopped(signum)
    try:
        for sig in signals:
            signal.signal(sig, stop)
        yield lambda: came[0] if came else None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def stopped_before_writing(program: str, run: Callable[[], int]) -> int:
    """``run()`` (an offline tool's work; it writes its files inside its own
    ``with stop_on_signals_once(raise_stopped=False)``), stopped by the first signal until then:
    ``<program>: stopped by SIGINT; nothing written`` and 128 + the signal."""
    with stop_on_signals_once():
        try:
            return run()
        except Stopped as stopped:
            print(f"{program}: stopped by {stopped}; nothing written", file=sys.stderr)
            return 128 + stopped.signum
