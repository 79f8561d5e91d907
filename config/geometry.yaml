# Geometry and limits of the Canfield joint, shared by every node (ROS parameter file).
# Units: metres and radians; frames and angles as in docs/kinematics-conventions.md.
/**:
  ros__parameters:
    geometry:
      b: 0.08          # distance between two hinges of the same plate [m]
      l: 0.12          # length of each of the two links of an arm [m]
    motor_limits:
      lower: [0.35, 0.35, 0.35]   # base-angle lower limit per motor [rad] (about 20 deg)
      upper: [3.05, 3.05, 3.05]   # base-angle upper limit per motor [rad] (about 175 deg)
    plunge_limits:
      lower: 0.036     # [m]; keeps the plates apart (0.3 l)
      upper: 0.12      # [m]; at most l
