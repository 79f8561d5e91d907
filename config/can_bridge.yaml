# CAN bridge node (can_bridge): streams base-angle setpoints to the CiA 402 drives.
# Shared drive and unit parameters (node_ids, counts_per_rev, gear_ratio, direction,
# zero_offset, rated_torque, master_node_id, master_heartbeat_period_ms) are in
# drives.yaml; motor_limits also in geometry.yaml (same values). Angles in radians (θ_i).
/**/can_bridge:
  ros__parameters:
    sync_period: 0.01               # SYNC and setpoint period [s], 0.0005..0.1 (read-only)
    sync_thread_priority: 0         # 0 = normal scheduling; 1..99 = SCHED_FIFO (read-only)
    heartbeat_timeout: 0.35         # drive heartbeat older than this: diagnostics STALE [s]
    heartbeat_fault_timeout: 1.0    # ... older than this: diagnostics ERROR [s]
    motor_limits:
      lower: [0.35, 0.35, 0.35]     # [rad]; commands outside are rejected
      upper: [3.05, 3.05, 3.05]     # [rad]
    max_velocity: [2.0, 2.0, 2.0]         # setpoint velocity limit [rad/s]
    max_acceleration: [10.0, 10.0, 10.0]  # setpoint acceleration limit [rad/s²]
    following_error_warn: 0.1       # |setpoint − measured| for WARN [rad]
    following_error_fault: 0.3      # |setpoint − measured| for ERROR [rad]
    auto_enable: false              # enable the drives at start-up (read-only)
    autostart: true                 # lifecycle: configure + activate at start-up; false:
                                    # stays unconfigured for ros2 lifecycle set (read-only)
    state_change_timeout: 2.0       # longest wait of enable/disable/halt/recover [s]
    diagnostics_period: 0.1         # /diagnostics period [s] (read-only)
    homing_timeout: 30.0            # longest run of the home_drives service [s]
    # Boot over SDO (read-only): NMT reset, boot-up, checks, configuration, read-back.
    boot_timeout: 1.0               # longest wait for a boot-up frame [s]
    sdo_timeout: 0.3                # response time-out of one SDO request [s]
    sdo_attempts: 3                 # attempts per SDO request
    # PDO layout written to every drive (read-only): one string per PDO, objects in frame
    # order. 10 frames per SYNC with three drives: SYNC + 3 RPDO1 + 3 RPDO2 + 3 TPDO1.
    pdo:
      # RPDO1: controlword + target position (6 bytes); RPDO2: velocity offset (4 bytes)
      rpdo: ["0x6040 0x607A", "0x60B1"]
      tpdo: ["0x6041 0x6064 0x6077"]          # TPDO1: statusword + position + torque (8 bytes)
      # velocity actual is optional: tpdo: ["0x6041 0x6064 0x6077", "0x606C"]
    # Feed-forward (read-only): stream the setpoint velocity as velocity offset 0x60B1
    # (when mapped) and sample the trajectory 2 SYNC periods ahead (next SYNC + the
    # drive's interpolation period); false: 1 period ahead, velocity offset 0.
    feedforward: true
    drive_lag_time: 0.0             # drive position-loop lag, led by when 0x60B1 is not mapped [s]
