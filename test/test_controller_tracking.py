"""The controller's tracking of a moving target through real rclpy topics.

``command/track`` and stamped ``command/direction`` samples in, base-angle trajectories
with feed-forward velocities out (a receding horizon), ``state/tracking`` and ``status``
reporting; bad input refused with the reason. The fake bridge of test_controller_node
executes the trajectories perfectly, so what is checked here is the controller's output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import rclpy  # noqa: F401  (a dependency: missing, the environment is broken, a failure)
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from canfield_ros.nodes.controller import TRACKING_STATE_NAMES, ControllerNode
from canfield_ros.core.kinematics import forward_kinematics
from canfield_ros.ros.qos import COMMAND_QOS, FEEDBACK_QOS
from canfield_ros.ros.ros_conversions import duration_from_seconds, seconds_from_time, time_from_seconds
from canfield_ros.core.tracking import MAX_TRACK_POINTS, pointing_error
from canfield_ros.apps.tracking_scenario import GreatCircle
from test_controller_node import GEOMETRY, NAMESPACE, FakeBridge, Probe, arrays, last_status

pytestmark = pytest.mark.ros

PLUNGE = 0.09


class TrackProbe(Probe):
    def __init__(self, context):
        super().__init__(context)
        self.track = self.create_publisher(JointTrajectory, "command/track", COMMAND_QOS)
        self.tracking: list[JointState] = []
        self.create_subscription(JointState, "state/tracking", self.tracking.append, FEEDBACK_QOS)

    def send_track(self, stamp: float, times, poses, names=("tilt", "azimuth", "plunge")) -> None:
        message = JointTrajectory()
        message.header.stamp = time_from_seconds(stamp) if stamp > 0 else message.header.stamp
        message.joint_names = list(names)
        for t, pose in zip(times, poses):
            point = JointTrajectoryPoint()
            point.positions = [float(v) for v in pose]
            point.time_from_start = duration_from_seconds(float(t))
            message.points.append(point)
        self.track.publish(message)


@pytest.fixture
def s(ros_context, ros_executor, spin_until):
    import harness

    controller = ControllerNode(namespace=NAMESPACE, context=ros_context)
    bridge = FakeBridge(ros_context)
    probe = TrackProbe(ros_context)
    for node in (controller, bridge, probe):
        ros_executor.add_node(node)

    class System:
        pass

    system = System()
    system.controller, system.bridge, system.probe = controller, bridge, probe
    system.spin = lambda predicate, timeout=5.0: spin_until(ros_executor, predicate, timeout, period=0.01)
    system.call = lambda name: harness.call_service(ros_executor, probe.clients_[name], timeout=5.0, period=0.01)
    assert system.spin(lambda: probe.count_subscribers(f"{NAMESPACE}/command/track") > 0
                       and probe.count_publishers(f"{NAMESPACE}/joint_trajectory") > 0
                       and controller.mode == "disabled" and len(probe.statuses) > 0
                       and len(bridge.received) == 0 and controller.enabled is False
                       and probe.count_publishers(f"{NAMESPACE}/state/tracking") > 0, 10.0)
    assert system.spin(lambda: controller.measured_position is not None, 5.0)
    assert system.call("enable").success
    return system


def now(s) -> float:
    return s.controller.get_clock().now().nanoseconds * 1e-9


def slew_to(s, pose) -> None:
    s.probe.send("pointing", pose, ["tilt", "azimuth", "plunge"])
    assert s.spin(lambda: last_status(s.probe).get("result") == "accepted"
                  and last_status(s.probe).get("last_command", "").startswith("pointing"), 5.0)
    assert s.spin(lambda: s.controller.mode == "idle", 10.0)


def answer(s, count: int) -> dict[str, str]:
    assert s.spin(lambda: any(
        {kv.key: kv.value for kv in st.values}.get("result") in ("accepted", "rejected")
        for st in s.probe.statuses[count:]), 5.0)
    for st in s.probe.statuses[count:]:
        values = {kv.key: kv.value for kv in st.values}
        if values.get("result") in ("accepted", "rejected"):
            return {"message": st.message, "level": st.level[0], **values}
    raise AssertionError("no answer")


CIRCLE = GreatCircle.through(0.3, 0.5, 0.9, math.radians(3.0))


def test_a_track_is_followed_with_feed_forward_on_a_receding_horizon(s):
    slew_to(s, CIRCLE.poses([0.0], PLUNGE)[0])
    start = now(s) + 0.2
    circle = CIRCLE.at(start)
    times = np.arange(0.0, 3.01, 0.5)
    count, published = len(s.probe.statuses), len(s.probe.trajectories)
    s.probe.send_track(start, times, circle.poses(start + times, PLUNGE))
    reply = answer(s, count)
    assert reply["result"] == "accepted", reply
    assert reply["mode"] == "tracking" and reply["tracking"] == "True"
    # A new trajectory every track_update_period (0.1 s), each reaching track_horizon ahead.
    assert s.spin(lambda: len(s.probe.trajectories) >= published + 8, 3.0)
    messages = s.probe.trajectories[published:]
    for message in messages[2:]:
        t, q, v, _ = arrays(message)
        stamp = seconds_from_time(message.header.stamp)
        assert t[-1] >= 0.45 or stamp + t[-1] >= circle.t0 + 3.0 + 0.5 - 0.05
        # Positions point at the analytic target (independent of the controller's own
        # interpolation), once the target moves. Times are float seconds since the epoch
        # (resolution 2.4e-7 s, 1.3e-8 rad at this rate): the bound is above that.
        moving = stamp + t >= start + 0.05
        if np.any(moving):
            achieved = forward_kinematics(GEOMETRY, q[moving]).pointing
            assert np.max(pointing_error(achieved, circle.directions(stamp + t[moving]))) < 5e-8
            # Feed-forward velocities: the positions' derivative (central differences).
            inner = np.flatnonzero(moving)[1:-1]
            inner = inner[(inner > 0) & (inner < t.size - 1)]
            numeric = (q[inner + 1] - q[inner - 1]) / (t[inner + 1] - t[inner - 1])[:, None]
            assert np.allclose(v[inner], numeric, atol=2e-6)
            assert np.max(np.abs(v[moving])) > 1e-3
    # state/tracking: the target, the commanded and the measured pointing.
    assert s.spin(lambda: len(s.probe.tracking) > 5, 2.0)
    state = s.probe.tracking[-1]
    assert list(state.name) == list(TRACKING_STATE_NAMES)
    values = dict(zip(state.name, state.position))
    assert values["reachable"] == 1.0 and values["within_limits"] == 1.0
    # Target and measurement at the same instant (the joint_states stamp), and the fake
    # bridge executes the trajectory exactly: only the spline's own error is left.
    assert values["pointing_error"] < 1e-6 and values["tracking_error"] < 1e-6
    # The end: extrapolation, then holding.
    assert s.spin(lambda: any("tracking ended" in st.message for st in s.probe.statuses), 6.0)
    assert s.controller.mode == "idle"


def test_a_stream_of_short_overlapping_trajectories_tracks_without_stopping(s):
    slew_to(s, CIRCLE.poses([0.0], PLUNGE)[0])
    start = now(s) + 0.1
    circle = CIRCLE.at(start)
    segment = np.arange(0.0, 0.31, 0.05)
    for k in range(15):
        stamp = start + 0.1 * k
        s.probe.send_track(stamp, segment, circle.poses(stamp + segment, PLUNGE))
        s.spin(lambda: now(s) >= stamp + 0.1, 1.0)
        assert s.controller.mode == "tracking"
    # The fake bridge followed the joined trajectories: its position is on the target.
    achieved = forward_kinematics(GEOMETRY, s.bridge.position).pointing
    assert float(pointing_error(achieved, circle.directions([now(s)])[0])) < 5e-3


def test_stamped_direction_samples_are_a_moving_target(s):
    slew_to(s, CIRCLE.poses([0.0], PLUNGE)[0])
    start = now(s)
    circle = CIRCLE.at(start)
    count = len(s.probe.statuses)
    for k in range(5):
        t = start + 0.1 * k
        s.probe.send_direction(stamp=t, vector=circle.directions([t])[0])
        s.spin(lambda: now(s) >= t + 0.1, 1.0)
    assert s.controller.mode == "tracking"
    assert answer(s, count)["result"] == "accepted"
    # An older sample than the last is refused.
    count = len(s.probe.statuses)
    s.probe.send_direction(stamp=start + 0.05, vector=circle.directions([start])[0])
    reply = answer(s, count)
    assert reply["result"] == "rejected" and "time order" in reply["reason"]


@pytest.mark.parametrize("case, reason", [
    ("not increasing", "must increase"),
    ("nan", "must be finite"),
    ("too many", f"more than {MAX_TRACK_POINTS}"),
    ("too long", "longer than"),
    ("names", "joint_names must be exactly"),
    ("short point", "point 1 has 2 positions"),
    ("empty", "no points"),
    ("past", "ended"),
    ("far future", "starts"),
])
def test_bad_tracks_are_refused_with_the_reason(s, case, reason):
    base = [0.3, 0.5, PLUNGE]
    times, poses, names = [0.0, 1.0, 2.0], [base] * 3, ("tilt", "azimuth", "plunge")
    if case == "not increasing":
        times = [0.0, 2.0, 1.0]
    elif case == "nan":
        poses = [base, [0.3, math.nan, PLUNGE], base]
    elif case == "too many":
        times, poses = np.arange(MAX_TRACK_POINTS + 1) * 0.01, [base] * (MAX_TRACK_POINTS + 1)
    elif case == "too long":
        times = [0.0, 300.0, 700.0]
    elif case == "names":
        names = ("tilt", "azimuth", "theta")
    elif case == "short point":
        poses = [base, [0.3, 0.5], base]
    elif case == "empty":
        times, poses = [], []
    stamp = 0.0
    if case == "past":
        stamp = now(s) - 10.0
    elif case == "far future":
        stamp = now(s) + 3600.0
    count = len(s.probe.statuses)
    trajectories = len(s.probe.trajectories)
    s.probe.send_track(stamp, times, poses, names)
    reply = answer(s, count)
    assert reply["result"] == "rejected", reply
    assert reason in reply["reason"], reply["reason"]
    assert "np." not in reply["reason"]
    assert reply["level"] == DiagnosticStatus.WARN[0]
    assert len(s.probe.trajectories) == trajectories   # nothing moved


def test_stop_ends_tracking(s):
    slew_to(s, CIRCLE.poses([0.0], PLUNGE)[0])
    start = now(s)
    times = np.arange(0.0, 10.01, 1.0)
    s.probe.send_track(start, times, CIRCLE.at(start).poses(start + times, PLUNGE))
    assert s.spin(lambda: s.controller.mode == "tracking", 2.0)
    stopped_at = now(s)
    assert s.call("stop").success
    assert s.controller.mode in ("moving", "idle")

    def after_stop():
        return [m for m in s.probe.trajectories if seconds_from_time(m.header.stamp) >= stopped_at]
    # The brake (published in the stop service, it may reach the probe after the answer),
    # and no horizon update after it over 4 update periods.
    assert s.spin(lambda: len(after_stop()) >= 1, 2.0)
    s.spin(lambda: False, 0.4)
    assert len(after_stop()) == 1, [seconds_from_time(m.header.stamp) - stopped_at for m in after_stop()]
    _, _, v, _ = arrays(after_stop()[0])
    assert np.all(v[-1] == 0.0)   # it is the brake: it ends at rest


def test_a_stuck_motor_during_tracking_goes_on_with_two_motors(s):
    slew_to(s, [0.3, 0.5, PLUNGE])
    start = now(s)
    circle = GreatCircle.through(0.3, 0.5, 0.9, math.radians(2.0)).at(start)
    times = np.arange(0.0, 20.01, 1.0)
    s.probe.send_track(start, times, circle.poses(start + times, PLUNGE))
    assert s.spin(lambda: s.controller.mode == "tracking", 2.0)
    s.spin(lambda: False, 0.3)
    stuck_angle = float(s.bridge.position[1])
    fault = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="fault_monitor", message="motor 2 stuck",
                             values=[KeyValue(key="motor", value="2"),
                                     KeyValue(key="stuck_angle", value=repr(stuck_angle)),
                                     KeyValue(key="cause", value="test")])
    published = len(s.probe.trajectories)
    s.probe.fault.publish(fault)
    assert s.spin(lambda: s.controller.mode == "degraded" and len(s.probe.trajectories) > published + 3, 5.0)
    assert "tracking with two motors" in "".join(st.message for st in s.probe.statuses[-5:])
    for message in s.probe.trajectories[published + 1:]:
        _, q, v, _ = arrays(message)
        assert np.all(np.abs(q[:, 1] - stuck_angle) < 1e-9)
        assert np.all(v[:, 1] == 0.0)
    assert s.spin(lambda: len(s.probe.tracking) > 0, 2.0)


def test_a_target_outside_the_workspace_or_too_fast_is_followed_and_the_status_says_so(s):
    slew_to(s, [1.0, math.pi / 3, PLUNGE])
    # Out past max_tilt (1.2 rad) along azimuth pi/3 and back.
    start = now(s)
    times = np.linspace(0.0, 4.0, 9)
    tilt = 1.0 + 0.4 * np.sin(np.pi * times / 4.0)
    poses = np.stack([tilt, np.full_like(tilt, math.pi / 3), np.full_like(tilt, PLUNGE)], axis=-1)
    count = len(s.probe.statuses)
    s.probe.send_track(start, times, poses)
    assert answer(s, count)["result"] == "accepted"
    assert s.spin(lambda: any("target unreachable" in st.message for st in s.probe.statuses[count:]), 4.0)
    warned = next(st for st in s.probe.statuses[count:] if "target unreachable" in st.message)
    assert warned.level == DiagnosticStatus.WARN
    assert s.spin(lambda: any(dict(zip(m.name, m.position))["reachable"] == 0.0 for m in s.probe.tracking), 3.0)
    tilts = [dict(zip(m.name, m.position))["tracked_tilt"] for m in s.probe.tracking]
    assert max(tilts) <= 1.2
    assert s.call("stop").success
    # A target faster than the motors: 3 rad/s over the zenith.
    slew_to(s, [0.5, 0.3, PLUNGE])
    circle = GreatCircle.through(0.5, 0.3, math.pi, 3.0)
    start = now(s) + 0.1
    times = np.arange(0.0, 0.31, 0.05)
    count = len(s.probe.statuses)
    s.probe.send_track(start, times, circle.at(start).poses(start + times, PLUNGE))
    reply = answer(s, count)
    assert reply["result"] == "accepted"
    assert s.spin(lambda: any("above max_velocity" in st.message for st in s.probe.statuses[count:]), 3.0)
