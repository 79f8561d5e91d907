"""Bad frames and bad datagrams on the bus (issue 11, item 5): counted, never a bus error.

udp_multicast tests open multicast sockets: they run in the private network namespace
(scripts/run_tests.sh), where only loopback exists.
"""
from __future__ import annotations

import socket
import time
import uuid

import can
import pytest

import harness
from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig
from canfield_ros.fieldbus.can_bus import (UDP_MULTICAST_PORT, FrameDispatcher, multicast_group_for,
                                  open_bus)
from canfield_ros.fieldbus.drive_simulator import DriveSimulator, DriveSimulatorConfig
from canfield_ros.core.setpoint_stream import MotionLimits

pytestmark = pytest.mark.netns

UNITS = cp.MotorUnits(1048576, 100.0, 1, 0.0)


def _garbage_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    return sock


def test_non_can_datagrams_and_fd_frames_are_counted_and_dropped():
    channel = f'rob-{uuid.uuid4().hex[:8]}'
    receiver = open_bus('udp_multicast', channel)
    sender = open_bus('udp_multicast', channel)
    fd_sender = can.Bus(interface='udp_multicast', channel=multicast_group_for(channel),
                        port=UDP_MULTICAST_PORT, hop_limit=1, fd=True)
    garbage = _garbage_socket()
    try:
        group = (multicast_group_for(channel), UDP_MULTICAST_PORT)
        for payload in (b'', b'\x00', b'hello, not msgpack', bytes(range(256)) * 4):
            garbage.sendto(payload, group)
        fd_sender.send(can.Message(arbitration_id=0x181, data=bytes(12), is_fd=True,
                                   is_extended_id=False))
        sender.send(can.Message(arbitration_id=0x181, data=b'\x01\x02', is_extended_id=False))
        received = []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not received:
            msg = receiver.recv(timeout=0.2)   # garbage never raises here
            if msg is not None:
                received.append(msg)
        assert [(m.arbitration_id, bytes(m.data)) for m in received] == [(0x181, b'\x01\x02')]
        assert receiver.undecodable_datagrams == 4
        assert receiver.fd_frames == 1
        dispatcher = FrameDispatcher(receiver)
        counts = dispatcher.counts()
        assert counts['undecodable_datagram'] == 4 and counts['fd_frame'] == 1
        drops = receiver.dropped_datagrams()
        assert drops is not None and drops >= 0   # the kernel's counter of this socket
    finally:
        garbage.close()
        for bus in (receiver, sender, fd_sender):
            bus.shutdown()


def test_a_garbage_flood_on_the_group_is_no_bus_error_and_faults_no_drive():
    # Bridge and simulator on udp_multicast; 5000 non-CAN datagrams/s for 1 s. Before the
    # fix each one was a receive error: the bridge declared the bus lost and the drives'
    # receive threads slept 50 ms per error, missing master heartbeats.
    channel = f'rob-{uuid.uuid4().hex[:8]}'
    sim = DriveSimulator(DriveSimulatorConfig(), interface='udp_multicast', channel=channel)
    sim.start()
    master = BridgeMaster(interface='udp_multicast', channel=channel, bitrate=1_000_000,
                          drives=[DriveConfig(n, UNITS) for n in (1, 2, 3)],
                          limits=MotionLimits.uniform(0.35, 3.05, 2.0, 10.0),
                          sync_period=0.01, master_heartbeat_timeout_ms=300)
    garbage = _garbage_socket()
    try:
        master.start()
        assert master.wait_for_boot(5.0)
        assert master.enable(3.0).success
        group = (multicast_group_for(channel), UDP_MULTICAST_PORT)
        start = time.monotonic()
        sent = 0
        while time.monotonic() - start < 1.0:
            for _ in range(50):
                garbage.sendto(b'\xc1 not a frame', group)   # 0xC1: never valid msgpack
                sent += 1
            time.sleep(0.01)
        time.sleep(0.3)
        bus = master.bus_snapshot()
        assert bus.state.value == 'active', bus.last_error
        assert bus.receive_errors == 0
        assert bus.bad_frames['undecodable_datagram'] + bus.bad_frames['rx_overflow'] >= sent
        states = [d.cia402_state for d in master.drive_snapshots()]
        assert states == [cp.Cia402State.OPERATION_ENABLED] * 3, states
        assert all(not d.emcy_active for d in master.drive_snapshots())
    finally:
        garbage.close()
        master.stop()
        sim.stop()


def test_frames_the_kernel_drops_under_a_flood_are_counted():
    # A receiver that does not keep up (here: does not read at all) loses datagrams in
    # the kernel; the count comes from the socket's own drop counter (/proc/net/udp).
    channel = f'rob-{uuid.uuid4().hex[:8]}'
    receiver = open_bus('udp_multicast', channel)
    sender = open_bus('udp_multicast', channel)
    try:
        frame = can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)
        for _ in range(20_000):
            sender.send(frame)
        harness.wait_for(lambda: (receiver.dropped_datagrams() or 0) > 0, 2.0, 'a dropped datagram')
        counts = FrameDispatcher(receiver).counts()
        assert counts['rx_overflow'] == receiver.dropped_datagrams() > 0
    finally:
        receiver.shutdown()
        sender.shutdown()
