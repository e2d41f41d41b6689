"""``--arm NAME:BASE:TIP`` and ``--lock JOINT:POSITION``: the chains of a URDF model named on the
command line, as the node's ``arm_*`` and ``locked_joints`` parameters name them (a URDF with several
tips, a hand with fingers, needs them). One home for every tool that reads a model: replay,
identify, calibrate, excite.
"""

from __future__ import annotations

import argparse

from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.urdf import parse_locked_joints

__all__ = ["add_chain_arguments", "chain_arguments", "parse_arm"]


def add_chain_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--arm`` (repeatable) and ``--lock`` (repeatable) to ``parser``."""
    parser.add_argument("--arm", action="append", default=[], metavar="NAME:BASE:TIP",
                        help="with a URDF model: one arm from link BASE to link TIP (repeat per arm; "
                             "default: its single chain)")
    parser.add_argument("--lock", action="append", default=[], metavar="JOINT:POSITION",
                        help="with a URDF model: lock this movable joint off the chains at POSITION [rad | m] "
                             "(repeat; the others are locked at 0)")


def parse_arm(text: str) -> tuple[str, str, str]:
    """``NAME:BASE_LINK:TIP_LINK`` → (name, base link, tip link); ModelError naming a bad one."""
    parts = text.split(":")
    if len(parts) != 3 or not all(part.strip() for part in parts):
        raise ModelError(f"--arm {text!r}: expected NAME:BASE_LINK:TIP_LINK")
    return parts[0].strip(), parts[1].strip(), parts[2].strip()


def chain_arguments(args: argparse.Namespace) -> tuple[list[tuple[str, str, str]], dict[str, float]]:
    """The parsed ``--arm`` and ``--lock`` values: (arms, locked joints); ModelError naming a bad
    entry or an arm named twice."""
    arms = [parse_arm(text) for text in args.arm]
    names = [arm[0] for arm in arms]
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise ModelError(f"--arm: arm {twice[0]!r} named twice")
    return arms, parse_locked_joints(args.lock, "--lock")
