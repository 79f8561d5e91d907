"""The ROS 2 environment the package relies on: rclpy pub/sub and services work inside
the private network namespace, and every standard interface package it uses imports."""
import importlib
import os
import socket

import pytest

INTERFACE_MODULES = [
    'std_msgs.msg',
    'sensor_msgs.msg',
    'geometry_msgs.msg',
    'trajectory_msgs.msg',
    'diagnostic_msgs.msg',
    'visualization_msgs.msg',
    'std_srvs.srv',
]


@pytest.mark.parametrize('module', INTERFACE_MODULES)
def test_interface_package_imports(module):
    mod = importlib.import_module(module)
    assert mod.__name__ == module


def test_message_types_used_by_the_package_exist():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import Vector3Stamped
    from sensor_msgs.msg import JointState
    from std_srvs.srv import SetBool, Trigger
    from trajectory_msgs.msg import JointTrajectory
    from visualization_msgs.msg import MarkerArray

    state = JointState(name=['theta1', 'theta2', 'theta3'], position=[1.0, 2.0, 3.0])
    assert list(state.position) == [1.0, 2.0, 3.0]
    assert DiagnosticStatus.ERROR == b'\x02'
    for cls in (DiagnosticArray, Vector3Stamped, SetBool, Trigger, JointTrajectory,
                MarkerArray):
        assert cls.__name__


@pytest.mark.ros
def test_namespace_is_private():
    names = {name for _, name in socket.if_nameindex()}
    assert 'lo' in names
    assert not [n for n in names if n != 'lo' and not n.startswith('vcan')], names
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


@pytest.mark.ros
def test_rmw_is_fast_dds(ros_context):
    from rclpy.utilities import get_rmw_implementation_identifier

    assert get_rmw_implementation_identifier() == 'rmw_fastrtps_cpp'


@pytest.mark.ros
def test_string_round_trip_between_two_nodes(ros_context, ros_executor, spin_until):
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    talker = rclpy.create_node('env_talker', context=ros_context)
    listener = rclpy.create_node('env_listener', context=ros_context)
    ros_executor.add_node(talker)
    ros_executor.add_node(listener)
    received = []
    listener.create_subscription(String, 'env_chatter', lambda m: received.append(m.data), qos)
    publisher = talker.create_publisher(String, 'env_chatter', qos)

    assert spin_until(ros_executor, lambda: publisher.get_subscription_count() == 1, 10.0), \
        'subscriber was never discovered'
    for i in range(3):
        publisher.publish(String(data=f'hello canfield {i}'))
    assert spin_until(ros_executor, lambda: len(received) == 3, 10.0), received
    assert received == ['hello canfield 0', 'hello canfield 1', 'hello canfield 2']


@pytest.mark.ros
def test_service_round_trip(ros_context, ros_executor, spin_until):
    import rclpy
    from std_srvs.srv import SetBool

    server = rclpy.create_node('env_server', context=ros_context)
    client_node = rclpy.create_node('env_client', context=ros_context)
    ros_executor.add_node(server)
    ros_executor.add_node(client_node)

    def handle(request, response):
        response.success = request.data
        response.message = 'enabled' if request.data else 'disabled'
        return response

    server.create_service(SetBool, 'env_enable', handle)
    client = client_node.create_client(SetBool, 'env_enable')
    assert spin_until(ros_executor, client.service_is_ready, 10.0), 'service never appeared'
    future = client.call_async(SetBool.Request(data=True))
    assert spin_until(ros_executor, future.done, 10.0)
    assert future.result().success is True
    assert future.result().message == 'enabled'
