"""Drive descriptions (EDS/DCF), PDO layouts and boot plans: pure, no bus."""
from __future__ import annotations

import copy
import math
import struct
from pathlib import Path

import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError
from hypothesis import given, settings, strategies as st

from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.drive_description import (BootSettings, DeviceFileError, ObjectAddress,
                                            PdoLayout)

NODE = 5
SETTINGS = BootSettings(master_node_id=127, master_heartbeat_timeout_ms=1000,
                        heartbeat_period_ms=100, sync_period=0.01,
                        following_error_window=1_668_870, following_error_timeout_ms=100,
                        position_limits_counts=(-1000, 2000),
                        identity=dd.SIMULATED_DRIVE_IDENTITY)


def _od():
    return dd.load_object_dictionary('', NODE)


def test_builtin_eds_is_the_simulated_drives_dictionary():
    shipped = dd.dictionary_signature(_od())
    built = dd.dictionary_signature(dd.simulated_drive_object_dictionary(NODE))
    assert shipped == built
    assert len(shipped) > 60


def test_written_eds_reimports_with_canopen_and_equals_the_builtin(tmp_path: Path):
    path = tmp_path / 'drive.eds'
    dd.write_eds(path)
    reimported = canopen.import_od(str(path), NODE)
    assert dd.dictionary_signature(reimported) == dd.dictionary_signature(_od())
    # $NODEID-relative COB-IDs resolve for the node given.
    assert reimported[0x1800][1].default == 0x180 + NODE
    assert reimported[0x1401][1].default == 0x8000_0300 + NODE


def test_missing_and_bad_files_raise_device_file_error(tmp_path: Path):
    with pytest.raises(DeviceFileError, match='does not exist'):
        dd.load_object_dictionary(tmp_path / 'nope.eds', NODE)
    with pytest.raises(DeviceFileError, match='not an EDS or DCF'):
        dd.load_object_dictionary(tmp_path / 'drive.txt', NODE)
    garbage = tmp_path / 'garbage.eds'
    garbage.write_text('[1000]\nParameterName=x\nDataType=nonsense\n')
    with pytest.raises(DeviceFileError, match='cannot be read'):
        dd.load_object_dictionary(garbage, NODE)


def test_boot_plan_is_in_cia301_order_and_complete():
    plan = dd.boot_plan(_od(), NODE, SETTINGS)
    indices = [w.address.index for w in plan.writes]
    first = {index: indices.index(index) for index in indices[::-1]}
    assert first[0x1016] < first[0x1017] < first[0x1400] < first[0x1800] < first[0x6060] \
        < first[0x60C2] < first[0x6065] < first[0x6066] < first[0x607D]
    # Each PDO: COB-ID off first, on last; mapping count 0 before the entries, n after.
    tpdo1 = [w for w in plan.writes if w.address.index in (0x1800, 0x1A00)]
    assert tpdo1[0].address == ObjectAddress(0x1800, 1) and tpdo1[0].value & 0x8000_0000
    assert tpdo1[-1].address == ObjectAddress(0x1800, 1) and tpdo1[-1].value == 0x180 + NODE
    assert [w.value for w in tpdo1 if w.address.index == 0x1A00] == [
        0, 0x6041_0010, 0x6064_0020, 0x6077_0010, 3]
    assert ObjectAddress(0x1800, 2) in {w.address for w in tpdo1}
    # Unused PDOs of the drive are switched off.
    assert any(w.address == ObjectAddress(0x1801, 1) and w.value == 0x8000_0280 + NODE
               for w in plan.writes)
    # Checks: device type and the three identity fields; read-back of each final value.
    assert [c.address for c in plan.checks] == [ObjectAddress(0x1000)] + [
        ObjectAddress(0x1018, s) for s in (1, 2, 3)]
    final = {}
    for w in plan.writes:
        final[w.address] = w.value
    verified = {r.address: r.expected for r in plan.verify}
    assert verified.pop(ObjectAddress(0x6061)) == 8
    assert verified == final
    assert plan.tpdos[0].length == 8 and plan.rpdos[0].length == 6
    assert plan.transfers == len(plan.checks) + len(plan.writes) + len(plan.verify)


def test_identity_zero_is_not_checked_and_overrides_apply():
    identity = dd.Identity.from_dictionary(_od())
    assert identity == dd.SIMULATED_DRIVE_IDENTITY
    changed = identity.overridden(vendor_id=0, product_code=0x1234)
    assert changed == dd.Identity(0, 0x1234, identity.revision)
    plan = dd.boot_plan(_od(), NODE, BootSettings(**{**SETTINGS.__dict__,
                                                     'identity': changed}))
    assert {c.address.subindex: c.expected for c in plan.checks if c.address.index == 0x1018} \
        == {2: 0x1234, 3: identity.revision}
    with pytest.raises(ValueError, match='expected vendor id'):
        identity.overridden(vendor_id=-2)


def _without(od, index, subindex=None):
    od = copy.deepcopy(od)
    if subindex is None:
        del od[index]
    else:
        del od[index].subindices[subindex]
    return od


@pytest.mark.parametrize('index, subindex, words', [
    (0x60C2, None, '0x60C2:01 does not exist'),
    (0x607D, 2, '0x607D:02: sub-index 2 does not exist'),
    (0x1016, None, '0x1016:01 does not exist'),
    (0x6077, None, '0x6077:00 does not exist'),
])
def test_a_file_that_lacks_a_needed_object_names_it(index, subindex, words):
    with pytest.raises(DeviceFileError, match=words):
        dd.boot_plan(_without(_od(), index, subindex), NODE, SETTINGS)


def test_read_only_unmappable_and_out_of_range_objects_are_refused_before_any_write():
    od = _od()
    od[0x6060].access_type = 'ro'
    with pytest.raises(DeviceFileError, match=r'0x6060:00 .* is ro .* not writable'):
        dd.boot_plan(od, NODE, SETTINGS)
    od = _od()
    od[0x6077].pdo_mappable = False
    with pytest.raises(DeviceFileError, match=r'TPDO1: object 0x6077:00 .* not PDO-mappable'):
        dd.boot_plan(od, NODE, SETTINGS)
    with pytest.raises(DeviceFileError, match=r'0x6065:00 .*value 4294967296 .*outside'):
        dd.boot_plan(_od(), NODE, BootSettings(**{**SETTINGS.__dict__,
                                                  'following_error_window': 1 << 32}))
    with pytest.raises(DeviceFileError, match='min 5 > max 1'):
        dd.boot_plan(_od(), NODE, BootSettings(**{**SETTINGS.__dict__,
                                                  'position_limits_counts': (5, 1)}))


def test_a_pdo_longer_than_8_bytes_is_refused():
    layout = PdoLayout.from_strings([['0x6040', '0x607A']],
                                    [['0x6041', '0x6064', '0x606C']])
    with pytest.raises(DeviceFileError, match=r'TPDO1: 80 bits mapped .* at most 64'):
        dd.boot_plan(_od(), NODE, SETTINGS, layout)


def test_layout_needs_the_objects_the_bridge_streams():
    with pytest.raises(ValueError, match='RPDOs must carry 0x607A:00'):
        PdoLayout.from_strings([['0x6040']], [['0x6041', '0x6064']])
    with pytest.raises(ValueError, match='TPDOs must carry 0x6064:00'):
        PdoLayout.from_strings([['0x6040', '0x607A']], [['0x6041']])
    with pytest.raises(ValueError, match='mapped twice'):
        PdoLayout.from_strings([['0x6040', '0x607A']], [['0x6041', '0x6064'], ['0x6041']])
    with pytest.raises(ValueError, match='not of the form'):
        PdoLayout.from_strings([['0x6040', 'target']], [['0x6041', '0x6064']])


def test_velocity_in_a_second_tpdo_makes_two_tpdos():
    layout = PdoLayout.from_strings([['0x6040', '0x607A']],
                                    [['0x6041', '0x6064', '0x6077'], ['0x606C']])
    plan = dd.boot_plan(_od(), NODE, SETTINGS, layout)
    assert [m.cob_id(NODE) for m in plan.tpdos] == [0x185, 0x285]
    assert [w.value for w in plan.writes if w.address.index == 0x1A01] == [0, 0x606C_0020, 1]
    assert layout.traffic_frames() == (1, 2)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0xFFFF), st.integers(-2**31, 2**31 - 1), st.integers(-2**15, 2**15 - 1))
def test_pdo_encoding_matches_an_independent_struct_layout(status, position, torque):
    mapping = dd.boot_plan(_od(), NODE, SETTINGS).tpdos[0]
    data = mapping.encode([status, position, torque])
    assert data == struct.pack('<HiH', status, position, torque & 0xFFFF)
    assert mapping.decode(data) == (status, position, torque)
    with pytest.raises(ValueError, match='7 data bytes, expected 8'):
        mapping.decode(data[:7])


def test_dcf_stored_values_and_extra_writes_come_last_in_order(tmp_path: Path):
    od = dd.simulated_drive_object_dictionary()
    od[0x2000].value = 1500          # ParameterValue in a DCF
    od[0x6072].value = 1200
    od[0x1A00][1].value = 0x6064_0020  # PDO parameters are the layout's, never stored values
    path = tmp_path / 'drive.dcf'
    canopen.export_od(od, str(path), doc_type='dcf')
    loaded = dd.load_object_dictionary(path, NODE)
    assert loaded[0x2000].value == 1500
    extra = ((ObjectAddress(0x2001), 250), (ObjectAddress(0x2000), 1600))
    plan = dd.boot_plan(loaded, NODE, BootSettings(**{**SETTINGS.__dict__,
                                                      'extra_writes': extra}))
    assert [w.value for w in plan.writes if w.address == ObjectAddress(0x1A00, 1)] == [
        0x6041_0010]
    tail = [(w.address, w.value, w.purpose) for w in plan.writes[-4:]]
    assert tail == [(ObjectAddress(0x2000), 1500, 'stored parameter value of the DCF'),
                    (ObjectAddress(0x6072), 1200, 'stored parameter value of the DCF'),
                    (ObjectAddress(0x2001), 250, 'extra write from the configuration'),
                    (ObjectAddress(0x2000), 1600, 'extra write from the configuration')]
    # Read-back expects the last value written to each object.
    assert {r.address: r.expected for r in plan.verify}[ObjectAddress(0x2000)] == 1600


def test_extra_write_syntax():
    assert dd.parse_sdo_write('0x2000:0=1500') == (ObjectAddress(0x2000), 1500)
    assert dd.parse_sdo_write('0x60C2:0x02=-3') == (ObjectAddress(0x60C2, 2), -3)
    for bad in ('0x2000', '0x2000=abc', 'x=1', '0x12345=1', '0x2000:300=1'):
        with pytest.raises(ValueError):
            dd.parse_sdo_write(bad)


@given(st.integers(1, 255), st.integers(-6, 0))
def test_interpolation_period_recovers_value_and_index(value, index):
    period = value * 10.0 ** index
    found_value, found_index = dd.interpolation_time_period(period)
    assert math.isclose(found_value * 10.0 ** found_index, period, rel_tol=1e-9)
    assert 1 <= found_value <= 255


def test_interpolation_period_without_a_form_is_refused():
    with pytest.raises(ValueError, match='no interpolation time period'):
        dd.interpolation_time_period(1 / 3)


def test_every_cia301_abort_code_is_described():
    # canopen's own table (independent of ours) lists the CiA 301 codes.
    for code, text in SdoAbortedError.CODES.items():
        ours = dd.describe_sdo_abort(code)
        assert 'not in CiA 301' not in ours, (hex(code), text)
    assert dd.describe_sdo_abort(0x0609_0030) == 'invalid value for parameter (download only)'
    assert 'not in CiA 301' in dd.describe_sdo_abort(0x1234_5678)
