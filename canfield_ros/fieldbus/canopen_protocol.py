"""CANopen CiA 301 / CiA 402 frames, state machine and units, as pure functions.

This module is the protocol contract shared by the CAN bridge and the drive simulator.
It knows nothing about buses or ROS: every function maps integers to ``bytes`` and back,
so each frame kind is tested byte for byte. All multi-byte fields are little-endian and
all identifiers are 11-bit (CiA 301 predefined connection set).

Frames used by the Canfield joint (node id ``n`` = 1..127):

=========================  ===========  ===============================================
frame                      COB-ID       payload
=========================  ===========  ===============================================
NMT                        0x000        command u8, node u8 (0 = all nodes)
SYNC                       0x080        empty (or counter u8)
EMCY                       0x080 + n    error code u16, error register u8, vendor 5 B
TPDO1 (drive → master)     0x180 + n    statusword 0x6041 u16, position actual 0x6064 i32
RPDO1 (master → drive)     0x200 + n    controlword 0x6040 u16, target position 0x607A i32
TPDO2 (drive → master)     0x280 + n    velocity actual 0x606C i32, torque actual 0x6077 i16
SDO response (server tx)   0x580 + n    8 bytes, expedited only
SDO request (server rx)    0x600 + n    8 bytes, expedited only
Heartbeat / boot-up        0x700 + n    NMT state u8
=========================  ===========  ===============================================

Units: positions are encoder counts (increments), velocities counts per second, torque
per mille of the rated torque. :class:`MotorUnits` maps counts to the base angle θ_i of
``docs/kinematics-conventions.md`` (radians).
"""
from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field
from typing import overload

import numpy as np
import numpy.typing as npt

from canfield_ros.core.drive_signals import (CW_HALT_BIT, EMCY_FOLLOWING_ERROR, EMCY_MOTOR_BLOCKED,
                                              SW_FOLLOWING_ERROR)
from canfield_ros.core.validation import finite, integer_in_range, positive, show

__all__ = [
    'ProtocolError',
    'NMT_COB_ID', 'SYNC_COB_ID', 'TIME_COB_ID',
    'emcy_cob_id', 'tpdo1_cob_id', 'tpdo2_cob_id', 'rpdo1_cob_id', 'rpdo2_cob_id',
    'sdo_tx_cob_id', 'sdo_rx_cob_id', 'heartbeat_cob_id',
    'FrameKind', 'classify_cob_id', 'validate_node_id',
    'encode_rpdo1', 'decode_rpdo1', 'encode_tpdo1', 'decode_tpdo1',
    'encode_tpdo2', 'decode_tpdo2', 'encode_sync', 'decode_sync',
    'NmtCommand', 'NmtState', 'encode_nmt', 'decode_nmt',
    'encode_heartbeat', 'decode_heartbeat',
    'Emcy', 'encode_emcy', 'decode_emcy', 'describe_emcy_code',
    'EMCY_NO_ERROR', 'EMCY_FOLLOWING_ERROR', 'EMCY_MOTOR_BLOCKED',
    'EMCY_HEARTBEAT_ERROR', 'EMCY_RECOVERED_FROM_BUS_OFF',
    'SdoKind', 'SdoFrame', 'encode_sdo_upload_request', 'encode_sdo_download_request',
    'encode_sdo_upload_response', 'encode_sdo_download_response', 'encode_sdo_abort',
    'decode_sdo_request', 'decode_sdo_response',
    'SDO_ABORT_TOGGLE_BIT', 'SDO_ABORT_TIMEOUT', 'SDO_ABORT_COMMAND_SPECIFIER',
    'SDO_ABORT_UNSUPPORTED_ACCESS', 'SDO_ABORT_WRITE_ONLY', 'SDO_ABORT_READ_ONLY',
    'SDO_ABORT_OBJECT_DOES_NOT_EXIST', 'SDO_ABORT_LENGTH_MISMATCH',
    'SDO_ABORT_SUBINDEX_DOES_NOT_EXIST', 'SDO_ABORT_VALUE_RANGE', 'SDO_ABORT_GENERAL',
    'SDO_ABORT_DEVICE_STATE',
    'SDO_ABORT_BLOCK_SIZE', 'SDO_ABORT_PDO_NOT_MAPPABLE', 'SDO_ABORT_PDO_LENGTH',
    'SDO_ABORT_PARAMETER_INCOMPATIBLE', 'SDO_ABORT_LENGTH_TOO_HIGH', 'SDO_ABORT_LENGTH_TOO_LOW',
    'SDO_ABORT_VALUE_TOO_HIGH', 'SDO_ABORT_VALUE_TOO_LOW', 'SDO_ABORT_MAX_LESS_THAN_MIN',
    'SDO_ABORT_STORE', 'SDO_ABORT_LOCAL_CONTROL',
    'SdoSegment', 'encode_sdo_segmented_download_request', 'encode_sdo_download_segment',
    'encode_sdo_download_segment_response', 'encode_sdo_segmented_upload_response',
    'encode_sdo_upload_segment_request', 'encode_sdo_upload_segment',
    'decode_sdo_segment', 'sdo_command_specifier', 'EMCY_PDO_LENGTH',
    'Cia402State', 'Cia402Command', 'state_from_statusword', 'statusword_for_state',
    'command_from_controlword', 'next_state', 'controlword_toward', 'is_fault_reset_edge',
    'CW_SHUTDOWN', 'CW_SWITCH_ON', 'CW_ENABLE_OPERATION', 'CW_DISABLE_VOLTAGE',
    'CW_QUICK_STOP', 'CW_DISABLE_OPERATION', 'CW_FAULT_RESET_BIT', 'CW_HALT_BIT',
    'SW_READY_TO_SWITCH_ON', 'SW_SWITCHED_ON', 'SW_OPERATION_ENABLED', 'SW_FAULT',
    'SW_VOLTAGE_ENABLED', 'SW_QUICK_STOP', 'SW_SWITCH_ON_DISABLED', 'SW_WARNING',
    'SW_REMOTE', 'SW_TARGET_REACHED', 'SW_INTERNAL_LIMIT', 'SW_DRIVE_FOLLOWS_TARGET',
    'SW_FOLLOWING_ERROR',
    'MODE_CYCLIC_SYNCHRONOUS_POSITION',
    'MotorUnits',
    'INT16_MIN', 'INT16_MAX', 'INT32_MIN', 'INT32_MAX', 'UINT16_MAX',
]


class ProtocolError(ValueError):
    """A frame does not follow the protocol: wrong length, unknown code or field."""


# --------------------------------------------------------------------------------------
# Integer ranges and helpers
# --------------------------------------------------------------------------------------
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
UINT8_MAX, UINT16_MAX, UINT32_MAX = 0xFF, 0xFFFF, 0xFFFF_FFFF


def _checked_length(kind: str, data: bytes | bytearray | memoryview, length: int) -> bytes:
    raw = bytes(data)
    if len(raw) != length:
        raise ProtocolError(f'{kind} frame must have {length} data bytes, got {len(raw)}: '
                            f'{raw.hex(" ") or "(empty)"}')
    return raw


# --------------------------------------------------------------------------------------
# COB-IDs
# --------------------------------------------------------------------------------------
NMT_COB_ID = 0x000
SYNC_COB_ID = 0x080
TIME_COB_ID = 0x100

_EMCY_BASE = 0x080
_TPDO1_BASE = 0x180
_RPDO1_BASE = 0x200
_TPDO2_BASE = 0x280
_RPDO2_BASE = 0x300
_SDO_TX_BASE = 0x580
_SDO_RX_BASE = 0x600
_HEARTBEAT_BASE = 0x700


def validate_node_id(node: int) -> int:
    """Return ``node`` if it is a valid CANopen node id (1..127), else raise ValueError.

    Parameters
    ----------
    node : int
        CANopen node id.

    Returns
    -------
    int
        The node id.
    """
    return integer_in_range('node id', node, 1, 127)


def emcy_cob_id(node: int) -> int:
    """COB-ID of the emergency frame produced by ``node`` (0x080 + node)."""
    return _EMCY_BASE + validate_node_id(node)


def tpdo1_cob_id(node: int) -> int:
    """COB-ID of TPDO1 (statusword, position actual) produced by ``node`` (0x180 + node)."""
    return _TPDO1_BASE + validate_node_id(node)


def rpdo1_cob_id(node: int) -> int:
    """COB-ID of RPDO1 (controlword, target position) consumed by ``node`` (0x200 + node)."""
    return _RPDO1_BASE + validate_node_id(node)


def tpdo2_cob_id(node: int) -> int:
    """COB-ID of TPDO2 (velocity actual, torque actual) produced by ``node`` (0x280 + node)."""
    return _TPDO2_BASE + validate_node_id(node)


def rpdo2_cob_id(node: int) -> int:
    """COB-ID of RPDO2 consumed by ``node`` (0x300 + node); unused by the default mapping."""
    return _RPDO2_BASE + validate_node_id(node)


def sdo_tx_cob_id(node: int) -> int:
    """COB-ID of SDO responses sent by the server ``node`` to the client (0x580 + node)."""
    return _SDO_TX_BASE + validate_node_id(node)


def sdo_rx_cob_id(node: int) -> int:
    """COB-ID of SDO requests received by the server ``node`` (0x600 + node)."""
    return _SDO_RX_BASE + validate_node_id(node)


def heartbeat_cob_id(node: int) -> int:
    """COB-ID of the heartbeat and boot-up frames produced by ``node`` (0x700 + node)."""
    return _HEARTBEAT_BASE + validate_node_id(node)


class FrameKind(enum.Enum):
    """Function of an 11-bit COB-ID in the CiA 301 predefined connection set."""

    NMT = 'nmt'
    SYNC = 'sync'
    EMCY = 'emcy'
    TIME = 'time'
    TPDO1 = 'tpdo1'
    RPDO1 = 'rpdo1'
    TPDO2 = 'tpdo2'
    RPDO2 = 'rpdo2'
    TPDO3 = 'tpdo3'
    RPDO3 = 'rpdo3'
    TPDO4 = 'tpdo4'
    RPDO4 = 'rpdo4'
    SDO_TX = 'sdo_tx'
    SDO_RX = 'sdo_rx'
    HEARTBEAT = 'heartbeat'
    UNKNOWN = 'unknown'


_KIND_BY_BASE = {
    _EMCY_BASE: FrameKind.EMCY,
    _TPDO1_BASE: FrameKind.TPDO1,
    _RPDO1_BASE: FrameKind.RPDO1,
    _TPDO2_BASE: FrameKind.TPDO2,
    _RPDO2_BASE: FrameKind.RPDO2,
    0x380: FrameKind.TPDO3,
    0x400: FrameKind.RPDO3,
    0x480: FrameKind.TPDO4,
    0x500: FrameKind.RPDO4,
    _SDO_TX_BASE: FrameKind.SDO_TX,
    _SDO_RX_BASE: FrameKind.SDO_RX,
    _HEARTBEAT_BASE: FrameKind.HEARTBEAT,
}


def classify_cob_id(cob_id: int) -> tuple[FrameKind, int | None]:
    """Split an 11-bit COB-ID into its function and node id.

    Parameters
    ----------
    cob_id : int
        Arbitration id of a standard (11-bit) frame, 0..0x7FF.

    Returns
    -------
    tuple of (FrameKind, int or None)
        The function and the node id (None for NMT, SYNC, TIME and unknown ids).
    """
    cob_id = integer_in_range('COB-ID', cob_id, 0, 0x7FF)
    if cob_id == NMT_COB_ID:
        return FrameKind.NMT, None
    if cob_id == SYNC_COB_ID:
        return FrameKind.SYNC, None
    if cob_id == TIME_COB_ID:
        return FrameKind.TIME, None
    base, node = cob_id & 0x780, cob_id & 0x07F
    kind = _KIND_BY_BASE.get(base)
    if kind is None or node == 0:
        return FrameKind.UNKNOWN, None
    return kind, node


# --------------------------------------------------------------------------------------
# PDOs and SYNC
# --------------------------------------------------------------------------------------
_U16_I32 = struct.Struct('<Hi')
_I32_I16 = struct.Struct('<ih')


def encode_rpdo1(controlword: int, target_position: int) -> bytes:
    """Encode RPDO1: controlword 0x6040 (u16) and target position 0x607A (i32, counts).

    Returns
    -------
    bytes
        6 bytes, little-endian.
    """
    return _U16_I32.pack(integer_in_range('controlword', controlword, 0, UINT16_MAX),
                         integer_in_range('target_position', target_position, INT32_MIN, INT32_MAX))


def decode_rpdo1(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """Decode RPDO1 into ``(controlword, target_position)``; ProtocolError unless 6 bytes."""
    controlword, target = _U16_I32.unpack(_checked_length('RPDO1', data, 6))
    return controlword, target


def encode_tpdo1(statusword: int, position_actual: int) -> bytes:
    """Encode TPDO1: statusword 0x6041 (u16) and position actual 0x6064 (i32, counts)."""
    return _U16_I32.pack(integer_in_range('statusword', statusword, 0, UINT16_MAX),
                         integer_in_range('position_actual', position_actual, INT32_MIN, INT32_MAX))


def decode_tpdo1(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """Decode TPDO1 into ``(statusword, position_actual)``; ProtocolError unless 6 bytes."""
    statusword, position = _U16_I32.unpack(_checked_length('TPDO1', data, 6))
    return statusword, position


def encode_tpdo2(velocity_actual: int, torque_actual: int) -> bytes:
    """Encode TPDO2: velocity actual 0x606C (i32, counts/s), torque actual 0x6077 (i16, ‰)."""
    return _I32_I16.pack(integer_in_range('velocity_actual', velocity_actual, INT32_MIN, INT32_MAX),
                         integer_in_range('torque_actual', torque_actual, INT16_MIN, INT16_MAX))


def decode_tpdo2(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """Decode TPDO2 into ``(velocity_actual, torque_actual)``; ProtocolError unless 6 bytes."""
    velocity, torque = _I32_I16.unpack(_checked_length('TPDO2', data, 6))
    return velocity, torque


def encode_sync(counter: int | None = None) -> bytes:
    """Encode a SYNC frame: empty, or one counter byte (1..240) if ``counter`` is given."""
    if counter is None:
        return b''
    return bytes([integer_in_range('SYNC counter', counter, 1, 240)])


def decode_sync(data: bytes | bytearray | memoryview) -> int | None:
    """Decode a SYNC frame: None if empty, else the counter; ProtocolError otherwise."""
    raw = bytes(data)
    if len(raw) == 0:
        return None
    if len(raw) == 1:
        return raw[0]
    raise ProtocolError(f'SYNC frame must have 0 or 1 data bytes, got {len(raw)}')


# --------------------------------------------------------------------------------------
# NMT and heartbeat
# --------------------------------------------------------------------------------------
class NmtCommand(enum.IntEnum):
    """NMT module control command specifiers (CiA 301)."""

    START = 0x01
    STOP = 0x02
    PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(enum.IntEnum):
    """NMT states as reported in heartbeat frames (CiA 301)."""

    BOOTUP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


def encode_nmt(command: NmtCommand | int, node: int = 0) -> bytes:
    """Encode an NMT command to ``node`` (0 addresses all nodes).

    Returns
    -------
    bytes
        ``[command, node]`` (2 bytes), sent on COB-ID 0x000.
    """
    try:
        command = NmtCommand(command)
    except ValueError:
        raise ValueError(f'NMT command {show(command)} is not one of '
                         f'{[hex(c) for c in NmtCommand]}') from None
    return bytes([command, integer_in_range('NMT node id', node, 0, 127)])


def decode_nmt(data: bytes | bytearray | memoryview) -> tuple[NmtCommand, int]:
    """Decode an NMT frame into ``(command, node)``; node 0 means all nodes."""
    raw = _checked_length('NMT', data, 2)
    try:
        command = NmtCommand(raw[0])
    except ValueError:
        raise ProtocolError(f'unknown NMT command specifier 0x{raw[0]:02X}') from None
    if raw[1] > 127:
        raise ProtocolError(f'NMT node id {raw[1]} is outside [0, 127]')
    return command, raw[1]


def encode_heartbeat(state: NmtState | int) -> bytes:
    """Encode a heartbeat (or, with BOOTUP, the boot-up frame): one state byte."""
    try:
        return bytes([NmtState(state)])
    except ValueError:
        raise ValueError(f'NMT state {show(state)} is not one of '
                         f'{[hex(s) for s in NmtState]}') from None


def decode_heartbeat(data: bytes | bytearray | memoryview) -> NmtState:
    """Decode a heartbeat frame (1 byte).

    Bit 7 is reserved (0) in a heartbeat and in a boot-up frame; it is set only by the
    node-guarding toggle, which answers a remote request the bridge never sends. A byte
    with it set (e.g. 0x80) is refused, so that it can never be taken for a boot-up.
    """
    raw = _checked_length('heartbeat', data, 1)
    if raw[0] & 0x80:
        raise ProtocolError(f'heartbeat byte 0x{raw[0]:02X} has bit 7 set (node-guarding '
                            'toggle): not a heartbeat or boot-up')
    try:
        return NmtState(raw[0] & 0x7F)
    except ValueError:
        raise ProtocolError(f'unknown NMT state 0x{raw[0]:02X} in heartbeat') from None


# --------------------------------------------------------------------------------------
# EMCY
# --------------------------------------------------------------------------------------
EMCY_NO_ERROR = 0x0000
# EMCY_FOLLOWING_ERROR (0x8611) and EMCY_MOTOR_BLOCKED (0x7121) come from core.drive_signals.
EMCY_HEARTBEAT_ERROR = 0x8130
EMCY_RECOVERED_FROM_BUS_OFF = 0x8140

_EMCY_SPECIFIC = {
    EMCY_NO_ERROR: 'error reset / no error',
    0x1000: 'generic error',
    0x2310: 'continuous over-current',
    0x3210: 'DC link over-voltage',
    0x3220: 'DC link under-voltage',
    0x4310: 'excess drive temperature',
    0x5530: 'data storage (non-volatile memory) error',
    0x6100: 'internal software error',
    EMCY_MOTOR_BLOCKED: 'motor blocked',
    0x8110: 'CAN overrun (objects lost)',
    0x8120: 'CAN in error passive mode',
    EMCY_HEARTBEAT_ERROR: 'heartbeat/life guard error',
    EMCY_RECOVERED_FROM_BUS_OFF: 'recovered from bus-off',
    0x8210: 'PDO not processed due to length error',
    0x8220: 'PDO length exceeded',
    EMCY_FOLLOWING_ERROR: 'following error',
}

# Class by the top nibble; 0xFFxx and 0xF0xx are checked on the high byte first.
_EMCY_CLASS_BY_NIBBLE = {
    0x0: 'error reset / no error',
    0x1: 'generic error',
    0x2: 'current',
    0x3: 'voltage',
    0x4: 'temperature',
    0x5: 'device hardware',
    0x6: 'device software',
    0x7: 'additional modules',
    0x8: 'monitoring/communication',
    0x9: 'external error',
}


def describe_emcy_code(error_code: int) -> str:
    """Describe an EMCY error code: by name when known, otherwise by its class.

    Parameters
    ----------
    error_code : int
        CiA 301 / CiA 402 error code, 0..0xFFFF.

    Returns
    -------
    str
        E.g. ``'following error'`` or ``'temperature (0x4210)'``.
    """
    code = integer_in_range('EMCY error code', error_code, 0, UINT16_MAX)
    if code in _EMCY_SPECIFIC:
        return _EMCY_SPECIFIC[code]
    high = code >> 8
    if high == 0xFF:
        name = 'device specific'
    elif high == 0xF0:
        name = 'additional functions'
    elif high == 0x81:
        name = 'communication'
    elif high == 0x82:
        name = 'protocol error'
    else:
        name = _EMCY_CLASS_BY_NIBBLE.get(code >> 12, 'unknown class')
    return f'{name} (0x{code:04X})'


@dataclass(frozen=True)
class Emcy:
    """A decoded emergency frame.

    Attributes
    ----------
    error_code : int
        Error code (u16); 0x0000 signals that the error was reset.
    error_register : int
        Value of object 0x1001 (u8) at the time of the error.
    vendor : bytes
        The 5 manufacturer-specific bytes.
    description : str
        Human-readable meaning of ``error_code``.
    """

    error_code: int
    error_register: int
    vendor: bytes = b'\x00' * 5
    description: str = field(default='')


_EMCY_STRUCT = struct.Struct('<HB5s')


def encode_emcy(error_code: int, error_register: int, vendor: bytes = b'') -> bytes:
    """Encode an EMCY frame (8 bytes): code u16, error register u8, vendor bytes zero-padded.

    Raises
    ------
    ValueError
        If a field is out of range or ``vendor`` is longer than 5 bytes.
    """
    code = integer_in_range('EMCY error code', error_code, 0, UINT16_MAX)
    register = integer_in_range('EMCY error register', error_register, 0, UINT8_MAX)
    vendor = bytes(vendor)
    if len(vendor) > 5:
        raise ValueError(f'EMCY vendor data has {len(vendor)} bytes; at most 5 fit')
    return _EMCY_STRUCT.pack(code, register, vendor.ljust(5, b'\x00'))


def decode_emcy(data: bytes | bytearray | memoryview) -> Emcy:
    """Decode an EMCY frame; ProtocolError unless exactly 8 bytes."""
    code, register, vendor = _EMCY_STRUCT.unpack(_checked_length('EMCY', data, 8))
    return Emcy(code, register, vendor, describe_emcy_code(code))


# --------------------------------------------------------------------------------------
# SDO (expedited transfers only)
# --------------------------------------------------------------------------------------
SDO_ABORT_TOGGLE_BIT = 0x0503_0000
SDO_ABORT_TIMEOUT = 0x0504_0000
SDO_ABORT_COMMAND_SPECIFIER = 0x0504_0001
SDO_ABORT_UNSUPPORTED_ACCESS = 0x0601_0000
SDO_ABORT_WRITE_ONLY = 0x0601_0001
SDO_ABORT_READ_ONLY = 0x0601_0002
SDO_ABORT_OBJECT_DOES_NOT_EXIST = 0x0602_0000
SDO_ABORT_LENGTH_MISMATCH = 0x0607_0010
SDO_ABORT_SUBINDEX_DOES_NOT_EXIST = 0x0609_0011
SDO_ABORT_VALUE_RANGE = 0x0609_0030
SDO_ABORT_GENERAL = 0x0800_0000
SDO_ABORT_DEVICE_STATE = 0x0800_0022


class SdoKind(enum.Enum):
    """Kind of an expedited SDO frame."""

    UPLOAD_REQUEST = 'upload_request'        # client reads an object
    DOWNLOAD_REQUEST = 'download_request'    # client writes an object
    UPLOAD_RESPONSE = 'upload_response'      # server returns the value
    DOWNLOAD_RESPONSE = 'download_response'  # server confirms a write
    ABORT = 'abort'                          # either side aborts


@dataclass(frozen=True)
class SdoFrame:
    """A decoded expedited SDO frame.

    Attributes
    ----------
    kind : SdoKind
        What the frame is.
    index, subindex : int
        Object dictionary address.
    data : bytes
        1..4 value bytes (little-endian) for downloads requests and upload responses; when
        the frame does not indicate the size, all 4 bytes.
    abort_code : int or None
        The abort code of an ABORT frame.
    size_indicated : bool
        False for an expedited transfer without size indication (then ``data`` has all
        four bytes and the receiver uses the object's own size).
    """

    kind: SdoKind
    index: int
    subindex: int
    data: bytes = b''
    abort_code: int | None = None
    size_indicated: bool = True


_SDO_HEADER = struct.Struct('<BHB')


def _sdo(command: int, index: int, subindex: int, payload: bytes = b'') -> bytes:
    index = integer_in_range('SDO index', index, 0, UINT16_MAX)
    subindex = integer_in_range('SDO subindex', subindex, 0, UINT8_MAX)
    return _SDO_HEADER.pack(command, index, subindex) + payload.ljust(4, b'\x00')


def _expedited_payload(data: bytes) -> bytes:
    data = bytes(data)
    if not 1 <= len(data) <= 4:
        raise ValueError(f'expedited SDO data must have 1..4 bytes, got {len(data)}')
    return data


def encode_sdo_upload_request(index: int, subindex: int) -> bytes:
    """Encode an SDO initiate-upload request (read ``index:subindex``), 8 bytes."""
    return _sdo(0x40, index, subindex)


def encode_sdo_download_request(index: int, subindex: int, data: bytes) -> bytes:
    """Encode an expedited SDO download request (write 1..4 ``data`` bytes), 8 bytes."""
    payload = _expedited_payload(data)
    return _sdo(0x23 | ((4 - len(payload)) << 2), index, subindex, payload)


def encode_sdo_upload_response(index: int, subindex: int, data: bytes) -> bytes:
    """Encode an expedited SDO upload response carrying 1..4 ``data`` bytes, 8 bytes."""
    payload = _expedited_payload(data)
    return _sdo(0x43 | ((4 - len(payload)) << 2), index, subindex, payload)


def encode_sdo_download_response(index: int, subindex: int) -> bytes:
    """Encode an SDO initiate-download response (write confirmed), 8 bytes."""
    return _sdo(0x60, index, subindex)


def encode_sdo_abort(index: int, subindex: int, abort_code: int) -> bytes:
    """Encode an SDO abort transfer frame with a u32 ``abort_code``, 8 bytes."""
    code = integer_in_range('SDO abort code', abort_code, 0, UINT32_MAX)
    return _sdo(0x80, index, subindex, struct.pack('<I', code))


def _split_sdo(kind: str, data: bytes | bytearray | memoryview) -> tuple[int, int, int, bytes]:
    raw = _checked_length(kind, data, 8)
    command, index, subindex = _SDO_HEADER.unpack_from(raw)
    return command, index, subindex, raw[4:]


def _expedited_data(command: int, payload: bytes) -> bytes:
    if command & 0x02 == 0:
        raise ProtocolError(f'segmented SDO transfer (command 0x{command:02X}) is not supported')
    if command & 0x01:
        return payload[:4 - ((command >> 2) & 0x03)]
    return payload


def decode_sdo_request(data: bytes | bytearray | memoryview) -> SdoFrame:
    """Decode a client → server SDO frame (COB-ID 0x600 + node).

    Raises
    ------
    ProtocolError
        Wrong length, segmented or block transfer, or an unknown command specifier.
    """
    command, index, subindex, payload = _split_sdo('SDO request', data)
    specifier = command >> 5
    if command == 0x80:
        return SdoFrame(SdoKind.ABORT, index, subindex,
                        abort_code=struct.unpack('<I', payload)[0])
    if specifier == 2:  # initiate upload; the low bits are reserved and must be 0
        if command & 0x1F:
            raise ProtocolError(f'malformed SDO upload request command 0x{command:02X}')
        return SdoFrame(SdoKind.UPLOAD_REQUEST, index, subindex)
    if specifier == 1 and not command & 0x10:
        return SdoFrame(SdoKind.DOWNLOAD_REQUEST, index, subindex,
                        _expedited_data(command, payload), size_indicated=bool(command & 0x01))
    raise ProtocolError(f'unsupported SDO request command 0x{command:02X}')


def decode_sdo_response(data: bytes | bytearray | memoryview) -> SdoFrame:
    """Decode a server → client SDO frame (COB-ID 0x580 + node).

    Raises
    ------
    ProtocolError
        Wrong length, segmented or block transfer, or an unknown command specifier.
    """
    command, index, subindex, payload = _split_sdo('SDO response', data)
    specifier = command >> 5
    if command == 0x80:
        return SdoFrame(SdoKind.ABORT, index, subindex,
                        abort_code=struct.unpack('<I', payload)[0])
    if command == 0x60:
        return SdoFrame(SdoKind.DOWNLOAD_RESPONSE, index, subindex)
    if specifier == 2 and not command & 0x10:
        return SdoFrame(SdoKind.UPLOAD_RESPONSE, index, subindex,
                        _expedited_data(command, payload), size_indicated=bool(command & 0x01))
    raise ProtocolError(f'unsupported SDO response command 0x{command:02X}')


# --------------------------------------------------------------------------------------
# SDO: normal (segmented) transfers and more abort codes (CiA 301 7.2.4.3)
# --------------------------------------------------------------------------------------
SDO_ABORT_BLOCK_SIZE = 0x0504_0002
SDO_ABORT_PDO_NOT_MAPPABLE = 0x0604_0041
SDO_ABORT_PDO_LENGTH = 0x0604_0042
SDO_ABORT_PARAMETER_INCOMPATIBLE = 0x0604_0043
SDO_ABORT_LENGTH_TOO_HIGH = 0x0607_0012
SDO_ABORT_LENGTH_TOO_LOW = 0x0607_0013
SDO_ABORT_VALUE_TOO_HIGH = 0x0609_0031
SDO_ABORT_VALUE_TOO_LOW = 0x0609_0032
SDO_ABORT_MAX_LESS_THAN_MIN = 0x0609_0036
SDO_ABORT_STORE = 0x0800_0020
SDO_ABORT_LOCAL_CONTROL = 0x0800_0021

#: EMCY "PDO not processed due to length error" (CiA 301).
EMCY_PDO_LENGTH = 0x8210

_SDO_TOGGLE = 0x10


@dataclass(frozen=True)
class SdoSegment:
    """One segment of a normal (segmented) SDO transfer.

    Attributes
    ----------
    toggle : int
        The toggle bit, 0 or 1 (alternates from 0 with each segment).
    data : bytes
        0..7 data bytes.
    last : bool
        True on the last segment (bit ``c``: no more segments).
    """

    toggle: int
    data: bytes
    last: bool


def sdo_command_specifier(data: bytes | bytearray | memoryview) -> int:
    """Command specifier (bits 5-7 of byte 0) of an 8-byte SDO frame.

    Raises
    ------
    ProtocolError
        If ``data`` is not 8 bytes long.
    """
    return _checked_length('SDO', data, 8)[0] >> 5


def encode_sdo_segmented_download_request(index: int, subindex: int, size: int) -> bytes:
    """Initiate a segmented download of ``size`` bytes (size indicated), 8 bytes."""
    return _sdo(0x21, index, subindex, struct.pack('<I', integer_in_range(
        'SDO size', size, 0, UINT32_MAX)))


def _segment(command: int, toggle: int, data: bytes, last: bool) -> bytes:
    data = bytes(data)
    if len(data) > 7:
        raise ValueError(f'SDO segment data must have 0..7 bytes, got {len(data)}')
    toggle = integer_in_range('SDO toggle bit', toggle, 0, 1)
    return bytes([command | (toggle << 4) | ((7 - len(data)) << 1) | int(bool(last))]) + \
        data.ljust(7, b'\x00')


def encode_sdo_download_segment(toggle: int, data: bytes, last: bool) -> bytes:
    """A download segment (client → server) with 0..7 ``data`` bytes, 8 bytes."""
    return _segment(0x00, toggle, data, last)


def encode_sdo_download_segment_response(toggle: int) -> bytes:
    """The server's confirmation of a download segment, 8 bytes."""
    return bytes([0x20 | (integer_in_range('SDO toggle bit', toggle, 0, 1) << 4)]) + bytes(7)


def encode_sdo_segmented_upload_response(index: int, subindex: int, size: int) -> bytes:
    """The server's initiate-upload response of a segmented upload of ``size`` bytes."""
    return _sdo(0x41, index, subindex, struct.pack('<I', integer_in_range(
        'SDO size', size, 0, UINT32_MAX)))


def encode_sdo_upload_segment_request(toggle: int) -> bytes:
    """The client's request for the next upload segment, 8 bytes."""
    return bytes([0x60 | (integer_in_range('SDO toggle bit', toggle, 0, 1) << 4)]) + bytes(7)


def encode_sdo_upload_segment(toggle: int, data: bytes, last: bool) -> bytes:
    """An upload segment (server → client) with 0..7 ``data`` bytes, 8 bytes."""
    return _segment(0x00, toggle, data, last)


def decode_sdo_segment(data: bytes | bytearray | memoryview) -> SdoSegment:
    """Decode a download segment (client → server) or an upload segment (server → client).

    Both have command specifier 0: toggle bit 4, unused bytes ``n`` in bits 1-3, ``c``
    in bit 0.

    Raises
    ------
    ProtocolError
        Not 8 bytes, or not a segment (command specifier != 0).
    """
    raw = _checked_length('SDO segment', data, 8)
    command = raw[0]
    if command >> 5 != 0:
        raise ProtocolError(f'SDO command 0x{command:02X} is not a segment')
    unused = (command >> 1) & 0x07
    return SdoSegment((command & _SDO_TOGGLE) >> 4, raw[1:8 - unused], bool(command & 0x01))


# --------------------------------------------------------------------------------------
# CiA 402 state machine
# --------------------------------------------------------------------------------------
MODE_CYCLIC_SYNCHRONOUS_POSITION = 8

CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_DISABLE_OPERATION = 0x07
CW_ENABLE_OPERATION = 0x0F
CW_FAULT_RESET_BIT = 0x80
# CW_HALT_BIT (bit 8) comes from core.drive_signals.

SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5            # 1 = quick stop NOT active
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_DRIVE_FOLLOWS_TARGET = 1 << 12  # CSP: drive follows the target position
# SW_FOLLOWING_ERROR (bit 13, CSP: following error) comes from core.drive_signals.


class Cia402State(enum.Enum):
    """States of the CiA 402 power drive state machine."""

    NOT_READY_TO_SWITCH_ON = 'not_ready_to_switch_on'
    SWITCH_ON_DISABLED = 'switch_on_disabled'
    READY_TO_SWITCH_ON = 'ready_to_switch_on'
    SWITCHED_ON = 'switched_on'
    OPERATION_ENABLED = 'operation_enabled'
    QUICK_STOP_ACTIVE = 'quick_stop_active'
    FAULT_REACTION_ACTIVE = 'fault_reaction_active'
    FAULT = 'fault'


# (mask, value, state) in the order of CiA 402 table "statusword bits 0-3, 5, 6".
_STATUSWORD_PATTERNS = (
    (0x4F, 0x00, Cia402State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, Cia402State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, Cia402State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, Cia402State.SWITCHED_ON),
    (0x6F, 0x27, Cia402State.OPERATION_ENABLED),
    (0x6F, 0x07, Cia402State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, Cia402State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, Cia402State.FAULT),
)

_STATE_BITS = {state: value for _, value, state in _STATUSWORD_PATTERNS}


def state_from_statusword(statusword: int) -> Cia402State:
    """Decode the CiA 402 state from a statusword (masks 0x4F / 0x6F).

    Raises
    ------
    ProtocolError
        If the state bits match no state (e.g. 0x0001), or the word is not a u16.
    """
    try:
        sw = integer_in_range('statusword', statusword, 0, UINT16_MAX)
    except ValueError as error:
        raise ProtocolError(str(error)) from None
    for mask, value, state in _STATUSWORD_PATTERNS:
        if sw & mask == value:
            return state
    raise ProtocolError(f'statusword 0x{sw:04X} encodes no CiA 402 state')


def statusword_for_state(state: Cia402State, *, target_reached: bool = False,
                         following_error: bool = False,
                         drive_follows_target: bool | None = None,
                         internal_limit: bool = False, warning: bool = False,
                         remote: bool = True, voltage_enabled: bool = True) -> int:
    """Build a statusword for ``state`` and the given flags (what a drive reports).

    Parameters
    ----------
    state : Cia402State
        Sets bits 0-3, 5 and 6.
    target_reached : bool
        Bit 10 (the actual position is within the position window of the target).
    following_error : bool
        Bit 13 in CSP mode.
    drive_follows_target : bool or None
        Bit 12 in CSP mode; None (default) sets it exactly in OPERATION_ENABLED.
    internal_limit : bool
        Bit 11.
    warning : bool
        Bit 7.
    remote : bool
        Bit 9 (the drive is controlled over the bus).
    voltage_enabled : bool
        Bit 4 (mains voltage present).

    Returns
    -------
    int
        The statusword (u16).
    """
    try:
        sw = _STATE_BITS[state]
    except KeyError:
        raise ValueError(f'state {show(state)} is not a Cia402State') from None
    if drive_follows_target is None:
        drive_follows_target = state is Cia402State.OPERATION_ENABLED
    for flag, bit in ((target_reached, SW_TARGET_REACHED), (following_error, SW_FOLLOWING_ERROR),
                      (drive_follows_target, SW_DRIVE_FOLLOWS_TARGET),
                      (internal_limit, SW_INTERNAL_LIMIT), (warning, SW_WARNING),
                      (remote, SW_REMOTE), (voltage_enabled, SW_VOLTAGE_ENABLED)):
        if flag:
            sw |= bit
    return sw


class Cia402Command(enum.Enum):
    """Device control commands encoded in controlword bits 0-3 and 7.

    ``SWITCH_ON`` and ``DISABLE_OPERATION`` share the code 0xxx 0111; ``ENABLE_OPERATION``
    is also "switch on + enable operation" (0xxx 1111).
    """

    DISABLE_VOLTAGE = 'disable_voltage'
    QUICK_STOP = 'quick_stop'
    SHUTDOWN = 'shutdown'
    SWITCH_ON = 'switch_on'
    DISABLE_OPERATION = 'switch_on'  # alias: same bit pattern
    ENABLE_OPERATION = 'enable_operation'
    FAULT_RESET = 'fault_reset'


def command_from_controlword(controlword: int) -> Cia402Command:
    """Decode the device control command of a controlword.

    Bit 7 set decodes as FAULT_RESET: the CiA 402 command table defines every other
    command with bit 7 = 0. Whether a reset actually happens depends on a 0→1 edge (see
    :func:`next_state`). Bits 4-6, 8 (halt) and above are mode-specific and ignored here.

    Raises
    ------
    ValueError
        If ``controlword`` is not a u16.
    """
    cw = integer_in_range('controlword', controlword, 0, UINT16_MAX)
    if cw & CW_FAULT_RESET_BIT:
        return Cia402Command.FAULT_RESET
    if not cw & 0x02:
        return Cia402Command.DISABLE_VOLTAGE
    if not cw & 0x04:
        return Cia402Command.QUICK_STOP
    if not cw & 0x01:
        return Cia402Command.SHUTDOWN
    if not cw & 0x08:
        return Cia402Command.SWITCH_ON
    return Cia402Command.ENABLE_OPERATION


def is_fault_reset_edge(controlword: int, previous_controlword: int) -> bool:
    """True if bit 7 rises from ``previous_controlword`` to ``controlword``."""
    return bool(controlword & CW_FAULT_RESET_BIT) and not previous_controlword & CW_FAULT_RESET_BIT


_S = Cia402State
_C = Cia402Command

# Command-driven transitions (CiA 402 numbering in comments). The internal transitions
# 0, 1 (power-up), 13 (fault), 14 (fault reaction complete) and the automatic end of a
# quick stop belong to the drive, not to the controlword, and are not in this table.
_TRANSITIONS: dict[tuple[Cia402State, Cia402Command], Cia402State] = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,            # 2
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,                  # 3
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,     # 3 + 4
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,            # 4
    (_S.OPERATION_ENABLED, _C.DISABLE_OPERATION): _S.SWITCHED_ON,           # 5
    (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,                   # 6
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,     # 7
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,          # 7
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,             # 8
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,      # 9
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,            # 10
    (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,                 # 10
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,            # 11
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,      # 12
    (_S.QUICK_STOP_ACTIVE, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,      # 16
}


def next_state(state: Cia402State, controlword: int, previous_controlword: int) -> Cia402State:
    """Apply one controlword to the CiA 402 state machine.

    Implements the command-driven transitions 2-12, 15 and 16. Transition 15 (FAULT →
    SWITCH_ON_DISABLED) needs a 0→1 edge of bit 7 between ``previous_controlword`` and
    ``controlword``; nothing else leaves FAULT. A command that is not legal in ``state``
    (e.g. SWITCH_ON from SWITCH_ON_DISABLED, or anything with bit 7 set outside FAULT)
    leaves the state unchanged. NOT_READY_TO_SWITCH_ON and FAULT_REACTION_ACTIVE ignore
    the controlword; the drive leaves them by itself (transitions 1 and 14), as it enters
    FAULT_REACTION_ACTIVE by itself (13). Transition 16 (quick stop → operation enabled)
    corresponds to quick stop option codes 5-8.

    Parameters
    ----------
    state : Cia402State
        Current state.
    controlword : int
        Controlword received now (u16).
    previous_controlword : int
        Controlword received before (u16), for edge detection.

    Returns
    -------
    Cia402State
        The state after the command.
    """
    if not isinstance(state, Cia402State):
        raise ValueError(f'state {show(state)} is not a Cia402State')
    command = command_from_controlword(controlword)
    previous = integer_in_range('previous_controlword', previous_controlword, 0, UINT16_MAX)
    if state is _S.FAULT:
        if is_fault_reset_edge(controlword, previous):
            return _S.SWITCH_ON_DISABLED                                    # 15
        return state
    return _TRANSITIONS.get((state, command), state)


_WALKABLE_TARGETS = (_S.SWITCH_ON_DISABLED, _S.READY_TO_SWITCH_ON, _S.SWITCHED_ON,
                     _S.OPERATION_ENABLED)
_RANK = {s: i for i, s in enumerate(_WALKABLE_TARGETS)}
_HOLD_CONTROLWORD = {
    _S.SWITCH_ON_DISABLED: CW_DISABLE_VOLTAGE,
    _S.READY_TO_SWITCH_ON: CW_SHUTDOWN,
    _S.SWITCHED_ON: CW_SWITCH_ON,
    _S.OPERATION_ENABLED: CW_ENABLE_OPERATION,
}
_STEP_UP_CONTROLWORD = {
    _S.SWITCH_ON_DISABLED: CW_SHUTDOWN,        # 2
    _S.READY_TO_SWITCH_ON: CW_SWITCH_ON,       # 3 (one step at a time, not 3 + 4)
    _S.SWITCHED_ON: CW_ENABLE_OPERATION,       # 4
}


def controlword_toward(state: Cia402State,
                       target: Cia402State = Cia402State.OPERATION_ENABLED, *,
                       previous_controlword: int = 0) -> int:
    """Controlword the master sends next to walk a drive from ``state`` toward ``target``.

    Call it once per cycle with the state just reported; it returns one step at a time
    (2, 3, 4 upward; the direct command downward) and the holding command once there.

    - FAULT: returns ``CW_FAULT_RESET_BIT`` (0x80) if ``previous_controlword`` had bit 7
      clear, so that this frame makes the 0→1 edge; if bit 7 was already set (a reset that
      did not take yet), returns ``CW_DISABLE_VOLTAGE`` (0x00) so the next call can make a
      fresh edge. The caller therefore only has to pass back what it sent last.
    - QUICK_STOP_ACTIVE: returns ``CW_DISABLE_VOLTAGE`` (transition 12), never transition
      16: re-enabling from a quick stop must go through the normal enable sequence.
    - NOT_READY_TO_SWITCH_ON and FAULT_REACTION_ACTIVE: ``CW_DISABLE_VOLTAGE`` (wait).

    Parameters
    ----------
    state : Cia402State
        State the drive reports now.
    target : Cia402State
        SWITCH_ON_DISABLED, READY_TO_SWITCH_ON, SWITCHED_ON or OPERATION_ENABLED.
    previous_controlword : int
        The controlword sent last (u16).

    Returns
    -------
    int
        Controlword (bits 0-3 and 7 only; the caller ORs in halt or mode bits).
    """
    if target not in _RANK:
        raise ValueError(f'target state {show(target)} is not one of '
                         f'{[s.name for s in _WALKABLE_TARGETS]}')
    previous = integer_in_range('previous_controlword', previous_controlword, 0, UINT16_MAX)
    if state is _S.FAULT:
        return CW_DISABLE_VOLTAGE if previous & CW_FAULT_RESET_BIT else CW_FAULT_RESET_BIT
    if state not in _RANK:
        if not isinstance(state, Cia402State):
            raise ValueError(f'state {show(state)} is not a Cia402State')
        return CW_DISABLE_VOLTAGE
    if _RANK[state] < _RANK[target]:
        return _STEP_UP_CONTROLWORD[state]
    return _HOLD_CONTROLWORD[target]


# --------------------------------------------------------------------------------------
# Units
# --------------------------------------------------------------------------------------
_TAU = 2.0 * math.pi


@dataclass(frozen=True)
class MotorUnits:
    """Conversion between a drive's encoder counts and the base angle θ_i (radians).

    ``θ = zero_offset + direction · 2π · counts / (counts_per_rev · gear_ratio)``

    Attributes
    ----------
    counts_per_rev : int
        Encoder counts per motor revolution (> 0).
    gear_ratio : float
        Motor revolutions per joint revolution (> 0).
    direction : int
        +1 if counts increase with θ, -1 if they decrease.
    zero_offset : float
        θ at count 0, in radians.
    """

    counts_per_rev: int
    gear_ratio: float = 1.0
    direction: int = 1
    zero_offset: float = 0.0

    def __post_init__(self) -> None:
        integer_in_range('counts_per_rev', self.counts_per_rev, 1, INT32_MAX)
        positive('gear_ratio', self.gear_ratio)
        if isinstance(self.direction, bool) or self.direction not in (1, -1):
            raise ValueError(f'direction = {show(self.direction)} must be +1 or -1')
        finite('zero_offset', self.zero_offset)

    @property
    def counts_per_radian(self) -> float:
        """Signed counts per radian of θ (negative when ``direction`` is -1)."""
        return self.direction * self.counts_per_rev * self.gear_ratio / _TAU

    @property
    def radians_per_count(self) -> float:
        """Size of one count in radians of θ (positive)."""
        return _TAU / (self.counts_per_rev * self.gear_ratio)

    @overload
    def counts_from_angle(self, theta_rad: float) -> int: ...

    @overload
    def counts_from_angle(self, theta_rad: npt.ArrayLike) -> np.ndarray: ...

    def counts_from_angle(self, theta_rad):
        """Encoder counts for θ, rounded to the nearest count.

        Parameters
        ----------
        theta_rad : float or array_like, shape (...)
            Base angle θ_i, radians.

        Returns
        -------
        int or numpy.ndarray of int64, shape (...)
            Counts; a Python int for a scalar input.

        Raises
        ------
        ValueError
            If θ is not finite or the counts do not fit in an i32.
        """
        return self._to_i32('theta_rad', theta_rad,
                            lambda t: (t - self.zero_offset) * self.counts_per_radian)

    def angle_from_counts(self, counts):
        """θ (radians) for encoder counts.

        Parameters
        ----------
        counts : int or array_like of int, shape (...)

        Returns
        -------
        float or numpy.ndarray of float64, shape (...)
        """
        if isinstance(counts, int):  # fast path: called per frame and per motor
            return self.zero_offset + counts / self.counts_per_radian
        values = np.asarray(counts, dtype=np.float64)
        theta = self.zero_offset + values / self.counts_per_radian
        return float(theta) if theta.ndim == 0 else theta

    def velocity_counts_from_rad_s(self, omega_rad_s):
        """Velocity in counts per second for dθ/dt in rad/s, rounded to the nearest count/s.

        Parameters
        ----------
        omega_rad_s : float or array_like, shape (...)

        Returns
        -------
        int or numpy.ndarray of int64, shape (...)
        """
        return self._to_i32('omega_rad_s', omega_rad_s, lambda w: w * self.counts_per_radian)

    def rad_s_from_velocity_counts(self, velocity_counts):
        """dθ/dt in rad/s for a velocity in counts per second.

        Parameters
        ----------
        velocity_counts : int or array_like of int, shape (...)

        Returns
        -------
        float or numpy.ndarray of float64, shape (...)
        """
        if isinstance(velocity_counts, int):
            return velocity_counts / self.counts_per_radian
        values = np.asarray(velocity_counts, dtype=np.float64)
        omega = values / self.counts_per_radian
        return float(omega) if omega.ndim == 0 else omega

    @staticmethod
    def _to_i32(name: str, value, transform):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            # Scalar fast path, same rounding as numpy.rint (half to even).
            if not math.isfinite(value):
                raise ValueError(f'{name} = {show(value)} is not finite')
            counts = round(transform(float(value)))
            if not INT32_MIN <= counts <= INT32_MAX:
                raise ValueError(f'{name} = {show(value)} gives counts outside the i32 range')
            return counts
        try:
            values = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f'{name} = {show(value)} is not a number or array of numbers') from None
        if not np.all(np.isfinite(values)):
            raise ValueError(f'{name} = {show(value)} is not finite')
        counts = np.rint(transform(values))
        if np.any(counts < INT32_MIN) or np.any(counts > INT32_MAX):
            raise ValueError(f'{name} = {show(value)} gives counts outside the i32 range')
        counts = counts.astype(np.int64)
        return int(counts) if counts.ndim == 0 else counts
