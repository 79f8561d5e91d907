# CANopen drives of the three base motors, shared by can_bridge and drive_sim
# (ROS parameter file). Lists are per motor, in the order motor 1, 2, 3 (θ1, θ2, θ3).
# Counts ↔ base angle θ_i (docs/kinematics-conventions.md, radians):
#   θ = zero_offset + direction · 2π · counts / (counts_per_rev · gear_ratio)
/**:
  ros__parameters:
    node_ids: [1, 2, 3]                   # CANopen node id of each drive (1..127)
    joint_names: [theta1, theta2, theta3]
    counts_per_rev: [1048576, 1048576, 1048576]  # encoder counts per motor revolution (20 bit)
    gear_ratio: [100.0, 100.0, 100.0]     # motor revolutions per joint revolution
    direction: [1, 1, 1]                  # +1: counts increase with θ, -1: decrease
    zero_offset: [0.0, 0.0, 0.0]          # θ at count 0 [rad]
    rated_torque: [2.0, 2.0, 2.0]         # torque for 1000 per mille (0x6077) [N·m]
    master_node_id: 127                   # node id of the bridge's heartbeat (0x700 + id)
    heartbeat_period_ms: 100              # drives' producer heartbeat time, 0x1017 [ms]
    master_heartbeat_period_ms: 100       # bridge's heartbeat period [ms]
    master_heartbeat_timeout_ms: 1000     # drives' consumer heartbeat time, 0x1016 [ms]; 10 master periods, so a
                                          # Python master stalled by a loaded machine is not taken for dead
    following_error_window: 0.1           # drives' following error window, 0x6065 [rad]
    following_error_timeout_ms: 100       # drives' following error time-out, 0x6066 [ms]
    # The bridge writes the four values above into every drive at boot, over SDO (see the
    # README, "Connecting real drives").
    device_files: ["", "", ""]            # EDS or DCF of each drive; "" = built-in simulated drive
    expected_vendor_id: [-1, -1, -1]      # 0x1018 sub 1 checked at boot: -1 = from the file, 0 = not checked
    expected_product_code: [-1, -1, -1]   # 0x1018 sub 2, likewise
    expected_revision: [-1, -1, -1]       # 0x1018 sub 3, likewise
    extra_sdo_writes: ["", "", ""]        # vendor writes after the bridge's own, e.g. "0x2000:0=1500 0x2001=200"
    # CiA 402 homing (service can_bridge/home_drives) for incremental encoders; method 0 =
    # absolute encoder: never homed, zero_offset alone places θ.
    homing:
      method: [0, 0, 0]                   # 0x6098: 35/37 current position is home, 19 home switch
      offset: [0, 0, 0]                   # 0x607C: position actual at home [counts]
      speed_switch: [0, 0, 0]             # 0x6099:1 [counts/s]
      speed_zero: [0, 0, 0]               # 0x6099:2 [counts/s]
      acceleration: [0, 0, 0]             # 0x609A [counts/s²]
