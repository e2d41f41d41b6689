"""The first SIGINT/SIGTERM/SIGHUP of a command-line program (lagrange_dynamics/stopping.py): the
program stops cleanly, says so, exits 128 + the signal; a ``main`` called in-process leaves the
caller's handlers as they were (the replay, identify and calibrate tests call theirs in pytest)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lagrange_dynamics.replay.cli import main as replay_main
from lagrange_dynamics.stopping import Stopped, stop_on_signals_once


def test_the_first_signal_is_noted_later_ones_ignored_and_the_handlers_come_back():
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    with stop_on_signals_once(raise_stopped=False) as came:
        assert came() is None
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGINT)  # ignored: the first one counts
        time.sleep(0.05)
        assert came() == signal.SIGTERM
    assert {sig: signal.getsignal(sig) for sig in before} == before


def test_raising_mode_raises_stopped_with_the_signal():
    with pytest.raises(Stopped) as stopped:
        with stop_on_signals_once():
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(1.0)
    assert stopped.value.signum == signal.SIGHUP and str(stopped.value) == "SIGHUP"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_ignored_signal_stays_ignored():
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as nohup starts a program
    try:
        with stop_on_signals_once() as came:
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.05)
            assert came() is None
    finally:
        signal.signal(signal.SIGHUP, previous)


def test_a_main_called_in_process_leaves_the_callers_handlers(tmp_path, capsys):
    assert replay_main([str(tmp_path / "missing.mcap")]) == 2
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_lagrange_excite_stopped_while_it_optimises_writes_nothing(tmp_path):
    """Before, Ctrl-C ended it with a traceback and left its output folder, empty, behind: the next
    run refused it as existing."""
    out = tmp_path / "excitation"
    process = subprocess.Popen([str(Path(sys.executable).parent / "lagrange-excite"), "--out", str(out),
                                "--iterations", "1000000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        ticks = os.sysconf("SC_CLK_TCK")
        while True:  # past its imports, into the optimisation (a second of CPU beyond them)
            fields = Path(f"/proc/{process.pid}/stat").read_text().rsplit(")", 1)[1].split()
            if (int(fields[11]) + int(fields[12])) / ticks > 2.5:
                break
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 128 + signal.SIGINT, stderr
    assert "lagrange-excite: stopped by SIGINT; nothing written" in stderr and "Traceback" not in stderr
    assert not out.exists()
