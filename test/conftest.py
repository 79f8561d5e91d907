"""Shared pytest fixtures and safety rules for the canfield_ros tests.

Tests that start ROS nodes (DDS traffic) or open a multicast CAN bus must never run on
the open network. scripts/run_tests.sh runs pytest inside a private network namespace
(only loopback, multicast routed to it) and sets ``CANFIELD_NETNS=1``. Outside it, every
test marked ``ros`` or ``netns`` -- and every test that uses the ``ros_context`` fixture --
is skipped with a reason.

Helpers for tests come as fixtures (``from conftest import ...`` is unreliable: test/hil
has a conftest.py too, and both are imported under the module name ``conftest``)::

    def test_something(ros_context, ros_executor, spin_until):
        node = rclpy.create_node('probe', context=ros_context)
        ros_executor.add_node(node)
        assert spin_until(ros_executor, lambda: ..., timeout=5.0)
"""
from __future__ import annotations

import os
import re
import socket
from typing import TYPE_CHECKING, Any, Callable, Iterator

import pytest

import harness

if TYPE_CHECKING:  # the annotations only; rclpy is imported inside the fixtures, after the netns check
    import rclpy.context
    import rclpy.executors

# hypothesis is in requirements.txt: without it the environment is broken (a failure).
from hypothesis import HealthCheck, settings

#: Markers whose tests need the private network namespace.
NETNS_MARKERS = ('ros', 'netns')
#: Fixtures that imply the ``ros`` marker.
ROS_FIXTURES = ('ros_context', 'ros_executor')

# Seeded and without per-example deadlines: property tests must give the same verdict on
# every run and not depend on how busy a 2-core CI machine is.
settings.register_profile(
    'canfield',
    derandomize=True,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get('CANFIELD_HYPOTHESIS_PROFILE', 'canfield'))


def interface_names() -> set[str]:
    """Names of the network interfaces of this process's network namespace.

    ``socket.if_nameindex`` asks the kernel for the current namespace (``/sys/class/net``
    would show the namespace that mounted sysfs instead).
    """
    return {name for _, name in socket.if_nameindex()}


def in_private_netns() -> tuple[bool, str]:
    """Whether this process runs in run_tests.sh's private namespace, and why not."""
    if os.environ.get('CANFIELD_NETNS') != '1':
        return False, ('needs the private network namespace: run through scripts/run_tests.sh '
                       '(CANFIELD_NETNS is not 1)')
    # Loopback only; virtual CAN interfaces (scripts/hil_tier.sh adds vcan0) carry no IP.
    others = sorted(n for n in interface_names() if n != 'lo' and not re.fullmatch(r'vcan\d+', n))
    if others:
        return False, f'CANFIELD_NETNS=1 but interfaces other than lo exist: {others}'
    return True, ''


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    ok, reason = in_private_netns()
    for item in items:
        if any(f in getattr(item, 'fixturenames', ()) for f in ROS_FIXTURES):
            item.add_marker(pytest.mark.ros)
        if not ok and any(item.get_closest_marker(m) for m in NETNS_MARKERS):
            item.add_marker(pytest.mark.skip(reason=reason))


def pytest_report_header(config: pytest.Config) -> str:
    ok, reason = in_private_netns()
    if ok:
        return (f"canfield: private netns, ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')}, "
                f"RMW={os.environ.get('RMW_IMPLEMENTATION', 'default')}")
    return f'canfield: NOT in the private netns, ros/netns tests skipped ({reason})'


@pytest.fixture
def ros_context() -> Iterator['rclpy.context.Context']:
    """A fresh, initialised rclpy context, shut down after the test.

    Each test gets its own context, so nodes, executors and the global context of other
    tests cannot leak into it.
    """
    ok, reason = in_private_netns()
    if not ok:  # also guards direct use from unmarked helpers
        pytest.skip(reason)
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture
def ros_executor(ros_context) -> Iterator['rclpy.executors.SingleThreadedExecutor']:
    """A single-threaded executor on ``ros_context``; its nodes are destroyed afterwards."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=ros_context)
    try:
        yield executor
    finally:
        nodes = list(executor.get_nodes())
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()


# The waits, service calls and processes every test shares (test/harness.py).
spin_executor_until = harness.spin_until


@pytest.fixture
def spin_until() -> Callable[..., bool]:
    """``spin_until(executor, predicate, timeout, period=0.05) -> bool``; see
    :func:`harness.spin_until`."""
    return harness.spin_until


@pytest.fixture
def nodes(tmp_path) -> Iterator[harness.NodeProcesses]:
    """The package's nodes as processes on a CAN channel of their own
    (:class:`harness.NodeProcesses`); every one still running is stopped at the end, also
    after a failure."""
    processes = harness.NodeProcesses(tmp_path, harness.unique_channel('e2e'))
    try:
        yield processes
    finally:
        processes.stop_all()  # never leave a process behind


@pytest.fixture
def spinner(ros_context) -> Iterator[harness.Spinner]:
    """A multi-threaded executor on ``ros_context`` spun in a background thread
    (:class:`harness.Spinner`); its nodes are destroyed afterwards."""
    spinner = harness.Spinner(ros_context)
    try:
        yield spinner
    finally:
        spinner.shutdown()


@pytest.fixture
def drive_simulator() -> Iterator[Callable[..., Any]]:
    """Factory fixture: ``drive_simulator(config=None, start=True) -> (simulator, channel)``
    makes a :class:`canfield_ros.fieldbus.drive_simulator.DriveSimulator` on a python-can virtual bus of
    its own channel and starts it (``start=False``: the caller starts it, e.g. once its
    own bus listens for the boot-up frames); every one is stopped after the test."""
    from canfield_ros.fieldbus.drive_simulator import DriveSimulator

    started = []

    def make(config=None, start: bool = True):
        channel = harness.unique_channel('drive-sim-test')
        simulator = DriveSimulator(config, interface='virtual', channel=channel)
        started.append(simulator)
        if start:
            simulator.start()
        return simulator, channel

    try:
        yield make
    finally:
        for simulator in reversed(started):
            simulator.stop()
