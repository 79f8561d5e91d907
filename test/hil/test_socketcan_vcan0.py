"""Smoke tests: real SocketCAN carries frames between OS processes.

Run by scripts/hil_tier.sh on vcan0 (on the host, or in a User-Mode Linux guest).
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import time

import can
import pytest

#: Frames the sender process writes; enough to overrun a too-small receive queue.
FRAME_COUNT = 500
RECEIVE_TIMEOUT_S = 10.0

# Runs in a separate process: sends the frames described on argv, in order.
SENDER_CODE = """
import json, sys
import can
channel, frames = sys.argv[1], json.loads(sys.argv[2])
with can.Bus(interface="socketcan", channel=channel) as bus:
    for can_id, extended, data in frames:
        msg = can.Message(arbitration_id=can_id, is_extended_id=extended, data=bytes.fromhex(data))
        while True:
            try:
                bus.send(msg, timeout=1.0)
                break
            except can.CanOperationError:
                pass  # transmit queue momentarily full: retry, never drop
print("sent", len(frames))
"""


def make_frames(count: int, seed: int = 20240611) -> list[tuple[int, bool, bytes]]:
    """Deterministic mix of standard/extended ids and 0..8 byte payloads."""
    import random

    rng = random.Random(seed)
    frames = []
    for i in range(count):
        extended = i % 3 == 0
        can_id = rng.randrange(1 << 29) if extended else rng.randrange(1 << 11)
        data = bytes(rng.randrange(256) for _ in range(i % 9))
        frames.append((can_id, extended, data))
    return frames


def open_receiver(channel: str) -> can.BusABC:
    bus = can.Bus(interface="socketcan", channel=channel)
    # A deep receive queue so a slow reader (one CPU in the UML guest) loses nothing.
    bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    return bus


def test_frames_cross_processes_byte_exact(can_channel, python_process, candump_frames):
    frames = make_frames(FRAME_COUNT)
    wire = json.dumps([[can_id, ext, data.hex()] for can_id, ext, data in frames])
    received = []
    with open_receiver(can_channel) as bus:
        sender = python_process(["-c", SENDER_CODE, can_channel, wire], stdout=subprocess.PIPE)
        deadline = time.monotonic() + RECEIVE_TIMEOUT_S
        while len(received) < FRAME_COUNT and time.monotonic() < deadline:
            msg = bus.recv(timeout=0.5)
            if msg is not None:
                received.append(msg)
        out, _ = sender.communicate(timeout=RECEIVE_TIMEOUT_S)
    assert sender.returncode == 0, out
    assert len(received) == FRAME_COUNT, f"received {len(received)} of {FRAME_COUNT} frames"
    for index, (msg, (can_id, extended, data)) in enumerate(zip(received, frames)):
        assert (msg.arbitration_id, msg.is_extended_id, bytes(msg.data), msg.dlc) == (
            can_id,
            extended,
            data,
            len(data),
        ), f"frame {index} differs"
        assert msg.channel == can_channel
        assert not msg.is_remote_frame and not msg.is_error_frame and not msg.is_fd

    # The bus-wide candump log saw the same frames (it flushes each line).
    wanted = [(can_channel, can_id, data) for can_id, _, data in frames]
    deadline = time.monotonic() + 2.0
    while True:
        logged = set(candump_frames())
        missing = [frame for frame in wanted if frame not in logged]
        if not missing or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not missing, f"{len(missing)} frames missing from the candump log, first {missing[0]}"


def test_cansend_frame_reaches_python_can(can_channel, candump_frames):
    cansend = shutil.which("cansend")
    if cansend is None:
        pytest.fail("cansend not found (install can-utils)")
    with open_receiver(can_channel) as bus:
        subprocess.run([cansend, can_channel, "123#DEADBEEF"], check=True, timeout=10)
        msg = bus.recv(timeout=RECEIVE_TIMEOUT_S)
    assert msg is not None, "no frame received from cansend"
    assert msg.arbitration_id == 0x123
    assert not msg.is_extended_id
    assert bytes(msg.data) == bytes.fromhex("DEADBEEF")
    assert msg.dlc == 4
    deadline = time.monotonic() + 2.0
    while (can_channel, 0x123, bytes.fromhex("DEADBEEF")) not in candump_frames():
        assert time.monotonic() < deadline, "cansend frame missing from the candump log"
        time.sleep(0.05)


def test_python_can_frame_seen_by_candump_process(can_channel, candump_frames):
    """The other direction: a frame python-can sends appears in candump's log."""
    marker = can.Message(arbitration_id=0x1ABCDE0, is_extended_id=True, data=b"\x01\x02HIL")
    with can.Bus(interface="socketcan", channel=can_channel) as bus:
        bus.send(marker, timeout=1.0)
    deadline = time.monotonic() + 2.0
    while (can_channel, 0x1ABCDE0, b"\x01\x02HIL") not in candump_frames():
        assert time.monotonic() < deadline, "python-can frame missing from the candump log"
        time.sleep(0.05)
