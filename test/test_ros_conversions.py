"""Tests of the diagnostic-value readers of canfield_ros.ros.ros_conversions (no nodes)."""
import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from canfield_ros.ros import ros_conversions as rc


def test_diagnostic_values_read_back():
    pairs = {p.key: p.value for p in rc.diagnostic_values(
        {'lateness': np.float64(0.125), 'angles': np.array([1.5, -0.25, 3.0]), 'state': 'ok'})}
    assert rc.float_from_diagnostic_value(pairs['lateness']) == 0.125
    assert rc.vector_from_diagnostic_value(pairs['angles']) == [1.5, -0.25, 3.0]
    assert pairs['state'] == 'ok'
    assert math.isnan(rc.float_from_diagnostic_value(None))
    assert math.isnan(rc.float_from_diagnostic_value('never'))
    with pytest.raises(ValueError):
        rc.vector_from_diagnostic_value('[1.0, x]')


def test_seconds_from_time():
    assert rc.seconds_from_time(Time(sec=3, nanosec=250_000_000)) == 3.25
    assert rc.seconds_from_time(rc.time_from_seconds(12.5)) == 12.5


def test_joint_state_message_with_efforts():
    stamp = rc.time_from_seconds(1.5)
    message = rc.joint_state_message(['a', 'b'], np.array([1.0, 2.0]), stamp,
                                     velocities=[0.5, np.nan], efforts=(np.float32(0.25), 3))
    assert list(message.name) == ['a', 'b'] and list(message.position) == [1.0, 2.0]
    assert message.velocity[0] == 0.5 and math.isnan(message.velocity[1])
    assert list(message.effort) == [0.25, 3.0]
    assert list(rc.joint_state_message(['a'], [1.0], stamp).effort) == []
