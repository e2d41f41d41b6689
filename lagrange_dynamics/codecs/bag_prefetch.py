"""Reading a bag in a child process of our own, ahead of the process that uses its messages.

rosbags reads MCAP and SQLite bags in pure Python: about 5 µs of the GIL per message on this
project's 2-core machine, a fifth of an offline replay (doc/recording_replay.md, "Where the time
goes"). Threads would share the GIL; a child process reads on the other core. The child (``python
-m lagrange_dynamics.codecs.bag_prefetch``, a fresh interpreter as the recording writer is: nothing
of the parent's threads, locks or ``__main__`` is inherited) opens the bag with
:class:`~lagrange_dynamics.codecs.bag.BagSource` itself and writes blocks of messages to its
stdout: one pickle per block, ``(topic indices (k,) int16, log times (k,) int64 [ns], ends (k,)
int64, payloads)``, the payloads joined into one bytes object and ``ends`` the end offset of each;
then ``None``. In the parent a thread takes the blocks off the pipe into a queue of
``QUEUED_BLOCKS`` (it waits in ``read``, without the GIL): the child runs that far ahead while the
parent computes, and memory stays bounded (a pipe alone holds 64 KiB: the child would wait
whenever the parent does something else). A failure in the child arrives, after the blocks read before it, as ``("error",
text)`` and is raised as the same :class:`~lagrange_dynamics.errors.ReplayError`; a child that
dies without a word is a ReplayError naming its exit code and last words. Closing the iterator
early stops the child; the child ignores SIGINT (a terminal's Ctrl-C reaches the process group: the
parent stops it).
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
from typing import Iterator

import numpy as np

from lagrange_dynamics.child_process import module_command
from lagrange_dynamics.errors import ReplayError

__all__ = ["prefetched_messages"]

BLOCK_BYTES = 4 * 1024 * 1024  # payload bytes per block (about 20,000 JointStates of 12 joints)
QUEUED_BLOCKS = 4
_ENDED = object()  # the pipe's end, as the parent's thread saw it


def prefetched_messages(path: Path, topics: list[str], counter: list[int],
                        block_bytes: int = BLOCK_BYTES) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log time [ns], raw CDR) of ``topics`` in log-time order, read by a child process.

    ``counter[0]`` counts the messages yielded (BagSource.messages_read); ``block_bytes``: payload
    bytes per block the child sends.

    Raises:
        ReplayError: the bag is truncated or corrupt (after the messages read before), or the
            reading process died.
    """
    request = json.dumps({"path": str(path), "topics": list(topics), "block_bytes": int(block_bytes)})
    last_words = tempfile.TemporaryFile()  # not a pipe: a chatty child never waits on it
    child = subprocess.Popen(module_command("lagrange_dynamics.codecs.bag_prefetch", request),
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=last_words,
                             bufsize=1024 * 1024)
    blocks: queue.Queue = queue.Queue(maxsize=QUEUED_BLOCKS)
    stop = threading.Event()

    def take() -> None:  # the parent's thread: pipe → queue
        while not stop.is_set():
            try:
                item = pickle.load(child.stdout)
            except (EOFError, pickle.UnpicklingError, OSError, ValueError):
                item = _ENDED
            while not stop.is_set():
                try:
                    blocks.put(item, timeout=0.2)
                    break
                except queue.Full:
                    continue
            if item is _ENDED or item is None or isinstance(item[0], str):
                return

    taker = threading.Thread(target=take, name="lagrange_bag_pipe", daemon=True)
    taker.start()
    try:
        while True:
            block = blocks.get()
            if block is _ENDED:
                try:
                    code = child.wait(5.0)
                except subprocess.TimeoutExpired:
                    code = "none yet"
                last_words.seek(0)
                words = last_words.read().decode(errors="replace").strip().splitlines()[-1:]
                raise ReplayError(f"{path}: the process reading the bag ended without a word after {counter[0]} "
                                  f"messages (exit code {code}{': ' + words[0] if words else ''})") from None
            if block is None:
                return
            if isinstance(block[0], str):  # ("error", text)
                raise ReplayError(block[1])
            indices, log_ns, ends, payloads = block
            starts = np.concatenate(([0], ends[:-1])).tolist()
            for index, stamp, start, end in zip(indices.tolist(), log_ns.tolist(), starts, ends.tolist()):
                counter[0] += 1
                yield topics[index], stamp, payloads[start:end]
    finally:
        stop.set()
        if child.poll() is None:
            child.kill()
        child.wait()
        taker.join(5.0)
        child.stdout.close()
        last_words.close()


def _read_into(path: str, topics: list[str], out, block_bytes: int) -> None:
    """The child: read ``topics`` of the bag at ``path`` and pickle them to ``out`` in blocks, then None."""
    from lagrange_dynamics.codecs.bag import BagSource

    index_of = {topic: k for k, topic in enumerate(topics)}
    indices: list[int] = []
    stamps: list[int] = []
    payloads: list[bytes] = []
    size = 0

    def send(item) -> None:
        pickle.dump(item, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()

    def send_block() -> None:
        nonlocal size
        ends = np.cumsum([len(p) for p in payloads], dtype=np.int64)
        send((np.array(indices, dtype=np.int16), np.array(stamps, dtype=np.int64), ends, b"".join(payloads)))
        indices.clear(), stamps.clear(), payloads.clear()
        size = 0

    try:
        with BagSource(path) as source:
            try:
                for topic, stamp, raw in source.messages(topics, prefetch=False):
                    indices.append(index_of[topic])
                    stamps.append(stamp)
                    payloads.append(raw)
                    size += len(raw)
                    if size >= block_bytes:
                        send_block()
            except ReplayError as exc:
                if payloads:
                    send_block()
                send(("error", str(exc)))
                return
        if payloads:
            send_block()
        send(None)
    except BrokenPipeError:  # the parent stopped reading: nothing to say
        pass
    except ReplayError as exc:
        send(("error", str(exc)))
    except Exception as exc:  # noqa: BLE001 - whatever it is, the parent raises it as a ReplayError
        send(("error", f"{path}: the process reading the bag failed: {type(exc).__name__}: {exc}"))


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    request = json.loads(sys.argv[1])
    _read_into(request["path"], request["topics"], sys.stdout.buffer, request["block_bytes"])
