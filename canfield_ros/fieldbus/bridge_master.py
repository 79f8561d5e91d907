"""CANopen master of the CAN bridge: boot, SYNC, PDO streaming, drive state, bus health;
no ROS.

:class:`BridgeMaster` is everything the bridge node does on the bus, in threads of its
own, so that ROS callbacks never wait for CAN I/O and CAN timing never waits for ROS. It
is put together from parts with one job each:

- :class:`~canfield_ros.fieldbus.bus_link.BusLink`: the bus, its dispatcher, sending, health and
  re-open with back-off;
- :class:`~canfield_ros.fieldbus.bridge_boot.BootAndHoming`: each drive's boot over SDO (at bus
  open and on every unexpected boot-up frame, one thread per drive) and CiA 402 homing;
- :class:`~canfield_ros.fieldbus.bridge_cycle.CyclicExchange`: the **SYNC thread**
  (absolute-deadline schedule; a cycle half a period late or later is skipped, never sent
  in a burst) with each cycle's RPDOs from the
  :class:`~canfield_ros.core.setpoint_stream.SetpointStream`, and the TPDO decoding by the
  configured layout;
- :class:`~canfield_ros.fieldbus.bridge_requests.RequestSequencing`: enable, disable, halt and
  recover, carried out by the SYNC thread between cycles, so a halt reaches every drive in
  the same cycle;
- :class:`~canfield_ros.fieldbus.bridge_statistics.CycleStatistics`: SYNC timing and latencies;
- :mod:`canfield_ros.fieldbus.bridge_state`: what is kept and reported per drive.

This module keeps the rest: configuration, lifetime, the EMCY / heartbeat / unknown-frame
handlers (every frame it cannot use is counted by kind, :data:`BAD_FRAME_KINDS`, and
ignored), the command entry points and the snapshots.

Drives are walked through the CiA 402 state machine one transition per cycle
(:func:`~canfield_ros.fieldbus.canopen_protocol.controlword_toward`). A drive that is not in
OPERATION ENABLED (or not wanted there) has its setpoint slaved to its measured position,
so the first target a drive gets when it becomes enabled is where it stands. No RPDO is
sent to a drive whose position has not been reported yet.

A vanished or failing bus (send or receive errors) is reported in :meth:`bus_snapshot`
and reopened with exponential back-off; the drives are booted again.

Positions are θ_i of ``docs/kinematics-conventions.md`` in radians; time is
:func:`time.monotonic` seconds throughout.
"""
from __future__ import annotations

import collections
import contextlib
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import can
import numpy as np

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as ddesc
from canfield_ros.core import validation
from canfield_ros.fieldbus.bridge_statistics import CycleStatistics
from canfield_ros.fieldbus.bus_link import BusLink, BusState, frame_bits
from canfield_ros.fieldbus.can_bus import FrameDispatcher, open_bus
from canfield_ros.fieldbus.drive_description import DEFAULT_PDO_LAYOUT, DeviceFileError, PdoLayout
from canfield_ros.core.setpoint_stream import (JOINT_NAMES, NUM_MOTORS, MotionLimits, SetpointStream,
                                          Trajectory, make_trajectory, validate_positions)
from canfield_ros.fieldbus.bridge_boot import BootAndHoming
from canfield_ros.fieldbus.bridge_cycle import CyclicExchange, describe_missed_syncs, drive_controlword
from canfield_ros.fieldbus.bridge_requests import RequestSequencing
from canfield_ros.fieldbus.bridge_state import (RPDO_SOURCES, VELOCITY_OFFSET, BusSnapshot,
                                       CycleSample, DriveConfig, DriveSnapshot, DriveState,
                                       PendingRequest, RequestOutcome, Throttle,
                                       latency_start)
from canfield_ros.core.validation import show

__all__ = ['BAD_FRAME_KINDS', 'BusState', 'DriveConfig', 'DriveSnapshot', 'BusSnapshot',
           'CycleSample', 'RequestOutcome', 'BridgeMaster', 'drive_controlword',
           'frame_bits', 'describe_missed_syncs']

#: Kinds of received frames the master counts as bad and ignores.
BAD_FRAME_KINDS = (
    'unknown_id',          # COB-ID outside the predefined connection set
    'wrong_length',        # a PDO of a configured drive with the wrong data length
    'malformed_emcy',      # EMCY of a configured drive that is not 8 bytes
    'malformed_sdo',       # SDO frame for/from a configured drive that does not decode
    'malformed_heartbeat',  # heartbeat of a configured drive with a bad length or state
    'invalid_statusword',  # TPDO1 whose statusword encodes no CiA 402 state
    'foreign_node',        # frames of node ids that are not configured drives
    'master_conflict',     # SYNC, NMT, RPDO or master heartbeat sent by someone else
    'unexpected_sdo',      # well-formed SDO traffic the master never asked for
    'extended_id',         # 29-bit identifiers (the protocol uses 11-bit only)
    'remote_frame',        # RTR frames
    'error_frame',         # CAN error frames reported by the interface
    'fd_frame',            # CAN FD frames (the protocol is classic CAN)
    'undecodable_datagram',  # udp_multicast datagrams that are not CAN frames
    'rx_overflow',         # frames the receiver dropped (kernel receive buffer full)
)

class BridgeMaster(BootAndHoming, RequestSequencing, CyclicExchange):
    """CANopen master for three CiA 402 drives in cyclic synchronous position mode.

    Parameters
    ----------
    interface, channel : str
        Bus, as for :func:`canfield_ros.fieldbus.can_bus.open_bus`.
    bitrate : int
        Nominal bit rate (bit/s); used for the bus-load figure and checked by ``open_bus``.
    drives : sequence of DriveConfig, length 3
        Motors 1..3 (θ1..θ3) in order.
    limits : MotionLimits
        Motor, velocity and acceleration limits of the setpoint stream.
    sync_period : float
        SYNC period, seconds (0.0005..0.1).
    master_node_id : int
        Node id whose heartbeat (0x700 + id) the master produces; not one of the drives.
    master_heartbeat_period : float
        Seconds between master heartbeats (> 0).
    following_error_fault : float
        |setpoint − measured| (rad) beyond which an enabled drive is treated as not
        following (its setpoint is re-seated on recover).
    logger : logging.Logger-like or None
        Receives ``debug/info/warning/error(str)`` calls (an rclpy logger works).
    bus_factory : callable
        ``bus_factory(interface, channel, bitrate) -> can.BusABC``; for tests.
    reopen_backoff : tuple of float
        First and largest wait (s) between attempts to reopen a lost bus.
    switch_interval : float or None
        :meth:`start` lowers the interpreter's thread switch interval
        (:func:`sys.setswitchinterval`, process-wide) to at most this many seconds, and to
        at most a tenth of ``sync_period``, so that the SYNC thread gets the GIL on time;
        None leaves it alone.
    sync_priority : int
        0: the SYNC thread runs with the process's normal scheduling. 1..99: it asks for
        ``SCHED_FIFO`` at this priority (Linux; needs ``CAP_SYS_NICE`` or an ``rtprio``
        limit, e.g. in /etc/security/limits.conf). Refused, it goes on with normal
        scheduling and logs a warning; :attr:`sync_scheduling` says which it got.
    pdo_layout : PdoLayout
        Which objects the RPDOs and TPDOs carry (written to every drive at boot).
    heartbeat_period_ms : int
        Producer heartbeat time written to the drives (0x1017), ms, 1..65535.
    master_heartbeat_timeout_ms : int
        Consumer heartbeat time written to the drives (0x1016), ms: at least twice the
        master heartbeat period; 0 = the drives do not watch the master.
    following_error_window : float
        Written to 0x6065 (converted to counts per motor), rad.
    following_error_timeout_ms : int
        Written to 0x6066, ms.
    boot_timeout : float
        Longest wait for a drive's boot-up frame after NMT reset communication, s.
    sdo_timeout : float
        Response time-out of one SDO request, s.
    sdo_attempts : int
        Attempts per SDO request before the boot fails on a time-out.
    feedforward : bool
        True: stream the setpoint velocity as velocity offset 0x60B1 (where an RPDO maps
        it) and lead the setpoints by the drive path's delay (see :attr:`setpoint_lead`).
        False: the setpoint of the cycle computed for deadline D is the stream at
        D + ``sync_period`` (it takes effect at the next SYNC), velocity offset 0.
    drive_lag_time : float
        The drives' position-loop lag behind a ramp, s (≥ 0): added to the lead only with
        ``feedforward`` and no velocity offset mapped (which cancels that lag).

    Every drive is booted when the bus opens and whenever it sends a boot-up frame: see
    :mod:`canfield_ros.fieldbus.drive_boot`. A drive whose boot fails is not started and
    :meth:`enable` is refused until :meth:`recover` boots it successfully.
    """

    def __init__(self, *, interface: str, channel: str, bitrate: int,
                 drives: Sequence[DriveConfig], limits: MotionLimits, sync_period: float = 0.01,
                 master_node_id: int = 0x7F, master_heartbeat_period: float = 0.1,
                 following_error_fault: float = 0.5, logger: Any = None,
                 bus_factory: Callable[[str, str, int], can.BusABC] = open_bus,
                 reopen_backoff: tuple[float, float] = (0.1, 5.0),
                 switch_interval: float | None = 0.0005, sync_priority: int = 0,
                 pdo_layout: PdoLayout = DEFAULT_PDO_LAYOUT, heartbeat_period_ms: int = 100,
                 master_heartbeat_timeout_ms: int = 1000,
                 following_error_window: float = 0.1, following_error_timeout_ms: int = 100,
                 boot_timeout: float = 1.0, sdo_timeout: float = 0.3,
                 sdo_attempts: int = 3, feedforward: bool = True,
                 drive_lag_time: float = 0.0) -> None:
        if len(drives) != NUM_MOTORS:
            raise ValueError(f'drives must list {NUM_MOTORS} drives, got {len(drives)}')
        node_ids = [d.node_id for d in drives]
        if len(set(node_ids)) != NUM_MOTORS:
            raise ValueError(f'drive node ids {node_ids} must be distinct')
        cp.validate_node_id(master_node_id)
        if master_node_id in node_ids:
            raise ValueError(f'master_node_id {master_node_id} is also a drive node id '
                             f'({node_ids})')
        if not (isinstance(sync_period, (int, float)) and 0.0005 <= sync_period <= 0.1):
            raise ValueError(f'sync_period = {show(sync_period)} s is outside [0.0005, 0.1]')
        if not (isinstance(sync_priority, int) and 0 <= sync_priority <= 99):
            raise ValueError(f'sync_priority = {show(sync_priority)} must be an integer in 0..99 '
                             '(0 = normal scheduling, 1..99 = SCHED_FIFO priority)')
        if not (isinstance(bitrate, int) and bitrate > 0):
            raise ValueError(f'can_bitrate = {show(bitrate)} must be a positive integer (bit/s)')
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.sync_period = float(sync_period)
        self.master_node_id = master_node_id
        self.master_heartbeat_period = validation.positive(
            'master_heartbeat_period', master_heartbeat_period)
        self.following_error_fault = validation.positive(
            'following_error_fault', following_error_fault)
        period_ms = self.master_heartbeat_period * 1000.0
        validation.integer_in_range('heartbeat_period_ms', heartbeat_period_ms, 1, 0xFFFF)
        validation.integer_in_range('master_heartbeat_timeout_ms', master_heartbeat_timeout_ms, 0, 0xFFFF)
        if master_heartbeat_timeout_ms and master_heartbeat_timeout_ms < 2.0 * period_ms:
            raise ValueError(f'master_heartbeat_timeout_ms = {master_heartbeat_timeout_ms} '
                             f'must be at least twice the master heartbeat period '
                             f'({period_ms:g} ms), or the drives fault on a single late '
                             'heartbeat')
        validation.integer_in_range('following_error_timeout_ms', following_error_timeout_ms, 0, 0xFFFF)
        self.heartbeat_period_ms = heartbeat_period_ms
        self.master_heartbeat_timeout_ms = master_heartbeat_timeout_ms
        self.following_error_window = validation.positive('following_error_window',
                                                             following_error_window)
        self.following_error_timeout_ms = following_error_timeout_ms
        self.boot_timeout = validation.positive('boot_timeout', boot_timeout)
        self.sdo_timeout = validation.positive('sdo_timeout', sdo_timeout)
        if not (isinstance(sdo_attempts, int) and 1 <= sdo_attempts <= 10):
            raise ValueError(f'sdo_attempts = {show(sdo_attempts)} must be an integer in 1..10')
        self.sdo_attempts = sdo_attempts
        ddesc.interpolation_time_period(self.sync_period)  # ValueError if it has no form
        if not isinstance(pdo_layout, PdoLayout):
            raise ValueError(f'pdo_layout = {show(pdo_layout)} must be a PdoLayout')
        for pdo in pdo_layout.rpdos:
            for address in pdo:
                if address not in RPDO_SOURCES:
                    raise ValueError(f'RPDO object {address}: the bridge streams only '
                                     f'{", ".join(str(a) for a in RPDO_SOURCES)}')
        self.pdo_layout = pdo_layout
        if not isinstance(feedforward, bool):
            raise ValueError(f'feedforward = {show(feedforward)} must be a bool')
        if not (isinstance(drive_lag_time, (int, float)) and not isinstance(drive_lag_time, bool)
                and math.isfinite(drive_lag_time) and drive_lag_time >= 0):
            raise ValueError(f'drive_lag_time = {show(drive_lag_time)} s must be a finite number '
                             '>= 0')
        self.feedforward = feedforward
        self.drive_lag_time = float(drive_lag_time)
        #: Whether the RPDOs carry the velocity offset (the feed-forward is streamed).
        self.streams_velocity_offset = feedforward and any(
            VELOCITY_OFFSET in pdo for pdo in pdo_layout.rpdos)
        # The RPDO sent after the SYNC at D takes effect at the next SYNC (D + T); with
        # feed-forward, the drive's interpolation reaches it one interpolation period
        # (= T, written to 0x60C2 at boot) later, and without a velocity offset the
        # position loop lags a ramp by drive_lag_time more.
        self.setpoint_lead = self.sync_period
        if feedforward:
            self.setpoint_lead += self.sync_period
            if not self.streams_velocity_offset:
                self.setpoint_lead += self.drive_lag_time
        self._logger = logger or logging.getLogger(__name__)
        self._switch_interval = switch_interval
        self.sync_priority = sync_priority
        self._sync_scheduling = 'not started'

        self._lock = threading.RLock()
        self._drives = [DriveState(i, d) for i, d in enumerate(drives)]
        self._drive_by_node = {d.config.node_id: d for d in self._drives}
        self._stream = SetpointStream(limits, self.sync_period)
        for d in self._drives:
            self._prepare_boot(d)
        self._halt = False
        self._requests: collections.deque[PendingRequest] = collections.deque()
        self._throttle = Throttle(1.0)
        self._link = BusLink(interface, channel, bitrate, logger=self._logger,
                             throttle=self._throttle, bus_factory=bus_factory,
                             reopen_backoff=reopen_backoff)
        self._bad = collections.Counter({kind: 0 for kind in BAD_FRAME_KINDS})
        self._rejected_commands = 0

        self._thread: threading.Thread | None = None
        self._running = False
        self._cycle = 0
        self._statistics = CycleStatistics()
        self._enable_timeout = 2.0       # of the last enable/recover: how long a drive may take
        self._resume_after_gap = False   # the SYNC thread skipped cycles: re-seat the stream
        self._worst_lateness = 0.0       # since the last take_sync_lateness()
        self._next_heartbeat = 0.0
        self._pending_command_time: float | None = None
        self._cycle_condition = threading.Condition()
        self._last_sample: CycleSample | None = None
        self._stopped = threading.Event()
        self._stopped.set()
        # Software position limits written after set_limits: one batch at a time, the
        # latest only (see _write_position_limits).
        self._limit_writes_lock = threading.Lock()
        self._limits_generation = 0

    # ================================================================== lifetime
    def start(self) -> None:
        """Open the bus, start receiving and start the SYNC thread.

        A bus that cannot be opened now is reported as LOST and retried by the SYNC
        thread with back-off.
        """
        if self._thread is not None:
            raise RuntimeError('BridgeMaster already started')
        if self._switch_interval is not None:
            # With CPython's default 5 ms switch interval, other busy threads of the
            # process (executors, a simulator, the receive thread) can keep the GIL from
            # the SYNC thread for several periods; a shorter interval bounds that wait.
            interval = min(self._switch_interval, self.sync_period / 10.0)
            if sys.getswitchinterval() > interval:
                sys.setswitchinterval(interval)
        self._running = True
        self._stopped.clear()
        self._try_open_bus()
        self._thread = threading.Thread(target=self._sync_loop, name='canfield-sync',
                                        daemon=True)
        self._thread.start()

    def stop(self, halt_time: float = 0.5, disable_time: float = 0.5) -> None:
        """Halt, then disable every drive, then stop SYNC, heartbeat, receiving and the bus.

        Idempotent.

        Parameters
        ----------
        halt_time : float
            Longest wait (s) for the drives to stand still after the halt.
        disable_time : float
            Longest wait (s) for the drives to leave OPERATION ENABLED.
        """
        thread = self._thread
        if thread is None:
            return
        if thread.is_alive() and self._link.state is not BusState.LOST:
            with self._lock:
                any_enabled = any(d.wanted or d.cia402_state is cp.Cia402State.OPERATION_ENABLED
                                  for d in self._drives)
            if any_enabled:
                self._submit('halt', 1.0).done.wait(1.0)
                self._wait_still(halt_time)
                self._submit('disable', disable_time).done.wait(disable_time + 0.5)
        self._running = False
        thread.join(timeout=2.0)
        self._thread = None
        self._link.close()
        with self._lock:
            self._link.state = BusState.STOPPED
            for request in self._requests:
                request.finish(False, 'bridge shutting down')
            self._requests.clear()
        self._stopped.set()
        with self._cycle_condition:
            self._cycle_condition.notify_all()

    def _wait_still(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                moving = [d for d in self._drives if d.velocity_counts not in (None, 0)
                          and time.monotonic() - d.pdo_time < 0.5]
            if not moving:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(self.sync_period)

    def wait_until_still(self, timeout: float) -> bool:
        """Wait (at most ``timeout`` s) until no drive with fresh PDOs reports a velocity;
        True if they all stand still (e.g. after :meth:`halt`)."""
        return self._wait_still(timeout)

    @contextlib.contextmanager
    def stalled(self) -> Iterator[None]:
        """Hold the master's cycle lock for the ``with`` block: the SYNC thread stops at its
        next cycle, as in a process that is not scheduled, while the drives run on.

        For reproducing a stalled bridge deterministically (tests, benchmarks); nothing in
        the package uses it.
        """
        with self._lock:
            yield

    @property
    def running(self) -> bool:
        """True between :meth:`start` and :meth:`stop`."""
        return self._thread is not None

    # ================================================================== bus handling
    def _try_open_bus(self) -> bool:
        reopened = self._link.open(self._register_handlers)
        if reopened is None:
            return False
        # A (re)opened bus: boot and configure every drive (they may have been reset or
        # power-cycled meanwhile); each is NMT-started once configured, and stays
        # disabled until asked.
        for drive in self._drives:
            self._start_boot(drive, 'bus opened' if not reopened else 'bus reopened')
        return True

    def _register_handlers(self, dispatcher: FrameDispatcher) -> None:
        for drive in self._drives:
            node = drive.config.node_id
            if drive.plan is not None:
                for mapping in drive.plan.tpdos:
                    dispatcher.add_handler(mapping.cob_id(node),
                                           self._make_tpdo_handler(drive, mapping))
            dispatcher.add_handler(cp.sdo_tx_cob_id(node), self._make_sdo_handler(drive))
            dispatcher.add_handler(cp.emcy_cob_id(node), self._on_emcy)
            dispatcher.add_handler(cp.heartbeat_cob_id(node), self._on_heartbeat)
        dispatcher.add_fallback(self._on_other_frame)

    # ================================================================== drive boot


    def _send(self, msg: can.Message) -> bool:
        return self._link.send(msg)

    # ================================================================== receive handlers
    def _count_rx(self, msg: can.Message) -> None:
        self._link.count_rx(msg)

    def _bad_frame(self, kind: str, msg: can.Message, detail: str) -> None:
        with self._lock:
            self._bad[kind] += 1
        if self._throttle(f'bad-{kind}'):
            self._logger.warning(f'ignored CAN frame 0x{msg.arbitration_id:03X} '
                                 f'[{msg.dlc}] {bytes(msg.data).hex(" ")}: {kind}: {detail}')

    def _on_emcy(self, msg: can.Message) -> None:
        self._count_rx(msg)
        drive = self._drive_by_node[msg.arbitration_id - 0x080]
        try:
            emcy = cp.decode_emcy(msg.data)
        except cp.ProtocolError as error:
            self._bad_frame('malformed_emcy', msg, str(error))
            return
        with self._lock:
            drive.last_emcy = emcy
            drive.emcy_time = time.monotonic()
            drive.emcy_active = emcy.error_code != cp.EMCY_NO_ERROR
        if emcy.error_code == cp.EMCY_NO_ERROR:
            self._logger.info(f'{JOINT_NAMES[drive.motor]} (node {drive.config.node_id}): '
                              'EMCY error reset')
        elif self._throttle(f'emcy-{drive.config.node_id}-{emcy.error_code}'):
            self._logger.error(f'{JOINT_NAMES[drive.motor]} (node {drive.config.node_id}): '
                               f'EMCY 0x{emcy.error_code:04X} {emcy.description} '
                               f'(error register 0x{emcy.error_register:02X})')

    def _on_heartbeat(self, msg: can.Message) -> None:
        self._count_rx(msg)
        drive = self._drive_by_node[msg.arbitration_id - 0x700]
        try:
            state = cp.decode_heartbeat(msg.data)
        except cp.ProtocolError as error:
            self._bad_frame('malformed_heartbeat', msg, str(error))
            return
        now = time.monotonic()
        booted = expected = False
        with self._lock:
            booted = state is cp.NmtState.BOOTUP
            drive.nmt_state = state
            drive.heartbeat_time = now
            if booted:
                drive.boot_count += 1
                expected = drive.awaiting_bootup
                if expected:
                    # The answer to our own NMT reset communication.
                    drive.awaiting_bootup = False
                    drive.bootup.set()
                else:
                    # A reboot (power loss, reset) drops the drive out of operation and
                    # loses its configuration: it is booted again, and must be enabled
                    # again explicitly, from its measured position.
                    if drive.wanted:
                        drive.dropped_out = ('rebooted while enabled (power loss?): '
                                             'reconfigured, call recover')
                    drive.wanted = drive.reached = False
                    # Not configured from this instant (its boot starts below, outside the
                    # lock): an enable meanwhile must wait for the boot, not NMT-start it
                    # or take its last statusword from before the reboot.
                    drive.boot_state = 'booting'
                    drive.statusword = drive.cia402_state = None
        if booted and not expected:
            self._logger.warning(f'{JOINT_NAMES[drive.motor]} (node {drive.config.node_id}) '
                                 'booted (power loss or reset): configuring it again; '
                                 'disabled until enabled again')
            self._start_boot(drive, 'the drive rebooted')

    def _on_other_frame(self, msg: can.Message) -> None:
        # Error, remote and 29-bit frames never get here: the dispatcher counts and drops
        # them (see bus_snapshot).
        self._count_rx(msg)
        kind, node = cp.classify_cob_id(msg.arbitration_id)
        if kind is cp.FrameKind.UNKNOWN or kind is cp.FrameKind.TIME:
            self._bad_frame('unknown_id', msg, 'not a COB-ID this bus uses')
        elif kind in (cp.FrameKind.SYNC, cp.FrameKind.NMT):
            self._bad_frame('master_conflict', msg, f'{kind.value} from another master')
        elif node == self.master_node_id:
            self._bad_frame('master_conflict', msg, f'frame claims the master node id {node}')
        elif node not in self._drive_by_node:
            self._bad_frame('foreign_node', msg, f'{kind.value} of node {node}, which is not '
                            f'a configured drive {sorted(self._drive_by_node)}')
        elif kind in (cp.FrameKind.SDO_TX, cp.FrameKind.SDO_RX):
            try:
                if kind is cp.FrameKind.SDO_TX:
                    cp.decode_sdo_response(msg.data)
                else:
                    cp.decode_sdo_request(msg.data)
            except cp.ProtocolError as error:
                self._bad_frame('malformed_sdo', msg, str(error))
            else:
                self._bad_frame('unexpected_sdo', msg, 'SDO traffic the bridge did not start')
        elif kind is cp.FrameKind.RPDO1:
            self._bad_frame('master_conflict', msg, f'RPDO1 of node {node} from another master')
        else:
            self._bad_frame('unknown_id', msg, f'{kind.value} of node {node} is not mapped')

    # ================================================================== commands (any thread)
    def set_limits(self, limits: MotionLimits) -> None:
        """Replace the motion limits; goals accepted later are checked against them.

        The drives' software position limits (0x607D) follow: the boot plans are remade
        and the configured drives get the new limits over SDO, in a thread of their own.
        """
        with self._lock:
            self._stream.limits = limits
            self._limits_generation += 1
            generation = self._limits_generation
            writes = []
            for d in self._drives:
                if d.od is None or d.plan is None:
                    continue  # its file is unusable: the next boot reads it again
                try:
                    d.plan, d.homing_writes = self._plan_for(d, d.od)
                    if d.boot_state == 'configured' and d.homed:
                        # Homed or absolute: the new limits in counts mean something.
                        counts = self._boot_settings(d, ddesc.Identity()).position_limits_counts
                        writes.append((d, ddesc.position_limit_writes(d.od, *counts)))
                except (DeviceFileError, ValueError) as error:
                    self._logger.error(f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}): '
                                       f'the new motor limits do not fit the drive: {error}; '
                                       'its boot plan keeps the old ones')
        if writes and self._running:
            threading.Thread(target=self._write_position_limits, args=(writes, generation),
                             name='canfield-limits', daemon=True).start()


    @property
    def limits(self) -> MotionLimits:
        """The motion limits in force."""
        return self._stream.limits

    def _check_accepting(self) -> None:
        if not any(d.wanted for d in self._drives):
            raise ValueError('drives are not enabled: call the enable service first')
        if self._halt:
            raise ValueError('halted: call the enable service to resume')
        unhomed = [f'{JOINT_NAMES[d.motor]} (node {d.config.node_id})' for d in self._drives
                   if not d.homed]
        if unhomed:
            raise ValueError(f'{", ".join(unhomed)} not homed (incremental encoder: its '
                             'counts mean nothing yet): call home_drives first')

    def submit_target(self, positions: Sequence[float], received_at: float | None = None
                      ) -> np.ndarray:
        """Move to one setpoint (θ1, θ2, θ3 in rad) under the limits, and hold it.

        ``received_at`` (:func:`time.monotonic` time the command reached the process; None =
        now) starts the command -> RPDO latency of :meth:`command_latencies`.

        Returns
        -------
        numpy.ndarray, shape (3,)
            The accepted target.

        Raises
        ------
        ValueError
            Rejected (the reason is in the message); the previous goal stays.
        """
        received = latency_start(received_at, time.monotonic())
        try:
            with self._lock:
                self._check_accepting()
                target = self._stream.set_target(positions)
                self._pending_command_time = received
            return target
        except ValueError:
            self._rejected_commands += 1
            raise

    def submit_trajectory(self, times: Sequence[float], positions: Any,
                          velocities: Any | None, start_time: float | None = None,
                          received_at: float | None = None) -> Trajectory:
        """Stream a trajectory (stream order θ1..θ3) starting at ``start_time``.

        Parameters
        ----------
        times : sequence of float, shape (N,)
            Time from start of each point, seconds, strictly increasing.
        positions : array_like, shape (N, 3)
            Radians.
        velocities : array_like, shape (N, 3), or None
            rad/s; None for linear interpolation.
        start_time : float or None
            :func:`time.monotonic` time of ``times`` = 0; None = now.
        received_at : float or None
            :func:`time.monotonic` time the command reached the process (None = now); the
            start of the command -> RPDO latency of :meth:`command_latencies`.

        Returns
        -------
        Trajectory
            What is streamed (it starts from the current setpoint).

        Raises
        ------
        ValueError
            Rejected (the reason is in the message); the previous goal stays.
        """
        received = time.monotonic()
        try:
            start = received if start_time is None else start_time
            # Validation grows with the message: done before taking the lock the SYNC
            # thread needs every cycle (make_trajectory bounds the message's size).
            limits = self._stream.limits
            trajectory = make_trajectory(start, times, positions, velocities, limits)
            with self._lock:
                self._check_accepting()
                if self._stream.limits is not limits:  # changed meanwhile: check again
                    trajectory = make_trajectory(start, times, positions, velocities,
                                                 self._stream.limits)
                streamed = self._stream.set_trajectory(trajectory, received)
                self._pending_command_time = latency_start(received_at, received)
            return streamed
        except ValueError:
            self._rejected_commands += 1
            raise

    def hold(self) -> None:
        """Drop the goal and stop where the acceleration limit allows (empty trajectory)."""
        with self._lock:
            if self._stream.initialized and not self._halt:
                self._stream.hold()

    def count_rejected_command(self) -> None:
        """Count a command rejected before it reached the master (e.g. wrong names)."""
        self._rejected_commands += 1

    def validate_positions(self, positions: Sequence[float]) -> np.ndarray:
        """Check ``positions`` against the motor limits (ValueError naming the bad value)."""
        return validate_positions(positions, self._stream.limits)


    # ================================================================== homing


    # ================================================================== snapshots
    def drive_snapshots(self) -> list[DriveSnapshot]:
        """Per-drive state, motors 1..3."""
        now = time.monotonic()
        with self._lock:
            setpoint = self._stream.position
            setpoint_velocity = self._stream.velocity
            snapshots = []
            for d in self._drives:
                measured = d.measured
                velocity = (math.nan if d.velocity_counts is None
                            else float(d.units.rad_s_from_velocity_counts(d.velocity_counts)))
                following = (d.previous_setpoint - measured) if d.running else 0.0
                snapshots.append(DriveSnapshot(
                    motor=d.motor, node_id=d.config.node_id, nmt_state=d.nmt_state,
                    heartbeat_age=now - d.heartbeat_time, boot_count=d.boot_count,
                    statusword=d.statusword, cia402_state=d.cia402_state,
                    pdo_age=now - d.pdo_time, position=measured, velocity=velocity,
                    torque_per_mille=d.torque_per_mille, position_counts=d.position_counts,
                    last_emcy=d.last_emcy, last_emcy_age=now - d.emcy_time,
                    emcy_active=d.emcy_active, enable_requested=d.wanted, enabled=d.running,
                    halted=self._halt, setpoint=float(setpoint[d.motor]),
                    setpoint_velocity=float(setpoint_velocity[d.motor]),
                    target_counts=d.target_counts,
                    following_error=float(following) if math.isfinite(following) else 0.0,
                    controlword=d.controlword, dropped_out=d.dropped_out,
                    boot_state=d.boot_state, boot_message=d.boot_message,
                    boot_transfers=d.boot_transfers, boot_duration=d.boot_duration,
                    homed=d.homed))
            return snapshots

    def bus_snapshot(self) -> BusSnapshot:
        """Bus health and counters."""
        link = self._link
        counts = link.counts()
        with self._lock:
            bad = dict(self._bad)
            # The dispatcher drops these before any handler sees them.
            for ours, theirs in (('extended_id', 'extended'), ('remote_frame', 'remote'),
                                 ('error_frame', 'error_frame'), ('fd_frame', 'fd_frame'),
                                 ('undecodable_datagram', 'undecodable_datagram'),
                                 ('rx_overflow', 'rx_overflow'),
                                 ('handler_error', 'handler_error')):
                bad[ours] = bad.get(ours, 0) + counts.get(theirs, 0)
            dropped = sum(counts.get(kind, 0) for kind in (
                'extended', 'remote', 'error_frame', 'fd_frame', 'undecodable_datagram',
                'rx_overflow'))
            return BusSnapshot(
                state=link.state, interface=self.interface, channel=self.channel,
                frames_rx=link.frames_rx + dropped, frames_tx=link.frames_tx, bad_frames=bad,
                sync_cycles=self._cycle, missed_syncs=self._statistics.missed,
                send_errors=link.send_errors, receive_errors=link.receive_errors,
                reopen_count=link.reopen_count, last_error=link.last_error,
                rejected_commands=self._rejected_commands)

    def traffic_bits(self) -> tuple[int, int]:
        """Worst-case bits sent and received so far (see :func:`frame_bits`)."""
        return self._link.bits_tx, self._link.bits_rx

    def wait_for_cycle(self, after: int, timeout: float) -> CycleSample | None:
        """Wait for a SYNC cycle later than ``after``; returns its sample or None."""
        with self._cycle_condition:
            self._cycle_condition.wait_for(
                lambda: (self._last_sample is not None and self._last_sample.cycle > after)
                or self._stopped.is_set(), timeout)
            sample = self._last_sample
        if sample is None or sample.cycle <= after:
            return None
        return sample

    def sync_intervals(self) -> np.ndarray:
        """Measured intervals between consecutive SYNC sends, seconds (most recent last)."""
        return self._statistics.sync_intervals(self._cycle)

    def cycle_durations(self) -> np.ndarray:
        """Time each cycle took from SYNC to the last RPDO sent, seconds."""
        return self._statistics.cycle_durations()

    def command_latencies(self) -> np.ndarray:
        """Seconds from each accepted command to the first RPDO that carried it."""
        return self._statistics.command_latencies()

    def reset_statistics(self) -> None:
        """Forget timing samples (for benchmarks)."""
        with self._lock:
            self._statistics.reset()

    def take_sync_lateness(self) -> float:
        """Worst lateness of the SYNC thread's wake-ups (s) since the last call; 0 if
        never late. A stalled bridge process shows here, not as dead drives."""
        worst, self._worst_lateness = self._worst_lateness, 0.0
        return max(0.0, worst)

    def receive_age(self) -> float:
        """Seconds since the receive thread last handled a frame (inf: never)."""
        return time.monotonic() - self._link.last_rx_time

    @property
    def sync_scheduling(self) -> str:
        """How the SYNC thread is scheduled, e.g. ``SCHED_FIFO priority 50`` or
        ``normal (SCHED_FIFO 50 refused: ...)``."""
        return self._sync_scheduling

    # ================================================================== SYNC thread


