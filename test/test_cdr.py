"""The bridge's bounded CDR reader against rclpy's own serializer (an independent oracle)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from builtin_interfaces.msg import Duration
from rclpy.serialization import serialize_message  # the oracle: rclpy's own serializer
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from canfield_ros.ros.cdr import CdrError, read_joint_state, read_joint_trajectory

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
values = st.lists(finite, max_size=5)
names = st.lists(st.text(st.characters(codec='utf-8', exclude_characters='\x00'),
                         max_size=12), max_size=4)


@st.composite
def trajectories(draw):
    msg = JointTrajectory()
    msg.header.stamp.sec = draw(st.integers(-2**31, 2**31 - 1))
    msg.header.stamp.nanosec = draw(st.integers(0, 999_999_999))
    msg.header.frame_id = draw(st.text(max_size=10).filter(lambda t: '\x00' not in t))
    msg.joint_names = draw(names)
    for _ in range(draw(st.integers(0, 12))):
        msg.points.append(JointTrajectoryPoint(
            positions=draw(values), velocities=draw(values), accelerations=draw(values),
            effort=draw(values), time_from_start=Duration(
                sec=draw(st.integers(-2**31, 2**31 - 1)),
                nanosec=draw(st.integers(0, 999_999_999)))))
    return msg


@settings(max_examples=300, deadline=None)
@given(trajectories())
def test_trajectory_reads_as_rclpy_wrote_it(msg):
    data = read_joint_trajectory(serialize_message(msg), max_points=100, max_bytes=10**6)
    assert (data.stamp_sec, data.stamp_nanosec) == (msg.header.stamp.sec,
                                                    msg.header.stamp.nanosec)
    assert data.joint_names == list(msg.joint_names)
    assert len(data.positions) == len(msg.points)
    for point, positions, velocities, t in zip(msg.points, data.positions, data.velocities,
                                               data.times):
        np.testing.assert_array_equal(positions, np.asarray(point.positions, dtype=float))
        np.testing.assert_array_equal(velocities, np.asarray(point.velocities, dtype=float))
        assert t == point.time_from_start.sec + point.time_from_start.nanosec * 1e-9


@settings(max_examples=200, deadline=None)
@given(names, values)
def test_joint_state_reads_as_rclpy_wrote_it(joint_names, position):
    msg = JointState(name=joint_names, position=position, velocity=[1.0], effort=[])
    data = read_joint_state(serialize_message(msg), max_bytes=4096)
    assert data.names == list(joint_names)
    np.testing.assert_array_equal(data.position, np.asarray(position, dtype=float))


@settings(max_examples=200, deadline=None)
@given(trajectories(), st.data())
def test_a_truncated_message_is_a_cdr_error_never_another_exception(msg, data):
    # rclpy's serialized buffer may end in unused bytes: cutting those changes nothing.
    raw = serialize_message(msg)
    whole = read_joint_trajectory(raw, max_points=100, max_bytes=10**6)
    cut = data.draw(st.integers(0, len(raw) - 1))
    try:
        part = read_joint_trajectory(raw[:cut], max_points=100, max_bytes=10**6)
    except CdrError:
        return
    assert part.joint_names == whole.joint_names and len(part.positions) == len(whole.positions)
    np.testing.assert_array_equal(part.times, whole.times)
    assert cut >= 4 + 8 + 4  # at least the header was there


def test_oversized_messages_are_refused_before_their_points_are_read():
    msg = JointTrajectory(joint_names=['theta1', 'theta2', 'theta3'])
    msg.points = [JointTrajectoryPoint(positions=[1.0, 2.0, 3.0]) for _ in range(6)]
    raw = serialize_message(msg)
    with pytest.raises(CdrError, match='6 points: at most 5 per trajectory'):
        read_joint_trajectory(raw, max_points=5, max_bytes=10**6)
    with pytest.raises(CdrError, match=f'trajectory of {len(raw)} bytes: at most 100 bytes'):
        read_joint_trajectory(raw, max_points=100, max_bytes=100)
    big = JointState(position=[0.0] * 17)
    with pytest.raises(CdrError, match='position: 17 values, at most 16'):
        read_joint_state(serialize_message(big), max_bytes=4096)
    with pytest.raises(CdrError, match='not plain CDR'):
        read_joint_state(b'\x01\x07\x00\x00' + bytes(40), max_bytes=4096)
