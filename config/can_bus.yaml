# The CAN bus shared by can_bridge and drive_sim (ROS 2 parameter file).
# A wildcard section on purpose: a later `-p can_interface:=socketcan` on the command line
# or a launch argument overrides it (a node's own section would take precedence).
/**:
  ros__parameters:
    can_interface: virtual      # socketcan | virtual | udp_multicast (read-only)
    can_channel: canfield       # vcan0/can0 for socketcan; any name or an IPv4 multicast group
    can_bitrate: 1000000        # [bit/s]; SocketCAN bit rates are set with `ip link`
