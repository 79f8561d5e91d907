"""What the ROS nodes share: QoS profiles, parameters, message conversions, the runner.
See docs/architecture.md."""
