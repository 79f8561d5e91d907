"""The CAN bridge as a managed (lifecycle) node, driven through its lifecycle services.

Every transition goes through ``lifecycle_msgs/srv/ChangeState`` (``~/change_state``) from
a probe node's rclpy client, and every state is read back with ``GetState`` and
``GetAvailableTransitions``, as ``ros2 lifecycle set`` and a lifecycle manager do. The
bridge runs on a python-can ``virtual`` channel with the simulated drives
(:class:`~canfield_ros.fieldbus.drive_simulator.DriveSimulator`) and a recorder bus that sees every frame.
Nothing is asserted after a sleep: each check waits for its condition with a time-out,
and an absence (no setpoints while inactive, no frame of the bridge after cleanup) is
checked over a counted number of events of something that does arrive.
"""
from __future__ import annotations

import ast
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from canfield_ros.fieldbus import canopen_protocol as cp

ROOT = Path(__file__).resolve().parent.parent
JOINTS = ['theta1', 'theta2', 'theta3']
ENABLED = [cp.Cia402State.OPERATION_ENABLED] * 3
DISABLED = [cp.Cia402State.SWITCH_ON_DISABLED] * 3
MASTER_HEARTBEAT_COB_ID = 0x700 + 127   # config/drives.yaml master_node_id


class Rig:
    """Simulated drives, a bridge (unconfigured unless ``autostart``) and a probe node."""

    def __init__(self, context: Any, *, executor: str = 'composed',
                 overrides: dict[str, Any] | None = None,
                 bus_factory: Callable | None = None) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from canfield_ros.nodes.can_bridge import CanBridgeNode
        from canfield_ros.fieldbus.drive_simulator import DriveSimulator
        from canfield_ros.ros.runner import ServiceWorkerExecutor

        self.channel = f'lifecycle-{uuid.uuid4().hex[:10]}'
        self.recorder = can.Bus(interface='virtual', channel=self.channel)
        self.sim = DriveSimulator(interface='virtual', channel=self.channel).start()
        # 'main': the executor of can_bridge's main(); 'composed': bringup's kind.
        self.executor = (ServiceWorkerExecutor(context=context) if executor == 'main'
                         else MultiThreadedExecutor(num_threads=4, context=context))
        # master_heartbeat_timeout_ms 0: the drives do not watch the master's heartbeat,
        # so a pause between cleanup and configure on a loaded machine cannot fault them.
        parameters = {'can_interface': 'virtual', 'can_channel': self.channel,
                      'autostart': False, 'master_heartbeat_timeout_ms': 0,
                      **(overrides or {})}
        kwargs = {} if bus_factory is None else {'bus_factory': bus_factory}
        self.bridge = CanBridgeNode(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()],
            **kwargs)
        self.probe = rclpy.create_node('lifecycle_probe', namespace='/canfield',
                                       context=context)
        self.lock = threading.Lock()
        self.joint_states: list[Any] = []
        self.setpoints: list[Any] = []
        self.diagnostics: dict[str, Any] = {}
        self.probe.create_subscription(JointState, 'joint_states', self._keep(self.joint_states),
                                       qos_profile_sensor_data)
        self.probe.create_subscription(JointState, 'joint_setpoints',
                                       self._keep(self.setpoints), qos_profile_sensor_data)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                       10)
        self.command_pub = self.probe.create_publisher(JointState, 'joint_command', 10)
        self.change_state = self.probe.create_client(ChangeState, 'can_bridge/change_state')
        self.get_state = self.probe.create_client(GetState, 'can_bridge/get_state')
        self.get_transitions = self.probe.create_client(
            GetAvailableTransitions, 'can_bridge/get_available_transitions')
        self.triggers = {name: self.probe.create_client(Trigger, f'can_bridge/{name}')
                         for name in ('enable', 'disable', 'halt', 'recover', 'home_drives')}
        self.executor.add_node(self.bridge)
        self.executor.add_node(self.probe)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        # spin_once in a loop (as bringup does): close() stops it and joins the thread
        # before the executor is shut down, so no wait set meets a destroyed entity.
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5.0)
        for node in (self.bridge, self.probe):
            self.executor.remove_node(node)
        self.executor.shutdown(timeout_sec=2.0)
        self.bridge.destroy_node()
        self.probe.destroy_node()
        self.sim.stop()
        self.recorder.shutdown()

    # -- callbacks -------------------------------------------------------------------
    def _keep(self, into: list) -> Callable[[Any], None]:
        def keep(msg: Any) -> None:
            with self.lock:
                into.append(msg)
        return keep

    def _on_diagnostics(self, msg: Any) -> None:
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name] = status

    # -- service calls -----------------------------------------------------------------
    @staticmethod
    def wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.01)
        assert predicate(), f'timed out after {timeout} s waiting for {what}'

    def _call(self, client: Any, request: Any, timeout: float = 10.0) -> Any:
        assert client.wait_for_service(timeout_sec=5.0), f'{client.srv_name} not available'
        future = client.call_async(request)
        self.wait_for(future.done, timeout, f'an answer of {client.srv_name}')
        return future.result()

    def transition(self, label: str) -> bool:
        """``ros2 lifecycle set /canfield/can_bridge <label>``: the service's success."""
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request()
        request.transition.label = label
        return self._call(self.change_state, request).success

    def transition_by_id(self, transition_id: int) -> bool:
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request()
        request.transition.id = transition_id
        return self._call(self.change_state, request).success

    def state(self) -> str:
        from lifecycle_msgs.srv import GetState

        return self._call(self.get_state, GetState.Request()).current_state.label

    def available(self) -> set[str]:
        from lifecycle_msgs.srv import GetAvailableTransitions

        answer = self._call(self.get_transitions, GetAvailableTransitions.Request())
        return {t.transition.label for t in answer.available_transitions}

    def trigger(self, name: str) -> Any:
        from std_srvs.srv import Trigger

        return self._call(self.triggers[name], Trigger.Request())

    # -- observation -------------------------------------------------------------------
    def drive_states(self) -> list[cp.Cia402State]:
        return [self.sim.drive(i).state for i in (1, 2, 3)]

    def status(self, motor_or_bus: str) -> Any:
        with self.lock:
            return next((s for name, s in self.diagnostics.items()
                         if name.endswith(f': {motor_or_bus}')), None)

    def value(self, key: str, field: str) -> str | None:
        status = self.status(key)
        if status is None:
            return None
        return next((kv.value for kv in status.values if kv.key == field), None)

    def count(self, which: list) -> int:
        with self.lock:
            return len(which)

    def latest(self, which: list) -> Any:
        with self.lock:
            return which[-1] if which else None

    def measured(self) -> np.ndarray:
        msg = self.latest(self.joint_states)
        return np.full(3, np.nan) if msg is None else np.array(msg.position)

    def setpoint(self) -> np.ndarray:
        msg = self.latest(self.setpoints)
        return np.full(3, np.nan) if msg is None else np.array(msg.position)

    def command(self, positions: list[float]) -> None:
        from sensor_msgs.msg import JointState

        self.command_pub.publish(JointState(name=JOINTS, position=list(positions)))

    def drain_frames(self) -> list[can.Message]:
        frames = []
        while (msg := self.recorder.recv(timeout=0.0)) is not None:
            frames.append(msg)
        return frames

    def frames_until(self, predicate: Callable[[list[can.Message]], bool], timeout: float,
                     what: str) -> list[can.Message]:
        """Record frames until ``predicate(frames so far)`` holds."""
        frames: list[can.Message] = []
        deadline = time.monotonic() + timeout
        while not predicate(frames):
            assert time.monotonic() < deadline, f'timed out after {timeout} s waiting for {what}'
            msg = self.recorder.recv(timeout=0.05)
            if msg is not None:
                frames.append(msg)
        return frames


@pytest.fixture
def make_rig(ros_context):
    made: list[Rig] = []

    def make(**kwargs: Any) -> Rig:
        made.append(Rig(ros_context, **kwargs))
        return made[-1]

    try:
        yield make
    finally:
        for rig in made:
            rig.close()


def heartbeats_of_every_drive(count: int) -> Callable[[list[can.Message]], bool]:
    def enough(frames: list[can.Message]) -> bool:
        return all(sum(f.arbitration_id == 0x700 + node for f in frames) >= count
                   for node in (1, 2, 3))
    return enough


def sent_by_the_bridge(frame: can.Message) -> bool:
    """NMT, SYNC, the master heartbeat, RPDOs 1-4 and SDO requests: the master's frames."""
    cob_id = frame.arbitration_id
    return (cob_id in (cp.NMT_COB_ID, cp.SYNC_COB_ID, MASTER_HEARTBEAT_COB_ID)
            or 0x600 < cob_id <= 0x67F
            or any(base < cob_id <= base + 0x7F for base in (0x200, 0x300, 0x400, 0x500)))


def assert_halted_then_disabled(frames: list[can.Message]) -> None:
    """Each drive's RPDO1 controlwords: the halt bit (8) set, then disable voltage (0)."""
    for node in (1, 2, 3):
        words = [cp.decode_rpdo1(f.data)[0] for f in frames
                 if f.arbitration_id == 0x200 + node]
        assert words, f'no RPDO1 to node {node}'
        first_halt = next(k for k, w in enumerate(words) if w & 0x100)
        assert words[first_halt] & 0x0F == 0x0F, 'halted while enabled'
        assert words[-1] == 0x0000, f'node {node} last controlword 0x{words[-1]:04X}'
        assert first_halt < len(words) - 1


# ====================================================================== the lifecycle
@pytest.mark.parametrize('executor', ['main', 'composed'])
def test_the_lifecycle_through_its_services(make_rig, executor):
    rig = make_rig(executor=executor)
    assert rig.state() == 'unconfigured'
    assert rig.available() == {'configure', 'shutdown'}
    # Unconfigured: no bus, nothing on it from the bridge, the drive services refused.
    answer = rig.trigger('enable')
    assert not answer.success and 'unconfigured' in answer.message
    assert 'configure' in answer.message
    assert rig.bridge.master.running is False
    assert [f for f in rig.drain_frames() if sent_by_the_bridge(f)] == []

    # configure: bus open, drives booted over SDO, joint_states and /diagnostics appear.
    assert rig.transition('configure')
    assert rig.state() == 'inactive'
    assert rig.available() == {'activate', 'cleanup', 'shutdown'}
    for motor in ('motor1', 'motor2', 'motor3'):
        rig.wait_for(lambda m=motor: rig.value(m, 'boot') == 'configured', 3.0,
                     f'{motor} configured in /diagnostics')
    rig.wait_for(lambda: np.all(np.isfinite(rig.measured())), 3.0, 'measured joint_states')
    np.testing.assert_allclose(rig.measured(), 2.0, atol=1e-5)   # drive_sim initial_angles
    assert rig.drive_states() == DISABLED
    assert rig.value('can bus', 'state') == 'active'

    # Inactive: the drive services and commands are refused, naming the state; no
    # setpoints are published (checked over 30 joint_states, published in the same loop).
    for name in ('enable', 'halt', 'recover', 'home_drives', 'disable'):
        answer = rig.trigger(name)
        assert not answer.success, name
        assert 'inactive' in answer.message and 'activate' in answer.message, answer.message
    rejected = int(rig.value('can bus', 'rejected commands'))
    rig.command([2.1, 2.1, 2.1])
    rig.wait_for(lambda: int(rig.value('can bus', 'rejected commands')) == rejected + 1, 3.0,
                 'the command refused while inactive')
    states_before = rig.count(rig.joint_states)
    rig.wait_for(lambda: rig.count(rig.joint_states) >= states_before + 30, 3.0,
                 '30 more joint_states')
    assert rig.count(rig.setpoints) == 0
    assert rig.drive_states() == DISABLED

    # activate: the drives are enabled, setpoints stream, commands move the joint.
    assert rig.transition('activate')
    assert rig.state() == 'active'
    assert rig.available() == {'deactivate', 'shutdown'}
    assert rig.drive_states() == ENABLED
    rig.wait_for(lambda: rig.count(rig.setpoints) > 0, 3.0, 'joint_setpoints')
    answer = rig.trigger('enable')
    assert answer.success, answer.message
    target = [1.8, 2.2, 2.05]
    rig.command(target)
    rig.wait_for(lambda: np.allclose(rig.setpoint(), target, atol=1e-6),
                 5.0, 'the setpoint at the target')
    rig.wait_for(lambda: np.allclose(rig.measured(), target, atol=0.002), 5.0,
                 'the joint at the target')

    # deactivate: halted, then disabled; the joint stays where it was.
    rig.drain_frames()
    assert rig.transition('deactivate')
    assert rig.state() == 'inactive'
    assert rig.drive_states() == DISABLED
    assert_halted_then_disabled(rig.drain_frames())
    np.testing.assert_allclose([rig.sim.drive(i).true_angle for i in (1, 2, 3)], target,
                               atol=0.002)
    answer = rig.trigger('halt')
    assert not answer.success and 'inactive' in answer.message

    # cleanup: the bus is closed; no frame of the bridge after it (over three heartbeats
    # of every drive, which go on).
    assert rig.transition('cleanup')
    assert rig.state() == 'unconfigured'
    assert rig.bridge.master.running is False
    rig.drain_frames()     # the virtual bus delivers at send: all the bridge sent is here
    frames = rig.frames_until(heartbeats_of_every_drive(3), 3.0, 'drive heartbeats')
    assert [f for f in frames if sent_by_the_bridge(f)] == []

    # configure and activate again: a fresh boot of every drive, enabled from where it is.
    with rig.lock:
        rig.setpoints.clear()
        rig.joint_states.clear()
    assert rig.transition('configure')
    assert rig.state() == 'inactive'
    assert rig.transition('activate')
    assert rig.drive_states() == ENABLED
    rig.wait_for(lambda: np.allclose(rig.setpoint(), target, atol=0.002),
                 3.0, 'setpoints from the measured position')

    # shutdown from active: halted, disabled, bus closed, finalized.
    rig.drain_frames()
    assert rig.transition('shutdown')
    assert rig.state() == 'finalized'
    assert rig.drive_states() == DISABLED
    assert_halted_then_disabled(rig.drain_frames())
    assert rig.bridge.master.running is False
    answer = rig.trigger('enable')
    assert not answer.success and 'finalized' in answer.message
    assert not rig.transition('configure')


def test_invalid_transitions_are_refused_and_change_nothing(make_rig):
    from lifecycle_msgs.msg import Transition

    rig = make_rig()
    for label in ('activate', 'deactivate', 'cleanup', 'fly'):
        assert not rig.transition(label), label
        assert rig.state() == 'unconfigured'
    assert not rig.transition_by_id(Transition.TRANSITION_ACTIVATE)
    assert rig.transition('configure')
    for label in ('configure', 'deactivate'):
        assert not rig.transition(label), label
        assert rig.state() == 'inactive'
    assert rig.transition('activate')
    for label in ('configure', 'activate', 'cleanup'):
        assert not rig.transition(label), label
        assert rig.state() == 'active'
    assert rig.drive_states() == ENABLED


@pytest.mark.parametrize('state', ['unconfigured', 'inactive'])
def test_shutdown_from_any_state(make_rig, state):
    rig = make_rig()
    if state == 'inactive':
        assert rig.transition('configure')
        rig.wait_for(lambda: np.all(np.isfinite(rig.measured())), 3.0, 'joint_states')
    assert rig.state() == state
    assert rig.transition('shutdown')
    assert rig.state() == 'finalized'
    assert rig.bridge.master.running is False
    assert rig.drive_states() == DISABLED


def test_configure_fails_while_the_bus_cannot_be_opened(make_rig):
    from can.interfaces.virtual import VirtualBus

    bus_present = threading.Event()

    def factory(interface: str, channel: str, bitrate: int) -> can.BusABC:
        if not bus_present.is_set():
            raise can.CanInitializationError('No such device (simulated)')
        return VirtualBus(channel=channel)

    rig = make_rig(bus_factory=factory)
    assert not rig.transition('configure')
    assert rig.state() == 'unconfigured'
    assert rig.bridge.master.running is False   # no background re-open left behind
    bus_present.set()
    assert rig.transition('configure')
    assert rig.state() == 'inactive'
    assert rig.transition('activate')
    assert rig.drive_states() == ENABLED


def test_a_boot_failure_fails_activate_not_configure(make_rig):
    rig = make_rig()
    rig.sim.drive(2).inject_sdo_abort(0x6065)      # the boot's write of 0x6065 is aborted
    assert rig.transition('configure')              # the node does not fail with the drive
    assert rig.state() == 'inactive'
    rig.wait_for(lambda: rig.value('motor2', 'boot') == 'error', 3.0,
                 'motor2 boot error in /diagnostics')
    assert rig.status('motor2').level[0] == 2
    assert '0x6065' in rig.status('motor2').message
    rig.wait_for(lambda: rig.value('motor1', 'boot') == 'configured'
                 and rig.value('motor3', 'boot') == 'configured', 3.0, 'motors 1, 3 booted')
    # activate needs all three drives: refused, nothing enabled.
    assert not rig.transition('activate')
    assert rig.state() == 'inactive'
    assert rig.drive_states()[0] is cp.Cia402State.SWITCH_ON_DISABLED
    assert rig.drive_states()[2] is cp.Cia402State.SWITCH_ON_DISABLED
    # The documented remedy: remove the cause, cleanup and configure boot it again.
    rig.sim.drive(2).clear_sdo_faults()
    assert rig.transition('cleanup')
    assert rig.transition('configure')
    rig.wait_for(lambda: rig.value('motor2', 'boot') == 'configured', 3.0, 'motor2 booted')
    assert rig.transition('activate')
    assert rig.drive_states() == ENABLED


def test_autostart_brings_the_bridge_to_active_with_the_drives_disabled(make_rig):
    # The default (config/can_bridge.yaml): what ros2 run, bringup and the demo get.
    rig = make_rig(overrides={'autostart': True})
    assert rig.state() == 'active'
    rig.wait_for(lambda: np.all(np.isfinite(rig.measured())), 3.0, 'joint_states')
    assert rig.drive_states() == DISABLED          # auto_enable false: until ~/enable
    answer = rig.trigger('enable')
    assert answer.success, answer.message
    assert rig.drive_states() == ENABLED
    assert rig.transition('deactivate')
    assert rig.drive_states() == DISABLED


def test_the_composed_system_is_active(ros_context):
    from canfield_ros.apps.bringup import CanfieldSystem

    with CanfieldSystem(context=ros_context) as system:
        assert system.bridge.lifecycle_state == 'active'
        assert system.bridge.active


# ====================================================================== the launch file
def test_the_launch_file_runs_the_bridge_as_a_lifecycle_node():
    # launch/launch_ros are not installable here: check what the file says.
    source = (ROOT / 'launch' / 'canfield.launch.py').read_text(encoding='utf-8')
    tree = ast.parse(source)
    calls = {node.func.id: node for node in ast.walk(tree)
             if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)}
    assert 'LifecycleNode' in calls
    keywords = {k.arg: k.value for k in calls['LifecycleNode'].keywords}
    assert ast.literal_eval(keywords['executable']) == 'can_bridge'
    arguments = [ast.literal_eval(node.args[0]) for node in ast.walk(tree)
                 if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                 and node.func.id == 'DeclareLaunchArgument']
    assert 'bridge_autostart' in arguments
    assert 'autostart' in source
