"""Take a subscription's serialised messages through rcl itself, with the GIL released.

Why: rclpy's executor takes a ``raw`` subscription's message with ``rcl_take_serialized_message``
and then copies it into a Python ``bytes``, both while holding the GIL (rclpy's
``src/rclpy/subscription.cpp``). For a 6.5 MB JointTrajectory that held every other thread of
the process, the cycle included, for 3 ms even with the heap kept resident (10 ms without;
doc/safety.md). Here the same rcl calls are made through ``ctypes``, which releases the GIL for the
duration of each foreign call: ``rcl_wait`` on a wait set of one subscription, then
``rcl_take_serialized_message`` into a buffer that is kept between messages, then one
``memmove`` into a fresh numpy buffer that is handed on. Only the Python around those calls
holds the GIL (microseconds, independent of the message's size).

The subscription is still created by rclpy (so names, remaps, QoS overrides, the graph and
``ros2 topic info`` see an ordinary subscription); it is put in a callback group that no
executor may run (:class:`TakenElsewhere`), so rclpy never takes from it, and its handle is held
(``with handle:``) while this takes, so rclpy cannot destroy it meanwhile.

C structures, from the Jazzy headers (rcl/wait.h, rmw/types.h, rcutils/allocator.h,
rcutils/types/uint8_array.h): a wait set is 13 pointer-sized fields, only ever passed by address;
the serialised message is ``rcutils_uint8_array_t`` {buffer, length, capacity, allocator}; the
message info begins with source and received timestamps [ns] and the publication and reception
sequence numbers, the fields rclpy's ``take_message`` returns in its info dict.
"""

from __future__ import annotations

import ctypes
from typing import Callable

import numpy as np
from rclpy.callback_groups import CallbackGroup
from rclpy.subscription import Subscription

__all__ = ["SerializedTake", "TakenElsewhere", "load_error"]

_RET_OK, _RET_TIMEOUT, _RET_TAKE_FAILED = 0, 2, 401  # rcl/types.h: RCL_RET_OK, RCL_RET_TIMEOUT, RCL_RET_SUBSCRIPTION_TAKE_FAILED
_SEQUENCE_UNSUPPORTED = 2**64 - 1  # rmw/types.h: RMW_MESSAGE_INFO_SEQUENCE_NUMBER_UNSUPPORTED; rclpy gives None


class _Allocator(ctypes.Structure):
    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p), ("reallocate", ctypes.c_void_p),
                ("zero_allocate", ctypes.c_void_p), ("state", ctypes.c_void_p)]


class _SerializedMessage(ctypes.Structure):  # rcutils_uint8_array_t
    _fields_ = [("buffer", ctypes.c_void_p), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Allocator)]


class _Gid(ctypes.Structure):  # rmw_gid_t
    _fields_ = [("implementation_identifier", ctypes.c_char_p), ("data", ctypes.c_uint8 * 16)]


class _MessageInfo(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [("source_timestamp", ctypes.c_int64), ("received_timestamp", ctypes.c_int64),
                ("publication_sequence_number", ctypes.c_uint64), ("reception_sequence_number", ctypes.c_uint64),
                ("publisher_gid", _Gid), ("from_intra_process", ctypes.c_bool),
                ("_reserve", ctypes.c_uint8 * 64)]  # room, should a later rmw add fields


class _WaitSet(ctypes.Structure):  # rcl_wait_set_t: 6 × (array, size) + impl
    _fields_ = [("fields", ctypes.c_void_p * 13)]


class _ErrorString(ctypes.Structure):  # rcutils_error_string_t
    _fields_ = [("text", ctypes.c_char * 1024)]


class _Rcl:
    """The few rcl/rcutils functions used here, from the libraries rclpy has already loaded."""

    def __init__(self) -> None:
        rcl, rcutils = ctypes.CDLL("librcl.so"), ctypes.CDLL("librcutils.so")
        p = ctypes.c_void_p
        self.default_allocator = rcutils.rcutils_get_default_allocator
        self.default_allocator.restype, self.default_allocator.argtypes = _Allocator, []
        self.array_init = rcutils.rcutils_uint8_array_init
        self.array_init.restype = ctypes.c_int
        self.array_init.argtypes = [ctypes.POINTER(_SerializedMessage), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
        self.array_fini = rcutils.rcutils_uint8_array_fini
        self.array_fini.restype, self.array_fini.argtypes = ctypes.c_int, [ctypes.POINTER(_SerializedMessage)]
        self.error_string = rcutils.rcutils_get_error_string
        self.error_string.restype, self.error_string.argtypes = _ErrorString, []
        self.reset_error = rcutils.rcutils_reset_error
        self.reset_error.restype, self.reset_error.argtypes = None, []
        self.wait_set_init = rcl.rcl_wait_set_init
        self.wait_set_init.restype = ctypes.c_int
        self.wait_set_init.argtypes = [ctypes.POINTER(_WaitSet)] + [ctypes.c_size_t] * 6 + [p, _Allocator]
        self.wait_set_fini = rcl.rcl_wait_set_fini
        self.wait_set_fini.restype, self.wait_set_fini.argtypes = ctypes.c_int, [ctypes.POINTER(_WaitSet)]
        self.wait_set_clear = rcl.rcl_wait_set_clear
        self.wait_set_clear.restype, self.wait_set_clear.argtypes = ctypes.c_int, [ctypes.POINTER(_WaitSet)]
        self.wait_set_add = rcl.rcl_wait_set_add_subscription
        self.wait_set_add.restype = ctypes.c_int
        self.wait_set_add.argtypes = [ctypes.POINTER(_WaitSet), p, p]
        self.wait = rcl.rcl_wait
        self.wait.restype, self.wait.argtypes = ctypes.c_int, [ctypes.POINTER(_WaitSet), ctypes.c_int64]
        self.take = rcl.rcl_take_serialized_message
        self.take.restype = ctypes.c_int
        self.take.argtypes = [p, ctypes.POINTER(_SerializedMessage), ctypes.POINTER(_MessageInfo), p]

    def failure(self, call: str, ret: int) -> RuntimeError:
        text = self.error_string().text.decode(errors="replace")
        self.reset_error()
        return RuntimeError(f"{call} returned {ret}: {text}")


_rcl: _Rcl | None = None
_load_error: str | None = None


def load_error() -> str | None:
    """None when rcl can be called here, else why not (then take through rclpy's executor)."""
    global _rcl, _load_error
    if _rcl is None and _load_error is None:
        try:
            _rcl = _Rcl()
        except (OSError, AttributeError) as exc:
            _load_error = f"{type(exc).__name__}: {exc}"
    return _load_error


class TakenElsewhere(CallbackGroup):
    """A callback group that no executor may run: its subscriptions are taken by :class:`SerializedTake`."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class SerializedTake:
    """Wait for and take one subscription's messages with the GIL released (module docstring).

    Use from one thread: :meth:`run` until ``keep_going()`` is False; then :meth:`close`.
    """

    def __init__(self, subscription: Subscription, context_pointer: int, initial_capacity: int = 1 << 16) -> None:
        if load_error():
            raise RuntimeError(f"rcl not callable through ctypes: {load_error()}")
        self._sub = subscription
        self._allocator = _rcl.default_allocator()
        self._message = _SerializedMessage()
        ret = _rcl.array_init(ctypes.byref(self._message), initial_capacity, ctypes.byref(self._allocator))
        if ret != _RET_OK:
            raise _rcl.failure("rcutils_uint8_array_init", ret)
        self._info = _MessageInfo()
        self._wait_set = _WaitSet()
        ret = _rcl.wait_set_init(ctypes.byref(self._wait_set), 1, 0, 0, 0, 0, 0, context_pointer, self._allocator)
        if ret != _RET_OK:
            _rcl.array_fini(ctypes.byref(self._message))
            raise _rcl.failure("rcl_wait_set_init", ret)
        self._open = True

    def run(self, callback: Callable[[memoryview, dict], None], keep_going: Callable[[], bool],
            poll_s: float = 0.1) -> None:
        """Call ``callback(bytes_view, info)`` for each message until ``keep_going()`` is False
        (checked every ``poll_s`` [s] at most). ``info`` has rclpy's keys: source_timestamp,
        received_timestamp [ns], publication_sequence_number, reception_sequence_number."""
        with self._sub.handle:  # rclpy cannot destroy the subscription while it is taken from
            pointer = self._sub.handle.pointer
            while keep_going():
                if self._wait(pointer, int(poll_s * 1e9)):
                    while keep_going():
                        taken = self._take(pointer)
                        if taken is None:
                            break
                        callback(*taken)

    def _wait(self, pointer: int, timeout_ns: int) -> bool:
        ws = ctypes.byref(self._wait_set)
        for call, ret in (("rcl_wait_set_clear", _rcl.wait_set_clear(ws)),
                          ("rcl_wait_set_add_subscription", _rcl.wait_set_add(ws, pointer, None))):
            if ret != _RET_OK:
                raise _rcl.failure(call, ret)
        ret = _rcl.wait(ws, timeout_ns)  # GIL released while waiting
        if ret == _RET_TIMEOUT:
            return False
        if ret != _RET_OK:
            raise _rcl.failure("rcl_wait", ret)
        return True

    def _take(self, pointer: int) -> tuple[memoryview, dict] | None:
        ret = _rcl.take(pointer, ctypes.byref(self._message), ctypes.byref(self._info), None)  # GIL released
        if ret == _RET_TAKE_FAILED:
            _rcl.reset_error()
            return None
        if ret != _RET_OK:
            raise _rcl.failure("rcl_take_serialized_message", ret)
        size = self._message.buffer_length
        out = np.empty(size, dtype=np.uint8)  # a fresh buffer: the receiver may keep it
        ctypes.memmove(out.ctypes.data, self._message.buffer, size)  # GIL released while copying
        info = self._info
        sequence = {key: None if value == _SEQUENCE_UNSUPPORTED else value for key, value in (
            ("publication_sequence_number", info.publication_sequence_number),
            ("reception_sequence_number", info.reception_sequence_number))}
        return memoryview(out), {"source_timestamp": info.source_timestamp,
                                 "received_timestamp": info.received_timestamp, **sequence}

    def close(self) -> None:
        """Free the wait set and the buffer (after :meth:`run` has returned). Idempotent."""
        if self._open:
            self._open = False
            _rcl.wait_set_fini(ctypes.byref(self._wait_set))
            _rcl.array_fini(ctypes.byref(self._message))
