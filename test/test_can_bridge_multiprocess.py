"""CAN bridge and drive simulator as separate processes over ``udp_multicast``.

The test starts ``python -m canfield_ros.nodes.drive_sim`` and ``python -m
canfield_ros.nodes.can_bridge`` with the package's parameter files plus an override for the
bus, and drives them through rclpy only: the bridge's services and topics, and the
simulator's ``power_cycle_motor2`` service for the fault. Runs only inside the private
network namespace (see conftest.py).
"""
from __future__ import annotations

import subprocess
import sys
import threading
import uuid
from pathlib import Path

import numpy as np
import pytest

import harness
from harness import CONFIG
JOINTS = ['theta1', 'theta2', 'theta3']


def start(module: str, node: str, channel: str, tmp_path: Path, files: list[str]
          ) -> subprocess.Popen:
    overrides = tmp_path / f'{node}.yaml'
    # A node's own section beats '-p' ('/**'), so override with a later file.
    overrides.write_text(f'/canfield/{node}:\n  ros__parameters:\n'
                         '    can_interface: udp_multicast\n'
                         f'    can_channel: {channel}\n')
    command = [sys.executable, '-m', module, '--ros-args']
    for name in files:
        command += ['--params-file', str(CONFIG / name)]
    command += ['--params-file', str(overrides)]
    return harness.start_logged_process(command, tmp_path / f'{node}.log',
                                        env={'ROS_LOG_DIR': str(tmp_path / 'ros_log')})


def stop(process: subprocess.Popen) -> tuple[int, str]:
    """SIGINT, SIGKILL after 10 s; the exit code and the output."""
    return harness.stop_process(process, grace=10.0), harness.process_output(process)


@pytest.mark.netns
def test_bridge_and_simulator_in_separate_processes(ros_context, tmp_path):
    import rclpy
    from builtin_interfaces.msg import Duration
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    channel = f'mp-{uuid.uuid4().hex[:10]}'
    sim = start('canfield_ros.nodes.drive_sim', 'drive_sim', channel, tmp_path,
                ['drives.yaml', 'drive_sim.yaml'])
    bridge = start('canfield_ros.nodes.can_bridge', 'can_bridge', channel, tmp_path,
                   ['drives.yaml', 'geometry.yaml', 'can_bridge.yaml'])
    probe = rclpy.create_node('probe', namespace='/canfield', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    lock = threading.Lock()
    latest: dict[str, object] = {}

    def on_states(msg):
        with lock:
            latest['states'] = msg

    def on_diagnostics(msg):
        with lock:
            for status in msg.status:
                latest[status.name] = status

    probe.create_subscription(JointState, 'joint_states', on_states, qos_profile_sensor_data)
    probe.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    trajectories = probe.create_publisher(JointTrajectory, 'joint_trajectory', 10)
    clients = {name: probe.create_client(Trigger, service) for name, service in (
        ('enable', 'can_bridge/enable'), ('recover', 'can_bridge/recover'),
        ('power_cycle_motor2', 'drive_sim/power_cycle_motor2'))}

    def spin_until(predicate, timeout):
        return harness.spin_until(executor, predicate, timeout, period=0.02)

    def measured():
        with lock:
            msg = latest.get('states')
        return np.full(3, np.nan) if msg is None else np.array(msg.position)

    def level(motor):
        with lock:
            status = latest.get(f'canfield/can_bridge: motor{motor}')
        return None if status is None else status.level[0]

    def call(client, request):
        return harness.call_service(executor, client, request, timeout=10.0)

    def message(motor):
        with lock:
            status = latest.get(f'canfield/can_bridge: motor{motor}')
        return '' if status is None else status.message

    try:
        assert spin_until(lambda: np.all(np.isfinite(measured())), 20.0), \
            'no joint_states from the bridge process'
        np.testing.assert_allclose(measured(), 2.0, atol=1e-3)
        response = call(clients['enable'], Trigger.Request())
        assert response.success, response.message

        target = [1.7, 2.3, 2.1]
        msg = JointTrajectory(joint_names=JOINTS, points=[JointTrajectoryPoint(
            positions=target, time_from_start=Duration(sec=1))])
        trajectories.publish(msg)
        assert spin_until(lambda: np.allclose(measured(), target, atol=0.002), 5.0), \
            f'measured {measured()} did not reach {target}'
        assert spin_until(lambda: all(level(i) == 0 for i in (1, 2, 3)), 3.0)

        # Power loss of motor 2 (the simulator's power_cycle_motor2 service): the drive
        # reboots, disabled; the bridge reports it as ERROR until recover.
        response = call(clients['power_cycle_motor2'], Trigger.Request())
        assert response.success, response.message
        assert spin_until(lambda: level(2) in (2, 3), 3.0), 'motor2 not STALE/ERROR'
        assert spin_until(lambda: level(2) == 2, 5.0), 'motor2 not ERROR after the reboot'
        assert level(1) == 0 and level(3) == 0
        assert spin_until(lambda: level(2) == 2 and 'rebooted' in message(2), 5.0), message(2)
        response = call(clients['recover'], Trigger.Request())
        assert response.success, response.message
        assert spin_until(lambda: all(level(i) == 0 for i in (1, 2, 3)), 3.0)
        msg.points[0].positions = [2.0, 2.0, 2.0]
        trajectories.publish(msg)
        assert spin_until(lambda: np.allclose(measured(), 2.0, atol=0.002), 5.0), measured()
    finally:
        executor.shutdown(timeout_sec=1.0)
        probe.destroy_node()
        bridge_code, bridge_output = stop(bridge)
        sim_code, sim_output = stop(sim)
    assert 'Traceback' not in bridge_output, bridge_output
    assert 'Traceback' not in sim_output, sim_output
    assert bridge_code == 0, bridge_output
