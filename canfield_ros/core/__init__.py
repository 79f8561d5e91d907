"""Pure cores (numpy only, no ROS): kinematics, workspaces, planning, tracking, setpoint
stream, stall logic, validators. See docs/architecture.md."""
