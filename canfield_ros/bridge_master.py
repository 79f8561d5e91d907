"""CANopen master of the CAN bridge: SYNC, PDO streaming, drive state, bus health; no ROS.

:class:`BridgeMaster` is everything the bridge node does on the bus, in threads of its
own, so that ROS callbacks never wait for CAN I/O and CAN timing never waits for ROS:

- a **SYNC thread** with absolute-deadline scheduling (sleep, then a short spin on
  :func:`time.monotonic`; the deadline advances by exactly one period per cycle, so the
  rate never drifts; a cycle that would start half a period late or later is counted as
  missed and skipped, never sent in a burst). Each cycle it sends SYNC, steps the
  :class:`~canfield_ros.setpoint_stream.SetpointStream`, sends one RPDO1 (controlword +
  target position) per drive and, when due, the master heartbeat;
- the **receive thread** of a :class:`~canfield_ros.can_bus.FrameDispatcher`, which
  decodes TPDO1/TPDO2, EMCY and heartbeat frames of the configured drives into per-drive
  state, and counts every frame it cannot use by kind (:data:`BAD_FRAME_KINDS`) without
  acting on it.

Drives are walked through the CiA 402 state machine one transition per cycle
(:func:`~canfield_ros.canopen_protocol.controlword_toward`). A drive that is not in
OPERATION ENABLED (or not wanted there) has its setpoint slaved to its measured position,
so the first target a drive gets when it becomes enabled is where it stands. No RPDO is
sent to a drive whose position has not been reported yet.

Requests (:meth:`BridgeMaster.enable`, ``disable``, ``halt``, ``recover``) are carried
out by the SYNC thread between cycles, so a halt reaches every drive in the same cycle;
the calling thread only waits for the outcome, with a time-out.

A vanished or failing bus (send or receive errors) is reported in :meth:`bus_snapshot`
and reopened with exponential back-off; drives keep their state and are expected to
have faulted on the lost master heartbeat (recover them).

Positions are θ_i of ``docs/kinematics-conventions.md`` in radians; time is
:func:`time.monotonic` seconds throughout.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from canfield_ros import canopen_protocol as cp
from canfield_ros import drive_description as ddesc
from canfield_ros.bridge_statistics import CycleStatistics
from canfield_ros.bus_link import BusLink, BusState, frame_bits
from canfield_ros.can_bus import FrameDispatcher, open_bus
from canfield_ros.drive_boot import BootError, BootResult, SdoChannel, run_boot
from canfield_ros.drive_description import (DEFAULT_PDO_LAYOUT, BootPlan, BootSettings,
                                            DeviceFileError, ObjectAddress, PdoLayout,
                                            PdoMapping)
from canfield_ros.setpoint_stream import (JOINT_NAMES, NUM_MOTORS, MotionLimits, SetpointStream,
                                          Trajectory, make_trajectory, validate_positions)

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

_DRIVE_HANDLED_KINDS = {cp.FrameKind.TPDO1, cp.FrameKind.TPDO2, cp.FrameKind.EMCY,
                        cp.FrameKind.HEARTBEAT, cp.FrameKind.SDO_TX}

# Spin (instead of sleep) for the last part of a wait: sleep overshoots by ~0.1 ms.
_SPIN_SECONDS = 0.0003
# How long before its deadline a cycle is computed (at most a quarter period).
_COMPUTE_LEAD_SECONDS = 0.0004
_CONTROLWORD = ObjectAddress(0x6040)
_TARGET_POSITION = ObjectAddress(0x607A)
#: What the master can put into an RPDO.
_RPDO_SOURCES = (_CONTROLWORD, _TARGET_POSITION)
#: TPDO objects the master uses, and the _Drive field each one lands in.
_TPDO_FIELDS = {ObjectAddress(0x6041): 'statusword', ObjectAddress(0x6064): 'position_counts',
                ObjectAddress(0x606C): 'velocity_counts',
                ObjectAddress(0x6077): 'torque_per_mille'}
_STATUSWORD = ObjectAddress(0x6041)
# Feedback older than this many SYNC periods is stale in a cycle sample (a TPDO answers
# each SYNC within a fraction of a period; this is two SYNCs gone unanswered).
_STALE_PERIODS = 2.5
# CiA 402 homing mode: controlword bit 4 starts; statusword bits 10, 12, 13.
_CW_HOMING_START = 1 << 4
_SW_HOMING_ATTAINED = 1 << 12
_SW_HOMING_ERROR = 1 << 13
_POSITION_ACTUAL = ObjectAddress(0x6064)
_VELOCITY_ACTUAL = ObjectAddress(0x606C)


@dataclass(frozen=True)
class DriveConfig:
    """One drive on the bus.

    Attributes
    ----------
    node_id : int
        CANopen node id, 1..127.
    units : canopen_protocol.MotorUnits
        Counts ↔ θ_i conversion for this motor.
    device_file : str
        Path of the drive's EDS or DCF; ``''`` is the built-in simulated drive.
    expected_identity : tuple of int
        Vendor id, product code, revision (0x1018 sub 1..3) expected at boot: -1 takes the
        device file's value, 0 skips the check.
    extra_writes : tuple of (ObjectAddress, int)
        SDO writes after the bridge's own, in order (vendor objects).
    homing : HomingSettings
        CiA 402 homing of an incremental encoder (:meth:`BridgeMaster.home_drives`);
        method 0: absolute encoder, never homed.
    """

    node_id: int
    units: cp.MotorUnits
    device_file: str = ''
    expected_identity: tuple[int, int, int] = (-1, -1, -1)
    extra_writes: tuple[tuple[ObjectAddress, int], ...] = ()
    homing: ddesc.HomingSettings = ddesc.HomingSettings()

    def __post_init__(self) -> None:
        cp.validate_node_id(self.node_id)
        if len(self.expected_identity) != 3:
            raise ValueError(f'expected_identity = {self.expected_identity!r} must be '
                             '(vendor id, product code, revision)')


@dataclass(frozen=True)
class DriveSnapshot:
    """What the master knows about one drive, at one instant.

    Positions in radians (θ_i), velocities in rad/s, ages in seconds (``inf`` = never).

    Attributes
    ----------
    motor : int
        0, 1, 2 for motors 1..3.
    node_id : int
        CANopen node id.
    nmt_state : NmtState or None
        From the last heartbeat.
    heartbeat_age : float
        Since the last heartbeat (or boot-up) frame.
    boot_count : int
        Boot-up frames seen (reboots, power cycles).
    statusword : int or None
        Last statusword (TPDO1).
    cia402_state : Cia402State or None
        Decoded from the statusword.
    pdo_age : float
        Since the last TPDO1.
    position, velocity : float
        Measured θ_i and dθ_i/dt (NaN before the first TPDO).
    torque_per_mille : int or None
        Torque actual (0x6077), per mille of the rated torque.
    position_counts : int or None
        Position actual (0x6064), counts.
    last_emcy : Emcy or None
        Last EMCY received; ``last_emcy_age`` its age.
    emcy_active : bool
        The last EMCY reports an error that has not been reset since.
    enable_requested : bool
        The master wants the drive in OPERATION ENABLED.
    enabled : bool
        Wanted and in OPERATION ENABLED: the drive follows the streamed setpoint.
    halted : bool
        The halt bit is being sent.
    setpoint, setpoint_velocity : float
        Current setpoint of the stream (rad, rad/s).
    target_counts : int or None
        Target position of the last RPDO1, counts.
    following_error : float
        Target the drive is working on (sent one cycle earlier) − measured, rad; 0 when
        not enabled.
    controlword : int or None
        Controlword of the last RPDO1.
    dropped_out : str
        Why the drive left operation while enabled (fault, reboot), until recover; ''.
    boot_state : str
        ``'waiting'`` (not booted yet), ``'booting'``, ``'configured'`` (configured over
        SDO and NMT started) or ``'error'`` (the boot failed: not started, see
        ``boot_message``).
    boot_message : str
        The last boot's outcome: what was done, or the error.
    boot_transfers : int
        SDO transfers of the last boot.
    boot_duration : float
        Seconds the last boot took (NaN before the first).
    homed : bool
        False for a drive with an incremental encoder from its boot until
        :meth:`BridgeMaster.home_drives` homed it: commands are refused meanwhile.
    """

    motor: int
    node_id: int
    nmt_state: cp.NmtState | None
    heartbeat_age: float
    boot_count: int
    statusword: int | None
    cia402_state: cp.Cia402State | None
    pdo_age: float
    position: float
    velocity: float
    torque_per_mille: int | None
    position_counts: int | None
    last_emcy: cp.Emcy | None
    last_emcy_age: float
    emcy_active: bool
    enable_requested: bool
    enabled: bool
    halted: bool
    setpoint: float
    setpoint_velocity: float
    target_counts: int | None
    following_error: float
    controlword: int | None
    dropped_out: str = ''
    boot_state: str = 'waiting'
    boot_message: str = ''
    boot_transfers: int = 0
    boot_duration: float = math.nan
    homed: bool = True

    @property
    def configured(self) -> bool:
        """Configured over SDO at its last boot and started."""
        return self.boot_state == 'configured'

    @property
    def following_error_bit(self) -> bool:
        """Statusword bit 13 (CSP following error)."""
        return self.statusword is not None and bool(self.statusword & cp.SW_FOLLOWING_ERROR)

    @property
    def faulted(self) -> bool:
        """The drive reports FAULT or FAULT REACTION ACTIVE."""
        return self.cia402_state in (cp.Cia402State.FAULT, cp.Cia402State.FAULT_REACTION_ACTIVE)


@dataclass(frozen=True)
class BusSnapshot:
    """Bus health and traffic counters at one instant.

    Attributes
    ----------
    state : BusState
        ACTIVE, ERROR (recent errors), LOST (reopening) or STOPPED.
    interface, channel : str
        The bus.
    frames_rx, frames_tx : int
        Frames received (all kinds) and sent.
    bad_frames : dict of str to int
        Ignored frames by kind: :data:`BAD_FRAME_KINDS` and ``handler_error``.
    sync_cycles, missed_syncs : int
        SYNC cycles run, and cycles skipped because the SYNC thread was late.
    send_errors, receive_errors : int
        Errors raised by the bus.
    reopen_count : int
        Times the bus was reopened after being lost.
    last_error : str
        Text of the last bus error ('' if none).
    rejected_commands : int
        Commands refused (bad values, not enabled, halted).
    """

    state: BusState
    interface: str
    channel: str
    frames_rx: int
    frames_tx: int
    bad_frames: dict[str, int]
    sync_cycles: int
    missed_syncs: int
    send_errors: int
    receive_errors: int
    reopen_count: int
    last_error: str
    rejected_commands: int


@dataclass(frozen=True)
class CycleSample:
    """State of one SYNC cycle, for publishing; arrays of shape (3,), motors 1..3.

    Attributes
    ----------
    cycle : int
        Number of SYNC cycles run so far, this one included.
    time : float
        :func:`time.monotonic` when the cycle was computed, s.
    measured_position, measured_velocity : numpy.ndarray
        Latest θ_i (rad) and dθ_i/dt (rad/s) reported by the drives; NaN if none yet.
    torque_per_mille : numpy.ndarray
        Torque actual (0x6077), per mille of the rated torque; NaN if none yet.
    setpoint, setpoint_velocity : numpy.ndarray
        Target position streamed in this cycle (rad, after rounding to counts) and the
        setpoint velocity (rad/s); NaN for a drive that got no RPDO.
    """

    cycle: int
    time: float
    measured_position: np.ndarray
    measured_velocity: np.ndarray
    torque_per_mille: np.ndarray
    setpoint: np.ndarray
    setpoint_velocity: np.ndarray


@dataclass(frozen=True)
class RequestOutcome:
    """Result of a state-change request."""

    success: bool
    message: str


def drive_controlword(state: cp.Cia402State | None, *, enable: bool, fault_reset: bool,
                      previous_controlword: int, halt: bool) -> int:
    """Controlword the master sends a drive this cycle.

    Parameters
    ----------
    state : Cia402State or None
        State the drive reports (None: not reported yet).
    enable : bool
        The drive is wanted in OPERATION ENABLED (walk up one step per cycle).
    fault_reset : bool
        A fault reset was asked for: in FAULT, make 0→1 edges of bit 7.
    previous_controlword : int
        What was sent last (for the edge).
    halt : bool
        Set bit 8 (halt).

    Returns
    -------
    int
        Controlword (u16).
    """
    if state is None:
        word = cp.CW_DISABLE_VOLTAGE
    elif state is cp.Cia402State.FAULT:
        if fault_reset:
            word = cp.controlword_toward(state, previous_controlword=previous_controlword)
        else:
            word = cp.CW_DISABLE_VOLTAGE
    elif enable:
        word = cp.controlword_toward(state, cp.Cia402State.OPERATION_ENABLED,
                                     previous_controlword=previous_controlword)
    else:
        # Disable voltage is legal from every state and ends in SWITCH ON DISABLED.
        word = cp.CW_DISABLE_VOLTAGE
    if halt:
        word |= cp.CW_HALT_BIT
    return word


class _Throttle:
    """Lets one message per key through every ``period`` seconds."""

    def __init__(self, period: float = 1.0) -> None:
        self._period = period
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def __call__(self, key: str) -> bool:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(key, -math.inf) < self._period:
                return False
            self._last[key] = now
            return True


def _angle_from_counts(units: cp.MotorUnits, counts: int) -> float:
    """θ (rad) of ``counts``; the scalar fast path of ``MotorUnits.angle_from_counts``."""
    return units.zero_offset + counts / units.counts_per_radian


def _counts_from_angle(units: cp.MotorUnits, theta: float) -> int:
    """Counts of θ (rad), rounded; the scalar fast path of ``MotorUnits.counts_from_angle``."""
    counts = round((theta - units.zero_offset) * units.counts_per_radian)
    if not cp.INT32_MIN <= counts <= cp.INT32_MAX:
        raise ValueError(f'theta = {theta!r} rad gives counts outside the i32 range')
    return counts


@dataclass
class _Drive:
    """Mutable per-drive state, owned by the master lock."""

    motor: int
    config: DriveConfig
    nmt_state: cp.NmtState | None = None
    heartbeat_time: float = -math.inf
    boot_count: int = 0
    statusword: int | None = None
    cia402_state: cp.Cia402State | None = None
    pdo_time: float = -math.inf
    position_counts: int | None = None
    velocity_counts: int | None = None
    torque_per_mille: int | None = None
    last_emcy: cp.Emcy | None = None
    emcy_time: float = -math.inf
    emcy_active: bool = False
    wanted: bool = False
    reached: bool = False
    reset_requested: bool = False
    controlword: int | None = None
    target_counts: int | None = None
    previous_setpoint: float = math.nan
    nmt_start_time: float = -math.inf
    dropped_out: str = ''
    # Boot (see drive_boot): plan from the device file, or the reason there is none.
    plan: BootPlan | None = None
    plan_error: str = ''
    sdo: SdoChannel | None = None
    boot_state: str = 'waiting'
    boot_message: str = ''
    boot_transfers: int = 0
    boot_duration: float = math.nan
    boot_generation: int = 0
    bootup: threading.Event = field(default_factory=threading.Event)
    awaiting_bootup: bool = False
    previous_pdo_counts: int | None = None
    previous_pdo_time: float = -math.inf
    od: Any = None
    homed: bool = True      # False for an incremental encoder from its boot to its homing
    wanted_since: float = math.inf
    homing_writes: tuple[ddesc.SdoWrite, ...] = ()
    # '' (not homing), 'configuring' (SDO), 'start' (controlword bit 4), 'finishing'.
    homing: str = ''

    @property
    def units(self) -> cp.MotorUnits:
        return self.config.units

    @property
    def measured(self) -> float:
        if self.position_counts is None:
            return math.nan
        return _angle_from_counts(self.units, self.position_counts)

    @property
    def running(self) -> bool:
        # Homing: the drive moves by itself; its setpoint follows the measured position.
        return (self.wanted and self.reached and not self.homing
                and self.cia402_state is cp.Cia402State.OPERATION_ENABLED)


def describe_missed_syncs(late: float, period: float, skipped: int, total: int) -> str:
    """Log text of skipped SYNC cycles. ``late`` (s) is how late the SYNC thread woke for
    its deadline; below half a period the cycle was skipped because the previous SYNC went
    out late and this one would have followed it too closely."""
    if late >= period / 2:
        cause = f'SYNC thread woke {late * 1e3:.1f} ms late'
    else:
        cause = ('the previous SYNC went out late and this one would have followed it '
                 f'within {period / 4 * 1e3:.2g} ms')
    return f'{cause}: {skipped} SYNC cycle(s) skipped ({total} in total)'


def _latency_start(received_at: float | None, now: float) -> float:
    """Start of a command's command -> RPDO latency: when it reached the process (None:
    ``now``), never later than ``now`` (both :func:`time.monotonic`)."""
    return now if received_at is None else min(received_at, now)


@dataclass
class _Request:
    kind: str
    deadline: float
    done: threading.Event = field(default_factory=threading.Event)
    applied: bool = False
    phase: str = ''             # 'boot': a recover waits for the drives' boots
    outcome: RequestOutcome | None = None
    notes: list[str] = field(default_factory=list)

    def finish(self, success: bool, message: str) -> None:
        if self.outcome is None:
            self.outcome = RequestOutcome(success, message)
            self.done.set()


class BridgeMaster:
    """CANopen master for three CiA 402 drives in cyclic synchronous position mode.

    Parameters
    ----------
    interface, channel : str
        Bus, as for :func:`canfield_ros.can_bus.open_bus`.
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

    Every drive is booted when the bus opens and whenever it sends a boot-up frame: see
    :mod:`canfield_ros.drive_boot`. A drive whose boot fails is not started and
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
                 sdo_attempts: int = 3) -> None:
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
            raise ValueError(f'sync_period = {sync_period!r} s is outside [0.0005, 0.1]')
        if not (isinstance(sync_priority, int) and 0 <= sync_priority <= 99):
            raise ValueError(f'sync_priority = {sync_priority!r} must be an integer in 0..99 '
                             '(0 = normal scheduling, 1..99 = SCHED_FIFO priority)')
        if not (isinstance(bitrate, int) and bitrate > 0):
            raise ValueError(f'can_bitrate = {bitrate!r} must be a positive integer (bit/s)')
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.sync_period = float(sync_period)
        self.master_node_id = master_node_id
        self.master_heartbeat_period = self._checked_positive(
            'master_heartbeat_period', master_heartbeat_period)
        self.following_error_fault = self._checked_positive(
            'following_error_fault', following_error_fault)
        period_ms = self.master_heartbeat_period * 1000.0
        cp._checked_int('heartbeat_period_ms', heartbeat_period_ms, 1, 0xFFFF)
        cp._checked_int('master_heartbeat_timeout_ms', master_heartbeat_timeout_ms, 0, 0xFFFF)
        if master_heartbeat_timeout_ms and master_heartbeat_timeout_ms < 2.0 * period_ms:
            raise ValueError(f'master_heartbeat_timeout_ms = {master_heartbeat_timeout_ms} '
                             f'must be at least twice the master heartbeat period '
                             f'({period_ms:g} ms), or the drives fault on a single late '
                             'heartbeat')
        cp._checked_int('following_error_timeout_ms', following_error_timeout_ms, 0, 0xFFFF)
        self.heartbeat_period_ms = heartbeat_period_ms
        self.master_heartbeat_timeout_ms = master_heartbeat_timeout_ms
        self.following_error_window = self._checked_positive('following_error_window',
                                                             following_error_window)
        self.following_error_timeout_ms = following_error_timeout_ms
        self.boot_timeout = self._checked_positive('boot_timeout', boot_timeout)
        self.sdo_timeout = self._checked_positive('sdo_timeout', sdo_timeout)
        if not (isinstance(sdo_attempts, int) and 1 <= sdo_attempts <= 10):
            raise ValueError(f'sdo_attempts = {sdo_attempts!r} must be an integer in 1..10')
        self.sdo_attempts = sdo_attempts
        ddesc.interpolation_time_period(self.sync_period)  # ValueError if it has no form
        if not isinstance(pdo_layout, PdoLayout):
            raise ValueError(f'pdo_layout = {pdo_layout!r} must be a PdoLayout')
        for pdo in pdo_layout.rpdos:
            for address in pdo:
                if address not in _RPDO_SOURCES:
                    raise ValueError(f'RPDO object {address}: the bridge streams only '
                                     f'{", ".join(str(a) for a in _RPDO_SOURCES)}')
        self.pdo_layout = pdo_layout
        self._logger = logger or logging.getLogger(__name__)
        self._switch_interval = switch_interval
        self.sync_priority = sync_priority
        self._sync_scheduling = 'not started'

        self._lock = threading.RLock()
        self._drives = [_Drive(i, d) for i, d in enumerate(drives)]
        self._drive_by_node = {d.config.node_id: d for d in self._drives}
        self._stream = SetpointStream(limits, self.sync_period)
        for d in self._drives:
            self._prepare_boot(d)
        self._halt = False
        self._requests: collections.deque[_Request] = collections.deque()
        self._throttle = _Throttle(1.0)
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

    @staticmethod
    def _checked_positive(name: str, value: float) -> float:
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f'{name} = {value!r} must be a finite number > 0')
        return float(value)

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

    def _wait_still(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                moving = [d for d in self._drives if d.velocity_counts not in (None, 0)
                          and time.monotonic() - d.pdo_time < 0.5]
            if not moving:
                return
            time.sleep(self.sync_period)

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
    def _boot_settings(self, d: _Drive, identity: ddesc.Identity) -> BootSettings:
        units = d.units
        limits = self._stream.limits
        ends = sorted((_counts_from_angle(units, float(limits.lower[d.motor])),
                       _counts_from_angle(units, float(limits.upper[d.motor]))))
        window = min(cp.UINT32_MAX - 1,
                     max(1, round(self.following_error_window / units.radians_per_count)))
        return BootSettings(
            master_node_id=self.master_node_id,
            master_heartbeat_timeout_ms=self.master_heartbeat_timeout_ms,
            heartbeat_period_ms=self.heartbeat_period_ms, sync_period=self.sync_period,
            following_error_window=window,
            following_error_timeout_ms=self.following_error_timeout_ms,
            position_limits_counts=(ends[0], ends[1]), identity=identity,
            extra_writes=tuple(d.config.extra_writes))

    def _plan_for(self, d: _Drive, od: Any) -> tuple[BootPlan, tuple[ddesc.SdoWrite, ...]]:
        """The boot plan and homing writes of ``d`` from its dictionary ``od`` and the
        settings in force (DeviceFileError/ValueError when they do not fit)."""
        node = d.config.node_id
        identity = ddesc.Identity.from_dictionary(od).overridden(*d.config.expected_identity)
        settings = self._boot_settings(d, identity)
        if d.config.homing.needed:
            # An incremental encoder counts from where it was powered up: limits in
            # counts mean nothing (and move the motor at enable) until it is homed,
            # when home_drives writes them.
            settings = dataclasses.replace(
                settings, position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))
        plan = ddesc.boot_plan(od, node, settings, self.pdo_layout)
        homing = ddesc.homing_plan(od, d.config.homing) if d.config.homing.needed else ()
        return plan, homing

    def _prepare_boot(self, d: _Drive) -> None:
        """Read the drive's description and make its boot plan; a problem makes the drive
        ERROR (reported, never started), not the master."""
        node = d.config.node_id
        source = d.config.device_file or 'the built-in simulated drive'
        try:
            od = ddesc.load_object_dictionary(d.config.device_file, node)
            plan, homing = self._plan_for(d, od)
        except (DeviceFileError, ValueError) as error:
            d.plan = None
            d.plan_error = f'node {node} ({source}): {error}'
            d.boot_state, d.boot_message = 'error', d.plan_error
            self._logger.error(f'{JOINT_NAMES[d.motor]}: {d.plan_error}; the drive will '
                               'not be started')
            return
        d.plan, d.plan_error, d.od, d.homing_writes = plan, '', od, homing
        if d.sdo is None or d.sdo.node_id != node:
            d.sdo = SdoChannel(node, od, self._send_frame, timeout=self.sdo_timeout,
                               attempts=self.sdo_attempts)

    def _send_frame(self, cob_id: int, data: bytes) -> bool:
        return self._send(can.Message(arbitration_id=cob_id, is_extended_id=False, data=data))

    def _start_boot(self, d: _Drive, reason: str) -> None:
        """Boot ``d`` in a thread of its own (drives boot in parallel); supersedes a boot
        under way."""
        if d.plan is None:
            # The device file was unusable: read it again (the user may have fixed it),
            # and receive the TPDOs of the new plan.
            self._prepare_boot(d)
            dispatcher = self._link.dispatcher
            if d.plan is not None and dispatcher is not None:
                for mapping in d.plan.tpdos:
                    dispatcher.add_handler(mapping.cob_id(d.config.node_id),
                                           self._make_tpdo_handler(d, mapping))
        with self._lock:
            d.boot_generation += 1
            generation = d.boot_generation
            # A boot (power loss, reset) loses an incremental encoder's reference.
            d.homed = not d.config.homing.needed
            d.position_counts = d.previous_pdo_counts = None
            d.statusword = d.cia402_state = None
            d.velocity_counts = d.torque_per_mille = None
            d.nmt_start_time = -math.inf
            if d.plan is None:
                d.awaiting_bootup = False
                d.boot_state, d.boot_message = 'error', d.plan_error
                return
            d.boot_state, d.boot_message = 'booting', f'booting ({reason})'
            d.awaiting_bootup = True
        threading.Thread(target=self._boot_thread, args=(d, generation), daemon=True,
                         name=f'canfield-boot-{d.config.node_id}').start()

    def _boot_thread(self, d: _Drive, generation: int) -> None:
        node = d.config.node_id
        plan, sdo = d.plan, d.sdo
        assert plan is not None and sdo is not None

        def send_nmt(command: cp.NmtCommand) -> bool:
            return self._send_frame(cp.NMT_COB_ID, cp.encode_nmt(command, node))

        result: BootResult = run_boot(
            plan, sdo, send_nmt=send_nmt, bootup=d.bootup, boot_timeout=self.boot_timeout,
            cancelled=lambda: d.boot_generation != generation or not self._running)
        with self._lock:
            if d.boot_generation != generation:
                return  # superseded by a newer boot
            d.awaiting_bootup = False
            d.boot_transfers, d.boot_duration = result.transfers, result.duration
            d.boot_message = result.message
            d.boot_state = 'configured' if result.success else 'error'
            if result.success:
                d.nmt_state = cp.NmtState.OPERATIONAL
                d.nmt_start_time = time.monotonic()
        if result.success:
            self._logger.info(f'{JOINT_NAMES[d.motor]} (node {node}): {result.message}')
        else:
            self._logger.error(f'{JOINT_NAMES[d.motor]} (node {node}) boot failed: '
                               f'{result.message}; not started (recover boots it again)')

    def wait_for_boot(self, timeout: float) -> bool:
        """Wait until no drive is booting; True if every drive is configured."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                states = [d.boot_state for d in self._drives]
            if 'booting' not in states and 'waiting' not in states:
                return all(state == 'configured' for state in states)
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def _make_sdo_handler(self, d: _Drive) -> Callable[[can.Message], None]:
        def on_sdo_response(msg: can.Message) -> None:
            sdo = d.sdo
            if sdo is not None and sdo.active:
                self._count_rx(msg)
                sdo.on_response(msg)
            else:
                self._on_other_frame(msg)
        return on_sdo_response

    def _make_tpdo_handler(self, d: _Drive, mapping: PdoMapping
                           ) -> Callable[[can.Message], None]:
        fields = [(_TPDO_FIELDS.get(entry.address), i) for i, entry in enumerate(mapping.entries)]
        fields = [(name, i) for name, i in fields if name is not None]
        status_at = next((i for name, i in fields if name == 'statusword'), None)
        has_position = any(name == 'position_counts' for name, _ in fields)
        estimate_velocity = has_position and all(
            _VELOCITY_ACTUAL not in m.addresses for m in (d.plan.tpdos if d.plan else ()))
        period = self.sync_period

        def on_tpdo(msg: can.Message) -> None:
            self._count_rx(msg)
            try:
                values = mapping.decode(msg.data)
            except cp.ProtocolError as error:
                self._bad_frame('wrong_length', msg, str(error))
                return
            state = None
            if status_at is not None:
                try:
                    state = cp.state_from_statusword(values[status_at])
                except cp.ProtocolError as error:
                    self._bad_frame('invalid_statusword', msg, str(error))
                    return
            now = time.monotonic()
            with self._lock:
                for name, i in fields:
                    setattr(d, name, values[i])
                if state is not None:
                    d.cia402_state = state
                    d.pdo_time = now
                if estimate_velocity:
                    # No velocity actual mapped: the difference of two positions, over
                    # the whole number of SYNC periods between them (receive times jitter).
                    previous, d.previous_pdo_counts = d.previous_pdo_counts, d.position_counts
                    elapsed, d.previous_pdo_time = now - d.previous_pdo_time, now
                    if previous is None or d.position_counts is None:
                        d.velocity_counts = None
                    else:
                        periods = max(1, round(elapsed / period))
                        d.velocity_counts = (d.position_counts - previous) / (periods * period)
        return on_tpdo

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
            threading.Thread(target=self._write_position_limits, args=(writes,),
                             name='canfield-limits', daemon=True).start()

    def _write_position_limits(self, writes: list[tuple[_Drive, tuple]]) -> None:
        for d, limit_writes in writes:
            sdo = d.sdo
            if sdo is None:
                continue
            try:
                for write in limit_writes:
                    sdo.download(write)
            except BootError as error:
                self._logger.error(f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}): new '
                                   f'software position limits not written: {error}')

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
        received = _latency_start(received_at, time.monotonic())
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
                self._pending_command_time = _latency_start(received_at, received)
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

    # ------------------------------------------------------------------ state requests
    def _submit(self, kind: str, timeout: float) -> _Request:
        request = _Request(kind, time.monotonic() + timeout)
        with self._lock:
            if kind in ('enable', 'recover'):
                self._enable_timeout = float(timeout)
            if not self.running or not self._running:
                request.finish(False, 'the CAN master is not running')
            else:
                self._requests.append(request)
        return request

    def _wait(self, kind: str, timeout: float) -> RequestOutcome:
        request = self._submit(kind, timeout)
        request.done.wait(timeout + 1.0)
        if request.outcome is None:
            return RequestOutcome(False, f'{kind}: no answer from the SYNC thread')
        return request.outcome

    def enable(self, timeout: float = 2.0) -> RequestOutcome:
        """NMT start where needed, walk every drive to OPERATION ENABLED, clear a halt.

        The setpoint of each drive starts at its measured position. Drives in FAULT are
        not reset (use :meth:`recover`). Blocks the caller (not the SYNC thread) up to
        ``timeout`` seconds.
        """
        return self._wait('enable', timeout)

    def disable(self, timeout: float = 2.0) -> RequestOutcome:
        """Take every drive to SWITCH ON DISABLED (disable voltage)."""
        return self._wait('disable', timeout)

    def halt(self, timeout: float = 1.0) -> RequestOutcome:
        """Set the halt bit (8) of every drive in the same SYNC cycle; the setpoint stops."""
        return self._wait('halt', timeout)

    def recover(self, timeout: float = 3.0) -> RequestOutcome:
        """Fault-reset faulted drives (0→1 edge of bit 7) and re-enable all from measured."""
        return self._wait('recover', timeout)

    def request_enable(self, timeout: float = 2.0) -> threading.Event:
        """Start an :meth:`enable` without waiting; returns an event set when it is done."""
        return self._submit('enable', timeout).done

    # ================================================================== homing
    def _homing_refusal(self) -> str:
        refusal = self._boot_refusal('homing')
        if refusal:
            return refusal
        if self._halt:
            return 'homing refused: halted (enable first)'
        if not all(d.running for d in self._drives):
            return ('homing refused: the drives are not all enabled (call enable first; '
                    'homing needs OPERATION ENABLED)')
        stream = self._stream
        if stream.trajectory is not None or np.any(stream.velocity != 0.0) or np.any(
                np.abs(stream.goal_position - stream.position) > 1e-9):
            return 'homing refused: the joint is moving (wait until it holds)'
        if any(d.homing for d in self._drives):
            return 'homing refused: homing is already running'
        return ''

    def home_drives(self, timeout: float = 30.0) -> RequestOutcome:
        """Home every drive whose :attr:`DriveConfig.homing` method is not 0, in parallel.

        CiA 402 homing mode: the homing objects and 0x6060 = 6 over SDO, controlword bit
        4 until the statusword reports homing attained (bit 12 with target reached, bit
        10) or a homing error (bit 13), then 0x6060 = 8 again and the setpoint re-seated
        at the measured (now homed) position. Drives with absolute encoders are left
        alone. Refused while the joint moves, while halted, and unless every drive is
        configured and enabled. Blocks the caller up to ``timeout`` seconds.
        """
        with self._lock:
            refusal = self._homing_refusal()
            if refusal:
                return RequestOutcome(False, refusal)
            homed = [d for d in self._drives if d.config.homing.needed]
            if not homed:
                return RequestOutcome(True, 'no drive needs homing (every homing.method is '
                                      '0: absolute encoders keep zero_offset)')
            for d in homed:
                d.homing = 'configuring'
        deadline = time.monotonic() + timeout
        results: dict[int, str] = {}
        threads = [threading.Thread(target=lambda d=d: results.__setitem__(
            d.motor, self._home_one(d, deadline)), name=f'canfield-home-{d.config.node_id}',
            daemon=True) for d in homed]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()) + 5.0)
        failed = [f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}): {results.get(d.motor)}'
                  for d in homed if results.get(d.motor, 'no result') != '']
        if failed:
            return RequestOutcome(False, 'homing failed: ' + '; '.join(failed))
        return RequestOutcome(True, 'homed nodes '
                              f'{[d.config.node_id for d in homed]} (homing attained); back '
                              'in cyclic synchronous position mode, setpoints at the measured '
                              'positions')

    def _home_one(self, d: _Drive, deadline: float) -> str:
        """Home one drive; '' on success, else the reason. Always leaves homing mode."""
        sdo = d.sdo
        assert sdo is not None
        error = ''
        try:
            for write in d.homing_writes:
                sdo.download(write)
            _, confirm = ddesc.mode_writes(d.od, ddesc.MODE_HOMING)
            if sdo.upload(confirm) != ddesc.MODE_HOMING:
                raise BootError('0x6061 does not report homing mode after 0x6060 = 6')
            with self._lock:
                d.homing = 'start'
                start_cycle = self._cycle
            while True:
                with self._lock:
                    word = d.statusword or 0
                    fresh = self._cycle >= start_cycle + 3  # bit 4 went out, TPDO came back
                    state = d.cia402_state
                if fresh and word & _SW_HOMING_ERROR:
                    raise BootError(f'the drive reports a homing error (statusword '
                                    f'0x{word:04X}, method {d.config.homing.method})')
                if fresh and word & _SW_HOMING_ATTAINED and word & cp.SW_TARGET_REACHED:
                    break
                if state is not cp.Cia402State.OPERATION_ENABLED and fresh:
                    raise BootError(f'the drive left OPERATION ENABLED while homing '
                                    f'({state.name if state else "no state"})')
                if time.monotonic() > deadline:
                    raise BootError(f'homing not attained before the time-out (statusword '
                                    f'0x{word:04X})')
                time.sleep(self.sync_period)
        except BootError as failure:
            error = str(failure)
        finally:
            with self._lock:
                d.homing = 'finishing'
            try:
                write, confirm = ddesc.mode_writes(d.od, cp.MODE_CYCLIC_SYNCHRONOUS_POSITION)
                sdo.download(write)
                if sdo.upload(confirm) != cp.MODE_CYCLIC_SYNCHRONOUS_POSITION:
                    raise BootError('0x6061 does not report CSP after 0x6060 = 8')
            except BootError as failure:
                error = (error + '; ' if error else '') + f'back to CSP: {failure}'
            if not error:
                # Homed: the counts are the machine's now; limit them (see _prepare_boot).
                try:
                    limits = self._boot_settings(d, ddesc.Identity()).position_limits_counts
                    for write in ddesc.position_limit_writes(d.od, *limits):
                        sdo.download(write)
                        read = ddesc.SdoRead(write.address, write.size, write.signed,
                                             write.purpose, write.value)
                        if sdo.upload(read) != write.value:
                            raise BootError(f'{write.address} does not read back '
                                            f'{write.value} after homing')
                except (BootError, DeviceFileError) as failure:
                    error = f'software position limits after homing: {failure}'
            with self._lock:
                d.homing = ''
                d.homed = d.homed or not error
                d.reached = False  # re-enters from the measured (homed) position
                if math.isfinite(d.measured) and self._stream.initialized:
                    self._stream.reset_motor(d.motor, d.measured)
                    # The goal too: the one from before homing is in the old counts.
                    self._stream.hold()
        return error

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
    def _apply_sync_priority(self) -> None:
        """Ask for SCHED_FIFO for the calling (SYNC) thread when configured."""
        if self.sync_priority == 0:
            self._sync_scheduling = 'normal'
            return
        try:
            # pid 0 is the calling thread on Linux: only the SYNC thread changes.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.sync_priority))
        except (AttributeError, OSError) as error:  # AttributeError: not Linux
            reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
            self._sync_scheduling = f'normal (SCHED_FIFO {self.sync_priority} refused: {reason})'
            self._logger.warning(
                f'SYNC thread: SCHED_FIFO priority {self.sync_priority} refused ({reason}); '
                'running with normal scheduling (grant CAP_SYS_NICE or an rtprio limit, '
                'or set sync_thread_priority to 0)')
            return
        self._sync_scheduling = f'SCHED_FIFO priority {self.sync_priority}'

    def _sync_loop(self) -> None:
        self._apply_sync_priority()
        period = self.sync_period
        clock = time.monotonic
        # The cycle is computed just before its deadline, so that SYNC and the RPDOs go
        # out back to back at the deadline, before the receivers wake up and compete
        # for the GIL; a command is carried by the next SYNC at most one period later.
        lead = min(_COMPUTE_LEAD_SECONDS, period / 4.0)
        deadline = clock() + period
        last_sent = -math.inf
        while self._running:
            remaining = deadline - lead - clock()
            if remaining > _SPIN_SECONDS:
                time.sleep(remaining - _SPIN_SECONDS)
            now = clock()
            late = now - deadline
            if late > self._worst_lateness:
                self._worst_lateness = late
            if late >= period / 2 or deadline < last_sent + period / 4:
                # Too late for this cycle: skip to the next deadline on the same grid
                # (never drift) that is not too close to the last SYNC (never burst),
                # and count the cycles left out.
                earliest = max(now, last_sent + period / 4)
                skipped = max(1, math.ceil((earliest - deadline) / period))
                self._statistics.record_missed(skipped)
                if skipped >= 2:
                    self._resume_after_gap = True
                deadline += skipped * period
                if self._throttle('missed-sync'):
                    self._logger.warning(describe_missed_syncs(late, period, skipped,
                                                           self._statistics.missed))
                continue
            try:
                self._link.check_health(clock(), self._try_open_bus)
                messages, sample, carried = self._compute_cycle(deadline)
                while clock() < deadline:
                    pass
                last_sent = clock()
                self._emit_cycle(last_sent, messages, sample, carried)
            except Exception as error:  # noqa: BLE001 - the SYNC thread must survive
                # Never let one bad cycle stop the bus master; report it loudly.
                if self._throttle('cycle-error'):
                    self._logger.error(f'SYNC cycle failed: {type(error).__name__}: {error}')
            deadline += period

    def _emit_cycle(self, now: float, messages: list[can.Message], sample: CycleSample,
                    carried: float | None) -> None:
        """Send SYNC, the cycle's RPDOs and (when due) the master heartbeat."""
        bus_up = self._link.up
        sent = False
        if bus_up:
            sent = self._send(can.Message(arbitration_id=cp.SYNC_COB_ID, is_extended_id=False,
                                          data=b''))
            if sent:
                self._statistics.record_sync(self._cycle, now)
            for msg in messages:
                self._send(msg)
            if carried is not None and messages:
                self._statistics.record_latency(time.monotonic() - carried)
            if now >= self._next_heartbeat:
                self._next_heartbeat = now + self.master_heartbeat_period
                self._send(can.Message(arbitration_id=cp.heartbeat_cob_id(self.master_node_id),
                                       is_extended_id=False,
                                       data=cp.encode_heartbeat(cp.NmtState.OPERATIONAL)))
            self._statistics.record_duration(self._cycle, time.monotonic() - now)
        self._cycle += 1
        if not sent:
            return  # no SYNC, no feedback: nothing new to publish
        with self._cycle_condition:
            self._last_sample = sample
            self._cycle_condition.notify_all()

    def _compute_cycle(self, deadline: float
                       ) -> tuple[list[can.Message], CycleSample, float | None]:
        """Process requests, walk drives and step the stream.

        Returns the RPDOs to send, the cycle sample, and the receive time of the command
        these RPDOs are the first to carry (or None).
        """
        now = time.monotonic()
        with self._lock:
            carried, self._pending_command_time = self._pending_command_time, None
            self._process_requests(now)
            stream = self._stream
            measured = np.array([d.measured for d in self._drives])
            if not stream.initialized and np.all(np.isfinite(measured)):
                stream.reset(measured)
            for d in self._drives:
                # The target the drive works on now is the one sent last cycle.
                d.previous_setpoint = (_angle_from_counts(d.units, d.target_counts)
                                       if d.target_counts is not None else math.nan)
                if d.nmt_state is cp.NmtState.PRE_OPERATIONAL:
                    self._nmt_start(d, now)
                if d.wanted and d.reached \
                        and d.cia402_state is not cp.Cia402State.OPERATION_ENABLED:
                    self._drop_out(d)
                if d.wanted and d.cia402_state is cp.Cia402State.OPERATION_ENABLED:
                    d.reached = True
                if not d.wanted or d.reached:
                    d.wanted_since = math.inf
                elif d.wanted_since == math.inf:
                    d.wanted_since = now
                elif now - d.wanted_since > self._enable_timeout and not d.dropped_out \
                        and not d.homing:
                    # Wanted enabled, never got there: the controller must know.
                    state = d.cia402_state.name if d.cia402_state else 'no state reported'
                    d.dropped_out = (f'not OPERATION ENABLED {now - d.wanted_since:.1f} s '
                                     f'after enable ({state}): call recover')
                if not d.running and math.isfinite(measured[d.motor]):
                    stream.reset_motor(d.motor, float(measured[d.motor]))
            if self._resume_after_gap:
                # The SYNC thread was stopped (the process late): the drives held their
                # last targets and slowed down, or stopped, there. Restart each setpoint
                # at that target with the velocity the drive has now, so the stream
                # accelerates under the limits instead of going on at the speed it had
                # and leaving the drives a following error behind (and, after a short
                # gap, does not brake a drive that is still moving).
                self._resume_after_gap = False
                for d in self._drives:
                    if d.running and math.isfinite(d.previous_setpoint):
                        velocity = (d.velocity_counts / d.units.counts_per_radian
                                    if d.velocity_counts is not None
                                    and now - d.pdo_time <= _STALE_PERIODS * self.sync_period
                                    else 0.0)
                        stream.reset_motor(d.motor, d.previous_setpoint, velocity)
            if stream.initialized:
                # The RPDO sent now takes effect at the next SYNC.
                setpoint, setpoint_velocity = stream.step(deadline + self.sync_period)
            else:
                setpoint = stream.position
                setpoint_velocity = stream.velocity
            messages = []
            for d in self._drives:
                word = drive_controlword(d.cia402_state, enable=d.wanted,
                                         fault_reset=d.reset_requested,
                                         previous_controlword=d.controlword or 0,
                                         halt=self._halt)
                if d.homing == 'start' and d.cia402_state is cp.Cia402State.OPERATION_ENABLED:
                    word |= _CW_HOMING_START
                if d.position_counts is None or not math.isfinite(setpoint[d.motor]):
                    d.target_counts = None
                    continue
                if d.running:
                    target = _counts_from_angle(d.units, float(setpoint[d.motor]))
                else:
                    # Not following targets yet: stream exactly what the drive reports.
                    target = d.position_counts
                d.target_counts = target
                d.controlword = word
                assert d.plan is not None  # a drive without a plan reports no position
                node = d.config.node_id
                for mapping in d.plan.rpdos:
                    messages.append(can.Message(
                        arbitration_id=mapping.cob_id(node), is_extended_id=False,
                        data=mapping.encode([word if a == _CONTROLWORD else target
                                             for a in mapping.addresses])))
            streamed = np.array([
                _angle_from_counts(d.units, d.target_counts) if d.target_counts is not None
                else math.nan for d in self._drives])
            # A drive whose last TPDO is older than 2.5 periods has not answered the last
            # two SYNCs: its velocity and torque are unknown now (NaN), not "at rest"
            # (stale values are no evidence of a stall).
            fresh = [now - d.pdo_time <= _STALE_PERIODS * self.sync_period
                     for d in self._drives]
            sample = CycleSample(
                cycle=self._cycle + 1, time=now, measured_position=measured,
                measured_velocity=np.array([
                    d.velocity_counts / d.units.counts_per_radian
                    if d.velocity_counts is not None and fresh[d.motor] else math.nan
                    for d in self._drives]),
                torque_per_mille=np.array([
                    d.torque_per_mille if d.torque_per_mille is not None and fresh[d.motor]
                    else math.nan for d in self._drives], dtype=np.float64),
                setpoint=streamed,
                setpoint_velocity=np.where(np.isfinite(streamed), setpoint_velocity, np.nan))
            return messages, sample, carried

    def _drop_out(self, d: _Drive) -> None:
        d.wanted = d.reached = False
        emcy = ''
        if d.last_emcy is not None and d.emcy_active:
            emcy = f'; last EMCY 0x{d.last_emcy.error_code:04X} {d.last_emcy.description}'
        state = d.cia402_state.name if d.cia402_state else 'unknown'
        d.dropped_out = f'left OPERATION ENABLED ({state}): call recover'
        self._logger.error(f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}) left OPERATION '
                           f'ENABLED, now {state}{emcy}: its setpoint follows the measured '
                           'position until recover')

    def _nmt_start(self, d: _Drive, now: float) -> None:
        """NMT start a configured drive that is not OPERATIONAL (at most every 0.5 s)."""
        if d.boot_state != 'configured':
            return  # only its boot starts it
        if d.nmt_state is not cp.NmtState.OPERATIONAL and now - d.nmt_start_time > 0.5:
            d.nmt_start_time = now
            self._send(can.Message(arbitration_id=cp.NMT_COB_ID, is_extended_id=False,
                                   data=cp.encode_nmt(cp.NmtCommand.START, d.config.node_id)))

    # ------------------------------------------------------------------ requests
    def _process_requests(self, now: float) -> None:
        while self._requests:
            request = self._requests[0]
            if not request.applied:
                self._apply(request, now)
                request.applied = True
            if request.outcome is None:
                self._check_done(request, now)
            if request.outcome is None:
                return  # later requests wait until this one finishes
            self._requests.popleft()

    def _apply(self, request: _Request, now: float) -> None:
        stream = self._stream
        if request.kind == 'halt':
            self._halt = True
            if stream.initialized:
                stream.halt()
            request.finish(True, f'halt bit set on nodes '
                           f'{[d.config.node_id for d in self._drives]} in SYNC cycle '
                           f'{self._cycle}; setpoints stop and hold')
        elif request.kind == 'disable':
            self._halt = False
            for d in self._drives:
                d.wanted = d.reached = d.reset_requested = False
                d.dropped_out = ''
            if stream.initialized:
                stream.hold()
        elif request.kind in ('enable', 'recover'):
            if request.kind == 'recover':
                for d in self._drives:
                    if d.boot_state in ('error', 'waiting'):
                        self._start_boot(d, 'recover')
            if self._boots_settling():
                # Boots under way (start-up, a reboot, recover): enable once they end and
                # the drives have reported their state (a fault to reset, a position).
                request.phase = 'boot'
                return
            self._apply_enable(request, now)

    def _boots_settling(self) -> bool:
        """A drive is booting, or was configured and has sent no PDO since."""
        return any(d.boot_state == 'booting'
                   or (d.boot_state == 'configured' and d.cia402_state is None)
                   for d in self._drives)

    def _boot_refusal(self, kind: str) -> str:
        """Why ``kind`` cannot enable the drives now ('' if every drive is configured)."""
        unconfigured = [d for d in self._drives if d.boot_state != 'configured']
        if not unconfigured:
            return ''
        reasons = '; '.join(
            f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}) '
            + ('is still booting' if d.boot_state in ('booting', 'waiting')
               else f'failed to boot: {d.boot_message}')
            for d in unconfigured)
        return (f'{kind} refused: the joint needs all three drives configured; {reasons}'
                + ('' if kind == 'recover' else ' (recover boots failed drives again)'))

    def _apply_enable(self, request: _Request, now: float) -> None:
        refusal = self._boot_refusal(request.kind)
        if refusal:
            request.finish(False, refusal)
            return
        stream = self._stream
        was_halted = self._halt
        self._halt = False
        recover = request.kind == 'recover'
        for d in self._drives:
            self._nmt_start(d, now)
            if d.cia402_state is cp.Cia402State.FAULT and not recover:
                request.notes.append(f'node {d.config.node_id} is in FAULT'
                                     + (f' (EMCY 0x{d.last_emcy.error_code:04X} '
                                        f'{d.last_emcy.description})' if d.last_emcy
                                        and d.emcy_active else '')
                                     + ': call recover')
                continue
            if recover:
                d.reset_requested = d.cia402_state in (cp.Cia402State.FAULT,
                                                       cp.Cia402State.FAULT_REACTION_ACTIVE)
                if d.running and abs(d.previous_setpoint - d.measured) \
                        > self.following_error_fault:
                    # Enabled but not following (e.g. an unreported blockage):
                    # restart it from where it is.
                    d.reached = False
                    stream.reset_motor(d.motor, d.measured)
            d.wanted = True
            d.dropped_out = ''
        if stream.initialized:
            measured = np.array([d.measured for d in self._drives])
            if was_halted or not any(d.running for d in self._drives):
                if np.all(np.isfinite(measured)):
                    stream.reset(measured)
            else:
                # A motor that is not running was stepped toward the old goal this cycle
                # after its reset to the measured position; hold it where it stands, not
                # where that step would brake to (2·a·dt² further).
                for d in self._drives:
                    if not d.running and math.isfinite(d.measured):
                        stream.reset_motor(d.motor, d.measured)
                stream.hold()

    def _check_done(self, request: _Request, now: float) -> None:
        if request.kind == 'disable':
            left = [d for d in self._drives
                    if d.cia402_state is cp.Cia402State.OPERATION_ENABLED]
            if not left:
                request.finish(True, 'all drives disabled (voltage disabled)')
            elif now > request.deadline:
                request.finish(False, 'still in OPERATION ENABLED after the time-out: nodes '
                               f'{[d.config.node_id for d in left]}')
            return
        if request.kind in ('enable', 'recover') and request.phase == 'boot':
            if self._boots_settling():
                if now > request.deadline:
                    request.finish(False, f'{request.kind} timed out while drives boot: '
                                   + '; '.join(
                                       f'node {d.config.node_id}: {d.boot_message}'
                                       if d.boot_state == 'booting' else
                                       f'node {d.config.node_id}: configured, but sends no '
                                       'PDOs (check its TPDO configuration)'
                                       for d in self._drives
                                       if d.boot_state == 'booting' or (
                                           d.boot_state == 'configured'
                                           and d.cia402_state is None)))
                return
            request.phase = ''
            self._apply_enable(request, now)
            return
        if request.kind in ('enable', 'recover'):
            wanted = [d for d in self._drives if d.wanted]
            for d in self._drives:
                if d.reset_requested and d.cia402_state not in (
                        cp.Cia402State.FAULT, cp.Cia402State.FAULT_REACTION_ACTIVE):
                    d.reset_requested = False
                    d.emcy_active = False
                if d.wanted and d.cia402_state is cp.Cia402State.OPERATION_ENABLED:
                    d.reached = True
            pending = [d for d in wanted if not d.running]
            if not pending:
                enabled = [d.config.node_id for d in wanted]
                verb = 'recovered and enabled' if request.kind == 'recover' else 'enabled'
                if request.notes:
                    request.finish(False, f'nodes {enabled} {verb}; ' + '; '.join(request.notes))
                else:
                    request.finish(True, f'nodes {enabled} {verb} (OPERATION ENABLED); '
                                   'setpoints start at the measured positions')
            elif now > request.deadline:
                states = ', '.join(self._describe_drive(d) for d in pending)
                request.finish(False, f'{request.kind} timed out: {states}'
                               + ('; ' + '; '.join(request.notes) if request.notes else ''))

    def _describe_drive(self, d: _Drive) -> str:
        if d.boot_state != 'configured':
            return (f'node {d.config.node_id} not configured ({d.boot_state}: '
                    f'{d.boot_message})')
        if d.position_counts is None:
            nmt = d.nmt_state.name if d.nmt_state is not None else 'no heartbeat'
            return f'node {d.config.node_id} sends no PDOs (NMT {nmt})'
        state = d.cia402_state.name if d.cia402_state is not None else 'unknown'
        text = f'node {d.config.node_id} in {state}'
        if d.last_emcy is not None and d.emcy_active:
            text += f' (EMCY 0x{d.last_emcy.error_code:04X} {d.last_emcy.description})'
        return text
