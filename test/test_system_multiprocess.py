"""End-to-end tests across processes: every node its own process, as the launch file runs them.

The drive simulator, CAN bridge, controller and fault monitor run as
``python -m canfield_ros.nodes.<module>`` with the config/*.yaml files; DDS goes over loopback
and CAN over ``udp_multicast`` on a channel unique to each test. The test process is the
user: a ScenarioClient (commands, services, recording) and a probe node, spun in a
background thread. The motor blockage is injected through the simulator's ``fault.*``
parameters (:class:`canfield_ros.apps.scenario.ParameterInjector`); the simulator's ground
truth (``drive_sim/ground_truth``) shows what the motors really do.

Crashes are SIGKILL (no clean-up: the bridge's master heartbeat just stops); every
process still running at the end is stopped with SIGINT and must exit with status 0 and
no traceback. Runs only inside the private network namespace (see conftest.py)::

    CANFIELD_RUN_HIL=0 bash scripts/run_tests.sh test/test_system_multiprocess.py -q
"""
from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable

import numpy as np
import pytest

import harness
from harness import (MODULES, NAMESPACE, NodeProcesses, Spinner, graph_has, wait_for,  # noqa: F401
                     wait_for_services)

# Five Python processes share two cores here, and no rerun covers for that. The two
# flakes once absorbed by reruns had causes, fixed since (issue 11): the pybind11
# 'Unable to convert call argument' crash in rclpy's take_message was KeyboardInterrupt
# raised inside a message conversion on SIGINT (canfield_ros.ros.runner no longer raises on
# signals), and the false stall at start-up was a late bridge aging every drive's
# heartbeat (the monitor no longer counts an observer's stall against a drive, and a
# lost heartbeat is a drive fault, not a stuck motor).
pytestmark = [pytest.mark.ros]

JOINTS = ['theta1', 'theta2', 'theta3']
#: One encoder count of the configured drives (2^20 counts/rev, gear 100), rad.
COUNT = 2 * math.pi / (1048576 * 100.0)
#: "Within a few counts".
FEW_COUNTS = 5 * COUNT
#: How far the joint may settle from where it stood across a bridge restart, rad.
RESUME_TOLERANCE = FEW_COUNTS  # the re-enabled drive settles where it stood


# ======================================================================================
# The test process's ROS side
# ======================================================================================
class Probe:
    """Records what the system publishes, with the monotonic time of arrival."""

    def __init__(self, context, name: str = 'e2e_probe',
                 topics: tuple[str, ...] | None = None) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                               qos_profile_sensor_data)
        from sensor_msgs.msg import JointState, PointCloud2
        from trajectory_msgs.msg import JointTrajectory

        self.node = rclpy.create_node(name, namespace=NAMESPACE, context=context)
        self._lock = threading.Lock()
        self.topics: dict[str, list[tuple[float, Any]]] = {}
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                              history=HistoryPolicy.KEEP_LAST)
        for topic, kind, qos in (
                ('joint_states', JointState, qos_profile_sensor_data),
                ('joint_setpoints', JointState, qos_profile_sensor_data),
                ('drive_sim/ground_truth', JointState, qos_profile_sensor_data),
                ('joint_trajectory', JointTrajectory, reliable),
                ('/diagnostics', DiagnosticArray, reliable),
                ('fault', DiagnosticStatus, latched),
                ('workspace', PointCloud2, latched)):
            if topics is not None and topic not in topics:
                continue
            self.topics[topic] = []
            self.node.create_subscription(kind, topic, self._recorder(topic), qos)

    def _recorder(self, topic: str) -> Callable[[Any], None]:
        def record(message: Any) -> None:
            with self._lock:
                self.topics[topic].append((time.monotonic(), message))
        return record

    def since(self, topic: str, t0: float = -math.inf) -> list[tuple[float, Any]]:
        with self._lock:
            return [(t, m) for t, m in self.topics[topic] if t >= t0]

    def latest(self, topic: str) -> Any | None:
        with self._lock:
            return self.topics[topic][-1][1] if self.topics[topic] else None

    def truth(self) -> np.ndarray:
        """Latest true base angles (rad), NaN before any."""
        message = self.latest('drive_sim/ground_truth')
        return np.full(3, np.nan) if message is None else np.array(message.position)

    def truth_still(self, window: float = 0.2, tolerance: float = 1e-9) -> bool:
        """The true angles have not changed over the last ``window`` seconds."""
        now = time.monotonic()
        recent = self.since('drive_sim/ground_truth', now - window)
        if len(recent) < 5 or len(self.since('drive_sim/ground_truth')) <= len(recent):
            return False  # too few samples, or the window is not covered from its start
        positions = np.array([m.position for _, m in recent])
        velocities = np.array([m.velocity for _, m in recent])
        return bool(np.all(np.ptp(positions, axis=0) <= tolerance)
                    and np.all(np.abs(velocities[-1]) < 1e-9))

    def drive_statuses(self, t0: float = -math.inf) -> dict[int, dict[str, str]]:
        """Latest bridge status of each motor received after ``t0``: key -> value, plus
        'level'."""
        statuses: dict[int, dict[str, str]] = {}
        for _, array in self.since('/diagnostics', t0):
            for status in array.status:
                for motor in (1, 2, 3):
                    if status.name.endswith(f'can_bridge: motor{motor}'):
                        values = {kv.key: kv.value for kv in status.values}
                        values['level'] = int.from_bytes(status.level, 'little') \
                            if isinstance(status.level, bytes) else int(status.level)
                        statuses[motor] = values
        return statuses

    def paired_feedback(self, t0: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """(measured, setpoint) of the SYNC cycles received after ``t0`` (paired on stamp)."""
        def key(message):
            return message.header.stamp.sec, message.header.stamp.nanosec
        states = {key(m): np.array(m.position) for _, m in self.since('joint_states', t0)}
        pairs = []
        for _, message in self.since('joint_setpoints', t0):
            measured = states.get(key(message))
            if measured is not None:
                pairs.append((measured, np.array(message.position)))
        return pairs


def start_system(nodes: NodeProcesses, spinner: Spinner, context, names: tuple[str, ...],
                 probe_topics: tuple[str, ...] | None = None):
    """Start ``names`` as processes, wait until they serve; returns (client, probe)."""
    from canfield_ros.apps.scenario import ScenarioClient
    ready = {'drive_sim': 'drive_sim/power_cycle_motor1', 'can_bridge': 'can_bridge/enable',
             'controller': 'enable', 'fault_monitor': 'clear_fault'}
    # The bridge last, once the others are up: on 2 cores, the start-up of several Python
    # processes can stall its SYNC/heartbeat thread beyond a 300 ms consumer
    # time, and the drives would fault before the test begins.
    first = [n for n in names if n != 'can_bridge']
    nodes.start(*first)
    client = spinner.add(ScenarioClient(namespace=NAMESPACE, context=context))
    probe = Probe(context, topics=probe_topics)
    spinner.add(probe.node)
    wait_for_services(probe.node, [f'{NAMESPACE}/{ready[n]}' for n in first], nodes.check_alive)
    if 'can_bridge' in names:
        nodes.start('can_bridge')
        wait_for_services(probe.node, [f'{NAMESPACE}/{ready["can_bridge"]}'], nodes.check_alive)
    if 'can_bridge' in names:
        wait_for(lambda: client.latest_joints() is not None
                 and all(math.isfinite(v) for v in client.latest_joints()),
                 10.0, 'joint_states from the bridge', nodes.check_alive)
    if 'drive_sim' in names and 'drive_sim/ground_truth' in probe.topics:
        wait_for(lambda: np.all(np.isfinite(probe.truth())), 10.0, 'the ground truth', nodes.check_alive)
    if 'controller' in names and 'can_bridge' in names:
        # The controller hears the bridge (state/pointing follows joint_states); DDS
        # discovery between two processes can take a few seconds (announcement period).
        wait_for(lambda: bool(client.pointing_log), 15.0,
                 'the controller to hear the bridge', nodes.check_alive, period=0.02)
    # Services up does not mean every topic has matched: wait for the command paths
    # (topic, subscribing node, publishing node in another process or None).
    paths = []
    if 'controller' in names:
        paths.append(('command/base_angles', 'controller', None))
    if 'can_bridge' in names:
        paths.append(('joint_trajectory', 'can_bridge',
                      'controller' if 'controller' in names else None))
    for topic, subscriber, publisher in paths:
        wait_for(lambda: graph_has(probe.node, f'{NAMESPACE}/{topic}', subscriber, publisher),
                 10.0, f'{subscriber} on {topic}', nodes.check_alive, period=0.05)
    return client, probe


def enable(client, controller: bool = True) -> None:
    client.call('can_bridge/enable', timeout=10.0)
    if controller:
        client.call('enable')


class RecordingInjector:
    """A FaultInjector that remembers what it was asked to do."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.injected: list[tuple[int, float, bool]] = []

    def inject_blockage(self, motor: int, angle: float, reported: bool) -> None:
        self.injected.append((motor, angle, reported))
        self.inner.inject_blockage(motor, angle, reported)

    def clear_blockage(self, motor: int) -> None:
        self.inner.clear_blockage(motor)

    def blocked(self, motor: int) -> bool:
        return self.inner.blocked(motor)


# ======================================================================================
# Tests
# ======================================================================================
def test_failure_scenario_across_processes(nodes, spinner, ros_context):
    """The main job's scenario, every node its own process, the blockage via parameters."""
    from canfield_ros.apps.scenario import ParameterInjector, ScenarioOptions, run_failure_scenario

    client, _ = start_system(nodes, spinner, ros_context, MODULES, probe_topics=())
    injector = RecordingInjector(ParameterInjector(client))
    steps: list[str] = []
    try:
        report = run_failure_scenario(client, injector, ScenarioOptions(), steps.append)
    except RuntimeError as error:
        nodes.check_alive()
        raise AssertionError(f'scenario failed: {error}\nsteps:\n' + '\n'.join(steps)) from error
    nodes.stop_all()
    nodes.assert_clean_exits()

    summary = '\n'.join(report.steps)
    [(motor, jam, reported)] = injector.injected
    assert (motor, reported) == (2, False)
    assert report.stuck_motor == 2
    # The monitor's stuck angle is where the ground truth jammed, to the count.
    assert abs(report.stuck_angle - jam) <= FEW_COUNTS, summary
    # Timings belong to the benchmarks: only a loose bound (and a sane onset) here.
    assert -0.05 < report.detection_latency_s < 0.2, summary
    assert 0.0 < report.reachable_fraction_reduced < report.reachable_fraction_nominal
    assert report.max_pointing_error_normal_rad <= 1e-6, summary
    degraded = report.degraded_targets
    assert len(degraded) == ScenarioOptions().degraded_targets
    for target in degraded:
        assert target['achieved'] is not None, f'degraded target not executed: {target}'
        assert target['stuck_motor_motion_rad'] <= FEW_COUNTS, target
        if not target['projected']:
            assert target['error_rad'] <= 1e-6, target
    assert any(t['projected'] for t in degraded) and not all(t['projected'] for t in degraded)


def test_killed_bridge_stops_the_drives_and_a_new_bridge_resumes(nodes, spinner, ros_context):
    """SIGKILL the bridge mid-slew: the master heartbeat stops, the drives stop and fault;
    a new bridge + recover resumes from the measured positions without a jump."""
    client, probe = start_system(nodes, spinner, ros_context,
                                 ('drive_sim', 'can_bridge', 'controller'))
    enable(client)
    start = probe.truth()
    target = np.array([2.7, 2.7, 2.7])  # a pure plunge, 0.7 rad per motor
    client.command('base_angles', target)
    status = client.wait_status()
    assert status['result'] == 'accepted', status
    # Mid-motion: moving fast, and still well away (> max_tracking_error) from the target.
    # Both in one fresh sample, and the kill right after it: a check after the kill raced
    # with the bridge's own scheduling (a bridge stalled for a few cycles just before the
    # kill leaves the drives holding their last target, at rest: the drives did what they
    # should, but the test then killed a bridge at rest).
    def moving_fast() -> bool:
        message = probe.latest('drive_sim/ground_truth')
        return (message is not None and np.max(np.abs(np.array(message.position) - start)) > 0.1
                and np.max(np.abs(message.velocity)) > 0.2)
    wait_for(moving_fast, 5.0, 'the slew at speed', nodes.check_alive)
    moving = probe.latest('drive_sim/ground_truth')
    nodes.kill('can_bridge')
    killed_at = time.monotonic()
    at_kill = np.array(moving.position)

    stopped_at = wait_for(probe.truth_still, 3.0 + harness.MASTER_HEARTBEAT_TIMEOUT_MS / 1000.0,
                          'the drives to stop', nodes.check_alive)
    assert stopped_at - killed_at < 1.5 + harness.MASTER_HEARTBEAT_TIMEOUT_MS / 1000.0
    held = probe.truth()
    # They stop about where the bridge died (the last target it sent leads the motion by
    # the tracking lag, and the kill follows the observation by some ms), short of the goal.
    assert np.max(np.abs(held - at_kill)) < 0.25, (held, at_kill)
    assert np.min(np.abs(held - target)) > 0.1, 'the slew went on without the bridge'
    # The drives fault on the lost master heartbeat and hold their position.
    time.sleep(harness.MASTER_HEARTBEAT_TIMEOUT_MS / 1000.0)
    assert probe.truth_still(window=0.5)
    np.testing.assert_allclose(probe.truth(), held, rtol=0, atol=1e-9)

    restarted_at = time.monotonic()
    nodes.start('can_bridge')
    wait_for_services(probe.node, [f'{NAMESPACE}/can_bridge/recover'], nodes.check_alive)

    def all_faulted() -> bool:
        statuses = probe.drive_statuses(restarted_at)
        return len(statuses) == 3 and all(s['CiA 402 state'] == 'FAULT'
                                          for s in statuses.values())
    wait_for(all_faulted, 5.0, 'the new bridge to see the drives in FAULT', nodes.check_alive)
    np.testing.assert_allclose(probe.truth(), held, rtol=0, atol=1e-9)

    recover_at = time.monotonic()
    client.call('can_bridge/recover', timeout=10.0)
    recovered_at = time.monotonic()

    def all_enabled() -> bool:
        statuses = probe.drive_statuses(recovered_at)
        return len(statuses) == 3 and all(s['CiA 402 state'] == 'OPERATION_ENABLED'
                                          and s['level'] == 0 for s in statuses.values())
    try:
        wait_for(all_enabled, 3.0, 'the drives enabled and OK', nodes.check_alive)
    except AssertionError as error:
        raise AssertionError(f'{error}: {probe.drive_statuses(recovered_at)}') from None
    time.sleep(0.3)  # some cycles streamed with the drives enabled
    pairs = probe.paired_feedback(recover_at)
    assert len(pairs) >= 20
    for measured, setpoint in pairs:
        np.testing.assert_allclose(setpoint, measured, rtol=0, atol=FEW_COUNTS)
    # The joint stays where it stopped. Known, open: now and then the simulated drive
    # settles ~1 mrad from where it stood when re-enabled after the heartbeat fault
    # (seen 2 in ~10 runs); the streamed setpoint still equals the measured position
    # (checked above to a few counts), so the bridge makes no jump. A jump is > 0.1 rad.
    np.testing.assert_allclose(measured, held, rtol=0, atol=RESUME_TOLERANCE)
    truths = np.array([m.position for _, m in probe.since('drive_sim/ground_truth', recover_at)])
    np.testing.assert_allclose(truths, np.broadcast_to(held, truths.shape), rtol=0,
                               atol=RESUME_TOLERANCE)

    # The controller, alive all along, resumes from the measured position too, once it
    # hears the new bridge (its state/pointing follows joint_states).
    wait_for(lambda: client.pointing_log and client.pointing_log[-1][0] > recover_at,
             10.0, 'the controller to hear the new bridge', nodes.check_alive)
    resume_at = time.monotonic()
    home = np.array([2.0, 2.0, 2.0])
    client.command('base_angles', home)
    status = client.wait_status()
    assert status['result'] == 'accepted', status
    wait_for(lambda: np.allclose(probe.truth(), home, atol=1e-4), 5.0, 'the new target', nodes.check_alive)
    # From the last setpoint before the command on: the first one after it may already
    # carry the first step toward home (the command and the SYNC race), so it is the steps
    # that must stay under the velocity limit, starting where the joint was held.
    before = [m for t, m in probe.since('joint_setpoints', recover_at) if t < resume_at]
    assert before, 'no setpoint between recover and the new command'
    streamed = [before[-1]] + [m for _, m in probe.since('joint_setpoints', resume_at)]
    setpoints = np.array([m.position for m in streamed])
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in streamed])
    # A jump is a step beyond what the velocity limit (2 rad/s) allows between two stamps
    # (samples lost on the way, sensor-data QoS, do not count), with slack for the
    # publishing jitter of the stamps; the old plan's end, for one, is > 0.2 rad away.
    steps = np.max(np.abs(np.diff(setpoints, axis=0)), axis=1)
    allowed = 2.0 * np.diff(stamps) + 0.02
    assert np.all(steps <= allowed), (steps - allowed).max()
    np.testing.assert_allclose(setpoints[0], held, rtol=0, atol=FEW_COUNTS)
    nodes.stop_all()
    nodes.assert_clean_exits()


def test_killed_controller_leaves_the_bridge_holding(nodes, spinner, ros_context):
    """SIGKILL the controller mid-slew: the bridge streams the trajectory it has to its
    end, then holds that setpoint; the drives stay enabled."""
    client, probe = start_system(nodes, spinner, ros_context,
                                 ('drive_sim', 'can_bridge', 'controller'))
    enable(client)
    start = probe.truth()
    target = np.array([2.6, 1.5, 2.3])
    sent_at = client.command('base_angles', target)
    status = client.wait_status()
    assert status['result'] == 'accepted', status
    wait_for(lambda: probe.since('joint_trajectory', sent_at), 2.0, 'the trajectory')
    last_point = np.array(probe.since('joint_trajectory', sent_at)[-1][1].points[-1].positions)
    np.testing.assert_allclose(last_point, target, atol=1e-9)
    wait_for(lambda: np.max(np.abs(probe.truth() - start)) > 0.15, 5.0, 'the slew', nodes.check_alive)
    nodes.kill('controller')
    killed_at = time.monotonic()
    assert not np.allclose(probe.truth(), target, atol=1e-3), 'killed the controller at rest'

    wait_for(lambda: probe.truth_still(tolerance=1e-7), 5.0, 'the joint to settle', nodes.check_alive)
    observed_from = time.monotonic()
    # At least 1 s of the bridge's stream and 31 samples of each (a loaded test process
    # receives fewer than the 100 Hz published: sensor-data QoS drops, which is fine).
    wait_for(lambda: time.monotonic() - observed_from >= 1.0
             and len(probe.since('joint_setpoints', observed_from)) > 30
             and len(probe.since('drive_sim/ground_truth', observed_from)) > 30,
             20.0, 'the held setpoints and ground truth', nodes.check_alive)
    setpoints = np.array([m.position for _, m in probe.since('joint_setpoints', observed_from)])
    truths = np.array([m.position for _, m in probe.since('drive_sim/ground_truth',
                                                          observed_from)])
    assert len(setpoints) > 30 and len(truths) > 30
    assert np.all(np.ptp(setpoints, axis=0) == 0.0), 'joint_setpoints changed'
    np.testing.assert_allclose(setpoints[0], target, rtol=0, atol=COUNT)
    assert np.all(np.ptp(truths, axis=0) <= 1e-7), 'the ground truth moved'
    np.testing.assert_allclose(truths[-1], target, rtol=0, atol=FEW_COUNTS)
    statuses = probe.drive_statuses(killed_at + 0.5)
    assert len(statuses) == 3
    for motor, values in statuses.items():
        assert values['CiA 402 state'] == 'OPERATION_ENABLED', (motor, values)
        assert values['level'] == 0, (motor, values)
    nodes.stop_all()
    nodes.assert_clean_exits()


def test_restarted_fault_monitor_republishes_fault_and_workspace(nodes, spinner, ros_context):
    """A silent blockage stalls motor 3; SIGKILL the monitor, start another: a new
    subscriber gets the same fault (ERROR, motor 3, same angle) and the reduced cloud."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from builtin_interfaces.msg import Duration

    from canfield_ros.apps.scenario import ParameterInjector

    client, probe = start_system(nodes, spinner, ros_context,
                                 ('drive_sim', 'can_bridge', 'fault_monitor'))
    injector = ParameterInjector(client)
    wait_for(lambda: probe.latest('fault') is not None, 5.0, 'the nominal fault status')
    assert probe.latest('fault').level == DiagnosticStatus.OK
    nominal_width = probe.latest('workspace').width
    enable(client, controller=False)
    jam = 2.3
    injector.inject_blockage(3, jam, reported=False)  # silent: only the feedback shows it
    trajectories = client.create_publisher(JointTrajectory, 'joint_trajectory', 10)
    trajectories.publish(JointTrajectory(joint_names=JOINTS, points=[JointTrajectoryPoint(
        positions=[2.0, 2.0, 2.6], time_from_start=Duration(sec=1))]))
    wait_for(lambda: injector.blocked(3), 5.0, 'the jam', nodes.check_alive)

    def fault_of(status) -> tuple[int, str, float]:
        values = {kv.key: kv.value for kv in status.values}
        level = status.level if isinstance(status.level, int) else status.level[0]
        return level, values['motor'], float(values['stuck_angle'] or 'nan')

    wait_for(lambda: fault_of(probe.latest('fault'))[0] == DiagnosticStatus.ERROR[0], 3.0,
             'the first monitor to detect the stall', nodes.check_alive)
    _, motor, stuck_angle = fault_of(probe.latest('fault'))
    assert motor == '3' and abs(stuck_angle - jam) <= FEW_COUNTS
    # The monitor publishes the fault first and the reduced cloud right after it.
    wait_for(lambda: probe.latest('workspace').width != nominal_width, 3.0,
             'the reduced workspace', nodes.check_alive)
    reduced = probe.latest('workspace')
    assert 0 < reduced.width < nominal_width

    nodes.kill('fault_monitor')
    # The stall persists (the drive pushes at its torque limit) while no monitor runs.
    time.sleep(0.3)
    assert injector.blocked(3)
    nodes.start('fault_monitor')
    restarted_at = time.monotonic()
    wait_for(lambda: any(fault_of(m)[0] == DiagnosticStatus.ERROR[0]
                         for _, m in probe.since('fault', restarted_at)), 10.0,
             'the new monitor to detect the stall again', nodes.check_alive)

    # A subscriber that joins now gets the current state, latched (transient local).
    late = Probe(ros_context, name='late_joiner')
    spinner.add(late.node)
    wait_for(lambda: late.latest('fault') is not None and late.latest('workspace') is not None,
             5.0, 'the latched fault and workspace')
    level, motor, angle = fault_of(late.latest('fault'))
    assert (level, motor) == (DiagnosticStatus.ERROR[0], '3')
    assert abs(angle - stuck_angle) <= FEW_COUNTS
    cloud = late.latest('workspace')
    assert cloud.width == reduced.width and bytes(cloud.data) == bytes(reduced.data)
    assert len(late.since('fault')) == 1, 'the late joiner got more than the latest fault'
    nodes.stop_all()
    nodes.assert_clean_exits()
