"""An MCAP file written in a child process of our own, a block of same-size messages at a time.

For offline work that writes millions of messages (replay's ``~/torques`` and
``~/effort_commands``): even foxglove-sdk's writer costs about 1.7 µs of the GIL per message on this
project's 2-core machine, the largest stage of a replay (doc/recording_replay.md, "Where the time
goes"). Here the parent only hands over blocks: ``write_block(topic, block (N, width) uint8, log
times (N,) [ns])``, every row one serialised message published at its log time. A thread of the
parent pickles them into the child's stdin from a queue of ``QUEUED_BLOCKS`` (it waits in ``write``
without the GIL; a slower child makes the parent wait there, memory stays bounded). The child
(``python -m lagrange_dynamics.recording.block_writer_process``, a fresh interpreter) writes them
with :class:`~.mcap_file.Ros2McapFile` (``engine`` as given) and finishes the file at
``finish()``, or at end of input if the parent died: the file is complete either way.

Child → parent, pickles on its stdout: ``("ready", engine)`` or ``("refused", text)`` once, then
``("finished", messages)`` or ``("error", text)``. An error in the child (a full disk) is raised by
the parent's next call as a :class:`~lagrange_dynamics.errors.RecordingError` naming it; a child
that dies without a word is one too. The recording writer of the node is another design
(recording/writer_process.py: per-message frames from a real-time process); this one is for bulk.
"""

from __future__ import annotations

import json
import pickle
import queue
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from lagrange_dynamics.child_process import module_command
from lagrange_dynamics.errors import RecordingError

__all__ = ["BlockWriterProcess"]

QUEUED_BLOCKS = 4
_END = None


class BlockWriterProcess:
    """A new MCAP file at ``path`` written by a child process (module docstring).

    Args:
        path: a new file. engine: :data:`~.mcap_file.ENGINES` (``self.engine``: the one that writes).

    Raises:
        RecordingError: the file exists or cannot be created, or the child could not start.
    """

    def __init__(self, path: str | Path, engine: str = "fastest") -> None:
        self.path = Path(path)
        self._last_words = tempfile.TemporaryFile()
        request = json.dumps({"path": str(self.path), "engine": engine})
        self._child = subprocess.Popen(module_command("lagrange_dynamics.recording.block_writer_process", request),
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                       stderr=self._last_words, bufsize=1024 * 1024)
        self._blocks: queue.Queue = queue.Queue(maxsize=QUEUED_BLOCKS)
        self._failure: str | None = None
        self._finished = False
        reply = self._reply()
        if reply[0] != "ready":
            self._child.wait()
            raise RecordingError(reply[1])
        self.engine = reply[1]
        self._sender = threading.Thread(target=self._send, name="lagrange_block_writer", daemon=True)
        self._sender.start()

    def add_topic(self, topic: str, type_name: str, offered_qos_profiles: str = "") -> None:
        """Register a topic of type ``pkg/msg/Type``."""
        self._put(("topic", topic, type_name, offered_qos_profiles))

    def write_block(self, topic: str, block: np.ndarray, log_times_ns: np.ndarray) -> None:
        """Messages (rows of ``block``, (N, width) uint8) on ``topic`` at ``log_times_ns`` (N,) [ns]."""
        self._put(("block", topic, np.ascontiguousarray(block, dtype=np.uint8),
                   np.ascontiguousarray(log_times_ns, dtype=np.int64)))

    def finish(self) -> int:
        """Finish the file and wait for the child; the messages written. Idempotent.

        Raises:
            RecordingError: the child failed (the text it gave) or died.
        """
        if not self._finished:
            self._finished = True
            self._put(_END, checked=False)
            self._sender.join()
            reply = self._reply() if self._failure is None else ("error", self._failure)
            self._child.wait()
            self._child.stdout.close()
            self._last_words.close()
            if reply[0] != "finished":
                self._failure = reply[1]
            else:
                self.messages = reply[1]
        if self._failure is not None:
            raise RecordingError(self._failure)
        return self.messages

    def close(self) -> None:
        """Stop without raising (the file is finished by the child at end of input)."""
        try:
            self.finish()
        except RecordingError:
            pass

    def _put(self, item, checked: bool = True) -> None:
        if checked and (self._failure is not None or self._finished):
            self.finish()  # raises the child's words
            raise RecordingError(f"{self.path}: already finished")
        self._blocks.put(item)

    def _send(self) -> None:  # the parent's thread: queue → the child's stdin
        stdin = self._child.stdin
        while True:
            item = self._blocks.get()
            if self._failure is None:
                try:
                    if item is not _END:
                        pickle.dump(item, stdin, protocol=pickle.HIGHEST_PROTOCOL)
                    else:
                        stdin.close()
                except (BrokenPipeError, OSError, ValueError):
                    self._failure = self._reply()[1]
            if item is _END:
                return

    def _reply(self):
        try:
            return pickle.load(self._child.stdout)
        except (EOFError, pickle.UnpicklingError, OSError, ValueError):
            try:
                code = self._child.wait(5.0)
            except subprocess.TimeoutExpired:
                code = "none yet"
            self._last_words.seek(0)
            words = self._last_words.read().decode(errors="replace").strip().splitlines()[-1:]
            return ("error", f"{self.path}: the process writing it ended without a word (exit code {code}"
                             f"{': ' + words[0] if words else ''})")

    def __enter__(self) -> "BlockWriterProcess":
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            self.finish()
        else:
            self.close()


def _serve(path: str, engine: str, stdin, stdout) -> int:
    """The child: write what arrives on ``stdin`` into a new file at ``path``."""
    from lagrange_dynamics.recording.mcap_file import Ros2McapFile

    def reply(item) -> None:
        pickle.dump(item, stdout, protocol=pickle.HIGHEST_PROTOCOL)
        stdout.flush()

    try:
        out = Ros2McapFile(path, engine=engine)
    except (RecordingError, ValueError) as exc:
        reply(("refused", str(exc)))
        return 2
    reply(("ready", out.engine))
    written = 0
    try:
        while True:
            try:
                item = pickle.load(stdin)
            except EOFError:
                break
            if item[0] == "topic":
                out.add_topic(*item[1:])
            else:
                _, topic, block, stamps = item
                flat, width = block.tobytes(), block.shape[1]
                out.write_many(topic, [flat[k * width:(k + 1) * width] for k in range(block.shape[0])],
                               stamps.tolist())
                written += block.shape[0]
        out.finish()
    except Exception as exc:  # noqa: BLE001 - a full disk, a bad block: the parent raises it
        try:
            out.finish()
        except Exception:  # noqa: BLE001 - the file may be unwritable; the first error is the one to tell
            pass
        reply(("error", f"{path}: writing failed after {written} messages: {type(exc).__name__}: {exc}"))
        return 1
    reply(("finished", written))
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides; end of input finishes the file
    request = json.loads(sys.argv[1])
    sys.exit(_serve(request["path"], request["engine"], sys.stdin.buffer, sys.stdout.buffer))
