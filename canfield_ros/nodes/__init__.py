"""The ROS nodes: controller, can_bridge (managed), fault_monitor, drive_sim; one Node
subclass and a main() per module. See docs/architecture.md."""
