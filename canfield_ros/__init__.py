"""canfield_ros: kinematics, control and CAN drive bridge for the Canfield joint."""
