# Fault monitor node (fault_monitor): stall detection and the reduced workspace.
# Geometry and limits (geometry.*, motor_limits.*, plunge_limits.*) come from
# geometry.yaml (same parameter names). Angles in radians (θ_i), efforts in N·m.
/**/fault_monitor:
  ros__parameters:
    following_error_window: 0.05      # |setpoint − measured| counted as evidence [rad]
    following_error_timeout: 0.03     # ... for this long at standstill: stuck [s]
    stall_velocity: 0.05              # |measured velocity| below this: standstill [rad/s]
    stall_effort: 3.8                 # |effort| at or above this: torque saturated [N m]
    torque_timeout: 0.01              # saturated torque at standstill this long: stuck [s]
    following_error_min_effort: 0.4   # following error counts only with this torque [N m]
    heartbeat_timeout: 0.35           # drive heartbeat older than this: communication fault [s]
    max_sample_gap: 0.05              # feedback gap that restarts the evidence [s]
    drive_heartbeat_period: 0.1       # drives' heartbeat, = drives.yaml heartbeat_period_ms / 1000 [s]
    feedback_period: 0.01             # bridge's joint_states period, = can_bridge sync_period [s]
    base_frame_id: canfield_base      # frame of the workspace cloud and marker (read-only)
    workspace_tilt_samples: 45        # workspace grid over the hemisphere (read-only)
    workspace_azimuth_samples: 180
    diagnostics_period: 1.0           # fault status on /diagnostics, also on change [s]
