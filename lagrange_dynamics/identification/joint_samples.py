"""Recorded joint states as arrays per arm, for identification (``lagrange-calibrate``,
``lagrange-identify``): one reader, the header stamps as time (the receive times where those are
zero). No rclpy: bags are read through :mod:`lagrange_dynamics.codecs`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lagrange_dynamics.codecs.joint_state_cdr import DecodedStates, decode_joint_states

__all__ = ["ArmSamples", "arm_samples", "read_joint_states"]


def read_joint_states(source, topic: str, progress=None) -> DecodedStates:
    """Every JointState of ``topic`` in ``source`` (a :class:`~lagrange_dynamics.codecs.bag.BagSource`),
    decoded in bulk; zero stamps replaced by the log times, which are kept in ``log_ns`` (one per row).
    ``progress``: called with each message count read so far (a progress bar), or None."""
    raws, log_ns = [], []
    for k, (_, t, raw) in enumerate(source.messages([topic])):
        raws.append(raw)
        log_ns.append(t)
        if progress is not None and k % 10_000 == 0:
            progress(k)
    decoded = decode_joint_states(raws)
    log_ns = np.asarray(log_ns, dtype=np.int64)
    for group in decoded.groups:
        zero = group.stamp_ns == 0
        group.stamp_ns[zero] = log_ns[group.rows[zero]]
    decoded.log_ns = log_ns
    return decoded


@dataclass
class ArmSamples:
    """One arm's samples in time order: t (N,) [s] the header stamps, ``log_t`` (N,) [s] the log times
    (where the batch has them, else the stamps); q, effort (N, n), effort width 0 where it was not
    required; qd (N, n) or None where the messages carry no velocities; ``no_effort``: messages
    naming the joints without efforts;
    ``non_finite``: messages dropped for a NaN or inf in these joints' values, and ``first_non_finite``
    says the first of them (its time, joint and field), or ""."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray | None
    effort: np.ndarray
    no_effort: int
    non_finite: int = 0
    first_non_finite: str = ""
    log_t: np.ndarray | None = None


def arm_samples(decoded: DecodedStates, names: tuple[str, ...], require_effort: bool = True) -> ArmSamples:
    """The samples of the messages that name all of ``names`` and carry efforts (or, with
    ``require_effort`` False, whose torques come from elsewhere: any; the effort width is then 0)."""
    times, logs, q, qd, effort, no_effort, with_velocity = [], [], [], [], [], 0, True
    log_ns = decoded.log_ns
    for group in decoded.groups:
        if not set(names) <= set(group.names):
            continue
        columns = [group.names.index(name) for name in names]
        if require_effort and group.effort.shape[1] == 0:
            no_effort += len(group.rows)
            continue
        times.append(group.stamp_ns)
        logs.append(group.stamp_ns if log_ns is None else log_ns[group.rows])
        q.append(group.position[:, columns])
        effort.append(group.effort[:, columns] if require_effort else np.zeros((len(group.rows), 0)))
        if group.velocity.shape[1]:
            qd.append(group.velocity[:, columns])
        else:
            with_velocity = False
    n = len(names)
    if not times:
        return ArmSamples(np.zeros(0), np.zeros((0, n)), None, np.zeros((0, n if require_effort else 0)), no_effort,
                          log_t=np.zeros(0))
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    t, position, effort = t[order], np.concatenate(q)[order], np.concatenate(effort)[order]
    log_t = np.concatenate(logs)[order] * 1e-9
    velocity = np.concatenate(qd)[order] if with_velocity else None
    fields = {"position": position, "effort": effort} | ({"velocity": velocity} if velocity is not None else {})
    bad = np.zeros(t.size, bool)
    for values in fields.values():
        bad |= ~np.isfinite(values).all(axis=1)
    if not bad.any():
        return ArmSamples(t * 1e-9, position, velocity, effort, no_effort, log_t=log_t)
    row = int(np.argmax(bad))  # the first bad message: which joint, which field
    field, values = next((f, v) for f, v in fields.items() if not np.isfinite(v[row]).all())
    joint = names[int(np.argmax(~np.isfinite(values[row])))]
    first = f"{field} of {joint} = {values[row][names.index(joint)]} at stamp {t[row] * 1e-9:.6f} s"
    keep = ~bad
    return ArmSamples(t[keep] * 1e-9, position[keep], None if velocity is None else velocity[keep], effort[keep],
                      no_effort, int(bad.sum()), first, log_t[keep])
