"""Issue 11, item 9: node processes stop cleanly on SIGINT, and the runner uses public rclpy.

The ``take_message`` crash ("Unable to convert call argument '0' to Python object"):
rclpy's default SIGINT handling raises ``KeyboardInterrupt`` at the next bytecode of the
main thread; inside rclpy's conversion of a taken message to Python (the generated
message setters are Python code) that makes the conversion return NULL, which pybind11
reports as that RuntimeError. The test below makes the signal land exactly there: a
profile hook sends SIGINT to the process from within the first ``JointState.position``
setter that a take runs. Run inside the private network namespace (see conftest.py).
"""
from __future__ import annotations

import inspect
import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.ros

#: A node process run through canfield_ros.ros.runner.run_node; SIGINT arrives in the middle
#: of the conversion of the first message it takes.
SIGNAL_IN_TAKE = textwrap.dedent('''
    import os, signal, sys
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from canfield_ros.ros.qos import FEEDBACK_QOS
    from canfield_ros.ros.runner import run_node

    def hook(frame, event, arg):
        if event == 'call' and frame.f_code.co_name == 'position' \\
                and frame.f_code.co_filename.endswith('_joint_state.py') \\
                and frame.f_back is not None and frame.f_back.f_code.co_name != '__init__':
            sys.setprofile(None)
            os.kill(os.getpid(), signal.SIGINT)  # Python runs its handler right here

    class Listener(Node):
        def __init__(self):
            super().__init__('listener')
            self.create_subscription(JointState, 'probe_states', self.heard, FEEDBACK_QOS)
            print('listening', flush=True)

        def heard(self, message):
            print('heard', len(message.position), flush=True)

    sys.setprofile(hook)
    run_node(Listener)
    print('clean exit', flush=True)
''')


def test_sigint_inside_a_message_take_stops_the_node_cleanly(ros_context):
    import rclpy
    from sensor_msgs.msg import JointState

    from canfield_ros.ros.qos import FEEDBACK_QOS

    process = subprocess.Popen([sys.executable, '-c', SIGNAL_IN_TAKE], cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env=dict(os.environ, PYTHONUNBUFFERED='1'))
    node = rclpy.create_node('talker', context=ros_context)
    publisher = node.create_publisher(JointState, 'probe_states', FEEDBACK_QOS)
    try:
        deadline = time.monotonic() + 20.0
        while process.poll() is None and time.monotonic() < deadline:
            publisher.publish(JointState(position=[1.0, 2.0, 3.0]))
            time.sleep(0.02)
        output, _ = process.communicate(timeout=10.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        node.destroy_node()
    assert 'Unable to convert' not in output, output
    assert 'Traceback' not in output, output
    assert process.returncode == 0, output
    assert 'clean exit' in output, output


def test_service_callbacks_run_in_workers_and_the_rest_in_the_spinning_thread(ros_context):
    """A service that waits does not hold up subscriptions; no busy loop while idle."""
    import rclpy
    from std_msgs.msg import Empty
    from std_srvs.srv import Trigger

    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup

    from canfield_ros.ros.runner import ServiceWorkerExecutor

    server = rclpy.create_node('server', context=ros_context)
    client_node = rclpy.create_node('client', context=ros_context)
    threads: dict[str, set[str]] = {'service': set(), 'subscription': set()}
    release = threading.Event()
    heard = []

    def serve(request, response):
        threads['service'].add(threading.current_thread().name)
        release.wait(30.0)
        response.success = True
        return response

    def hear(message):
        threads['subscription'].add(threading.current_thread().name)
        heard.append(time.monotonic())

    # Its own callback group: the node's default group is mutually exclusive, and would
    # hold the subscription back while the service runs.
    server.create_service(Trigger, 'wait_a_bit', serve,
                          callback_group=MutuallyExclusiveCallbackGroup())
    server.create_subscription(Empty, 'ping', hear, 10)
    publisher = client_node.create_publisher(Empty, 'ping', 10)
    client = client_node.create_client(Trigger, 'wait_a_bit')
    executor = ServiceWorkerExecutor(context=ros_context)
    executor.add_node(server)
    executor.add_node(client_node)
    spinner = threading.Thread(target=executor.spin, name='spinning')
    spinner.start()
    try:
        assert client.wait_for_service(timeout_sec=5.0)
        deadline = time.monotonic() + 10.0
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        future = client.call_async(Trigger.Request())
        deadline = time.monotonic() + 5.0
        while not threads['service'] and time.monotonic() < deadline:
            time.sleep(0.01)
        # The service waits in its worker; subscriptions go on in the spinning thread.
        for _ in range(20):
            publisher.publish(Empty())
            time.sleep(0.01)
        deadline = time.monotonic() + 5.0
        while len(heard) < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not future.done() and len(heard) >= 10, (future.done(), len(heard))
        release.set()
        deadline = time.monotonic() + 5.0
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.done() and future.result().success
        assert threads['subscription'] == {'spinning'}
        assert len(threads['service']) == 1
        assert next(iter(threads['service'])).startswith('service')
        # Idle: the spinning thread blocks in the wait set (CPU time well below wall time).
        cpu = time.process_time()
        time.sleep(1.0)
        assert time.process_time() - cpu < 0.3
    finally:
        executor.shutdown(timeout_sec=1.0)
        spinner.join(timeout=5.0)
        server.destroy_node()
        client_node.destroy_node()
    assert not spinner.is_alive()


def test_the_runner_uses_only_public_rclpy():
    from canfield_ros.ros import runner

    source = inspect.getsource(runner)
    code = '\n'.join(line for line in source.splitlines()
                     if not line.lstrip().startswith('#'))
    assert 'rclpy._' not in code and '_spin_once_impl' not in code
