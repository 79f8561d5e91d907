"""SimulatedDrive: NMT, CiA 402, CSP motor model, monitors and fault injection (pure).

The drive starts from its factory defaults (silent); :func:`make_drive` applies the writes
of the bridge's boot plan directly (``SimulatedDrive.write_object``), with the layout these
tests were written for: TPDO1 = statusword + position (6 bytes), TPDO2 = velocity +
torque. The object dictionary, SDO server and the default layout are tested in
test_drive_sim_od*.py.
"""
from __future__ import annotations

import math
import struct

import pytest

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.canopen_protocol import Cia402State as S
from canfield_ros.fieldbus.canopen_protocol import NmtState
from canfield_ros.fieldbus.drive_model import MotorModelParameters, SimulatedDrive

NODE = 2
MASTER = 127
UNITS = cp.MotorUnits(4096, 100.0, 1, 0.0)
PERIOD = 0.01  # SYNC period, s


class Master:
    """A minimal bus master driving one SimulatedDrive in simulated time."""

    def __init__(self, drive: SimulatedDrive, *, heartbeat: bool = True) -> None:
        self.drive = drive
        self.now = 0.0
        self.heartbeat = heartbeat
        self.controlword = 0
        self.target: int | None = None
        self.frames: list[tuple[float, int, bytes]] = []
        self.statusword = 0
        self.position = 0

    def send(self, cob_id: int, data: bytes) -> list:
        out = self.drive.on_frame(cob_id, data, self.now)
        self.frames += [(self.now, c, d) for c, d in out]
        return out

    def cycle(self, controlword: int | None = None, target: int | None = None) -> None:
        """One SYNC period: advance time, heartbeat, SYNC, read TPDOs, send RPDO1."""
        self.now = round(self.now + PERIOD, 9)
        self.frames += [(self.now, c, d) for c, d in self.drive.poll(self.now)]
        if self.heartbeat:
            self.send(cp.heartbeat_cob_id(MASTER), cp.encode_heartbeat(NmtState.OPERATIONAL))
        for cob_id, data in self.send(cp.SYNC_COB_ID, b''):
            if cob_id == cp.tpdo1_cob_id(NODE):
                self.statusword, self.position = cp.decode_tpdo1(data)
        if controlword is not None:
            self.controlword = controlword
        if target is not None:
            self.target = target
        if self.target is None:
            self.target = self.position
        self.send(cp.rpdo1_cob_id(NODE), cp.encode_rpdo1(self.controlword, self.target))

    def run(self, seconds: float, **kwargs) -> None:
        for _ in range(round(seconds / PERIOD)):
            self.cycle(**kwargs)

    @property
    def state(self) -> S:
        return cp.state_from_statusword(self.statusword)

    def emcy_codes(self) -> list[int]:
        return [cp.decode_emcy(d).error_code for _, c, d in self.frames
                if c == cp.emcy_cob_id(NODE)]

    def enable(self) -> None:
        self.send(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START, NODE))
        for _ in range(10):
            self.cycle(cp.controlword_toward(self.state, previous_controlword=self.controlword))
        assert self.state is S.OPERATION_ENABLED


#: The layout of these tests: TPDO1 = statusword + position, TPDO2 = velocity + torque.
LEGACY_LAYOUT = dd.PdoLayout.from_strings([['0x6040', '0x607A']],
                                          [['0x6041', '0x6064'], ['0x606C', '0x6077']])
BOOT_SETTINGS = dict(master_node_id=MASTER, master_heartbeat_timeout_ms=300,
                     heartbeat_period_ms=100, sync_period=PERIOD,
                     following_error_window=6519, following_error_timeout_ms=100,
                     position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))


def configure(drive: SimulatedDrive, layout: dd.PdoLayout = LEGACY_LAYOUT,
              **settings) -> dd.BootPlan:
    """Apply the writes of the bridge's boot plan to ``drive`` directly, then check the
    plan's read-back against the drive's objects."""
    plan = dd.boot_plan(drive.object_dictionary, drive.node_id,
                        dd.BootSettings(**(BOOT_SETTINGS | settings)), layout)
    for write in plan.writes:
        drive.write_object(write.address.index, write.address.subindex, write.value)
    for read in plan.verify:
        value = drive.object_value(read.address.index, read.address.subindex)
        assert read.expected is None or value == read.expected, (read, value)
    return plan


def make_drive(*, initial_angle: float = 2.0, **settings) -> SimulatedDrive:
    drive = SimulatedDrive(NODE, UNITS, MotorModelParameters(), initial_angle=initial_angle)
    configure(drive, **settings)
    return drive


def test_boots_pre_operational_and_sends_no_pdos():
    drive = make_drive()
    assert drive.nmt_state is NmtState.PRE_OPERATIONAL and drive.state is S.SWITCH_ON_DISABLED
    assert drive.bootup_frame() == (0x702, b'\x00')
    assert drive.on_sync(0.01) == []
    # RPDOs are ignored before NMT start.
    drive.on_frame(0x202, cp.encode_rpdo1(0x06, 0), 0.02)
    drive.on_sync(0.03)
    assert drive.state is S.SWITCH_ON_DISABLED


def test_nmt_start_then_tpdos_on_every_sync():
    drive = make_drive()
    assert drive.on_frame(0x000, b'\x01\x00', 0.0) == []  # broadcast start
    assert drive.nmt_state is NmtState.OPERATIONAL
    frames = drive.on_sync(0.01)
    assert [c for c, _ in frames] == [0x182, 0x282]
    statusword, position = cp.decode_tpdo1(frames[0].data)
    assert cp.state_from_statusword(statusword) is S.SWITCH_ON_DISABLED
    assert position == UNITS.counts_from_angle(2.0)
    assert cp.decode_tpdo2(frames[1].data) == (0, 0)
    # NMT to another node is ignored; stop silences PDOs but not the heartbeat.
    drive.on_frame(0x000, b'\x02\x03', 0.02)
    assert drive.nmt_state is NmtState.OPERATIONAL
    drive.on_frame(0x000, b'\x02\x02', 0.02)
    assert drive.on_sync(0.03) == [] and drive.nmt_state is NmtState.STOPPED
    assert (0x702, b'\x04') in drive.poll(0.2)


def test_enable_sequence_one_step_per_sync():
    master = Master(make_drive())
    master.send(0x000, b'\x01\x02')
    states = []
    for controlword in (0x06, 0x07, 0x0F, 0x0F):
        master.cycle(controlword)
        states.append(master.state)
    # RPDO1 is synchronous: each controlword shows in the TPDO after the next SYNC.
    assert states == [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
                      S.OPERATION_ENABLED]
    assert master.statusword & cp.SW_DRIVE_FOLLOWS_TARGET
    assert master.drive.object_value(0x6040) == 0x0F


def test_enable_without_target_does_not_move():
    master = Master(make_drive())
    master.enable()
    master.run(0.3)
    assert master.drive.true_angle == pytest.approx(2.0, abs=UNITS.radians_per_count)


def test_csp_tracking_converges_within_limits():
    master = Master(make_drive())
    master.enable()
    goal = UNITS.counts_from_angle(2.5)
    speeds = []
    for k in range(1, 101):  # a 1 rad/s ramp to 2.5 rad, then hold
        master.cycle(target=UNITS.counts_from_angle(min(2.5, 2.0 + k * PERIOD)))
        speeds.append(abs(master.drive.true_velocity))
    assert max(speeds) <= MotorModelParameters().max_velocity + 1e-9
    assert max(speeds) > 0.9
    assert abs(master.position - goal) <= 1
    assert master.statusword & cp.SW_TARGET_REACHED
    assert master.emcy_codes() == []  # a step within the window: no following error
    velocity, torque = cp.decode_tpdo2(master.drive.on_sync(master.now + PERIOD)[1].data)
    assert velocity == 0 and torque == 0


def test_torque_rises_with_effort_and_saturates():
    master = Master(make_drive(following_error_window=0xFFFFFFFF))
    master.enable()
    torques = []
    for k in range(1, 6):
        master.cycle(target=UNITS.counts_from_angle(2.0 + 0.002 * k))
        torques.append(master.drive.object_value(0x6077))
    assert 0 < max(torques) < 2000
    # Applied at the next SYNC, reached by the demand one interpolation period later.
    master.run(3 * PERIOD, target=UNITS.counts_from_angle(3.0))
    assert master.drive.object_value(0x6077) == 2000  # 0x6072 max torque


def test_following_error_faults_with_emcy_8611():
    master = Master(make_drive())
    master.enable()
    # A step far beyond the window (0.1 rad): the motor cannot close it in 100 ms.
    goal = UNITS.counts_from_angle(3.0)
    bit13_seen = False
    for _ in range(30):
        master.cycle(target=goal)
        bit13_seen |= bool(master.statusword & cp.SW_FOLLOWING_ERROR)
    assert cp.EMCY_FOLLOWING_ERROR in master.emcy_codes()
    assert master.state is S.FAULT and bit13_seen
    assert master.drive.object_value(0x603F) == 0x8611
    assert master.drive.object_value(0x1001) & 0x01
    emcy = [cp.decode_emcy(d) for _, c, d in master.frames if c == 0x82][0]
    assert emcy.description == 'following error'
    # The fault reaction brakes: at rest in FAULT, then the motor holds.
    angle = master.drive.true_angle
    master.run(0.2)
    assert master.drive.true_velocity == 0 and master.drive.true_angle == angle


def test_fault_reset_on_rising_edge_and_reenable():
    master = Master(make_drive())
    master.enable()
    master.run(0.5, target=UNITS.counts_from_angle(3.0))
    assert master.state is S.FAULT
    master.target = master.position
    master.run(0.05, controlword=0x80)  # level held: only the first edge resets
    assert master.state is S.SWITCH_ON_DISABLED
    assert master.emcy_codes()[-1] == 0x0000
    assert master.drive.object_value(0x603F) == 0 and not master.statusword & (1 << 13)
    master.enable()


def test_halt_decelerates_and_holds():
    master = Master(make_drive())
    master.enable()
    master.run(0.3, target=UNITS.counts_from_angle(2.05))
    master.run(0.05, target=UNITS.counts_from_angle(2.09))
    master.run(0.3, controlword=0x10F)
    angle = master.drive.true_angle
    master.run(0.1, target=UNITS.counts_from_angle(2.0))
    assert master.drive.true_angle == angle and master.state is S.OPERATION_ENABLED
    assert master.statusword & cp.SW_TARGET_REACHED  # halted at rest
    assert master.emcy_codes() == []


def test_quick_stop_ends_switch_on_disabled():
    master = Master(make_drive())
    master.enable()
    master.run(0.1, target=UNITS.counts_from_angle(2.08))
    master.cycle(controlword=0x02)
    master.run(0.3)
    assert master.state is S.SWITCH_ON_DISABLED and master.drive.true_velocity == 0


@pytest.mark.parametrize('at_angle', [False, True])
def test_reported_blockage(at_angle):
    master = Master(make_drive())
    master.enable()
    if at_angle:
        master.drive.inject_blockage(2.03, reported=True, now=master.now)
        master.run(0.3, target=UNITS.counts_from_angle(2.08))
        assert master.drive.true_angle == 2.03
    else:
        angle = master.drive.true_angle
        master.drive.inject_blockage(reported=True, now=master.now)
        master.cycle(target=UNITS.counts_from_angle(2.08))
        assert master.drive.true_angle == angle
    assert master.drive.blocked
    assert master.emcy_codes() == [cp.EMCY_MOTOR_BLOCKED] and master.state is S.FAULT
    # Reset and re-enabled while still blocked: it faults again.
    master.run(0.05, controlword=0x80, target=master.position)
    assert master.state is S.SWITCH_ON_DISABLED
    for controlword in (0x06, 0x07, 0x0F, 0x0F):
        master.cycle(controlword)
    assert master.emcy_codes() == [0x7121, 0x0000, 0x7121] and master.state is S.FAULT
    master.drive.clear_blockage()
    master.run(0.05, controlword=0x00)
    master.enable()
    master.run(0.3, target=UNITS.counts_from_angle(2.06))
    assert master.drive.true_angle == pytest.approx(2.06, abs=1e-4)


def test_silent_blockage_only_shows_in_feedback():
    master = Master(make_drive())
    master.enable()
    master.drive.inject_blockage(reported=False, now=master.now)
    goal = UNITS.counts_from_angle(2.5)
    master.run(1.0, target=goal)
    assert master.state is S.OPERATION_ENABLED and master.emcy_codes() == []
    assert not master.statusword & cp.SW_FOLLOWING_ERROR
    assert master.position == UNITS.counts_from_angle(2.0)
    assert master.drive.object_value(0x6077) == 2000
    assert goal - master.position > 6519  # beyond the window, yet no fault


def test_master_heartbeat_loss_stops_the_motor():
    master = Master(make_drive())
    master.enable()
    master.run(0.05, target=UNITS.counts_from_angle(2.2))
    assert master.drive.true_velocity > 0.5
    master.heartbeat = False
    lost_at = master.now
    master.run(0.5, target=UNITS.counts_from_angle(2.4))
    emcy_times = [t for t, c, d in master.frames
                  if c == 0x82 and cp.decode_emcy(d).error_code == cp.EMCY_HEARTBEAT_ERROR]
    assert len(emcy_times) == 1
    assert 0.3 < emcy_times[0] - lost_at <= 0.3 + 2 * PERIOD
    assert master.state is S.FAULT and master.drive.true_velocity == 0
    assert master.drive.nmt_state is NmtState.OPERATIONAL  # TPDOs keep coming
    assert master.drive.true_angle < UNITS.angle_from_counts(UNITS.counts_from_angle(2.4))


def test_no_heartbeat_monitoring_before_the_first_master_heartbeat():
    master = Master(make_drive(), heartbeat=False)
    master.enable()
    master.run(1.0)
    assert master.emcy_codes() == [] and master.state is S.OPERATION_ENABLED


def test_heartbeat_production_period():
    drive = make_drive(heartbeat_period_ms=50)
    times = []
    for k in range(1, 101):
        now = k * 0.002
        if drive.poll(now):
            times.append(now)
    assert times == pytest.approx([0.05, 0.10, 0.15, 0.20])


def test_reboot_sends_bootup_and_keeps_position():
    master = Master(make_drive())
    master.enable()
    master.run(0.3, target=UNITS.counts_from_angle(2.05))
    master.drive.power_loss()
    assert master.drive.on_sync(master.now + 0.01) == []
    assert master.drive.poll(master.now + 1.0) == []
    assert master.drive.on_frame(0x000, b'\x01\x00', master.now + 1.0) == []
    frames = master.drive.reboot(master.now + 1.0)
    assert frames == [(0x702, b'\x00')]
    assert master.drive.nmt_state is NmtState.PRE_OPERATIONAL
    assert master.drive.state is S.SWITCH_ON_DISABLED
    assert master.drive.true_angle == pytest.approx(2.05, abs=1e-4)
    assert master.drive.target_position == UNITS.counts_from_angle(master.drive.true_angle)


def test_nmt_reset_node_reboots():
    drive = make_drive()
    drive.on_frame(0x000, b'\x01\x00', 0.0)
    assert drive.on_frame(0x000, b'\x81\x02', 0.1) == [(0x702, b'\x00')]
    assert drive.nmt_state is NmtState.PRE_OPERATIONAL


def test_heartbeat_loss_silences_the_drive():
    master = Master(make_drive())
    master.enable()
    master.drive.inject_heartbeat_loss(True)
    assert master.drive.on_sync(master.now + 0.01) == []
    assert master.drive.poll(master.now + 1.0) == []
    master.drive.inject_heartbeat_loss(False)
    assert len(master.drive.on_sync(master.now + 1.01)) == 2


def test_inject_emcy_and_fault():
    drive = make_drive()
    drive.inject_emcy(0x4310)
    frames = drive.poll(0.001)
    assert frames == [(0x82, b'\x10\x43\x09\x00\x00\x00\x00\x00')]
    assert drive.state is S.SWITCH_ON_DISABLED
    drive.inject_emcy(0x2310, fault=True)
    assert drive.state is S.FAULT and drive.object_value(0x603F) == 0x2310


def test_encoder_noise_is_seeded():
    def positions(seed):
        drive = make_drive()
        drive.on_frame(0x000, b'\x01\x00', 0.0)
        drive.set_encoder_noise(5.0, seed)
        return [cp.decode_tpdo1(drive.on_sync(k * 0.01)[0].data)[1] for k in range(1, 50)]
    first, again, other = positions(1), positions(1), positions(2)
    assert first == again and first != other
    center = UNITS.counts_from_angle(2.0)
    assert max(abs(p - center) for p in first) > 1
    assert abs(sum(first) / len(first) - center) < 3
    with pytest.raises(ValueError, match='noise'):
        make_drive().set_encoder_noise(-1.0)


def sdo(drive: SimulatedDrive, data: bytes) -> cp.SdoFrame:
    (frame,) = drive.on_frame(0x602, data, 0.0)
    assert frame.cob_id == 0x582
    return cp.decode_sdo_response(frame.data)


def test_sdo_upload_and_download():
    drive = make_drive()
    reply = sdo(drive, cp.encode_sdo_upload_request(0x1000, 0))
    assert reply.kind is cp.SdoKind.UPLOAD_RESPONSE and reply.data == b'\x92\x01\x02\x00'
    assert sdo(drive, cp.encode_sdo_upload_request(0x6060, 0)).data == b'\x08'
    reply = sdo(drive, cp.encode_sdo_download_request(0x6065, 0, struct.pack('<I', 1000)))
    assert reply.kind is cp.SdoKind.DOWNLOAD_RESPONSE and drive.object_value(0x6065) == 1000
    sdo(drive, cp.encode_sdo_download_request(0x6066, 0, struct.pack('<H', 250)))
    assert drive.object_value(0x6066) == 250
    sdo(drive, cp.encode_sdo_download_request(0x1017, 0, struct.pack('<H', 20)))
    assert drive.heartbeat_period == 0.02
    sdo(drive, cp.encode_sdo_download_request(0x1016, 1, struct.pack('<I', (100 << 16) | 500)))
    assert drive.master_heartbeat_timeout == 0.5
    assert sdo(drive, cp.encode_sdo_upload_request(0x1016, 1)).data == \
        struct.pack('<I', (100 << 16) | 500)


@pytest.mark.parametrize('request_data, abort_code', [
    (cp.encode_sdo_upload_request(0x2100, 0), cp.SDO_ABORT_OBJECT_DOES_NOT_EXIST),
    (cp.encode_sdo_upload_request(0x1016, 5), cp.SDO_ABORT_SUBINDEX_DOES_NOT_EXIST),
    (cp.encode_sdo_download_request(0x6041, 0, b'\x00\x00'), cp.SDO_ABORT_READ_ONLY),
    (cp.encode_sdo_download_request(0x6066, 0, b'\x00\x00\x00\x00'),
     cp.SDO_ABORT_LENGTH_MISMATCH),
    (cp.encode_sdo_download_request(0x6060, 0, b'\x03'), cp.SDO_ABORT_VALUE_RANGE),
    # segmented download of 0 bytes to a u32
    (b'\x21\x65\x60\x00\x00\x00\x00\x00', cp.SDO_ABORT_LENGTH_MISMATCH),
    (b'\xc0\x65\x60\x00\x00\x00\x00\x00', cp.SDO_ABORT_COMMAND_SPECIFIER),  # block
])
def test_sdo_aborts(request_data, abort_code):
    drive = make_drive()
    reply = sdo(drive, request_data)
    assert reply.kind is cp.SdoKind.ABORT and reply.abort_code == abort_code


def test_malformed_frames_are_counted_not_applied():
    drive = make_drive()
    drive.on_frame(0x000, b'\x01\x00', 0.0)
    frames = drive.on_frame(0x202, b'\x0f\x00\x00', 0.001)  # short RPDO1
    assert [cp.decode_emcy(d).error_code for _, d in frames] == [0x8210]
    drive.on_frame(0x000, b'\x09\x02', 0.002)  # unknown NMT command
    drive.on_frame(0x77F, b'', 0.003)          # empty master heartbeat
    assert drive.on_frame(0x602, b'\x40', 0.004) == []
    drive.on_frame(0x203, cp.encode_rpdo1(0x06, 0), 0.005)  # another node's RPDO
    drive.on_sync(0.01)
    assert drive.rx_errors == 4 and drive.state is S.SWITCH_ON_DISABLED


@pytest.mark.parametrize('kwargs', [dict(initial_angle=math.nan), dict(od='not a dictionary'),
                                    dict(home_switch_angle=math.inf),
                                    dict(incremental_encoder=1)])
def test_constructor_validation(kwargs):
    with pytest.raises(ValueError):
        SimulatedDrive(NODE, UNITS, **kwargs)


def test_model_parameter_validation():
    for kwargs in (dict(max_velocity=0.0), dict(max_acceleration=-1.0),
                   dict(lag_time_constant=math.nan), dict(max_torque_permille=0)):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            MotorModelParameters(**kwargs)


@pytest.mark.parametrize('kill_before_sync', [False, True])
@pytest.mark.parametrize('timeout_ms', [300, 30])
def test_reenable_after_heartbeat_fault_settles_where_it_stopped(kill_before_sync, timeout_ms):
    """Issue 11 item 10: the master dies mid-slew (after its RPDO, or after a SYNC before
    its RPDO), the drive faults on the lost heartbeat (at rest, or still moving with a
    short consumer time), a new master resets the fault and re-enables streaming the
    measured position: the motor stays within a few counts of where it stopped."""
    drive = make_drive(master_heartbeat_timeout_ms=timeout_ms,
                       following_error_window=0xFFFFFFFF)
    master = Master(drive)
    master.enable()
    for k in range(1, 16):
        master.cycle(target=UNITS.counts_from_angle(2.0 + 0.02 * k))
    assert drive.true_velocity > 1.0
    if kill_before_sync:
        master.now += PERIOD
        master.send(cp.SYNC_COB_ID, b'')          # no RPDO follows
    now = master.now
    for _ in range(1000):                         # 2 s without master: fault, then rest
        now += 0.002
        master.frames += [(now, c, d) for c, d in drive.poll(now)]
    master.now = round(now, 9)
    assert drive.state is S.FAULT and drive.true_velocity == 0.0
    assert cp.EMCY_HEARTBEAT_ERROR in master.emcy_codes()
    held = drive.true_angle
    # The new master: SYNC, measured position as target, fault reset, enable.
    master.controlword = 0
    for _ in range(3):
        master.cycle(controlword=0, target=master.position)
    for _ in range(30):
        master.cycle(controlword=cp.controlword_toward(
            master.state, previous_controlword=master.controlword), target=master.position)
    assert master.state is S.OPERATION_ENABLED
    master.run(0.5)
    assert abs(UNITS.counts_from_angle(drive.true_angle) - UNITS.counts_from_angle(held)) <= 2
    assert abs(drive.true_angle - held) <= 2 * UNITS.radians_per_count


def test_enable_without_a_target_in_the_same_frame_holds_where_it_stands():
    """A drive enabled by a controlword alone (over SDO, or an RPDO without the target)
    takes its actual position as target, not a target received before its fault."""
    drive = make_drive(following_error_window=0xFFFFFFFF)
    master = Master(drive)
    master.enable()
    master.run(0.05, target=UNITS.counts_from_angle(2.3))   # moving toward 2.3
    drive.inject_emcy(0x2310, fault=True, now=master.now)   # faults, brakes to rest
    now = master.now
    for _ in range(500):
        now += 0.002
        drive.poll(now)
    assert drive.state is S.FAULT
    held = drive.true_angle
    assert held < 2.25
    client_now = now
    for controlword in (0x00, 0x80, 0x06, 0x07, 0x0F):
        client_now += 0.01
        (reply,) = [f for f in drive.on_frame(0x602, cp.encode_sdo_download_request(
            0x6040, 0, controlword.to_bytes(2, 'little')), client_now) if f.cob_id == 0x582]
        assert cp.decode_sdo_response(reply.data).kind is cp.SdoKind.DOWNLOAD_RESPONSE
    assert drive.state is S.OPERATION_ENABLED
    for _ in range(250):
        client_now += 0.002
        drive.poll(client_now)
    assert abs(drive.true_angle - held) <= UNITS.radians_per_count
