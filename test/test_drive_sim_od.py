"""The simulated drive's object dictionary: factory defaults, boot over SDO, SDO server
(expedited, segmented, every abort class), PDOs from the dictionary, NMT resets, software
position limits and SDO / identity fault injection. Pure: frames in, frames out.

A tiny SDO client (:class:`SdoClient`) feeds request frames to ``SimulatedDrive.on_frame``
and decodes the replies; it is written here from CiA 301, independently of the drive.
"""
from __future__ import annotations

import struct

import canopen
import pytest
from canopen import objectdictionary as cod
from canopen.objectdictionary import datatypes as dt

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.canopen_protocol import Cia402State as S
from canfield_ros.fieldbus.canopen_protocol import NmtState
from canfield_ros.fieldbus.drive_model import SdoWriteError, SimulatedDrive

NODE = 3
MASTER = 127
UNITS = cp.MotorUnits(4096, 100.0, 1, 0.0)
PERIOD = 0.01
SETTINGS = dd.BootSettings(master_node_id=MASTER, master_heartbeat_timeout_ms=300,
                           heartbeat_period_ms=100, sync_period=PERIOD,
                           following_error_window=6519, following_error_timeout_ms=100,
                           position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))


class SdoAbort(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(f'0x{code:08X}')
        self.code = code


class SdoClient:
    """CiA 301 SDO client for one SimulatedDrive, in simulated time."""

    def __init__(self, drive: SimulatedDrive) -> None:
        self.drive = drive
        self.now = 0.0
        self.requests = 0

    def exchange(self, request: bytes) -> bytes | None:
        self.now += 1e-4
        self.requests += 1
        replies = [f for f in self.drive.on_frame(cp.sdo_rx_cob_id(self.drive.node_id),
                                                  request, self.now)
                   if f.cob_id == cp.sdo_tx_cob_id(self.drive.node_id)]
        assert len(replies) <= 1
        return replies[0].data if replies else None

    def _reply(self, request: bytes) -> bytes:
        reply = self.exchange(request)
        assert reply is not None, f'no SDO reply to {request.hex()}'
        if reply[0] == 0x80:
            raise SdoAbort(struct.unpack_from('<I', reply, 4)[0])
        return reply

    def upload(self, index: int, subindex: int = 0) -> bytes:
        reply = self._reply(struct.pack('<BHB4x', 0x40, index, subindex))
        assert reply[0] >> 5 == 2 and struct.unpack_from('<HB', reply, 1) == (index, subindex)
        if reply[0] & 0x02:                          # expedited
            return reply[4:8 - ((reply[0] >> 2) & 3)] if reply[0] & 1 else reply[4:]
        size = struct.unpack_from('<I', reply, 4)[0]
        data, toggle = b'', 0
        while True:
            segment = self._reply(bytes([0x60 | toggle << 4]) + bytes(7))
            assert segment[0] >> 5 == 0 and (segment[0] >> 4) & 1 == toggle
            data += segment[1:8 - ((segment[0] >> 1) & 7)]
            toggle ^= 1
            if segment[0] & 1:
                assert len(data) == size
                return data

    def download(self, index: int, subindex: int, data: bytes, *,
                 segmented: bool = False) -> None:
        if not segmented:
            assert 1 <= len(data) <= 4
            command = 0x23 | (4 - len(data)) << 2
            reply = self._reply(struct.pack('<BHB', command, index, subindex)
                                + data.ljust(4, b'\0'))
            assert reply[0] == 0x60
            return
        reply = self._reply(struct.pack('<BHBI', 0x21, index, subindex, len(data)))
        assert reply[0] == 0x60
        toggle = 0
        for offset in range(0, max(len(data), 1), 7):
            chunk = data[offset:offset + 7]
            last = offset + 7 >= len(data)
            reply = self._reply(bytes([toggle << 4 | (7 - len(chunk)) << 1 | last])
                                + chunk.ljust(7, b'\0'))
            assert reply[0] == 0x20 | toggle << 4
            toggle ^= 1

    def read_int(self, index: int, subindex: int = 0, signed: bool = False) -> int:
        return int.from_bytes(self.upload(index, subindex), 'little', signed=signed)

    def write_int(self, index: int, subindex: int, value: int, size: int) -> None:
        self.download(index, subindex, value.to_bytes(size, 'little', signed=value < 0))

    def boot(self, plan: dd.BootPlan) -> None:
        """What the bridge does: checks, writes, read-back, over SDO."""
        for read in plan.checks:
            value = read.value(self.upload(read.address.index, read.address.subindex))
            if read.expected is not None:
                assert value & (read.mask or 0xFFFFFFFF) == read.expected, read
        for write in plan.writes:
            self.download(write.address.index, write.address.subindex, write.data())
        for read in plan.verify:
            value = read.value(self.upload(read.address.index, read.address.subindex))
            assert read.expected is None or value == read.expected, (read, value)


def make_drive(**kwargs) -> SimulatedDrive:
    return SimulatedDrive(NODE, UNITS, initial_angle=2.0, **kwargs)


def booted(layout: dd.PdoLayout = dd.DEFAULT_PDO_LAYOUT, **kwargs
           ) -> tuple[SimulatedDrive, SdoClient, dd.BootPlan]:
    drive = make_drive(**kwargs)
    client = SdoClient(drive)
    plan = dd.boot_plan(drive.object_dictionary, NODE, SETTINGS, layout)
    client.boot(plan)
    return drive, client, plan


class Cycle:
    """A master in simulated time: heartbeat, SYNC, TPDOs, RPDO1 from the plan's layout."""

    def __init__(self, drive: SimulatedDrive, plan: dd.BootPlan, now: float = 1.0) -> None:
        self.drive, self.plan, self.now = drive, plan, now
        self.controlword = 0
        self.frames: list[tuple[float, int, bytes]] = []
        self.feedback: dict[tuple[int, int], int] = {}

    def step(self, target: int | None = None, controlword: int | None = None) -> None:
        self.now = round(self.now + PERIOD, 9)
        self.frames += [(self.now, *f) for f in self.drive.poll(self.now)]
        self.drive.on_frame(cp.heartbeat_cob_id(MASTER), b'\x05', self.now)
        for cob_id, data in self.drive.on_frame(cp.SYNC_COB_ID, b'', self.now):
            self.frames.append((self.now, cob_id, data))
            for tpdo in self.plan.tpdos:
                if cob_id == tpdo.cob_id(NODE):
                    self.feedback.update(zip(((a.index, a.subindex) for a in tpdo.addresses),
                                             tpdo.decode(data)))
        state = cp.state_from_statusword(self.feedback.get((0x6041, 0), 0))
        self.controlword = controlword if controlword is not None else \
            cp.controlword_toward(state, previous_controlword=self.controlword)
        position = self.feedback.get((0x6064, 0), 0)
        values = {(0x6040, 0): self.controlword,
                  (0x607A, 0): position if target is None else target,
                  (0x60B1, 0): 0}
        for rpdo in self.plan.rpdos:
            self.drive.on_frame(rpdo.cob_id(NODE), rpdo.encode(
                [values[(a.index, a.subindex)] for a in rpdo.addresses]), self.now)

    @property
    def state(self) -> S:
        return cp.state_from_statusword(self.feedback[(0x6041, 0)])

    def enable(self) -> None:
        self.drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START), self.now)
        for _ in range(8):
            self.step()
        assert self.state is S.OPERATION_ENABLED

    def tpdo_frames(self, cob_id: int, since: float = 0.0) -> list[bytes]:
        return [d for t, c, d in self.frames if c == cob_id and t > since]


# ------------------------------------------------------------------ factory defaults, boot
def test_factory_defaults_are_silent_and_not_csp():
    drive = make_drive()
    assert drive.object_value(0x6060) == dd.MODE_PROFILE_POSITION
    assert drive.object_value(0x6061) == dd.MODE_PROFILE_POSITION
    assert drive.object_value(0x1017) == 0 and drive.object_value(0x1016, 1) == 0
    assert drive.object_value(0x1800, 2) == 255 and drive.object_value(0x1800, 5) == 0
    assert drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START), 0.0) == []
    frames = []
    for k in range(1, 200):
        frames += drive.on_sync(k * PERIOD) + drive.poll(k * PERIOD + 0.005)
    assert frames == []  # no TPDO (asynchronous, no event timer), no heartbeat
    # The defaults are the dictionary's, object by object.
    for address, value in dd.defaults(drive.object_dictionary).items():
        if address.index not in (0x6041, 0x6062, 0x6064, 0x607A, 0x6072):  # live or model
            assert drive.object_value(address.index, address.subindex) == value, address


def test_boot_plan_over_sdo_streams_tpdo1_and_follows_rpdo1():
    drive, client, plan = booted()
    assert client.requests == plan.transfers
    assert [m.length for m in plan.tpdos] == [8]
    cycle = Cycle(drive, plan)
    cycle.enable()
    since = cycle.now
    goal = UNITS.counts_from_angle(2.2)
    for k in range(1, 61):
        cycle.step(target=UNITS.counts_from_angle(min(2.2, 2.0 + 0.01 * k)))
    tpdos = [c for t, c, d in cycle.frames if t > since and 0x180 <= c < 0x580]
    assert set(tpdos) == {0x180 + NODE} and len(tpdos) == 60  # one 8-byte TPDO per SYNC
    assert {len(d) for d in cycle.tpdo_frames(0x183)} == {8}
    assert abs(cycle.feedback[(0x6064, 0)] - goal) <= 1
    assert drive.true_angle == pytest.approx(2.2, abs=1e-3)
    assert cycle.feedback[(0x6041, 0)] & cp.SW_TARGET_REACHED
    heartbeats = [d for t, c, d in cycle.frames if c == 0x700 + NODE]
    assert heartbeats and set(heartbeats) == {b'\x05'}


def test_boot_also_works_through_the_direct_write_helper():
    drive = make_drive()
    plan = dd.boot_plan(drive.object_dictionary, NODE, SETTINGS)
    for write in plan.writes:
        drive.write_object(write.address.index, write.address.subindex, write.value)
    assert drive.object_value(0x1A00, 0) == 3 and drive.object_value(0x6061) == 8
    with pytest.raises(SdoWriteError, match='0x06010002') as error:
        drive.write_object(0x6041, 0, 0)
    assert error.value.abort_code == cp.SDO_ABORT_READ_ONLY


def test_segmented_upload_and_download():
    drive = make_drive()
    client = SdoClient(drive)
    name = client.upload(0x1008)
    assert name.decode() == dd.variable(drive.object_dictionary, 0x1008).default
    assert len(name) > 7  # several segments
    label = b'motor 3, left arm, serial 0042'
    client.download(0x2003, 0, label, segmented=True)
    assert drive.object_value(0x2003) == label.decode()
    assert client.upload(0x2003) == label
    client.download(0x2003, 0, b'ab')          # expedited, short string
    assert client.upload(0x2003) == b'ab'
    client.download(0x6065, 0, (1234).to_bytes(4, 'little'), segmented=True)  # a number
    assert drive.object_value(0x6065) == 1234


def segmented_exchange(drive: SimulatedDrive, frames: list[bytes]) -> list[bytes]:
    client = SdoClient(drive)
    return [client.exchange(f) for f in frames]


def abort_code(reply: bytes | None) -> int | None:
    assert reply is not None
    return struct.unpack_from('<I', reply, 4)[0] if reply[0] == 0x80 else None


def test_segmented_transfer_errors():
    drive = make_drive()
    # Toggle bit not alternated (upload): the second segment request repeats toggle 0.
    replies = segmented_exchange(drive, [cp.encode_sdo_upload_request(0x1008, 0),
                                         cp.encode_sdo_upload_segment_request(0),
                                         cp.encode_sdo_upload_segment_request(0)])
    assert abort_code(replies[2]) == cp.SDO_ABORT_TOGGLE_BIT
    # Toggle bit not alternated (download).
    replies = segmented_exchange(drive, [
        cp.encode_sdo_segmented_download_request(0x2003, 0, 14),
        cp.encode_sdo_download_segment(0, b'1234567', False),
        cp.encode_sdo_download_segment(0, b'1234567', True)])
    assert abort_code(replies[2]) == cp.SDO_ABORT_TOGGLE_BIT
    assert drive.object_value(0x2003) == 'canfield drive'  # unchanged
    # More data than announced, and less.
    replies = segmented_exchange(drive, [
        cp.encode_sdo_segmented_download_request(0x2003, 0, 3),
        cp.encode_sdo_download_segment(0, b'1234567', True)])
    assert abort_code(replies[1]) == cp.SDO_ABORT_LENGTH_TOO_HIGH
    replies = segmented_exchange(drive, [
        cp.encode_sdo_segmented_download_request(0x2003, 0, 10),
        cp.encode_sdo_download_segment(0, b'1234567', True)])
    assert abort_code(replies[1]) == cp.SDO_ABORT_LENGTH_TOO_LOW
    # Announced longer than any string the drive stores.
    replies = segmented_exchange(drive, [
        cp.encode_sdo_segmented_download_request(0x2003, 0, 1000)])
    assert abort_code(replies[0]) == cp.SDO_ABORT_LENGTH_TOO_HIGH
    # A segment with no transfer, block upload and block download requests.
    for request in (cp.encode_sdo_download_segment(0, b'x', True),
                    cp.encode_sdo_upload_segment_request(0),
                    b'\xa0\x08\x10\x00\x7f\x00\x00\x00',      # initiate block upload
                    b'\xc6\x03\x20\x00\x05\x00\x00\x00'):     # initiate block download
        (reply,) = segmented_exchange(drive, [request])
        assert abort_code(reply) == cp.SDO_ABORT_COMMAND_SPECIFIER, request.hex()
    # A client abort ends the transfer: the next segment request has no transfer.
    replies = segmented_exchange(drive, [cp.encode_sdo_upload_request(0x1008, 0),
                                         cp.encode_sdo_abort(0x1008, 0, 0x05040000),
                                         cp.encode_sdo_upload_segment_request(0)])
    assert replies[1] is None
    assert abort_code(replies[2]) == cp.SDO_ABORT_COMMAND_SPECIFIER


# ------------------------------------------------------------------ abort classes
def u32(value: int) -> bytes:
    return value.to_bytes(4, 'little')


def disable_tpdo1(client: SdoClient) -> None:
    client.download(0x1800, 1, u32(0x8000_0180 + NODE))


@pytest.mark.parametrize('prepare, request_frame, code', [
    (None, cp.encode_sdo_upload_request(0x2100, 0), 0x0602_0000),
    (None, cp.encode_sdo_upload_request(0x1018, 7), 0x0609_0011),
    (None, cp.encode_sdo_upload_request(0x6040, 1), 0x0609_0011),        # plain variable
    (None, cp.encode_sdo_download_request(0x6041, 0, b'\0\0'), 0x0601_0002),   # ro
    (None, cp.encode_sdo_download_request(0x1000, 0, u32(0)), 0x0601_0002),    # ro
    (None, cp.encode_sdo_download_request(0x1008, 0, b'abc'), 0x0601_0002),    # const
    (None, cp.encode_sdo_download_request(0x1017, 0, u32(5)), 0x0607_0010),    # u16
    (None, cp.encode_sdo_download_request(0x6060, 0, b'\x08\x00'), 0x0607_0010),
    (None, cp.encode_sdo_download_request(0x2000, 0, (20001).to_bytes(2, 'little')),
     0x0609_0031),                                                       # above max
    (None, cp.encode_sdo_download_request(0x6072, 0, b'\0\0'), 0x0609_0032),  # below min
    (None, cp.encode_sdo_download_request(0x60C2, 2, b'\xf9'), 0x0609_0032),  # -7 < -6
    (None, cp.encode_sdo_download_request(0x1A00, 0, b'\x09'), 0x0609_0031),  # > 8
    (None, cp.encode_sdo_download_request(0x6060, 0, b'\x03'), 0x0609_0030),  # mode 3
    (None, cp.encode_sdo_download_request(0x6060, 0, b'\x09'), 0x0609_0030),
    (None, cp.encode_sdo_download_request(0x6098, 0, b'\x01'), 0x0609_0030),  # method 1
    (None, cp.encode_sdo_download_request(0x1016, 1, u32(0x0080_0064)), 0x0609_0030),
    (None, cp.encode_sdo_download_request(0x1800, 1, u32(0x0000_0190)), 0x0609_0030),
    (None, cp.encode_sdo_download_request(0x1800, 1, u32(0xA000_0183)), 0x0609_0030),
    # PDO parameters while the PDO is valid (COB-ID bit 31 clear).
    (None, cp.encode_sdo_download_request(0x1800, 2, b'\x01'), 0x0800_0022),
    (None, cp.encode_sdo_download_request(0x1800, 3, b'\0\0'), 0x0800_0022),
    (None, cp.encode_sdo_download_request(0x1A00, 0, b'\x00'), 0x0800_0022),
    (None, cp.encode_sdo_download_request(0x1A00, 1, u32(0x6041_0010)), 0x0800_0022),
    (None, cp.encode_sdo_download_request(0x1600, 1, u32(0x6040_0010)), 0x0800_0022),
    # PDO off: mapping entry while sub 0 != 0; transmission types 241..253.
    (disable_tpdo1, cp.encode_sdo_download_request(0x1A00, 1, u32(0x6041_0010)),
     0x0800_0022),
    (disable_tpdo1, cp.encode_sdo_download_request(0x1800, 2, b'\xfc'), 0x0609_0030),
    (disable_tpdo1, cp.encode_sdo_download_request(0x1800, 2, b'\xf1'), 0x0609_0030),
    (disable_tpdo1, cp.encode_sdo_download_request(0x1800, 1, u32(0x603)), 0x0609_0030),
    (disable_tpdo1, cp.encode_sdo_download_request(0x1800, 1, u32(0x703)), 0x0609_0030),
    (disable_tpdo1, cp.encode_sdo_download_request(0x1800, 1, u32(0x000)), 0x0609_0030),
])
def test_sdo_abort_codes(prepare, request_frame, code):
    drive = make_drive()
    client = SdoClient(drive)
    if prepare is not None:
        prepare(client)
    assert abort_code(client.exchange(request_frame)) == code


def open_mapping(client: SdoClient, mapping: int = 0x1A00) -> None:
    """TPDO/RPDO off and its mapping cleared, ready for entries."""
    comm = mapping - 0x200
    base = 0x180 if mapping >= 0x1A00 else 0x200
    client.download(comm, 1, u32(0x8000_0000 | (base + NODE)))
    client.download(mapping, 0, b'\x00')


@pytest.mark.parametrize('mapping, entries, code', [
    (0x1A00, [0x6065_0020], 0x0604_0041),           # following error window: not mappable
    (0x1A00, [0x6040_0010], 0x0604_0041),           # controlword (rww) is not sent
    (0x1600, [0x6041_0010], 0x0604_0041),           # statusword (ro) is not received
    (0x1A00, [0x6041_0020], 0x0604_0041),           # wrong length for a u16
    (0x1A00, [0x6099_0020], 0x0604_0041),           # homing speed: not mappable
    (0x1A00, [0x2100_0010], 0x0604_0041),           # no such object
])
def test_mapping_entry_aborts(mapping, entries, code):
    drive = make_drive()
    client = SdoClient(drive)
    open_mapping(client, mapping)
    for sub, entry in enumerate(entries, start=1):
        reply = client.exchange(cp.encode_sdo_download_request(mapping, sub, u32(entry)))
    assert abort_code(reply) == code


def test_mapping_longer_than_64_bits_is_refused():
    drive = make_drive()
    client = SdoClient(drive)
    open_mapping(client)
    for sub, entry in enumerate((0x6064_0020, 0x606C_0020, 0x6041_0010), start=1):
        client.download(0x1A00, sub, u32(entry))
    assert abort_code(client.exchange(cp.encode_sdo_download_request(0x1A00, 0, b'\x03'))) \
        == cp.SDO_ABORT_PDO_LENGTH
    client.download(0x1A00, 0, b'\x02')  # 64 bits: fine
    assert drive.object_value(0x1A00, 0) == 2


def test_read_of_a_write_only_object():
    od = dd.simulated_drive_object_dictionary(NODE)
    var = cod.ODVariable('Command (write only)', 0x2010, 0)
    var.data_type, var.access_type = dt.UNSIGNED32, 'wo'
    od.add_object(var)
    drive = SimulatedDrive(NODE, UNITS, od=od)
    client = SdoClient(drive)
    assert abort_code(client.exchange(cp.encode_sdo_upload_request(0x2010, 0))) == \
        cp.SDO_ABORT_WRITE_ONLY
    client.download(0x2010, 0, u32(7))
    assert drive.object_value(0x2010) == 7


def test_sdo_served_in_pre_operational_and_operational_not_stopped():
    drive = make_drive()
    client = SdoClient(drive)
    assert client.read_int(0x1000) == dd.simulated_drive_object_dictionary().__getitem__(
        0x1000).default
    drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START), 0.0)
    assert client.read_int(0x1018, 2) == dd.SIMULATED_DRIVE_IDENTITY.product_code
    drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.STOP), 0.0)
    assert client.exchange(cp.encode_sdo_upload_request(0x1000, 0)) is None


# ------------------------------------------------------------------ PDOs from the dictionary
def test_remap_over_sdo_changes_the_frames():
    drive, client, plan = booted()
    cycle = Cycle(drive, plan)
    cycle.enable()
    assert {len(d) for d in cycle.tpdo_frames(0x183)} == {8}
    # TPDO1 without torque, TPDO2 = velocity only, every SYNC.
    drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.PRE_OPERATIONAL), cycle.now)
    layout = dd.PdoLayout.from_strings([['0x6040', '0x607A']],
                                       [['0x6041', '0x6064'], ['0x606C']])
    new_plan = dd.boot_plan(drive.object_dictionary, NODE, SETTINGS, layout)
    client.boot(new_plan)
    cycle.plan = new_plan
    drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START), cycle.now)
    since = cycle.now
    for k in range(1, 31):
        cycle.step(target=UNITS.counts_from_angle(2.0 + 0.01 * k))
    tpdo1, tpdo2 = cycle.tpdo_frames(0x183, since), cycle.tpdo_frames(0x283, since)
    assert len(tpdo1) == len(tpdo2) == 30
    assert {len(d) for d in tpdo1} == {6} and {len(d) for d in tpdo2} == {4}
    velocity = struct.unpack('<i', tpdo2[-1])[0]
    assert velocity == pytest.approx(UNITS.velocity_counts_from_rad_s(drive.true_velocity),
                                     abs=2)
    assert velocity > 0


def test_transmission_types_and_event_timer():
    drive, client, plan = booted()
    cycle = Cycle(drive, plan)
    cycle.enable()
    # TPDO1 every 3rd SYNC.
    disable_tpdo1(client)
    client.download(0x1800, 2, b'\x03')
    client.download(0x1800, 1, u32(0x180 + NODE))
    since = cycle.now
    for _ in range(12):
        cycle.step()
    assert len(cycle.tpdo_frames(0x183, since)) == 4
    # Asynchronous with an event timer of 20 ms: sent by poll(), not by SYNC.
    disable_tpdo1(client)
    client.download(0x1800, 2, b'\xff')
    client.download(0x1800, 5, (20).to_bytes(2, 'little'))
    client.download(0x1800, 1, u32(0x180 + NODE))
    start = cycle.now
    assert drive.on_sync(start + 0.001) == []
    times = []
    for k in range(1, 101):
        now = start + k * 0.002
        if any(f.cob_id == 0x183 for f in drive.poll(now)):
            times.append(now - start)
    assert times == pytest.approx([0.02 * k for k in range(1, 11)], abs=1e-6)
    # Asynchronous without an event timer: never.
    disable_tpdo1(client)
    client.download(0x1800, 5, b'\0\0')
    client.download(0x1800, 1, u32(0x180 + NODE))
    assert all(f.cob_id != 0x183 for k in range(100)
               for f in drive.poll(start + 0.3 + k * 0.002) + drive.on_sync(start + 0.5))


def test_asynchronous_rpdo_acts_at_once_and_wrong_length_is_reported():
    drive, client, plan = booted()
    cycle = Cycle(drive, plan)
    cycle.enable()
    client.download(0x1400, 1, u32(0x8000_0200 + NODE))
    client.download(0x1400, 2, b'\xfe')
    client.download(0x1400, 1, u32(0x200 + NODE))
    target = UNITS.counts_from_angle(2.01)
    drive.on_frame(0x200 + NODE, cp.encode_rpdo1(0x0F, target), cycle.now)
    assert drive.target_position == target            # no SYNC needed
    frames = drive.on_frame(0x200 + NODE, b'\x0f\x00\x01', cycle.now)
    assert [cp.decode_emcy(d).error_code for c, d in frames] == [cp.EMCY_PDO_LENGTH]
    assert drive.target_position == target and drive.rx_errors == 1
    # RPDO1 off: its frames are not taken any more.
    client.download(0x1400, 1, u32(0x8000_0200 + NODE))
    assert not drive.listens_to(0x200 + NODE)
    drive.on_frame(0x200 + NODE, cp.encode_rpdo1(0x0F, 0), cycle.now)
    assert drive.target_position == target


def test_nmt_reset_communication_and_reset_node():
    drive, client, plan = booted()
    cycle = Cycle(drive, plan)
    cycle.enable()
    frames = drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.RESET_COMMUNICATION,
                                                         NODE), cycle.now)
    assert frames == [(0x700 + NODE, b'\x00')]
    assert drive.nmt_state is NmtState.PRE_OPERATIONAL
    # 0x1000-0x1FFF back to the factory defaults; the profile area and the state are kept.
    assert drive.object_value(0x1017) == 0 and drive.object_value(0x1800, 2) == 255
    assert drive.object_value(0x1A00, 0) == 2 and drive.object_value(0x1A00, 3) == 0
    assert drive.object_value(0x6060) == 8 and drive.object_value(0x6065) == 6519
    assert drive.state is S.OPERATION_ENABLED
    drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START), cycle.now)
    assert all(f.cob_id != 0x183 for k in range(1, 20)
               for f in drive.on_sync(cycle.now + k * PERIOD))
    # Reset node: everything to the defaults.
    assert drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.RESET_NODE, NODE),
                          cycle.now + 1.0) == [(0x700 + NODE, b'\x00')]
    assert drive.object_value(0x6060) == 1 and drive.object_value(0x6065) == 20000
    assert drive.state is S.SWITCH_ON_DISABLED


def test_software_position_limits_clamp_the_target():
    low, high = UNITS.counts_from_angle(1.9), UNITS.counts_from_angle(2.05)
    drive = make_drive()
    client = SdoClient(drive)
    settings = dd.BootSettings(**{**SETTINGS.__dict__, 'position_limits_counts': (low, high)})
    plan = dd.boot_plan(drive.object_dictionary, NODE, settings)
    client.boot(plan)
    assert client.read_int(0x607D, 1, signed=True) == low
    cycle = Cycle(drive, plan)
    cycle.enable()
    assert not cycle.feedback[(0x6041, 0)] & cp.SW_INTERNAL_LIMIT
    for _ in range(60):
        cycle.step(target=UNITS.counts_from_angle(2.2))
    assert abs(cycle.feedback[(0x6064, 0)] - high) <= 1
    assert cycle.feedback[(0x6041, 0)] & cp.SW_INTERNAL_LIMIT
    assert drive.object_value(0x607A) == UNITS.counts_from_angle(2.2)  # as received
    for _ in range(3):
        cycle.step(target=UNITS.counts_from_angle(2.0))
    assert not cycle.feedback[(0x6041, 0)] & cp.SW_INTERNAL_LIMIT
    # Interpolation time period stored as written.
    assert (drive.object_value(0x60C2, 1), drive.object_value(0x60C2, 2)) == (1, -2)


# ------------------------------------------------------------------ fault injection
def test_injected_sdo_abort_and_silence():
    drive = make_drive()
    client = SdoClient(drive)
    drive.inject_sdo_abort(0x6060)
    for request in (cp.encode_sdo_upload_request(0x6060, 0),
                    cp.encode_sdo_download_request(0x6060, 0, b'\x08')):
        assert abort_code(client.exchange(request)) == 0x0800_0020
    assert drive.object_value(0x6060) == 1
    drive.inject_sdo_abort(0x1018, 2, code=0x0606_0000)
    assert abort_code(client.exchange(cp.encode_sdo_upload_request(0x1018, 2))) == 0x0606_0000
    assert client.read_int(0x1018, 1) == dd.SIMULATED_DRIVE_IDENTITY.vendor_id
    drive.inject_sdo_silence(0x1017)
    assert client.exchange(cp.encode_sdo_upload_request(0x1017, 0)) is None
    assert client.read_int(0x1016, 1) == 0
    # Faults model the device: they survive a reset.
    drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.RESET_NODE), 1.0)
    assert client.exchange(cp.encode_sdo_upload_request(0x1017, 0)) is None
    drive.inject_sdo_silence()
    assert client.exchange(cp.encode_sdo_upload_request(0x1000, 0)) is None
    drive.clear_sdo_faults()
    assert client.read_int(0x6060) == 1 and client.read_int(0x1017) == 0


def test_identity_override():
    drive = make_drive()
    client = SdoClient(drive)
    drive.override_identity(product_code=0x1234, vendor_id=0x99)
    assert client.read_int(0x1018, 2) == 0x1234 and client.read_int(0x1018, 1) == 0x99
    assert client.read_int(0x1018, 3) == dd.SIMULATED_DRIVE_IDENTITY.revision
    drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.RESET_COMMUNICATION), 1.0)
    assert client.read_int(0x1018, 2) == 0x1234
    # The bridge's identity check against the file fails on it.
    settings = dd.BootSettings(**{**SETTINGS.__dict__, 'identity': dd.Identity.from_dictionary(
        drive.object_dictionary)})
    (product,) = [r for r in dd.boot_plan(drive.object_dictionary, NODE, settings).checks
                  if r.address == dd.ObjectAddress(0x1018, 2)]
    assert product.value(client.upload(0x1018, 2)) != product.expected
    drive.clear_identity_override()
    assert client.read_int(0x1018, 2) == dd.SIMULATED_DRIVE_IDENTITY.product_code
    with pytest.raises(ValueError, match='product_code'):
        drive.override_identity(product_code=-5)


# ------------------------------------------------------------------ EDS
def test_builtin_eds_is_the_simulator_dictionary(tmp_path):
    from canfield_ros.nodes.drive_sim import main

    path = tmp_path / 'sim.eds'
    main(['--write-eds', str(path)])
    imported = canopen.import_od(str(path), NODE)
    assert dd.dictionary_signature(imported) == dd.dictionary_signature(
        dd.simulated_drive_object_dictionary(NODE))
    assert dd.dictionary_signature(imported) == dd.dictionary_signature(
        make_drive().object_dictionary)
    # The file shipped with the package is that file.
    assert dd.dictionary_signature(canopen.import_od(str(dd.BUILTIN_EDS), NODE)) == \
        dd.dictionary_signature(imported)
    # A drive started from the written file behaves as the built-in one.
    drive = SimulatedDrive(NODE, UNITS, od=dd.load_object_dictionary(path, NODE))
    assert SdoClient(drive).upload(0x1008) == SdoClient(make_drive()).upload(0x1008)


def test_write_eds_to_an_unwritable_path_fails_clearly(tmp_path):
    from canfield_ros.nodes.drive_sim import main

    target = tmp_path / 'no such dir' / 'x.eds'
    with pytest.raises(SystemExit) as exit_info:
        main(['--write-eds', str(target)])
    assert exit_info.value.code not in (0, None)
    assert 'cannot write the EDS' in str(exit_info.value.code)
    assert str(target) in str(exit_info.value.code)


def test_simulator_starts_from_a_given_device_file(tmp_path):
    """device_files: each drive is built from its file, read as the bridge reads it."""
    from canfield_ros.fieldbus.drive_simulator import DriveSimulatorConfig

    text = dd.BUILTIN_EDS.read_text()
    text = text.replace('[1017]\nParameterName=Producer heartbeat time\nObjectType=0x7\n'
                        'DataType=0x0006\nAccessType=rw\nDefaultValue=0x00',
                        '[1017]\nParameterName=Producer heartbeat time\nObjectType=0x7\n'
                        'DataType=0x0006\nAccessType=rw\nDefaultValue=50')
    text = text.replace('[1018sub2]\nParameterName=Product code\nObjectType=0x7\n'
                        'DataType=0x0007\nAccessType=ro\nDefaultValue=0x402',
                        '[1018sub2]\nParameterName=Product code\nObjectType=0x7\n'
                        'DataType=0x0007\nAccessType=ro\nDefaultValue=0x777')
    path = tmp_path / 'other.eds'
    path.write_text(text)
    config = DriveSimulatorConfig(device_files=(str(path), '', ''))
    first, second, _third = config.make_drives(0.0)
    assert first.object_value(0x1017) == 50 and second.object_value(0x1017) == 0
    assert SdoClient(first).read_int(0x1018, 2) == 0x777
    assert SdoClient(second).read_int(0x1018, 2) == dd.SIMULATED_DRIVE_IDENTITY.product_code
    assert [f.cob_id for f in first.poll(0.05)] == [0x701]     # its own heartbeat default
    assert first.object_value(0x1800, 1) == 0x181 and second.object_value(0x1800, 1) == 0x182
    with pytest.raises(dd.DeviceFileError, match='not an EDS or DCF'):
        DriveSimulatorConfig(device_files=('', str(tmp_path / 'x.txt'), '')).make_drives(0.0)


def test_consumer_heartbeat_entries():
    """0x1016 with two entries (a dictionary with sub 2): each node monitored on its own;
    two entries for one node are refused (0x06040043)."""
    od = dd.simulated_drive_object_dictionary(NODE)
    entry = cod.ODVariable('Consumer heartbeat time 2', 0x1016, 2)
    entry.data_type, entry.access_type, entry.default = dt.UNSIGNED32, 'rw', 0
    od[0x1016].add_member(entry)
    od[0x1016][0].default = 2
    drive = SimulatedDrive(NODE, UNITS, od=od)
    client = SdoClient(drive)
    client.download(0x1016, 1, u32(MASTER << 16 | 100))
    assert abort_code(client.exchange(cp.encode_sdo_download_request(
        0x1016, 2, u32(MASTER << 16 | 200)))) == cp.SDO_ABORT_PARAMETER_INCOMPATIBLE
    client.download(0x1016, 2, u32(0x40 << 16 | 200))
    assert drive.listens_to(0x700 + MASTER) and drive.listens_to(0x740)
    drive.on_frame(0x700 + MASTER, b'\x05', 0.0)
    drive.on_frame(0x740, b'\x05', 0.0)
    for k in range(1, 16):                      # node 127 keeps going, 0x40 stops
        drive.on_frame(0x700 + MASTER, b'\x05', k * 0.01)
    frames = drive.poll(0.16)
    assert frames == [] and drive.state is S.SWITCH_ON_DISABLED
    frames = drive.poll(0.21)
    assert [cp.decode_emcy(d).error_code for c, d in frames if c == 0x80 + NODE] == \
        [cp.EMCY_HEARTBEAT_ERROR]
    assert drive.state is S.FAULT
