"""The project's QoS profiles, one per kind of topic (every node uses these).

* ``COMMAND_QOS``: user commands to the controller: reliable, only the newest pending one
  is kept (latest wins, no backlog under a command storm).
* ``TRAJECTORY_QOS``: the controller's trajectories and single setpoints to the bridge:
  reliable, depth 10 (every message counts).
* ``FEEDBACK_QOS``: high-rate feedback (``joint_setpoints``, ``state/*``): sensor data,
  best effort, the newest sample wins.
* ``JOINT_STATES_QOS``: the bridge's ``joint_states``: reliable, volatile, depth 10, as
  ros2_control's joint_state_broadcaster publishes it, so that a subscriber with the
  default QoS (reliable) receives it as well as a sensor-data (best effort) one.
* ``LATCHED_QOS``: state that late joiners need (``fault``, ``workspace``, ``status``):
  reliable, transient local, depth 1.
* ``DIAGNOSTICS_QOS``: ``/diagnostics`` as diagnostic_aggregator and rqt_robot_monitor
  use it: reliable, volatile, depth 10.
* ``MARKER_QOS``: RViz markers: reliable, newest only.
"""

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

__all__ = [
    "COMMAND_QOS",
    "TRAJECTORY_QOS",
    "FEEDBACK_QOS",
    "JOINT_STATES_QOS",
    "LATCHED_QOS",
    "DIAGNOSTICS_QOS",
    "MARKER_QOS",
]

COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
TRAJECTORY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
FEEDBACK_QOS = qos_profile_sensor_data
JOINT_STATES_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
MARKER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
