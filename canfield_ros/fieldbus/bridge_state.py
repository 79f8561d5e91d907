"""State the bridge's master keeps and reports: per-drive configuration and state,
snapshots, requests; plain data and small helpers, no threads, no bus.

Positions are θ_i of ``docs/kinematics-conventions.md`` in radians; time is
:func:`time.monotonic` seconds throughout.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as ddesc
from canfield_ros.fieldbus.bus_link import BusState
from canfield_ros.fieldbus.drive_boot import SdoChannel
from canfield_ros.fieldbus.drive_description import BootPlan, ObjectAddress
from canfield_ros.core.validation import show

__all__ = ['DriveConfig', 'DriveSnapshot', 'BusSnapshot', 'CycleSample', 'RequestOutcome',
           'DriveState', 'PendingRequest', 'Throttle', 'angle_from_counts',
           'counts_from_angle', 'latency_start', 'CONTROLWORD', 'TARGET_POSITION',
           'VELOCITY_OFFSET',
           'VELOCITY_ACTUAL', 'RPDO_SOURCES', 'TPDO_FIELDS',
           'STALE_PERIODS', 'CW_HOMING_START', 'SW_HOMING_ATTAINED', 'SW_HOMING_ERROR']

VELOCITY_ACTUAL = ObjectAddress(0x606C)


CONTROLWORD = ObjectAddress(0x6040)


TARGET_POSITION = ObjectAddress(0x607A)


#: CSP velocity offset (feed-forward of the drive's position loop), counts/s.
VELOCITY_OFFSET = ObjectAddress(0x60B1)


#: What the master can put into an RPDO.
RPDO_SOURCES = (CONTROLWORD, TARGET_POSITION, VELOCITY_OFFSET)


#: TPDO objects the master uses, and the DriveState field each one lands in.
TPDO_FIELDS = {ObjectAddress(0x6041): 'statusword', ObjectAddress(0x6064): 'position_counts',
                ObjectAddress(0x606C): 'velocity_counts',
                ObjectAddress(0x6077): 'torque_per_mille'}


# Feedback older than this many SYNC periods is stale in a cycle sample (a TPDO answers
# each SYNC within a fraction of a period; this is two SYNCs gone unanswered).
STALE_PERIODS = 2.5


# CiA 402 homing mode: controlword bit 4 starts; statusword bits 10, 12, 13.
CW_HOMING_START = 1 << 4


SW_HOMING_ATTAINED = 1 << 12


SW_HOMING_ERROR = 1 << 13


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
            raise ValueError(f'expected_identity = {show(self.expected_identity)} must be '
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


class Throttle:
    """Lets one message per key through every ``period`` seconds."""

    def __init__(self, period: float = 1.0) -> None:
        self._period = period
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def __call__(self, key: str) -> bool:
        """Whether a message under ``key`` may go out now (then its period restarts)."""
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(key, -math.inf) < self._period:
                return False
            self._last[key] = now
            return True


def angle_from_counts(units: cp.MotorUnits, counts: int) -> float:
    """θ (rad) of ``counts``; the scalar fast path of ``MotorUnits.angle_from_counts``."""
    return units.zero_offset + counts / units.counts_per_radian


def counts_from_angle(units: cp.MotorUnits, theta: float) -> int:
    """Counts of θ (rad), rounded; the scalar fast path of ``MotorUnits.counts_from_angle``."""
    counts = round((theta - units.zero_offset) * units.counts_per_radian)
    if not cp.INT32_MIN <= counts <= cp.INT32_MAX:
        raise ValueError(f'theta = {show(theta)} rad gives counts outside the i32 range')
    return counts


@dataclass
class DriveState:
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
    velocity_counts: float | None = None   # TPDO 0x606C, or estimated from positions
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
    previous_pdo_time: float = -math.inf   # the previous TPDO frame's own timestamp (s)
    od: Any = None
    homed: bool = True      # False for an incremental encoder from its boot to its homing
    wanted_since: float = math.inf
    homing_writes: tuple[ddesc.SdoWrite, ...] = ()
    # '' (not homing), 'configuring' (SDO), 'start' (controlword bit 4), 'finishing'.
    homing: str = ''

    @property
    def units(self) -> cp.MotorUnits:
        """The drive's conversion between counts and radians."""
        return self.config.units

    @property
    def measured(self) -> float:
        """Position actual as a base angle (rad); NaN before the first TPDO."""
        if self.position_counts is None:
            return math.nan
        return angle_from_counts(self.units, self.position_counts)

    @property
    def running(self) -> bool:
        """Whether the drive follows the setpoint stream (enabled, reached, not homing)."""
        # Homing: the drive moves by itself; its setpoint follows the measured position.
        return (self.wanted and self.reached and not self.homing
                and self.cia402_state is cp.Cia402State.OPERATION_ENABLED)


def latency_start(received_at: float | None, now: float) -> float:
    """Start of a command's command -> RPDO latency: when it reached the process (None:
    ``now``), never later than ``now`` (both :func:`time.monotonic`)."""
    return now if received_at is None else min(received_at, now)


@dataclass
class PendingRequest:
    """A state-change request (enable, disable, recover, ...) until the SYNC thread has done it."""

    kind: str
    deadline: float
    done: threading.Event = field(default_factory=threading.Event)
    applied: bool = False
    phase: str = ''             # 'boot': a recover waits for the drives' boots
    outcome: RequestOutcome | None = None
    notes: list[str] = field(default_factory=list)

    def finish(self, success: bool, message: str) -> None:
        """Record the outcome (the first one only) and wake the caller."""
        if self.outcome is None:
            self.outcome = RequestOutcome(success, message)
            self.done.set()
