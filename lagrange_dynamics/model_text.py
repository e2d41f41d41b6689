"""A model's text, read safely: from a file (regular, bounded, UTF-8) or as ``robot_description`` text.

The one place model text enters the package (YAML files, URDF files, the ``robot_description``
parameter and topic, a bag's ``/robot_description``): a device file, a FIFO or a huge file is
refused before it is read, a byte-order mark is dropped, and URDF text is never taken for a path.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from lagrange_dynamics.errors import ModelError

__all__ = ["MAX_MODEL_BYTES", "read_text_file", "urdf_text"]

MAX_MODEL_BYTES = 32 * 1024 * 1024  # a model larger than this is refused unread
_BOM = "\ufeff"


def urdf_text(text: str, where: str = "robot_description") -> str:
    """``robot_description`` text as the parser takes it: a leading byte-order mark dropped, at most
    MAX_MODEL_BYTES, and XML (it starts with ``<``). Raises ModelError naming ``where`` otherwise."""
    if not isinstance(text, str):
        raise ModelError(f"{where}: expected URDF text, got {type(text).__name__}")
    if len(text) > MAX_MODEL_BYTES:
        raise ModelError(f"{where}: {len(text)} characters, more than the {MAX_MODEL_BYTES} a URDF may have")
    text = text[1:] if text.startswith(_BOM) else text
    if not text.lstrip().startswith("<"):
        head = text.lstrip()[:40]
        raise ModelError(f"{where}: not URDF text (it does not start with '<': {head!r}); "
                         "robot_description is the URDF itself, never a file name (use model_file for a file)")
    return text


def read_text_file(path: Path, what: str) -> str:
    """A model file's text: a regular file of at most MAX_MODEL_BYTES, UTF-8 (a byte-order mark
    dropped). Refuses devices, FIFOs and directories before opening them. Raises ModelError."""
    try:
        info = os.stat(path)
    except OSError as exc:
        raise ModelError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise ModelError(f"{path}: cannot read {what}: not a regular file")
    if info.st_size > MAX_MODEL_BYTES:
        raise ModelError(f"{path}: cannot read {what}: {info.st_size} bytes, more than {MAX_MODEL_BYTES}")
    try:
        with open(path, "rb") as handle:
            data = handle.read(MAX_MODEL_BYTES + 1)
    except OSError as exc:
        raise ModelError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > MAX_MODEL_BYTES:
        raise ModelError(f"{path}: cannot read {what}: more than {MAX_MODEL_BYTES} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path}: not a text file (not UTF-8 at byte {exc.start})") from None
    return text[1:] if text.startswith(_BOM) else text
