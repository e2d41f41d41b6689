"""Pieces shared by the node's input children (a process of the node's own that takes one kind of
input with a normal rclpy subscription, so that the node process holds only the cycle): how a child
is started, whom it is on the graph as, and how it leaves.

* :func:`normal_priority_command`: the child's command line (:func:`~lagrange_dynamics.child_process.module_command`)
  with, as its very first statements, normal scheduling (SCHED_OTHER) and the CPU affinity the
  process started with: a child started from a SCHED_FIFO thread would otherwise inherit its policy and
  pinning and run its 160 ms of imports there, above every normal process (issue 27);
* :func:`wait_for_owner` (in the child) and :func:`wait_until_running` (in the node): a child
  subscribes once it sees its owner on the graph, and the node subscribes to the states once its
  children run, and half a second more: Fast DDS 2.14's health check of a shared-memory port the node
  first sends to can sleep 333 ms in one of its DDS threads and hold every joint state behind it
  (eProsima/Fast-DDS#6535; measured, and why the children cannot simply be put on UDP:
  doc/safety.md, rule 14);
* :func:`enclave_arguments`: the ``--enclave`` of the process's ROS arguments (SROS2: the child has
  the node's identity and permissions), and nothing else (a ``__node:=`` remap must not give it the
  node's name);
* :func:`overridden_qos`: the owner's ``qos_overrides.<topic>.subscription.*`` parameters declared
  and applied, as if the owner had subscribed itself;
* :func:`spin_until_stdin_closes` (in the child): spin until the parent closes the child's stdin
  (or dies), then leave the DDS graph in rclpy's order.
"""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
import threading
import time

from lagrange_dynamics.child_process import module_command

__all__ = ["CHILD_SETTLE_S", "CHILD_START_TIMEOUT_S", "LEAVE_TIMEOUT_S", "OWNER_WAIT_S", "enclave_arguments",
           "normal_priority_command", "overridden_qos", "qos_fields", "qos_from_fields", "spin_until_stdin_closes",
           "stdin_closed", "stop_child", "wait_for_owner", "wait_until_running"]

CHILD_START_TIMEOUT_S = 15.0  # a child's interpreter, imports and participant: ~3 s measured, idle
OWNER_WAIT_S = 10.0  # in the child: how long it waits to see its owner before it subscribes regardless
CHILD_SETTLE_S = 0.5  # after a child runs: the node answers its announcement (one 333 ms sleep seen at start;
# two back to back once, after a restart mid-run: doc/safety.md rule 14)
LEAVE_TIMEOUT_S = 2.0  # the child's orderly leave after its stdin closes; then it exits regardless

def normal_priority_command(module: str, *args: str) -> list[str]:
    """argv that runs ``module`` as :func:`module_command` does, at normal scheduling on the CPUs the
    process started with, from its first statement (``module_command(..., normal_scheduling=True)``:
    the one rule, written there)."""
    return module_command(module, *args, normal_scheduling=True)


def wait_for_owner(node, owner: str | None, timeout_s: float = OWNER_WAIT_S, leaving=None) -> bool | None:
    """In a child: block until the owner node (``owner``, in ``node``'s namespace) is on the child's
    graph (seconds, steady clock; no spinning needed), before the child subscribes. Why: the owner's
    participant had taken the child's first discovery data too early to keep, and learnt of the
    child's reader only at the child's next periodic announcement, ~3 s later, mid-stream; the
    reply to it opened the child's shared-memory port then, and its health check held every joint
    state 333 ms (doc/safety.md, rule 14). A subscription made once the owner is known is announced
    to it at once, and the owner's answer comes while it still waits for the child
    (:func:`wait_until_running`). ``leaving`` (a callable; True once the parent asked us to go) ends
    the wait at once. Returns True when the owner was seen (or there is none to wait for), False when
    the wait timed out, None when the parent asked us to leave."""
    if not owner:
        return True
    namespace = node.get_namespace()
    deadline = time.monotonic() + timeout_s
    while (owner, namespace) not in node.get_node_names_and_namespaces():
        if leaving is not None and leaving():
            return None
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.02)
    return True


def stdin_closed() -> bool:
    """In a child whose stdin nobody reads yet: whether the parent closed it (readable at once: EOF,
    or a line the child will read later — either way the parent spoke)."""
    import select
    try:
        return bool(select.select([sys.stdin], [], [], 0)[0])
    except (OSError, ValueError):
        return True


def wait_until_running(children: list, timeout_s: float = CHILD_START_TIMEOUT_S, stop=None) -> list:
    """Block until every child of ``children`` has beaten once (``is_running()``: this child, not a
    namesake a previous run left on the graph); give up after ``timeout_s`` (seconds, steady clock),
    or at once when ``stop`` (a ``threading.Event``: a signal, the parent gone) is set. The caller
    then waits :data:`CHILD_SETTLE_S` before it subscribes to the states (module docstring). A child
    with a ``poll()`` (the wrench intake, whose deaths a timer of the executor notices, and nothing
    spins yet) is polled meanwhile: a death is said and the child restarted, as it would be later.
    Returns the children that never beat ([] when all did)."""
    deadline = time.monotonic() + timeout_s
    while True:
        for child in children:
            poll = getattr(child, "poll", None)
            if poll is not None and not child.is_running():
                poll()
        missing = [child for child in children if not child.is_running()]
        if not missing or time.monotonic() >= deadline or (stop is not None and stop.is_set()):
            return missing
        time.sleep(0.05)


def enclave_arguments(argv: list[str]) -> list[str]:
    """The ``--enclave`` (``-e``) of the process's ROS arguments, for a child or second participant
    (SROS2: the same identity and permissions as the owner's); [] without one."""
    if "--ros-args" not in argv:
        return []
    ros = argv[argv.index("--ros-args") + 1:]
    for k, token in enumerate(ros[:-1]):
        if token in ("--enclave", "-e"):
            return ["--ros-args", "--enclave", ros[k + 1]]
    return []


def overridden_qos(owner, resolved_topic: str, qos):
    """``qos`` with the owner's ``qos_overrides.<resolved_topic>.subscription.*`` parameters applied
    (declared on ``owner`` here, as rclpy's ``create_subscription(qos_overriding_options=...)`` does)."""
    # rclpy's own helper behind create_subscription(qos_overriding_options=...)
    from rclpy.qos_overriding_options import QoSOverridingOptions, _declare_qos_parameters
    from rclpy.subscription import Subscription

    qos = copy.copy(qos)
    _declare_qos_parameters(Subscription, owner, resolved_topic, qos, QoSOverridingOptions.with_default_policies())
    return qos


def qos_fields(qos) -> dict:
    """A QoS profile as the JSON a child's configuration carries (rclpy's enum values)."""
    return {"history": int(qos.history), "depth": int(qos.depth), "reliability": int(qos.reliability),
            "durability": int(qos.durability)}


def qos_from_fields(fields: dict):
    """The QoS profile of :func:`qos_fields`' dict (in the child)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy(fields["history"]), depth=fields["depth"],
                      reliability=ReliabilityPolicy(fields["reliability"]),
                      durability=DurabilityPolicy(fields["durability"]))


def stop_child(child: subprocess.Popen, timeout: float) -> None:
    """Stop a child that leaves when its stdin closes: close it, wait half of ``timeout`` [s], then
    SIGTERM, wait the other half, then SIGKILL."""
    try:
        child.stdin.close()
    except OSError:
        pass
    try:
        child.wait(timeout=timeout / 2)
    except subprocess.TimeoutExpired:
        child.send_signal(signal.SIGTERM)
        try:
            child.wait(timeout=timeout / 2)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def spin_until_stdin_closes(node, beat=None, beat_period_s: float = 0.1) -> None:
    """In a child: spin ``node`` until the parent closes our stdin (or dies), calling ``beat()`` (the
    child's heartbeat) from the spinning loop at least every ``beat_period_s`` [s, steady clock]
    while it spins (a hung loop stops the beats: the parent tells it from a quiet one), then leave the graph in
    rclpy's order (no spinning, then the node, then the context): the participant says goodbye, so
    its peers drop it at once instead of at the end of its lease, and Fast DDS unlinks its
    shared-memory segment. A leave stuck for LEAVE_TIMEOUT_S ends the process regardless."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    leaving = threading.Event()

    def watch_stdin() -> None:
        sys.stdin.buffer.read()
        leaving.set()
        time.sleep(LEAVE_TIMEOUT_S)
        os._exit(0)

    threading.Thread(target=watch_stdin, daemon=True).start()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    next_beat = time.monotonic()
    try:
        while not leaving.is_set():
            if beat is not None and time.monotonic() >= next_beat:
                beat()
                next_beat = time.monotonic() + beat_period_s
            executor.spin_once(timeout_sec=min(0.05, beat_period_s / 2))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown()
