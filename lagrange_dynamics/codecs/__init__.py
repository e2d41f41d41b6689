"""Serialised ROS 2 messages and bags, without rclpy: the layer that ``ros/``, ``recording/``,
``replay/`` and ``cli/`` share.

* :mod:`.trajectory_cdr`: JointTrajectory CDR → numpy arrays (the node's intake, off the cycle).
* :mod:`.joint_state_cdr`: JointState CDR in bulk, decode and encode (replay, the demo, calibration).
* :mod:`.canonical_cdr`: rosbags-readable bytes for messages rclpy pads (what the recorder writes).
* :mod:`.bag`: rosbag2 directories, ``.mcap`` and ``.db3`` read through rosbags, streamed.
"""
