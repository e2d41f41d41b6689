"""The ROS 2 adapter: message conversion and the feedforward node (the only rclpy users)."""
