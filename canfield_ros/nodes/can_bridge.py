r"""ROS node ``can_bridge``: streams base-angle setpoints to the three CiA 402 drives.

A thin adapter between ROS messages and :class:`~canfield_ros.fieldbus.bridge_master.BridgeMaster`,
which does all CAN I/O in its own threads. Joint names are ``theta1``, ``theta2``,
``theta3``: the base angles θ_i of ``docs/kinematics-conventions.md``, in radians.

Interface (relative names live in the node's namespace, ``/canfield`` by default)
----------------------------------------------------------------------------------
Subscriptions (reliable, depth 10):

- ``joint_trajectory`` (trajectory_msgs/JointTrajectory): sampled at every SYNC, cubic
  Hermite when every point has velocities, linear otherwise; ``header.stamp`` zero starts
  it now; a new trajectory replaces the running one from the current setpoint. An
  empty trajectory (no points) stops and holds.
- ``joint_command`` (sensor_msgs/JointState): one setpoint (``position`` of 3; ``name``
  the three joint names in any order, or empty for θ1, θ2, θ3), reached under the
  velocity and acceleration limits.

Bad commands (NaN, inf, wrong length, wrong names, outside ``motor_limits``,
non-increasing times, or while not enabled / halted) are rejected with a logged reason
(throttled) and the last good goal is held.

Publications:

- ``joint_states`` (sensor_msgs/JointState, reliable, every SYNC; a default-QoS or a
  sensor-data subscriber receives it): measured θ_i
  (rad), velocity (rad/s), effort = ``direction · torque_actual/1000 · rated_torque``
  (N·m at the motor; torque actual 0x6077 is per mille of the rated torque). NaN for a
  drive that has not reported yet.
- ``joint_setpoints`` (sensor_msgs/JointState, sensor-data QoS, every SYNC): the target
  position actually streamed to each drive (rad, after quantisation to counts) and the
  setpoint velocity (rad/s).
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, reliable, every
  ``diagnostics_period``): one status per drive (``<node>: motor<i>``, hardware id
  ``node <id>``) and one for the bus (``<node>: can bus``).

Services (std_srvs/Trigger, private to the node, e.g. ``/canfield/can_bridge/enable``,
since the controller's user-facing ``enable`` lives in the same namespace; the answer
says what happened, ``success`` false with the reason on a time-out or fault):

- ``enable``: walk every drive to OPERATION ENABLED, clear a halt; each setpoint starts
  at the measured position. Waits for boots under way; refused unless all three drives
  are configured (the answer names each boot error). Drives in FAULT are left alone (the
  answer says so; the others are enabled).
- ``disable``: disable voltage on every drive (SWITCH ON DISABLED).
- ``halt``: controlword bit 8 on every drive in the same SYNC cycle; the setpoint brakes
  to rest and holds; commands are refused until ``enable``.
- ``recover``: boot again every drive whose boot failed, fault reset (0→1 edge of bit 7)
  of faulted drives, re-enable every drive from its measured position.
- ``home_drives``: CiA 402 homing of the drives with a ``homing.method`` (incremental
  encoders), then back to CSP from the measured position; refused while the joint moves.

Boot: at start-up and whenever a drive sends a boot-up frame, the bridge configures it
over SDO from its EDS/DCF (``device_files``) and only then starts it (see
:mod:`canfield_ros.fieldbus.drive_boot` and :func:`canfield_ros.fieldbus.drive_description.boot_plan`).
A failed boot makes that drive ERROR in ``/diagnostics`` (key ``boot``, the reason in the
message).

On shutdown (``destroy_node``, SIGINT) the bridge halts, then disables the drives, then
stops SYNC and its heartbeat, the receive thread and the bus.

Lifecycle: a managed node (``rclpy.lifecycle``; ``~/change_state``, ``~/get_state``, ...).
*configure* opens the bus and boots the drives, *activate* enables them and starts
``joint_setpoints`` and the services above, *deactivate* halts and disables them,
*cleanup* closes the bus, *shutdown* does what is needed from any state. Inactive, the
bridge publishes ``joint_states`` and ``/diagnostics`` with the drives disabled and
refuses commands and services (the answer names the state). ``autostart`` (default
true) configures and activates at start-up, enabling the drives only with
``auto_enable``. Failures and their outcome: see :class:`CanBridgeNode`.

Parameters (defaults equal config/can_bridge.yaml, config/drives.yaml and the motor
limits of config/geometry.yaml; read-only ones cannot change at run time):

- bus, read-only: ``can_interface`` (socketcan | virtual | udp_multicast),
  ``can_channel``, ``can_bitrate`` (bit/s), ``sync_period`` (s, 0.0005..0.1),
  ``sync_thread_priority`` (0 = normal scheduling, 1..99 = SCHED_FIFO for the SYNC
  thread; refused by the OS, the bridge warns and runs normally), ``master_node_id``;
- drives (config/drives.yaml), read-only: ``node_ids``, ``joint_names``,
  ``counts_per_rev``, ``gear_ratio``, ``direction``, ``zero_offset``, ``device_files``,
  ``expected_vendor_id``, ``expected_product_code``, ``expected_revision``,
  ``extra_sdo_writes``, ``heartbeat_period_ms``, ``master_heartbeat_timeout_ms``,
  ``following_error_window``, ``following_error_timeout_ms``, ``homing.*``; live:
  ``rated_torque`` (N·m per motor), ``master_heartbeat_period_ms``;
- boot and PDO layout, read-only: ``boot_timeout``, ``sdo_timeout``, ``sdo_attempts``,
  ``pdo.rpdo``, ``pdo.tpdo``; live: ``homing_timeout``;
- feed-forward, read-only: ``feedforward`` (stream the velocity offset 0x60B1 and lead
  the setpoints by the drive path's delay), ``drive_lag_time`` (s, the drives' position
  loop lag, added to the lead when no velocity offset is mapped);
- limits, live: ``motor_limits.lower``, ``motor_limits.upper`` (rad), ``max_velocity``
  (rad/s), ``max_acceleration`` (rad/s²), all per motor;
- diagnostics, live: ``heartbeat_timeout`` (s, STALE), ``heartbeat_fault_timeout`` (s,
  ERROR), ``following_error_warn`` (rad, WARN), ``following_error_fault`` (rad, ERROR),
  ``state_change_timeout`` (s, longest service wait); read-only: ``diagnostics_period``
  (s), ``auto_enable``, ``autostart`` (lifecycle: configure and activate at start-up).

Examples
--------
::

    ros2 run canfield_ros can_bridge --ros-args --params-file config/can_bridge.yaml \
        --params-file config/drives.yaml --params-file config/geometry.yaml
    ros2 service call /canfield/can_bridge/enable std_srvs/srv/Trigger
    ros2 topic pub --once /canfield/joint_command sensor_msgs/msg/JointState \
        "{name: [theta1, theta2, theta3], position: [1.6, 1.6, 1.6]}"
    ros2 topic echo /diagnostics
"""
from __future__ import annotations

import array
import contextlib
import gc
import math
import threading
import time
from collections.abc import Sequence
from typing import Any, Mapping

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.ros.runner import ServiceWorkerExecutor, run_node
from canfield_ros.ros.parameters import parameter_descriptor
from canfield_ros.ros.qos import DIAGNOSTICS_QOS, FEEDBACK_QOS, JOINT_STATES_QOS, TRAJECTORY_QOS
from canfield_ros.fieldbus.bridge_master import (BAD_FRAME_KINDS, BridgeMaster, BusSnapshot, BusState,
                                        DriveConfig, DriveSnapshot, RequestOutcome)
from canfield_ros.fieldbus.drive_description import (HomingSettings, ObjectAddress, PdoLayout,
                                            parse_sdo_write)
from canfield_ros.ros.cdr import read_joint_state, read_joint_trajectory
from canfield_ros.ros.ros_conversions import received_time_ns, summarize_values
from canfield_ros.core.setpoint_stream import JOINT_NAMES, MAX_TRAJECTORY_POINTS, MotionLimits
from canfield_ros.core.validation import show

__all__ = ['CanBridgeNode', 'main', 'DEFAULT_PARAMETERS', 'diagnostic_level_for_drive']

# Largest serialized command read at all: a point with 3 positions, 3 velocities, 3
# accelerations and 3 efforts is 120 bytes; anything larger is refused unread.
_MAX_TRAJECTORY_BYTES = 160 * MAX_TRAJECTORY_POINTS + 16_384
_MAX_JOINT_COMMAND_BYTES = 4096

#: Parameter defaults; equal to config/can_bridge.yaml, config/drives.yaml and the
#: motor limits of config/geometry.yaml (test_can_bridge checks this).
DEFAULT_PARAMETERS: dict[str, Any] = {
    'can_interface': 'virtual',
    'can_channel': 'canfield',
    'can_bitrate': 1_000_000,
    'sync_period': 0.01,
    'sync_thread_priority': 0,
    'heartbeat_timeout': 0.35,
    'heartbeat_fault_timeout': 1.0,
    'motor_limits.lower': [0.35, 0.35, 0.35],
    'motor_limits.upper': [3.05, 3.05, 3.05],
    'max_velocity': [2.0, 2.0, 2.0],
    'max_acceleration': [10.0, 10.0, 10.0],
    'following_error_warn': 0.1,
    'following_error_fault': 0.3,
    'auto_enable': False,
    'autostart': True,
    'state_change_timeout': 2.0,
    'diagnostics_period': 0.1,
    # shared with drive_sim (config/drives.yaml)
    'node_ids': [1, 2, 3],
    'joint_names': list(JOINT_NAMES),
    'counts_per_rev': [1048576, 1048576, 1048576],
    'gear_ratio': [100.0, 100.0, 100.0],
    'direction': [1, 1, 1],
    'zero_offset': [0.0, 0.0, 0.0],
    'rated_torque': [2.0, 2.0, 2.0],
    'master_node_id': 127,
    'master_heartbeat_period_ms': 100,
    'device_files': ['', '', ''],
    'expected_vendor_id': [-1, -1, -1],
    'expected_product_code': [-1, -1, -1],
    'expected_revision': [-1, -1, -1],
    'extra_sdo_writes': ['', '', ''],
    'heartbeat_period_ms': 100,
    'master_heartbeat_timeout_ms': 1000,
    'following_error_window': 0.1,
    'following_error_timeout_ms': 100,
    'homing.method': [0, 0, 0],
    'homing.offset': [0, 0, 0],
    'homing.speed_switch': [0, 0, 0],
    'homing.speed_zero': [0, 0, 0],
    'homing.acceleration': [0, 0, 0],
    'homing_timeout': 30.0,
    # boot and PDO layout (config/can_bridge.yaml)
    'boot_timeout': 1.0,
    'sdo_timeout': 0.3,
    'sdo_attempts': 3,
    'pdo.rpdo': ['0x6040 0x607A', '0x60B1'],
    'pdo.tpdo': ['0x6041 0x6064 0x6077'],
    # feed-forward (config/can_bridge.yaml)
    'feedforward': True,
    'drive_lag_time': 0.0,
}




_DESCRIPTORS: dict[str, ParameterDescriptor] = {
    'can_interface': parameter_descriptor('CAN interface', read_only=True,
                                 constraints='one of socketcan, virtual, udp_multicast'),
    'can_channel': parameter_descriptor('CAN channel: vcan0/can0 for socketcan; a name (or multicast '
                               'group) for virtual and udp_multicast', read_only=True),
    'can_bitrate': parameter_descriptor('Nominal bit rate [bit/s] (SocketCAN: set with ip link; '
                               'used for the bus-load figure)', read_only=True,
                               integer_range=(10_000, 1_000_000)),
    'sync_period': parameter_descriptor('SYNC period = setpoint streaming period [s]', read_only=True,
                               float_range=(0.0005, 0.1)),
    'sync_thread_priority': parameter_descriptor(
        'SYNC thread scheduling: 0 = normal, 1..99 = SCHED_FIFO at this priority (needs '
        'CAP_SYS_NICE or an rtprio limit; refused, the bridge warns and runs normally)',
        read_only=True, integer_range=(0, 99)),
    'heartbeat_timeout': parameter_descriptor('Drive heartbeat age beyond which its diagnostics '
                                     'are STALE [s]', float_range=(0.01, 60.0)),
    'heartbeat_fault_timeout': parameter_descriptor('Drive heartbeat age beyond which its '
                                           'diagnostics are ERROR [s]; >= heartbeat_timeout',
                                           float_range=(0.01, 600.0)),
    'motor_limits.lower': parameter_descriptor('Lower limit of each base angle theta_i [rad] '
                                      '(also in config/geometry.yaml)',
                                      constraints='3 finite values, each below upper'),
    'motor_limits.upper': parameter_descriptor('Upper limit of each base angle theta_i [rad] '
                                      '(also in config/geometry.yaml)',
                                      constraints='3 finite values, each above lower'),
    'max_velocity': parameter_descriptor('Setpoint velocity limit per motor [rad/s]',
                                constraints='3 values in (0, 100]'),
    'max_acceleration': parameter_descriptor('Setpoint acceleration limit per motor [rad/s^2]',
                                    constraints='3 values in (0, 10000]'),
    'following_error_warn': parameter_descriptor('|setpoint - measured| beyond which a drive is WARN '
                                        '[rad]', float_range=(1e-4, 10.0)),
    'following_error_fault': parameter_descriptor('|setpoint - measured| beyond which a drive is ERROR '
                                         '[rad]; >= following_error_warn',
                                         float_range=(1e-4, 10.0)),
    'auto_enable': parameter_descriptor('Enable the drives at start-up (as the enable service does)',
                               read_only=True),
    'autostart': parameter_descriptor(
        'Lifecycle: configure and activate the node at start-up (false: it stays '
        'unconfigured for ros2 lifecycle set or a lifecycle manager)', read_only=True),
    'state_change_timeout': parameter_descriptor('Longest wait of the enable/disable/halt/recover '
                                        'services [s]', float_range=(0.1, 30.0)),
    'diagnostics_period': parameter_descriptor('Period of /diagnostics [s]', read_only=True,
                                      float_range=(0.01, 10.0)),
    'node_ids': parameter_descriptor('CANopen node id of each drive, motor 1 first (config/drives.yaml)',
                            read_only=True, constraints='3 distinct ids in 1..127'),
    'joint_names': parameter_descriptor('Joint names, motor 1 first (config/drives.yaml)',
                               read_only=True, constraints='theta1, theta2, theta3'),
    'counts_per_rev': parameter_descriptor('Encoder counts per motor revolution, per motor',
                                  read_only=True, constraints='3 integers > 0'),
    'gear_ratio': parameter_descriptor('Motor revolutions per joint revolution, per motor',
                              read_only=True, constraints='3 values > 0'),
    'direction': parameter_descriptor('+1 if counts increase with theta, -1 if they decrease',
                             read_only=True, constraints='3 values, each +1 or -1'),
    'zero_offset': parameter_descriptor('Base angle theta at count 0 [rad], per motor', read_only=True,
                               constraints='3 finite values'),
    'rated_torque': parameter_descriptor('Rated torque of each motor (1000 per mille of 0x6077) '
                                '[N m]; joint_states effort is in these units',
                                constraints='3 values > 0'),
    'master_node_id': parameter_descriptor('Node id of the heartbeat the bridge produces '
                                  '(0x700 + id); not a drive id', read_only=True,
                                  integer_range=(1, 127)),
    'master_heartbeat_period_ms': parameter_descriptor('Period of the bridge heartbeat [ms]; at '
                                              'most half the drives\' consumer time',
                                              integer_range=(10, 10_000)),
    'device_files': parameter_descriptor(
        'EDS or DCF of each drive, motor 1 first; empty = the built-in simulated drive '
        '(config/drives.yaml)', read_only=True, constraints='3 paths (.eds/.dcf) or empty'),
    'expected_vendor_id': parameter_descriptor(
        'Vendor id (0x1018 sub 1) checked at boot, per motor: -1 = from the device file, '
        '0 = not checked', read_only=True, constraints='3 integers, -1..0xFFFFFFFF'),
    'expected_product_code': parameter_descriptor(
        'Product code (0x1018 sub 2) checked at boot, per motor: -1 = from the device '
        'file, 0 = not checked', read_only=True, constraints='3 integers, -1..0xFFFFFFFF'),
    'expected_revision': parameter_descriptor(
        'Revision number (0x1018 sub 3) checked at boot, per motor: -1 = from the device '
        'file, 0 = not checked', read_only=True, constraints='3 integers, -1..0xFFFFFFFF'),
    'extra_sdo_writes': parameter_descriptor(
        'Vendor SDO writes after the bridge\'s own, per motor: space-separated '
        '0xIIII:SS=VALUE', read_only=True, constraints='3 strings'),
    'heartbeat_period_ms': parameter_descriptor(
        'Producer heartbeat time written to every drive, 0x1017 [ms]', read_only=True,
        integer_range=(1, 65535)),
    'master_heartbeat_timeout_ms': parameter_descriptor(
        'Consumer heartbeat time of the bridge written to every drive, 0x1016 [ms]; at '
        'least twice master_heartbeat_period_ms; 0 = not watched', read_only=True,
        integer_range=(0, 65535)),
    'following_error_window': parameter_descriptor(
        'Following error window written to every drive, 0x6065 [rad]', read_only=True,
        float_range=(1e-6, 10.0)),
    'following_error_timeout_ms': parameter_descriptor(
        'Following error time-out written to every drive, 0x6066 [ms]', read_only=True,
        integer_range=(0, 65535)),
    'homing.method': parameter_descriptor(
        'CiA 402 homing method 0x6098 per motor (35/37: current position is home, 19: home '
        'switch); 0 = absolute encoder, never homed', read_only=True,
        constraints='3 integers, -128..127'),
    'homing.offset': parameter_descriptor(
        'Home offset 0x607C per motor: position actual at home [counts]', read_only=True,
        constraints='3 integers (i32)'),
    'homing.speed_switch': parameter_descriptor(
        'Homing speed during the search for the switch, 0x6099:1 [counts/s]',
        read_only=True, constraints='3 integers >= 0'),
    'homing.speed_zero': parameter_descriptor(
        'Homing speed during the search for zero, 0x6099:2 [counts/s]', read_only=True,
        constraints='3 integers >= 0'),
    'homing.acceleration': parameter_descriptor(
        'Homing acceleration 0x609A [counts/s^2]', read_only=True,
        constraints='3 integers >= 0'),
    'homing_timeout': parameter_descriptor('Longest run of the home_drives service [s]',
                                           float_range=(0.5, 600.0)),
    'boot_timeout': parameter_descriptor(
        'Longest wait for a drive\'s boot-up frame after NMT reset communication [s]',
        read_only=True, float_range=(0.05, 30.0)),
    'sdo_timeout': parameter_descriptor('Response time-out of one SDO request [s]',
                                        read_only=True, float_range=(0.005, 10.0)),
    'sdo_attempts': parameter_descriptor('Attempts per SDO request before a boot fails',
                                         read_only=True, integer_range=(1, 10)),
    'pdo.rpdo': parameter_descriptor(
        'Objects of RPDO1, RPDO2, ...: one string per PDO, space-separated 0xIIII[:SS]; '
        'must carry 0x6040 and 0x607A', read_only=True, constraints='1..4 strings'),
    'pdo.tpdo': parameter_descriptor(
        'Objects of TPDO1, TPDO2, ...: one string per PDO, space-separated 0xIIII[:SS]; '
        'must carry 0x6041 and 0x6064 (0x6077 torque, 0x606C velocity optional)',
        read_only=True, constraints='1..4 strings'),
    'feedforward': parameter_descriptor(
        'Stream the setpoint velocity as velocity offset 0x60B1 (where an RPDO maps it) and '
        'lead the setpoints by the drive path (next SYNC + one interpolation period); '
        'false: setpoints for the next SYNC, no velocity offset', read_only=True),
    'drive_lag_time': parameter_descriptor(
        'Position-loop lag of the drives behind a ramp, added to the setpoint lead when '
        'feedforward is on and no velocity offset is mapped [s]', read_only=True,
        float_range=(0.0, 1.0)),
}


def pdo_layout_from_parameters(values: dict[str, Any]) -> PdoLayout:
    """The :class:`PdoLayout` of the ``pdo.rpdo`` / ``pdo.tpdo`` parameters."""
    def split(name: str) -> list[list[str]]:
        value = values[name]
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ValueError(f'parameter {name} = {show(value)} must be a list of strings')
        return [v.split() for v in value]
    try:
        return PdoLayout.from_strings(split('pdo.rpdo'), split('pdo.tpdo'))
    except ValueError as error:
        raise ValueError(f'PDO layout (pdo.rpdo, pdo.tpdo): {error}') from None


def _identity_overrides(values: dict[str, Any]) -> list[tuple[int, int, int]]:
    columns = []
    for name in ('expected_vendor_id', 'expected_product_code', 'expected_revision'):
        column = _vector(name, values[name], integer=True)
        if not all(-1 <= v <= cp.UINT32_MAX for v in column):
            raise ValueError(f'parameter {name} = {column} must be -1 (from the device '
                             'file), 0 (not checked) or a u32')
        columns.append(column)
    return [tuple(row) for row in zip(*columns)]  # type: ignore[misc]


def _extra_writes(values: dict[str, Any]) -> list[tuple[tuple[ObjectAddress, int], ...]]:
    texts = values['extra_sdo_writes']
    if not isinstance(texts, (list, tuple)) or len(texts) != 3 or \
            not all(isinstance(t, str) for t in texts):
        raise ValueError(f'parameter extra_sdo_writes = {show(texts)} must be 3 strings')
    return [tuple(parse_sdo_write(item) for item in text.split()) for text in texts]


def _vector(name: str, value: Any, *, integer: bool = False) -> list:
    """A 3-vector parameter value as a list, or ValueError naming it."""
    values = list(value) if isinstance(value, (list, tuple, np.ndarray, array.array)) else None
    if values is None or len(values) != 3:
        raise ValueError(f'parameter {name} = {show(value)} must have 3 values (one per motor)')
    if integer:
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            raise ValueError(f'parameter {name} = {values} must be integers')
        return [int(v) for v in values]
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
        raise ValueError(f'parameter {name} = {values} must be finite numbers')
    return [float(v) for v in values]


def motion_limits_from_parameters(values: dict[str, Any]) -> MotionLimits:
    """:class:`MotionLimits` from the ``motor_limits.*``, ``max_velocity`` and
    ``max_acceleration`` parameter values (ValueError naming a bad one)."""
    lower = _vector('motor_limits.lower', values['motor_limits.lower'])
    upper = _vector('motor_limits.upper', values['motor_limits.upper'])
    velocity = _vector('max_velocity', values['max_velocity'])
    acceleration = _vector('max_acceleration', values['max_acceleration'])
    if not all(0 < v <= 100.0 for v in velocity):
        raise ValueError(f'parameter max_velocity = {velocity} must be in (0, 100] rad/s')
    if not all(0 < a <= 10_000.0 for a in acceleration):
        raise ValueError(f'parameter max_acceleration = {acceleration} must be in '
                         '(0, 10000] rad/s^2')
    if not all(lo < hi for lo, hi in zip(lower, upper)):
        raise ValueError(f'parameter motor_limits.lower = {lower} must be below '
                         f'motor_limits.upper = {upper} for every motor')
    if not all(0.0 <= lo and hi <= 2.0 * math.pi for lo, hi in zip(lower, upper)):
        raise ValueError(f'parameter motor_limits = [{lower}, {upper}] must lie in [0, 2π] '
                         'rad (a base angle θ_i, docs/kinematics-conventions.md)')
    return MotionLimits(np.array(lower), np.array(upper), np.array(velocity),
                        np.array(acceleration))


def drive_configs_from_parameters(values: dict[str, Any]) -> list[DriveConfig]:
    """One :class:`DriveConfig` per motor from the config/drives.yaml parameters."""
    node_ids = _vector('node_ids', values['node_ids'], integer=True)
    counts = _vector('counts_per_rev', values['counts_per_rev'], integer=True)
    gears = _vector('gear_ratio', values['gear_ratio'])
    directions = _vector('direction', values['direction'], integer=True)
    offsets = _vector('zero_offset', values['zero_offset'])
    files = values['device_files']
    if not isinstance(files, (list, tuple)) or len(files) != 3 or \
            not all(isinstance(f, str) for f in files):
        raise ValueError(f'parameter device_files = {show(files)} must be 3 strings (a path or '
                         'empty for the built-in simulated drive)')
    identities = _identity_overrides(values)
    extras = _extra_writes(values)
    homing = _homing_settings(values)
    return [DriveConfig(n, cp.MotorUnits(c, g, d, z), device_file=f, expected_identity=i,
                        extra_writes=x, homing=h)
            for n, c, g, d, z, f, i, x, h in zip(node_ids, counts, gears, directions,
                                                 offsets, files, identities, extras, homing)]


def _homing_settings(values: dict[str, Any]) -> list[HomingSettings]:
    columns = {name: _vector(f'homing.{name}', values[f'homing.{name}'], integer=True)
               for name in ('method', 'offset', 'speed_switch', 'speed_zero', 'acceleration')}
    for name, column in columns.items():
        low, high = {'method': (-128, 127), 'offset': (cp.INT32_MIN, cp.INT32_MAX)}.get(
            name, (0, cp.UINT32_MAX))
        if not all(low <= v <= high for v in column):
            raise ValueError(f'parameter homing.{name} = {column} must be in [{low}, {high}]')
    return [HomingSettings(*row) for row in zip(*(columns[n] for n in (
        'method', 'offset', 'speed_switch', 'speed_zero', 'acceleration')))]


def diagnostic_level_for_drive(drive: DriveSnapshot, *, heartbeat_age: float,
                               heartbeat_timeout: float, heartbeat_fault_timeout: float,
                               following_error_warn: float, following_error_fault: float
                               ) -> tuple[bytes, str]:
    """Diagnostic level and message of one drive.

    ERROR: heartbeat older than ``heartbeat_fault_timeout``, FAULT / fault reaction, a
    drive that left OPERATION ENABLED (or rebooted) while enabled and was not recovered,
    an active EMCY, statusword bit 13, or |following error| beyond
    ``following_error_fault``.
    Otherwise STALE: heartbeat older than ``heartbeat_timeout``. Otherwise WARN:
    following error beyond ``following_error_warn``, enable requested but not reached,
    halted. Otherwise OK.

    Returns
    -------
    tuple of (bytes, str)
        ``DiagnosticStatus`` level and a one-line summary.
    """
    errors: list[str] = []
    warnings: list[str] = []
    if drive.boot_state == 'error':
        errors.append(f'not configured: {drive.boot_message}')
    elif drive.boot_state in ('booting', 'waiting'):
        warnings.append('booting (configuring over SDO)')
    if heartbeat_age > heartbeat_fault_timeout and drive.boot_state == 'configured':
        errors.append(f'heartbeat lost for {heartbeat_age:.2f} s' if math.isfinite(heartbeat_age)
                      else 'no heartbeat')
    if drive.faulted:
        errors.append(f'drive in {drive.cia402_state.name}')
    elif drive.dropped_out:
        errors.append(drive.dropped_out)
    if drive.emcy_active and drive.last_emcy is not None:
        errors.append(f'EMCY 0x{drive.last_emcy.error_code:04X} {drive.last_emcy.description}')
    if drive.following_error_bit:
        errors.append('following error (statusword bit 13)')
    following = abs(drive.following_error)
    if following > following_error_fault:
        errors.append(f'following error {following:.3f} rad > {following_error_fault:g} rad')
    elif following > following_error_warn:
        warnings.append(f'following error {following:.3f} rad > {following_error_warn:g} rad')
    if drive.enable_requested and not drive.enabled:
        warnings.append('enabling')
    if drive.halted and drive.enabled:
        warnings.append('halted')
    if errors:
        return DiagnosticStatus.ERROR, '; '.join(errors)
    if heartbeat_age > heartbeat_timeout and drive.boot_state == 'configured':
        return DiagnosticStatus.STALE, (f'heartbeat {heartbeat_age:.2f} s old'
                                        if math.isfinite(heartbeat_age) else 'no heartbeat yet')
    if warnings:
        return DiagnosticStatus.WARN, '; '.join(warnings)
    if drive.enabled:
        return DiagnosticStatus.OK, 'operation enabled'
    state = drive.cia402_state.name.lower().replace('_', ' ') if drive.cia402_state else \
        'no PDO yet'
    return DiagnosticStatus.OK, f'disabled ({state})'


class CanBridgeNode(LifecycleNode):
    """The CAN bridge node (see the module docstring for its interface), a managed
    (lifecycle) node.

    Lifecycle (``rclpy.lifecycle``; the services ``~/change_state``, ``~/get_state``,
    ``~/get_available_transitions``, ... come from rclpy):

    - *configure*: open the bus, start SYNC and the master heartbeat, boot every drive
      over SDO and wait for the boots to end (at most ``boot_timeout`` + ``sdo_attempts`` ·
      ``sdo_timeout`` + ``state_change_timeout``). FAILURE (back to unconfigured, bus
      closed) when the bus cannot be opened. A drive whose boot fails does not fail it:
      the drive is ERROR in ``/diagnostics`` and the log says why. Inactive:
      ``joint_states`` and ``/diagnostics`` are published, the drives stay disabled
      (controlword 0, setpoint = measured), commands and the drive services are refused.
    - *activate*: enable every drive (as ``~/enable``), publish ``joint_setpoints``, accept
      commands and the drive services. FAILURE (stays inactive, nothing enabled) when the
      bus is lost or a drive is not configured (its boot failed: cleanup and configure
      boot it again). A drive that is configured but cannot be enabled (FAULT, time-out)
      does not fail it: the others are enabled and the log names it (``~/recover``).
    - *deactivate*: halt every drive in one SYNC cycle, wait until they stand still, then
      disable them. ERROR when a drive does not confirm the disable: error processing
      closes the bus, so the drive's heartbeat consumer (0x1016) stops it; the node ends
      unconfigured.
    - *cleanup*: stop SYNC, the heartbeat and the receive thread, close the bus.
    - *shutdown* (from any state): as deactivate and cleanup together.

    With ``autostart`` (default) the constructor configures and activates the node, so
    ``ros2 run``, :class:`~canfield_ros.apps.bringup.CanfieldSystem` and every direct
    construction get an active bridge; that activation enables the drives only with
    ``auto_enable`` (as the bridge always started: disabled until ``~/enable``) and never
    fails on a drive.

    Parameters
    ----------
    node_name : str
        Node name (default ``can_bridge``).
    namespace : str
        Default namespace ``/canfield``; a ``__ns`` remap on the command line wins.
    bus_factory : callable or None
        ``bus_factory(interface, channel, bitrate) -> can.BusABC`` instead of
        :func:`~canfield_ros.fieldbus.can_bus.open_bus` (tests).
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides``).
    """

    def __init__(self, *, node_name: str = 'can_bridge', namespace: str = '/canfield',
                 bus_factory: Any = None, **kwargs: Any) -> None:
        super().__init__(node_name, namespace=namespace, **kwargs)
        self._guard_change_state()
        for name, default in DEFAULT_PARAMETERS.items():
            self.declare_parameter(name, default, _DESCRIPTORS[name])
        values = {name: self.get_parameter(name).value for name in DEFAULT_PARAMETERS}
        self._check_parameters(values)
        self._values = values
        interface = values['can_interface']
        if interface not in ('socketcan', 'virtual', 'udp_multicast'):
            raise ValueError(f'parameter can_interface = {show(interface)} is not one of '
                             'socketcan, virtual, udp_multicast')
        self._joint_names = list(values['joint_names'])
        self._units = [d.units for d in drive_configs_from_parameters(values)]
        self._started = time.monotonic()
        self._bus_factory = bus_factory
        # Built (and its configuration checked) now, started by configure; cleanup replaces
        # it with a fresh one, so each configure starts from nothing known about the drives.
        self.master = self._make_master()

        self._reset_bus_statistics()
        # Held by the transitions and by the services that enable drives, so that no
        # enable lands after a deactivate's disable.
        self._lifecycle_lock = threading.RLock()
        self._active = False
        # How activate enables the drives: 'wait' (a lifecycle request), 'request' or
        # 'no' (autostart, by auto_enable).
        self._activation_enables = 'wait'
        self._publishing = False
        self._publish_stop = threading.Event()
        self._publisher_thread: threading.Thread | None = None

        # joint_states and /diagnostics from configure on (inactive too, as ros2_control
        # reads an inactive component's states); joint_setpoints only while active.
        self._joint_states_pub = self.create_publisher(JointState, 'joint_states',
                                                       JOINT_STATES_QOS)
        self._setpoints_pub = self.create_lifecycle_publisher(JointState, 'joint_setpoints',
                                                              FEEDBACK_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                      DIAGNOSTICS_QOS)
        commands = MutuallyExclusiveCallbackGroup()
        self.create_subscription(JointTrajectory, 'joint_trajectory', self._on_trajectory,
                                 TRAJECTORY_QOS, callback_group=commands, raw=True)
        self.create_subscription(JointState, 'joint_command', self._on_joint_command,
                                 TRAJECTORY_QOS, callback_group=commands, raw=True)
        # Services wait for the SYNC thread; reentrant so they never hold up each other,
        # the command subscriptions or the diagnostics timer (main() runs them in worker
        # threads: ServiceWorkerExecutor).
        services = ReentrantCallbackGroup()
        for name, handler in (('enable', self._on_enable), ('disable', self._on_disable),
                              ('halt', self._on_halt), ('recover', self._on_recover),
                              ('home_drives', self._on_home_drives)):
            # Private (~/enable): the controller offers the user-facing enable/disable in
            # the same namespace.
            self.create_service(Trigger, f'~/{name}', handler, callback_group=services)
        self.create_timer(values['diagnostics_period'], self._publish_diagnostics,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._destroyed = False
        self.get_logger().info(
            f'CAN bridge on {interface}:{values["can_channel"]}, drives '
            f'{values["node_ids"]}, SYNC every {values["sync_period"] * 1e3:g} ms, master '
            f'heartbeat node {values["master_node_id"]}; lifecycle: '
            + ('autostart (configure, activate)' if values['autostart'] else
               f'unconfigured until ros2 lifecycle set {self.get_fully_qualified_name()} '
               'configure'))
        if values['autostart']:
            self._autostart()

    def _make_master(self) -> BridgeMaster:
        """A CANopen master (not started) for the parameters in force."""
        values = self._values
        master_kwargs: dict[str, Any] = {}
        if self._bus_factory is not None:
            master_kwargs['bus_factory'] = self._bus_factory
        return BridgeMaster(
            interface=values['can_interface'], channel=values['can_channel'],
            bitrate=values['can_bitrate'], drives=drive_configs_from_parameters(values),
            limits=motion_limits_from_parameters(values), sync_period=values['sync_period'],
            master_node_id=values['master_node_id'],
            master_heartbeat_period=values['master_heartbeat_period_ms'] / 1000.0,
            following_error_fault=values['following_error_fault'],
            sync_priority=values['sync_thread_priority'],
            pdo_layout=pdo_layout_from_parameters(values),
            heartbeat_period_ms=values['heartbeat_period_ms'],
            master_heartbeat_timeout_ms=values['master_heartbeat_timeout_ms'],
            following_error_window=values['following_error_window'],
            following_error_timeout_ms=values['following_error_timeout_ms'],
            boot_timeout=values['boot_timeout'], sdo_timeout=values['sdo_timeout'],
            sdo_attempts=values['sdo_attempts'], feedforward=values['feedforward'],
            drive_lag_time=values['drive_lag_time'],
            logger=self.get_logger(), **master_kwargs)

    def _reset_bus_statistics(self) -> None:
        self._last_bad_total = 0
        self._last_bad_time = -math.inf
        self._last_missed = 0
        self._last_missed_time = -math.inf

    # ================================================================== lifecycle
    def _guard_change_state(self) -> None:
        """Answer a ChangeState request for a transition id the current state does not
        have with success false, as for an unknown label.

        rclpy (Jazzy) raises its RCLError from the service callback instead, which ends
        the executor's spin and so the process (a raw ``ros2 service call`` can do that).
        """
        service = self._service_change_state
        handle = service.callback

        def change_state(request: Any, response: Any) -> Any:
            try:
                return handle(request, response)
            except RuntimeError as error:  # rclpy's RCLError; the state did not change
                self.get_logger().warning(
                    f'change_state: transition id {request.transition.id} '
                    f'({request.transition.label or "no label"}) refused in state '
                    f'{self.lifecycle_state}: {error}')
                response.success = False
                return response

        service.callback = change_state

    @property
    def lifecycle_state(self) -> str:
        """Label of the lifecycle state: ``unconfigured``, ``inactive``, ``active``,
        ``finalized``, or a transition state such as ``activating``."""
        # rclpy keeps it in its state machine and offers no public getter.
        return str(self._state_machine.current_state[1])

    @property
    def active(self) -> bool:
        """True in the active state: commands and the drive services are accepted."""
        return self._active

    def _autostart(self) -> None:
        """configure, then activate: the start-up the bridge had before it was managed."""
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            self.get_logger().error(
                'autostart: configure failed (the reason is above); the bridge stays '
                f'{self.lifecycle_state}: ros2 lifecycle set {self.get_fully_qualified_name()} '
                'configure')
            return
        self._activation_enables = 'request' if self._values['auto_enable'] else 'no'
        try:
            self.trigger_activate()
        finally:
            self._activation_enables = 'wait'

    def _transition(self, name: str, step: Any, state: LifecycleState
                    ) -> TransitionCallbackReturn:
        with self._lifecycle_lock:
            try:
                return step(state)
            except Exception as error:  # rclpy would turn it into ERROR without a word
                self.get_logger().error(f'{name} failed: {type(error).__name__}: {error}')
                return TransitionCallbackReturn.ERROR

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the bus and boot the drives (see the class docstring)."""
        return self._transition('configure', self._configure, state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enable the drives and stream (see the class docstring)."""
        return self._transition('activate', self._activate, state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Halt, then disable the drives (see the class docstring)."""
        return self._transition('deactivate', self._deactivate, state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the bus (see the class docstring)."""
        return self._transition('cleanup', self._cleanup, state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: halt and disable the drives, close the bus."""
        return self._transition('shutdown', self._shutdown, state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Error processing: as shutdown, then back to unconfigured."""
        return self._transition('error processing', self._error_processing, state)

    def _configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        values = self._values
        self._reset_bus_statistics()
        self._started = time.monotonic()
        self.master.start()
        bus = self.master.bus_snapshot()
        if bus.state is BusState.LOST:
            self._replace_master()
            self.get_logger().error(
                f'configure failed: {bus.last_error}; the bridge stays unconfigured '
                '(configure again once the bus is there)')
            return TransitionCallbackReturn.FAILURE
        self._start_publishing()
        longest = (values['boot_timeout'] + values['sdo_attempts'] * values['sdo_timeout']
                   + values['state_change_timeout'])
        self.master.wait_for_boot(longest)
        drives = self.master.drive_snapshots()
        booted = [d.node_id for d in drives if d.boot_state == 'configured']
        problems = [f'node {d.node_id} ' + ('failed to boot' if d.boot_state == 'error'
                                            else 'still booting') + f': {d.boot_message}'
                    for d in drives if d.boot_state != 'configured']
        summary = f'configured: bus {bus.interface}:{bus.channel} open, nodes {booted} booted'
        if problems:
            # Not a failed transition: the drive is ERROR in /diagnostics, and recover
            # (active) or cleanup + configure boot it again.
            self.get_logger().warning(f'{summary}; ' + '; '.join(problems))
        else:
            self.get_logger().info(summary)
        return TransitionCallbackReturn.SUCCESS

    def _activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        timeout = float(self._values['state_change_timeout'])
        bus = self.master.bus_snapshot()
        if bus.state is BusState.LOST:
            self.get_logger().error(f'activate failed: the CAN bus is lost ({bus.last_error}); '
                                    'it is being reopened, activate again later')
            return TransitionCallbackReturn.FAILURE
        mode = self._activation_enables
        outcome = None
        if mode == 'wait':
            if not self.master.wait_for_boot(timeout):
                unbooted = [f'node {d.node_id} '
                            + ('is still booting' if d.boot_state in ('booting', 'waiting')
                               else 'failed to boot') + f': {d.boot_message}'
                            for d in self.master.drive_snapshots()
                            if d.boot_state != 'configured']
                self.get_logger().error(
                    'activate failed: the joint needs all three drives configured; '
                    + '; '.join(unbooted) + ' (cleanup and configure boot them again)')
                return TransitionCallbackReturn.FAILURE
            outcome = self.master.enable(timeout)
        elif mode == 'request':
            self.master.request_enable(timeout)
        self._active = True
        super().on_activate(state)  # the managed publisher: joint_setpoints
        if outcome is None:
            self.get_logger().info('activated: streaming; drives '
                                   + ('being enabled (auto_enable)' if mode == 'request'
                                      else 'disabled until ~/enable'))
        elif outcome.success:
            self.get_logger().info(f'activated: {outcome.message}')
        else:
            self.get_logger().error(f'activated, but not every drive is enabled: '
                                    f'{outcome.message}')
        return TransitionCallbackReturn.SUCCESS

    def _halt_and_disable(self, name: str) -> str:
        """Halt every drive, wait until they stand still, disable them; '' or the reason
        a drive did not confirm the disable."""
        timeout = float(self._values['state_change_timeout'])
        self._active = False
        super().on_deactivate(None)  # the managed publisher stops
        if not self.master.running:
            return ''
        halt = self.master.halt(timeout)
        still = halt.success and self.master.wait_until_still(timeout)
        if not still:
            self.get_logger().warning(f'{name}: the drives did not all stand still after '
                                      f'the halt ({halt.message}); disabling anyway')
        disable = self.master.disable(timeout)
        return '' if disable.success else disable.message

    def _deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        failure = self._halt_and_disable('deactivate')
        if failure:
            self.get_logger().error(
                f'deactivate: {failure}; error processing closes the bus, so those drives '
                'stop on the lost master heartbeat (0x1016)')
            return TransitionCallbackReturn.ERROR
        self.get_logger().info('deactivated: drives halted and disabled; streaming the '
                               'measured positions only')
        return TransitionCallbackReturn.SUCCESS

    def _cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._replace_master()
        self.get_logger().info('cleaned up: SYNC, heartbeat and receiving stopped, bus closed')
        return TransitionCallbackReturn.SUCCESS

    def _shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        failure = self._halt_and_disable('shutdown')
        if failure:
            self.get_logger().error(f'shutdown: {failure}; closing the bus anyway')
        self._stop_master()
        self.get_logger().info(f'shut down from {state.label}')
        return TransitionCallbackReturn.SUCCESS

    def _error_processing(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        super().on_deactivate(state)
        self._replace_master()
        self.get_logger().error('error processing: bus closed; the bridge is unconfigured '
                                '(configure it again)')
        return TransitionCallbackReturn.SUCCESS

    def _stop_master(self) -> None:
        """Stop the master (halting and disabling any enabled drive first), then the
        publisher thread."""
        self.master.stop()
        self._stop_publishing()

    def _replace_master(self) -> None:
        self._stop_master()
        self.master = self._make_master()

    def _start_publishing(self) -> None:
        self._publish_stop = threading.Event()
        self._publishing = True
        self._publisher_thread = threading.Thread(
            target=self._publish_loop, args=(self.master, self._publish_stop),
            name='can_bridge publisher', daemon=True)
        self._publisher_thread.start()

    def _stop_publishing(self) -> None:
        self._publishing = False
        self._publish_stop.set()
        if self._publisher_thread is not None:
            self._publisher_thread.join(timeout=1.0)
            self._publisher_thread = None

    def _refusal(self, what: str) -> str:
        """Why ``what`` is refused outside the active state ('' when active)."""
        if self._active:
            return ''
        state = self.lifecycle_state
        hint = {'unconfigured': 'configure and activate it first',
                'inactive': 'activate it first',
                'finalized': 'it has been shut down'}.get(state, 'try again once it is active')
        return (f'{what} refused: the bridge is {state} (lifecycle state); it accepts '
                f'this only when active ({hint}: ros2 lifecycle set '
                f'{self.get_fully_qualified_name()} ...)')

    # ================================================================== parameters
    @staticmethod
    def _check_parameters(values: dict[str, Any]) -> None:
        """Validate a full parameter set; ValueError naming the first bad value."""
        motion_limits_from_parameters(values)
        drive_configs_from_parameters(values)
        pdo_layout_from_parameters(values)
        period = values['master_heartbeat_period_ms']
        timeout = values['master_heartbeat_timeout_ms']
        if timeout and timeout < 2 * period:
            raise ValueError(f'parameter master_heartbeat_period_ms = {period} must be at most '
                             f'half of master_heartbeat_timeout_ms = {timeout} (the drives\' '
                             'consumer time), or the drives fault on one late heartbeat')
        names = list(values['joint_names'])
        if len(names) != 3 or sorted(names) != sorted(JOINT_NAMES):
            raise ValueError(f'parameter joint_names = {names} must be {list(JOINT_NAMES)} '
                             '(the bridge interface fixes them)')
        torque = _vector('rated_torque', values['rated_torque'])
        if not all(t > 0 for t in torque):
            raise ValueError(f'parameter rated_torque = {torque} must be > 0 N m')
        heartbeat_period = values['heartbeat_period_ms'] / 1000.0
        if values['heartbeat_timeout'] < 2.0 * heartbeat_period:
            raise ValueError(f'parameter heartbeat_timeout = {values["heartbeat_timeout"]} s '
                             f'must be at least two drive heartbeat periods '
                             f'(heartbeat_period_ms = {values["heartbeat_period_ms"]}), or '
                             'every drive looks stale between two heartbeats')
        if values['heartbeat_fault_timeout'] < values['heartbeat_timeout']:
            raise ValueError(f'parameter heartbeat_fault_timeout = '
                             f'{values["heartbeat_fault_timeout"]} s must be >= '
                             f'heartbeat_timeout = {values["heartbeat_timeout"]} s')
        if values['following_error_fault'] < values['following_error_warn']:
            raise ValueError(f'parameter following_error_fault = '
                             f'{values["following_error_fault"]} rad must be >= '
                             f'following_error_warn = {values["following_error_warn"]} rad')

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        values = dict(self._values)
        for parameter in parameters:
            if parameter.name in values:
                values[parameter.name] = parameter.value
        try:
            self._check_parameters(values)
            limits = motion_limits_from_parameters(values)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._values = values
        self.master.set_limits(limits)
        self.master.following_error_fault = float(values['following_error_fault'])
        self.master.master_heartbeat_period = values['master_heartbeat_period_ms'] / 1000.0
        return SetParametersResult(successful=True)

    # ================================================================== commands
    def _reject(self, what: str, reason: str) -> None:
        self.get_logger().warning(f'{what} rejected: {reason}; holding the last good setpoint',
                                  throttle_duration_sec=1.0)

    def _reject_unless_active(self, what: str) -> bool:
        """Count and log (throttled) a command that arrives outside the active state."""
        refusal = self._refusal(what)
        if refusal:
            self.master.count_rejected_command()
            self.get_logger().warning(refusal, throttle_duration_sec=1.0)
        return bool(refusal)

    def _order(self, names: Sequence[str]) -> np.ndarray:
        """Index array mapping message order onto the configured joint names."""
        names = list(names)
        if len(names) != 3 or sorted(names) != sorted(self._joint_names):
            raise ValueError(f'joint names {summarize_values(names)} must be '
                             f'{self._joint_names} in any order')
        return np.array([names.index(n) for n in self._joint_names], dtype=np.intp)

    @staticmethod
    def _received_at(info: Mapping[str, Any] | None) -> float | None:
        """:func:`time.monotonic` time the middleware received a message, if it says."""
        stamp = received_time_ns(info)
        if stamp is None:
            return None
        return time.monotonic() - max(0.0, (time.time_ns() - stamp) * 1e-9)

    # Two-argument callbacks: rclpy passes the message info (reception time) as well, so
    # the command -> RPDO latency includes the wait for the executor.
    # The command topics arrive serialized (raw subscriptions) and are read by canfield_ros.ros.cdr:
    # rclpy's own deserialization holds the GIL for the whole message (1 s for 10^5 points),
    # which would stop the SYNC thread; cdr.py checks the size first and reads in bytecode.
    def _on_joint_command(self, data: bytes, info: Mapping[str, Any] | None) -> None:
        received_at = self._received_at(info)
        if self._reject_unless_active('joint_command'):
            return
        try:
            msg = read_joint_state(data, max_bytes=_MAX_JOINT_COMMAND_BYTES)
            positions = msg.position
            if positions.shape != (3,):
                raise ValueError(f'position must have 3 values, got {positions.size}')
            if msg.names:
                positions = positions[self._order(msg.names)]
        except ValueError as error:
            self.master.count_rejected_command()
            self._reject('joint_command', str(error))
            return
        try:
            self.master.submit_target(positions, received_at)
        except ValueError as error:  # counted by the master
            self._reject('joint_command', str(error))

    def _on_trajectory(self, data: bytes, info: Mapping[str, Any] | None) -> None:
        received_at = self._received_at(info)
        if self._reject_unless_active('joint_trajectory'):
            return
        try:
            msg = read_joint_trajectory(data, max_points=MAX_TRAJECTORY_POINTS,
                                        max_bytes=_MAX_TRAJECTORY_BYTES)
            order = self._order(msg.joint_names)
            if not msg.positions:
                self.master.hold()
                return
            with_velocities = {v.size for v in msg.velocities}
            if not with_velocities <= {0, 3} or len(with_velocities) > 1:
                raise ValueError('velocities must be given for every point (3 values) or '
                                 'for none, got lengths '
                                 f'{summarize_values(sorted(with_velocities))}')
            for k, point in enumerate(msg.positions):
                if point.size != 3:
                    raise ValueError(f'point {k} has {point.size} positions, not 3')
            positions = np.vstack(msg.positions)[:, order]
            velocities = None
            if with_velocities == {3}:
                velocities = np.vstack(msg.velocities)[:, order]
            start = None
            if msg.stamp_sec != 0 or msg.stamp_nanosec != 0:
                ros_now = self.get_clock().now().nanoseconds
                offset = (msg.stamp_sec * 1_000_000_000 + msg.stamp_nanosec - ros_now) * 1e-9
                start = time.monotonic() + offset
        except ValueError as error:
            self.master.count_rejected_command()
            self._reject('joint_trajectory', str(error))
            return
        try:
            self.master.submit_trajectory(msg.times, positions, velocities, start, received_at)
        except ValueError as error:
            self._reject('joint_trajectory', str(error))

    # ================================================================== services
    def _service(self, name: str, call: Any, response: Trigger.Response, *,
                 enables: bool = False) -> Trigger.Response:
        """Answer a drive service: ``call(timeout)`` in the active state, else refused.

        ``enables``: the call enables drives, so it holds the lifecycle lock (no enable
        may land after a deactivate's disable); halt and disable never wait for it.
        """
        timeout = float(self._values['state_change_timeout'])
        with self._lifecycle_lock if enables else contextlib.nullcontext():
            refusal = self._refusal(name)
            outcome = RequestOutcome(False, refusal) if refusal else call(timeout)
        response.success = outcome.success
        response.message = outcome.message
        # rclpy ties the severity to the call site, so one call per severity.
        if outcome.success:
            self.get_logger().info(f'{name}: {outcome.message}')
        else:
            self.get_logger().error(f'{name}: {outcome.message}')
        return response

    def _on_enable(self, request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        return self._service('enable', lambda t: self.master.enable(t), response,
                             enables=True)

    def _on_disable(self, request: Trigger.Request, response: Trigger.Response
                    ) -> Trigger.Response:
        return self._service('disable', lambda t: self.master.disable(t), response)

    def _on_halt(self, request: Trigger.Request, response: Trigger.Response
                 ) -> Trigger.Response:
        return self._service('halt', lambda t: self.master.halt(t), response)

    def _on_recover(self, request: Trigger.Request, response: Trigger.Response
                    ) -> Trigger.Response:
        return self._service('recover', lambda t: self.master.recover(t), response,
                             enables=True)

    def _on_home_drives(self, request: Trigger.Request, response: Trigger.Response
                        ) -> Trigger.Response:
        # Not under the lifecycle lock (it may take homing_timeout): a deactivate meanwhile
        # disables the drives, and homing then fails on its own.
        timeout = float(self._values['homing_timeout'])
        return self._service('home_drives', lambda _: self.master.home_drives(timeout),
                             response)

    # ================================================================== publishing
    def _publish_loop(self, master: BridgeMaster, stop: threading.Event) -> None:
        """Publish joint_states and joint_setpoints (the latter only while active: a
        managed publisher) after every SYNC cycle of ``master``, until ``stop``."""
        last = -1
        last_signature: tuple = ()
        while not stop.is_set():
            sample = master.wait_for_cycle(last, timeout=0.2)
            if sample is None or stop.is_set():
                continue
            last = sample.cycle
            stamp = self.get_clock().now().to_msg()
            rated = self._values['rated_torque']
            effort = [float(self._units[i].direction * sample.torque_per_mille[i] / 1000.0
                            * rated[i]) for i in range(3)]
            states = JointState()
            states.header.stamp = stamp
            states.name = self._joint_names
            states.position = sample.measured_position.tolist()
            states.velocity = sample.measured_velocity.tolist()
            states.effort = effort
            setpoints = JointState()
            setpoints.header.stamp = stamp
            setpoints.name = self._joint_names
            setpoints.position = sample.setpoint.tolist()
            setpoints.velocity = sample.setpoint_velocity.tolist()
            try:
                self._joint_states_pub.publish(states)
                self._setpoints_pub.publish(setpoints)
                # A drive's state, EMCY or fault bit changed: publish /diagnostics now
                # rather than at the next period, so the fault monitor sees a reported
                # fault within a SYNC cycle.
                signature = self._drive_signature()
                if signature != last_signature:
                    last_signature = signature
                    self._publish_diagnostics()
            except RuntimeError:
                # rclpy's RCLError/InvalidHandle (RuntimeErrors) once the context is shut
                # down (e.g. SIGINT) before destroy_node stopped us; a bug otherwise.
                if not self.context.ok():
                    return
                raise

    def _drive_signature(self) -> tuple:
        """What in the drives' reports changes a diagnostic level (cheap to compare)."""
        return tuple(
            (d.nmt_state, d.cia402_state, d.emcy_active,
             d.last_emcy.error_code if d.last_emcy is not None else None,
             None if d.statusword is None else bool(d.statusword & (1 << 13)),
             d.dropped_out, d.boot_state)
            for d in self.master.drive_snapshots()
        )

    def _drive_status(self, drive: DriveSnapshot, prefix: str, now: float) -> DiagnosticStatus:
        values = self._values
        age = min(drive.heartbeat_age, now - self._started)
        level, message = diagnostic_level_for_drive(
            drive, heartbeat_age=age, heartbeat_timeout=values['heartbeat_timeout'],
            heartbeat_fault_timeout=values['heartbeat_fault_timeout'],
            following_error_warn=values['following_error_warn'],
            following_error_fault=values['following_error_fault'])
        emcy = 'none'
        if drive.last_emcy is not None:
            emcy = (f'0x{drive.last_emcy.error_code:04X} {drive.last_emcy.description}'
                    + ('' if drive.emcy_active else ' (cleared)'))
        torque = drive.torque_per_mille
        effort = (math.nan if torque is None else
                  self._units[drive.motor].direction * torque / 1000.0
                  * values['rated_torque'][drive.motor])
        pairs = [
            ('joint', self._joint_names[drive.motor]),
            ('NMT state', drive.nmt_state.name if drive.nmt_state is not None else 'unknown'),
            ('CiA 402 state', drive.cia402_state.name if drive.cia402_state else 'unknown'),
            ('statusword', f'0x{drive.statusword:04X}' if drive.statusword is not None else '-'),
            ('controlword', f'0x{drive.controlword:04X}' if drive.controlword is not None
             else '-'),
            ('enable requested', str(drive.enable_requested).lower()),
            ('dropped out', drive.dropped_out or 'no'),
            ('last EMCY', emcy),
            ('following error (rad)', f'{drive.following_error:.6f}'),
            ('heartbeat age (s)', f'{drive.heartbeat_age:.3f}' if math.isfinite(
                drive.heartbeat_age) else 'never'),
            ('PDO age (s)', f'{drive.pdo_age:.3f}' if math.isfinite(drive.pdo_age)
             else 'never'),
            ('boot-ups seen', str(drive.boot_count)),
            ('boot', drive.boot_state),
            ('homed', str(drive.homed).lower()),
            ('boot message', drive.boot_message or '-'),
            ('boot SDO transfers', str(drive.boot_transfers)),
            ('boot time (s)', f'{drive.boot_duration:.3f}' if math.isfinite(drive.boot_duration)
             else '-'),
            ('position (rad)', f'{drive.position:.6f}'),
            ('velocity (rad/s)', f'{drive.velocity:.6f}'),
            ('torque (per mille)', str(torque) if torque is not None else '-'),
            ('effort (N m)', f'{effort:.4f}'),
            ('setpoint (rad)', f'{drive.setpoint:.6f}'),
            ('position (counts)', str(drive.position_counts)
             if drive.position_counts is not None else '-'),
            ('target (counts)', str(drive.target_counts)
             if drive.target_counts is not None else '-'),
        ]
        return DiagnosticStatus(
            level=level, name=f'{prefix}: motor{drive.motor + 1}',
            message=message, hardware_id=f'node {drive.node_id}',
            values=[KeyValue(key=k, value=v) for k, v in pairs])

    def _bus_status(self, bus: BusSnapshot, prefix: str, now: float) -> DiagnosticStatus:
        bad_total = sum(bus.bad_frames.values())
        if bad_total != self._last_bad_total:
            self._last_bad_total = bad_total
            self._last_bad_time = now
        if bus.missed_syncs != self._last_missed:
            self._last_missed = bus.missed_syncs
            self._last_missed_time = now
        notes = []
        if bus.state is BusState.LOST:
            level = DiagnosticStatus.ERROR
            notes.append(f'bus lost, reopening: {bus.last_error}')
        elif bus.state is BusState.STOPPED:
            level = DiagnosticStatus.STALE
            notes.append('bus stopped')
        else:
            level = DiagnosticStatus.OK
            if bus.state is BusState.ERROR:
                level = DiagnosticStatus.WARN
                notes.append(f'bus errors: {bus.last_error}')
            if now - self._last_bad_time < 5.0:
                level = DiagnosticStatus.WARN
                notes.append('bad frames received')
            if now - self._last_missed_time < 5.0:
                level = DiagnosticStatus.WARN
                notes.append('SYNC cycles missed')
        bits_tx, bits_rx = self.master.traffic_bits()
        elapsed = max(now - self._started, 1e-9)
        load = (bits_tx + bits_rx) / elapsed / self._values['can_bitrate']
        pairs = [
            ('state', bus.state.value), ('interface', bus.interface), ('channel', bus.channel),
            ('bitrate (bit/s)', str(self._values['can_bitrate'])),
            ('SYNC period (s)', f'{self._values["sync_period"]:g}'),
            ('SYNC thread scheduling', self.master.sync_scheduling),
            ('SYNC cycles', str(bus.sync_cycles)), ('missed SYNCs', str(bus.missed_syncs)),
            # The bridge's own lateness: a stalled bridge is not evidence against a drive.
            ('SYNC lateness (s)', f'{self.master.take_sync_lateness():.3f}'),
            ('receive thread age (s)', f'{age:.3f}' if math.isfinite(
                age := self.master.receive_age()) else 'never'),
            ('frames rx', str(bus.frames_rx)), ('frames tx', str(bus.frames_tx)),
            ('mean bus load (worst-case bits)', f'{100.0 * load:.1f} %'),
            ('bad frames', str(bad_total)),
        ]
        pairs += [(f'bad frames: {kind}', str(bus.bad_frames.get(kind, 0)))
                  for kind in (*BAD_FRAME_KINDS, 'handler_error')]
        pairs += [
            ('send errors', str(bus.send_errors)), ('receive errors', str(bus.receive_errors)),
            ('reopen count', str(bus.reopen_count)), ('last error', bus.last_error or 'none'),
            ('rejected commands', str(bus.rejected_commands)),
        ]
        return DiagnosticStatus(
            level=level, name=f'{prefix}: can bus', message='; '.join(notes) or 'ok',
            hardware_id=f'{bus.interface}:{bus.channel}',
            values=[KeyValue(key=k, value=v) for k, v in pairs])

    def diagnostics(self) -> DiagnosticArray:
        """The current /diagnostics message (drives 1..3, then the bus)."""
        now = time.monotonic()
        prefix = self.get_fully_qualified_name().lstrip('/')
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self._drive_status(d, prefix, now) for d in self.master.drive_snapshots()]
        array.status.append(self._bus_status(self.master.bus_snapshot(), prefix, now))
        return array

    def _publish_diagnostics(self) -> None:
        if self._publishing:  # from configure to cleanup
            self._diagnostics_pub.publish(self.diagnostics())

    # ================================================================== shutdown
    def destroy_node(self) -> None:
        """Halt, then disable the drives; stop SYNC, heartbeat, receiving and the bus.

        In any lifecycle state, without a transition (the context may be shut down
        already, e.g. after SIGINT, so no transition event could be published).
        """
        if not getattr(self, '_destroyed', True):
            self._destroyed = True
            with self._lifecycle_lock:
                self._active = False
                self._stop_master()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of the ``can_bridge`` executable."""
    # Everything built before spinning lives as long as the process: gc.freeze keeps it
    # out of the cyclic garbage collector, whose full passes would otherwise stall the
    # SYNC thread for tens of milliseconds.
    # Services wait for the SYNC thread: they run in worker threads, everything else in the
    # spinning thread (rclpy's MultiThreadedExecutor made command -> RPDO p99 at 100 Hz
    # 16.8 ms against 11.7 ms, bench_can --ros).
    run_node(CanBridgeNode, args, make_executor=ServiceWorkerExecutor,
             before_spin=lambda node: gc.freeze())

if __name__ == '__main__':
    main()
