"""End to end: drive simulator + CAN bridge + fault monitor in one process.

Each test gets its own python-can ``virtual`` channel, a :class:`DriveSimulator` on it, a
:class:`CanBridgeNode`, a :class:`FaultMonitorNode` and a probe node (the role of the
controller: commands, the ``fault``/``workspace`` subscriptions, service clients), spun
by a multi-threaded executor in a background thread. Faults are injected into the
simulated drives; the tests check what the monitor publishes.

Run inside the private network namespace (see conftest.py)::

    unshare -rn sh -c 'ip link set lo up; ip route add 224.0.0.0/4 dev lo; \
        CANFIELD_NETNS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
        .venv/bin/python -m pytest test/test_fault_scenarios.py -q'
"""
from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable

import numpy as np
import pytest

import harness
from canfield_ros.ros.config import load_geometry_and_limits

JOINTS = ['theta1', 'theta2', 'theta3']
COUNT = 2 * math.pi / (1048576 * 100)  # rad per encoder count (config/drives.yaml)


class Scenario:
    """Simulator, bridge, fault monitor and a probe node on one virtual CAN channel."""

    def __init__(self, context: Any, bridge_overrides: dict[str, Any] | None = None) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import JointState, PointCloud2
        from std_srvs.srv import Trigger

        from canfield_ros.nodes.can_bridge import CanBridgeNode
        from canfield_ros.fieldbus.drive_simulator import DriveSimulator
        from canfield_ros.nodes.fault_monitor import FaultMonitorNode
        from canfield_ros.ros.qos import LATCHED_QOS

        self.channel = harness.unique_channel('fault')
        self.sim = DriveSimulator(interface='virtual', channel=self.channel).start()
        overrides = {'can_interface': 'virtual', 'can_channel': self.channel,
                     **(bridge_overrides or {})}
        self.bridge = CanBridgeNode(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        self.monitor = FaultMonitorNode(context=context)
        self.probe = rclpy.create_node('scenario_probe', namespace='/canfield', context=context)
        self.lock = threading.RLock()
        self.faults: list[tuple[float, Any]] = []
        self.clouds: list[tuple[float, Any]] = []
        self.probe.create_subscription(DiagnosticStatus, 'fault', self._record(self.faults),
                                       LATCHED_QOS)
        self.probe.create_subscription(PointCloud2, 'workspace', self._record(self.clouds),
                                       LATCHED_QOS)
        self.command_pub = self.probe.create_publisher(JointState, 'joint_command', 10)
        # The bridge's services are private to it; clear_fault is the monitor's.
        self.clients = {name: self.probe.create_client(Trigger, service) for name, service in (
            ('enable', 'can_bridge/enable'), ('halt', 'can_bridge/halt'),
            ('recover', 'can_bridge/recover'), ('clear_fault', 'clear_fault'))}
        self.spinner = harness.Spinner(context)
        for node in (self.bridge, self.monitor, self.probe):
            self.spinner.add(node)
        self.wait_for(lambda: self.faults and self.clouds, 5.0, 'the nominal workspace')

    def close(self) -> None:
        self.spinner.shutdown()  # stops spinning before the executor and the nodes go
        self.sim.stop()

    def _record(self, bucket: list) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            with self.lock:
                bucket.append((time.monotonic(), msg))
        return callback

    # -- helpers ---------------------------------------------------------------------
    def wait_for(self, predicate: Callable[[], Any], timeout: float, what: str) -> None:
        """:func:`harness.wait_for`, the predicate read under the recording lock."""
        def locked() -> Any:
            with self.lock:
                return predicate()
        harness.wait_for(locked, timeout, what)

    def call(self, name: str, timeout: float = 5.0) -> Any:
        return harness.call_service(None, self.clients[name], timeout=timeout, period=0.005)

    def enable(self) -> None:
        response = self.call('enable')
        assert response.success, response.message

    def command(self, positions) -> None:
        from sensor_msgs.msg import JointState

        self.command_pub.publish(JointState(name=JOINTS, position=[float(p) for p in positions]))

    def true_angle(self, motor: int) -> float:
        return self.sim.drive(motor).true_angle

    def true_angles(self) -> np.ndarray:
        return np.array([self.true_angle(k) for k in (1, 2, 3)])

    def wait_until_at(self, positions, timeout: float = 5.0) -> None:
        self.wait_for(lambda: np.allclose(self.true_angles(), positions, atol=2e-3), timeout,
                      f'the motors at {positions}')

    def fault(self) -> tuple[float, Any]:
        with self.lock:
            return self.faults[-1]

    def values(self) -> dict[str, str]:
        return {kv.key: kv.value for kv in self.fault()[1].values}

    def level(self) -> int:
        return self.fault()[1].level[0]

    def stuck(self) -> str:
        return self.values()['stuck_motors']


@pytest.fixture
def scenario(ros_context):
    s = Scenario(ros_context)
    try:
        yield s
    finally:
        s.close()


def reduced_points(motor: int, angle: float) -> np.ndarray:
    from canfield_ros.core.workspace import direction_grid, reduced_workspace
    from canfield_ros.ros.workspace_msgs import workspace_points

    geometry, limits = load_geometry_and_limits()
    return workspace_points(reduced_workspace(geometry, limits, motor, angle,
                                              direction_grid(45, 180)))


def nominal_points() -> np.ndarray:
    """The nominal workspace cloud the core computes on the monitor's grid (the defaults)."""
    from canfield_ros.core.workspace import direction_grid, nominal_workspace
    from canfield_ros.ros.workspace_msgs import workspace_points

    geometry, limits = load_geometry_and_limits()
    return workspace_points(nominal_workspace(geometry, limits, direction_grid(45, 180)))


def check_fault_and_workspace(scenario: Scenario, motor: int, angle: float) -> dict[str, str]:
    """The fault names ``motor`` stuck at ~``angle``; the cloud is the core's answer."""
    from diagnostic_msgs.msg import DiagnosticStatus

    from canfield_ros.ros.workspace_msgs import points_from_point_cloud

    scenario.wait_for(lambda: scenario.stuck() == str(motor), 3.0, f'motor {motor} stuck')
    values = scenario.values()
    assert scenario.level() == DiagnosticStatus.ERROR[0]
    assert values['motor'] == str(motor)
    stuck_angle = float(values['stuck_angle'])
    # Where the motor had settled when its drive went silent (the lag leaves a few urad).
    assert stuck_angle == pytest.approx(angle, abs=5e-5)
    expected = reduced_points(motor, stuck_angle)
    scenario.wait_for(lambda: scenario.clouds[-1][1].width == expected.shape[0]
                      and scenario.clouds[-1][0] >= scenario.fault()[0], 2.0, 'reduced cloud')
    np.testing.assert_allclose(points_from_point_cloud(scenario.clouds[-1][1]), expected,
                               atol=1e-6)
    return values


# ---------------------------------------------------------------------- blockages
@pytest.mark.parametrize('motor, angle, reported', [
    (1, 1.6, False), (2, 2.45, True), (3, 1.25, False), (1, 2.6, True)])
def test_blockage_during_a_slew_is_detected(scenario, motor, angle, reported):
    scenario.enable()
    start, goal = [2.0, 2.0, 2.0], [2.0, 2.0, 2.0]
    goal[motor - 1] = 2.9 if angle > 2.0 else 1.0
    other = motor % 3  # another motor slews too
    goal[other] = 1.2
    scenario.wait_until_at(start)
    scenario.sim.drive(motor).inject_blockage(angle, reported=reported)
    scenario.command(goal)
    scenario.wait_for(lambda: abs(scenario.true_angle(motor) - angle) < 1e-9, 3.0, 'the jam')
    jammed = time.monotonic()
    values = check_fault_and_workspace(scenario, motor, angle)
    cause = values['cause']
    if reported:
        assert 'EMCY 0x7121' in cause
    else:
        assert 'torque saturated' in cause or 'following error' in cause
        assert time.monotonic() - jammed < 1.0
    assert float(values['detection_latency']) < 0.5
    # The healthy motor goes on to its goal.
    scenario.wait_for(lambda: abs(scenario.true_angle(other + 1) - 1.2) < 2e-3, 3.0,
                      'the healthy motor at its goal')
    assert scenario.stuck() == str(motor)


@pytest.mark.parametrize('motor, angle, reported', [(2, 1.3, False), (3, 2.8, True)])
def test_blockage_at_rest_is_detected(scenario, motor, angle, reported):
    scenario.enable()
    target = [2.0, 2.0, 2.0]
    target[motor - 1] = angle
    scenario.command(target)
    scenario.wait_until_at(target)
    time.sleep(0.2)
    assert scenario.stuck() == ''
    scenario.sim.drive(motor).inject_blockage(None, reported=reported)
    values = check_fault_and_workspace(scenario, motor, scenario.true_angle(motor))
    assert ('EMCY 0x7121' in values['cause']) == reported


def check_drive_fault(scenario: Scenario, motor: int, kind: str, timeout: float = 3.0
                      ) -> dict[str, str]:
    """The fault names ``motor``'s drive fault of ``kind``; no motor stuck, no new cloud."""
    from diagnostic_msgs.msg import DiagnosticStatus

    clouds = len(scenario.clouds)
    scenario.wait_for(lambda: str(motor) in scenario.values()['faulted_motors'].split(','),
                      timeout, f'a drive fault of motor {motor}')
    values = scenario.values()
    assert scenario.level() == DiagnosticStatus.ERROR[0]
    assert values['stuck_motors'] == '' and values['motor'] == '', values
    assert f'{motor}: {kind}: ' in values['drive_faults'], values
    assert values['fault_class'] == kind or ',' in values['faulted_motors'], values
    time.sleep(0.2)
    assert len(scenario.clouds) == clouds, 'the workspace changed on a drive fault'
    return values


def test_heartbeat_loss_is_a_communication_fault_not_a_stuck_motor(scenario):
    """Issue 11, item 2: a silent drive is a communication fault (held until it is heard
    again and recovered); the workspace stays nominal."""
    scenario.enable()
    scenario.command([2.0, 1.8, 2.0])
    scenario.wait_until_at([2.0, 1.8, 2.0])
    time.sleep(0.1)
    lost_at = time.monotonic()
    scenario.sim.drive(2).inject_heartbeat_loss()
    values = check_drive_fault(scenario, 2, 'communication')
    assert 'heartbeat lost' in values['drive_faults']
    assert time.monotonic() - lost_at >= 0.35
    response = scenario.call('clear_fault')
    assert not response.success and 'heartbeat lost' in response.message


def test_a_quick_reboot_mid_slew_is_reported_and_held(scenario):
    """Issue 11, item 3: a drive power-cycled for 0.15 s mid-slew drops out of control in
    the bridge; the monitor reports it (class reboot) until recover."""
    from diagnostic_msgs.msg import DiagnosticStatus

    scenario.enable()
    scenario.wait_until_at([2.0, 2.0, 2.0])
    scenario.command([2.0, 2.9, 2.0])
    scenario.wait_for(lambda: scenario.true_angle(2) > 2.2, 3.0, 'the slew')
    scenario.sim.drive(2).power_cycle(off_time=0.15)
    values = check_drive_fault(scenario, 2, 'reboot')
    assert 'rebooted while enabled' in values['drive_faults']
    # Held (the bridge keeps the drive out of control) until recover.
    time.sleep(0.5)
    assert scenario.values()['faulted_motors'] == '2'
    assert scenario.call('recover').success
    scenario.wait_for(lambda: scenario.level() == DiagnosticStatus.OK[0], 3.0, 'fault OK')
    assert scenario.values()['faulted_motors'] == '' and scenario.stuck() == ''


def test_clear_fault_only_after_the_drive_recovered(scenario):
    from diagnostic_msgs.msg import DiagnosticStatus

    from canfield_ros.ros.workspace_msgs import points_from_point_cloud

    scenario.enable()
    scenario.wait_until_at([2.0, 2.0, 2.0])
    scenario.sim.drive(1).inject_blockage(None, reported=True)
    check_fault_and_workspace(scenario, 1, 2.0)
    response = scenario.call('clear_fault')
    assert not response.success and 'motor 1' in response.message
    scenario.sim.drive(1).clear_blockage()
    response = scenario.call('clear_fault')  # the drive is still in FAULT
    assert not response.success and ('FAULT' in response.message or 'EMCY' in response.message)
    assert scenario.call('recover').success
    # The next diagnostics show the drive enabled again.
    deadline = time.monotonic() + 2.0
    while not (response := scenario.call('clear_fault')).success:
        assert time.monotonic() < deadline, response.message
        time.sleep(0.05)
    scenario.wait_for(lambda: scenario.level() == DiagnosticStatus.OK[0], 2.0, 'fault OK')
    nominal = nominal_points()
    scenario.wait_for(lambda: scenario.clouds[-1][1].width == nominal.shape[0], 2.0,
                      'the nominal workspace')
    np.testing.assert_allclose(points_from_point_cloud(scenario.clouds[-1][1]), nominal,
                               atol=1e-6)
    # The recovered motor moves again and raises no alarm.
    scenario.command([1.5, 2.3, 2.0])
    scenario.wait_until_at([1.5, 2.3, 2.0])
    time.sleep(0.1)
    assert scenario.stuck() == ''


def test_two_stuck_motors_leave_no_workspace(scenario):
    scenario.enable()
    scenario.wait_until_at([2.0, 2.0, 2.0])
    scenario.sim.drive(3).inject_blockage(None, reported=False)
    check_fault_and_workspace(scenario, 3, 2.0)
    scenario.sim.drive(1).inject_blockage(None, reported=True)
    scenario.wait_for(lambda: scenario.stuck() == '3,1', 3.0, 'two motors stuck')
    values = scenario.values()
    assert values['motor'] == '3' and 'fixed' in values['cause']
    scenario.wait_for(lambda: scenario.clouds[-1][1].width == 0, 2.0, 'an empty cloud')


def test_no_false_alarm_over_random_full_speed_slews_halt_and_enable(scenario):
    rng = np.random.default_rng(2)
    scenario.enable()
    for k in range(12):
        scenario.command(rng.uniform(0.4, 3.0, 3))
        time.sleep(rng.uniform(0.2, 0.9))  # often retargeted mid-slew: reversals
    scenario.command([0.5, 3.0, 1.0])
    time.sleep(0.7)
    assert scenario.call('halt').success  # a commanded stop at full speed
    time.sleep(0.5)
    scenario.enable()  # clears the halt, restarts from the measured position
    scenario.command([2.0, 2.0, 2.0])
    scenario.wait_until_at([2.0, 2.0, 2.0])
    time.sleep(0.2)
    assert len(scenario.faults) == 1 and scenario.stuck() == ''
