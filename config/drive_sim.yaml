# Drive simulator node (drive_sim): three CiA 402 drives on one CAN bus.
# Shared drive and unit parameters (and device_files) are in drives.yaml. Angles in radians
# (θ_i). The drives start from the factory defaults of their object dictionaries, silent:
# the bridge configures them over SDO at boot (heartbeats, PDOs, mode, limits).
/**/drive_sim:
  ros__parameters:
    initial_angles: [2.0, 2.0, 2.0]   # true θ of each motor at start [rad]
    incremental_encoder: [false, false, false]  # true: position 0 at power-up until homed
    home_switch_angles: [2.05, 2.05, 2.05]      # homing method 19: switch active above [rad]
    model:
      max_velocity: 3.0           # [rad/s]
      max_acceleration: 20.0      # [rad/s²]
      lag_time_constant: 0.02     # first-order tracking lag [s]
      torque_per_rad: 20000.0     # torque per rad of tracking error [per mille / rad]
      max_torque_permille: 2000   # torque saturation, 0x6072 [per mille]
    encoder_noise_seed: 0
    publish_ground_truth: true    # sensor_msgs/JointState on drive_sim/ground_truth
    ground_truth_rate: 50.0       # [Hz]
    # Fault injection, live: `ros2 param set /canfield/drive_sim fault.blockage "[0, 2, 0]"`
    fault:
      blockage: [0, 0, 0]             # 0 none, 1 blocked and reported (EMCY 0x7121), 2 silent
      blockage_angle: [.nan, .nan, .nan]  # where the blockage is [rad]; NaN: where it is now
      heartbeat_loss: [false, false, false]   # drive stops sending (heartbeat, TPDO, EMCY)
      power_off: [false, false, false]        # true: power lost; back to false: reboot
      encoder_noise: [0.0, 0.0, 0.0]          # std of the reported position [counts]
      emcy_code: [-1, -1, -1]         # each set sends these EMCY codes once (-1: none)
      power_off_time: 0.5             # off time of the power_cycle_motorN services [s]
      sdo_abort_object: ["", "", ""]  # '0x6060' or '0x1018:2': every SDO access aborted
      sdo_abort_code: [134217760, 134217760, 134217760]  # 0x08000020: cannot be stored
      sdo_silent_object: ["", "", ""] # '0x6060[:SS]': never answered; '*': no SDO at all
      identity_vendor_id: [-1, -1, -1]      # 0x1018:1 reported instead of the file's (-1: file)
      identity_product_code: [-1, -1, -1]   # 0x1018:2 likewise
