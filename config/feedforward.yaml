# Parameters of lagrange_feedforward_node (ros2 run lagrange_dynamics lagrange_feedforward_node --ros-args
# --params-file config/feedforward.yaml). Doubles must be written with a decimal point.
feedforward:
  ros__parameters:
    # Device model YAML; unset = the installed config/master_arm.yaml. Read-only.
    # model_file: /path/to/master_arm.yaml
    # What starts a cycle: "joint_states" (compute on each measured state: lowest latency) or
    # "timer" (at rate_hz, on the latest measured state). Read-only.
    trigger: joint_states
    rate_hz: 1000.0
    # "setpoint": P = M(q_d) qdd_d + U(q_d, qd_d)   (the torque the planned motion needs)
    # "measured": P = M(q) qdd_d + U(q, qd)         (the same at the measured state)
    state_source: setpoint
    # A streaming setpoint older than this gives way to gravity compensation U(q, 0) [s].
    # (A multi-point trajectory runs to its end, then its last point is held.)
    setpoint_timeout: 0.1
    # No joint_states for this long: zero torques once, then silence until a fresh one [s].
    state_timeout: 0.05
    # Factor on every command before clamping to the model's effort_limit, in [0, 2].
    torque_scale: 1.0
    # States and setpoints outside the model's position/velocity/acceleration limits, widened by
    # this fraction (of the position range, of the bound), are rejected as bad input, in [0, 1].
    limit_margin: 0.05
    # Refuse joint_states whose header.stamp is on the node's clock and older than state_timeout.
    # false for drivers whose clock is not the node's.
    check_state_stamps: true
    # Trajectories with more points are refused. Read-only.
    max_trajectory_points: 50000
    # Real-time options (read-only): 0 = normal scheduling, 1-99 = SCHED_FIFO for every thread of
    # the node; cores to run on (unset = any), e.g. cpu_affinity: [1]; mlockall. Where the OS
    # refuses, one WARN and the node runs on (README "Safety behaviour" says how to allow them).
    thread_priority: 0
    lock_memory: false
    # Joint order of ~/effort_commands: the ForwardCommandController's `joints`. Unset = model
    # order (left_joint_1..6, right_joint_1..6). Read-only.
    # command_joints: [left_joint_1, left_joint_2, left_joint_3, left_joint_4, left_joint_5, left_joint_6]
    # Also publish ~/left/effort_commands and ~/right/effort_commands (one controller per arm).
    per_arm_commands: false
    diagnostics_period: 1.0
