r"""ROS node ``fault_monitor``: detects a stalled motor and republishes the reduced workspace.

A thin adapter between ROS messages and :class:`~canfield_ros.core.stall_detector.StallDetector`
(the detection logic) and :func:`~canfield_ros.core.workspace.reduced_workspace` (what is still
reachable). Base angles θ_i in radians (``docs/kinematics-conventions.md``), motors 1..3.

Interface (relative names live in the node's namespace, ``/canfield`` by default)
----------------------------------------------------------------------------------
Subscriptions:

- ``joint_states`` and ``joint_setpoints`` (sensor_msgs/JointState, sensor-data QoS): the
  CAN bridge's measured and streamed values of each SYNC cycle; the two messages of a
  cycle carry the same ``header.stamp`` and are paired on it.
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, best effort): the drive statuses
  ``<bridge>: motor<i>`` of the bridge (CiA 402 state, statusword, controlword, last
  EMCY, heartbeat age, enable requested, dropped out) and its bus status
  ``<bridge>: can bus`` (``SYNC lateness (s)``: the bridge's own lateness, which discounts
  its heartbeat ages); other statuses are ignored.

Publications (reliable, transient local, depth 1: late joiners get the current state):

- ``fault`` (diagnostic_msgs/DiagnosticStatus), name ``<namespace>/fault_monitor``
  (``canfield/fault_monitor``): level ERROR while any motor is stuck, OK otherwise.
  Values, all strings: ``motor`` (first stuck motor "1".."3" or ""), ``stuck_angle``
  (rad, ``repr`` float, or ""), ``stuck_motors`` ("1,3"), ``stuck_angles`` (rad,
  comma-separated), ``cause``, ``time`` (ROS time of the first stuck motor's detection,
  or of publication when none is stuck, s), ``detection_latency`` (s from the first
  sample showing the condition to detection, or ""), and the workspace summary
  ``reachable_fraction`` (share of the upper hemisphere's solid angle), ``tilt_range``,
  ``azimuth_range`` (an arc low→high, may cross ±π) and ``plunge_range`` ("low,high" in
  rad / m; "" when nothing is reachable); then the fault class: ``fault_class`` ("" when
  none, "stuck" while a motor is stuck, else the kind of the first drive fault:
  "communication", "reboot" or "drive fault"), ``faulted_motors`` (motors with a drive
  fault that are not stuck, "2,3") and ``drive_faults`` ("2: reboot: drive rebooted while
  enabled (...); 3: ..."). Level ERROR also while any drive fault lasts: a drive FAULT, a
  reboot or drop-out while enabled, an active EMCY other than 0x7121, a lost heartbeat.
  These are not stuck motors: the workspace stays as it is, the controller stops and
  holds, and the remedy is the bridge's ``recover`` (the drive fault clears when the
  drive reports healthy). Only mechanical evidence (feedback) or EMCY 0x7121 makes a
  motor stuck. A heartbeat age counts only while the bridge's feedback ran without a gap
  (a stalled bridge ages every drive), and the monitor restarts its evidence when its own
  timer shows it was stalled.
- ``workspace`` (sensor_msgs/PointCloud2, frame ``base_frame_id``): reachable
  distal-plate centres, float32 fields ``x, y, z, tilt, azimuth, plunge``
  (:mod:`canfield_ros.ros.workspace_msgs`); nominal at start-up and after ``clear_fault``,
  reduced for the measured stuck angle on a stall, empty when two or more motors are
  stuck (the joint is then fixed).
- ``workspace_marker`` (visualization_msgs/Marker POINTS): the same centres for RViz.
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): the ``fault`` status, on every
  change and every ``diagnostics_period``.

Service ``clear_fault`` (std_srvs/Trigger): succeeds when no stuck motor's drive still
reports a fault (latest diagnostics) and no stall evidence is present; it then unlatches
every stall and republishes ``fault`` (OK) and the nominal workspace. Refused, with the
reason, otherwise.

Examples
--------
::

    ros2 run canfield_ros fault_monitor --ros-args --params-file config/fault_monitor.yaml \
        --params-file config/geometry.yaml
    ros2 topic echo /canfield/fault --qos-durability transient_local
    ros2 service call /canfield/clear_fault std_srvs/srv/Trigger
"""
from __future__ import annotations

import math
import re
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from canfield_ros.ros.runner import run_node
from canfield_ros.ros.parameters import GEOMETRY_PARAMETERS, parameter_descriptor
from canfield_ros.ros.qos import DIAGNOSTICS_QOS, FEEDBACK_QOS, LATCHED_QOS
from canfield_ros.ros.ros_conversions import float_from_diagnostic_value, seconds_from_time
from canfield_ros.ros.config import geometry_from_parameters, limits_from_parameters
from canfield_ros.core.stall_detector import (MOTOR_COUNT, DriveFault, FeedbackSample, Stall,
                                         StallDetector, StallThresholds,
                                         drive_report_from_values)
from canfield_ros.core.workspace import (ReducedWorkspace, direction_grid, nominal_workspace,
                                    reduced_workspace)
from canfield_ros.ros.workspace_msgs import (format_range, marker_from_points,
                                         point_cloud_from_points, workspace_points,
                                         workspace_summary)

__all__ = ['FaultMonitorNode', 'main', 'DEFAULT_PARAMETERS', 'FAULT_VALUE_KEYS', 'JOINT_NAMES',
           'parameter_descriptors']

#: Joint names of the bridge's JointState messages, motor 1 first.
JOINT_NAMES = ('theta1', 'theta2', 'theta3')

#: The keys of the ``fault`` status values, in order.
FAULT_VALUE_KEYS = ('motor', 'stuck_angle', 'stuck_motors', 'stuck_angles', 'cause', 'time',
                    'detection_latency', 'reachable_fraction', 'tilt_range', 'azimuth_range',
                    'plunge_range', 'fault_class', 'faulted_motors', 'drive_faults')

#: Thresholds of the stall detector (parameter name = StallThresholds field).
_THRESHOLD_NAMES = tuple(StallThresholds.ranges())

#: Parameter defaults; equal to config/fault_monitor.yaml and, for the geometry and
#: limits, config/geometry.yaml (test_fault_monitor_node checks this).
DEFAULT_PARAMETERS: dict[str, Any] = {
    **{name: getattr(StallThresholds(), name) for name in _THRESHOLD_NAMES},
    'base_frame_id': 'canfield_base',
    'workspace_tilt_samples': 45,
    'workspace_azimuth_samples': 180,
    'diagnostics_period': 1.0,
    **GEOMETRY_PARAMETERS,
}

_THRESHOLD_DESCRIPTIONS = {
    'following_error_window': '|setpoint - measured| beyond which the following error '
                              'counts as stall evidence [rad]',
    'following_error_timeout': 'How long the following error must persist at standstill '
                               'before the motor is stuck [s]; at least feedback_period',
    'stall_velocity': '|measured velocity| below which the motor counts as standing still '
                      '[rad/s]',
    'stall_effort': '|effort| at or above which the torque counts as saturated [N m] (the '
                    'simulated drives saturate at 2000 per mille x 2 N m = 4 N m)',
    'torque_timeout': 'How long saturated torque must persist at standstill before the '
                      'motor is stuck [s]; at least feedback_period',
    'following_error_min_effort': 'Following-error evidence counts only while |effort| is '
                                  'at least this [N m] (a halted drive pushes no torque); '
                                  '0 disables the rule; below stall_effort',
    'heartbeat_timeout': 'Drive heartbeat age beyond which a drive that has been heard from '
                         'has a communication fault (not a stuck motor); it counts only while '
                         'the bridge\'s feedback ran without a gap [s]; at least twice '
                         'drive_heartbeat_period',
    'max_sample_gap': 'A gap between feedback cycles longer than this restarts the stall '
                      'evidence [s]; at least twice feedback_period',
    'drive_heartbeat_period': 'The drives\' heartbeat producer time, equal to drives.yaml '
                              'heartbeat_period_ms / 1000 [s]',
    'feedback_period': 'The period of the bridge\'s joint_states, equal to can_bridge '
                       'sync_period [s]',
}

#: How often the monitor measures its own lateness (s): a timer callback later than
#: ``max_sample_gap`` means this process was stalled (load, GC, SIGSTOP), and what it
#: measured across the stall is no evidence against a drive.
LATENESS_CHECK_PERIOD = 0.02

_STATUS_NAME = re.compile(r': motor([1-9])$')
_OK_COLOR = (0.1, 0.7, 0.2, 0.8)
_FAULT_COLOR = (1.0, 0.45, 0.0, 0.9)




def parameter_descriptors() -> dict[str, ParameterDescriptor]:
    """The descriptor of every parameter the node declares, by name (description, range,
    read-only), as :data:`DEFAULT_PARAMETERS` names them."""
    descriptors = {name: parameter_descriptor(_THRESHOLD_DESCRIPTIONS[name],
                                     float_range=StallThresholds.ranges()[name])
                   for name in _THRESHOLD_NAMES}
    descriptors.update({
        'base_frame_id': parameter_descriptor('frame_id of the workspace cloud and marker (the base '
                                     'frame of docs/kinematics-conventions.md)',
                                     read_only=True),
        'workspace_tilt_samples': parameter_descriptor('Tilt cells of the workspace grid over the '
                                              'upper hemisphere', read_only=True,
                                              integer_range=(1, 1000)),
        'workspace_azimuth_samples': parameter_descriptor('Azimuth cells of the workspace grid',
                                                 read_only=True, integer_range=(1, 4000)),
        'diagnostics_period': parameter_descriptor('Period of the fault status on /diagnostics [s] '
                                          '(it is also sent on every change)', read_only=True,
                                          float_range=(0.01, 60.0)),
        'geometry.b': parameter_descriptor('Hinge spacing b of both plates [m] (config/geometry.yaml)',
                                  read_only=True, float_range=(1e-6, 100.0)),
        'geometry.l': parameter_descriptor('Link length l [m] (config/geometry.yaml)', read_only=True,
                                  float_range=(1e-6, 100.0)),
        'motor_limits.lower': parameter_descriptor('Lower limit of each base angle theta_i [rad] '
                                          '(config/geometry.yaml)', read_only=True,
                                          constraints='3 finite values, each below upper'),
        'motor_limits.upper': parameter_descriptor('Upper limit of each base angle theta_i [rad] '
                                          '(config/geometry.yaml)', read_only=True,
                                          constraints='3 finite values, each above lower'),
        'plunge_limits.lower': parameter_descriptor('Smallest plunge [m] (config/geometry.yaml)',
                                           read_only=True, float_range=(0.0, 100.0)),
        'plunge_limits.upper': parameter_descriptor('Largest plunge [m] (config/geometry.yaml)',
                                           read_only=True, float_range=(0.0, 100.0)),
    })
    return descriptors


class FaultMonitorNode(Node):
    """The fault monitor node (see the module docstring for its interface).

    Parameters
    ----------
    node_name : str
        Node name (default ``fault_monitor``).
    namespace : str
        Default namespace ``/canfield``; a ``__ns`` remap on the command line wins.
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides``).

    Attributes
    ----------
    detector : StallDetector
        The detection state (read it, do not feed it from outside).
    last_workspace_seconds : float
        Wall-clock time from the last detection to its workspace cloud being published
        (compute, conversion, the fault message before it), s.
    """

    def __init__(self, *, node_name: str = 'fault_monitor', namespace: str = '/canfield',
                 **kwargs: Any) -> None:
        super().__init__(node_name, namespace=namespace, **kwargs)
        descriptors = parameter_descriptors()
        for name, default in DEFAULT_PARAMETERS.items():
            self.declare_parameter(name, default, descriptors[name])
        values = {name: self.get_parameter(name).value for name in DEFAULT_PARAMETERS}
        thresholds = StallThresholds(**{name: values[name] for name in _THRESHOLD_NAMES})
        self._geometry = geometry_from_parameters(values)
        self._limits = limits_from_parameters(values, self._geometry)
        self._frame_id = str(values['base_frame_id'])
        if not self._frame_id:
            raise ValueError('parameter base_frame_id = "" must name a frame')
        self._grid = direction_grid(int(values['workspace_tilt_samples']),
                                    int(values['workspace_azimuth_samples']))
        self.detector = StallDetector(thresholds)
        self._nominal = nominal_workspace(self._geometry, self._limits, self._grid)
        self._nominal_points = workspace_points(self._nominal)
        self._nominal_summary = workspace_summary(self._nominal)
        self._status_name = f'{self.get_namespace().strip("/")}/{self.get_name()}'.lstrip('/')
        self._status = DiagnosticStatus()
        self.last_workspace_seconds = math.nan

        self._states: JointState | None = None
        self._setpoints: JointState | None = None
        self._last_paired: int | None = None
        # Motor -> (ROS time of detection, detection latency), s.
        self._detections: dict[int, tuple[float, float]] = {}

        self._drive_fault_state: tuple = ()
        self._workspace_summary: dict[str, Any] = self._nominal_summary
        self._workspace_message = ''
        self._lateness_expected = time.monotonic() + LATENESS_CHECK_PERIOD
        #: Times this process noticed it was stalled (timer later than max_sample_gap).
        self.own_stalls = 0
        self._fault_pub = self.create_publisher(DiagnosticStatus, 'fault', LATCHED_QOS)
        self._cloud_pub = self.create_publisher(PointCloud2, 'workspace', LATCHED_QOS)
        self._marker_pub = self.create_publisher(Marker, 'workspace_marker', LATCHED_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                      DIAGNOSTICS_QOS)
        self.create_subscription(JointState, 'joint_states', self._on_joint_states,
                                 FEEDBACK_QOS)
        self.create_subscription(JointState, 'joint_setpoints', self._on_joint_setpoints,
                                 FEEDBACK_QOS)
        # Best effort on purpose: a reliable reader that dies (SIGKILL) can block the bridge's
        # reliable /diagnostics writer and with it the bridge's SYNC thread (seen with the
        # controller: 1 s, every drive faulted). The bridge republishes its drive statuses
        # every diagnostics_period (0.1 s) and on every change.
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                 FEEDBACK_QOS)
        self.create_service(Trigger, 'clear_fault', self._on_clear_fault)
        self.create_timer(float(values['diagnostics_period']), self._publish_diagnostics)
        self.create_timer(LATENESS_CHECK_PERIOD, self._check_own_lateness)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._publish_nominal()
        self.get_logger().info(
            f'fault monitor up: nominal workspace {100 * self._nominal.reachable_fraction:.1f} % '
            f'of the hemisphere on a {self._grid.shape[0]}x{self._grid.shape[1]} grid; stall '
            f'on following error > {thresholds.following_error_window:g} rad for '
            f'{thresholds.following_error_timeout:g} s or torque >= '
            f'{thresholds.stall_effort:g} N m for {thresholds.torque_timeout:g} s at '
            f'|v| < {thresholds.stall_velocity:g} rad/s, or on the drives\' reports')

    # ================================================================== parameters
    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in _THRESHOLD_NAMES}
        try:
            thresholds = self.detector.thresholds.updated(**changes)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self.detector.thresholds = thresholds
        return SetParametersResult(successful=True)

    # ================================================================== inputs
    def _order(self, msg: JointState, what: str) -> np.ndarray | None:
        """Index array from message order to motor order, or None (logged) if unusable."""
        if not msg.name:
            return np.arange(MOTOR_COUNT)
        names = list(msg.name)
        if sorted(names) != sorted(JOINT_NAMES):
            self.get_logger().warning(f'{what}: joint names {names} are not {list(JOINT_NAMES)};'
                                      ' ignored', throttle_duration_sec=5.0)
            return None
        return np.array([names.index(n) for n in JOINT_NAMES], dtype=np.intp)

    @staticmethod
    def _column(values: Any, order: np.ndarray) -> np.ndarray:
        array = np.asarray(values, dtype=np.float64)
        if array.shape != (MOTOR_COUNT,):
            return np.full(MOTOR_COUNT, np.nan)
        return array[order]

    def _on_joint_states(self, msg: JointState) -> None:
        self._states = msg
        self._pair(from_setpoints=False)

    def _on_joint_setpoints(self, msg: JointState) -> None:
        self._setpoints = msg
        self._pair(from_setpoints=True)

    def _pair(self, from_setpoints: bool) -> None:
        """Feed the detector once both messages of a SYNC cycle (same stamp) are in.

        Unstamped messages (stamp zero, e.g. from ``ros2 topic pub``) are paired on
        every setpoint message, with the time of arrival.
        """
        states, setpoints = self._states, self._setpoints
        if states is None or setpoints is None:
            return
        stamp = states.header.stamp.sec * 1_000_000_000 + states.header.stamp.nanosec
        other = setpoints.header.stamp.sec * 1_000_000_000 + setpoints.header.stamp.nanosec
        if stamp != other:
            return
        if stamp == 0:
            if not from_setpoints:
                return
        elif stamp == self._last_paired:
            return
        self._last_paired = stamp
        state_order = self._order(states, 'joint_states')
        setpoint_order = self._order(setpoints, 'joint_setpoints')
        if state_order is None or setpoint_order is None:
            return
        if len(states.position) != MOTOR_COUNT:
            self.get_logger().warning(f'joint_states has {len(states.position)} positions, '
                                      f'not {MOTOR_COUNT}; ignored', throttle_duration_sec=5.0)
            return
        position = self._column(states.position, state_order)
        sample = FeedbackSample.from_arrays(
            stamp * 1e-9 if stamp else self.get_clock().now().nanoseconds * 1e-9,
            position, self._column(states.velocity, state_order),
            self._column(setpoints.position, setpoint_order),
            self._column(states.effort, state_order))
        stalls = self.detector.update_feedback(sample)
        if stalls:
            self._on_stalls(stalls)

    def _check_own_lateness(self) -> None:
        """Restart the evidence when this process was stalled (its timer came late)."""
        now = time.monotonic()
        lateness = now - self._lateness_expected
        self._lateness_expected = now + LATENESS_CHECK_PERIOD
        if lateness > self.detector.thresholds.max_sample_gap:
            self.own_stalls += 1
            self.detector.restart_evidence(lateness)
            self.get_logger().warning(
                f'fault monitor was stalled for {lateness:.3f} s (timer late): stall evidence '
                'restarted, nothing measured across the stall counts against a drive',
                throttle_duration_sec=5.0)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        stamp = seconds_from_time(msg.header.stamp) or self.get_clock().now().nanoseconds * 1e-9
        stalls: list[Stall] = []
        for status in msg.status:
            if status.name.endswith(': can bus'):
                # The bridge's own lateness first: it discounts the heartbeat ages of the
                # drive statuses in the same array.
                # (Not its receive thread's age: with every drive dead the bus is silent
                # and that age grows too, which must not hide the dead drives.)
                values = {kv.key: kv.value for kv in status.values}
                self.detector.note_bridge_lateness(
                    float_from_diagnostic_value(values.get('SYNC lateness (s)')), stamp)
        for status in msg.status:
            match = _STATUS_NAME.search(status.name)
            if match is None or status.name == self._status_name:
                continue
            motor = int(match.group(1))
            if motor > MOTOR_COUNT:
                continue
            report = drive_report_from_values({kv.key: kv.value for kv in status.values})
            stalls += self.detector.update_drive_report(motor, report, stamp)
        if stalls:
            self._on_stalls(stalls)
        elif self._drive_fault_key() != self._drive_fault_state:
            self._refresh_status(self.get_clock().now().nanoseconds * 1e-9)

    def _holding_faults(self) -> list[DriveFault]:
        """Drive faults of motors that are not stuck (a stuck motor is out of use anyway)."""
        stuck = {s.motor for s in self.detector.stalls}
        return [f for f in self.detector.drive_faults if f.motor not in stuck]

    def _drive_fault_key(self) -> tuple:
        return tuple((f.motor, f.kind, f.description) for f in self._holding_faults())

    def _refresh_status(self, now: float) -> None:
        """Republish ``fault`` (and /diagnostics) for a change of the drive faults."""
        faults = self._holding_faults()
        for fault in faults:
            if (fault.motor, fault.kind, fault.description) not in self._drive_fault_state:
                self.get_logger().error(f'motor {fault.motor}: {fault.kind.value}: '
                                        f'{fault.description} (not a stuck motor: the '
                                        'controller holds; remedy: the bridge\'s recover)')
        self._status = self._make_status(now, list(self.detector.stalls),
                                         self._workspace_summary, self._workspace_message)
        self._fault_pub.publish(self._status)
        self._publish_diagnostics()

    # ================================================================== outputs
    def _on_stalls(self, stalls: list[Stall]) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        for stall in stalls:
            self._detections[stall.motor] = (now, max(now - stall.onset, 0.0))
            self.get_logger().error(
                f'motor {stall.motor} stuck at {stall.angle:.4f} rad: {stall.description} '
                f'(detected {max(now - stall.onset, 0.0) * 1e3:.0f} ms after onset)')
        self._publish_fault(now)

    def _publish_nominal(self) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        self._workspace_summary = self._nominal_summary
        self._workspace_message = (f'no motor stuck; nominal workspace '
                                   f'{100 * self._nominal.reachable_fraction:.1f} % of '
                                   'the hemisphere')
        self._status = self._make_status(now, [], self._workspace_summary,
                                         self._workspace_message)
        self._publish(self._nominal_points, _OK_COLOR, 'nominal')

    def _publish_fault(self, now: float) -> None:
        started = time.perf_counter()
        stalls = list(self.detector.stalls)
        first = stalls[0]
        workspace: ReducedWorkspace | None = None
        if len(stalls) == 1 and math.isfinite(first.angle):
            workspace = reduced_workspace(self._geometry, self._limits, first.motor,
                                          first.angle, self._grid)
            points = workspace_points(workspace)
            summary = workspace_summary(workspace)
            message = (f'motor {first.motor} stuck at {first.angle:.4f} rad '
                       f'({first.description}); reduced workspace '
                       f'{100 * workspace.reachable_fraction:.1f} % of the hemisphere')
        else:
            points = np.zeros((0, 6))
            summary = {'reachable_fraction': 0.0, 'tilt_range': None, 'azimuth_range': None,
                       'plunge_range': None}
            if len(stalls) > 1:
                message = (f'motors {",".join(str(s.motor) for s in stalls)} stuck: the joint '
                           'is fixed, no workspace left')
            else:
                message = (f'motor {first.motor} stuck at an unknown angle '
                           f'({first.description}): workspace unknown')
        self._workspace_summary, self._workspace_message = summary, message
        self._status = self._make_status(now, stalls, summary, message)
        # The fault goes out first: the controller switches mode on it.
        self._fault_pub.publish(self._status)
        stamp = self.get_clock().now().to_msg()
        self._cloud_pub.publish(point_cloud_from_points(points, self._frame_id, stamp))
        self.last_workspace_seconds = time.perf_counter() - started
        kind = 'reduced' if workspace is not None else 'none'
        self._marker_pub.publish(marker_from_points(points, self._frame_id, stamp,
                                                    namespace=f'workspace_{kind}',
                                                    color=_FAULT_COLOR))
        self._publish_diagnostics()

    def _make_status(self, now: float, stalls: list[Stall], summary: dict[str, Any],
                     message: str) -> DiagnosticStatus:
        if stalls:
            first = stalls[0]
            causes = [f'motor {s.motor}: {s.description}' for s in stalls]
            if len(stalls) > 1:
                causes.append(f'{len(stalls)} motors stuck: the joint is fixed')
            values = {
                'motor': str(first.motor),
                'stuck_angle': repr(float(first.angle)),
                'stuck_motors': ','.join(str(s.motor) for s in stalls),
                'stuck_angles': ','.join(repr(float(s.angle)) for s in stalls),
                'cause': first.description if len(stalls) == 1 else '; '.join(causes),
                'time': repr(self._detections[first.motor][0]),
                'detection_latency': repr(self._detections[first.motor][1]),
            }
            level = DiagnosticStatus.ERROR
        else:
            values = {key: '' for key in ('motor', 'stuck_angle', 'stuck_motors',
                                          'stuck_angles', 'cause', 'detection_latency')}
            values['time'] = repr(now)
            level = DiagnosticStatus.OK
        values['reachable_fraction'] = repr(float(summary['reachable_fraction']))
        for key in ('tilt_range', 'azimuth_range', 'plunge_range'):
            values[key] = format_range(summary[key])
        faults = self._holding_faults()
        self._drive_fault_state = tuple((f.motor, f.kind, f.description) for f in faults)
        values['faulted_motors'] = ','.join(str(f.motor) for f in faults)
        values['drive_faults'] = '; '.join(f'{f.motor}: {f.kind.value}: {f.description}'
                                           for f in faults)
        values['fault_class'] = 'stuck' if stalls else (faults[0].kind.value if faults else '')
        if faults:
            level = DiagnosticStatus.ERROR
            described = '; '.join(f'motor {f.motor} {f.kind.value}: {f.description}'
                                  for f in faults)
            message = (f'drive fault, not a stuck motor ({described}): the controller holds; '
                       f'recover the drive (the bridge\'s recover service). {message}')
        return DiagnosticStatus(level=level, name=self._status_name, message=message,
                                hardware_id='canfield joint',
                                values=[KeyValue(key=k, value=values[k])
                                        for k in FAULT_VALUE_KEYS])

    def _publish(self, points: np.ndarray, color: tuple[float, float, float, float],
                 kind: str) -> None:
        self._fault_pub.publish(self._status)
        stamp = self.get_clock().now().to_msg()
        self._cloud_pub.publish(point_cloud_from_points(points, self._frame_id, stamp))
        self._marker_pub.publish(marker_from_points(points, self._frame_id, stamp,
                                                    namespace=f'workspace_{kind}',
                                                    color=color))
        self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self._status]
        self._diagnostics_pub.publish(array)

    # ================================================================== service
    def _on_clear_fault(self, request: Trigger.Request, response: Trigger.Response
                        ) -> Trigger.Response:
        stalls = self.detector.stalls
        faults = self._holding_faults()
        if not stalls:
            if faults:
                response.success = False
                response.message = ('no motor is stuck, but drive faults remain: '
                                    + '; '.join(f'motor {f.motor} {f.kind.value}: '
                                                f'{f.description}' for f in faults)
                                    + ' (recover the drive with the bridge\'s recover '
                                    'service; a drive fault clears when the drive reports '
                                    'healthy)')
                return response
            response.success = True
            response.message = 'no motor is stuck; nothing to clear'
            return response
        refusals = []
        for stall in stalls:
            report, _ = self.detector.latest_report(stall.motor)
            if report is None:
                refusals.append(f'motor {stall.motor}: no drive report received yet')
                continue
            evidence = self.detector.evidence(stall.motor)
            if evidence is not None:
                refusals.append(f'motor {stall.motor}: {evidence}')
        if refusals:
            response.success = False
            response.message = ('fault not cleared: ' + '; '.join(refusals)
                                + ' (recover the drive first, e.g. the bridge\'s recover '
                                'service)')
            self.get_logger().warning(response.message, throttle_duration_sec=1.0)
            return response
        motors = ','.join(str(s.motor) for s in stalls)
        self.detector.clear()
        self._detections.clear()
        self._publish_nominal()
        response.success = True
        response.message = f'fault cleared on motor(s) {motors}; nominal workspace republished'
        self.get_logger().info(response.message)
        return response


def main(args: list[str] | None = None) -> None:
    """Entry point of the ``fault_monitor`` executable."""
    run_node(FaultMonitorNode, args)

if __name__ == '__main__':
    main()
