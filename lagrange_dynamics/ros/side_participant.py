"""Subscriptions on a DDS participant of their own, spun on a thread of their own.

Why: Fast DDS hands all of a participant's incoming user data to the same receive path. A
20,000-point JointTrajectory is a 6.5 MB sample; while the node's participant took it in, the
1 kHz joint states queued behind it and the cycle fell 6–9 ms behind the state stream (measured
on the 2-core development machine, doc/safety.md). Large, rare inputs therefore come in on a
second participant (an rclpy ``Context`` of its own), beside the states rather than in front
of them. A ``raw`` subscription is taken in a child process of the node's own
(:mod:`.intake_process`) and its bytes come through a pipe, read with the GIL released: rclpy's own
take copies the sample while holding the GIL, which held the cycle up 3 ms per 6.5 MB
(``benchmarks/take_pause.py``). No C structure is declared by hand in this process. With
``take_in_child=False`` the side executor takes it as usual, from heap kept resident
(:func:`lagrange_dynamics.realtime.reserve_heap`).

The side node is named ``<owner>_<suffix>`` in the owner's namespace. It takes no ROS arguments
but the process's ``--enclave`` (SROS2; so a ``__node:=`` remap cannot give it the owner's name): topics are resolved on the
owner, with the owner's remaps, and QoS overrides (``qos_overrides.<topic>.subscription.*``)
are declared as parameters of the owner, as if the owner had subscribed itself.

Create it in the owner's constructor, before real-time options are applied: its DDS threads and
its spinning thread start here; the DDS threads (native, they never run Python) are registered to
stay at normal scheduling, the spinner (a Python thread) runs at the cycle's priority under
``thread_priority`` (:mod:`lagrange_dynamics.realtime`: no priority inversion through the GIL);
:meth:`subscribe` adds the subscription (and, for a raw one, the child and its reading thread) later.
"""

from __future__ import annotations

import inspect
import sys
import threading
from typing import Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription

from lagrange_dynamics.ros.child_node import enclave_arguments as _enclave_arguments, overridden_qos
from lagrange_dynamics.ros.intake_process import IntakeProcess
from lagrange_dynamics.realtime import mark_auxiliary, register_auxiliary, reserve_heap, thread_ids

__all__ = ["SideParticipant"]


class SideParticipant:
    """A second participant for ``owner``'s large inputs (see the module docstring)."""

    def __init__(self, owner: Node, suffix: str, reserve_bytes: int = 0, take_in_child: bool = True,
                 context: Context | None = None) -> None:
        """Args:
            reserve_bytes: heap to keep resident for large copies in this process
                (:func:`lagrange_dynamics.realtime.reserve_heap`); 0 for none.
            take_in_child: take the first ``raw`` subscription in a child process (:mod:`.intake_process`);
                False: rclpy's executor takes it here.
            context: an initialised rclpy Context to put the side node in, owned (and shut down) by the
                caller — several nodes of one process share a participant so (a test session); None:
                a context of its own, shut down by :meth:`close`. Fast DDS destroys a participant
                with the last node of its context, and that teardown is where rcl crashed, rarely,
                in test sessions that made and destroyed hundreds (doc/ecosystem_notes.md).
        """
        self._owner = owner
        self._suffix = suffix
        self._reserve_bytes = reserve_bytes
        self.reserve_refused: str | None = None
        self._take_in_child = take_in_child
        #: the child process taking the raw subscription, once :meth:`subscribe` made it
        self.intake: IntakeProcess | None = None
        before = thread_ids()
        self._owns_context = context is None
        self.context = Context() if context is None else context
        if self._owns_context:
            rclpy.init(args=_enclave_arguments(sys.argv), context=self.context,
                       signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"{owner.get_name()}_{suffix}", namespace=owner.get_namespace(),
                                      context=self.context, use_global_arguments=False,
                                      start_parameter_services=False, enable_rosout=False)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        reserved = threading.Event()
        self._stopping = threading.Event()  # close(): the spinner stops before the node and context go
        self._thread = threading.Thread(target=self._spin, args=(reserved,), name=f"{suffix}_spin", daemon=True)
        self._thread.start()
        reserved.wait(timeout=10.0)  # so that the owner can report a refusal (reserve_refused)
        register_auxiliary(thread_ids() - before)  # this participant's middleware threads (the spinner: mark_auxiliary)

    def _spin(self, reserved: threading.Event) -> None:
        mark_auxiliary(f"{self._suffix[:10]}_spin")
        if self._reserve_bytes:  # the thread that makes the large allocations (the take's, else this one)
            self.reserve_refused = reserve_heap(self._reserve_bytes)
        reserved.set()
        try:
            while self.context.ok() and not self._stopping.is_set():
                self._executor.spin_once(timeout_sec=0.05)
        except (ExternalShutdownException, rclpy.executors.ShutdownException):
            pass

    def subscribe(self, msg_type, topic: str, callback: Callable, qos: QoSProfile, *, raw: bool = False) -> Subscription:
        """Subscribe to ``topic`` as the owner names it (``~/x`` is the owner's private topic).

        The QoS may be overridden by the owner's ``qos_overrides.<topic>.subscription.*`` parameters.
        The first ``raw`` subscription is taken in a child process (module docstring; its
        :class:`~.intake_process.IntakeProcess` is returned, with ``topic_name`` as a subscription
        has it); its callback, as rclpy's, gets the serialised message (here a ``memoryview``) and,
        if it takes two arguments, the message info dict, on the intake's reading thread."""
        resolved = self._owner.resolve_topic_name(topic)
        qos = overridden_qos(self._owner, resolved, qos)
        if not raw or not self._take_in_child or self.intake is not None:
            return self.node.create_subscription(msg_type, resolved, callback, qos, raw=raw)
        with_info = len(inspect.signature(callback).parameters) >= 2
        deliver = callback if with_info else (lambda message, info: callback(message))
        type_name = f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"
        self.intake = IntakeProcess(f"{self._owner.get_name()}_{self._suffix}_take", self._owner.get_namespace(),
                                    type_name, resolved, {"history": int(qos.history), "depth": int(qos.depth),
                                                          "reliability": int(qos.reliability),
                                                          "durability": int(qos.durability)},
                                    deliver, self._owner.get_logger(), _enclave_arguments(sys.argv))
        return self.intake

    def close(self) -> None:
        """Stop spinning and leave the DDS graph. Idempotent."""
        if self.intake is not None:
            self.intake.close()
        if self._thread.is_alive():
            # rclpy's order: no thread spinning the node, then the node, then its context (destroying a
            # node after its context's shutdown crashed rcl's node teardown, 3 times in 11 suite runs)
            self._stopping.set()
            self._thread.join(timeout=2.0)
            self._executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            if self._owns_context:
                rclpy.try_shutdown(context=self.context)
