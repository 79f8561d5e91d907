"""What a CiA 402 drive is and how the bridge configures it: object dictionary, PDO layout,
identity and the boot plan of SDO transfers. Pure: no bus, no threads, no ROS.

A drive is described by its EDS or DCF file, read with the ``canopen`` library's object
dictionary import (:func:`load_object_dictionary`); an empty path means the built-in
description of the simulated drive, :data:`BUILTIN_EDS`, which is what
``drive_sim --write-eds`` writes (:func:`simulated_drive_object_dictionary`).

:func:`boot_plan` turns a drive's dictionary and the bridge's settings into the ordered
list of SDO steps of one boot (checks of device type and identity, then the writes in
CiA 301 order, then the read-back of everything written). It checks everything it can
against the dictionary before a single frame is sent: each object exists, is writable
(or readable, for reads), the value fits its data type and range, each mapped object is
PDO-mappable and each PDO fits in 8 bytes. A problem raises :class:`DeviceFileError`
naming the object and what is wrong.

Objects are named ``0xIIII:SS`` (index, sub-index) in every message.
"""
from __future__ import annotations

import math
import re
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import canopen
from canopen import objectdictionary as cod
from canopen.objectdictionary import datatypes as dt

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.core.validation import show

__all__ = [
    'BUILTIN_EDS', 'DeviceFileError', 'ObjectAddress', 'PdoEntry', 'PdoMapping',
    'PdoLayout', 'DEFAULT_PDO_LAYOUT', 'Identity', 'SdoWrite', 'SdoRead', 'BootSettings',
    'BootPlan', 'boot_plan', 'load_object_dictionary', 'simulated_drive_object_dictionary',
    'write_eds', 'format_address', 'parse_address', 'parse_sdo_write',
    'describe_sdo_abort', 'interpolation_time_period', 'variable',
    'DEVICE_PROFILE_CIA402', 'SIMULATED_DRIVE_IDENTITY', 'HOMING_METHODS',
    'MODE_PROFILE_POSITION', 'MODE_HOMING', 'HomingSettings', 'homing_plan', 'mode_writes',
    'position_limit_writes',
]

#: The built-in description of the simulated drive (what ``drive_sim --write-eds`` writes).
BUILTIN_EDS = Path(__file__).resolve().parent / 'data' / 'canfield_sim_drive.eds'

#: Device profile number of 0x1000 bits 0..15 for a drive (CiA 402).
DEVICE_PROFILE_CIA402 = 402
MODE_PROFILE_POSITION = 1
MODE_HOMING = 6

_RPDO_COMM, _RPDO_MAP = 0x1400, 0x1600
_TPDO_COMM, _TPDO_MAP = 0x1800, 0x1A00
_PDO_COUNT = 4
_COB_ID_INVALID = 0x8000_0000
_RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
_TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
#: Transmission type of every PDO the bridge uses: synchronous, every SYNC.
TRANSMISSION_EVERY_SYNC = 1

_WRITABLE = frozenset({'rw', 'wo', 'rww', 'rwr'})
_READABLE = frozenset({'ro', 'rw', 'rwr', 'rww', 'const'})


class DeviceFileError(ValueError):
    """A drive's description (EDS/DCF) lacks something the bridge needs, or a setting does
    not fit it. The message names the file or object and what is wrong."""


# ======================================================================== addresses
@dataclass(frozen=True, order=True)
class ObjectAddress:
    """An object dictionary entry: 16-bit index, 8-bit sub-index."""

    index: int
    subindex: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.index, int) and 0 <= self.index <= 0xFFFF):
            raise ValueError(f'object index {show(self.index)} must be 0..0xFFFF')
        if not (isinstance(self.subindex, int) and 0 <= self.subindex <= 0xFF):
            raise ValueError(f'object sub-index {show(self.subindex)} must be 0..0xFF')

    def __str__(self) -> str:
        return format_address(self.index, self.subindex)


def format_address(index: int, subindex: int = 0) -> str:
    """``0xIIII:SS``, the way every message names an object."""
    return f'0x{index:04X}:{subindex:02X}'


_ADDRESS = re.compile(r'^\s*(0[xX][0-9A-Fa-f]{1,4}|[0-9]+)\s*(?::\s*(0[xX][0-9A-Fa-f]{1,2}|[0-9]+))?\s*$')


def parse_address(text: str) -> ObjectAddress:
    """Parse ``'0x6041'``, ``'0x1018:1'`` or ``'0x60C2:0x02'`` (sub-index defaults to 0).

    Raises
    ------
    ValueError
        Naming the text that does not parse.
    """
    match = _ADDRESS.match(text) if isinstance(text, str) else None
    if match is None:
        raise ValueError(f'object {show(text)} is not of the form 0xIIII or 0xIIII:SS')
    return ObjectAddress(int(match.group(1), 0), int(match.group(2) or '0', 0))


def parse_sdo_write(text: str) -> tuple[ObjectAddress, int]:
    """Parse one extra SDO write, ``'0x2000:0=1500'`` or ``'0x2001=0x10'`` (integers only)."""
    if not isinstance(text, str) or text.count('=') != 1:
        raise ValueError(f'SDO write {show(text)} is not of the form 0xIIII:SS=VALUE')
    address_text, value_text = text.split('=')
    address = parse_address(address_text)
    try:
        value = int(value_text.strip(), 0)
    except ValueError:
        raise ValueError(f'SDO write {show(text)}: value {show(value_text.strip())} is not an '
                         'integer (decimal or 0x hex)') from None
    return address, value


# ======================================================================== dictionary
def variable(od: cod.ObjectDictionary, index: int, subindex: int = 0) -> cod.ODVariable:
    """The variable at ``index:subindex`` of ``od``.

    Raises
    ------
    DeviceFileError
        The object or sub-index is not in the dictionary.
    """
    if index not in od:
        raise DeviceFileError(f'object {format_address(index, subindex)} does not exist in '
                              'the drive description')
    entry = od[index]
    if isinstance(entry, cod.ODVariable):
        if subindex != 0:
            raise DeviceFileError(f'object {format_address(index, subindex)}: 0x{index:04X} '
                                  'is a plain variable with no sub-index '
                                  f'{subindex}')
        return entry
    # ODArray makes up any sub-index on lookup: ask what the file declared.
    declared = getattr(entry, 'subindices', entry)
    if subindex not in declared:
        raise DeviceFileError(f'object {format_address(index, subindex)}: sub-index '
                              f'{subindex} does not exist in the drive description')
    return entry[subindex]


def _bits(var: cod.ODVariable) -> int:
    fmt = None if var.data_type is None else cod.ODVariable.STRUCT_TYPES.get(var.data_type)
    if fmt is None:
        raise DeviceFileError(f'object {format_address(var.index, var.subindex)} has data '
                              f'type 0x{var.data_type or 0:04X}, which is not a number the '
                              'bridge can use')
    return 8 * fmt.size


def _value_range(var: cod.ODVariable) -> tuple[int, int]:
    bits = _bits(var)
    if var.data_type in dt.SIGNED_TYPES:
        low, high = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    else:
        low, high = 0, (1 << bits) - 1
    if var.min is not None:
        low = max(low, int(var.min))
    if var.max is not None:
        high = min(high, int(var.max))
    return low, high


def load_object_dictionary(path: str | Path, node_id: int) -> cod.ObjectDictionary:
    """Read a drive's EDS or DCF (``''``: the built-in simulated drive) for ``node_id``.

    ``$NODEID`` in the file is replaced by ``node_id``. A DCF's ``ParameterValue`` entries
    land in each variable's ``.value`` (the stored values :func:`boot_plan` writes).

    Raises
    ------
    DeviceFileError
        The file does not exist, is not an EDS/DCF, or does not parse (with the reason).
    """
    cp.validate_node_id(node_id)
    source = BUILTIN_EDS if str(path) == '' else Path(path)
    if source.suffix.lower() not in ('.eds', '.dcf'):
        raise DeviceFileError(f'device file {show(str(source))} is not an EDS or DCF '
                              '(expected the extension .eds or .dcf)')
    if not source.is_file():
        raise DeviceFileError(f'device file {show(str(source))} does not exist')
    try:
        return canopen.import_od(str(source), node_id)
    except (cod.ObjectDictionaryError, ValueError, KeyError, OSError) as error:
        raise DeviceFileError(f'device file {show(str(source))} cannot be read: '
                              f'{type(error).__name__}: {error}') from error
    except Exception as error:  # noqa: BLE001 - configparser & co. raise many kinds
        raise DeviceFileError(f'device file {show(str(source))} cannot be read: '
                              f'{type(error).__name__}: {error}') from error


# ======================================================================== PDO layout
@dataclass(frozen=True)
class PdoEntry:
    """One mapped object of a PDO: address and length in bits."""

    address: ObjectAddress
    bits: int

    @property
    def mapping_value(self) -> int:
        """The 32-bit mapping entry ``index << 16 | subindex << 8 | bits``."""
        return (self.address.index << 16) | (self.address.subindex << 8) | self.bits


@dataclass(frozen=True)
class PdoMapping:
    """One PDO of the layout, checked against a drive's dictionary.

    Attributes
    ----------
    direction : str
        ``'rpdo'`` (master → drive) or ``'tpdo'`` (drive → master).
    number : int
        1..4 (RPDO1 is 0x1400/0x1600, TPDO1 0x1800/0x1A00, ...).
    entries : tuple of PdoEntry
        Mapped objects in frame order.
    signed : tuple of bool
        Whether each entry is a signed integer.
    """

    direction: str
    number: int
    entries: tuple[PdoEntry, ...]
    signed: tuple[bool, ...]
    _struct: struct.Struct = field(repr=False, compare=False, default=struct.Struct('<'))

    @property
    def name(self) -> str:
        """``'RPDO1'``, ``'TPDO2'``, ..."""
        return f'{self.direction.upper()}{self.number}'

    @property
    def communication_index(self) -> int:
        """Index of the PDO's communication parameters (0x1400.. or 0x1800..)."""
        return (_RPDO_COMM if self.direction == 'rpdo' else _TPDO_COMM) + self.number - 1

    @property
    def mapping_index(self) -> int:
        """Index of the PDO's mapping parameters (0x1600.. or 0x1A00..)."""
        return (_RPDO_MAP if self.direction == 'rpdo' else _TPDO_MAP) + self.number - 1

    def cob_id(self, node_id: int) -> int:
        """The predefined connection set's COB-ID of this PDO for ``node_id``."""
        bases = _RPDO_BASES if self.direction == 'rpdo' else _TPDO_BASES
        return bases[self.number - 1] + node_id

    @property
    def length(self) -> int:
        """Data bytes of the frame (0..8)."""
        return self._struct.size

    @property
    def addresses(self) -> tuple[ObjectAddress, ...]:
        """The mapped objects' addresses, in frame order."""
        return tuple(e.address for e in self.entries)

    def encode(self, values: Sequence[int]) -> bytes:
        """Frame data from one integer per entry (in entry order)."""
        return self._struct.pack(*values)

    def decode(self, data: bytes | bytearray | memoryview) -> tuple[int, ...]:
        """One integer per entry from frame data.

        Raises
        ------
        canopen_protocol.ProtocolError
            ``data`` is not :attr:`length` bytes long.
        """
        if len(data) != self._struct.size:
            raise cp.ProtocolError(f'{self.name}: {len(data)} data bytes, expected '
                                   f'{self._struct.size}')
        return self._struct.unpack(bytes(data))


_STRUCT_CODES = {(8, False): 'B', (16, False): 'H', (32, False): 'I',
                 (8, True): 'b', (16, True): 'h', (32, True): 'i'}


def _make_mapping(direction: str, number: int, addresses: Sequence[ObjectAddress],
                  od: cod.ObjectDictionary) -> PdoMapping:
    entries, signed, codes = [], [], []
    for address in addresses:
        var = variable(od, address.index, address.subindex)
        if not var.pdo_mappable:
            raise DeviceFileError(f'{direction.upper()}{number}: object {address} '
                                  f'({var.name}) is not PDO-mappable in the drive '
                                  'description')
        access = var.access_type
        if direction == 'rpdo' and access not in _WRITABLE:
            raise DeviceFileError(f'RPDO{number}: object {address} ({var.name}) is '
                                  f'{access}, not writable: it cannot be received')
        if direction == 'tpdo' and access not in _READABLE:
            raise DeviceFileError(f'TPDO{number}: object {address} ({var.name}) is '
                                  f'{access}, not readable: it cannot be sent')
        bits = _bits(var)
        is_signed = var.data_type in dt.SIGNED_TYPES
        code = _STRUCT_CODES.get((bits, is_signed))
        if code is None:
            raise DeviceFileError(f'{direction.upper()}{number}: object {address} has '
                                  f'{bits} bits; the bridge maps 8, 16 and 32-bit integers')
        entries.append(PdoEntry(address, bits))
        signed.append(is_signed)
        codes.append(code)
    total = sum(e.bits for e in entries)
    if total > 64:
        raise DeviceFileError(f'{direction.upper()}{number}: {total} bits mapped '
                              f'({", ".join(str(a) for a in addresses)}); a CAN frame '
                              'carries at most 64')
    return PdoMapping(direction, number, tuple(entries), tuple(signed),
                      struct.Struct('<' + ''.join(codes)))


@dataclass(frozen=True)
class PdoLayout:
    """Which objects each PDO carries, as addresses (checked later against a dictionary).

    Attributes
    ----------
    rpdos, tpdos : tuple of tuple of ObjectAddress
        RPDO1.. and TPDO1.. in order; an empty tuple leaves that PDO disabled. The bridge
        needs controlword 0x6040 and target position 0x607A in the RPDOs, statusword
        0x6041 and position actual 0x6064 in the TPDOs; torque actual 0x6077 and velocity
        actual 0x606C are used when mapped.
    """

    rpdos: tuple[tuple[ObjectAddress, ...], ...]
    tpdos: tuple[tuple[ObjectAddress, ...], ...]

    REQUIRED_RPDO = (ObjectAddress(0x6040), ObjectAddress(0x607A))
    REQUIRED_TPDO = (ObjectAddress(0x6041), ObjectAddress(0x6064))

    def __post_init__(self) -> None:
        for kind, pdos in (('rpdo', self.rpdos), ('tpdo', self.tpdos)):
            if len(pdos) > _PDO_COUNT:
                raise ValueError(f'{len(pdos)} {kind.upper()}s configured; at most '
                                 f'{_PDO_COUNT}')
            seen: set[ObjectAddress] = set()
            for pdo in pdos:
                for address in pdo:
                    if address in seen:
                        raise ValueError(f'object {address} is mapped twice in the '
                                         f'{kind.upper()}s')
                    seen.add(address)
            required = self.REQUIRED_RPDO if kind == 'rpdo' else self.REQUIRED_TPDO
            missing = [str(a) for a in required if a not in seen]
            if missing:
                raise ValueError(f'the {kind.upper()}s must carry {", ".join(missing)} '
                                 f'(mapped: {", ".join(str(a) for a in sorted(seen)) or "none"})')

    @classmethod
    def from_strings(cls, rpdos: Sequence[Sequence[str]],
                     tpdos: Sequence[Sequence[str]]) -> PdoLayout:
        """From parameter lists like ``[['0x6040', '0x607A'], []]``."""
        return cls(tuple(tuple(parse_address(a) for a in pdo) for pdo in rpdos),
                   tuple(tuple(parse_address(a) for a in pdo) for pdo in tpdos))

    def mappings(self, od: cod.ObjectDictionary) -> tuple[list[PdoMapping], list[PdoMapping]]:
        """The RPDO and TPDO mappings in use (non-empty ones), checked against ``od``."""
        rpdos = [_make_mapping('rpdo', i + 1, pdo, od)
                 for i, pdo in enumerate(self.rpdos) if pdo]
        tpdos = [_make_mapping('tpdo', i + 1, pdo, od)
                 for i, pdo in enumerate(self.tpdos) if pdo]
        for mapping in rpdos + tpdos:
            for index in (mapping.communication_index, mapping.mapping_index):
                if index not in od:
                    raise DeviceFileError(f'{mapping.name}: the drive description has no '
                                          f'object 0x{index:04X}')
        return rpdos, tpdos

    def traffic_frames(self) -> tuple[int, int]:
        """(RPDO frames, TPDO frames) per drive per SYNC."""
        return sum(1 for p in self.rpdos if p), sum(1 for p in self.tpdos if p)


#: Default layout: RPDO1 = controlword + target position (6 bytes), RPDO2 = velocity
#: offset 0x60B1 (4 bytes, the feed-forward of cyclic synchronous position); TPDO1 =
#: statusword + position actual + torque actual (8 bytes). Velocity actual is optional
#: (TPDO2). One SYNC cycle with three drives: SYNC + 6 RPDO + 3 TPDO = 10 frames.
DEFAULT_PDO_LAYOUT = PdoLayout(
    rpdos=((ObjectAddress(0x6040), ObjectAddress(0x607A)), (ObjectAddress(0x60B1),)),
    tpdos=((ObjectAddress(0x6041), ObjectAddress(0x6064), ObjectAddress(0x6077)),))


# ======================================================================== boot plan
@dataclass(frozen=True)
class Identity:
    """Identity object 0x1018 sub 1..3; 0 means "not checked"."""

    vendor_id: int = 0
    product_code: int = 0
    revision: int = 0

    FIELDS = (('vendor_id', 1, 'vendor id'), ('product_code', 2, 'product code'),
              ('revision', 3, 'revision number'))

    @classmethod
    def from_dictionary(cls, od: cod.ObjectDictionary) -> Identity:
        """The identity a description declares (its 0x1018 defaults; 0 where absent)."""
        values = {}
        for attr, sub, _ in cls.FIELDS:
            try:
                var = variable(od, 0x1018, sub)
            except DeviceFileError:
                values[attr] = 0
                continue
            value = var.value if var.value is not None else var.default
            values[attr] = int(value) if isinstance(value, int) else 0
        return cls(**values)

    def overridden(self, vendor_id: int = -1, product_code: int = -1,
                   revision: int = -1) -> Identity:
        """This identity with each field replaced where the override is ≥ 0 (-1 keeps it)."""
        values = {}
        for attr, _, label in self.FIELDS:
            override = {'vendor_id': vendor_id, 'product_code': product_code,
                        'revision': revision}[attr]
            if not (isinstance(override, int) and -1 <= override <= cp.UINT32_MAX):
                raise ValueError(f'expected {label} {show(override)} must be -1 (from the '
                                 'device file), 0 (not checked) or a u32')
            values[attr] = getattr(self, attr) if override < 0 else override
        return Identity(**values)


@dataclass(frozen=True)
class SdoWrite:
    """One SDO download of the boot: object, value, and why it is written."""

    address: ObjectAddress
    value: int
    size: int            # bytes
    signed: bool
    purpose: str
    read_back: bool = True

    def data(self) -> bytes:
        """The value as the download's little-endian data bytes."""
        return self.value.to_bytes(self.size, 'little', signed=self.signed)


@dataclass(frozen=True)
class SdoRead:
    """One SDO upload of the boot; ``expected`` checked by the booter (None: informational)."""

    address: ObjectAddress
    size: int
    signed: bool
    purpose: str
    expected: int | None = None
    mask: int | None = None

    def value(self, data: bytes) -> int:
        """The uploaded ``data`` as an integer (little-endian, ``signed``)."""
        return int.from_bytes(data[:self.size], 'little', signed=self.signed)


@dataclass(frozen=True)
class BootSettings:
    """What the bridge configures in one drive.

    Attributes
    ----------
    master_node_id : int
        Node id of the bridge's heartbeat (consumed by the drive, 0x1016).
    master_heartbeat_timeout_ms : int
        Consumer heartbeat time of the drive, ms (0x1016 sub 1 low 16 bits).
    heartbeat_period_ms : int
        Producer heartbeat time of the drive, ms (0x1017).
    sync_period : float
        SYNC period, s (0x60C2 interpolation time period).
    following_error_window : int
        0x6065, counts.
    following_error_timeout_ms : int
        0x6066, ms.
    position_limits_counts : tuple of int
        Software position limits 0x607D sub 1 (min), sub 2 (max), counts.
    identity : Identity
        Expected identity (0 fields are not checked).
    extra_writes : tuple of (ObjectAddress, int)
        Written after everything else, in order.
    """

    master_node_id: int
    master_heartbeat_timeout_ms: int
    heartbeat_period_ms: int
    sync_period: float
    following_error_window: int
    following_error_timeout_ms: int
    position_limits_counts: tuple[int, int]
    identity: Identity = Identity()
    extra_writes: tuple[tuple[ObjectAddress, int], ...] = ()


@dataclass(frozen=True)
class BootPlan:
    """The SDO steps of one drive's boot, in order, and the PDOs it sets up.

    Attributes
    ----------
    checks : tuple of SdoRead
        Device type and identity, read before anything is written.
    writes : tuple of SdoWrite
        In CiA 301 order.
    verify : tuple of SdoRead
        Read-back after the writes (the final value of every object written, and 0x6061).
    rpdos, tpdos : tuple of PdoMapping
        The PDOs in use.
    """

    checks: tuple[SdoRead, ...]
    writes: tuple[SdoWrite, ...]
    verify: tuple[SdoRead, ...]
    rpdos: tuple[PdoMapping, ...]
    tpdos: tuple[PdoMapping, ...]

    @property
    def transfers(self) -> int:
        """SDO transfers of one boot."""
        return len(self.checks) + len(self.writes) + len(self.verify)


def interpolation_time_period(period: float) -> tuple[int, int]:
    """0x60C2 (sub 1 value, sub 2 index) with ``value · 10**index`` s = ``period``.

    Raises
    ------
    ValueError
        ``period`` has no exact u8 · 10^k form with k in -6..0.
    """
    if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
        raise ValueError(f'sync_period = {show(period)} must be a finite number > 0')
    for exponent in range(0, -7, -1):
        value = period / 10.0 ** exponent
        rounded = round(value)
        if 1 <= rounded <= 255 and math.isclose(value, rounded, rel_tol=1e-9):
            return rounded, exponent
    raise ValueError(f'sync_period = {show(period)} s has no interpolation time period '
                     'form value·10^index with value 1..255')


def _write(od: cod.ObjectDictionary, index: int, subindex: int, value: int, purpose: str,
           *, read_back: bool = True) -> SdoWrite:
    address = ObjectAddress(index, subindex)
    var = variable(od, index, subindex)
    if var.access_type not in _WRITABLE:
        raise DeviceFileError(f'object {address} ({var.name}) is {var.access_type} in the '
                              f'drive description, not writable; needed for {purpose}')
    low, high = _value_range(var)
    if not (isinstance(value, int) and low <= value <= high):
        raise DeviceFileError(f'object {address} ({var.name}): value {value} for {purpose} '
                              f'is outside its range [{low}, {high}]')
    bits = _bits(var)
    return SdoWrite(address, value, bits // 8, var.data_type in dt.SIGNED_TYPES, purpose,
                    read_back and var.access_type in _READABLE)


def _read(od: cod.ObjectDictionary, index: int, subindex: int, purpose: str,
          expected: int | None = None, mask: int | None = None) -> SdoRead:
    address = ObjectAddress(index, subindex)
    var = variable(od, index, subindex)
    if var.access_type not in _READABLE:
        raise DeviceFileError(f'object {address} ({var.name}) is {var.access_type}, not '
                              f'readable; needed for {purpose}')
    return SdoRead(address, _bits(var) // 8, var.data_type in dt.SIGNED_TYPES, purpose,
                   expected, mask)


def _pdo_writes(od: cod.ObjectDictionary, mapping: PdoMapping | None, direction: str,
                number: int, node_id: int) -> list[SdoWrite]:
    """Disable, (re)map and enable one PDO; only disable it when ``mapping`` is None."""
    comm = (_RPDO_COMM if direction == 'rpdo' else _TPDO_COMM) + number - 1
    mapping_index = (_RPDO_MAP if direction == 'rpdo' else _TPDO_MAP) + number - 1
    name = f'{direction.upper()}{number}'
    bases = _RPDO_BASES if direction == 'rpdo' else _TPDO_BASES
    cob_id = bases[number - 1] + node_id
    if mapping is None:
        return [_write(od, comm, 1, cob_id | _COB_ID_INVALID, f'{name} off (not used)')]
    writes = [_write(od, comm, 1, cob_id | _COB_ID_INVALID, f'{name} off while mapping',
                     read_back=False),
              _write(od, comm, 2, TRANSMISSION_EVERY_SYNC, f'{name} synchronous, every SYNC'),
              _write(od, mapping_index, 0, 0, f'{name} mapping cleared', read_back=False)]
    for i, entry in enumerate(mapping.entries, start=1):
        writes.append(_write(od, mapping_index, i, entry.mapping_value,
                             f'{name} entry {i}: {entry.address} ({entry.bits} bits)'))
    writes.append(_write(od, mapping_index, 0, len(mapping.entries),
                         f'{name} maps {len(mapping.entries)} objects'))
    writes.append(_write(od, comm, 1, cob_id, f'{name} on, COB-ID 0x{cob_id:03X}'))
    return writes


def boot_plan(od: cod.ObjectDictionary, node_id: int, settings: BootSettings,
              layout: PdoLayout = DEFAULT_PDO_LAYOUT) -> BootPlan:
    """The SDO steps that configure one drive for the bridge, checked against ``od``.

    Order (CiA 301, as ros2_canopen's master): device type and identity checks; consumer
    heartbeat 0x1016, producer heartbeat 0x1017; each RPDO then each TPDO (disable its
    COB-ID, transmission type 1, mapping count 0, entries, count n, enable), and every
    other PDO the drive has disabled; mode of operation 0x6060 = 8; interpolation time
    period 0x60C2; following error window 0x6065 and time-out 0x6066; software position
    limits 0x607D; a DCF's stored parameter values; ``settings.extra_writes``. Then the
    read-back of the final value of each object written, and 0x6061 = 8.

    Raises
    ------
    DeviceFileError
        Naming the object and the problem, before anything is sent.
    """
    cp.validate_node_id(node_id)
    rpdos, tpdos = layout.mappings(od)
    checks = [_read(od, 0x1000, 0, 'device type (must be CiA 402)',
                    DEVICE_PROFILE_CIA402, 0xFFFF)]
    for attr, sub, label in Identity.FIELDS:
        expected = getattr(settings.identity, attr)
        if expected:
            checks.append(_read(od, 0x1018, sub, f'identity: {label}', expected))

    writes: list[SdoWrite] = []
    consumer = (settings.master_node_id << 16) | settings.master_heartbeat_timeout_ms
    writes.append(_write(od, 0x1016, 1, consumer,
                         f'consumer heartbeat: node {settings.master_node_id} every '
                         f'{settings.master_heartbeat_timeout_ms} ms at most'))
    writes.append(_write(od, 0x1017, 0, settings.heartbeat_period_ms,
                         f'producer heartbeat every {settings.heartbeat_period_ms} ms'))
    used = {('rpdo', m.number): m for m in rpdos} | {('tpdo', m.number): m for m in tpdos}
    for direction in ('rpdo', 'tpdo'):
        base = _RPDO_COMM if direction == 'rpdo' else _TPDO_COMM
        for number in range(1, _PDO_COUNT + 1):
            mapping = used.get((direction, number))
            if mapping is None and (base + number - 1) not in od:
                continue
            writes.extend(_pdo_writes(od, mapping, direction, number, node_id))
    writes.append(_write(od, 0x6060, 0, cp.MODE_CYCLIC_SYNCHRONOUS_POSITION,
                         'mode of operation: cyclic synchronous position'))
    value, exponent = interpolation_time_period(settings.sync_period)
    writes.append(_write(od, 0x60C2, 1, value, f'interpolation period {value}'))
    writes.append(_write(od, 0x60C2, 2, exponent, f'interpolation period ·10^{exponent} s'))
    writes.append(_write(od, 0x6065, 0, settings.following_error_window,
                         'following error window (counts)'))
    writes.append(_write(od, 0x6066, 0, settings.following_error_timeout_ms,
                         'following error time-out (ms)'))
    writes.extend(position_limit_writes(od, *settings.position_limits_counts))

    written = {w.address for w in writes}
    for var in _variables(od):
        address = ObjectAddress(var.index, var.subindex)
        if var.value is None or address in written or var.access_type not in _WRITABLE:
            continue
        if _RPDO_COMM <= var.index < _TPDO_MAP + 0x200:
            continue  # PDO parameters belong to the layout (and are refused while valid)
        if not isinstance(var.value, int) or var.data_type not in cod.ODVariable.STRUCT_TYPES:
            continue
        writes.append(_write(od, var.index, var.subindex, int(var.value),
                             'stored parameter value of the DCF'))
    for address, extra_value in settings.extra_writes:
        writes.append(_write(od, address.index, address.subindex, extra_value,
                             'extra write from the configuration'))

    final: dict[ObjectAddress, SdoWrite] = {}
    for w in writes:
        final.pop(w.address, None)
        final[w.address] = w
    verify = [SdoRead(w.address, w.size, w.signed, f'read-back: {w.purpose}', w.value)
              for w in final.values() if w.read_back]
    verify.append(_read(od, 0x6061, 0, 'mode of operation display',
                        cp.MODE_CYCLIC_SYNCHRONOUS_POSITION))
    return BootPlan(tuple(checks), tuple(writes), tuple(verify), tuple(rpdos), tuple(tpdos))


@dataclass(frozen=True)
class HomingSettings:
    """CiA 402 homing of a drive with an incremental encoder (written before homing).

    Attributes
    ----------
    method : int
        0x6098 (e.g. 35 or 37: the current position is home; 19: home switch). 0 means
        the drive has an absolute encoder and is never homed.
    offset : int
        0x607C home offset: position actual at the home position, counts.
    speed_switch, speed_zero : int
        0x6099 sub 1 and 2: speeds during the search for the switch and for zero,
        counts/s.
    acceleration : int
        0x609A, counts/s².
    """

    method: int = 0
    offset: int = 0
    speed_switch: int = 0
    speed_zero: int = 0
    acceleration: int = 0

    @property
    def needed(self) -> bool:
        """Whether the drive homes at all (method 0: no homing)."""
        return self.method != 0


def homing_plan(od: cod.ObjectDictionary, homing: HomingSettings) -> tuple[SdoWrite, ...]:
    """The SDO writes that prepare a homing run: method, offset, speeds, acceleration,
    then mode of operation 0x6060 = 6 (homing), all checked against ``od``.

    Raises
    ------
    DeviceFileError
        An object is missing, not writable, or the value is out of its range.
    """
    return (
        _write(od, 0x6098, 0, homing.method, f'homing method {homing.method}'),
        _write(od, 0x607C, 0, homing.offset, 'home offset (counts)'),
        _write(od, 0x6099, 1, homing.speed_switch, 'homing speed, search for switch'),
        _write(od, 0x6099, 2, homing.speed_zero, 'homing speed, search for zero'),
        _write(od, 0x609A, 0, homing.acceleration, 'homing acceleration'),
        _write(od, 0x6060, 0, MODE_HOMING, 'mode of operation: homing'))


def position_limit_writes(od: cod.ObjectDictionary, low: int, high: int
                          ) -> tuple[SdoWrite, SdoWrite]:
    """Write the software position limits 0x607D sub 1 (min) and sub 2 (max), counts.

    Raises
    ------
    DeviceFileError
        ``low > high``, or an object is missing, not writable or the value out of range.
    """
    if low > high:
        raise DeviceFileError(f'software position limits: min {low} > max {high} counts')
    return (_write(od, 0x607D, 1, low, 'software position limit min (counts)'),
            _write(od, 0x607D, 2, high, 'software position limit max (counts)'))


def mode_writes(od: cod.ObjectDictionary, mode: int) -> tuple[SdoWrite, SdoRead]:
    """Write 0x6060 = ``mode`` and the read of 0x6061 that confirms it."""
    return (_write(od, 0x6060, 0, mode, f'mode of operation {mode}'),
            _read(od, 0x6061, 0, 'mode of operation display', mode))


def _variables(od: cod.ObjectDictionary) -> Iterable[cod.ODVariable]:
    for index in sorted(od.indices if hasattr(od, 'indices') else od):
        entry = od[index]
        if isinstance(entry, cod.ODVariable):
            yield entry
        else:
            for sub in sorted(entry.subindices if hasattr(entry, 'subindices') else entry):
                yield entry[sub]


# ======================================================================== SDO aborts
_ABORT_CODES: dict[int, str] = {
    0x0503_0000: 'toggle bit not alternated',
    0x0504_0000: 'SDO protocol timed out',
    0x0504_0001: 'client/server command specifier not valid or unknown',
    0x0504_0002: 'invalid block size (block mode only)',
    0x0504_0003: 'invalid sequence number (block mode only)',
    0x0504_0004: 'CRC error (block mode only)',
    0x0504_0005: 'out of memory',
    0x0601_0000: 'unsupported access to an object',
    0x0601_0001: 'attempt to read a write only object',
    0x0601_0002: 'attempt to write a read only object',
    0x0602_0000: 'object does not exist in the object dictionary',
    0x0604_0041: 'object cannot be mapped to the PDO',
    0x0604_0042: 'the number and length of the objects to be mapped would exceed the '
                 'PDO length',
    0x0604_0043: 'general parameter incompatibility',
    0x0604_0047: 'general internal incompatibility in the device',
    0x0606_0000: 'access failed due to a hardware error',
    0x0607_0010: 'data type does not match, length of service parameter does not match',
    0x0607_0012: 'data type does not match, length of service parameter too high',
    0x0607_0013: 'data type does not match, length of service parameter too low',
    0x0609_0011: 'sub-index does not exist',
    0x0609_0030: 'invalid value for parameter (download only)',
    0x0609_0031: 'value of parameter written too high (download only)',
    0x0609_0032: 'value of parameter written too low (download only)',
    0x0609_0036: 'maximum value is less than minimum value',
    0x060A_0023: 'resource not available: SDO connection',
    0x0800_0000: 'general error',
    0x0800_0020: 'data cannot be transferred or stored to the application',
    0x0800_0021: 'data cannot be transferred or stored to the application because of '
                 'local control',
    0x0800_0022: 'data cannot be transferred or stored to the application because of '
                 'the present device state',
    0x0800_0023: 'object dictionary dynamic generation fails or no object dictionary is '
                 'present',
    0x0800_0024: 'no data available',
}


def describe_sdo_abort(code: int) -> str:
    """CiA 301 meaning of an SDO abort code (every code of CiA 301 table 22)."""
    text = _ABORT_CODES.get(code)
    if text is not None:
        return text
    if code >> 24 == 0x06 or code >> 24 == 0x08:
        return f'unknown abort code of class 0x{code >> 16:04X} (not in CiA 301)'
    return 'unknown abort code (not in CiA 301)'


# ======================================================================== the simulated drive
#: Identity of the simulated drive (0x1018 sub 1..3).
SIMULATED_DRIVE_IDENTITY = Identity(vendor_id=0x0000_0CF1, product_code=0x0000_0402,
                                    revision=0x0001_0000)
#: Homing methods the simulated drive supports: 35/37 (current position is home) and 19
#: (home switch, positive direction; the switch is active above its angle).
HOMING_METHODS = (19, 35, 37)


def _var(name: str, index: int, subindex: int, data_type: int, access: str,
         default: int | str | None, *, mappable: bool = False, low: int | None = None,
         high: int | None = None, relative: bool = False) -> cod.ODVariable:
    var = cod.ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    # canopen annotates default as int, but a string variable's default is a str; its EDS
    # import sets default_raw (the text of DefaultValue) without declaring it, and its
    # export writes it when present.
    var.default = default  # type: ignore[assignment]
    if relative and isinstance(default, int):
        var.default_raw = f'$NODEID+0x{default:X}'  # type: ignore[attr-defined]
        var.relative = True
    elif isinstance(default, int) and default < 0:
        # canopen's EDS export writes integers as 0x%X, which a negative cannot be.
        var.default_raw = str(default)  # type: ignore[attr-defined]
    var.pdo_mappable = mappable
    var.min, var.max = low, high
    return var


def simulated_drive_object_dictionary(node_id: int | None = None) -> cod.ObjectDictionary:
    """The simulated drive's object dictionary, with its factory defaults.

    The defaults are deliberately not what the bridge needs (mode of operation 1 =
    profile position, TPDOs asynchronous with no event timer, so silent, heartbeat
    producer off, no consumer heartbeat): nothing works unless the boot wrote it.

    Parameters
    ----------
    node_id : int or None
        Node id substituted into the COB-ID defaults; None keeps them relative
        (``$NODEID+...``) as in the EDS.
    """
    U8, U16, U32 = dt.UNSIGNED8, dt.UNSIGNED16, dt.UNSIGNED32
    I8, I16, I32 = dt.INTEGER8, dt.INTEGER16, dt.INTEGER32
    od = cod.ObjectDictionary()
    od.node_id = node_id
    od.bitrate = 1_000_000
    info = od.device_information
    info.vendor_name = 'canfield_ros'
    info.vendor_number = SIMULATED_DRIVE_IDENTITY.vendor_id
    info.product_name = 'canfield simulated CiA 402 drive'
    info.product_number = SIMULATED_DRIVE_IDENTITY.product_code
    info.revision_number = SIMULATED_DRIVE_IDENTITY.revision
    info.order_code = 'canfield-sim-402'
    info.simple_boot_up_master = False
    info.simple_boot_up_slave = True
    info.granularity = 8
    info.dynamic_channels_supported = False
    info.group_messaging = False
    # PDO counts; canopen annotates these two as bool by mistake (its EDS import reads ints).
    info.nr_of_RXPDO = 2  # type: ignore[assignment]
    info.nr_of_TXPDO = 2  # type: ignore[assignment]
    info.LSS_supported = False
    info.allowed_baudrates = {1_000_000, 500_000, 250_000, 125_000}

    def plain(var: cod.ODVariable) -> None:
        od.add_object(var)

    def compound(kind: type, name: str, index: int, members: Sequence[cod.ODVariable]
                 ) -> None:
        obj = kind(name, index)
        for member in members:
            obj.add_member(member)
        od.add_object(obj)

    def count(index: int, n: int, access: str = 'ro') -> cod.ODVariable:
        return _var('Highest sub-index supported', index, 0, U8, access, n)

    rel = node_id is None

    def cob(value: int) -> int:
        return value if rel else value + node_id  # type: ignore[operator]

    plain(_var('Device type', 0x1000, 0, U32, 'ro', 0x0002_0192))
    plain(_var('Error register', 0x1001, 0, U8, 'ro', 0, mappable=True))
    plain(_var('Manufacturer device name', 0x1008, 0, dt.VISIBLE_STRING, 'const',
               'canfield simulated CiA 402 servo drive'))
    plain(_var('Manufacturer software version', 0x100A, 0, dt.VISIBLE_STRING, 'const',
               'canfield_ros drive_sim 2'))
    compound(cod.ODArray, 'Consumer heartbeat time', 0x1016, [
        count(0x1016, 1),
        _var('Consumer heartbeat time 1', 0x1016, 1, U32, 'rw', 0)])
    plain(_var('Producer heartbeat time', 0x1017, 0, U16, 'rw', 0))
    compound(cod.ODRecord, 'Identity object', 0x1018, [
        count(0x1018, 4),
        _var('Vendor-ID', 0x1018, 1, U32, 'ro', SIMULATED_DRIVE_IDENTITY.vendor_id),
        _var('Product code', 0x1018, 2, U32, 'ro', SIMULATED_DRIVE_IDENTITY.product_code),
        _var('Revision number', 0x1018, 3, U32, 'ro', SIMULATED_DRIVE_IDENTITY.revision),
        _var('Serial number', 0x1018, 4, U32, 'ro', 0)])
    for n in range(2):
        rpdo_cob = cob(_RPDO_BASES[n]) | (0 if n == 0 else _COB_ID_INVALID)
        comm = _RPDO_COMM + n
        compound(cod.ODRecord, f'RPDO{n + 1} communication parameter', comm, [
            count(comm, 2),
            _var('COB-ID used by RPDO', comm, 1, U32, 'rw', rpdo_cob, relative=rel),
            _var('Transmission type', comm, 2, U8, 'rw', 255)])
        tpdo_cob = cob(_TPDO_BASES[n])
        comm = _TPDO_COMM + n
        compound(cod.ODRecord, f'TPDO{n + 1} communication parameter', comm, [
            count(comm, 5),
            _var('COB-ID used by TPDO', comm, 1, U32, 'rw', tpdo_cob, relative=rel),
            _var('Transmission type', comm, 2, U8, 'rw', 255),
            _var('Inhibit time', comm, 3, U16, 'rw', 0),
            _var('Event timer', comm, 5, U16, 'rw', 0)])
    factory_maps = {
        _RPDO_MAP: (0x6040_0010, 0x607A_0020), _RPDO_MAP + 1: (),
        _TPDO_MAP: (0x6041_0010, 0x6064_0020), _TPDO_MAP + 1: (0x606C_0020, 0x6077_0010)}
    for index, entries in factory_maps.items():
        direction = 'RPDO' if index < _TPDO_MAP else 'TPDO'
        number = index - (_RPDO_MAP if index < _TPDO_MAP else _TPDO_MAP) + 1
        members = [_var('Number of mapped objects', index, 0, U8, 'rw', len(entries),
                        low=0, high=8)]
        for sub in range(1, 9):
            value = entries[sub - 1] if sub <= len(entries) else 0
            members.append(_var(f'Mapping entry {sub}', index, sub, U32, 'rw', value))
        compound(cod.ODRecord, f'{direction}{number} mapping parameter', index, members)
    plain(_var('Current limit (vendor)', 0x2000, 0, U16, 'rw', 3000, low=0, high=20000))
    plain(_var('Position loop gain (vendor)', 0x2001, 0, U32, 'rw', 100))
    plain(_var('Home switch angle (vendor, µrad)', 0x2002, 0, I32, 'rw', 0))
    plain(_var('Device label (vendor)', 0x2003, 0, dt.VISIBLE_STRING, 'rw',
               'canfield drive'))
    plain(_var('Error code', 0x603F, 0, U16, 'ro', 0, mappable=True))
    plain(_var('Controlword', 0x6040, 0, U16, 'rww', 0, mappable=True))
    plain(_var('Statusword', 0x6041, 0, U16, 'ro', 0, mappable=True))
    plain(_var('Quick stop option code', 0x605A, 0, I16, 'rw', 2, low=0, high=2))
    plain(_var('Modes of operation', 0x6060, 0, I8, 'rw', MODE_PROFILE_POSITION,
               mappable=True))
    plain(_var('Modes of operation display', 0x6061, 0, I8, 'ro', MODE_PROFILE_POSITION,
               mappable=True))
    plain(_var('Position demand value', 0x6062, 0, I32, 'ro', 0, mappable=True))
    plain(_var('Position actual value', 0x6064, 0, I32, 'ro', 0, mappable=True))
    plain(_var('Following error window', 0x6065, 0, U32, 'rw', 20000))
    plain(_var('Following error time out', 0x6066, 0, U16, 'rw', 10))
    plain(_var('Position window', 0x6067, 0, U32, 'rw', 100))
    plain(_var('Velocity actual value', 0x606C, 0, I32, 'ro', 0, mappable=True))
    plain(_var('Max torque', 0x6072, 0, U16, 'rw', 2000, low=1, high=32767))
    plain(_var('Torque actual value', 0x6077, 0, I16, 'ro', 0, mappable=True))
    plain(_var('Target position', 0x607A, 0, I32, 'rww', 0, mappable=True))
    plain(_var('Home offset', 0x607C, 0, I32, 'rw', 0))
    compound(cod.ODArray, 'Software position limit', 0x607D, [
        count(0x607D, 2),
        _var('Min position limit', 0x607D, 1, I32, 'rw', cp.INT32_MIN),
        _var('Max position limit', 0x607D, 2, I32, 'rw', cp.INT32_MAX)])
    plain(_var('Homing method', 0x6098, 0, I8, 'rw', 0))
    compound(cod.ODArray, 'Homing speeds', 0x6099, [
        count(0x6099, 2),
        _var('Speed during search for switch', 0x6099, 1, U32, 'rw', 0),
        _var('Speed during search for zero', 0x6099, 2, U32, 'rw', 0)])
    plain(_var('Homing acceleration', 0x609A, 0, U32, 'rw', 0))
    plain(_var('Velocity offset', 0x60B1, 0, I32, 'rww', 0, mappable=True))
    compound(cod.ODRecord, 'Interpolation time period', 0x60C2, [
        count(0x60C2, 2),
        _var('Interpolation time period value', 0x60C2, 1, U8, 'rw', 1),
        _var('Interpolation time index', 0x60C2, 2, I8, 'rw', -3, low=-6, high=0)])
    plain(_var('Supported drive modes', 0x6502, 0, U32, 'ro',
               (1 << 0) | (1 << 5) | (1 << 7)))
    return od


def write_eds(destination: str | Path | TextIO) -> None:
    """Write the simulated drive's description as an EDS (what :data:`BUILTIN_EDS` holds)."""
    od = simulated_drive_object_dictionary()
    if isinstance(destination, (str, Path)):
        canopen.export_od(od, str(destination), doc_type='eds')
    else:
        canopen.export_od(od, destination, doc_type='eds')


def dictionary_signature(od: cod.ObjectDictionary) -> dict[ObjectAddress, tuple]:
    """Comparable content of a dictionary: per variable its type, access, mappability,
    default, min and max (for tests and for checking a file against the simulator)."""
    return {ObjectAddress(v.index, v.subindex): (v.data_type, v.access_type,
                                                  bool(v.pdo_mappable), v.default,
                                                  v.min, v.max)
            for v in _variables(od)}


def defaults(od: cod.ObjectDictionary) -> Mapping[ObjectAddress, int | str | bytes]:
    """Start-up value of each variable: the DCF's stored value where given, else the
    default (0 where the file gives neither)."""
    result: dict[ObjectAddress, int | str | bytes] = {}
    for var in _variables(od):
        value = var.value if var.value is not None else var.default
        result[ObjectAddress(var.index, var.subindex)] = 0 if value is None else value
    return result
