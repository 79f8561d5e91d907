"""The bridge's SDO client (drive_boot.SdoChannel) against scripted drives: retries, late
answers, aborts named with the right object. No bus: frames go through callables."""
from __future__ import annotations

import can
import pytest

from canfield_ros.fieldbus.drive_boot import BootError, SdoChannel
from canfield_ros.fieldbus.drive_description import (ObjectAddress, SdoRead, SdoWrite,
                                            simulated_drive_object_dictionary)

NODE = 1


class ScriptedDrive:
    """Answers SDO requests as ``script(request) -> list of answers`` says, synchronously."""

    def __init__(self, script):
        self.script = script
        self.requests: list[bytes] = []
        self.channel: SdoChannel | None = None

    def send(self, cob_id: int, data: bytes) -> bool:
        assert cob_id == 0x600 + NODE
        self.requests.append(bytes(data))
        for answer in self.script(bytes(data), len(self.requests)):
            self.channel.on_response(can.Message(arbitration_id=0x580 + NODE, data=answer))
        return True


def download_ack(request: bytes) -> bytes:
    return bytes([0x60]) + request[1:4] + bytes(4)


def abort(request: bytes, code: int) -> bytes:
    return bytes([0x80]) + request[1:4] + code.to_bytes(4, 'little')


def channel_for(drive: ScriptedDrive, **kwargs) -> SdoChannel:
    drive.channel = SdoChannel(NODE, simulated_drive_object_dictionary(NODE), drive.send,
                               **kwargs)
    return drive.channel


WRITE_1017 = SdoWrite(ObjectAddress(0x1017), 100, 2, False, 'producer heartbeat')
WRITE_6060 = SdoWrite(ObjectAddress(0x6060), 8, 1, True, 'mode of operation')


def test_a_late_answer_to_a_retried_request_acknowledges_nothing_else():
    # The first 0x1017 request goes unanswered (time-out, retry); the answer to the first
    # one comes late, while 0x6060 is under way, and 0x6060 is then refused. Before the
    # fix the late 0x1017 answer acknowledged 0x6060, and the abort was blamed on the
    # write after it.
    def script(request, count):
        index = int.from_bytes(request[1:3], 'little')
        if index == 0x1017:
            return [] if count == 1 else [download_ack(request)]
        if index == 0x6060:
            return [download_ack(bytes([0x2B, 0x17, 0x10, 0x00])),   # late 0x1017 answer
                    abort(request, 0x0609_0030)]
        return [download_ack(request)]

    drive = ScriptedDrive(script)
    channel = channel_for(drive, timeout=0.05, attempts=3)
    channel.download(WRITE_1017)
    assert len(drive.requests) == 2                 # one time-out, one retry
    with pytest.raises(BootError) as failure:
        channel.download(WRITE_6060)
    text = str(failure.value)
    assert 'SDO write of 0x6060:00 = 8 (mode of operation) aborted by node 1' in text
    assert '0x06090030 (invalid value for parameter (download only))' in text
    assert channel.stale_responses == 1
    assert channel.transfers == 1


def test_a_drive_that_never_answers_times_out_after_every_attempt():
    drive = ScriptedDrive(lambda request, count: [])
    channel = channel_for(drive, timeout=0.02, attempts=3)
    with pytest.raises(BootError, match=r'no SDO answer from node 1 after 3 attempt\(s\)'):
        channel.upload(SdoRead(ObjectAddress(0x1000), 4, False, 'device type'))
    # Three requests, then the client's own abort (0x05040000, time-out).
    assert [r[0] for r in drive.requests] == [0x40, 0x40, 0x40, 0x80]
    assert drive.requests[-1][4:] == (0x0504_0000).to_bytes(4, 'little')


def test_an_upload_answer_for_another_object_is_ignored():
    def script(request, count):
        wrong = bytes([0x43, 0x18, 0x10, 0x01]) + (0x1234).to_bytes(4, 'little')
        right = bytes([0x43]) + request[1:4] + (0x0002_0192).to_bytes(4, 'little')
        return [wrong, right]

    drive = ScriptedDrive(script)
    channel = channel_for(drive, timeout=0.2, attempts=1)
    assert channel.upload(SdoRead(ObjectAddress(0x1000), 4, False, 'device type')) == 0x0002_0192
    assert channel.stale_responses == 1
