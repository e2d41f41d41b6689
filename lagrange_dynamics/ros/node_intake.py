"""The feedforward node's trajectory intake: serialised trajectories from the intake child to a
worker thread, validated off the cycle's lock, activated under it, and recorded then.

A part of :class:`~lagrange_dynamics.ros.node.FeedforwardNode` (a mixin: the node sets the
attributes in its ``__init__``), split out of ``node.py`` along this seam.
"""

from __future__ import annotations

import queue

from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import JointTrajectory

from lagrange_dynamics.errors import SetpointLimitError, StateError
from lagrange_dynamics.feedforward.controller import Level
from lagrange_dynamics.feedforward.messages import activate_trajectory, apply_intake, prepare_trajectory, \
    trajectory_fields
from lagrange_dynamics import realtime
from lagrange_dynamics.codecs.trajectory_cdr import decode_trajectory, trajectory_bytes
from lagrange_dynamics.ros.intake_process import IntakeProcess
from lagrange_dynamics.ros.node_recording import DROPPED_SUFFIX

__all__ = ["SMALL_TRAJECTORY_BYTES", "TrajectoryIntake"]

SMALL_TRAJECTORY_BYTES = 2048  # up to here rclpy's decoder is faster than the numpy one (1–3 points of 12 joints)


class TrajectoryIntake:
    """Trajectory intake (mixin of FeedforwardNode)."""

    def _bound_intake(self) -> None:
        """Bound the intake child's messages to what ``max_trajectory_points`` points of this device's
        joints can take (``trajectory_bytes``): a longer one is refused, named, and never read here."""
        if not isinstance(self.trajectory_sub, IntakeProcess):
            return  # taken in this process (take_in_child=False)
        points, joints = self.settings.max_trajectory_points, self.device.n
        self.trajectory_sub.limit_messages(trajectory_bytes(points, joints), lambda length, bound: self._reject(
            "joint_trajectory", f"{length} bytes, more than the {bound} bytes that max_trajectory_points "
                                f"({points}) points of {joints} joints can take: not taken"))

    def _on_trajectory(self, raw: bytes | memoryview, info: dict | None = None) -> None:
        """Hand the serialised trajectory to the worker thread (the cycle never waits for intake)."""
        try:
            self._trajectories.put_nowait((raw, info or {}))
        except queue.Full:
            self._reject("joint_trajectory", f"{self._trajectories.maxsize} trajectories already waiting: dropped")
            if self.recorder is not None:  # kept in the log; not applied, by the node nor by replay
                self._record_input(self.trajectory_sub, "trajectory_msgs/msg/JointTrajectory", raw, info or {},
                                   self._now_ns(), suffix=DROPPED_SUFFIX)

    def _trajectory_worker(self) -> None:
        realtime.mark_auxiliary("traj_worker")  # the cycle's priority under thread_priority (no inversion through the GIL)
        while True:
            item = self._trajectories.get()
            if item is None:
                return
            raw, info = item
            decided = None
            try:
                decided = self._take_trajectory(raw)
            except SetpointLimitError as exc:  # a point or segment outside the limits: protects the motors
                self._reject("joint_trajectory", str(exc), Level.ERROR)
            except StateError as exc:
                self._reject("joint_trajectory", str(exc))
            except Exception as exc:  # noqa: BLE001 - the worker must live on
                self.internal_errors += 1
                self._reject("joint_trajectory", f"cannot decode: {type(exc).__name__}: {exc}")
            if self.recorder is not None:  # when it became active or was refused: where replay takes it
                self._record_input(self.trajectory_sub, "trajectory_msgs/msg/JointTrajectory", raw, info,
                                   decided if decided is not None else self._now_ns())

    def _take_trajectory(self, raw: bytes | memoryview) -> int:
        """Decode, validate and activate one serialised trajectory; returns the node time it became
        active. Raises StateError (naming what is wrong) when it is refused."""
        limit = self.settings.max_trajectory_points
        fields = None if len(raw) <= SMALL_TRAJECTORY_BYTES else decode_trajectory(raw, limit)
        if fields is None:  # small (a streaming setpoint: 46 µs against 171 µs with numpy), or not for numpy
            fields = trajectory_fields(deserialize_message(bytes(raw), JointTrajectory), limit)
        # Validate and build the polynomials without the lock (60 ms for 20,000 points here): the rules
        # they need (model, arms, limits) change only by a parameter set, checked below; the cycle
        # waits only for the activation itself, which reads the time and the measured state.
        controller = self.controller
        while True:
            with self.lock:  # the bounds it is validated against: never read while a parameter set changes them
                generation = controller.policy.bounds_generation
            prepared = prepare_trajectory(fields, controller.setpoints, controller.policy)
            with self.lock:
                if controller.policy.bounds_generation != generation:
                    continue  # the limits changed meanwhile: validate again against the new ones
                now = self._now_ns()
                intake = activate_trajectory(prepared, controller.setpoints, now, controller.measured,
                                             controller.policy)  # may refuse (ended; lead segment)
                replaced = {id(a): a for arm, a in controller.setpoints.active_trajectories().items()
                            if arm in intake.arms}.values()
                self.setpoints_superseded += sum(a.received_ns > self._last_cycle_ns for a in replaced)
                measured = controller.measured
                apply_intake(intake, controller.setpoints, measured[0] if measured else None, now)
                return now
