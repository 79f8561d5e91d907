"""A simulated CANopen CiA 402 servo drive with a real object dictionary, and its motor.

Pure logic, no bus and no ROS: :class:`SimulatedDrive` consumes frames
(:meth:`~SimulatedDrive.on_frame`, :meth:`~SimulatedDrive.on_sync`) and the passage of
time (:meth:`~SimulatedDrive.poll`) and returns the frames the drive sends, as
``(cob_id, data)`` pairs. Time is an explicit ``now`` in seconds (any monotonic clock),
so every behaviour is deterministic and testable without threads.

Object dictionary
-----------------
Every object of the drive's dictionary (a ``canopen`` ObjectDictionary, by default the
built-in one of :mod:`canfield_ros.fieldbus.drive_description`, or one read from an EDS/DCF with
:func:`~canfield_ros.fieldbus.drive_description.load_object_dictionary`) exists with its data
type, access, limits and PDO mappability, and starts at its factory default
(:func:`~canfield_ros.fieldbus.drive_description.defaults`). The factory defaults of the built-in
drive are deliberately not what the bridge needs, so nothing works unless the bridge's
boot wrote it: mode of operation 1 (profile position, which this model does not simulate:
the motor brakes to rest and holds), TPDOs asynchronous with no event timer (silent),
producer heartbeat 0 (off), consumer heartbeat 0 (not monitored).

SDO server (CiA 301), in PRE-OPERATIONAL and OPERATIONAL: expedited and normal
(segmented) upload and download; block transfers are refused. Abort codes:

==========================================================  ============
object does not exist                                       0x06020000
sub-index does not exist                                    0x06090011
write to a ro/const object                                  0x06010002
read of a wo object                                         0x06010001
number written with the wrong length                        0x06070010
string/domain longer than announced or than 255 bytes       0x06070012
segmented download shorter than announced                   0x06070013
value above the object's maximum / below its minimum        0x06090031 / 0x06090032
value not allowed (0x6060 not 1/6/8, 0x6098 not 19/35/37,   0x06090030
COB-ID changed while the PDO is valid, 29-bit COB-ID, a
restricted CAN-ID (CiA 301) for a valid PDO,
transmission type 241..253, 0x1016 node id > 127)
two 0x1016 entries for the same node                        0x06040043
PDO entry: object missing, not mappable (in this            0x06040041
direction) or its length not the object's
PDO mapping of more than 64 bits                            0x06040042
mapping, transmission type or inhibit time written while    0x08000022
the PDO is valid (COB-ID bit 31 clear), or a mapping entry
written while its sub-index 0 is not 0
toggle bit not alternated                                   0x05030000
unknown or block command, segment without a transfer        0x05040001
==========================================================  ============

PDOs (OPERATIONAL only), as the dictionary says at the time: TPDO ``n`` on the COB-ID of
0x1800+n-1 sub 1 (bit 31 set: off), transmission type sub 2 = 1..240: every n-th SYNC,
0: at a SYNC when its data changed, 254/255: by the event timer (sub 5, ms; 0 = never);
data packed from the mapping 0x1A00+n-1 with fresh feedback values. RPDO ``n`` received
on the COB-ID of 0x1400+n-1 sub 1 if valid, decoded per 0x1600+n-1; transmission types
0..240 take effect at the next SYNC (before that SYNC's TPDOs are sampled), 254/255 at
once; a frame of the wrong length is ignored and answered with EMCY 0x8210. A remap
over SDO changes what the drive sends and accepts at once.

NMT: boots into PRE-OPERATIONAL (boot-up frame 0x700+id ``[0x00]``); START, STOP,
PRE-OPERATIONAL; RESET_COMMUNICATION resets 0x1000-0x1FFF to the factory defaults (boot-up
frame, PRE-OPERATIONAL, the CiA 402 state is kept); RESET_NODE and a power cycle reset every
object (CiA 402 state SWITCH_ON_DISABLED, position kept).

Behaviour in the CiA 402 states
-------------------------------
- Heartbeat producer every 0x1017 ms. Heartbeat consumer (0x1016 sub n = node << 16 |
  time in ms, 0 = not monitored): monitoring of a node starts with its first heartbeat; a
  gap longer than the time sends EMCY 0x8130 and faults the drive (fault reaction:
  decelerate to rest, then FAULT, holding position). The NMT state is kept.
- Cyclic synchronous position (0x6060 = 8): the motor follows target position 0x607A,
  clamped to the software position limits 0x607D (when min < max; statusword bit 11
  while clamped), with linear interpolation: a new target received at time t0 (at a
  SYNC, for a synchronous RPDO) moves the position demand (0x6062) linearly from its
  value at t0 to the target over the interpolation time period 0x60C2 (value·10^index s),
  then holds it. Velocity offset 0x60B1 (counts/s) is the feed-forward of the position
  loop, for the segment it came with: 2.5 interpolation periods after the last target
  without a new one (the master stopped) it no longer applies, and the motor holds the
  demand. Following error: in OPERATION_ENABLED, |demand − actual| beyond 0x6065
  for longer than 0x6066 ms sets statusword bit 13, sends EMCY 0x8611 and faults
  (0x6065 = 0xFFFFFFFF: off). After the simulator process was not scheduled (an update
  gap over 30 ms), the gap it leaves while the queued targets come in (for at most 1 s,
  until the motor is back within the window) is no following error: a real drive had
  each target in time. Holding position (below) and a mode change set the demand
  to the target and the velocity offset to 0.
- Homing (0x6060 = 6): in OPERATION_ENABLED a rising edge of controlword bit 4 starts the
  method of 0x6098 (a falling edge or halt interrupts it). 35 and 37: the current position
  becomes the home position at once (position actual := home offset 0x607C). 19: home
  switch, active while θ is above the switch angle (vendor object 0x2002, µrad; the
  ``home_switch_angle`` argument sets its factory default): the motor moves in +θ at speed
  0x6099 sub 1 (counts/s, acceleration 0x609A counts/s²) until the switch becomes active
  (in −θ until it becomes inactive if it starts active), the position at the switch edge
  becomes the home offset, and the motor stops. Statusword: bits 10 and 12 clear while
  homing; bit 10 target reached (at rest), bit 12 homing attained, bit 13 homing error
  (speed or acceleration 0, unknown method, no switch edge within one turn).
- Profile position (0x6060 = 1) is not simulated: the motor brakes to rest and holds.
- Entering OPERATION_ENABLED, and at the end of a fault reaction or quick stop, the drive
  takes its actual position as target (a target received with the enabling controlword
  wins), and a fault discards synchronous RPDO data not yet applied: the drive never
  moves toward a target received before a fault.
- Quick stop (option code 2): decelerate at the maximum acceleration, then
  SWITCH_ON_DISABLED. Halt (controlword bit 8): decelerate and hold while set. Outside
  OPERATION_ENABLED the motor brakes to rest and holds.

Encoders: absolute (default), position actual = ``units.counts_from_angle(θ)`` until a
homing moves the reference; incremental (``incremental_encoder=True``): position actual is
0 at power-up (and after a reset node) wherever the motor is, until homed.

Motor model, in θ (radians of the base angle, see :class:`~canfield_ros.fieldbus.canopen_protocol.
MotorUnits`): each sub-step of at most 1 ms, the desired velocity is the velocity offset
plus the first-order-lag correction ``(demand − θ)/τ`` (demand at the start of the
sub-step), the correction limited to the velocity from which the maximum deceleration
still stops at the demand, the sum to the maximum velocity; the velocity moves toward it
by at most ``a_max·dt``. Torque (per mille of rated torque) is
``1000·a/a_max + torque_per_rad·(demand − θ)``, saturated at 0x6072.

Fault injection: blockages, transmitter loss, power loss, EMCY, encoder noise, and for SDO:
:meth:`~SimulatedDrive.inject_sdo_abort` (answer every access to an object with an abort
code), :meth:`~SimulatedDrive.inject_sdo_silence` (never answer for an object, or at all),
:meth:`~SimulatedDrive.override_identity` (another vendor id / product code / revision in
0x1018). SDO faults and identity overrides survive resets; they model the device.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from canopen import objectdictionary as cod
from canopen.objectdictionary import datatypes as dt

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.core import validation
from canfield_ros.fieldbus.canopen_protocol import Cia402State, MotorUnits, NmtCommand, NmtState

__all__ = ['Frame', 'MotorModelParameters', 'SimulatedDrive', 'BlockageMode',
           'DEVICE_TYPE_SERVO', 'SUPPORTED_MODES', 'MAX_STRING_BYTES', 'SdoWriteError']

DEVICE_TYPE_SERVO = 0x0002_0192    # CiA 402 (0x192), servo drive
#: Modes of operation the simulated drive accepts in 0x6060: profile position (held, not
#: simulated), homing, cyclic synchronous position.
SUPPORTED_MODES = (dd.MODE_PROFILE_POSITION, dd.MODE_HOMING,
                   cp.MODE_CYCLIC_SYNCHRONOUS_POSITION)
#: Longest string or domain value an SDO download may write.
MAX_STRING_BYTES = 255
_FOLLOWING_ERROR_MONITOR_OFF = 0xFFFF_FFFF
_MAX_SUBSTEP = 1e-3                # s
_MAX_CATCH_UP = 2.0                # s of motion integrated at most per update
_STARVED_SECONDS = 0.03            # an update gap this long: the simulator was not scheduled
_RESYNC_SECONDS = 1.0             # after a starved catch-up: longest time to get back in step
_SEGMENT_SLACK = 2.5               # the velocity offset lasts this many interpolation periods
_COB_ID_INVALID = 0x8000_0000
_COB_ID_EXTENDED = 0x2000_0000
_CW_HOMING_START = 0x10
_RPDO_COMM, _RPDO_MAP, _TPDO_COMM, _TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
_PDO_BLOCK = 0x200                 # 512 PDOs of each kind (CiA 301 index ranges)
_RPDO_ACCESS = frozenset({'rw', 'wo', 'rww'})
_TPDO_ACCESS = frozenset({'ro', 'rw', 'rwr', 'const'})
_WRITABLE = frozenset({'rw', 'wo', 'rww', 'rwr'})
_READABLE = frozenset({'ro', 'rw', 'rwr', 'rww', 'const'})
_MICRO = 1e-6

_RESTING_STATES = frozenset({Cia402State.NOT_READY_TO_SWITCH_ON, Cia402State.SWITCH_ON_DISABLED,
                             Cia402State.READY_TO_SWITCH_ON, Cia402State.SWITCHED_ON,
                             Cia402State.FAULT})


class Frame(NamedTuple):
    """A CAN frame to send: 11-bit arbitration id and data bytes."""

    cob_id: int
    data: bytes


class BlockageMode:
    """Values of ``SimulatedDrive.blockage_mode``."""

    NONE = 0
    REPORTED = 1
    SILENT = 2


class SdoWriteError(ValueError):
    """A write of :meth:`SimulatedDrive.write_object` was refused: the SDO abort it gets.

    Attributes
    ----------
    abort_code : int
        The CiA 301 abort code an SDO download would get.
    """

    def __init__(self, index: int, subindex: int, value: object, abort_code: int) -> None:
        self.abort_code = abort_code
        super().__init__(f'write of {value!r} to {dd.format_address(index, subindex)} refused: '
                         f'SDO abort 0x{abort_code:08X} ({dd.describe_sdo_abort(abort_code)})')


@dataclass(frozen=True)
class MotorModelParameters:
    """Motor and drive-control model of one axis, in units of θ.

    Attributes
    ----------
    max_velocity : float
        Velocity limit, rad/s (> 0).
    max_acceleration : float
        Acceleration and deceleration limit, rad/s² (> 0).
    lag_time_constant : float
        Time constant of the first-order tracking lag, s (≥ 0).
    torque_per_rad : float
        Torque per radian of tracking error, per mille of rated torque per rad (≥ 0).
    max_torque_permille : int
        Torque saturation (object 0x6072), per mille of rated torque, 1..32767.
    """

    max_velocity: float = 3.0
    max_acceleration: float = 20.0
    lag_time_constant: float = 0.02
    torque_per_rad: float = 20000.0
    max_torque_permille: int = 2000

    def __post_init__(self) -> None:
        for name in ('max_velocity', 'max_acceleration'):
            validation.positive(name, getattr(self, name))
        for name in ('lag_time_constant', 'torque_per_rad'):
            validation.non_negative(name, getattr(self, name))
        validation.integer_in_range('max_torque_permille', self.max_torque_permille, 1,
                                    cp.INT16_MAX)


def _error_register_bits(code: int) -> int:
    """Error register 0x1001 bits for an EMCY code (bit 0 generic always)."""
    bits = 0x01
    high = code >> 8
    if 0x20 <= high < 0x30:
        bits |= 0x02        # current
    elif 0x30 <= high < 0x40:
        bits |= 0x04        # voltage
    elif 0x40 <= high < 0x50:
        bits |= 0x08        # temperature
    elif high in (0x81, 0x82):
        bits |= 0x10        # communication
    elif 0x86 <= high < 0x90 or 0x70 <= high < 0x80:
        bits |= 0x20        # device profile specific (position control, motor)
    elif high == 0xFF:
        bits |= 0x80        # manufacturer specific
    return bits


#: CAN-IDs a PDO may not use (CiA 301 restricted CAN-IDs: NMT, TIME, SDO, NMT error
#: control, LSS).
_RESTRICTED_COB_IDS = ((0x000, 0x07F), (0x101, 0x180), (0x581, 0x5FF), (0x601, 0x67F),
                       (0x6E0, 0x6FF), (0x701, 0x77F), (0x780, 0x7FF))


def _restricted_cob_id(cob_id: int) -> bool:
    return any(low <= cob_id <= high for low, high in _RESTRICTED_COB_IDS)


def _is_number(var: cod.ODVariable) -> bool:
    return var.data_type in cod.ODVariable.STRUCT_TYPES


def _number_format(var: cod.ODVariable) -> struct.Struct:
    """The struct of a numeric variable; KeyError for any other (as STRUCT_TYPES raises)."""
    if var.data_type is None:
        raise KeyError(var.data_type)
    return cod.ODVariable.STRUCT_TYPES[var.data_type]


def _size(var: cod.ODVariable) -> int:
    return _number_format(var).size


def _encode(var: cod.ODVariable, value: Any) -> bytes:
    if _is_number(var):
        return _number_format(var).pack(value)
    return var.encode_raw(value)


@dataclass
class _Pdo:
    """One PDO as the dictionary configures it now."""

    direction: str                       # 'rpdo' or 'tpdo'
    number: int                          # 1-based
    cob_id: int | None                   # None: not valid (COB-ID bit 31 set)
    transmission: int
    event_timer: float                   # s, 0 = none
    entries: tuple[tuple[int, int], ...]
    length: int                          # bytes
    sync_count: int = 0
    next_event: float = math.inf
    last_data: bytes | None = None

    @property
    def synchronous(self) -> bool:
        return self.transmission <= 240


@dataclass
class _SdoTransfer:
    """A normal (segmented) SDO transfer in progress."""

    upload: bool
    index: int
    subindex: int
    data: bytearray = field(default_factory=bytearray)
    size: int | None = None
    toggle: int = 0
    offset: int = 0


class SimulatedDrive:
    """One simulated CiA 402 drive with its object dictionary and motor.

    Not thread-safe: the owner serialises calls.

    Parameters
    ----------
    node_id : int
        CANopen node id, 1..127.
    units : MotorUnits
        Counts ↔ θ conversion of this motor.
    model : MotorModelParameters
        Motor model (its ``max_torque_permille`` is the factory default of 0x6072).
    od : canopen.objectdictionary.ObjectDictionary or None
        The drive's object dictionary, read for this node id (see
        :func:`~canfield_ros.fieldbus.drive_description.load_object_dictionary`); None: the built-in
        simulated drive. Relative COB-IDs read without a node id (``$NODEID+0x180`` as
        0x180) get ``node_id`` added.
    initial_angle : float
        True θ at power-up, rad.
    now : float
        Time of power-up, s.
    seed : int
        Seed of the encoder noise generator.
    incremental_encoder : bool
        False (default): absolute encoder, position actual is ``units.counts_from_angle(θ)``
        from power-up. True: position actual is 0 at power-up, until a homing.
    home_switch_angle : float or None
        θ above which the home switch of homing method 19 is active, rad; the factory
        default of vendor object 0x2002 (µrad). None: the dictionary's default.

    Attributes
    ----------
    object_dictionary : canopen.objectdictionary.ObjectDictionary
        The dictionary the drive was built from (types, access, limits, defaults).
    state : Cia402State
        CiA 402 state.
    nmt_state : NmtState
        NMT state.
    rx_errors : int
        Malformed or unprocessable frames addressed to this drive.
    """

    def __init__(self, node_id: int, units: MotorUnits,
                 model: MotorModelParameters | None = None, *,
                 od: cod.ObjectDictionary | None = None, initial_angle: float = 0.0,
                 now: float = 0.0, seed: int = 0, incremental_encoder: bool = False,
                 home_switch_angle: float | None = None) -> None:
        self.node_id = cp.validate_node_id(node_id)
        if not isinstance(units, MotorUnits):
            raise ValueError(f'units = {validation.show(units)} must be a MotorUnits')
        self.units = units
        self.model = model if model is not None else MotorModelParameters()
        if not isinstance(self.model, MotorModelParameters):
            raise ValueError(f'model = {validation.show(model)} must be a MotorModelParameters')
        if not (isinstance(initial_angle, (int, float)) and math.isfinite(initial_angle)):
            raise ValueError(f'initial_angle = {validation.show(initial_angle)} must be finite')
        if not isinstance(incremental_encoder, bool):
            raise ValueError(f'incremental_encoder = {validation.show(incremental_encoder)} must be a bool')
        if home_switch_angle is not None and not (
                isinstance(home_switch_angle, (int, float))
                and math.isfinite(home_switch_angle)
                and abs(home_switch_angle / _MICRO) <= cp.INT32_MAX):
            raise ValueError(f'home_switch_angle = {validation.show(home_switch_angle)} must be a finite '
                             'angle within ±2147 rad, or None')
        if od is None:
            od = dd.load_object_dictionary('', self.node_id)
        if not isinstance(od, cod.ObjectDictionary):
            raise ValueError(f'od = {validation.show(od)} must be a canopen ObjectDictionary')
        self.object_dictionary = od
        self.incremental_encoder = incremental_encoder
        self._vars: dict[tuple[int, int], cod.ODVariable] = {}
        self._factory: dict[tuple[int, int], Any] = {}
        for address, value in dd.defaults(od).items():
            key = (address.index, address.subindex)
            var = dd.variable(od, *key)
            self._vars[key] = var
            if var.relative and isinstance(value, int) and value & 0x7F == 0:
                value += self.node_id   # $NODEID+... read without a node id
            if _is_number(var) and not isinstance(value, (int, float)):
                value = 0
            self._factory[key] = value
        self._subindices: dict[int, set[int]] = {}
        for index, sub in self._vars:
            self._subindices.setdefault(index, set()).add(sub)
        if (0x6072, 0) in self._factory:
            self._factory[(0x6072, 0)] = self.model.max_torque_permille
        if home_switch_angle is not None and (0x2002, 0) in self._factory:
            self._factory[(0x2002, 0)] = int(round(home_switch_angle / _MICRO))
        self._values: dict[tuple[int, int], Any] = dict(self._factory)
        self._home_switch_default = home_switch_angle

        self._sdo_rx = cp.sdo_rx_cob_id(self.node_id)
        self._sdo_tx = cp.sdo_tx_cob_id(self.node_id)
        self._emcy = cp.emcy_cob_id(self.node_id)
        self._heartbeat = cp.heartbeat_cob_id(self.node_id)

        # Physical state survives reboots.
        self._theta = float(initial_angle)
        self._velocity = 0.0
        self._acceleration = 0.0
        self._time = float(now)
        self._rng = np.random.default_rng(seed)
        self._noise_std_counts = 0.0

        self.blockage_mode = BlockageMode.NONE
        self._blockage_angle: float | None = None
        self._blocked = False
        self._blockage_reported = False
        self.heartbeat_loss = False
        self.powered = True
        self.rx_errors = 0  # malformed or unprocessable frames addressed to this drive
        self._outbox: list[Frame] = []
        # Device faults (survive resets).
        self._sdo_aborts: dict[tuple[int, int | None], int] = {}
        self._sdo_silent: set[tuple[int, int | None]] = set()
        self._sdo_silent_all = False
        self._identity_override: dict[int, int] = {}
        self._rpdos: list[_Pdo] = []
        self._tpdos: list[_Pdo] = []
        self._rpdo_by_cob_id: dict[int, _Pdo] = {}
        self._consumed: dict[int, float] = {}
        self._boot(now)

    # ----------------------------------------------------------------------------------
    # Object dictionary
    # ----------------------------------------------------------------------------------
    def _boot(self, now: float) -> None:
        """Power-on / reset node: objects to defaults, NMT PRE_OPERATIONAL, 402 SOD."""
        self._time = max(self._time, float(now))
        self._reset_objects(communication_only=False)
        self.state = Cia402State.SWITCH_ON_DISABLED
        self._previous_controlword = 0
        self._following_error_since: float | None = None
        self._no_following_error_evidence_until = -math.inf
        self._resync_from = -math.inf
        self._following_error_flag = False
        # Homing state: None, 'search' or 'stop'.
        self._homing: str | None = None
        self._homing_direction = 1.0
        self._homing_start = self._theta
        self._homing_attained = False
        self._homing_error = False
        self._homing_found = False
        raw = self._raw_counts(self._theta)
        self._offset_counts = -raw if self.incremental_encoder else 0
        self._reset_communication_state(now)
        # Keep the target where the motor is so that enabling never moves it.
        self._set(0x607A, 0, self._position_counts())
        self._reset_demand()
        self._update_feedback_objects()
        self._blockage_reported = False

    def _reset_objects(self, *, communication_only: bool) -> None:
        for key, value in self._factory.items():
            if communication_only and not 0x1000 <= key[0] <= 0x1FFF:
                continue
            self._values[key] = value
        for sub, value in self._identity_override.items():
            if (0x1018, sub) in self._values:
                self._values[(0x1018, sub)] = value

    def _reset_communication_state(self, now: float) -> None:
        self.nmt_state = NmtState.PRE_OPERATIONAL
        self._pending_rpdo: dict[int, list[tuple[tuple[int, int], Any]]] = {}
        self._last_heartbeat: dict[int, float] = {}
        self._sdo_transfer: _SdoTransfer | None = None
        self._next_heartbeat = self._time + self.heartbeat_period
        self._rebuild_pdos(now)
        self._rebuild_consumers()

    def _get(self, index: int, subindex: int = 0, default: Any = 0) -> Any:
        return self._values.get((index, subindex), default)

    def _set(self, index: int, subindex: int, value: Any) -> None:
        if (index, subindex) in self._values:
            self._values[(index, subindex)] = value

    def object_value(self, index: int, subindex: int = 0) -> Any:
        """Current value of an object (KeyError if the drive has no such object)."""
        if (index, subindex) not in self._values:
            raise KeyError(f'the drive has no object {dd.format_address(index, subindex)}')
        return self._values[(index, subindex)]

    def write_object(self, index: int, subindex: int, value: Any) -> None:
        """Write an object as an SDO download would (same checks, same effects, no frames).

        Raises
        ------
        SdoWriteError
            With the abort code the download would get.
        """
        code = self._check_writable(index, subindex)
        if not code:
            var = self._vars[(index, subindex)]
            if _is_number(var):
                if not isinstance(value, (int, float)) or isinstance(value, bool):
                    code = cp.SDO_ABORT_LENGTH_MISMATCH
                else:
                    try:
                        _encode(var, value)
                    except struct.error:
                        code = cp.SDO_ABORT_VALUE_RANGE
            elif not isinstance(value, (str, bytes)):
                code = cp.SDO_ABORT_LENGTH_MISMATCH
            elif len(_encode(var, value)) > MAX_STRING_BYTES:
                code = cp.SDO_ABORT_LENGTH_TOO_HIGH
            if not code:
                code = self._write_object(index, subindex, value)
        if code:
            raise SdoWriteError(index, subindex, value, code)

    @property
    def heartbeat_period(self) -> float:
        """Producer heartbeat period (0x1017), s; 0 when off."""
        return self._get(0x1017) / 1000.0

    @property
    def master_heartbeat_timeout(self) -> float:
        """Consumer heartbeat time of 0x1016 sub 1, s; 0 when off."""
        return (self._get(0x1016, 1) & 0xFFFF) / 1000.0

    def listens_to(self, cob_id: int) -> bool:
        """Whether a frame with ``cob_id`` (other than NMT and SYNC) is for this drive now:
        its SDO request COB-ID, a valid RPDO's COB-ID or a consumed heartbeat."""
        return (cob_id == self._sdo_rx or cob_id in self._rpdo_by_cob_id
                or (cob_id >= 0x700 and cob_id - 0x700 in self._consumed))

    def _rebuild_pdos(self, now: float | None = None) -> None:
        now = self._time if now is None else now
        old = {(p.direction, p.number): p for p in self._rpdos + self._tpdos}
        self._rpdos, self._tpdos = [], []
        for direction, comm_base, map_base in (('rpdo', _RPDO_COMM, _RPDO_MAP),
                                               ('tpdo', _TPDO_COMM, _TPDO_MAP)):
            for comm in sorted(i for i in self._subindices
                               if comm_base <= i < comm_base + _PDO_BLOCK):
                number = comm - comm_base + 1
                cob = self._get(comm, 1, _COB_ID_INVALID)
                mapping = map_base + number - 1
                count = self._get(mapping, 0, 0)
                entries = []
                length = 0
                for sub in range(1, count + 1):
                    entry = self._get(mapping, sub, 0)
                    key = (entry >> 16, (entry >> 8) & 0xFF)
                    entries.append(key)
                    length += (entry & 0xFF) // 8
                timer = self._get(comm, 5, 0) / 1000.0 if direction == 'tpdo' else 0.0
                pdo = _Pdo(direction, number,
                           None if cob & _COB_ID_INVALID else cob & 0x7FF,
                           self._get(comm, 2, 255), timer, tuple(entries), length)
                previous = old.get((direction, number))
                if previous is not None and previous.cob_id == pdo.cob_id \
                        and previous.event_timer == timer:
                    pdo.sync_count = previous.sync_count
                    pdo.next_event = previous.next_event
                elif timer > 0:
                    pdo.next_event = now + timer
                (self._rpdos if direction == 'rpdo' else self._tpdos).append(pdo)
        self._rpdo_by_cob_id = {p.cob_id: p for p in self._rpdos
                                if p.cob_id is not None and p.entries}

    def _rebuild_consumers(self) -> None:
        consumed: dict[int, float] = {}
        for sub in sorted(self._subindices.get(0x1016, ())):
            if sub == 0:
                continue
            value = self._get(0x1016, sub)
            node, time_ms = (value >> 16) & 0xFF, value & 0xFFFF
            if 1 <= node <= 127 and time_ms:
                consumed[node] = time_ms / 1000.0
        self._consumed = consumed
        self._last_heartbeat = {n: t for n, t in self._last_heartbeat.items() if n in consumed}

    # ----------------------------------------------------------------------------------
    # Observables (ground truth for tests and the simulator node)
    # ----------------------------------------------------------------------------------
    @property
    def true_angle(self) -> float:
        """True θ of the motor, rad (no quantisation, no noise)."""
        return self._theta

    @property
    def true_velocity(self) -> float:
        """True dθ/dt, rad/s."""
        return self._velocity

    @property
    def blocked(self) -> bool:
        """True while a blockage holds the motor (engaged, not just armed)."""
        return self._blocked

    @property
    def statusword(self) -> int:
        """Statusword 0x6041 as it would be sent now."""
        return self._get(0x6041)

    @property
    def target_position(self) -> int:
        """Target position 0x607A, counts (before the software position limits)."""
        return self._get(0x607A)

    @property
    def mode_of_operation(self) -> int:
        """Mode of operation in effect (0x6061)."""
        return self._get(0x6061)

    @property
    def home_switch_angle(self) -> float:
        """θ above which the home switch is active (0x2002), rad."""
        if (0x2002, 0) in self._values:
            return self._values[(0x2002, 0)] * _MICRO
        return self._home_switch_default if self._home_switch_default is not None else 0.0

    @property
    def home_switch_active(self) -> bool:
        """The home switch of method 19 (θ above :attr:`home_switch_angle`)."""
        return self._theta > self.home_switch_angle

    @property
    def homing_attained(self) -> bool:
        """The last homing completed (statusword bit 12 in homing mode)."""
        return self._homing_attained

    # ----------------------------------------------------------------------------------
    # Inputs
    # ----------------------------------------------------------------------------------
    def on_frame(self, cob_id: int, data: bytes, now: float) -> list[Frame]:
        """Handle one received frame; return the frames the drive sends in response.

        Frames not addressed to this drive are ignored; malformed ones addressed to it are
        counted in :attr:`rx_errors` and otherwise ignored.
        """
        if not self.powered:
            return []
        self.update(now)
        data = bytes(data)
        if cob_id == cp.SYNC_COB_ID:
            return self.on_sync(now)
        if cob_id == cp.NMT_COB_ID:
            self._on_nmt(data, now)
        elif cob_id == self._sdo_rx:
            self._on_sdo(data, now)
        else:
            pdo = self._rpdo_by_cob_id.get(cob_id)
            if pdo is not None:
                self._on_rpdo(pdo, data, now)
            elif cob_id >= 0x700 and cob_id - 0x700 in self._consumed:
                try:
                    cp.decode_heartbeat(data)
                except cp.ProtocolError:
                    self.rx_errors += 1
                else:
                    self._last_heartbeat[cob_id - 0x700] = now
        return self._take_outbox()

    def on_sync(self, now: float) -> list[Frame]:
        """Handle a SYNC: apply pending synchronous RPDOs, then send the TPDOs due.

        Returns
        -------
        list of Frame
            Pending EMCY frames, then the TPDOs due at this SYNC (only in OPERATIONAL).
        """
        if not self.powered:
            return []
        self.update(now)
        if self.nmt_state is NmtState.OPERATIONAL:
            pending, self._pending_rpdo = self._pending_rpdo, {}
            for number in sorted(pending):
                self._apply_process_data(pending[number], now)
            self._update_feedback_objects()
            if not self.heartbeat_loss:
                for pdo in self._tpdos:
                    if pdo.cob_id is None or not pdo.synchronous:
                        continue
                    if pdo.transmission == 0:
                        data = self._tpdo_data(pdo)
                        if data != pdo.last_data:
                            self._send_tpdo(pdo, data)
                        continue
                    pdo.sync_count += 1
                    if pdo.sync_count >= pdo.transmission:
                        pdo.sync_count = 0
                        self._send_tpdo(pdo, self._tpdo_data(pdo))
        return self._take_outbox()

    def poll(self, now: float) -> list[Frame]:
        """Advance to ``now``: motor, monitors, heartbeat, event-timer TPDOs; return frames."""
        if not self.powered:
            return []
        self.update(now)
        if self.heartbeat_due(now):
            self._outbox.append(Frame(self._heartbeat, cp.encode_heartbeat(self.nmt_state)))
            period = self.heartbeat_period
            self._next_heartbeat += period
            if self._next_heartbeat <= now:  # fell behind: do not send a burst
                self._next_heartbeat = now + period
        if self.nmt_state is NmtState.OPERATIONAL:
            for pdo in self._tpdos:
                if pdo.cob_id is None or pdo.synchronous or pdo.event_timer <= 0 \
                        or now < pdo.next_event - 1e-9:
                    continue
                pdo.next_event += pdo.event_timer
                if pdo.next_event <= now:
                    pdo.next_event = now + pdo.event_timer
                if not self.heartbeat_loss:
                    self._update_feedback_objects()
                    self._send_tpdo(pdo, self._tpdo_data(pdo))
        return self._take_outbox()

    def heartbeat_due(self, now: float) -> bool:
        """True if a heartbeat is to be produced at ``now``."""
        return (self.powered and not self.heartbeat_loss and self.heartbeat_period > 0
                and now >= self._next_heartbeat - 1e-9)

    def bootup_frame(self) -> Frame:
        """The boot-up frame of this drive (0x700 + id, ``[0x00]``)."""
        return Frame(self._heartbeat, cp.encode_heartbeat(NmtState.BOOTUP))

    def _tpdo_data(self, pdo: _Pdo) -> bytes:
        parts = []
        for key in pdo.entries:
            var = self._vars.get(key)
            if var is None:
                continue
            value = self._measured_counts(noisy=True) if key == (0x6064, 0) \
                else self._values[key]
            parts.append(_encode(var, value))
        return b''.join(parts)

    def _send_tpdo(self, pdo: _Pdo, data: bytes) -> None:
        pdo.last_data = data
        self._outbox.append(Frame(pdo.cob_id, data))  # type: ignore[arg-type]

    # ----------------------------------------------------------------------------------
    # Fault injection
    # ----------------------------------------------------------------------------------
    def inject_blockage(self, angle: float | None = None, reported: bool = True, *,
                        now: float | None = None) -> None:
        """Block the motor mechanically.

        Parameters
        ----------
        angle : float or None
            None: the motor is jammed where it is now. A θ (rad): an obstacle there — the
            motor moves freely until it reaches that angle, then is jammed (it cannot
            move in either direction).
        reported : bool
            True: once jammed in OPERATION_ENABLED the drive sends EMCY 0x7121 (motor
            blocked) and faults (again on every re-enable while jammed). False: silent —
            no EMCY, and the drive's own following-error monitor is off too; the drive
            keeps reporting OPERATION_ENABLED, so only the feedback (position frozen,
            torque saturated, growing following error) shows it.
        now : float or None
            Advance the model to this time first.
        """
        if angle is not None and not math.isfinite(angle):
            raise ValueError(f'blockage angle = {validation.show(angle)} must be finite or None')
        if now is not None:
            self.update(now)
        self.blockage_mode = BlockageMode.REPORTED if reported else BlockageMode.SILENT
        self._blockage_angle = None if angle is None else float(angle)
        self._blockage_reported = False
        self._blocked = angle is None or math.isclose(self._theta, angle, abs_tol=1e-12)
        if self._blocked:
            self._jam()
        self._check_blockage_fault()

    def clear_blockage(self) -> None:
        """Remove the blockage; the motor moves again (a fault stays until reset)."""
        self.blockage_mode = BlockageMode.NONE
        self._blockage_angle = None
        self._blocked = False
        self._blockage_reported = False

    def inject_heartbeat_loss(self, on: bool = True) -> None:
        """Mute (or unmute) the drive's transmitter: no heartbeat, TPDO, EMCY or SDO reply.

        The drive still receives and acts on frames, and its motor keeps running.
        """
        self.heartbeat_loss = bool(on)

    def power_loss(self) -> None:
        """Cut the power silently: the drive stops sending and receiving, the motor stops."""
        self.powered = False
        self._velocity = 0.0
        self._acceleration = 0.0

    def reboot(self, now: float) -> list[Frame]:
        """Power on (or reset): boot-up frame, PRE_OPERATIONAL, SWITCH_ON_DISABLED.

        The position is kept; objects return to their factory defaults; faults and the
        heartbeat loss injection are cleared (a blockage, being mechanical, is not, nor
        are the SDO and identity faults of :meth:`inject_sdo_abort` & co.). An incremental
        encoder loses its reference.
        """
        if self.powered:
            self.update(now)
        else:
            self._time = max(self._time, float(now))
        self.powered = True
        self.heartbeat_loss = False
        self._boot(now)
        self._outbox.append(self.bootup_frame())
        return self._take_outbox()

    def inject_emcy(self, code: int, *, fault: bool = False, now: float | None = None) -> None:
        """Send an EMCY with ``code`` (0x0000 clears the error register); optionally fault.

        Parameters
        ----------
        code : int
            Error code, 0..0xFFFF.
        fault : bool
            Also enter FAULT_REACTION_ACTIVE → FAULT, as for a real error.
        now : float or None
            Advance the model to this time first.
        """
        code = validation.integer_in_range('EMCY code', code, 0, cp.UINT16_MAX)
        if now is not None:
            self.update(now)
        if fault:
            self._fault(code)
        elif code == cp.EMCY_NO_ERROR:
            self._set(0x1001, 0, 0)
            self._set(0x603F, 0, 0)
            self._send_emcy(code)
        else:
            self._set(0x1001, 0, self._get(0x1001) | _error_register_bits(code))
            self._set(0x603F, 0, code)
            self._send_emcy(code)

    def set_encoder_noise(self, std_counts: float, seed: int | None = None) -> None:
        """Add Gaussian noise of ``std_counts`` (counts, ≥ 0) to the reported position."""
        if not (math.isfinite(std_counts) and std_counts >= 0):
            raise ValueError(f'encoder noise std_counts = {validation.show(std_counts)} must be '
                             'finite and >= 0')
        self._noise_std_counts = float(std_counts)
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def inject_sdo_abort(self, index: int, subindex: int | None = None,
                         code: int = cp.SDO_ABORT_STORE) -> None:
        """Answer every SDO upload and download of an object with abort ``code``.

        Parameters
        ----------
        index : int
            Object index, 0..0xFFFF.
        subindex : int or None
            Sub-index; None: every sub-index of ``index``.
        code : int
            The abort code (u32), by default 0x08000020 (data cannot be transferred or
            stored to the application).
        """
        key = self._fault_key(index, subindex)
        self._sdo_aborts[key] = validation.integer_in_range('SDO abort code', code, 1, cp.UINT32_MAX)

    def inject_sdo_silence(self, index: int | None = None,
                           subindex: int | None = None) -> None:
        """Never answer SDO requests for an object (``index`` None: never answer any)."""
        if index is None:
            if subindex is not None:
                raise ValueError('inject_sdo_silence: a subindex needs an index')
            self._sdo_silent_all = True
            self._sdo_transfer = None
            return
        self._sdo_silent.add(self._fault_key(index, subindex))

    def clear_sdo_faults(self) -> None:
        """Remove every SDO abort and silence injected."""
        self._sdo_aborts.clear()
        self._sdo_silent.clear()
        self._sdo_silent_all = False

    def override_identity(self, vendor_id: int | None = None, product_code: int | None = None,
                          revision: int | None = None, serial: int | None = None) -> None:
        """Report another identity in 0x1018 sub 1..4 (None keeps the dictionary's value).

        The override survives resets; :meth:`clear_identity_override` removes it.
        """
        for sub, value, name in ((1, vendor_id, 'vendor_id'), (2, product_code, 'product_code'),
                                 (3, revision, 'revision'), (4, serial, 'serial')):
            if value is None:
                continue
            self._identity_override[sub] = validation.integer_in_range(name, value, 0, cp.UINT32_MAX)
        self._reset_identity()

    def clear_identity_override(self) -> None:
        """Report the dictionary's identity again."""
        self._identity_override.clear()
        self._reset_identity()

    def _reset_identity(self) -> None:
        for sub in range(1, 5):
            if (0x1018, sub) in self._values:
                self._values[(0x1018, sub)] = self._identity_override.get(
                    sub, self._factory[(0x1018, sub)])

    @staticmethod
    def _fault_key(index: int, subindex: int | None) -> tuple[int, int | None]:
        index = validation.integer_in_range('object index', index, 0, cp.UINT16_MAX)
        if subindex is not None:
            subindex = validation.integer_in_range('object sub-index', subindex, 0, cp.UINT8_MAX)
        return index, subindex

    # ----------------------------------------------------------------------------------
    # Time evolution
    # ----------------------------------------------------------------------------------
    def update(self, now: float) -> None:
        """Advance motor and monitors to ``now`` (no frames produced directly)."""
        if not self.powered:
            self._time = max(self._time, now)
            return
        elapsed = now - self._time
        if elapsed <= 0:
            return
        # After a long gap (a paused process) integrate at most _MAX_CATCH_UP seconds.
        start = max(self._time, now - _MAX_CATCH_UP)
        steps = max(1, math.ceil((now - start) / _MAX_SUBSTEP - 1e-9))
        dt_step = (now - start) / steps
        initial_velocity = self._velocity
        # A simulator process that was not scheduled for a while catches up here with the
        # targets it had; a real drive runs on meanwhile, so the late part of this
        # interval is no evidence of a following error (it made a starved simulator
        # fault a healthy drive with EMCY 0x8611).
        starved = elapsed > _STARVED_SECONDS
        if starved:
            # The frames queued meanwhile (SYNCs, targets) are handled after this catch-up,
            # so the targets arrive in a burst and the demand runs ahead of a motor that
            # held the old ones: until the motor is back within the window (at most
            # _RESYNC_SECONDS), that gap is the simulator's, not the drive's.
            self._no_following_error_evidence_until = now + _RESYNC_SECONDS
            self._resync_from = now
        for i in range(steps):
            self._step(dt_step, start + (i + 1) * dt_step)
            if starved:
                self._following_error_since = None
        # Torque uses the mean acceleration of the interval, not that of the last sub-step.
        self._acceleration = (self._velocity - initial_velocity) / (now - start)
        self._time = now
        self._update_feedback_objects()
        self._check_heartbeat_consumer(now)

    def _effective_target(self) -> int:
        """Target position 0x607A clamped to the software position limits 0x607D."""
        target = self._get(0x607A)
        low = self._get(0x607D, 1, cp.INT32_MIN)
        high = self._get(0x607D, 2, cp.INT32_MAX)
        if low < high:
            return min(max(target, low), high)
        return target

    def _interpolation_period(self) -> float:
        """Interpolation time period 0x60C2 (value · 10^index), s; 0 without the object."""
        value = self._get(0x60C2, 1, 0)
        index = self._get(0x60C2, 2, 0)
        return float(value) * 10.0 ** index if value > 0 else 0.0

    def _start_interpolation(self) -> None:
        """A new target 0x607A (or new limits): the demand moves linearly from where it is
        now to the effective target over one interpolation period (CSP linear
        interpolation)."""
        self._demand_from = self._demand_counts(self._time)
        self._demand_to = float(self._effective_target())
        self._demand_start = self._time
        self._demand_period = self._interpolation_period()

    def _reset_demand(self) -> None:
        """The position demand jumps to the target, the velocity offset is 0."""
        self._demand_from = self._demand_to = float(self._effective_target())
        self._demand_start = self._time
        self._demand_period = 0.0
        self._set(0x60B1, 0, 0)

    def _demand_follows_actual(self, t: float) -> None:
        """Not following targets (halted, not enabled, braking): the demand is where the
        motor is, so a target is then reached from there over one interpolation period
        (not from a demand left behind while the motor stopped elsewhere)."""
        self._demand_from = ((self._theta - self.units.zero_offset) * self.units.counts_per_radian
                             + self._offset_counts)
        self._demand_to = float(self._effective_target())
        self._demand_start = t
        self._demand_period = self._interpolation_period()

    def _demand_counts(self, t: float) -> float:
        """Position demand (as 0x6062, unrounded) at time ``t``, counts: the effective
        target, reached linearly over the interpolation period after it was received."""
        target = self._demand_to
        elapsed = t - self._demand_start
        if self._demand_period <= 0.0 or elapsed >= self._demand_period:
            return target
        fraction = max(0.0, elapsed / self._demand_period)
        return self._demand_from + (target - self._demand_from) * fraction

    def _motion_command(self, t: float | None = None) -> tuple[float, float] | None:
        """(θ position demand, velocity offset in rad/s) of the position loop (CSP) at
        ``t`` (default: now), or None."""
        if self.state is not Cia402State.OPERATION_ENABLED:
            return None
        if self._previous_controlword & cp.CW_HALT_BIT:
            return None
        if self._get(0x6061) != cp.MODE_CYCLIC_SYNCHRONOUS_POSITION:
            return None
        at = self._time if t is None else t
        demand = self._demand_counts(at) - self._offset_counts
        per_rad = self.units.counts_per_radian
        # The velocity offset is the feed-forward of the segment it came with: when no new
        # target follows (the master stopped, SYNC lost) the demand holds, and so does the
        # motor, instead of running on against the position loop and standing off the
        # demand by offset x tau with the torque that takes. The slack covers one SYNC cycle
        # skipped and the next one late (a loaded master skips single cycles).
        offset = self._get(0x60B1, 0, 0) / per_rad
        if self._demand_period > 0.0 and at - self._demand_start > _SEGMENT_SLACK * self._demand_period:
            offset = 0.0
        return (self.units.zero_offset + demand / per_rad, offset)

    def _homing_motion(self) -> tuple[float, float] | None:
        """(desired velocity, acceleration limit) of a homing in progress, or None."""
        if self._homing is None:
            return None
        if (self.state is not Cia402State.OPERATION_ENABLED
                or self._get(0x6061) != dd.MODE_HOMING
                or self._previous_controlword & cp.CW_HALT_BIT):
            self._homing = None   # interrupted: not attained
            return None
        per_rad = abs(self.units.counts_per_radian)
        speed = min(self._get(0x6099, 1) / per_rad, self.model.max_velocity)
        accel = min(self._get(0x609A) / per_rad, self.model.max_acceleration)
        if self._homing == 'search':
            return self._homing_direction * speed, accel
        return 0.0, accel

    def _step(self, dt_step: float, t: float) -> None:
        model = self.model
        if self._blocked:
            self._velocity = 0.0
            self._acceleration = 0.0
        else:
            homing = self._homing_motion()
            accel_limit = model.max_acceleration
            if homing is not None:
                desired, accel_limit = homing
            else:
                # The demand where this sub-step starts, where θ is: evaluated at its
                # end, a moving demand would make the motor lead by one sub-step.
                command = self._motion_command(t - dt_step)
                if command is None:
                    desired = 0.0
                    self._demand_follows_actual(t)
                else:
                    target, feed_forward = command
                    error = target - self._theta
                    tau = max(model.lag_time_constant, dt_step)
                    correction = error / tau
                    # Do not overshoot the target because of the deceleration limit.
                    stop_speed = math.sqrt(2.0 * model.max_acceleration * abs(error))
                    correction = math.copysign(min(abs(correction), stop_speed), correction)
                    desired = min(max(feed_forward + correction, -model.max_velocity),
                                  model.max_velocity)
            dv = min(max(desired - self._velocity, -accel_limit * dt_step),
                     accel_limit * dt_step)
            self._velocity += dv
            previous = self._theta
            self._theta += self._velocity * dt_step
            angle = self._blockage_angle
            if angle is not None and (previous - angle) * (self._theta - angle) <= 0:
                self._theta = angle
                self._jam()
            if homing is not None:
                self._homing_progress(previous)
        self._monitor_following_error(t)
        self._check_blockage_fault()
        # Fault reaction, quick stop: transitions once the motor is at rest.
        if self._velocity == 0.0 or abs(self._velocity) < 1e-9:
            if self.state is Cia402State.FAULT_REACTION_ACTIVE:
                self.state = Cia402State.FAULT                                   # 14
                self._hold_here()
            elif self.state is Cia402State.QUICK_STOP_ACTIVE:
                self.state = Cia402State.SWITCH_ON_DISABLED                      # 12 (auto)
                self._hold_here()

    def _homing_progress(self, previous: float) -> None:
        switch = self.home_switch_angle
        if self._homing == 'search':
            if self._homing_direction > 0:
                edge = previous <= switch < self._theta
            else:
                edge = previous > switch >= self._theta
            if edge:
                self._set_home(switch)
                self._homing_found = True
                self._homing = 'stop'
            elif abs(self._theta - self._homing_start) > 2.0 * math.pi or self._blocked:
                self._homing_error = True
                self._homing = 'stop'
        if self._homing == 'stop' and (self._blocked or abs(self._velocity) < 1e-9):
            self._velocity = 0.0
            self._homing = None
            self._homing_attained = self._homing_found and not self._homing_error
            self._hold_here()

    def _start_homing(self) -> None:
        method = self._get(0x6098)
        self._homing_attained = False
        self._homing_error = False
        self._homing_found = False
        self._homing = None
        if method in (35, 37):
            self._set_home(self._theta)
            self._homing_attained = True
            self._hold_here()
        elif method == 19 and self._get(0x6099, 1) > 0 and self._get(0x609A) > 0:
            self._homing_direction = -1.0 if self.home_switch_active else 1.0
            self._homing_start = self._theta
            self._homing = 'search'
        else:
            self._homing_error = True

    def _set_home(self, theta: float) -> None:
        """The position actual at ``theta`` becomes the home offset 0x607C."""
        self._offset_counts = self._get(0x607C) - self._raw_counts(theta)

    def _hold_here(self) -> None:
        """Take the actual position as target and demand (the drive holds where it
        stands), velocity offset 0."""
        self._set(0x607A, 0, self._position_counts())
        self._reset_demand()

    def _jam(self) -> None:
        self._blocked = True
        self._velocity = 0.0
        self._acceleration = 0.0

    def _torque_permille(self) -> int:
        limit = self._get(0x6072, 0, self.model.max_torque_permille)
        command = self._motion_command()
        error = 0.0 if command is None else command[0] - self._theta
        if self._blocked and self.state in (Cia402State.OPERATION_ENABLED,
                                            Cia402State.QUICK_STOP_ACTIVE,
                                            Cia402State.FAULT_REACTION_ACTIVE):
            return int(math.copysign(limit, error if error else 1.0))
        if self.state in _RESTING_STATES:
            return 0
        torque = (1000.0 * self._acceleration / self.model.max_acceleration
                  + self.model.torque_per_rad * error)
        return int(round(min(max(torque, -limit), limit)))

    def _monitor_following_error(self, t: float) -> None:
        window = self._get(0x6065, 0, _FOLLOWING_ERROR_MONITOR_OFF)
        if (self.state is not Cia402State.OPERATION_ENABLED
                or self._get(0x6061) != cp.MODE_CYCLIC_SYNCHRONOUS_POSITION
                or window == _FOLLOWING_ERROR_MONITOR_OFF
                or self.blockage_mode == BlockageMode.SILENT
                or self._previous_controlword & cp.CW_HALT_BIT):
            self._following_error_since = None
            return
        error = abs(self._demand_counts(t) - self._position_counts())
        if error <= window:
            self._following_error_since = None
            if t > self._resync_from + 3.0 * self._interpolation_period():
                # Back in step once the queued targets have arrived (a few periods after
                # the catch-up): from here a following error counts again.
                self._no_following_error_evidence_until = -math.inf
            return
        if t < self._no_following_error_evidence_until:
            self._following_error_since = None
            return
        if self._following_error_since is None:
            self._following_error_since = t
        if t - self._following_error_since > self._get(0x6066) / 1000.0:
            self._following_error_flag = True
            self._following_error_since = None
            self._fault(cp.EMCY_FOLLOWING_ERROR)

    def _check_blockage_fault(self) -> None:
        if (self._blocked and self.blockage_mode == BlockageMode.REPORTED
                and not self._blockage_reported
                and self.state is Cia402State.OPERATION_ENABLED):
            self._blockage_reported = True
            self._fault(cp.EMCY_MOTOR_BLOCKED)

    def _check_heartbeat_consumer(self, now: float) -> None:
        for node, timeout in self._consumed.items():
            last = self._last_heartbeat.get(node)
            if last is None or now - last <= timeout:
                continue
            # Monitoring restarts with the node's next heartbeat (CiA 301).
            del self._last_heartbeat[node]
            self._fault(cp.EMCY_HEARTBEAT_ERROR)
            return

    def _fault(self, code: int) -> None:
        """Error event (transition 13): record, send EMCY, enter the fault reaction."""
        self._set(0x603F, 0, code)
        self._set(0x1001, 0, self._get(0x1001) | _error_register_bits(code))
        self._send_emcy(code)
        # Data received before the fault is not acted on after it.
        self._pending_rpdo.clear()
        if self._homing is not None:
            self._homing = None
            self._homing_error = True
        if self.state not in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
            self.state = Cia402State.FAULT_REACTION_ACTIVE
            if self._velocity == 0.0:
                self.state = Cia402State.FAULT                                   # 14
                self._hold_here()
        self._update_feedback_objects()

    def _send_emcy(self, code: int) -> None:
        if self.nmt_state is NmtState.STOPPED or self.heartbeat_loss:
            return
        self._outbox.append(Frame(self._emcy, cp.encode_emcy(code, self._get(0x1001))))

    # ----------------------------------------------------------------------------------
    # NMT, PDO, controlword
    # ----------------------------------------------------------------------------------
    def _on_nmt(self, data: bytes, now: float) -> None:
        try:
            command, node = cp.decode_nmt(data)
        except cp.ProtocolError:
            self.rx_errors += 1
            return
        if node not in (0, self.node_id):
            return
        if command is NmtCommand.START:
            if self.nmt_state is not NmtState.OPERATIONAL:
                for pdo in self._tpdos:
                    pdo.sync_count = 0
                    pdo.last_data = None
                    pdo.next_event = now + pdo.event_timer if pdo.event_timer > 0 \
                        else math.inf
            self.nmt_state = NmtState.OPERATIONAL
        elif command is NmtCommand.STOP:
            self.nmt_state = NmtState.STOPPED
            self._pending_rpdo = {}
            self._sdo_transfer = None
        elif command is NmtCommand.PRE_OPERATIONAL:
            self.nmt_state = NmtState.PRE_OPERATIONAL
            self._pending_rpdo = {}
        elif command is NmtCommand.RESET_NODE:
            frames = self.reboot(now)  # reboot() replaces the outbox list
            self._outbox.extend(frames)
        elif command is NmtCommand.RESET_COMMUNICATION:
            self._reset_objects(communication_only=True)
            self._reset_communication_state(now)
            self._outbox.append(self.bootup_frame())

    def _on_rpdo(self, pdo: _Pdo, data: bytes, now: float) -> None:
        if self.nmt_state is not NmtState.OPERATIONAL:
            return
        if len(data) != pdo.length:
            self.rx_errors += 1
            self._send_emcy(cp.EMCY_PDO_LENGTH)
            return
        values = []
        offset = 0
        for key in pdo.entries:
            var = self._vars[key]
            size = _size(var)
            values.append((key, var.decode_raw(data[offset:offset + size])))
            offset += size
        if pdo.synchronous:
            self._pending_rpdo[pdo.number] = values
        else:
            self._apply_process_data(values, now)

    def _apply_process_data(self, values: list[tuple[tuple[int, int], Any]],
                            now: float) -> None:
        """Write received process data: everything else first, the controlword last."""
        controlword = None
        target_given = False
        for key, value in values:
            if key == (0x6040, 0):
                controlword = value
                continue
            if key == (0x607A, 0):
                target_given = True
            if self._value_error(key, value) or self._check_semantics(*key, value):
                self.rx_errors += 1
                continue
            self._values[key] = value
            self._after_write(*key, value)
        if controlword is not None:
            self._apply_controlword(controlword, now, target_given=target_given)

    def _apply_controlword(self, controlword: int, now: float, *,
                           target_given: bool = False) -> None:
        previous = self._previous_controlword
        old_state = self.state
        state = cp.next_state(self.state, controlword, previous)
        if old_state is Cia402State.FAULT and state is not Cia402State.FAULT:
            # Transition 15: the error is gone.
            self._set(0x603F, 0, 0)
            self._set(0x1001, 0, 0)
            self._following_error_flag = False
            self._send_emcy(cp.EMCY_NO_ERROR)
        self.state = state
        self._previous_controlword = controlword
        self._set(0x6040, 0, controlword)
        if state is Cia402State.OPERATION_ENABLED and old_state is not state:
            # Entering operation: the reported blockage may fault again, and the drive
            # starts from where it stands unless this very frame brought a target.
            self._blockage_reported = False
            self._following_error_since = None
            if not target_given:
                self._hold_here()
        if state is Cia402State.OPERATION_ENABLED and self._get(0x6061) == dd.MODE_HOMING:
            rising = controlword & _CW_HOMING_START and not previous & _CW_HOMING_START
            falling = previous & _CW_HOMING_START and not controlword & _CW_HOMING_START
            if rising:
                self._start_homing()
            elif falling and self._homing == 'search':
                self._homing = 'stop'   # interrupted: stops, not attained
        self._check_blockage_fault()

    # ----------------------------------------------------------------------------------
    # SDO server
    # ----------------------------------------------------------------------------------
    def _on_sdo(self, data: bytes, now: float) -> None:
        if self.nmt_state is NmtState.STOPPED:
            return
        if len(data) != 8:
            self.rx_errors += 1
            return
        if self._sdo_silent_all:
            return
        command = data[0]
        specifier = command >> 5
        index, sub = struct.unpack_from('<HB', data, 1)
        if specifier == 4:          # abort from the client: drop the transfer
            self._sdo_transfer = None
            return
        if specifier == 1:
            self._sdo_initiate_download(command, index, sub, data[4:])
        elif specifier == 2:
            self._sdo_initiate_upload(command, index, sub)
        elif specifier == 0:
            self._sdo_download_segment(data)
        elif specifier == 3:
            self._sdo_upload_segment(command)
        else:                       # 5, 6: block transfers (not supported); 7: invalid
            self.rx_errors += specifier == 7
            self._sdo_transfer = None
            self._sdo_abort(index, sub, cp.SDO_ABORT_COMMAND_SPECIFIER)

    def _sdo_injected(self, index: int, sub: int) -> int | None:
        """-1 if the drive stays silent for this object, an injected abort code, or None."""
        if (index, sub) in self._sdo_silent or (index, None) in self._sdo_silent:
            return -1
        code = self._sdo_aborts.get((index, sub), self._sdo_aborts.get((index, None)))
        return code

    def _check_exists(self, index: int, sub: int) -> int:
        if index not in self._subindices:
            return cp.SDO_ABORT_OBJECT_DOES_NOT_EXIST
        if sub not in self._subindices[index]:
            return cp.SDO_ABORT_SUBINDEX_DOES_NOT_EXIST
        return 0

    def _check_writable(self, index: int, sub: int) -> int:
        code = self._check_exists(index, sub)
        if code:
            return code
        if self._vars[(index, sub)].access_type not in _WRITABLE:
            return cp.SDO_ABORT_READ_ONLY
        return 0

    def _sdo_initiate_upload(self, command: int, index: int, sub: int) -> None:
        self._sdo_transfer = None
        if command & 0x1F:          # reserved bits of an initiate upload request
            self.rx_errors += 1
            self._sdo_abort(index, sub, cp.SDO_ABORT_COMMAND_SPECIFIER)
            return
        injected = self._sdo_injected(index, sub)
        if injected == -1:
            return
        code = injected or self._check_exists(index, sub)
        if not code and self._vars[(index, sub)].access_type not in _READABLE:
            code = cp.SDO_ABORT_WRITE_ONLY
        if code:
            self._sdo_abort(index, sub, code)
            return
        self._update_feedback_objects()
        raw = _encode(self._vars[(index, sub)], self._values[(index, sub)])
        if 1 <= len(raw) <= 4:
            self._sdo_reply(cp.encode_sdo_upload_response(index, sub, raw))
            return
        self._sdo_transfer = _SdoTransfer(True, index, sub, bytearray(raw), len(raw))
        self._sdo_reply(cp.encode_sdo_segmented_upload_response(index, sub, len(raw)))

    def _sdo_upload_segment(self, command: int) -> None:
        transfer = self._sdo_transfer
        if transfer is None or not transfer.upload:
            self._sdo_transfer = None
            self._sdo_abort(0, 0, cp.SDO_ABORT_COMMAND_SPECIFIER)
            return
        toggle = (command >> 4) & 1
        if toggle != transfer.toggle:
            self._sdo_transfer = None
            self._sdo_abort(transfer.index, transfer.subindex, cp.SDO_ABORT_TOGGLE_BIT)
            return
        chunk = bytes(transfer.data[transfer.offset:transfer.offset + 7])
        transfer.offset += len(chunk)
        last = transfer.offset >= len(transfer.data)
        transfer.toggle ^= 1
        if last:
            self._sdo_transfer = None
        self._sdo_reply(cp.encode_sdo_upload_segment(toggle, chunk, last))

    def _sdo_initiate_download(self, command: int, index: int, sub: int,
                               payload: bytes) -> None:
        self._sdo_transfer = None
        injected = self._sdo_injected(index, sub)
        if injected == -1:
            return
        code = injected or self._check_writable(index, sub)
        if code:
            self._sdo_abort(index, sub, code)
            return
        var = self._vars[(index, sub)]
        expedited, size_indicated = bool(command & 0x02), bool(command & 0x01)
        if expedited:
            if size_indicated:
                raw = payload[:4 - ((command >> 2) & 0x03)]
            elif _is_number(var) and _size(var) <= 4:
                raw = payload[:_size(var)]   # size not indicated: the object's own size
            else:
                raw = payload
            code = self._download(index, sub, raw)
            if code:
                self._sdo_abort(index, sub, code)
            else:
                self._sdo_reply(cp.encode_sdo_download_response(index, sub))
            return
        size = struct.unpack('<I', payload)[0] if size_indicated else None
        if size is not None:
            if _is_number(var) and size != _size(var):
                self._sdo_abort(index, sub, cp.SDO_ABORT_LENGTH_MISMATCH)
                return
            if size > MAX_STRING_BYTES:
                self._sdo_abort(index, sub, cp.SDO_ABORT_LENGTH_TOO_HIGH)
                return
        self._sdo_transfer = _SdoTransfer(False, index, sub, bytearray(), size)
        self._sdo_reply(cp.encode_sdo_download_response(index, sub))

    def _sdo_download_segment(self, data: bytes) -> None:
        transfer = self._sdo_transfer
        if transfer is None or transfer.upload:
            self._sdo_transfer = None
            self._sdo_abort(0, 0, cp.SDO_ABORT_COMMAND_SPECIFIER)
            return
        segment = cp.decode_sdo_segment(data)
        index, sub = transfer.index, transfer.subindex
        if segment.toggle != transfer.toggle:
            self._sdo_transfer = None
            self._sdo_abort(index, sub, cp.SDO_ABORT_TOGGLE_BIT)
            return
        transfer.data += segment.data
        limit = transfer.size if transfer.size is not None else MAX_STRING_BYTES
        if len(transfer.data) > limit:
            self._sdo_transfer = None
            self._sdo_abort(index, sub, cp.SDO_ABORT_LENGTH_TOO_HIGH)
            return
        transfer.toggle ^= 1
        if not segment.last:
            self._sdo_reply(cp.encode_sdo_download_segment_response(segment.toggle))
            return
        self._sdo_transfer = None
        if transfer.size is not None and len(transfer.data) < transfer.size:
            self._sdo_abort(index, sub, cp.SDO_ABORT_LENGTH_TOO_LOW)
            return
        code = self._download(index, sub, bytes(transfer.data))
        if code:
            self._sdo_abort(index, sub, code)
        else:
            self._sdo_reply(cp.encode_sdo_download_segment_response(segment.toggle))

    def _download(self, index: int, sub: int, raw: bytes) -> int:
        """Decode and write the data of a download; 0 or the abort code."""
        var = self._vars[(index, sub)]
        if _is_number(var):
            if len(raw) != _size(var):
                return cp.SDO_ABORT_LENGTH_MISMATCH
            value = var.decode_raw(raw)
        elif len(raw) > MAX_STRING_BYTES:
            return cp.SDO_ABORT_LENGTH_TOO_HIGH
        elif var.data_type in (dt.VISIBLE_STRING, dt.UNICODE_STRING):
            value = var.decode_raw(raw)
        else:
            value = bytes(raw)
        return self._write_object(index, sub, value)

    def _sdo_abort(self, index: int, sub: int, code: int) -> None:
        self._sdo_reply(cp.encode_sdo_abort(index, sub, code))

    def _sdo_reply(self, data: bytes) -> None:
        if not self.heartbeat_loss:
            self._outbox.append(Frame(self._sdo_tx, data))

    # ----------------------------------------------------------------------------------
    # Writes: checks and effects
    # ----------------------------------------------------------------------------------
    def _value_error(self, key: tuple[int, int], value: Any) -> int:
        var = self._vars[key]
        if not (_is_number(var) and isinstance(value, (int, float))):
            return 0
        if var.max is not None and value > var.max:
            return cp.SDO_ABORT_VALUE_TOO_HIGH
        if var.min is not None and value < var.min:
            return cp.SDO_ABORT_VALUE_TOO_LOW
        return 0

    def _write_object(self, index: int, sub: int, value: Any) -> int:
        """Write a writable, existing object: range and meaning checks, then effects."""
        code = self._value_error((index, sub), value) or self._check_semantics(index, sub,
                                                                                value)
        if code:
            return code
        if (index, sub) == (0x6040, 0):
            self._apply_controlword(value, self._time)
            return 0
        self._values[(index, sub)] = value
        self._after_write(index, sub, value)
        return 0

    def _pdo_kind(self, index: int) -> tuple[str, str, int] | None:
        """('rpdo'|'tpdo', 'comm'|'map', number) for a PDO parameter index."""
        for direction, part, base in (('rpdo', 'comm', _RPDO_COMM), ('rpdo', 'map', _RPDO_MAP),
                                      ('tpdo', 'comm', _TPDO_COMM), ('tpdo', 'map', _TPDO_MAP)):
            if base <= index < base + _PDO_BLOCK:
                return direction, part, index - base + 1
        return None

    def _pdo_valid(self, direction: str, number: int) -> bool:
        comm = (_RPDO_COMM if direction == 'rpdo' else _TPDO_COMM) + number - 1
        return (comm, 1) in self._values and not self._values[(comm, 1)] & _COB_ID_INVALID

    def _mapping_entry_error(self, direction: str, entry: int) -> int:
        key = (entry >> 16, (entry >> 8) & 0xFF)
        var = self._vars.get(key)
        allowed = _RPDO_ACCESS if direction == 'rpdo' else _TPDO_ACCESS
        if (var is None or not var.pdo_mappable or var.access_type not in allowed
                or not _is_number(var) or entry & 0xFF != 8 * _size(var)):
            return cp.SDO_ABORT_PDO_NOT_MAPPABLE
        return 0

    def _check_semantics(self, index: int, sub: int, value: Any) -> int:
        """Abort code for a value the object's meaning does not allow, else 0."""
        if index == 0x6060 and value not in SUPPORTED_MODES:
            return cp.SDO_ABORT_VALUE_RANGE
        if index == 0x6098 and value not in dd.HOMING_METHODS:
            return cp.SDO_ABORT_VALUE_RANGE
        if index == 0x1016 and sub >= 1:
            node = (value >> 16) & 0xFF
            if value >> 24 or node > 127:
                return cp.SDO_ABORT_VALUE_RANGE
            if node and value & 0xFFFF:
                for other in self._subindices.get(0x1016, ()):
                    if other in (0, sub):
                        continue
                    entry = self._get(0x1016, other)
                    if (entry >> 16) & 0xFF == node and entry & 0xFFFF:
                        return cp.SDO_ABORT_PARAMETER_INCOMPATIBLE
            return 0
        kind = self._pdo_kind(index)
        if kind is None:
            return 0
        direction, part, number = kind
        valid = self._pdo_valid(direction, number)
        if part == 'comm':
            if sub == 1:
                if value & _COB_ID_EXTENDED:
                    return cp.SDO_ABORT_VALUE_RANGE     # 29-bit frames: not supported
                current = self._get(index, 1)
                if valid and not value & _COB_ID_INVALID and \
                        (value & 0x7FF) != (current & 0x7FF):
                    return cp.SDO_ABORT_VALUE_RANGE     # change the COB-ID only while off
                if not value & _COB_ID_INVALID and _restricted_cob_id(value & 0x7FF):
                    return cp.SDO_ABORT_VALUE_RANGE
            elif sub == 2:
                if valid:
                    return cp.SDO_ABORT_DEVICE_STATE
                if not (0 <= value <= 240 or value in (254, 255)):
                    return cp.SDO_ABORT_VALUE_RANGE     # reserved or RTR-only types
            elif sub == 3 and valid:
                return cp.SDO_ABORT_DEVICE_STATE
            return 0
        mapping = index
        if valid:
            return cp.SDO_ABORT_DEVICE_STATE
        if sub == 0:
            bits = 0
            for entry_sub in range(1, value + 1):
                entry = self._get(mapping, entry_sub, 0)
                code = self._mapping_entry_error(direction, entry)
                if code:
                    return code
                bits += entry & 0xFF
            if bits > 64:
                return cp.SDO_ABORT_PDO_LENGTH
            return 0
        if self._get(mapping, 0, 0) != 0:
            return cp.SDO_ABORT_DEVICE_STATE
        if value != 0:
            return self._mapping_entry_error(direction, value)
        return 0

    def _after_write(self, index: int, sub: int, value: Any) -> None:
        if (index, sub) == (0x607A, 0) or index == 0x607D:
            self._start_interpolation()
        elif index == 0x6060:
            if self._get(0x6061) != value:
                self._set(0x6061, 0, value)
                self._homing = None
                self._hold_here()
        elif index == 0x1017:
            self._next_heartbeat = self._time + self.heartbeat_period
        elif index == 0x1016:
            self._rebuild_consumers()
        elif self._pdo_kind(index) is not None:
            self._rebuild_pdos()

    # ----------------------------------------------------------------------------------
    # Helpers
    # ----------------------------------------------------------------------------------
    def _raw_counts(self, theta: float) -> int:
        """Absolute encoder counts of ``theta`` (no offset), saturated to i32."""
        counts = (theta - self.units.zero_offset) * self.units.counts_per_radian
        if not math.isfinite(counts):
            return 0
        return max(cp.INT32_MIN, min(cp.INT32_MAX, round(counts)))

    def _position_counts(self) -> int:
        """Position actual 0x6064, counts (noiseless)."""
        return max(cp.INT32_MIN, min(cp.INT32_MAX,
                                     self._raw_counts(self._theta) + self._offset_counts))

    def _measured_counts(self, *, noisy: bool) -> int:
        counts = self._position_counts()
        if noisy and self._noise_std_counts > 0:
            counts += int(round(self._rng.normal(0.0, self._noise_std_counts)))
        return max(cp.INT32_MIN, min(cp.INT32_MAX, counts))

    def _update_feedback_objects(self) -> None:
        position = self._position_counts()
        self._set(0x6064, 0, position)
        velocity = self.units.velocity_counts_from_rad_s(self._velocity)
        self._set(0x606C, 0, max(cp.INT32_MIN, min(cp.INT32_MAX, velocity)))
        torque = self._torque_permille()
        self._set(0x6077, 0, max(cp.INT16_MIN, min(cp.INT16_MAX, torque)))
        mode = self._get(0x6061)
        demand = (round(self._demand_counts(self._time))
                  if mode == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION else position)
        self._set(0x6062, 0, max(cp.INT32_MIN, min(cp.INT32_MAX, demand)))
        at_rest = abs(self._velocity) < 1e-3
        internal_limit = False
        if mode == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION:
            effective = self._effective_target()
            internal_limit = effective != self._get(0x607A)
            target_reached = (abs(effective - position) <= self._get(0x6067)
                              and at_rest)
            if self._previous_controlword & cp.CW_HALT_BIT:
                target_reached = abs(self._velocity) < 1e-9
            statusword = cp.statusword_for_state(
                self.state, target_reached=target_reached,
                following_error=self._following_error_flag, internal_limit=internal_limit)
        elif mode == dd.MODE_HOMING:
            homing = self._homing is not None
            statusword = cp.statusword_for_state(
                self.state, target_reached=not homing and at_rest,
                drive_follows_target=not homing and self._homing_attained,
                following_error=self._homing_error)
        else:   # profile position and others: held, not simulated
            statusword = cp.statusword_for_state(
                self.state, target_reached=at_rest, drive_follows_target=False,
                following_error=self._following_error_flag)
        self._set(0x6041, 0, statusword)

    def _take_outbox(self) -> list[Frame]:
        frames, self._outbox = self._outbox, []
        return frames
