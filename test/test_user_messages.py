"""User-facing error messages show numbers as numbers, never numpy reprs.

numpy 2 prints a scalar's repr as ``np.float64(1.3)``; a message that formats a numpy
input with ``!r`` would show that to the user. These provoke typical refusals of the pure
modules with numpy inputs and check the words.
"""
from __future__ import annotations

import numpy as np
import pytest

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.core import kinematics as kin
from canfield_ros.core import setpoint_stream as ss
from canfield_ros.core import stall_detector as sd
from canfield_ros.core import workspace as ws
from canfield_ros.fieldbus.drive_model import SimulatedDrive

GEOMETRY = kin.Geometry(b=0.08, l=0.12)
LIMITS = kin.Limits(motor_lower=[0.35] * 3, motor_upper=[3.05] * 3, plunge_lower=0.036,
                    plunge_upper=0.12)
MOTION = ss.MotionLimits(lower=np.full(3, 0.35), upper=np.full(3, 3.05),
                         max_velocity=np.full(3, 2.0), max_acceleration=np.full(3, 10.0))

CASES = [
    ('Geometry b', lambda: kin.Geometry(b=np.float64(-0.08), l=0.12), 'b = -0.08'),
    ('Limits plunge order', lambda: kin.Limits(
        motor_lower=[0.35] * 3, motor_upper=[3.05] * 3, plunge_lower=np.float64(0.1),
        plunge_upper=np.float64(0.05)), 'plunge_lower=0.1'),
    ('pose shape', lambda: kin.pointing_from_base_angles(GEOMETRY, np.float64(1.0)), 'shape'),
    ('non-finite angles', lambda: kin.pointing_from_base_angles(
        GEOMETRY, np.array([1.0, np.nan, 2.0])), 'nan'),
    ('path samples', lambda: kin.constant_plunge_path(
        [0.1, 0.0], [0.2, 0.0], 0.09, np.int64(1)), 'got 1'),
    ('stuck motor', lambda: ws.pointing_with_stuck_motor(
        GEOMETRY, LIMITS, np.int64(4), 1.0, np.zeros(1), np.zeros(1)), 'stuck_motor = 4'),
    ('motor units', lambda: cp.MotorUnits(counts_per_rev=4096, gear_ratio=np.float64(-2.0)),
     'gear_ratio = -2.0'),
    ('RPDO1 target', lambda: cp.encode_rpdo1(0x000F, np.int64(1 << 40)), str(1 << 40)),
    ('counts of a NaN angle', lambda: cp.MotorUnits(counts_per_rev=4096).counts_from_angle(
        np.float64(np.nan)), 'nan'),
    ('stall threshold', lambda: sd.StallThresholds(stall_velocity=np.float64(-1.0)), '-1.0'),
    ('setpoint positions', lambda: ss.validate_positions(np.array([1.0, np.inf, 1.0]), MOTION),
     'inf'),
    ('stream period', lambda: ss.SetpointStream(MOTION, np.float64(-0.01)), '-0.01'),
    ('blockage angle', lambda: SimulatedDrive(1, cp.MotorUnits(counts_per_rev=4096)).inject_blockage(
        np.float64(np.inf)), 'inf'),
]


@pytest.mark.parametrize('provoke, expected', [(c[1], c[2]) for c in CASES],
                         ids=[c[0] for c in CASES])
def test_messages_show_numpy_values_as_plain_numbers(provoke, expected):
    with pytest.raises(ValueError) as error:
        provoke()
    message = str(error.value)
    assert 'np.' not in message and 'array(' not in message, message
    assert expected in message, message


def test_controller_parameter_refusals_show_plain_numbers():
    from canfield_ros.nodes.controller import DEFAULT_PARAMETERS, settings_from_parameters
    from canfield_ros.core.motion_planner import PlannerSettings

    assert isinstance(settings_from_parameters(dict(DEFAULT_PARAMETERS)), PlannerSettings)
    for home, words in (([np.float64(1.5), 0.0, 0.09], 'home_pointing tilt 1.5 rad'),
                        ([0.0, np.nan, 0.09], 'home_pointing must be 3 finite numbers')):
        with pytest.raises(ValueError) as error:
            settings_from_parameters({**DEFAULT_PARAMETERS, 'home_pointing': home})
        assert words in str(error.value) and 'np.' not in str(error.value), str(error.value)
