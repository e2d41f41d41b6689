"""Names the node's recording and replay agree on (no rclpy here: replay reads them too)."""

from __future__ import annotations

__all__ = ["CYCLE_TICKS", "CYCLE_TICKS_TYPE", "FAILED_CYCLE", "START_PARAMETERS", "WATCHDOG_SENDS",
           "WATCHDOG_SENDS_TYPE"]

# ~/watchdog_sends (recorded only, never published): one std_msgs/Header per output of the state
# watchdog, stamped and logged at the node time it was sent; replay stamps that output with it.
WATCHDOG_SENDS = "watchdog_sends"
WATCHDOG_SENDS_TYPE = "std_msgs/msg/Header"
# ~/cycle_ticks (recorded only, with trigger: timer): one std_msgs/Header per timer cycle, logged at
# its node time after the cycle (after the wrenches it took); replay runs its cycles there.
CYCLE_TICKS = "cycle_ticks"
CYCLE_TICKS_TYPE = "std_msgs/msg/Header"
# Recorded with the run-time parameters at start (read-only ones): what replay must know of the run.
START_PARAMETERS = ("trigger", "rate_hz")
# ~/stop_events (std_msgs/String): the reason the node left the motors at zero; a failed cycle's
# begins with this (then the node sent that zero instead of the cycle's command, and so does replay).
FAILED_CYCLE = "cycle failed"
