"""The one rule for the files the command-line tools write (``lagrange-replay``, ``-identify``,
``-calibrate``, ``-excite``, ``-live``, ``-demo``): an existing output is never overwritten unless the
user says ``--force``; every output is checked before any work starts, so that a long run never
fails at its end on a name, and the refusal names the option and the file (exit 2).

The node's own recording is the one exception, as rosbag2's recorder: a long-running process must
not refuse to start, so it records under a free name (``<stem>_<k>``) and says so.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path
from typing import Iterable

__all__ = ["add_force_argument", "claim_outputs", "existing_outputs", "input_refusal"]


def add_force_argument(parser: argparse.ArgumentParser) -> None:
    """``--force``: overwrite existing outputs (the rule of this module)."""
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs (default: refuse them)")


def existing_outputs(outputs: Iterable[tuple[str, Path | None]]) -> str | None:
    """The refusal for the outputs (option, path; None: not asked for) that exist already, or None."""
    taken = [f"{flag} {path}" for flag, path in outputs if path is not None and Path(path).exists()]
    if not taken:
        return None
    return "; ".join(f"{output} exists already" for output in taken) + ": not overwritten (another name, or --force)"


def input_refusal(outputs: Iterable[tuple[str, Path | None]], inputs: Iterable[Path]) -> str | None:
    """The refusal for an output that is one of the ``inputs`` or holds one (never overwritten, even
    with ``--force``), or None."""
    sources = [Path(p).resolve() for p in inputs]
    for flag, path in outputs:
        if path is None:
            continue
        target = Path(path).resolve()
        if any(source == target or target in source.parents for source in sources):
            return f"{flag} {path}: is an input of this run, never overwritten"
    return None


def claim_outputs(outputs: Iterable[tuple[str, Path | None]], force: bool, inputs: Iterable[Path] = (),
                  folders: bool = False) -> str | None:
    """Apply the rule: None when every output may be written (with ``force``, existing ones are removed
    first), else the refusal to print. Call it after everything else of the run was validated: with
    ``force`` it removes. An output that is one of the ``inputs``, or holds one, is refused even with
    ``force``; so is an existing folder, unless the outputs are folders (``folders``: removed whole)."""
    outputs = list(outputs)
    refusal = input_refusal(outputs, inputs)
    if refusal is not None:  # never, --force or not
        return refusal
    refusal = existing_outputs(outputs)
    if refusal is None or not force:
        return refusal
    if not folders:
        for flag, path in outputs:
            if path is not None and Path(path).is_dir() and not Path(path).is_symlink():
                return f"{flag} {path}: is a folder, not removed (name a file)"
    for _, path in outputs:
        if path is None:
            continue
        path = Path(path)
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()
    return None
