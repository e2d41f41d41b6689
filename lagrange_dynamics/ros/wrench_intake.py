"""Wrenches taken in a child process of the node's own and handed to the cycle through shared memory.

Why: a 1 kHz WrenchStamped stream per arm taken in the node process (a callback and a message
object each, on a thread that holds the GIL) cut the states the node answered from 1000/s to 378/s
on a loaded 2-core machine (issue 27). Here the node process does no work per wrench: the child
(``python -m lagrange_dynamics.ros.wrench_intake CONFIG``, a node named ``<owner>_wrench_intake`` in
the owner's namespace, with the process's ``--enclave``) subscribes each arm's topic as the owner
resolved it, with the QoS the owner's overrides gave (latest value only, at most WRENCH_INTAKE_HZ
taken), decodes each wrench and writes it, with its
serialised bytes as received, to the arm's slot in a shared-memory segment
(:mod:`lagrange_dynamics.latest_slots`: a latch of two copies and a sequence counter — a torn read
is impossible, a stalled or killed child never blocks the cycle). The cycle reads each arm's slot
once (:meth:`WrenchIntake.take`): no callback, no thread, no system call in the node process.

The slot's counter counts every wrench the child received (``received``); the node counts what
its cycles took; the difference, less the one not yet taken, is ``wrenches_superseded``. The
segment is a ``memfd`` (no name in ``/dev/shm``, freed with the last process holding it), made by
the node and kept across the child's restarts: the counts and the last value survive a restart,
and a value already taken is never taken twice.

A child that dies or hangs is never a silent loss: the child beats a heartbeat slot (one past the
arms') from its spinning loop every HEARTBEAT_PERIOD_S; :meth:`WrenchIntake.poll` (a timer of the
node) sees a child that ended, or one whose heartbeat stopped for HUNG_DEADLINE_S
(STARTUP_DEADLINE_S before its first, while it imports and joins the graph: then it is killed), the log gets an ERROR naming it, the diagnostics say ERROR once, and it is started again at most
once a second; meanwhile no wrench comes, and the one held times out (``wrench_timeout``). The child
runs at normal priority with the default CPU affinity
(:func:`~lagrange_dynamics.ros.child_node.normal_priority_command`); when the node closes its
stdin it leaves the DDS graph in rclpy's order (:func:`~lagrange_dynamics.ros.child_node.spin_until_stdin_closes`).
"""

from __future__ import annotations

import json
import mmap
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

from lagrange_dynamics.child_process import start_child
from lagrange_dynamics.latest_slots import PAYLOAD_BYTES, LatestSlots, slots_bytes
from lagrange_dynamics.ros.child_node import OWNER_WAIT_S, normal_priority_command, stdin_closed, stop_child, wait_for_owner

__all__ = ["HEARTBEAT_PERIOD_S", "HUNG_DEADLINE_S", "RESTART_PERIOD_S", "STARTUP_DEADLINE_S", "TakenWrench",
           "WRENCH_INTAKE_HZ", "WrenchIntake"]

RESTART_PERIOD_S = 1.0  # a dead child is started again at most this often
HEARTBEAT_PERIOD_S = 0.1  # the child's heartbeat, from its spinning loop
HUNG_DEADLINE_S = 2.0  # no heartbeat for this long (20 missed) from a child that beat once: it is hung
STARTUP_DEADLINE_S = 20.0  # nor a first one for this long after its start (imports, rclpy.init, on a loaded machine)
WRENCH_INTAKE_HZ = 4000.0
"""The child takes at most this many wrenches a second (all arms): it pauses 1 / WRENCH_INTAKE_HZ after
each, while DDS keeps each arm's newest (a history of one), so that a flood costs the machine at most
this many takes' work (it competes with the node for the CPU when the node runs without thread_priority)."""
TYPE_NAME = "geometry_msgs/msg/WrenchStamped"
_STAMP, _SOURCE, _FRAME_LEN, _OVERSIZE = range(4)  # the slot's ints


@dataclass(frozen=True)
class TakenWrench:
    """A wrench as the cycle takes it: ``force`` [N] and ``torque`` [N m] (3 each), the frame they are
    in, the ``header.stamp`` [ns], the DDS source timestamp [ns, 0 unknown] and the serialised
    message as received (``cdr``); ``oversize`` > 0: a message of that many bytes, too long for a
    slot (only its length came: refuse it)."""

    force: tuple[float, float, float]
    torque: tuple[float, float, float]
    frame_id: str
    stamp_ns: int
    source_timestamp: int
    cdr: bytes
    oversize: int = 0


class WrenchIntake:
    """The child taking ``topics`` (arm → resolved topic name) and the slots it writes (module docstring).

    Args:
        node_name, namespace: the child node's name. qos: arm → :func:`~.child_node.qos_fields` of
            its subscription's profile (the owner's overrides applied). logger: the owner's (errors are said there). ros_arguments: for
            the child's ``rclpy.init`` (its ``--enclave``).
    """

    def __init__(self, node_name: str, namespace: str, topics: dict[str, str], qos: dict[str, dict], logger,
                 ros_arguments: list[str] | None = None, owner: str | None = None) -> None:
        self.arms = list(topics)
        self.topic_names = dict(topics)
        self.node_name = node_name  #: the child's node, on the graph while the child runs
        self._logger = logger
        self._beat_slot = len(self.arms)  # the child's heartbeat (module docstring)
        size = slots_bytes(len(self.arms) + 1)
        self._fd = os.memfd_create("lagrange_wrench_slots", os.MFD_CLOEXEC)
        os.ftruncate(self._fd, size)
        self._map = mmap.mmap(self._fd, size)  # MAP_SHARED: the child maps the same pages
        self.slots = LatestSlots(self._map, len(self.arms) + 1)
        self._config = json.dumps({"node": node_name, "namespace": namespace, "topics": list(topics.values()),
                                   "qos": [qos[arm] for arm in topics], "fd": self._fd, "ros_arguments": list(ros_arguments or []),
                                   "owner": owner})
        self._taken_number = [0] * len(self.arms)  # the number of the newest value taken, per slot
        self.taken = {arm: 0 for arm in self.arms}
        self.deaths = 0
        self.last_death: str | None = None
        self._closed = False
        self._child: subprocess.Popen | None = None
        self._started_at = 0.0
        self._start_child()

    def _start_child(self) -> None:
        # stdout and stderr are the node's own: the child's log lines show where the node's do
        self._child = start_child(normal_priority_command("lagrange_dynamics.ros.wrench_intake", self._config),
                                       stdin=subprocess.PIPE, pass_fds=(self._fd,), env=dict(os.environ))
        self._started_at = time.monotonic()
        self._beats = self.slots.written(self._beat_slot)
        self._beats_at_start = self._beats  # the count only grows: any other value is a beat of this child
        self._beat_at: float | None = None  # when the newest heartbeat of this child was seen (steady clock)

    def is_running(self) -> bool:
        """Whether the current child has beaten once since it started: its node and subscriptions exist
        (its participant is on the graph), as :func:`~lagrange_dynamics.ros.child_node.wait_until_running`
        needs. A child that died stays so until :meth:`poll` notices and starts the next one."""
        return self.slots.written(self._beat_slot) != self._beats_at_start

    @property
    def pid(self) -> int | None:
        """The child's process id (None before it started)."""
        return None if self._child is None else self._child.pid

    def take(self, index: int) -> TakenWrench | None:
        """The newest wrench of arm ``index`` (in ``arms``) if the cycle has not taken it yet, else None.
        Reads the slot only (a few hundred ns when nothing is new): meant for the cycle."""
        got = self.slots.read(index, self._taken_number[index])
        if got is None:
            return None
        self._taken_number[index] = got.number
        self.taken[self.arms[index]] += 1
        ints, floats, payload = got.ints, got.floats, got.payload
        frame_len = ints[_FRAME_LEN]
        cdr_len = len(payload) - frame_len
        return TakenWrench(floats[0:3], floats[3:6], payload[cdr_len:].decode("utf-8", "replace"), ints[_STAMP],
                           ints[_SOURCE], payload[:cdr_len], ints[_OVERSIZE])

    @property
    def received(self) -> dict[str, int]:
        """Wrenches the child received (and wrote) per arm, over every child of this node."""
        return {arm: self.slots.written(k) for k, arm in enumerate(self.arms)}

    @property
    def superseded(self) -> int:
        """Wrenches received but replaced by a newer one before a cycle took them."""
        total = 0
        for k, arm in enumerate(self.arms):
            written = self.slots.written(k)
            total += written - self.taken[arm] - (written > self._taken_number[k])
        return total

    def poll(self) -> bool:
        """See whether the child died (then ERROR in the log, counted in ``deaths``) and start a dead
        one again, at most once a RESTART_PERIOD_S; True when it died since the last poll. From a timer."""
        child = self._child
        if self._closed or child is None:
            return False
        died = False
        was_running = child.returncode is None
        if was_running and child.poll() is None:
            now = time.monotonic()
            beats = self.slots.written(self._beat_slot)
            if beats != self._beats:
                self._beats, self._beat_at = beats, now
            quiet = now - (self._started_at if self._beat_at is None else self._beat_at)
            if quiet > (STARTUP_DEADLINE_S if self._beat_at is None else HUNG_DEADLINE_S):
                child.kill()  # hung: its death
                child.wait()
                died = self._died(child, "is hung", f"hung: no heartbeat for {quiet:.1f} s" if self._beat_at is not None
                                  else f"hung: no heartbeat {quiet:.1f} s after its start", "killed it, ")
        elif was_running:  # it ended since the last poll
            code = child.returncode
            try:
                why = f"exit code {code}" if code >= 0 else f"killed by {signal.Signals(-code).name}"
            except ValueError:  # a signal Python has no name for
                why = f"killed by signal {-code}"
            died = self._died(child, "ended", why)
        if child.returncode is not None and time.monotonic() - self._started_at >= RESTART_PERIOD_S:
            self._start_child()
        return died

    def _died(self, child: subprocess.Popen, what: str, why: str, done: str = "") -> bool:
        """Count a dead (or killed) child, ERROR naming why; True."""
        self.last_death = why
        self.deaths += 1
        self._logger.error(f"the wrench intake process ({self.node_name}, pid {child.pid}) {what} ({why}): "
                           f"{done}restarting it; wrenches published meanwhile are lost")
        if child.stdin is not None:
            child.stdin.close()
        return True

    def close(self, timeout: float = 5.0) -> None:
        """Stop the child (its stdin closes: it leaves the graph; then SIGTERM, then SIGKILL). Idempotent."""
        if self._closed:
            return
        self._closed = True
        child = self._child
        if child is not None and child.returncode is None:
            stop_child(child, timeout)
        os.close(self._fd)  # the mapping stays valid until this object goes


def _child_main(config_text: str) -> None:
    """The child: subscribe each topic raw, decode each wrench and write it to its slot; end when stdin closes."""
    config = json.loads(config_text)
    topics = config["topics"]
    beat_slot = len(topics)
    slots = LatestSlots(mmap.mmap(config["fd"], slots_bytes(len(topics) + 1)), len(topics) + 1)
    for k in range(len(topics) + 1):
        slots.repair(k)  # a child before us may have died in the middle of a write
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    from rclpy.signals import SignalHandlerOptions

    from lagrange_dynamics.feedforward.messages import stamp_to_ns
    from lagrange_dynamics.ros.child_node import qos_from_fields, spin_until_stdin_closes

    # no handlers of rclpy's: they would take back the SIG_IGN below (a Ctrl-C to the group ended the
    # child, and the node said ERROR and restarted it on its way out); the parent stops us
    rclpy.init(args=["wrench_intake", *config["ros_arguments"]], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(config["node"], namespace=config["namespace"], use_global_arguments=False,
                             start_parameter_services=False, enable_rosout=False)
    logger = node.get_logger()
    # then subscribe (child_node.wait_for_owner); a stdin closed meanwhile: spin_until_stdin_closes leaves at once
    if wait_for_owner(node, config.get("owner"), leaving=stdin_closed) is False:
        logger.warning(f"owner {config.get('owner')!r} not seen on the graph within {OWNER_WAIT_S:.0f} s: "
                       "subscribing anyway")

    def forward(index: int, raw: bytes, info) -> None:
        try:
            msg = deserialize_message(raw, WrenchStamped)
        except Exception as exc:  # noqa: BLE001 - one bad message must not end the intake
            logger.error(f"{topics[index]}: cannot decode a wrench: {type(exc).__name__}: {exc}")
            return
        frame = msg.header.frame_id.encode()
        f, m = msg.wrench.force, msg.wrench.torque
        source = int(info.get("source_timestamp", 0) or 0)
        payload = bytes(raw) + frame
        oversize = 0
        if len(payload) > PAYLOAD_BYTES:  # the node refuses it by its length (no valid frame is this long)
            oversize, payload, frame = len(raw), b"", b""
        slots.write(index, (stamp_to_ns(msg.header.stamp), source, len(frame), oversize, 0),
                    (f.x, f.y, f.z, m.x, m.y, m.z, 0.0, 0.0), payload)
        time.sleep(1.0 / WRENCH_INTAKE_HZ)

    for index, topic in enumerate(topics):
        node.create_subscription(WrenchStamped, topic, lambda raw, info, index=index: forward(index, raw, info),
                                 qos_from_fields(config["qos"][index]), raw=True)
    no_ints, no_floats = (0,) * 5, (0.0,) * 8
    spin_until_stdin_closes(node, beat=lambda: slots.write(beat_slot, no_ints, no_floats, b""),
                            beat_period_s=HEARTBEAT_PERIOD_S)
    os._exit(0)  # no interpreter teardown: nothing else here needs it


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent's terminal Ctrl-C: the parent stops us
    _child_main(sys.argv[1])
