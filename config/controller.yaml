# Controller node (controller): pointing commands -> coordinated base-angle trajectories.
# Geometry, motor limits and plunge limits are shared with every node in geometry.yaml
# (the controller declares the same names with the same defaults). Units: radians, metres,
# seconds; frames and angles as in docs/kinematics-conventions.md.
/**/controller:
  ros__parameters:
    max_tilt: 1.2                   # largest tilt accepted [rad]
    min_reach_margin: 0.05          # smallest per-arm reach margin along a motion [rad] (0 = full reach)
    max_condition_number: 20.0      # largest pointing-Jacobian condition number along a motion
    max_velocity: [2.0, 2.0, 2.0]          # per-motor velocity limit θ1..3 [rad/s]
    max_acceleration: [10.0, 10.0, 10.0]   # per-motor acceleration limit θ1..3 [rad/s²]
    max_slew_rate: 1.0              # largest angular speed of the pointing direction [rad/s]
    reference_arm: 1                # reference arm k of the (θ, p, φ) scheme (1..3)
    base_frame_id: canfield_base    # frame of command/direction, state/pose and markers
    home_pointing: [0.0, 0.0, 0.09] # home service target [tilt rad, azimuth rad, plunge m]
    trajectory_point_period: 0.02   # time between published trajectory points [s]
    joint_state_timeout: 0.5        # commands refused when joint_states is older [s]
    max_tracking_error: 0.2         # |setpoint − measured| above which a motion starts from measured [rad]
    state_rate: 50.0                # largest rate of state/pose, state/pointing, state/tpp [Hz]
    marker_rate: 10.0               # RViz markers [Hz], 0 = off
    stuck_angle_tolerance: 0.02     # degraded mode: commanded vs stuck angle [rad]
    # Tracking a moving target (command/track, stamped command/direction samples).
    track_extrapolation: 0.5        # the target goes on this long past its last point [s]
    track_horizon: 0.5              # each published base-angle trajectory reaches this far ahead [s]
    track_update_period: 0.1        # period of those trajectories [s] (read-only)
