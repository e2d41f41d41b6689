# Parameters of lagrange_feedforward_node, every one of them (doc/nodes.md has the same as a table):
#   ros2 run lagrange_dynamics lagrange_feedforward_node --ros-args --params-file config/feedforward.yaml
# Doubles must be written with a decimal point. Read-only parameters need a restart; a bad value at
# start-up makes the node exit 2 naming it, a bad value at run time is refused with the reason.
feedforward:
  ros__parameters:
    # --- the model (read-only) -------------------------------------------------------------------
    # Device model: YAML (doc/model.md) or .urdf; unset = the installed config/master_arm.yaml.
    # model_file: /path/to/master_arm.yaml
    # URDF text, as robot_state_publisher publishes it; used instead of model_file when set
    # (with launch: parameters=[{'robot_description': urdf_text}]).
    robot_description: ""
    # With robot_description empty: wait at start-up for the URDF on this topic (std_msgs/String,
    # transient local, as robot_state_publisher and controller_manager use it), at most
    # robot_description_timeout [s]. Empty = use model_file.
    robot_description_topic: ""
    robot_description_timeout: 10.0
    # With a URDF: one entry per arm (unset: the URDF's single chain), e.g.
    # arm_names: [left, right]
    # arm_base_links: [world, world]
    # arm_tip_links: [left_link_6, right_link_6]
    # With a URDF: gravity in its root frame [m/s²].
    gravity: [0.0, 0.0, -9.81]
    # With a URDF: movable joints off the arms' chains (a gripper's other finger, a tool joint) are
    # locked and merged into the body they hang from, at 0 or at the position given here [rad | m].
    # locked_joints: ["right_finger_joint:0.015"]

    # --- the cycle ---------------------------------------------------------------------------------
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
    # An arm without a usable joint state for this long gets zero torque; no arm: zero torques
    # once, then silence until a fresh state [s]. Each arm's freshness is its own (one
    # joint_state_broadcaster per arm is fine).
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

    # --- the hand controller (doc/hand_controller.md) -----------------------------------------------
    # "feedforward": the model torque of the setpoints (a robot following a planner).
    # "compensation": a hand controller; every arm's weight (and, with their gains, friction,
    # Coriolis forces, inertia) compensated from the measured state alone; no setpoints needed.
    mode: feedforward
    # Compensation gains in [0, 1]. Gravity is exact and safe; friction and inertia feed measured,
    # differentiated signals back as torque: raise them with care (noise, stability).
    compensation_gravity: 1.0
    compensation_friction: 0.0
    compensation_coriolis: 0.0
    compensation_inertia: 0.0
    # The Coulomb term ramps over ±friction_band [rad/s | m/s] instead of switching sign.
    friction_band: 0.01
    # Cut-off of the causal filtered derivative that estimates the acceleration from q̇ [Hz].
    acceleration_cutoff_hz: 20.0
    # Force feedback: ~/<arm>/wrench (geometry_msgs/WrenchStamped, frame_id = the arm's base or tool
    # frame) adds J(q)^T w, scaled; older than wrench_timeout [s] it is dropped (WARN); larger than
    # max_wrench_force [N] / max_wrench_torque [N m] it is refused. In both modes.
    wrench_timeout: 0.1
    force_feedback_scale: 1.0
    max_wrench_force: 50.0
    max_wrench_torque: 5.0
    # ~/<arm>/tool_pose (geometry_msgs/PoseStamped, in the arm's base frame) at this rate; 0 = off.
    # Read-only.
    tool_pose_rate_hz: 0.0

    # --- real time (read-only) ---------------------------------------------------------------------
    # 0 = normal scheduling, 1-99 = SCHED_FIFO for every thread of the node; cores to run on
    # (unset = any), e.g. cpu_affinity: [1]; mlockall. Where the OS refuses, one WARN and the node
    # runs on (doc/safety.md says how to allow them).
    thread_priority: 0
    # cpu_affinity: [1]
    lock_memory: false

    # --- outputs (read-only) -----------------------------------------------------------------------
    # Joint order of ~/effort_commands: the ForwardCommandController's `joints`. Unset = model
    # order (left_joint_1..6, right_joint_1..6).
    # command_joints: [left_joint_1, left_joint_2, left_joint_3, left_joint_4, left_joint_5, left_joint_6]
    # Also publish ~/left/effort_commands and ~/right/effort_commands (one controller per arm).
    per_arm_commands: false
    diagnostics_period: 1.0

    # --- recording (read-only) ---------------------------------------------------------------------
    # Empty = off. A .mcap path: one MCAP file. Any other path (a directory, or ending in /): a
    # rosbag2 bag directory as `ros2 bag record -o` writes it (metadata.yaml + <name>_<k>.mcap).
    # Nothing existing is overwritten (a free name <stem>_<k> is taken, and the log says so).
    record_path: ""
    # Start a new file after this many MB / seconds (0 = never).
    record_split_mb: 0.0
    record_split_s: 0.0
