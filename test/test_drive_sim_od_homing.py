"""Homing inside the simulated drive (CiA 402 mode 6: methods 35/37 and 19 with a home
switch), incremental encoders, and the return to CSP from the measured position. Pure."""
from __future__ import annotations

import pytest

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.canopen_protocol import Cia402State as S
from test_drive_sim_od import UNITS, Cycle, SdoClient, booted

HOMING_BIT = 0x10
SW_HOMING_ATTAINED = 1 << 12
SW_HOMING_ERROR = 1 << 13


def counts_per_s(rad_s: float) -> int:
    return round(rad_s * abs(UNITS.counts_per_radian))


def prepare_homing(client: SdoClient, method: int, offset: int = 0,
                   speed: int = counts_per_s(0.2), acceleration: int = counts_per_s(2.0)
                   ) -> None:
    """The bridge's homing writes: method, offset, speeds, acceleration, then mode 6."""
    client.write_int(0x6098, 0, method, 1)
    client.write_int(0x607C, 0, offset, 4)
    client.write_int(0x6099, 1, speed, 4)
    client.write_int(0x6099, 2, speed // 4, 4)
    client.write_int(0x609A, 0, acceleration, 4)
    client.write_int(0x6060, 0, dd.MODE_HOMING, 1)
    assert client.read_int(0x6061) == dd.MODE_HOMING


def home(cycle: Cycle, seconds: float = 3.0) -> list[int]:
    """Rising edge of controlword bit 4, then hold it; statuswords seen."""
    statuswords = []
    for _ in range(round(seconds / 0.01)):
        cycle.step(controlword=cp.CW_ENABLE_OPERATION | HOMING_BIT)
        statuswords.append(cycle.feedback[(0x6041, 0)])
    return statuswords


def back_to_csp(cycle: Cycle, client: SdoClient) -> None:
    """What the bridge does after homing: mode 8, then targets from the measured position."""
    client.write_int(0x6060, 0, cp.MODE_CYCLIC_SYNCHRONOUS_POSITION, 1)
    for _ in range(30):
        cycle.step(controlword=cp.CW_ENABLE_OPERATION)


@pytest.mark.parametrize('method', [35, 37])
def test_current_position_is_home(method):
    drive, client, plan = booted()
    cycle = Cycle(drive, plan)
    cycle.enable()
    angle = drive.true_angle
    prepare_homing(client, method, offset=12345)
    statuswords = home(cycle, 0.1)
    assert statuswords[-1] & SW_HOMING_ATTAINED and statuswords[-1] & cp.SW_TARGET_REACHED
    assert not statuswords[-1] & SW_HOMING_ERROR
    assert cycle.feedback[(0x6064, 0)] == 12345 == drive.object_value(0x6064)
    assert drive.true_angle == angle
    back_to_csp(cycle, client)
    assert drive.true_angle == pytest.approx(angle, abs=UNITS.radians_per_count)
    # CSP now works in the homed frame: +1000 counts moves by 1000 counts.
    for _ in range(40):
        cycle.step(target=12345 + 1000)
    assert abs(cycle.feedback[(0x6064, 0)] - 13345) <= 1
    assert drive.true_angle == pytest.approx(angle + 1000 / UNITS.counts_per_radian, abs=1e-6)


def test_home_switch_searched_in_positive_direction():
    drive, client, plan = booted(home_switch_angle=2.05)
    assert drive.object_value(0x2002) == 2_050_000   # µrad
    cycle = Cycle(drive, plan)
    cycle.enable()
    assert not drive.home_switch_active
    prepare_homing(client, 19, offset=-500)
    statuswords = home(cycle)
    moving = [sw for sw in statuswords if not sw & SW_HOMING_ATTAINED]
    assert len(moving) > 10                     # 0.05 rad at 0.2 rad/s
    assert all(not sw & (cp.SW_TARGET_REACHED | SW_HOMING_ATTAINED) for sw in moving[1:])
    assert statuswords[-1] & SW_HOMING_ATTAINED and statuswords[-1] & cp.SW_TARGET_REACHED
    assert drive.home_switch_active and drive.true_velocity == 0
    # Stopped just past the switch (braking at the homing acceleration).
    overshoot = drive.true_angle - 2.05
    assert 0 < overshoot <= 0.2 ** 2 / (2 * 2.0) + 1e-3
    # Position actual is the home offset at the switch edge.
    expected = -500 + UNITS.counts_from_angle(drive.true_angle) - UNITS.counts_from_angle(2.05)
    assert abs(cycle.feedback[(0x6064, 0)] - expected) <= 1
    held = drive.true_angle
    back_to_csp(cycle, client)
    assert drive.true_angle == pytest.approx(held, abs=UNITS.radians_per_count)
    assert cycle.state is S.OPERATION_ENABLED


def test_home_switch_active_at_start_is_left_in_negative_direction():
    drive, client, plan = booted(home_switch_angle=1.98)
    cycle = Cycle(drive, plan)
    cycle.enable()
    assert drive.home_switch_active
    prepare_homing(client, 19, offset=0)
    statuswords = home(cycle)
    assert statuswords[-1] & SW_HOMING_ATTAINED
    assert not drive.home_switch_active and drive.true_angle < 1.98
    expected = UNITS.counts_from_angle(drive.true_angle) - UNITS.counts_from_angle(1.98)
    assert abs(cycle.feedback[(0x6064, 0)] - expected) <= 1 and expected < 0


def test_homing_errors_and_interruption():
    drive, client, plan = booted(home_switch_angle=2.5)
    cycle = Cycle(drive, plan)
    cycle.enable()
    angle = drive.true_angle
    prepare_homing(client, 19, speed=0)          # no speed: homing error, no motion
    statuswords = home(cycle, 0.2)
    assert statuswords[-1] & SW_HOMING_ERROR and not statuswords[-1] & SW_HOMING_ATTAINED
    assert drive.true_angle == angle
    # A falling edge of bit 4 interrupts the search: it stops, not homed.
    client.write_int(0x6099, 1, counts_per_s(0.2), 4)
    for _ in range(3):
        cycle.step(controlword=cp.CW_ENABLE_OPERATION)
    home(cycle, 0.3)
    assert drive.true_velocity > 0.1
    for _ in range(50):
        cycle.step(controlword=cp.CW_ENABLE_OPERATION)
    statusword = cycle.feedback[(0x6041, 0)]
    assert drive.true_velocity == 0 and drive.true_angle < 2.5
    assert statusword & cp.SW_TARGET_REACHED and not statusword & SW_HOMING_ATTAINED
    assert not statusword & SW_HOMING_ERROR
    # The homing method must be one the drive supports.
    reply = client.exchange(cp.encode_sdo_download_request(0x6098, 0, b'\x11'))
    assert reply[0] == 0x80 and int.from_bytes(reply[4:], 'little') == cp.SDO_ABORT_VALUE_RANGE


def test_homing_needs_operation_enabled_and_mode_6():
    drive, client, plan = booted()
    cycle = Cycle(drive, plan)
    cycle.enable()
    prepare_homing(client, 35, offset=777)
    client.write_int(0x6060, 0, cp.MODE_CYCLIC_SYNCHRONOUS_POSITION, 1)   # back to CSP
    home(cycle, 0.05)
    assert cycle.feedback[(0x6064, 0)] == UNITS.counts_from_angle(2.0)  # bit 4 ignored
    assert not drive.homing_attained


def test_incremental_encoder_counts_from_power_up_until_homed():
    drive, client, plan = booted(incremental_encoder=True)
    assert drive.object_value(0x6064) == 0 and drive.true_angle == 2.0
    cycle = Cycle(drive, plan)
    cycle.enable()
    for _ in range(40):
        cycle.step(target=2000)
    assert abs(cycle.feedback[(0x6064, 0)] - 2000) <= 1
    assert drive.true_angle == pytest.approx(2.0 + 2000 / UNITS.counts_per_radian,
                                             abs=UNITS.radians_per_count)
    prepare_homing(client, 37, offset=UNITS.counts_from_angle(drive.true_angle))
    home(cycle, 0.05)
    assert drive.homing_attained
    back_to_csp(cycle, client)
    # Homed: the counts are absolute again, as for an absolute encoder.
    assert abs(cycle.feedback[(0x6064, 0)] - UNITS.counts_from_angle(drive.true_angle)) <= 1
    # A power cycle loses the reference.
    drive.power_loss()
    drive.reboot(cycle.now + 1.0)
    assert drive.object_value(0x6064) == 0 and not drive.homing_attained


def test_absolute_encoder_counts_from_the_angle():
    drive, _client, _plan = booted()
    assert drive.object_value(0x6064) == UNITS.counts_from_angle(2.0)
