"""Byte-exact tests of the CANopen frames, the CiA 402 state machine and the units."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus.canopen_protocol import Cia402Command as C
from canfield_ros.fieldbus.canopen_protocol import Cia402State as S


# ------------------------------------------------------------------------------ COB-IDs
def test_cob_ids_of_node_5():
    assert cp.NMT_COB_ID == 0x000 and cp.SYNC_COB_ID == 0x080
    assert cp.emcy_cob_id(5) == 0x085
    assert cp.tpdo1_cob_id(5) == 0x185
    assert cp.rpdo1_cob_id(5) == 0x205
    assert cp.tpdo2_cob_id(5) == 0x285
    assert cp.sdo_tx_cob_id(5) == 0x585
    assert cp.sdo_rx_cob_id(5) == 0x605
    assert cp.heartbeat_cob_id(5) == 0x705
    assert cp.heartbeat_cob_id(127) == 0x77F


@pytest.mark.parametrize('node', [0, 128, -1, 1.0, True, '1'])
def test_invalid_node_ids_are_rejected(node):
    with pytest.raises(ValueError, match='node id'):
        cp.tpdo1_cob_id(node)


@pytest.mark.parametrize('cob_id, expected', [
    (0x000, (cp.FrameKind.NMT, None)), (0x080, (cp.FrameKind.SYNC, None)),
    (0x081, (cp.FrameKind.EMCY, 1)), (0x0FF, (cp.FrameKind.EMCY, 127)),
    (0x183, (cp.FrameKind.TPDO1, 3)), (0x202, (cp.FrameKind.RPDO1, 2)),
    (0x281, (cp.FrameKind.TPDO2, 1)), (0x581, (cp.FrameKind.SDO_TX, 1)),
    (0x601, (cp.FrameKind.SDO_RX, 1)), (0x77F, (cp.FrameKind.HEARTBEAT, 127)),
    (0x700, (cp.FrameKind.UNKNOWN, None)), (0x7FF, (cp.FrameKind.UNKNOWN, None)),
    (0x7E5, (cp.FrameKind.UNKNOWN, None)), (0x180, (cp.FrameKind.UNKNOWN, None)),
])
def test_classify_cob_id(cob_id, expected):
    assert cp.classify_cob_id(cob_id) == expected


# ------------------------------------------------------------------------------ PDOs
def test_rpdo1_bytes():
    assert cp.encode_rpdo1(0x000F, 0x12345678) == b'\x0f\x00\x78\x56\x34\x12'
    assert cp.encode_rpdo1(0x0106, -2) == b'\x06\x01\xfe\xff\xff\xff'
    assert cp.decode_rpdo1(b'\x0f\x00\x78\x56\x34\x12') == (0x000F, 0x12345678)
    assert cp.decode_rpdo1(bytearray(b'\x80\x00\x00\x00\x00\x80')) == (0x80, -2**31)


def test_tpdo1_bytes():
    assert cp.encode_tpdo1(0x1637, 130380) == b'\x37\x16\x4c\xfd\x01\x00'
    assert cp.decode_tpdo1(b'\x37\x16\x4c\xfd\x01\x00') == (0x1637, 130380)
    assert cp.decode_tpdo1(b'\xff\xff\xff\xff\xff\x7f') == (0xFFFF, 2**31 - 1)


def test_tpdo2_bytes():
    assert cp.encode_tpdo2(-1000, 2000) == b'\x18\xfc\xff\xff\xd0\x07'
    assert cp.encode_tpdo2(65190, -32768) == b'\xa6\xfe\x00\x00\x00\x80'
    assert cp.decode_tpdo2(b'\x18\xfc\xff\xff\xd0\x07') == (-1000, 2000)


@pytest.mark.parametrize('decode', [cp.decode_rpdo1, cp.decode_tpdo1, cp.decode_tpdo2])
@pytest.mark.parametrize('length', [0, 1, 5, 7, 8])
def test_pdo_wrong_length_is_protocol_error(decode, length):
    with pytest.raises(cp.ProtocolError, match='6 data bytes'):
        decode(bytes(length))


@pytest.mark.parametrize('call', [
    lambda: cp.encode_rpdo1(0x10000, 0), lambda: cp.encode_rpdo1(-1, 0),
    lambda: cp.encode_rpdo1(0, 2**31), lambda: cp.encode_tpdo1(0, -2**31 - 1),
    lambda: cp.encode_tpdo2(0, 2**15), lambda: cp.encode_tpdo2(2**31, 0),
    lambda: cp.encode_rpdo1(0x0F, 1.5), lambda: cp.encode_tpdo1(True, 0),
])
def test_pdo_out_of_range_is_value_error(call):
    with pytest.raises(ValueError):
        call()


def test_protocol_error_is_value_error():
    assert issubclass(cp.ProtocolError, ValueError)


@given(st.integers(0, 0xFFFF), st.integers(-2**31, 2**31 - 1))
def test_pdo1_round_trip(word, position):
    assert cp.decode_rpdo1(cp.encode_rpdo1(word, position)) == (word, position)
    assert cp.decode_tpdo1(cp.encode_tpdo1(word, position)) == (word, position)


@given(st.integers(-2**31, 2**31 - 1), st.integers(-2**15, 2**15 - 1))
def test_tpdo2_round_trip(velocity, torque):
    assert cp.decode_tpdo2(cp.encode_tpdo2(velocity, torque)) == (velocity, torque)


def test_sync_bytes():
    assert cp.encode_sync() == b''
    assert cp.encode_sync(7) == b'\x07'
    assert cp.decode_sync(b'') is None and cp.decode_sync(b'\x07') == 7
    with pytest.raises(cp.ProtocolError):
        cp.decode_sync(b'\x01\x02')
    with pytest.raises(ValueError):
        cp.encode_sync(241)


# ------------------------------------------------------------------------------ NMT, heartbeat
def test_nmt_bytes():
    assert cp.encode_nmt(cp.NmtCommand.START) == b'\x01\x00'
    assert cp.encode_nmt(cp.NmtCommand.STOP, 3) == b'\x02\x03'
    assert cp.encode_nmt(cp.NmtCommand.PRE_OPERATIONAL, 1) == b'\x80\x01'
    assert cp.encode_nmt(cp.NmtCommand.RESET_NODE, 2) == b'\x81\x02'
    assert cp.encode_nmt(cp.NmtCommand.RESET_COMMUNICATION, 0) == b'\x82\x00'
    assert cp.decode_nmt(b'\x01\x02') == (cp.NmtCommand.START, 2)


@pytest.mark.parametrize('data', [b'', b'\x01', b'\x01\x00\x00', b'\x03\x01', b'\x01\x80'])
def test_malformed_nmt_is_protocol_error(data):
    with pytest.raises(cp.ProtocolError):
        cp.decode_nmt(data)


def test_nmt_bad_arguments():
    with pytest.raises(ValueError, match='NMT command'):
        cp.encode_nmt(0x03)
    with pytest.raises(ValueError, match='node'):
        cp.encode_nmt(cp.NmtCommand.START, 128)


def test_heartbeat_bytes():
    assert cp.encode_heartbeat(cp.NmtState.BOOTUP) == b'\x00'
    assert cp.encode_heartbeat(cp.NmtState.STOPPED) == b'\x04'
    assert cp.encode_heartbeat(cp.NmtState.OPERATIONAL) == b'\x05'
    assert cp.encode_heartbeat(cp.NmtState.PRE_OPERATIONAL) == b'\x7f'
    assert cp.decode_heartbeat(b'\x05') is cp.NmtState.OPERATIONAL
    assert cp.decode_heartbeat(b'\x00') is cp.NmtState.BOOTUP
    for bad in (b'', b'\x05\x00', b'\x06'):
        with pytest.raises(cp.ProtocolError):
            cp.decode_heartbeat(bad)
    # Bit 7 (node-guarding toggle) is never part of a heartbeat: 0x80 is not a boot-up.
    for toggled in (b'\x80', b'\x85', b'\xff'):
        with pytest.raises(cp.ProtocolError, match='bit 7'):
            cp.decode_heartbeat(toggled)


# ------------------------------------------------------------------------------ EMCY
def test_emcy_bytes():
    assert cp.encode_emcy(0x8611, 0x21) == b'\x11\x86\x21\x00\x00\x00\x00\x00'
    assert cp.encode_emcy(0x7121, 0x01, b'\xaa\xbb') == b'\x21\x71\x01\xaa\xbb\x00\x00\x00'
    emcy = cp.decode_emcy(b'\x30\x81\x11\x01\x02\x03\x04\x05')
    assert emcy == cp.Emcy(0x8130, 0x11, b'\x01\x02\x03\x04\x05', 'heartbeat/life guard error')


@pytest.mark.parametrize('code, description', [
    (0x8611, 'following error'), (0x7121, 'motor blocked'),
    (0x8130, 'heartbeat/life guard error'), (0x8140, 'recovered from bus-off'),
    (0x0000, 'error reset / no error'), (0x1234, 'generic error (0x1234)'),
    (0x2399, 'current (0x2399)'), (0x3333, 'voltage (0x3333)'),
    (0x4210, 'temperature (0x4210)'), (0x5111, 'device hardware (0x5111)'),
    (0x6320, 'device software (0x6320)'), (0x7500, 'additional modules (0x7500)'),
    (0x8400, 'monitoring/communication (0x8400)'), (0x8101, 'communication (0x8101)'),
    (0x9000, 'external error (0x9000)'), (0xFF01, 'device specific (0xFF01)'),
    (0xF000, 'additional functions (0xF000)'), (0xA000, 'unknown class (0xA000)'),
])
def test_emcy_descriptions(code, description):
    assert cp.decode_emcy(cp.encode_emcy(code, 0)).description == description


@pytest.mark.parametrize('length', [0, 2, 7, 9])
def test_emcy_wrong_length(length):
    with pytest.raises(cp.ProtocolError, match='8 data bytes'):
        cp.decode_emcy(bytes(length))


def test_emcy_bad_arguments():
    with pytest.raises(ValueError, match='vendor'):
        cp.encode_emcy(0x1000, 1, b'123456')
    with pytest.raises(ValueError, match='error register'):
        cp.encode_emcy(0x1000, 256)


# ------------------------------------------------------------------------------ SDO
def test_sdo_bytes():
    assert cp.encode_sdo_upload_request(0x6065, 0) == b'\x40\x65\x60\x00\x00\x00\x00\x00'
    assert cp.encode_sdo_download_request(0x6065, 0, (1000).to_bytes(4, 'little')) == \
        b'\x23\x65\x60\x00\xe8\x03\x00\x00'
    assert cp.encode_sdo_download_request(0x1017, 0, (100).to_bytes(2, 'little')) == \
        b'\x2b\x17\x10\x00\x64\x00\x00\x00'
    assert cp.encode_sdo_download_request(0x6060, 0, b'\x08') == \
        b'\x2f\x60\x60\x00\x08\x00\x00\x00'
    assert cp.encode_sdo_upload_response(0x6041, 0, b'\x37\x16') == \
        b'\x4b\x41\x60\x00\x37\x16\x00\x00'
    assert cp.encode_sdo_download_response(0x6065, 0) == b'\x60\x65\x60\x00\x00\x00\x00\x00'
    assert cp.encode_sdo_abort(0x2000, 1, cp.SDO_ABORT_OBJECT_DOES_NOT_EXIST) == \
        b'\x80\x00\x20\x01\x00\x00\x02\x06'


def test_sdo_decoding():
    request = cp.decode_sdo_request(b'\x2b\x17\x10\x00\x64\x00\x00\x00')
    assert request == cp.SdoFrame(cp.SdoKind.DOWNLOAD_REQUEST, 0x1017, 0, b'\x64\x00')
    assert cp.decode_sdo_request(b'\x40\x41\x60\x00\x00\x00\x00\x00').kind is \
        cp.SdoKind.UPLOAD_REQUEST
    # Expedited without size indicated: all four bytes.
    assert cp.decode_sdo_request(b'\x22\x65\x60\x00\x01\x02\x03\x04').data == b'\x01\x02\x03\x04'
    response = cp.decode_sdo_response(b'\x4b\x41\x60\x00\x37\x16\x00\x00')
    assert response == cp.SdoFrame(cp.SdoKind.UPLOAD_RESPONSE, 0x6041, 0, b'\x37\x16')
    assert cp.decode_sdo_response(b'\x60\x65\x60\x00\x00\x00\x00\x00').kind is \
        cp.SdoKind.DOWNLOAD_RESPONSE
    abort = cp.decode_sdo_response(b'\x80\x00\x20\x01\x00\x00\x02\x06')
    assert abort.kind is cp.SdoKind.ABORT and abort.abort_code == 0x06020000


@pytest.mark.parametrize('data', [
    b'\x40\x41\x60\x00\x00\x00\x00', b'\x21\x41\x60\x00\x00\x00\x00\x00',  # short; segmented
    b'\x41\x41\x60\x00\x00\x00\x00\x00', b'\xc0\x41\x60\x00\x00\x00\x00\x00',  # bad upload; block
])
def test_sdo_malformed_requests(data):
    with pytest.raises(cp.ProtocolError):
        cp.decode_sdo_request(data)


def test_sdo_malformed_responses():
    for data in (b'', b'\x41\x41\x60\x00\x04\x00\x00\x00', b'\x20\x00\x00\x00\x00\x00\x00\x00'):
        with pytest.raises(cp.ProtocolError):
            cp.decode_sdo_response(data)
    with pytest.raises(ValueError, match='1..4 bytes'):
        cp.encode_sdo_download_request(0x6065, 0, b'12345')


# ------------------------------------------------------------------------------ CiA 402
@pytest.mark.parametrize('statusword, state', [
    (0x0000, S.NOT_READY_TO_SWITCH_ON), (0x0250, S.SWITCH_ON_DISABLED),
    (0x0040, S.SWITCH_ON_DISABLED), (0x0231, S.READY_TO_SWITCH_ON),
    (0x0233, S.SWITCHED_ON), (0x1637, S.OPERATION_ENABLED), (0x0027, S.OPERATION_ENABLED),
    (0x0217, S.QUICK_STOP_ACTIVE), (0x021F, S.FAULT_REACTION_ACTIVE),
    (0x003F, S.FAULT_REACTION_ACTIVE), (0x2218, S.FAULT), (0x0028, S.FAULT),
])
def test_state_from_statusword(statusword, state):
    assert cp.state_from_statusword(statusword) is state


@pytest.mark.parametrize('statusword', [0x0001, 0x0003, 0x0021 & ~0x20 | 0x02, 0x10000, -1])
def test_statusword_without_state_is_protocol_error(statusword):
    with pytest.raises(cp.ProtocolError):
        cp.state_from_statusword(statusword)


def test_statusword_builder():
    assert cp.statusword_for_state(S.SWITCH_ON_DISABLED) == 0x0250
    assert cp.statusword_for_state(S.READY_TO_SWITCH_ON) == 0x0231
    assert cp.statusword_for_state(S.SWITCHED_ON) == 0x0233
    assert cp.statusword_for_state(S.OPERATION_ENABLED) == 0x1237
    assert cp.statusword_for_state(S.OPERATION_ENABLED, target_reached=True) == 0x1637
    assert cp.statusword_for_state(S.FAULT, following_error=True) == 0x2218
    assert cp.statusword_for_state(S.QUICK_STOP_ACTIVE, remote=False,
                                   voltage_enabled=False) == 0x0007
    assert cp.statusword_for_state(S.FAULT_REACTION_ACTIVE, warning=True,
                                   internal_limit=True) == 0x0A9F
    for state in S:
        assert cp.state_from_statusword(cp.statusword_for_state(state)) is state


@pytest.mark.parametrize('controlword, command', [
    (0x00, C.DISABLE_VOLTAGE), (0x04, C.DISABLE_VOLTAGE), (0x0D, C.DISABLE_VOLTAGE),
    (0x02, C.QUICK_STOP), (0x0B, C.QUICK_STOP), (0x06, C.SHUTDOWN), (0x0E, C.SHUTDOWN),
    (0x07, C.SWITCH_ON), (0x0F, C.ENABLE_OPERATION), (0x10F, C.ENABLE_OPERATION),
    (0x80, C.FAULT_RESET), (0x8F, C.FAULT_RESET),
])
def test_command_from_controlword(controlword, command):
    assert cp.command_from_controlword(controlword) is command
    assert C.DISABLE_OPERATION is C.SWITCH_ON


def test_controlword_constants():
    assert (cp.CW_SHUTDOWN, cp.CW_SWITCH_ON, cp.CW_ENABLE_OPERATION, cp.CW_DISABLE_VOLTAGE,
            cp.CW_QUICK_STOP, cp.CW_DISABLE_OPERATION, cp.CW_FAULT_RESET_BIT,
            cp.CW_HALT_BIT) == (0x06, 0x07, 0x0F, 0x00, 0x02, 0x07, 0x80, 0x100)


# Every command-driven transition of CiA 402, by number.
LEGAL = [
    (2, S.SWITCH_ON_DISABLED, 0x06, S.READY_TO_SWITCH_ON),
    (3, S.READY_TO_SWITCH_ON, 0x07, S.SWITCHED_ON),
    ('3+4', S.READY_TO_SWITCH_ON, 0x0F, S.OPERATION_ENABLED),
    (4, S.SWITCHED_ON, 0x0F, S.OPERATION_ENABLED),
    (5, S.OPERATION_ENABLED, 0x07, S.SWITCHED_ON),
    (6, S.SWITCHED_ON, 0x06, S.READY_TO_SWITCH_ON),
    ('7 disable voltage', S.READY_TO_SWITCH_ON, 0x00, S.SWITCH_ON_DISABLED),
    ('7 quick stop', S.READY_TO_SWITCH_ON, 0x02, S.SWITCH_ON_DISABLED),
    (8, S.OPERATION_ENABLED, 0x06, S.READY_TO_SWITCH_ON),
    (9, S.OPERATION_ENABLED, 0x00, S.SWITCH_ON_DISABLED),
    ('10 disable voltage', S.SWITCHED_ON, 0x00, S.SWITCH_ON_DISABLED),
    ('10 quick stop', S.SWITCHED_ON, 0x02, S.SWITCH_ON_DISABLED),
    (11, S.OPERATION_ENABLED, 0x02, S.QUICK_STOP_ACTIVE),
    (12, S.QUICK_STOP_ACTIVE, 0x00, S.SWITCH_ON_DISABLED),
    (16, S.QUICK_STOP_ACTIVE, 0x0F, S.OPERATION_ENABLED),
    ('halt bit ignored', S.SWITCHED_ON, 0x10F, S.OPERATION_ENABLED),
]


@pytest.mark.parametrize('number, state, controlword, expected', LEGAL,
                         ids=[str(t[0]) for t in LEGAL])
def test_legal_transitions(number, state, controlword, expected):
    assert cp.next_state(state, controlword, 0) is expected


def test_fault_reset_needs_rising_edge_of_bit_7():  # transition 15
    assert cp.next_state(S.FAULT, 0x80, 0x00) is S.SWITCH_ON_DISABLED
    assert cp.next_state(S.FAULT, 0x86, 0x06) is S.SWITCH_ON_DISABLED
    assert cp.next_state(S.FAULT, 0x80, 0x80) is S.FAULT          # level, not edge
    assert cp.next_state(S.FAULT, 0x0F, 0x00) is S.FAULT
    assert cp.next_state(S.FAULT, 0x00, 0x80) is S.FAULT          # falling edge


ILLEGAL = [
    (S.SWITCH_ON_DISABLED, 0x07), (S.SWITCH_ON_DISABLED, 0x0F), (S.SWITCH_ON_DISABLED, 0x02),
    (S.SWITCHED_ON, 0x07), (S.OPERATION_ENABLED, 0x0F), (S.QUICK_STOP_ACTIVE, 0x06),
    (S.QUICK_STOP_ACTIVE, 0x07), (S.QUICK_STOP_ACTIVE, 0x02),
    (S.NOT_READY_TO_SWITCH_ON, 0x06), (S.NOT_READY_TO_SWITCH_ON, 0x80),
    (S.FAULT_REACTION_ACTIVE, 0x80), (S.FAULT_REACTION_ACTIVE, 0x00),
    (S.OPERATION_ENABLED, 0x80), (S.READY_TO_SWITCH_ON, 0x86),  # bit 7 outside FAULT
]


@pytest.mark.parametrize('state, controlword', ILLEGAL)
def test_illegal_commands_leave_state_unchanged(state, controlword):
    assert cp.next_state(state, controlword, 0) is state


def test_next_state_rejects_bad_input():
    with pytest.raises(ValueError):
        cp.next_state('fault', 0, 0)
    with pytest.raises(ValueError):
        cp.next_state(S.FAULT, 0x10000, 0)


@given(st.sampled_from(list(S)), st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=40))
def test_state_machine_invariants(start, controlwords):
    """Any controlword sequence: the state stays valid, and FAULT is left only by a 0→1
    edge of bit 7 (to SWITCH_ON_DISABLED); the internal states ignore the controlword."""
    state, previous = start, 0
    for cw in controlwords:
        new = cp.next_state(state, cw, previous)
        assert isinstance(new, S)
        if state is S.FAULT and new is not S.FAULT:
            assert cw & 0x80 and not previous & 0x80 and new is S.SWITCH_ON_DISABLED
        if state in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE):
            assert new is state
        assert new not in (S.FAULT, S.FAULT_REACTION_ACTIVE, S.NOT_READY_TO_SWITCH_ON) \
            or new is state
        state, previous = new, cw


@pytest.mark.parametrize('start', [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
                                   S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE, S.FAULT])
@pytest.mark.parametrize('target', [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
                                    S.OPERATION_ENABLED])
def test_controlword_toward_reaches_target(start, target):
    state, previous = start, 0x80  # worst case for a fault: bit 7 already set
    for _ in range(8):
        controlword = cp.controlword_toward(state, target, previous_controlword=previous)
        state, previous = cp.next_state(state, controlword, previous), controlword
    assert state is target


def test_controlword_toward_sequence():
    assert cp.controlword_toward(S.SWITCH_ON_DISABLED) == 0x06
    assert cp.controlword_toward(S.READY_TO_SWITCH_ON) == 0x07
    assert cp.controlword_toward(S.SWITCHED_ON) == 0x0F
    assert cp.controlword_toward(S.OPERATION_ENABLED) == 0x0F
    assert cp.controlword_toward(S.FAULT) == 0x80
    assert cp.controlword_toward(S.FAULT, previous_controlword=0x80) == 0x00
    assert cp.controlword_toward(S.QUICK_STOP_ACTIVE) == 0x00
    assert cp.controlword_toward(S.OPERATION_ENABLED, S.SWITCHED_ON) == 0x07
    with pytest.raises(ValueError, match='target'):
        cp.controlword_toward(S.FAULT, S.FAULT)


# ------------------------------------------------------------------------------ units
def test_units_formula():
    units = cp.MotorUnits(4096, 100.0, -1, 0.5)
    assert units.angle_from_counts(0) == 0.5
    assert units.angle_from_counts(409600) == pytest.approx(0.5 - 2 * math.pi)
    assert units.counts_from_angle(0.5 + math.pi) == -204800
    assert isinstance(units.counts_from_angle(1.0), int)
    assert isinstance(units.angle_from_counts(3), float)
    np.testing.assert_array_equal(units.counts_from_angle(np.array([0.5, 0.5 - math.pi])),
                                  [0, 204800])
    assert units.velocity_counts_from_rad_s(2 * math.pi) == -409600
    assert units.rad_s_from_velocity_counts(-409600) == pytest.approx(2 * math.pi)


@pytest.mark.parametrize('kwargs', [
    dict(counts_per_rev=0), dict(counts_per_rev=1.5), dict(gear_ratio=0.0),
    dict(gear_ratio=math.inf), dict(direction=0), dict(direction=True),
    dict(zero_offset=math.nan),
])
def test_units_validation(kwargs):
    arguments = dict(counts_per_rev=4096, gear_ratio=1.0, direction=1, zero_offset=0.0)
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        cp.MotorUnits(**arguments)


def test_units_reject_non_finite_and_overflow():
    units = cp.MotorUnits(2**20, 1000.0)
    for bad in (math.nan, math.inf, [0.0, math.nan]):
        with pytest.raises(ValueError, match='finite'):
            units.counts_from_angle(bad)
    with pytest.raises(ValueError, match='i32'):
        units.counts_from_angle(100.0)


units_strategy = st.builds(
    cp.MotorUnits, counts_per_rev=st.integers(1, 2**20),
    gear_ratio=st.floats(0.1, 200.0), direction=st.sampled_from([1, -1]),
    zero_offset=st.floats(-math.pi, math.pi))


@given(units_strategy, st.floats(-1.0, 1.0))
def test_quantisation_is_at_most_one_count(units, fraction):
    theta = units.zero_offset + fraction * min(2 * math.pi, 2**30 * units.radians_per_count)
    counts = units.counts_from_angle(theta)
    error = abs(units.angle_from_counts(counts) - theta)
    assert error <= 0.5 * units.radians_per_count * (1 + 1e-9) + 1e-12
    assert units.counts_from_angle(units.angle_from_counts(counts)) == counts


@given(units_strategy, st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=8))
def test_array_conversions_match_scalars(units, angles):
    angles = [a for a in angles if abs(a - units.zero_offset) * units.counts_per_rev
              * units.gear_ratio / (2 * math.pi) < 2**30]
    counts = units.counts_from_angle(np.array(angles))
    assert counts.shape == (len(angles),)
    assert list(counts) == [units.counts_from_angle(a) for a in angles]
    np.testing.assert_allclose(units.angle_from_counts(counts),
                               [units.angle_from_counts(int(c)) for c in counts])


@given(units_strategy, st.floats(-10.0, 10.0))
def test_velocity_round_trip(units, omega):
    counts = units.velocity_counts_from_rad_s(omega)
    assert abs(units.rad_s_from_velocity_counts(counts) - omega) <= \
        0.5 * units.radians_per_count * (1 + 1e-9)
