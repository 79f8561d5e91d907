"""The CANopen side without ROS: CiA 301/402 protocol, device files, SDO boot, bus, the
master and the simulated drives. See docs/architecture.md."""
