"""Fault monitor node through real rclpy publishers, subscribers and service clients.

Synthetic ``joint_states``/``joint_setpoints``/``/diagnostics`` stand in for the CAN
bridge (test_fault_scenarios.py runs the real one). Run inside the private network
namespace (see conftest.py)::

    unshare -rn sh -c 'ip link set lo up; ip route add 224.0.0.0/4 dev lo; \
        CANFIELD_NETNS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
        .venv/bin/python -m pytest test/test_fault_monitor_node.py -q'
"""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

import harness
from canfield_ros.ros.config import load_geometry_and_limits, load_parameters

CONFIG = Path(__file__).resolve().parent.parent / 'config'
JOINTS = ['theta1', 'theta2', 'theta3']
FAULT_KEYS = ['motor', 'stuck_angle', 'stuck_motors', 'stuck_angles', 'cause', 'time',
              'detection_latency', 'reachable_fraction', 'tilt_range', 'azimuth_range',
              'plunge_range', 'fault_class', 'faulted_motors', 'drive_faults']


def test_parameter_defaults_equal_the_config_files():
    from canfield_ros.nodes.fault_monitor import DEFAULT_PARAMETERS, parameter_descriptors

    own = load_parameters(CONFIG / 'fault_monitor.yaml', '/canfield/fault_monitor')
    geometry = load_parameters(CONFIG / 'geometry.yaml', '/canfield/fault_monitor')
    assert set(DEFAULT_PARAMETERS) == set(own) | set(geometry)
    for name, value in {**own, **geometry}.items():
        assert DEFAULT_PARAMETERS[name] == value, name
    descriptors = parameter_descriptors()
    assert set(descriptors) == set(DEFAULT_PARAMETERS)
    for name, descriptor in descriptors.items():
        assert descriptor.description, name
        if isinstance(DEFAULT_PARAMETERS[name], float):
            assert descriptor.floating_point_range or descriptor.read_only, name
    assert descriptors['geometry.b'].read_only and descriptors['base_frame_id'].read_only
    assert not descriptors['following_error_window'].read_only


class Probe:
    """The monitor under test plus a probe node standing in for bridge and controller."""

    def __init__(self, context: Any, overrides: dict[str, Any] | None = None) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import JointState, PointCloud2
        from std_srvs.srv import Trigger
        from visualization_msgs.msg import Marker

        from canfield_ros.nodes.fault_monitor import FaultMonitorNode
        from canfield_ros.ros.qos import DIAGNOSTICS_QOS, FEEDBACK_QOS, LATCHED_QOS

        self.monitor = FaultMonitorNode(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in (overrides or {}).items()])
        self.node = rclpy.create_node('probe', namespace='/canfield', context=context)
        self.lock = threading.RLock()
        self.faults: list[Any] = []
        self.clouds: list[Any] = []
        self.markers: list[Any] = []
        self.monitor_diagnostics: list[Any] = []
        self.node.create_subscription(DiagnosticStatus, 'fault', self._append(self.faults),
                                      LATCHED_QOS)
        self.node.create_subscription(PointCloud2, 'workspace', self._append(self.clouds),
                                      LATCHED_QOS)
        self.node.create_subscription(Marker, 'workspace_marker', self._append(self.markers),
                                      LATCHED_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      DIAGNOSTICS_QOS)
        self.states_pub = self.node.create_publisher(JointState, 'joint_states', FEEDBACK_QOS)
        self.setpoints_pub = self.node.create_publisher(JointState, 'joint_setpoints',
                                                        FEEDBACK_QOS)
        self.diagnostics_pub = self.node.create_publisher(DiagnosticArray, '/diagnostics',
                                                          DIAGNOSTICS_QOS)
        self.clear_client = self.node.create_client(Trigger, 'clear_fault')
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.monitor)
        self.executor.add_node(self.node)
        self.spinning = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.t = time.time()  # stamps: ROS (system) time, as the bridge stamps them

    def _spin(self) -> None:
        while self.spinning:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.spinning = False  # stop spinning before the executor goes away
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.monitor.destroy_node()

    def _append(self, bucket: list) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            with self.lock:
                bucket.append(msg)
        return callback

    def _on_diagnostics(self, msg: Any) -> None:
        with self.lock:
            self.monitor_diagnostics += [s for s in msg.status
                                         if s.name == 'canfield/fault_monitor']

    # -- inputs ----------------------------------------------------------------------
    def cycle(self, position, velocity, setpoint, effort=(0.0, 0.0, 0.0),
              names=JOINTS, stamp_offset=0.0, stamped=True) -> None:
        from builtin_interfaces.msg import Time
        from sensor_msgs.msg import JointState

        self.t = max(time.time(), self.t + 1e-3)
        stamp = Time(sec=int(self.t), nanosec=int(self.t % 1 * 1e9))
        states = JointState(name=list(names), position=[float(v) for v in position],
                            velocity=[float(v) for v in velocity],
                            effort=[float(v) for v in effort])
        states.header.stamp = stamp
        setpoints = JointState(name=list(names), position=[float(v) for v in setpoint])
        setpoints.header.stamp = Time(sec=stamp.sec, nanosec=stamp.nanosec) \
            if not stamp_offset else Time(sec=stamp.sec + 1, nanosec=stamp.nanosec)
        if not stamped:
            states.header.stamp = setpoints.header.stamp = Time()
        self.states_pub.publish(states)
        self.setpoints_pub.publish(setpoints)

    def cycles(self, seconds: float, *args, **kwargs) -> None:
        for _ in range(int(round(seconds / 0.01))):
            self.cycle(*args, **kwargs)
            time.sleep(0.01)

    def report(self, motor: int, **values: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        base = {'CiA 402 state': 'OPERATION_ENABLED', 'statusword': '0x1237',
                'controlword': '0x000F', 'last EMCY': 'none', 'heartbeat age (s)': '0.040',
                'position (rad)': '1.500000'}
        base.update({k.replace('_', ' '): v for k, v in values.items()})
        status = DiagnosticStatus(name=f'canfield/can_bridge: motor{motor}',
                                  values=[KeyValue(key=k, value=v) for k, v in base.items()])
        array = DiagnosticArray(status=[status])
        now = time.time()
        array.header.stamp.sec = int(now)
        array.header.stamp.nanosec = int(now % 1 * 1e9)
        self.diagnostics_pub.publish(array)

    # -- outputs ---------------------------------------------------------------------
    def wait_for(self, predicate: Callable[[], bool], timeout: float = 5.0,
                 what: str = '') -> None:
        """:func:`harness.wait_for`, the predicate read under the recording lock."""
        def locked() -> bool:
            with self.lock:
                return predicate()
        harness.wait_for(locked, timeout, what or str(predicate), period=0.01)

    def fault_values(self, index: int = -1) -> dict[str, str]:
        with self.lock:
            return {kv.key: kv.value for kv in self.faults[index].values}

    def clear(self) -> Any:
        return harness.call_service(None, self.clear_client, timeout=5.0, period=0.01)


@pytest.fixture
def probe(ros_context):
    p = Probe(ros_context)
    try:
        yield p
    finally:
        p.close()


def level(status) -> int:
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def cloud_points(cloud) -> np.ndarray:
    from canfield_ros.ros.workspace_msgs import points_from_point_cloud

    return points_from_point_cloud(cloud)


def expected_points(stuck_motor=None, stuck_angle=None) -> np.ndarray:
    from canfield_ros.core.workspace import direction_grid, nominal_workspace, reduced_workspace
    from canfield_ros.ros.workspace_msgs import workspace_points

    geometry, limits = load_geometry_and_limits()
    grid = direction_grid(45, 180)
    if stuck_motor is None:
        return workspace_points(nominal_workspace(geometry, limits, grid))
    return workspace_points(reduced_workspace(geometry, limits, stuck_motor, stuck_angle, grid))


# ---------------------------------------------------------------------- start-up
def test_nominal_workspace_is_latched_for_late_joiners(probe):
    from diagnostic_msgs.msg import DiagnosticStatus
    from visualization_msgs.msg import Marker

    probe.wait_for(lambda: probe.faults and probe.clouds and probe.markers, what='latched')
    fault = probe.faults[-1]
    assert fault.name == 'canfield/fault_monitor' and level(fault) == DiagnosticStatus.OK[0]
    assert [kv.key for kv in fault.values] == FAULT_KEYS
    values = probe.fault_values()
    assert values['motor'] == values['stuck_motors'] == values['cause'] == ''
    assert float(values['reachable_fraction']) == pytest.approx(0.7275, abs=5e-3)
    assert len(values['tilt_range'].split(',')) == 2
    cloud = probe.clouds[-1]
    assert cloud.header.frame_id == 'canfield_base'
    assert [f.name for f in cloud.fields] == ['x', 'y', 'z', 'tilt', 'azimuth', 'plunge']
    np.testing.assert_allclose(cloud_points(cloud), expected_points(), atol=1e-6)
    marker = probe.markers[-1]
    assert marker.type == Marker.POINTS and len(marker.points) == cloud.width
    assert marker.header.frame_id == 'canfield_base'
    probe.wait_for(lambda: probe.monitor_diagnostics, what='status on /diagnostics')


# ---------------------------------------------------------------------- detection
def test_saturated_torque_at_standstill_publishes_the_reduced_workspace(probe):
    from diagnostic_msgs.msg import DiagnosticStatus

    probe.wait_for(lambda: probe.clouds, what='nominal cloud')
    at_rest = [2.0, 1.7, 2.2]
    probe.cycles(0.3, at_rest, [0, 0, 0], at_rest, effort=[0.1, 0.0, -0.1])
    assert len(probe.faults) == 1  # no alarm at rest
    probe.cycles(0.1, at_rest, [0, 0, 0], at_rest, effort=[0.1, -4.0, -0.1])
    probe.wait_for(lambda: len(probe.faults) >= 2 and len(probe.clouds) >= 2, what='fault')
    fault = probe.faults[-1]
    assert level(fault) == DiagnosticStatus.ERROR[0]
    values = probe.fault_values()
    assert [kv.key for kv in fault.values] == FAULT_KEYS
    assert values['motor'] == values['stuck_motors'] == '2'
    assert float(values['stuck_angle']) == 1.7 and values['stuck_angles'] == repr(1.7)
    assert 'torque saturated' in values['cause'] and 'zero velocity' in values['cause']
    assert 0.0 <= float(values['detection_latency']) < 1.0
    assert float(values['time']) > 0
    expected = expected_points(2, 1.7)
    np.testing.assert_allclose(cloud_points(probe.clouds[-1]), expected, atol=1e-6)
    assert len(probe.markers[-1].points) == expected.shape[0]
    from canfield_ros.core.workspace import direction_grid, reduced_workspace

    geometry, limits = load_geometry_and_limits()
    reduced = reduced_workspace(geometry, limits, 2, 1.7, direction_grid(45, 180))
    assert float(values['reachable_fraction']) == reduced.reachable_fraction
    assert values['plunge_range'] == ','.join(repr(v) for v in reduced.extents['plunge_range'])
    probe.wait_for(lambda: any(level(s) == DiagnosticStatus.ERROR[0]
                               for s in probe.monitor_diagnostics), what='ERROR on /diagnostics')
    # Latched: later samples change nothing.
    count = len(probe.faults)
    probe.cycles(0.1, at_rest, [0, 0, 0], at_rest, effort=[0.1, -4.0, -0.1])
    time.sleep(0.1)
    assert len(probe.faults) == count


def test_following_error_at_standstill_is_detected_and_lag_in_motion_is_not(probe):
    probe.wait_for(lambda: probe.clouds, what='nominal cloud')
    # A slew lags by 0.08 rad but moves: no alarm.
    probe.cycles(0.3, [1.0, 1.5, 2.0], [2.0, 0.0, 0.0], [1.08, 1.5, 2.0], effort=[1, 0, 0])
    # Mismatched stamps are not paired, names in another order are reordered.
    probe.cycles(0.1, [1.0, 1.5, 2.0], [0, 0, 0], [1.2, 1.5, 2.0], effort=[2, 0, 0],
                 stamp_offset=1.0)
    assert len(probe.faults) == 1
    probe.cycles(0.1, [2.0, 1.5, 1.0], [0, 0, 0], [2.0, 1.5, 1.2], effort=[0, 0, 2.0],
                 names=['theta2', 'theta1', 'theta3'])
    probe.wait_for(lambda: len(probe.faults) >= 2, what='fault')
    values = probe.fault_values()
    assert values['motor'] == '3' and float(values['stuck_angle']) == 1.0
    assert values['cause'].startswith('following error 0.200 rad for 0.03')


def test_unstamped_feedback_is_paired_on_arrival(probe):
    probe.wait_for(lambda: probe.clouds, what='nominal cloud')
    at_rest = [2.0, 1.7, 2.2]
    probe.cycles(0.2, at_rest, [0, 0, 0], at_rest, stamped=False)
    assert len(probe.faults) == 1
    probe.cycles(0.1, at_rest, [0, 0, 0], at_rest, effort=[0, 0, 4.0], stamped=False)
    probe.wait_for(lambda: probe.fault_values()['motor'] == '3', what='fault')


def test_drive_report_clear_fault_and_heartbeat(probe):
    from diagnostic_msgs.msg import DiagnosticStatus

    probe.wait_for(lambda: probe.clouds, what='nominal cloud')
    at_rest = [2.1, 1.6, 1.9]
    probe.cycles(0.1, at_rest, [0, 0, 0], at_rest)
    response = probe.clear()
    assert response.success and 'nothing to clear' in response.message
    probe.report(1, CiA_402_state='FAULT', last_EMCY='0x7121 motor blocked')
    probe.wait_for(lambda: len(probe.faults) >= 2 and len(probe.clouds) >= 2, what='fault')
    values = probe.fault_values()
    assert values['motor'] == '1' and values['cause'] == 'EMCY 0x7121 motor blocked'
    assert float(values['stuck_angle']) == 2.1 and values['fault_class'] == 'stuck'
    assert values['faulted_motors'] == ''  # the stuck motor's drive fault is no hold
    np.testing.assert_allclose(cloud_points(probe.clouds[-1]), expected_points(1, 2.1),
                               atol=1e-6)
    # Refused while the drive still reports the fault.
    response = probe.clear()
    assert not response.success and 'EMCY 0x7121' in response.message
    assert 'recover' in response.message
    # Recovered: the EMCY is cleared and the drive is enabled again.
    probe.report(1, last_EMCY='0x7121 motor blocked (cleared)')
    time.sleep(0.2)
    response = probe.clear()
    assert response.success, response.message
    probe.wait_for(lambda: level(probe.faults[-1]) == DiagnosticStatus.OK[0], what='OK')
    probe.wait_for(lambda: len(probe.clouds) >= 3, what='nominal again')
    np.testing.assert_allclose(cloud_points(probe.clouds[-1]), expected_points(), atol=1e-6)
    assert probe.fault_values()['motor'] == ''
    # A drive that stops sending heartbeats has a communication fault, not a stuck motor
    # (issue 11, item 2): the workspace stays nominal. Its age counts once the bridge's
    # feedback has run for the heartbeat time-out.
    clouds = len(probe.clouds)
    probe.cycles(0.5, at_rest, [0, 0, 0], at_rest)
    probe.report(3, **{'heartbeat age (s)': '0.600'})
    probe.wait_for(lambda: probe.fault_values()['faulted_motors'] == '3', what='heartbeat fault')
    values = probe.fault_values()
    assert level(probe.faults[-1]) == DiagnosticStatus.ERROR[0]
    assert values['fault_class'] == 'communication' and values['motor'] == ''
    assert values['drive_faults'] == '3: communication: heartbeat lost (0.60 s old)'
    assert 'not a stuck motor' in probe.faults[-1].message
    response = probe.clear()
    assert not response.success and 'heartbeat lost' in response.message
    # Heard again: the fault clears by itself; the workspace never changed.
    probe.cycles(0.05, at_rest, [0, 0, 0], at_rest)
    probe.report(3)
    probe.wait_for(lambda: level(probe.faults[-1]) == DiagnosticStatus.OK[0], what='healed')
    assert probe.fault_values()['faulted_motors'] == '' and len(probe.clouds) == clouds


def test_a_heartbeat_age_from_a_stalled_bridge_is_no_fault(probe):
    """Issue 11, item 1: a report whose feedback stopped (the bridge stalled) ages every
    drive; no fault, no stuck motor."""
    probe.wait_for(lambda: probe.clouds, what='nominal cloud')
    at_rest = [2.1, 1.6, 1.9]
    probe.cycles(0.5, at_rest, [0, 0, 0], at_rest)
    time.sleep(0.9)  # the bridge is stalled: no feedback
    for motor in (1, 2, 3):
        probe.report(motor, **{'heartbeat age (s)': '0.950'})
    probe.cycles(0.2, at_rest, [0, 0, 0], at_rest)
    for motor in (1, 2, 3):
        probe.report(motor, **{'heartbeat age (s)': '0.400'})
    probe.cycles(0.1, at_rest, [0, 0, 0], at_rest)
    assert len(probe.faults) == 1 and len(probe.clouds) == 1
    assert probe.fault_values()['faulted_motors'] == ''


def test_the_bridges_own_lateness_is_no_fault(probe):
    """The bridge reports its SYNC thread 0.5 s late in the same array as inflated
    heartbeat ages: no drive fault (its feedback looked continuous to the monitor)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    probe.wait_for(lambda: probe.clouds, what='nominal cloud')
    at_rest = [2.1, 1.6, 1.9]
    probe.cycles(0.5, at_rest, [0, 0, 0], at_rest)
    drives = [DiagnosticStatus(name=f'canfield/can_bridge: motor{m}', values=[
        KeyValue(key='CiA 402 state', value='OPERATION_ENABLED'),
        KeyValue(key='heartbeat age (s)', value='0.550')]) for m in (1, 2, 3)]
    bus = DiagnosticStatus(name='canfield/can_bridge: can bus', values=[
        KeyValue(key='SYNC lateness (s)', value='0.500'),
        KeyValue(key='receive thread age (s)', value='0.001')])
    array = DiagnosticArray(status=[*drives, bus])
    now = time.time()
    array.header.stamp.sec, array.header.stamp.nanosec = int(now), int(now % 1 * 1e9)
    probe.diagnostics_pub.publish(array)
    probe.cycles(0.1, at_rest, [0, 0, 0], at_rest)
    assert len(probe.faults) == 1 and probe.fault_values()['faulted_motors'] == ''


def test_two_stuck_motors_fix_the_joint(probe):
    probe.wait_for(lambda: probe.clouds, what='nominal cloud')
    at_rest = [2.0, 1.7, 2.2]
    probe.cycles(0.1, at_rest, [0, 0, 0], at_rest, effort=[4.0, 0.0, 0.0])
    probe.wait_for(lambda: probe.fault_values()['motor'] == '1', what='first fault')
    first = probe.fault_values()
    probe.cycles(0.05, at_rest, [0, 0, 0], at_rest, effort=[4.0, 0.0, 0.0])
    probe.report(3, CiA_402_state='FAULT', last_EMCY='0x7121 motor blocked')
    probe.wait_for(lambda: probe.fault_values()['stuck_motors'] == '1,3', what='second fault')
    probe.wait_for(lambda: probe.clouds[-1].width == 0, what='empty cloud')
    values = probe.fault_values()
    assert values['motor'] == '1' and values['stuck_angles'] == f'{2.0!r},{2.2!r}'
    assert values['time'] == first['time']
    assert 'fixed' in values['cause'] and 'fixed' in probe.faults[-1].message
    assert float(values['reachable_fraction']) == 0.0 and values['tilt_range'] == ''
    assert len(probe.markers[-1].points) == 0
    response = probe.clear()
    assert not response.success and 'motor 1' in response.message
    assert 'motor 3' in response.message


def test_runtime_parameter_changes_are_validated(probe):
    from rclpy.parameter import Parameter

    monitor = probe.monitor
    result = monitor.set_parameters([Parameter('following_error_window', value=0.08)])[0]
    assert result.successful and monitor.detector.thresholds.following_error_window == 0.08
    result = monitor.set_parameters([Parameter('stall_velocity', value=-1.0)])[0]
    assert not result.successful
    result = monitor.set_parameters([Parameter('following_error_min_effort', value=5.0)])[0]
    assert not result.successful and 'stall_effort' in result.reason
    assert monitor.detector.thresholds.following_error_min_effort == 0.4
    result = monitor.set_parameters([Parameter('geometry.l', value=0.2)])[0]
    assert not result.successful
    result = monitor.set_parameters([Parameter('workspace_tilt_samples', value=10)])[0]
    assert not result.successful and 'read-only' in result.reason
    # Issue 11, item 6: in range, but faster than the heartbeats it watches.
    result = monitor.set_parameters([Parameter('heartbeat_timeout', value=0.001)])[0]
    assert not result.successful and 'drive_heartbeat_period' in result.reason
    result = monitor.set_parameters([Parameter('max_sample_gap', value=0.01)])[0]
    assert not result.successful and 'feedback_period' in result.reason
    assert monitor.detector.thresholds.heartbeat_timeout == 0.35


def test_bad_start_up_parameters_raise_value_errors(ros_context):
    from rclpy.parameter import Parameter

    from canfield_ros.nodes.fault_monitor import FaultMonitorNode

    for name, value, match in (('following_error_min_effort', 3.9, 'stall_effort'),
                               ('heartbeat_timeout', 0.001, 'drive_heartbeat_period'),
                               ('plunge_limits.upper', 0.5, 'plunge'),
                               ('base_frame_id', '', 'base_frame_id')):
        with pytest.raises(ValueError, match=match):
            node = FaultMonitorNode(context=ros_context,
                                    parameter_overrides=[Parameter(name, value=value)])
            node.destroy_node()
