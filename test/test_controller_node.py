"""Controller node through real rclpy publishers, subscribers and services.

A fake CAN bridge stands in for can_bridge: it samples every received joint_trajectory
with the bridge's own Hermite sampler (canfield_ros.core.setpoint_stream.Trajectory) and
publishes the result as joint_states every 10 ms (perfect tracking). Runs only inside the
private network namespace (marker ``ros`` via the ``ros_context`` fixture).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import harness
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped, Vector3Stamped  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from canfield_ros.nodes.controller import DEFAULT_PARAMETERS, ControllerNode  # noqa: E402
from canfield_ros.ros.qos import (  # noqa: E402
    COMMAND_QOS,
    FEEDBACK_QOS,
    LATCHED_QOS,
    TRAJECTORY_QOS,
)
from canfield_ros.core.kinematics import (  # noqa: E402
    Geometry,
    Limits,
    base_angles_from_pointing,
    base_angles_from_tpp,
    forward_kinematics,
    tpp_from_base_angles,
)
from canfield_ros.ros.ros_conversions import seconds_from_time, time_from_seconds  # noqa: E402
from canfield_ros.core.setpoint_stream import Trajectory as BridgeTrajectory  # noqa: E402

pytestmark = pytest.mark.ros

GEOMETRY = Geometry(0.08, 0.12)
LIMITS = Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)
VMAX = np.array(DEFAULT_PARAMETERS["max_velocity"])
AMAX = np.array(DEFAULT_PARAMETERS["max_acceleration"])
HOME = base_angles_from_pointing(GEOMETRY, [0.0, 0.0, 0.09], limits=LIMITS).base_angles
NAMESPACE = "/canfield"


class FakeBridge(Node):
    """Executes joint_trajectory perfectly and reports it as joint_states every 10 ms."""

    def __init__(self, context, start=HOME):
        super().__init__("fake_bridge", namespace=NAMESPACE, context=context)
        self.position = np.asarray(start, dtype=float).copy()
        self.trajectory: BridgeTrajectory | None = None
        self.received: list[JointTrajectory] = []
        self.publisher = self.create_publisher(JointState, "joint_states", FEEDBACK_QOS)
        self.create_subscription(JointTrajectory, "joint_trajectory", self.on_trajectory, TRAJECTORY_QOS)
        self.create_timer(0.01, self.tick)

    def on_trajectory(self, message: JointTrajectory) -> None:
        assert list(message.joint_names) == ["theta1", "theta2", "theta3"]
        self.received.append(message)
        times = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in message.points])
        self.trajectory = BridgeTrajectory(
            seconds_from_time(message.header.stamp), times,
            np.array([list(p.positions) for p in message.points]),
            np.array([list(p.velocities) for p in message.points]),
        )

    def tick(self) -> None:
        now = self.get_clock().now()
        if self.trajectory is not None:
            self.position = self.trajectory.sample(now.nanoseconds * 1e-9)
        message = JointState(name=["theta1", "theta2", "theta3"], position=self.position.tolist(),
                             velocity=[0.0] * 3, effort=[0.0] * 3)
        message.header.stamp = now.to_msg()   # the time the position is for
        self.publisher.publish(message)


class Probe(Node):
    """The user: publishes commands, records what the controller publishes."""

    def __init__(self, context):
        super().__init__("probe", namespace=NAMESPACE, context=context)
        self.commands = {
            scheme: self.create_publisher(JointState, f"command/{scheme}", COMMAND_QOS)
            for scheme in ("base_angles", "tpp", "pointing")
        }
        self.direction = self.create_publisher(Vector3Stamped, "command/direction", COMMAND_QOS)
        self.fault = self.create_publisher(DiagnosticStatus, "fault", LATCHED_QOS)
        self.trajectories: list[JointTrajectory] = []
        self.statuses: list[DiagnosticStatus] = []
        self.pointing: list[JointState] = []
        self.tpp: list[JointState] = []
        self.poses: list[PoseStamped] = []
        self.markers: list[MarkerArray] = []
        self.create_subscription(JointTrajectory, "joint_trajectory", self.trajectories.append, TRAJECTORY_QOS)
        self.create_subscription(DiagnosticStatus, "status", self.statuses.append, LATCHED_QOS)
        self.create_subscription(JointState, "state/pointing", self.pointing.append, FEEDBACK_QOS)
        self.create_subscription(JointState, "state/tpp", self.tpp.append, FEEDBACK_QOS)
        self.create_subscription(PoseStamped, "state/pose", self.poses.append, FEEDBACK_QOS)
        self.create_subscription(MarkerArray, "markers", self.markers.append, 10)
        self.clients_ = {name: self.create_client(Trigger, name) for name in ("enable", "disable", "stop", "home")}

    def send(self, scheme: str, values, names=None) -> None:
        message = JointState(position=[float(v) for v in values])
        if names is not None:
            message.name = list(names)
        self.commands[scheme].publish(message)

    def send_direction(self, vector, frame="canfield_base", stamp=None) -> None:
        """A direction; with ``stamp`` (s) a sample of a moving target, else a slew."""
        message = Vector3Stamped()
        message.header.frame_id = frame
        if stamp is not None:
            message.header.stamp = time_from_seconds(stamp)
        message.vector.x, message.vector.y, message.vector.z = (float(v) for v in vector)
        self.direction.publish(message)


@pytest.fixture
def system(ros_context, ros_executor, spin_until):
    """Controller, fake bridge and probe in one executor, connected and enabled."""
    controller = ControllerNode(namespace=NAMESPACE, context=ros_context)
    bridge = FakeBridge(ros_context)
    probe = Probe(ros_context)
    for node in (controller, bridge, probe):
        ros_executor.add_node(node)

    def spin(predicate, timeout=5.0):
        return spin_until(ros_executor, predicate, timeout, period=0.01)

    def call(name: str) -> Trigger.Response:
        return harness.call_service(ros_executor, probe.clients_[name], timeout=5.0, period=0.01)

    def connected():
        return (probe.count_subscribers(f"{NAMESPACE}/command/pointing") > 0
                and probe.count_subscribers(f"{NAMESPACE}/command/direction") > 0
                and probe.count_subscribers(f"{NAMESPACE}/command/tpp") > 0
                and probe.count_subscribers(f"{NAMESPACE}/command/base_angles") > 0
                and probe.count_publishers(f"{NAMESPACE}/joint_trajectory") > 0
                and controller.measured_position is not None and len(probe.statuses) > 0)

    assert spin(connected, 10.0)

    class System:
        pass

    s = System()
    s.controller, s.bridge, s.probe, s.spin, s.call = controller, bridge, probe, spin, call
    return s


def last_status(probe) -> dict[str, str]:
    status = probe.statuses[-1]
    return {"level": status.level[0], "message": status.message, **{kv.key: kv.value for kv in status.values}}


def arrays(message: JointTrajectory):
    times = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in message.points])
    positions = np.array([list(p.positions) for p in message.points])
    velocities = np.array([list(p.velocities) for p in message.points])
    accelerations = np.array([list(p.accelerations) for p in message.points])
    return times, positions, velocities, accelerations


def assert_executable(message: JointTrajectory, synchronized: bool = True) -> None:
    """Within the motor limits and the workspace; every sampled step within v and a limits;
    the moving motors start and finish together."""
    times, q, v, a = arrays(message)
    assert np.all(q >= LIMITS.lower - 1e-9) and np.all(q <= LIMITS.upper + 1e-9)
    assert np.all(forward_kinematics(GEOMETRY, q).valid)
    assert np.all(np.abs(v) <= VMAX * (1 + 1e-6)) and np.all(np.abs(a) <= AMAX * (1 + 1e-6))
    bridge = BridgeTrajectory(0.0, times, q, v)
    dt = 0.002
    samples = np.array([bridge.sample(t) for t in np.arange(0.0, times[-1] + 2 * dt, dt)])
    assert np.all(np.abs(np.diff(samples, axis=0)) / dt <= VMAX * 1.02)
    coarse = samples[::5]
    assert np.all(np.abs(np.diff(coarse, 2, axis=0)) / (5 * dt) ** 2 <= AMAX * 1.02)
    moved = np.abs(q[-1] - q[0]) > 1e-3
    for motor in np.flatnonzero(moved if synchronized else []):
        column = q[:, motor]
        assert abs(column[1] - column[0]) > 0.0
        assert abs(column[-2] - column[-1]) > 0.0


def wait_until_idle(s, message: JointTrajectory) -> None:
    times = arrays(message)[0]
    end = seconds_from_time(message.header.stamp) + times[-1]
    assert s.spin(lambda: s.controller.get_clock().now().nanoseconds * 1e-9 > end + 0.05, times[-1] + 3.0)


def command_and_wait(s, send, count_before=None):
    """Send, then wait for the trajectory and the status that reports it."""
    count = len(s.probe.trajectories) if count_before is None else count_before
    statuses = len(s.probe.statuses)
    send()
    assert s.spin(lambda: len(s.probe.trajectories) > count), last_status(s.probe)
    assert s.spin(lambda: len(s.probe.statuses) > statuses)
    return s.probe.trajectories[-1]


# ----------------------------------------------------------------------------------------


def test_disabled_controller_rejects_and_publishes_nothing(system):
    s = system
    assert last_status(s.probe)["mode"] == "disabled"
    statuses = len(s.probe.statuses)
    s.probe.send("pointing", [0.3, 1.0, 0.09])
    assert s.spin(lambda: len(s.probe.statuses) > statuses)
    status = last_status(s.probe)
    assert status["result"] == "rejected" and "disabled" in status["reason"]
    s.spin(lambda: False, 0.2)
    assert s.probe.trajectories == []


def test_every_scheme_ends_at_the_core_answer(system):
    s = system
    assert s.call("enable").success
    # Pointing (names in any order).
    message = command_and_wait(s, lambda: s.probe.send(
        "pointing", [1.0, 0.3, 0.09], names=["azimuth", "tilt", "plunge"]))
    expected = base_angles_from_pointing(GEOMETRY, [0.3, 1.0, 0.09], limits=LIMITS).base_angles
    np.testing.assert_allclose(arrays(message)[1][-1], expected, atol=1e-9)
    np.testing.assert_allclose(arrays(message)[1][0], HOME, atol=1e-9)
    assert_executable(message)
    status = last_status(s.probe)
    assert status["result"] == "accepted" and float(status["reach_margin"]) > 0.05
    assert 1.0 <= float(status["condition_number"]) < 20.0
    # Received by the middleware -> trajectory published: measured, positive, and well
    # under the time the test waited for it (timings themselves: the benchmark).
    assert 0.0 < float(status["command_latency_ms"]) < 5000.0
    wait_until_idle(s, message)
    # Base angles (names empty: theta1..3 order).
    target = HOME + np.array([0.2, -0.1, 0.15])
    message = command_and_wait(s, lambda: s.probe.send("base_angles", target))
    np.testing.assert_allclose(arrays(message)[1][-1], target, atol=1e-12)
    np.testing.assert_allclose(arrays(message)[1][0], expected, atol=1e-6)  # from where it was
    assert_executable(message)
    wait_until_idle(s, message)
    # (theta, p, phi) relative to arm 1.
    tpp = [2.2, 0.085, 0.4]
    message = command_and_wait(s, lambda: s.probe.send("tpp", tpp, names=["theta", "p", "phi"]))
    np.testing.assert_allclose(arrays(message)[1][-1], base_angles_from_tpp(GEOMETRY, tpp, 1, LIMITS).base_angles[0],
                               atol=1e-12)
    assert_executable(message)
    wait_until_idle(s, message)
    # Direction at the current plunge (0.085), any length.
    message = command_and_wait(s, lambda: s.probe.send_direction([0.2, -0.3, 2.0]))
    tilt = math.atan2(math.hypot(0.2, -0.3), 2.0)
    azimuth = math.atan2(-0.3, 0.2)
    np.testing.assert_allclose(
        arrays(message)[1][-1], base_angles_from_pointing(GEOMETRY, [tilt, azimuth, 0.085], limits=LIMITS).base_angles,
        atol=1e-9)
    assert_executable(message)
    fk = forward_kinematics(GEOMETRY, arrays(message)[1])
    np.testing.assert_allclose(fk.plunge, 0.085, atol=1e-9)
    # Measured: state/pointing during the slew keeps the plunge (through the FK of the
    # fake bridge's joint_states).
    s.probe.pointing.clear()
    wait_until_idle(s, message)
    # The state measured after the end of the motion (on a loaded machine the last message
    # received when the clock passed the end can still be one from before it).
    end = seconds_from_time(message.header.stamp) + arrays(message)[0][-1]
    assert s.spin(lambda: s.probe.pointing and seconds_from_time(s.probe.pointing[-1].header.stamp) > end, 5.0)
    plunges = np.array([m.position[2] for m in s.probe.pointing])
    assert plunges.size > 5
    np.testing.assert_allclose(plunges, 0.085, atol=1e-6)
    np.testing.assert_allclose(s.probe.pointing[-1].position[:2], [tilt, azimuth], atol=1e-6)


def test_replacement_mid_motion_is_continuous(system):
    s = system
    assert s.call("enable").success
    first = command_and_wait(s, lambda: s.probe.send("pointing", [0.6, 0.0, 0.09]))
    start = seconds_from_time(first.header.stamp)
    s.spin(lambda: s.controller.get_clock().now().nanoseconds * 1e-9 > start + 0.3, 2.0)
    second = command_and_wait(s, lambda: s.probe.send("pointing", [0.5, 2.0, 0.09]))
    t_switch = seconds_from_time(second.header.stamp)
    times, q, v, _ = arrays(first)
    old = BridgeTrajectory(start, times, q, v)
    _, q2, v2, _ = arrays(second)
    h = 1e-4
    np.testing.assert_allclose(q2[0], old.sample(t_switch), atol=1e-9)
    np.testing.assert_allclose(v2[0], (old.sample(t_switch + h) - old.sample(t_switch - h)) / (2 * h), atol=1e-3)
    assert np.max(np.abs(v2[0])) > 0.1  # it really was moving
    assert_executable(second)
    np.testing.assert_allclose(q2[-1], base_angles_from_pointing(GEOMETRY, [0.5, 2.0, 0.09], limits=LIMITS).base_angles,
                               atol=1e-9)


@pytest.mark.parametrize(
    "send, words",
    [
        (lambda p: p.send("pointing", [math.nan, 0.0, 0.09]), ["finite"]),
        (lambda p: p.send("pointing", [0.1, math.inf, 0.09]), ["finite"]),
        (lambda p: p.send("pointing", [0.1, 0.0]), ["3 values"]),
        (lambda p: p.send("pointing", [0.1, 0.0, 0.09], names=["tilt", "azimuth", "p"]), ["name"]),
        (lambda p: p.send("base_angles", [2.0, 2.0, 2.0, 2.0]), ["3 values"]),
        (lambda p: p.send("base_angles", [2.0, 3.3, 2.0]), ["arm 2", "upper motor limit"]),
        (lambda p: p.send("tpp", [2.2, 0.11, 2.5]), ["arm 2", "upper motor limit"]),
        (lambda p: p.send("pointing", [0.9, 0.0, 0.05]), ["arm 1", "upper motor limit"]),
        (lambda p: p.send("pointing", [1.4, 0.0, 0.09]), ["max_tilt"]),
        (lambda p: p.send("pointing", [0.1, 0.0, 0.5]), ["plunge limits"]),
        (lambda p: p.send_direction([0.0, 0.0, 1.0], frame="world"), ["wrong frame"]),
        (lambda p: p.send_direction([0.0, 0.0, 0.0]), ["non-zero"]),
        (lambda p: p.send_direction([0.0, math.nan, 1.0]), ["finite"]),
    ],
)
def test_bad_input_is_rejected_with_the_reason(system, send, words):
    s = system
    assert s.call("enable").success
    statuses = len(s.probe.statuses)
    send(s.probe)
    assert s.spin(lambda: len(s.probe.statuses) > statuses)
    status = last_status(s.probe)
    assert status["result"] == "rejected", status
    for word in words:
        assert word in status["reason"], status
    assert status["level"] == DiagnosticStatus.WARN[0]
    s.spin(lambda: False, 0.1)
    assert s.probe.trajectories == []


@pytest.mark.parametrize(
    "send, words",
    [
        (lambda p: p.send("base_angles", [2.0] * 100_000), ["3 values", "got 100000"]),
        (lambda p: p.send("pointing", [0.1, 0.0, 0.09], names=[f"joint{k}" for k in range(100_000)]),
         ["name", "(100000 values)"]),
        (lambda p: p.send_direction([0.0, 0.0, 1.0], frame="w" * 1_000_000),
         ["wrong frame", "(1000000 characters)"]),
    ],
)
def test_a_huge_rejected_command_makes_a_small_status(system, send, words):
    """Issue 11, item 7: a 10^5-value command once made a 1.5 MB latched status."""
    from rclpy.serialization import serialize_message

    s = system
    assert s.call("enable").success
    statuses = len(s.probe.statuses)
    send(s.probe)
    assert s.spin(lambda: len(s.probe.statuses) > statuses, 10.0)
    status = last_status(s.probe)
    assert status["result"] == "rejected", status
    for word in words:
        assert word in status["reason"], status
    assert len(serialize_message(s.probe.statuses[-1])) < 4096


@pytest.mark.parametrize("vector, tilt", [((0.1, 0.0, 1e200), 0.0),
                                          ((1e-201, 0.0, 1e-200), math.atan(0.1)),
                                          ((0.0, -3e-320, 1e-320), math.pi / 2 - math.atan(1 / 3))])
def test_extreme_but_valid_directions_are_executed(system, vector, tilt):
    """Issue 11, item 7: the norm once overflowed or underflowed for such vectors."""
    s = system
    assert s.call("enable").success
    if tilt > DEFAULT_PARAMETERS["max_tilt"]:
        statuses = len(s.probe.statuses)
        s.probe.send_direction(vector)
        assert s.spin(lambda: len(s.probe.statuses) > statuses)
        assert "max_tilt" in last_status(s.probe)["reason"]
        return
    message = command_and_wait(s, lambda: s.probe.send_direction(vector))
    status = last_status(s.probe)
    assert status["result"] == "accepted", status
    target = arrays(message)[1][-1]
    np.testing.assert_allclose(float(forward_kinematics(GEOMETRY, target).tilt), tilt, atol=1e-9)


def publish_drive_states(s, states) -> None:
    """The bridge's /diagnostics drive statuses, one CiA 402 state per motor."""
    from diagnostic_msgs.msg import DiagnosticArray

    publisher = getattr(s.probe, "diagnostics_pub", None)
    if publisher is None:
        publisher = s.probe.diagnostics_pub = s.probe.create_publisher(DiagnosticArray, "/diagnostics", 10)
        assert s.spin(lambda: publisher.get_subscription_count() > 0)
    publisher.publish(DiagnosticArray(status=[
        DiagnosticStatus(name=f"canfield/can_bridge: motor{motor}",
                         values=[KeyValue(key="CiA 402 state", value=state)])
        for motor, state in enumerate(states, start=1)]))


def test_a_drive_not_operation_enabled_stops_the_controller(system):
    """Issue 11, item 3: every drive that is not operation enabled while the controller is
    enabled reaches the controller: it holds, then refuses commands naming the drive."""
    s = system
    assert s.call("enable").success
    publish_drive_states(s, ["OPERATION_ENABLED"] * 3)
    message = command_and_wait(s, lambda: s.probe.send("base_angles", HOME + 0.4))
    count = len(s.probe.trajectories)
    # Mid-motion, drive 2 drops out (a reboot: the bridge reports no state machine yet).
    publish_drive_states(s, ["OPERATION_ENABLED", "unknown", "OPERATION_ENABLED"])
    assert s.spin(lambda: len(s.probe.trajectories) > count)  # the hold
    hold = arrays(s.probe.trajectories[-1])
    assert np.all(hold[2][-1] == 0.0)  # it brakes to rest
    assert s.spin(lambda: "holding" in s.probe.statuses[-1].message)
    # Within DRIVE_ENABLE_GRACE a command still goes (an enable report may lag); after it,
    # commands are refused with the drive named.
    from canfield_ros.nodes.controller import DRIVE_ENABLE_GRACE
    s.spin(lambda: False, DRIVE_ENABLE_GRACE + 0.1)
    statuses = len(s.probe.statuses)
    s.probe.send("base_angles", HOME)
    assert s.spin(lambda: len(s.probe.statuses) > statuses)
    status = last_status(s.probe)
    assert status["result"] == "rejected", status
    assert "motor 2 (unknown" in status["reason"] and "OPERATION ENABLED" in status["reason"]
    # Enabled again: accepted.
    publish_drive_states(s, ["OPERATION_ENABLED"] * 3)
    s.spin(lambda: False, 0.1)
    message = command_and_wait(s, lambda: s.probe.send("base_angles", HOME))
    assert last_status(s.probe)["result"] == "accepted"
    np.testing.assert_allclose(arrays(message)[1][-1], HOME, atol=1e-12)


def test_near_singularity_is_rejected(system):
    s = system
    assert s.call("enable").success
    result = s.controller.set_parameters([Parameter("min_reach_margin", value=0.7)])
    assert result[0].successful
    statuses = len(s.probe.statuses)
    s.probe.send("pointing", [0.0, 0.0, 0.1])  # reach margin 0.59 rad on every arm
    assert s.spin(lambda: len(s.probe.statuses) > statuses)
    status = last_status(s.probe)
    assert status["result"] == "rejected" and "reach margin" in status["reason"], status
    assert s.probe.trajectories == []


def test_runtime_parameter_changes_are_validated(system):
    s = system
    node = s.controller
    cases = [
        (Parameter("max_velocity", value=[1.0, -1.0, 1.0]), "max_velocity"),
        (Parameter("max_velocity", value=[1.0, 1.0]), "max_velocity"),
        (Parameter("motor_limits.lower", value=[0.35, 0.35, 3.2]), "motor limits"),
        (Parameter("plunge_limits.upper", value=0.2), "plunge_upper"),
        (Parameter("home_pointing", value=[0.9, 0.0, 0.05]), "home_pointing"),
        (Parameter("base_frame_id", value=""), "base_frame_id"),
        (Parameter("max_tilt", value=5.0), "out of range"),  # outside the descriptor's range
        (Parameter("reference_arm", value=4), "out of range"),
        (Parameter("geometry.b", value=0.1), "read-only"),
        # Issue 11, item 6: in-range values that overflowed the planner into an accepted
        # plan that did not move, or made a 300,000-point plan.
        (Parameter("max_velocity", value=[1e308] * 3), "max_velocity"),
        (Parameter("max_acceleration", value=[1e308] * 3), "max_acceleration"),
        (Parameter("max_velocity", value=[0.01] * 3), "MAX_PLAN_POINTS"),
        (Parameter("max_slew_rate", value=0.005), "MAX_PLAN_POINTS"),
    ]
    for parameter, word in cases:
        before = node.get_parameter(parameter.name).value
        result = node.set_parameters([parameter])[0]
        assert not result.successful, parameter.name
        assert word in result.reason, (parameter.name, result.reason)
        assert node.get_parameter(parameter.name).value == before
    assert node.planner.settings.max_velocity.tolist() == [2.0, 2.0, 2.0]
    # A good change is applied to the planner.
    assert node.set_parameters([Parameter("max_velocity", value=[1.0, 1.0, 1.0])])[0].successful
    assert node.planner.settings.max_velocity.tolist() == [1.0, 1.0, 1.0]
    assert s.call("enable").success
    message = command_and_wait(s, lambda: s.probe.send("base_angles", HOME + 0.5))
    assert np.max(np.abs(arrays(message)[2])) == pytest.approx(1.0, rel=1e-9)


def test_defaults_equal_the_config_files():
    from canfield_ros.ros.config import default_config_dir, load_parameters

    config = {
        **load_parameters(default_config_dir() / "geometry.yaml", "/canfield/controller"),
        **load_parameters(default_config_dir() / "controller.yaml", "/canfield/controller"),
    }
    assert set(config) == set(DEFAULT_PARAMETERS)
    for name, value in DEFAULT_PARAMETERS.items():
        assert config[name] == value, name


def test_state_topics_follow_the_measured_position(system):
    s = system
    s.probe.pointing.clear()
    s.probe.tpp.clear()
    s.probe.poses.clear()
    assert s.spin(lambda: s.probe.pointing and s.probe.tpp and s.probe.poses and s.probe.markers)
    fk = forward_kinematics(GEOMETRY, HOME)
    np.testing.assert_allclose(s.probe.pointing[-1].position, [fk.tilt, fk.azimuth, fk.plunge], atol=1e-9)
    assert list(s.probe.pointing[-1].name) == ["tilt", "azimuth", "plunge"]
    np.testing.assert_allclose(s.probe.tpp[-1].position, tpp_from_base_angles(GEOMETRY, HOME, 1).tpp, atol=1e-9)
    pose = s.probe.poses[-1]
    assert pose.header.frame_id == "canfield_base"
    np.testing.assert_allclose([pose.pose.position.x, pose.pose.position.y, pose.pose.position.z],
                               fk.distal_center, atol=1e-12)
    markers = s.probe.markers[-1].markers
    assert [m.id for m in markers] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in markers[3].points][3:6], fk.midpoints, atol=1e-12)


def test_stop_and_home_services(system):
    s = system
    response = s.call("home")
    assert not response.success and "disabled" in response.message
    assert s.call("enable").success
    first = command_and_wait(s, lambda: s.probe.send("pointing", [0.6, 1.0, 0.09]))
    start = seconds_from_time(first.header.stamp)
    s.spin(lambda: s.controller.get_clock().now().nanoseconds * 1e-9 > start + 0.25, 2.0)
    count = len(s.probe.trajectories)
    response = s.call("stop")
    assert response.success, response.message
    assert s.spin(lambda: len(s.probe.trajectories) > count)
    stop = s.probe.trajectories[-1]
    _, q, v, _ = arrays(stop)
    assert np.max(np.abs(v[0])) > 0.1 and np.all(v[-1] == 0.0)
    assert_executable(stop, synchronized=False)  # each motor brakes at its own limit
    wait_until_idle(s, stop)
    np.testing.assert_allclose(s.bridge.position, q[-1], atol=1e-9)
    home = command_and_wait(s, lambda: s.call("home"))
    np.testing.assert_allclose(arrays(home)[1][-1], HOME, atol=1e-9)
    response = s.call("disable")
    assert response.success
    assert last_status(s.probe)["mode"] == "disabled"


def test_fault_enters_degraded_mode_and_keeps_the_stuck_motor_still(system):
    s = system
    assert s.call("enable").success
    fault = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="fault_monitor", message="motor 2 stalled",
                             values=[KeyValue(key="motor", value="2"),
                                     KeyValue(key="stuck_angle", value=repr(float(HOME[1]))),
                                     KeyValue(key="cause", value="following error")])
    s.probe.fault.publish(fault)
    assert s.spin(lambda: s.controller.planner.stuck_motors == {2: pytest.approx(HOME[1])})
    assert s.spin(lambda: last_status(s.probe)["mode"] == "degraded")
    message = command_and_wait(s, lambda: s.probe.send("pointing", [0.3, 1.0, 0.09]))
    q = arrays(message)[1]
    assert np.all(q[:, 1] == HOME[1])
    assert_executable(message)
    statuses = len(s.probe.statuses)
    s.probe.send("base_angles", HOME + 0.1)
    assert s.spin(lambda: len(s.probe.statuses) > statuses)
    assert "motor 2 is stuck" in last_status(s.probe)["reason"]
    cleared = DiagnosticStatus(level=DiagnosticStatus.OK, name="fault_monitor", message="motor 2 recovered",
                               values=[KeyValue(key="motor", value="2")])
    s.probe.fault.publish(cleared)
    assert s.spin(lambda: s.controller.planner.stuck_motors == {})
    assert s.spin(lambda: last_status(s.probe)["mode"] in ("idle", "moving"))
