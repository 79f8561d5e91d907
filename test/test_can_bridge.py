"""CAN bridge node + drive simulator in one process over python-can's ``virtual`` bus.

Each test gets its own virtual channel, a :class:`DriveSimulator` on it, a
:class:`CanBridgeNode` and a probe node (publishers, subscribers, service clients), all
spun by a multi-threaded executor in a background thread. A third bus on the same
channel records every frame (``Harness.frames``) or injects bad ones.

Run inside the private network namespace (see conftest.py)::

    unshare -rn sh -c 'ip link set lo up; ip route add 224.0.0.0/4 dev lo; \
        CANFIELD_NETNS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
        .venv/bin/python -m pytest test/test_can_bridge.py -q'
"""
from __future__ import annotations

import math
import os
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
from can.interfaces.virtual import VirtualBus
import numpy as np
import pytest

import harness as shared  # the module; 'harness' is this file's fixture
from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.ros.config import load_parameters

CONFIG = Path(__file__).resolve().parent.parent / 'config'
JOINTS = ['theta1', 'theta2', 'theta3']
UNITS = cp.MotorUnits(1048576, 100.0, 1, 0.0)  # config/drives.yaml
COUNT = UNITS.radians_per_count


def test_parameter_defaults_equal_the_config_files():
    from canfield_ros.nodes.can_bridge import DEFAULT_PARAMETERS

    bridge = load_parameters(CONFIG / 'can_bridge.yaml', '/canfield/can_bridge')
    drives = load_parameters(CONFIG / 'drives.yaml', '/canfield/can_bridge')
    geometry = load_parameters(CONFIG / 'geometry.yaml', '/canfield/can_bridge')
    geometry.update(load_parameters(CONFIG / 'can_bus.yaml', '/canfield/can_bridge'))
    for name, value in bridge.items():
        assert DEFAULT_PARAMETERS[name] == value, name
    shared = set(drives) & set(DEFAULT_PARAMETERS)
    assert {'node_ids', 'device_files', 'extra_sdo_writes', 'master_heartbeat_timeout_ms',
            'homing.method'} <= shared
    for name in shared:
        assert DEFAULT_PARAMETERS[name] == drives[name], name
    for name in ('motor_limits.lower', 'motor_limits.upper'):
        assert DEFAULT_PARAMETERS[name] == geometry[name] == bridge[name], name
    # Every declared parameter has a default somewhere in config/.
    assert set(DEFAULT_PARAMETERS) <= set(bridge) | set(drives) | set(geometry)


# ====================================================================== master, no ROS
def make_master(channel: str, period: float = 0.01):
    from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig
    from canfield_ros.core.setpoint_stream import MotionLimits

    return BridgeMaster(interface='virtual', channel=channel, bitrate=1_000_000,
                        drives=[DriveConfig(n, UNITS) for n in (1, 2, 3)],
                        limits=MotionLimits.uniform(0.35, 3.05, 2.0, 10.0),
                        sync_period=period)


def test_drive_controlword_walks_one_step_per_cycle_and_halts():
    from canfield_ros.fieldbus.bridge_master import drive_controlword

    S = cp.Cia402State
    walk = {S.SWITCH_ON_DISABLED: 0x06, S.READY_TO_SWITCH_ON: 0x07, S.SWITCHED_ON: 0x0F,
            S.OPERATION_ENABLED: 0x0F, S.QUICK_STOP_ACTIVE: 0x00}
    for state, word in walk.items():
        assert drive_controlword(state, enable=True, fault_reset=False,
                                 previous_controlword=0, halt=False) == word
        assert drive_controlword(state, enable=False, fault_reset=False,
                                 previous_controlword=0, halt=False) == 0x00
        assert drive_controlword(state, enable=True, fault_reset=False,
                                 previous_controlword=0, halt=True) == word | 0x100
    # FAULT: no reset unless asked; when asked, 0->1 edges of bit 7.
    assert drive_controlword(S.FAULT, enable=True, fault_reset=False,
                             previous_controlword=0, halt=False) == 0x00
    assert drive_controlword(S.FAULT, enable=True, fault_reset=True,
                             previous_controlword=0, halt=False) == 0x80
    assert drive_controlword(S.FAULT, enable=True, fault_reset=True,
                             previous_controlword=0x80, halt=False) == 0x00
    assert drive_controlword(None, enable=True, fault_reset=False,
                             previous_controlword=0, halt=False) == 0x00


def test_frame_bits():
    from canfield_ros.fieldbus.bridge_master import frame_bits

    assert frame_bits(8) == 44 + 64 + (34 + 64 - 1) // 4 + 3
    assert frame_bits(0) < frame_bits(6) < frame_bits(8)
    with pytest.raises(ValueError, match='data_length'):
        frame_bits(9)


def test_missed_sync_messages_never_contradict_themselves():
    from canfield_ros.fieldbus.bridge_master import describe_missed_syncs

    late = describe_missed_syncs(0.0123, 0.01, 2, 7)
    assert late == 'SYNC thread woke 12.3 ms late: 2 SYNC cycle(s) skipped (7 in total)'
    # Skipped while not late (the previous SYNC went out late): no negative lateness.
    early = describe_missed_syncs(-0.0002, 0.01, 1, 8)
    assert 'late by -' not in early and '-0.2' not in early
    assert early.startswith('the previous SYNC went out late') and '2.5 ms' in early


def test_sync_schedule_keeps_its_rate_and_counts_missed_cycles():
    channel = f'sched-{uuid.uuid4().hex[:8]}'
    recorder = can.Bus(interface='virtual', channel=channel)
    master = make_master(channel, period=0.01)
    master.start()
    try:
        time.sleep(1.0)
        # Block the SYNC thread for 55 ms: several cycles are skipped, not sent in a burst.
        with master.stalled():
            time.sleep(0.055)
        time.sleep(0.5)
    finally:
        master.stop()
        frames = []
        while (msg := recorder.recv(timeout=0.0)) is not None:
            frames.append(msg)
        recorder.shutdown()
    syncs = [f.timestamp for f in frames if f.arbitration_id == cp.SYNC_COB_ID]
    bus = master.bus_snapshot()
    # At least the 55 ms block; more when the machine is loaded (timings: benchmarks).
    assert bus.missed_syncs >= 3
    # Deadlines advance by exactly one period: the count matches the elapsed time.
    elapsed = syncs[-1] - syncs[0]
    assert abs(len(syncs) + bus.missed_syncs - 1 - elapsed / 0.01) <= 3
    gaps = np.diff(syncs)
    assert gaps.min() > 0.002, 'skipped cycles must not be sent in a burst'
    # No drive on this bus: no RPDO (no measured position), but the master heartbeat.
    assert not [f for f in frames if 0x201 <= f.arbitration_id <= 0x203]
    assert [f for f in frames if f.arbitration_id == 0x77F]
    assert bus.state.value == 'stopped'


def test_refused_realtime_priority_falls_back_to_normal_scheduling(monkeypatch):
    from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig
    from canfield_ros.core.setpoint_stream import MotionLimits

    asked = []

    def refuse(pid, policy, param):
        asked.append((pid, policy, param.sched_priority))
        raise PermissionError(1, 'Operation not permitted')

    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    warnings = []

    class Logger:
        def __getattr__(self, level):
            return (lambda text: warnings.append(text)) if level == 'warning' else (lambda text: None)

    channel = f'prio-{uuid.uuid4().hex[:8]}'
    recorder = can.Bus(interface='virtual', channel=channel)
    master = BridgeMaster(interface='virtual', channel=channel, bitrate=1_000_000,
                          drives=[DriveConfig(n, UNITS) for n in (1, 2, 3)],
                          limits=MotionLimits.uniform(0.35, 3.05, 2.0, 10.0),
                          sync_period=0.01, sync_priority=42, logger=Logger())
    master.start()
    try:
        time.sleep(0.3)
    finally:
        master.stop()
        syncs = []
        while (msg := recorder.recv(timeout=0.0)) is not None:
            syncs += [msg] if msg.arbitration_id == cp.SYNC_COB_ID else []
        recorder.shutdown()
    assert asked == [(0, os.SCHED_FIFO, 42)]   # the SYNC thread itself
    assert master.sync_scheduling.startswith('normal (SCHED_FIFO 42 refused')
    assert any('SCHED_FIFO priority 42 refused' in text for text in warnings)
    assert len(syncs) >= 10, 'the SYNC thread must go on with normal scheduling'


def test_master_refuses_commands_until_enabled_and_bad_configuration():
    from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig
    from canfield_ros.core.setpoint_stream import MotionLimits

    master = make_master(f'cfg-{uuid.uuid4().hex[:8]}')
    with pytest.raises(ValueError, match='not enabled'):
        master.submit_target([2.0, 2.0, 2.0])
    assert not master.enable(timeout=0.1).success    # not started
    limits = MotionLimits.uniform(0.35, 3.05, 2.0, 10.0)
    drives = [DriveConfig(n, UNITS) for n in (1, 2, 3)]
    for kwargs, match in (({'sync_period': 0.2}, 'sync_period'),
                          ({'master_node_id': 3}, 'master_node_id'),
                          ({'bitrate': 0}, 'can_bitrate'),
                          ({'drives': drives[:2]}, '3 drives'),
                          ({'master_heartbeat_period': 0.0}, 'master_heartbeat_period'),
                          ({'sync_priority': 100}, 'sync_priority'),
                          ({'sync_priority': -1}, 'sync_priority')):
        arguments = dict(interface='virtual', channel='x', bitrate=1_000_000, drives=drives,
                         limits=limits)
        arguments.update(kwargs)
        with pytest.raises(ValueError, match=match):
            BridgeMaster(**arguments)


class MasterAndDrives:
    """A BridgeMaster and a DriveSimulator on one virtual channel, no ROS."""

    def __init__(self, **master_kwargs: Any) -> None:
        from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig
        from canfield_ros.fieldbus.drive_simulator import DriveSimulator
        from canfield_ros.core.setpoint_stream import MotionLimits

        channel = f'md-{uuid.uuid4().hex[:8]}'
        self.sim = DriveSimulator(interface='virtual', channel=channel).start()
        self.master = BridgeMaster(interface='virtual', channel=channel, bitrate=1_000_000,
                                   drives=[DriveConfig(n, UNITS) for n in (1, 2, 3)],
                                   limits=MotionLimits.uniform(0.35, 3.05, 2.0, 10.0),
                                   sync_period=0.01, **master_kwargs)
        self.master.start()
        assert self.master.wait_for_boot(5.0), [d.boot_message
                                                for d in self.master.drive_snapshots()]

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            time.sleep(0.005)

    def close(self) -> None:
        self.master.stop()
        self.sim.stop()


@pytest.fixture
def master_and_drives():
    made = []

    def make(**kwargs):
        made.append(MasterAndDrives(**kwargs))
        return made[-1]
    yield make
    for item in made:
        item.close()


def test_the_latest_motor_limits_reach_the_drives_whatever_order_their_writes_run_in(master_and_drives):
    """The latest motor limits are what the drives' 0x607D ends with.

    Each set_limits writes the drives' software position limits in a thread of its own.
    Here the first batch hangs
    on a drive that does not answer SDO for 0x607D while the second is issued. (In CI the
    threads of two batches issued back to back started in the other order and the older
    one put 3.05 back: that order is not reproducible from outside, the master now rules
    it out by construction, one batch at a time and only the latest.)"""
    from canfield_ros.core.setpoint_stream import MotionLimits

    md = master_and_drives()
    master, drive = md.master, md.sim.drive(1)
    drive.inject_sdo_silence(0x607D)
    master.set_limits(MotionLimits.uniform(0.35, 3.04, 2.0, 10.0))    # hangs on node 1
    time.sleep(0.1)
    master.set_limits(MotionLimits.uniform(0.35, 3.0, 2.0, 10.0))     # the latest
    time.sleep(0.1)
    drive.clear_sdo_faults()     # the first batch's next attempt gets through
    expected = UNITS.counts_from_angle(3.0)
    md.wait(lambda: drive.object_value(0x607D, 2) == expected, 5.0, 'the latest limit on node 1')
    time.sleep(1.5)              # every attempt of the first batch is over by now
    assert drive.object_value(0x607D, 2) == expected
    assert md.sim.drive(2).object_value(0x607D, 2) == expected


def test_after_a_sync_stall_the_stream_restarts_at_rest_and_no_drive_faults(master_and_drives):
    # Issue 11: a bridge process stalled mid-slew (here the SYNC thread, by its lock) left
    # the drives standing at their last targets while the stream went on at 2 rad/s on
    # resume, so the drives lagged by more than their following-error window and faulted
    # (EMCY 0x8611). After a gap the setpoints restart at rest and accelerate again.
    md = master_and_drives()
    master = md.master
    assert master.enable(2.0).success
    master.submit_target([2.9, 1.1, 2.9])
    md.wait(lambda: abs(master.drive_snapshots()[0].setpoint_velocity) > 1.9, 2.0,
            'full speed')
    with master.stalled():      # the SYNC thread stops here; the drives run on
        time.sleep(0.3)
        cycle = master.bus_snapshot().sync_cycles
    speeds = []
    for _ in range(5):
        sample = master.wait_for_cycle(cycle, 1.0)
        cycle = sample.cycle
        speeds.append(float(np.max(np.abs(sample.setpoint_velocity))))
    # The cycle held up by the stall still goes on at speed; the next ones start at rest.
    assert min(speeds[:4]) < 0.5, speeds
    time.sleep(0.5)
    drives = master.drive_snapshots()
    assert [d.cia402_state for d in drives] == [cp.Cia402State.OPERATION_ENABLED] * 3, [
        (d.cia402_state, d.last_emcy) for d in drives]
    assert master.bus_snapshot().missed_syncs >= 20
    md.wait(lambda: np.allclose([d.position for d in master.drive_snapshots()],
                                [2.9, 1.1, 2.9], atol=1e-3), 3.0, 'the slew ends')


def test_a_drive_that_misses_a_sync_reports_unknown_velocity_and_torque(master_and_drives):
    md = master_and_drives()
    master = md.master
    sample = master.wait_for_cycle(master.bus_snapshot().sync_cycles + 3, 1.0)
    assert sample is not None and np.all(np.isfinite(sample.measured_velocity))
    md.sim.drive(2).inject_heartbeat_loss(True)       # no TPDO from drive 2 any more
    time.sleep(0.1)
    sample = master.wait_for_cycle(master.bus_snapshot().sync_cycles, 1.0)
    assert math.isnan(sample.measured_velocity[1]) and math.isnan(sample.torque_per_mille[1])
    assert np.isfinite(sample.measured_velocity[[0, 2]]).all()
    assert np.isfinite(sample.measured_position[1])   # the last position is still known
    md.sim.drive(2).inject_heartbeat_loss(False)
    md.wait(lambda: np.isfinite(master.wait_for_cycle(master.bus_snapshot().sync_cycles, 1.0)
                                .measured_velocity[1]), 1.0, 'fresh feedback again')


def test_recover_acknowledges_an_emcy_the_drive_did_not_fault_on(master_and_drives):
    md = master_and_drives()
    master = md.master
    assert master.enable(2.0).success
    md.sim.drive(2).inject_emcy(0x4310)            # a temperature warning: no fault
    md.wait(lambda: master.drive_snapshots()[1].emcy_active, 2.0, 'the EMCY')
    assert master.drive_snapshots()[1].cia402_state is cp.Cia402State.OPERATION_ENABLED
    outcome = master.recover(2.0)
    assert outcome.success, outcome.message
    drive = master.drive_snapshots()[1]
    assert not drive.emcy_active and drive.last_emcy.error_code == 0x4310


def test_a_drive_wanted_enabled_that_never_gets_there_is_reported(master_and_drives):
    md = master_and_drives()
    master = md.master
    md.wait(lambda: all(d.cia402_state is not None for d in master.drive_snapshots()), 2.0,
            'every drive reports its state')
    md.sim.drive(3).inject_heartbeat_loss(True)       # its state can never be seen to change
    outcome = master.enable(0.5)
    assert not outcome.success and 'node 3' in outcome.message
    md.wait(lambda: 'not OPERATION ENABLED' in master.drive_snapshots()[2].dropped_out, 2.0,
            'the drive reported as dropped out')
    assert 'call recover' in master.drive_snapshots()[2].dropped_out
    assert [d.dropped_out for d in master.drive_snapshots()[:2]] == ['', '']


class Harness:
    """Simulator, bridge, probe node and frame recorder on one virtual channel."""

    def __init__(self, context: Any, overrides: dict[str, Any] | None = None,
                 bus_factory: Callable | None = None, as_main: bool = False) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import MultiThreadedExecutor

        from canfield_ros.ros.runner import ServiceWorkerExecutor
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger
        from trajectory_msgs.msg import JointTrajectory

        from canfield_ros.fieldbus.drive_simulator import DriveSimulator

        self.context = context
        self.channel = f'test-{uuid.uuid4().hex[:10]}'
        self.recorder = can.Bus(interface='virtual', channel=self.channel)
        self.sim = DriveSimulator(interface='virtual', channel=self.channel).start()
        self.overrides = {'can_interface': 'virtual', 'can_channel': self.channel,
                          **(overrides or {})}
        self.bus_factory = bus_factory
        self.bridge = None
        # as_main: the executor of can_bridge's main(); otherwise the composed system's kind.
        self.executor = (ServiceWorkerExecutor(context=context) if as_main
                         else MultiThreadedExecutor(num_threads=4, context=context))
        self.probe = rclpy.create_node('probe', namespace='/canfield', context=context)
        self.lock = threading.Lock()
        self.joint_states: list[Any] = []
        self.setpoints: list[Any] = []
        self.diagnostics: dict[str, Any] = {}
        self.diagnostic_history: list[tuple[float, str, int]] = []
        self.probe.create_subscription(JointState, 'joint_states', self._on_states,
                                       qos_profile_sensor_data)
        self.probe.create_subscription(JointState, 'joint_setpoints', self._on_setpoints,
                                       qos_profile_sensor_data)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                       10)
        self.command_pub = self.probe.create_publisher(JointState, 'joint_command', 10)
        self.trajectory_pub = self.probe.create_publisher(JointTrajectory, 'joint_trajectory',
                                                          10)
        self.clients = {name: self.probe.create_client(Trigger, f'can_bridge/{name}')
                        for name in ('enable', 'disable', 'halt', 'recover')}
        self.executor.add_node(self.probe)
        self.start_bridge()
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    # -- lifetime --------------------------------------------------------------------
    def start_bridge(self) -> None:
        from rclpy.parameter import Parameter

        from canfield_ros.nodes.can_bridge import CanBridgeNode

        kwargs = {}
        if self.bus_factory is not None:
            kwargs['bus_factory'] = self.bus_factory
        self.bridge = CanBridgeNode(
            context=self.context,
            parameter_overrides=[Parameter(k, value=v) for k, v in self.overrides.items()],
            **kwargs)
        self.executor.add_node(self.bridge)

    def stop_bridge(self, spinning: bool = True) -> None:
        if self.bridge is not None:
            if spinning:
                self.executor.remove_node(self.bridge)
                time.sleep(0.05)    # let callbacks already taken by the executor finish
            self.bridge.destroy_node()
            self.bridge = None

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=2.0)
        self.stop_bridge(spinning=False)
        self.probe.destroy_node()
        self.sim.stop()
        self.recorder.shutdown()

    # -- callbacks -------------------------------------------------------------------
    def _on_states(self, msg: Any) -> None:
        with self.lock:
            self.joint_states.append(msg)

    def _on_setpoints(self, msg: Any) -> None:
        with self.lock:
            self.setpoints.append(msg)

    def _on_diagnostics(self, msg: Any) -> None:
        now = time.monotonic()
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name] = status
                self.diagnostic_history.append((now, status.name, status.level[0]))

    # -- helpers ---------------------------------------------------------------------
    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str = '') -> None:
        shared.wait_for(predicate, timeout, what or str(predicate), period=0.02)

    def call(self, name: str, timeout: float = 5.0) -> Any:
        return shared.call_service(None, self.clients[name], timeout=timeout, period=0.01)

    def status(self, key: str) -> Any:
        with self.lock:
            for name, status in self.diagnostics.items():
                if name.endswith(f': {key}'):
                    return status
        return None

    def level(self, key: str) -> int | None:
        status = self.status(key)
        return None if status is None else status.level[0]

    def value(self, key: str, field: str) -> str | None:
        status = self.status(key)
        if status is None:
            return None
        return next((kv.value for kv in status.values if kv.key == field), None)

    def latest(self, which: str = 'states') -> Any:
        with self.lock:
            items = self.joint_states if which == 'states' else self.setpoints
            return items[-1] if items else None

    def measured(self) -> np.ndarray:
        msg = self.latest('states')
        return np.full(3, np.nan) if msg is None else np.array(msg.position)

    def setpoint(self) -> np.ndarray:
        msg = self.latest('setpoints')
        return np.full(3, np.nan) if msg is None else np.array(msg.position)

    def true_angles(self) -> np.ndarray:
        return np.array([self.sim.drive(i).true_angle for i in (1, 2, 3)])

    def drive_states(self) -> list[cp.Cia402State]:
        return [self.sim.drive(i).state for i in (1, 2, 3)]

    def enable(self) -> None:
        response = self.call('enable')
        assert response.success, response.message
        assert self.drive_states() == [cp.Cia402State.OPERATION_ENABLED] * 3

    def command(self, positions, names=JOINTS) -> None:
        from sensor_msgs.msg import JointState

        self.command_pub.publish(JointState(name=list(names), position=list(positions)))

    def trajectory(self, times, positions, velocities=None, names=JOINTS) -> None:
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        msg = JointTrajectory(joint_names=list(names))
        for k, (t, p) in enumerate(zip(times, positions)):
            point = JointTrajectoryPoint(positions=list(p),
                                         time_from_start=Duration(sec=int(t),
                                                                  nanosec=int((t % 1) * 1e9)))
            if velocities is not None:
                point.velocities = list(velocities[k])
            msg.points.append(point)
        self.trajectory_pub.publish(msg)

    def drain_frames(self) -> list[can.Message]:
        frames = []
        while (msg := self.recorder.recv(timeout=0.0)) is not None:
            frames.append(msg)
        return frames


@pytest.fixture
def harness(ros_context):
    h = Harness(ros_context)
    try:
        yield h
    finally:
        h.close()


@pytest.fixture
def make_harness(ros_context):
    made = []

    def make(**kwargs):
        made.append(Harness(ros_context, **kwargs))
        return made[-1]

    try:
        yield make
    finally:
        for h in made:
            h.close()


def rpdos(frames: list[can.Message], node: int) -> list[tuple[int, int]]:
    return [cp.decode_rpdo1(f.data) for f in frames if f.arbitration_id == 0x200 + node]


# ====================================================================== scenarios
def test_a_default_qos_subscriber_receives_joint_states(harness):
    # joint_states is published reliable, as joint_state_broadcaster does: a subscriber
    # with the default QoS (reliable, depth 10) gets it, as the harness's sensor-data one.
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    h = harness
    received = []
    h.probe.create_subscription(JointState, 'joint_states', received.append,
                                QoSProfile(depth=10))
    h.wait_for(lambda: any(np.all(np.isfinite(m.position)) for m in received), 5.0,
               'measured joint_states on a default-QoS subscriber')
    assert all(list(m.name) == JOINTS for m in received)


def test_enable_stream_trajectory_and_follow(harness):
    h = harness
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0, 'joint_states')
    start = h.measured()
    np.testing.assert_allclose(start, 2.0, atol=2 * COUNT)
    h.enable()
    h.wait_for(lambda: h.value('motor1', 'CiA 402 state') == 'OPERATION_ENABLED', 2.0)
    h.drain_frames()
    target = [1.6, 2.4, 2.1]
    h.trajectory([0.5, 1.0], [[1.8, 2.2, 2.05], target],
                 velocities=[[-0.6, 0.6, 0.15], [0.0, 0.0, 0.0]])
    # The setpoints end exactly at the target (they lead the motors by the drive path, so
    # a motor may be within 2 mrad of the target before they get there), and the motors
    # follow.
    h.wait_for(lambda: np.allclose(h.setpoint(), target, rtol=0, atol=COUNT), 4.0,
               'setpoints at the target')
    h.wait_for(lambda: np.allclose(h.measured(), target, atol=0.002), 2.0, 'follow')
    np.testing.assert_allclose(h.true_angles(), target, atol=0.002)
    # What went on the bus: targets move in steps under the velocity limit (2 rad/s).
    frames = h.drain_frames()
    for node in (1, 2, 3):
        targets = np.array([t for _, t in rpdos(frames, node)])
        assert len(targets) > 50
        assert np.max(np.abs(np.diff(targets))) * COUNT <= 2.0 * 0.01 + 2 * COUNT
    h.wait_for(lambda: all(h.level(f'motor{i}') == 0 for i in (1, 2, 3)), 2.0,
               'diagnostics OK')
    # Timing is not judged here (scripts/bench_can.py measures it): a missed SYNC on a
    # busy machine may make the bus WARN, never ERROR.
    assert h.value('can bus', 'state') == 'active' and h.level('can bus') in (0, 1)
    assert h.value('motor2', 'NMT state') == 'OPERATIONAL'
    assert h.value('motor2', 'heartbeat age (s)') not in (None, 'never')


def test_blockage_raises_following_error_and_error_diagnostics_then_recover(harness):
    h = harness
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0)
    h.enable()
    h.sim.drive(2).inject_blockage(reported=False)     # silent: the drive says nothing
    h.trajectory([1.0], [[2.3, 2.5, 2.3]])
    h.wait_for(lambda: h.level('motor2') == 2, 3.0, 'motor2 ERROR')
    status = h.status('motor2')
    assert 'following error' in status.message
    assert float(h.value('motor2', 'following error (rad)')) > 0.3
    h.wait_for(lambda: h.level('motor1') == 0 and h.level('motor3') == 0, 2.0)
    # A reported blockage on motor 3: the drive faults with EMCY 0x7121.
    h.sim.drive(3).inject_blockage(reported=True)
    h.command([2.0, 2.0, 2.0])
    h.wait_for(lambda: h.level('motor3') == 2, 3.0, 'motor3 ERROR')
    assert '0x7121' in h.value('motor3', 'last EMCY')
    h.wait_for(lambda: h.value('motor3', 'CiA 402 state') == 'FAULT', 1.0, 'motor3 FAULT')
    # Remove both blockages and recover: every motor restarts from where it is.
    h.sim.drive(2).clear_blockage()
    h.sim.drive(3).clear_blockage()
    measured_before = h.true_angles()
    response = h.call('recover')
    assert response.success, response.message
    assert h.drive_states() == [cp.Cia402State.OPERATION_ENABLED] * 3
    time.sleep(0.1)
    np.testing.assert_allclose(h.true_angles()[1:], measured_before[1:], atol=0.01)
    h.wait_for(lambda: all(h.level(f'motor{i}') == 0 for i in (1, 2, 3)), 2.0, 'all OK')
    h.command([2.2, 2.2, 2.2])
    h.wait_for(lambda: np.allclose(h.measured(), 2.2, atol=0.002), 3.0, 'follow again')


def test_a_waiting_service_holds_up_neither_diagnostics_nor_commands(make_harness):
    # One drive without power: enable waits its whole state_change_timeout in a service
    # worker, while the spinning thread goes on with diagnostics and commands.
    from std_srvs.srv import Trigger

    h = make_harness(overrides={'state_change_timeout': 1.5}, as_main=True)
    h.wait_for(lambda: h.level('motor1') is not None, 5.0, 'first diagnostics')
    assert h.bridge.master.wait_for_boot(5.0), 'the drives boot'
    h.sim.drive(2).power_loss()
    with h.lock:
        before = len(h.diagnostic_history)
    rejected = h.bridge.master.bus_snapshot().rejected_commands
    client = h.clients['enable']
    assert client.wait_for_service(timeout_sec=5.0)
    started = time.monotonic()
    future = client.call_async(Trigger.Request())
    time.sleep(0.3)
    h.command([2.0, 2.0])   # a bad command: taken and refused meanwhile
    h.wait_for(lambda: h.bridge.master.bus_snapshot().rejected_commands > rejected, 1.0,
               'the command subscription served while enable waits')
    assert not future.done(), 'enable should still be waiting for the unpowered drive'
    h.wait_for(future.done, 5.0, 'enable answer')
    waited = time.monotonic() - started
    with h.lock:
        during = len(h.diagnostic_history) - before
    response = future.result()
    assert not response.success and 'node 2' in response.message, response.message
    assert waited >= 1.4, f'enable answered after {waited:.2f} s, before its time-out'
    # diagnostics_period 0.1 s, several statuses each: far more than one per 0.25 s.
    assert during >= 6, f'only {during} diagnostics while enable waited {waited:.2f} s'


def test_heartbeat_loss_goes_stale_then_error_within_the_timeouts(make_harness):
    h = make_harness(overrides={'heartbeat_timeout': 0.3, 'heartbeat_fault_timeout': 0.8})
    h.wait_for(lambda: h.level('motor3') == 0, 3.0, 'motor3 OK')
    lost = time.monotonic()
    h.sim.drive(3).inject_heartbeat_loss()
    h.wait_for(lambda: h.level('motor3') == 3, 1.5, 'motor3 STALE')
    stale_at = time.monotonic() - lost
    h.wait_for(lambda: h.level('motor3') == 2, 2.0, 'motor3 ERROR')
    error_at = time.monotonic() - lost
    assert 0.2 <= stale_at <= 0.3 + 0.1 + 0.4      # + heartbeat period + slack
    assert 0.7 <= error_at <= 0.8 + 0.1 + 0.5
    assert 'heartbeat lost' in h.status('motor3').message
    with h.lock:
        levels = [level for _, name, level in h.diagnostic_history if name.endswith('motor3')]
    assert levels.index(3) < levels.index(2), 'STALE must come before ERROR'
    assert h.level('motor1') == 0 and h.level('motor2') == 0
    h.sim.drive(3).inject_heartbeat_loss(False)
    h.wait_for(lambda: h.level('motor3') == 0, 2.0, 'motor3 OK again')


def test_bridge_restart_starts_from_the_measured_position(harness):
    h = harness
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0)
    h.enable()
    h.command([1.7, 2.3, 2.6])
    h.wait_for(lambda: np.allclose(h.measured(), [1.7, 2.3, 2.6], atol=0.002), 3.0)
    h.stop_bridge()
    time.sleep(1.2)      # longer than the drives' master heartbeat time-out (1 s)
    resting = h.true_angles()
    # The drives stopped where they were (halted, disabled, then heartbeat fault).
    np.testing.assert_allclose(resting, [1.7, 2.3, 2.6], atol=0.01)
    h.drain_frames()
    with h.lock:
        h.setpoints.clear()
        h.joint_states.clear()
    h.start_bridge()
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0, 'new bridge feedback')
    response = h.call('recover')
    assert response.success, response.message
    time.sleep(0.3)
    frames = h.drain_frames()
    for node, angle in zip((1, 2, 3), resting):
        targets = [t for _, t in rpdos(frames, node)]
        assert targets, f'no RPDO to node {node}'
        # Every target the new bridge streamed is where the motor stands: no jump.
        assert max(abs(t * COUNT - angle) for t in targets) <= 2 * COUNT
    np.testing.assert_allclose(h.true_angles(), resting, atol=2 * COUNT)
    with h.lock:
        first = next(m for m in h.setpoints if np.all(np.isfinite(m.position)))
    np.testing.assert_allclose(first.position, resting, atol=2 * COUNT)


def test_bad_can_input_is_counted_and_moves_nothing(harness):
    h = harness
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0)
    h.enable()
    time.sleep(0.2)
    before_angles = h.true_angles()
    before_setpoints = h.setpoint()
    injector = can.Bus(interface='virtual', channel=h.channel)
    bad = [
        (0x7FF, b'\x01'), (0x050, b''), (0x7F0, b'\x00' * 8),        # unknown ids
        (0x181, b'\x37\x12\x00\x00'),                                  # TPDO1 with DLC 4
        (0x182, b'\x00' * 6),                                          # TPDO1 with DLC 6
        (0x282, b'\x00' * 8),                                          # TPDO2: not mapped
        (0x083, b'\x11\x86\x00'),                                      # EMCY with DLC 3
        (0x581, b'\x43\x00\x10'),                                      # SDO with DLC 3
        (0x185, b'\x37\x12\x00\x00\x00\x00'),                          # TPDO1 of node 5
        (0x70A, b'\x05'), (0x08C, b'\x00' * 8),                        # other nodes
        (0x702, b'\x05\x05'), (0x703, b'\x33'),                        # bad heartbeats
        (0x701, b'\x80'),                          # bit 7 set: not a boot-up (was one)
        (0x183, b'\x01\x00' + b'\x00' * 6),                              # statusword 0x0001
        (0x77F, b'\x05'),                                              # claims the master
    ]
    for cob_id, data in bad * 3:
        injector.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
    injector.send(can.Message(arbitration_id=0x18FF0001, data=b'\x01', is_extended_id=True))
    injector.send(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=6,
                              is_extended_id=False))
    injector.shutdown()

    def count(kind):
        value = h.value('can bus', f'bad frames: {kind}')
        return int(value) if value is not None else 0

    h.wait_for(lambda: count('foreign_node') >= 9, 2.0, 'bad frames counted')
    assert count('unknown_id') >= 9
    assert count('wrong_length') >= 6
    assert count('malformed_emcy') >= 3
    assert count('malformed_sdo') >= 3
    assert count('malformed_heartbeat') >= 9
    assert count('invalid_statusword') >= 3
    assert count('master_conflict') >= 3
    assert count('extended_id') >= 1
    assert count('remote_frame') >= 1
    assert h.level('can bus') == 1           # WARN: bad frames in the last seconds
    # Still alive and nothing moved.
    cycles = int(h.value('can bus', 'SYNC cycles'))
    time.sleep(0.3)
    h.wait_for(lambda: int(h.value('can bus', 'SYNC cycles')) > cycles + 10, 1.0)
    assert h.drive_states() == [cp.Cia402State.OPERATION_ENABLED] * 3
    np.testing.assert_allclose(h.true_angles(), before_angles, atol=1e-9)
    np.testing.assert_allclose(h.setpoint(), before_setpoints, atol=1e-12)
    np.testing.assert_allclose(h.measured(), before_angles, atol=2 * COUNT)


def test_bad_ros_commands_are_rejected_and_the_setpoint_held(harness):
    h = harness
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0)
    # Not enabled yet: even a good command is refused.
    h.command([2.1, 2.1, 2.1])
    h.enable()
    good = [2.2, 1.9, 2.05]
    h.command(good)
    h.wait_for(lambda: np.allclose(h.setpoint(), good, atol=COUNT), 3.0, 'good command')
    bad_commands = [
        ([math.nan, 2.0, 2.0], JOINTS), ([math.inf, 2.0, 2.0], JOINTS),
        ([2.0, 2.0], JOINTS[:2]), ([2.0, 2.0, 2.0, 2.0], JOINTS + ['theta4']),
        ([2.0, 2.0, 2.0], ['a', 'b', 'c']), ([2.0, 2.0, 2.0], ['theta1', 'theta1', 'theta2']),
        ([3.2, 2.0, 2.0], JOINTS), ([2.0, 0.1, 2.0], JOINTS),
    ]
    for positions, names in bad_commands:
        h.command(positions, names)
    h.trajectory([0.5, 0.4], [[2.0] * 3, [2.1] * 3])                 # time goes back
    h.trajectory([0.5, 0.5], [[2.0] * 3, [2.1] * 3])                 # time stands still
    h.trajectory([0.5], [[2.0] * 3], names=['theta1', 'theta2', 'x'])
    h.trajectory([0.5], [[2.0, math.nan, 2.0]])
    h.trajectory([0.5], [[2.0, 2.0, 3.5]])
    expected = 1 + len(bad_commands) + 5
    h.wait_for(lambda: int(h.value('can bus', 'rejected commands') or 0) >= expected, 2.0,
               'rejections counted')
    assert int(h.value('can bus', 'rejected commands')) == expected
    time.sleep(0.2)
    np.testing.assert_allclose(h.setpoint(), good, atol=COUNT)
    np.testing.assert_allclose(h.true_angles(), good, atol=0.002)
    # Commands in any joint order work.
    h.command([2.3, 2.1, 2.0], names=['theta3', 'theta1', 'theta2'])
    h.wait_for(lambda: np.allclose(h.setpoint(), [2.1, 2.0, 2.3], atol=COUNT), 3.0)


def _serialized_trajectory(tmp_path: Path, points: int) -> bytes:
    """A serialized JointTrajectory of ``points`` points, made in another process: its
    serialization holds that process's GIL for about a second."""
    import subprocess
    import sys

    path = tmp_path / f'trajectory-{points}.cdr'
    script = (
        'import sys\n'
        'from rclpy.serialization import serialize_message\n'
        'from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint\n'
        'from builtin_interfaces.msg import Duration\n'
        'n = int(sys.argv[2])\n'
        "m = JointTrajectory(joint_names=['theta1', 'theta2', 'theta3'])\n"
        'm.points = [JointTrajectoryPoint(positions=[2.0, 2.0, 2.0], velocities=[1e300] * 3,\n'
        '            time_from_start=Duration(sec=k // 100, nanosec=(k % 100) * 10**7))\n'
        '            for k in range(1, n + 1)]\n'
        "open(sys.argv[1], 'wb').write(serialize_message(m))\n")
    subprocess.run([sys.executable, '-c', script, str(path), str(points)], check=True,
                   timeout=120)
    return path.read_bytes()


def test_the_largest_message_a_user_can_publish_costs_the_sync_thread_nothing(harness,
                                                                              tmp_path):
    # Issue 11 item 4: a JointTrajectory of 10^5 points stopped SYNC for about a second
    # (rclpy deserializes in C holding the GIL) and faulted every drive on the lost master
    # heartbeat. Now it is read serialized, its size checked first, and refused unread.
    h = harness
    huge = _serialized_trajectory(tmp_path, 100_000)
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0)
    h.enable()
    held = h.setpoint()
    cycles = h.bridge.master.bus_snapshot().sync_cycles
    rejected = h.bridge.master.bus_snapshot().rejected_commands
    h.trajectory_pub.publish(huge)       # serialized bytes: no deserialization here
    h.wait_for(lambda: h.bridge.master.bus_snapshot().rejected_commands > rejected, 5.0,
               'the 10^5-point trajectory refused')
    h.wait_for(lambda: h.bridge.master.bus_snapshot().sync_cycles > cycles + 50, 3.0)
    intervals = h.bridge.master.sync_intervals()[-40:]
    assert intervals.max() < 0.5, f'SYNC stopped for {intervals.max():.3f} s'
    assert h.drive_states() == [cp.Cia402State.OPERATION_ENABLED] * 3
    assert not any(d.emcy_active for d in h.bridge.master.drive_snapshots())
    np.testing.assert_allclose(h.setpoint(), held, atol=COUNT)
    # A trajectory within the point bound but with absurd Hermite velocities is refused too.
    rejected = h.bridge.master.bus_snapshot().rejected_commands
    h.trajectory([0.5, 1.0], [[2.1] * 3, [2.2] * 3], velocities=[[1e300] * 3, [50.0] * 3])
    h.wait_for(lambda: h.bridge.master.bus_snapshot().rejected_commands > rejected, 2.0,
               'the 1e300 rad/s trajectory refused')
    time.sleep(0.2)
    np.testing.assert_allclose(h.setpoint(), held, atol=COUNT)


def test_halt_sets_bit_8_on_all_drives_in_one_sync_cycle(harness):
    h = harness
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0)
    h.enable()
    h.trajectory([2.0], [[1.0, 3.0, 1.0]])
    time.sleep(0.4)
    h.drain_frames()
    response = h.call('halt')
    assert response.success, response.message
    time.sleep(0.5)
    frames = h.drain_frames()
    # Split the RPDOs by the SYNC that precedes them.
    cycles: list[dict[int, int]] = []
    for frame in frames:
        if frame.arbitration_id == cp.SYNC_COB_ID:
            cycles.append({})
        elif 0x201 <= frame.arbitration_id <= 0x203 and cycles:
            cycles[-1][frame.arbitration_id - 0x200] = cp.decode_rpdo1(frame.data)[0]
    halted = [k for k, c in enumerate(cycles) if any(w & cp.CW_HALT_BIT for w in c.values())]
    assert halted, 'no RPDO with the halt bit'
    first = cycles[halted[0]]
    assert len(first) == 3 and all(w & cp.CW_HALT_BIT for w in first.values()), first
    assert all(all(w & cp.CW_HALT_BIT for w in c.values()) for c in cycles[halted[0]:])
    # The setpoint stops and holds; the motors stand still; new goals are refused.
    held = h.setpoint()
    time.sleep(0.2)
    np.testing.assert_allclose(h.setpoint(), held, atol=1e-12)
    # Velocities of a cycle whose TPDOs came late are NaN (unknown); the known ones are 0.
    with h.lock:
        known = [np.array(m.velocity) for m in h.joint_states[-20:]
                 if np.all(np.isfinite(m.velocity))]
    assert known and all(np.all(np.abs(v) < 1e-3) for v in known)
    h.command([2.0, 2.0, 2.0])
    time.sleep(0.2)
    np.testing.assert_allclose(h.setpoint(), held, atol=1e-12)
    # Enable resumes from the measured position without a jump.
    standing = h.true_angles()
    h.enable()
    time.sleep(0.1)
    np.testing.assert_allclose(h.true_angles(), standing, atol=2 * COUNT)
    h.command([2.0, 2.0, 2.0])
    h.wait_for(lambda: np.allclose(h.measured(), 2.0, atol=0.002), 3.0)


def test_disable_and_shutdown_halt_then_disable(harness):
    h = harness
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0)
    h.enable()
    response = h.call('disable')
    assert response.success, response.message
    assert h.drive_states() == [cp.Cia402State.SWITCH_ON_DISABLED] * 3
    h.enable()
    h.trajectory([2.0], [[1.0, 3.0, 1.0]])
    time.sleep(0.3)
    h.drain_frames()
    h.stop_bridge()
    assert h.drive_states() == [cp.Cia402State.SWITCH_ON_DISABLED] * 3
    frames = h.drain_frames()
    for node in (1, 2, 3):
        words = [w for w, _ in rpdos(frames, node)]
        first_halt = next(i for i, w in enumerate(words) if w & cp.CW_HALT_BIT)
        first_disable = next(i for i, w in enumerate(words) if w & 0x0F == 0)
        assert first_halt < first_disable, words
        assert words[-1] & 0x0F == cp.CW_DISABLE_VOLTAGE
    # After the bridge is gone no SYNC and no master heartbeat appear.
    time.sleep(0.15)
    later = h.drain_frames()
    assert not [f for f in later if f.arbitration_id in (cp.SYNC_COB_ID, 0x77F)]


def test_enable_reports_faulted_drives_and_recover_resets_them(harness):
    h = harness
    h.wait_for(lambda: np.all(np.isfinite(h.measured())), 3.0)
    h.sim.drive(1).inject_emcy(0x4310, fault=True)
    h.wait_for(lambda: h.level('motor1') == 2, 2.0, 'motor1 ERROR')
    response = h.call('enable')
    assert not response.success
    assert 'node 1' in response.message and 'recover' in response.message
    assert h.drive_states()[1:] == [cp.Cia402State.OPERATION_ENABLED] * 2
    response = h.call('recover')
    assert response.success, response.message
    assert h.drive_states() == [cp.Cia402State.OPERATION_ENABLED] * 3
    h.wait_for(lambda: h.level('motor1') == 0, 2.0, 'motor1 OK')


class FlakyBus(VirtualBus):
    """A virtual bus that can be made to vanish: send, receive and open fail."""

    broken = threading.Event()

    def send(self, msg, timeout=None):
        if self.broken.is_set():
            raise can.CanOperationError('Network is down (simulated)', 100)
        super().send(msg, timeout)

    def _recv_internal(self, timeout):
        if self.broken.is_set():
            time.sleep(0.01)
            raise can.CanOperationError('Network is down (simulated)', 100)
        return super()._recv_internal(timeout)


def test_vanished_bus_is_reported_and_reopened(make_harness):
    FlakyBus.broken.clear()

    def factory(interface, channel, bitrate):
        if FlakyBus.broken.is_set():
            raise can.CanInitializationError('No such device (simulated)')
        return FlakyBus(channel=channel)

    h = make_harness(bus_factory=factory)
    h.wait_for(lambda: h.value('can bus', 'state') == 'active', 3.0, 'bus active')
    FlakyBus.broken.set()
    h.wait_for(lambda: h.value('can bus', 'state') == 'lost', 3.0, 'bus lost')
    assert h.level('can bus') == 2
    assert int(h.value('can bus', 'send errors')) >= 1
    time.sleep(0.5)       # a few failed reopen attempts
    FlakyBus.broken.clear()
    h.wait_for(lambda: h.value('can bus', 'state') == 'active', 6.0, 'bus reopened')
    assert int(h.value('can bus', 'reopen count')) >= 1
    cycles = int(h.value('can bus', 'SYNC cycles'))
    h.wait_for(lambda: int(h.value('can bus', 'SYNC cycles')) > cycles + 5, 2.0)
    # The drives faulted on the lost master heartbeat; recover brings them back.
    response = h.call('recover')
    assert response.success, response.message


def test_runtime_parameter_changes_are_validated(harness):
    from rclpy.parameter import Parameter

    bridge = harness.bridge
    result = bridge.set_parameters([Parameter('max_velocity', value=[1.0, -1.0, 1.0])])[0]
    assert not result.successful and 'max_velocity' in result.reason
    result = bridge.set_parameters([Parameter('motor_limits.lower', value=[0.35, 3.1, 0.35])])[0]
    assert not result.successful and 'motor_limits' in result.reason
    result = bridge.set_parameters([Parameter('heartbeat_fault_timeout', value=0.1)])[0]
    assert not result.successful and 'heartbeat_timeout' in result.reason
    result = bridge.set_parameters([Parameter('sync_period', value=0.002)])[0]
    assert not result.successful and 'read-only' in result.reason
    # In range, but inconsistent with the others (issue 11 item 6): refused with the reason.
    result = bridge.set_parameters([Parameter('motor_limits.upper', value=[3.05, 100.0, 3.05])])[0]
    assert not result.successful and '[0, 2π]' in result.reason
    result = bridge.set_parameters([Parameter('heartbeat_timeout', value=0.15)])[0]
    assert not result.successful and 'heartbeat_period_ms' in result.reason
    result = bridge.set_parameters([Parameter('master_heartbeat_period_ms', value=600)])[0]
    assert not result.successful and 'master_heartbeat_timeout_ms' in result.reason
    result = bridge.set_parameters([Parameter('max_velocity', value=[0.5, 0.5, 0.5])])[0]
    assert result.successful, result.reason
    assert bridge.master.limits.max_velocity.tolist() == [0.5, 0.5, 0.5]
    # New motor limits reach the drives' software position limits (0x607D) over SDO.
    assert bridge.master.wait_for_boot(5.0)
    result = bridge.set_parameters([Parameter('motor_limits.upper', value=[3.0, 3.05, 3.05])])[0]
    assert result.successful, result.reason
    expected = UNITS.counts_from_angle(3.0)
    harness.wait_for(lambda: harness.sim.drive(1).object_value(0x607D, 2) == expected, 3.0,
                     '0x607D:02 of drive 1 rewritten')
    assert harness.sim.drive(2).object_value(0x607D, 2) == UNITS.counts_from_angle(3.05)


def test_bad_startup_parameters_raise_value_errors(ros_context):
    from rclpy.parameter import Parameter

    from canfield_ros.nodes.can_bridge import CanBridgeNode

    for name, value, match in (('can_interface', 'pcan', 'can_interface'),
                               ('node_ids', [1, 2, 2], 'distinct'),
                               ('master_node_id', 2, 'master_node_id'),
                               ('direction', [1, 0, 1], 'direction'),
                               ('joint_names', ['a', 'b', 'c'], 'joint_names')):
        with pytest.raises(ValueError, match=match):
            CanBridgeNode(context=ros_context, parameter_overrides=[
                Parameter('can_channel', value=f'bad-{uuid.uuid4().hex[:8]}'),
                Parameter(name, value=value)])
