"""A simulated CANopen CiA 402 servo drive in CSP mode: protocol state and motor model.

Pure logic, no bus and no ROS: :class:`SimulatedDrive` consumes frames
(:meth:`~SimulatedDrive.on_frame`, :meth:`~SimulatedDrive.on_sync`) and the passage of
time (:meth:`~SimulatedDrive.poll`) and returns the frames the drive sends, as
``(cob_id, data)`` pairs. Time is an explicit ``now`` in seconds (any monotonic clock),
so every behaviour is deterministic and testable without threads.

Behaviour (what a stock drive with the default PDO mapping does):

- NMT: boots into PRE_OPERATIONAL (boot-up frame 0x700+id ``[0x00]``); START, STOP,
  PRE_OPERATIONAL, RESET_NODE (reboot: objects to their defaults, CiA 402 state
  SWITCH_ON_DISABLED, position kept) and RESET_COMMUNICATION (boot-up, PRE_OPERATIONAL).
  PDOs only in OPERATIONAL; SDO and EMCY in PRE_OPERATIONAL and OPERATIONAL; heartbeats
  in every state.
- RPDO1 is synchronous (transmission type 1): a controlword and target received between
  two SYNCs take effect at the next SYNC, before the TPDOs of that SYNC are sampled. An
  RPDO1 of the wrong length is not processed and answered with EMCY 0x8210.
- TPDO1 and TPDO2 on every SYNC.
- Heartbeat producer every 0x1017 ms. Heartbeat consumer (0x1016 sub 1 = master node id
  << 16 | time in ms): monitoring starts with the first master heartbeat; a gap longer than
  the time sends EMCY 0x8130 and faults the drive (fault reaction: decelerate to rest, then
  FAULT, holding position). The NMT state is kept (0x1029 = 1), so TPDOs keep coming.
- Following error: in OPERATION_ENABLED, |0x607A − 0x6064| beyond 0x6065 for longer than
  0x6066 ms sets statusword bit 13, sends EMCY 0x8611 and faults. 0x6065 = 0xFFFFFFFF
  switches the monitor off (CiA 402).
- Quick stop (option code 2): decelerate at the maximum acceleration, then
  SWITCH_ON_DISABLED. Halt (controlword bit 8): decelerate and hold while set. Outside
  OPERATION_ENABLED the motor brakes to rest and holds.

Motor model, in θ (radians of the base angle, see :class:`~canfield_ros.canopen_protocol.
MotorUnits`): each sub-step of at most 1 ms, the desired velocity is the first-order-lag
velocity ``(target − θ)/τ``, limited to the maximum velocity and to the velocity from
which the maximum deceleration still stops at the target; the velocity moves toward it
by at most ``a_max·dt``. Torque (per mille of rated torque) is
``1000·a/a_max + torque_per_rad·(target − θ)``, saturated at 0x6072.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from canfield_ros import canopen_protocol as cp
from canfield_ros.canopen_protocol import Cia402State, MotorUnits, NmtCommand, NmtState

__all__ = ['Frame', 'MotorModelParameters', 'SimulatedDrive', 'BlockageMode',
           'DEVICE_TYPE_SERVO', 'DEFAULT_MASTER_NODE_ID']

DEVICE_TYPE_SERVO = 0x0002_0192    # CiA 402 (0x192), servo drive
DEFAULT_MASTER_NODE_ID = 127
_FOLLOWING_ERROR_MONITOR_OFF = 0xFFFF_FFFF
_MAX_SUBSTEP = 1e-3                # s
_MAX_CATCH_UP = 2.0                # s of motion integrated at most per update
_EMCY_PDO_LENGTH = 0x8210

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
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} = {value!r} must be a finite number > 0')
        for name in ('lag_time_constant', 'torque_per_rad'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f'{name} = {value!r} must be a finite number >= 0')
        if isinstance(self.max_torque_permille, bool) or \
                not isinstance(self.max_torque_permille, int) or \
                not 1 <= self.max_torque_permille <= cp.INT16_MAX:
            raise ValueError(f'max_torque_permille = {self.max_torque_permille!r} must be an '
                             f'integer in [1, {cp.INT16_MAX}]')


@dataclass
class _Object:
    """One object dictionary entry: value, struct format, writable."""

    value: int
    fmt: str
    writable: bool

    @property
    def size(self) -> int:
        return struct.calcsize('<' + self.fmt)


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


class SimulatedDrive:
    """One simulated CiA 402 drive (CSP mode) with its motor.

    Not thread-safe: the owner serialises calls.

    Parameters
    ----------
    node_id : int
        CANopen node id, 1..127.
    units : MotorUnits
        Counts ↔ θ conversion of this motor.
    model : MotorModelParameters
        Motor model.
    initial_angle : float
        True θ at power-up, rad.
    now : float
        Time of power-up, s.
    master_node_id : int
        Node id whose heartbeat the drive consumes (0x1016 sub 1).
    heartbeat_period_ms : int
        Producer heartbeat time 0x1017, ms (0 = off).
    master_heartbeat_timeout_ms : int
        Consumer heartbeat time in 0x1016 sub 1, ms (0 = not monitored).
    following_error_window : int
        0x6065, counts (0xFFFFFFFF = monitor off).
    following_error_timeout_ms : int
        0x6066, ms.
    position_window : int
        0x6067, counts: statusword bit 10 (target reached) within this window.
    seed : int
        Seed of the encoder noise generator.
    """

    def __init__(self, node_id: int, units: MotorUnits,
                 model: MotorModelParameters | None = None, *, initial_angle: float = 0.0,
                 now: float = 0.0, master_node_id: int = DEFAULT_MASTER_NODE_ID,
                 heartbeat_period_ms: int = 100, master_heartbeat_timeout_ms: int = 300,
                 following_error_window: int = 6519, following_error_timeout_ms: int = 100,
                 position_window: int = 100, seed: int = 0) -> None:
        self.node_id = cp.validate_node_id(node_id)
        self.master_node_id = cp.validate_node_id(master_node_id)
        if self.master_node_id == self.node_id:
            raise ValueError(f'master_node_id {master_node_id} equals the drive node id')
        if not isinstance(units, MotorUnits):
            raise ValueError(f'units = {units!r} must be a MotorUnits')
        self.units = units
        self.model = model if model is not None else MotorModelParameters()
        if not math.isfinite(initial_angle):
            raise ValueError(f'initial_angle = {initial_angle!r} must be finite')
        self._defaults = {
            0x1017: cp._checked_int('heartbeat_period_ms', heartbeat_period_ms, 0, 0xFFFF),
            0x1016: (self.master_node_id << 16) | cp._checked_int(
                'master_heartbeat_timeout_ms', master_heartbeat_timeout_ms, 0, 0xFFFF),
            0x6065: cp._checked_int('following_error_window', following_error_window,
                                    0, cp.UINT32_MAX),
            0x6066: cp._checked_int('following_error_timeout_ms', following_error_timeout_ms,
                                    0, 0xFFFF),
            0x6067: cp._checked_int('position_window', position_window, 0, cp.UINT32_MAX),
        }
        self._tpdo1 = cp.tpdo1_cob_id(self.node_id)
        self._tpdo2 = cp.tpdo2_cob_id(self.node_id)
        self._rpdo1 = cp.rpdo1_cob_id(self.node_id)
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
        self._boot(now)

    # ----------------------------------------------------------------------------------
    # Object dictionary
    # ----------------------------------------------------------------------------------
    def _boot(self, now: float) -> None:
        """Power-on / reset node: objects to defaults, NMT PRE_OPERATIONAL, 402 SOD."""
        d = self._defaults
        self._od: dict[tuple[int, int], _Object] = {
            (0x1000, 0): _Object(DEVICE_TYPE_SERVO, 'I', False),
            (0x1001, 0): _Object(0, 'B', False),
            (0x1016, 0): _Object(1, 'B', False),
            (0x1016, 1): _Object(d[0x1016], 'I', True),
            (0x1017, 0): _Object(d[0x1017], 'H', True),
            (0x603F, 0): _Object(0, 'H', False),
            (0x6040, 0): _Object(0, 'H', True),
            (0x6041, 0): _Object(0, 'H', False),
            (0x6060, 0): _Object(cp.MODE_CYCLIC_SYNCHRONOUS_POSITION, 'b', True),
            (0x6061, 0): _Object(cp.MODE_CYCLIC_SYNCHRONOUS_POSITION, 'b', False),
            (0x6064, 0): _Object(0, 'i', False),
            (0x6065, 0): _Object(d[0x6065], 'I', True),
            (0x6066, 0): _Object(d[0x6066], 'H', True),
            (0x6067, 0): _Object(d[0x6067], 'I', True),
            (0x606C, 0): _Object(0, 'i', False),
            (0x6072, 0): _Object(self.model.max_torque_permille, 'H', True),
            (0x6077, 0): _Object(0, 'h', False),
            (0x607A, 0): _Object(0, 'i', True),
        }
        self._time = max(self._time, float(now))
        self.nmt_state = NmtState.PRE_OPERATIONAL
        self.state = Cia402State.SWITCH_ON_DISABLED
        self._previous_controlword = 0
        self._pending_rpdo: tuple[int, int] | None = None
        self._following_error_since: float | None = None
        self._following_error_flag = False
        self._last_master_heartbeat: float | None = None
        self._next_heartbeat = self._time + self.heartbeat_period
        # Keep the target where the motor is so that enabling never moves it.
        self._od[(0x607A, 0)].value = self._measured_counts(noisy=False)
        self._update_feedback_objects()
        self._blockage_reported = False

    def object_value(self, index: int, subindex: int = 0) -> int:
        """Current value of an object (KeyError if the drive has no such object)."""
        return self._od[(index, subindex)].value

    @property
    def heartbeat_period(self) -> float:
        """Producer heartbeat period (0x1017), s; 0 when off."""
        return self._od[(0x1017, 0)].value / 1000.0

    @property
    def master_heartbeat_timeout(self) -> float:
        """Consumer heartbeat time of the master (0x1016 sub 1), s; 0 when off."""
        return (self._od[(0x1016, 1)].value & 0xFFFF) / 1000.0

    @property
    def _consumed_node(self) -> int:
        return (self._od[(0x1016, 1)].value >> 16) & 0x7F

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
        return self._od[(0x6041, 0)].value

    @property
    def target_position(self) -> int:
        """Target position 0x607A in effect, counts."""
        return self._od[(0x607A, 0)].value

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
        elif cob_id == self._rpdo1:
            self._on_rpdo1(data)
        elif cob_id == cp.heartbeat_cob_id(self._consumed_node or self.master_node_id):
            try:
                cp.decode_heartbeat(data)
            except cp.ProtocolError:
                self.rx_errors += 1
            else:
                self._last_master_heartbeat = now
        elif cob_id == self._sdo_rx:
            self._on_sdo(data)
        return self._take_outbox()

    def on_sync(self, now: float) -> list[Frame]:
        """Handle a SYNC: apply the pending RPDO, then return TPDO1 and TPDO2.

        Returns
        -------
        list of Frame
            Pending EMCY frames, then TPDO1 and TPDO2 (only in OPERATIONAL).
        """
        if not self.powered:
            return []
        self.update(now)
        if self.nmt_state is NmtState.OPERATIONAL:
            if self._pending_rpdo is not None:
                controlword, target = self._pending_rpdo
                self._pending_rpdo = None
                self._apply_controlword(controlword, now)
                self._od[(0x607A, 0)].value = target
            self._update_feedback_objects()
            if not self.heartbeat_loss:
                position = self._measured_counts(noisy=True)
                self._outbox.append(Frame(self._tpdo1, cp.encode_tpdo1(self.statusword,
                                                                       position)))
                self._outbox.append(Frame(self._tpdo2, cp.encode_tpdo2(
                    self._od[(0x606C, 0)].value, self._od[(0x6077, 0)].value)))
        return self._take_outbox()

    def poll(self, now: float) -> list[Frame]:
        """Advance to ``now``: motor, monitors, heartbeat; return frames to send."""
        if not self.powered:
            return []
        self.update(now)
        if self.heartbeat_due(now):
            self._outbox.append(Frame(self._heartbeat, cp.encode_heartbeat(self.nmt_state)))
            period = self.heartbeat_period
            self._next_heartbeat += period
            if self._next_heartbeat <= now:  # fell behind: do not send a burst
                self._next_heartbeat = now + period
        return self._take_outbox()

    def heartbeat_due(self, now: float) -> bool:
        """True if a heartbeat is to be produced at ``now``."""
        return (self.powered and not self.heartbeat_loss and self.heartbeat_period > 0
                and now >= self._next_heartbeat - 1e-9)

    def bootup_frame(self) -> Frame:
        """The boot-up frame of this drive (0x700 + id, ``[0x00]``)."""
        return Frame(self._heartbeat, cp.encode_heartbeat(NmtState.BOOTUP))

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
            raise ValueError(f'blockage angle = {angle!r} must be finite or None')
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

        The position is kept; objects return to their defaults; faults and the heartbeat
        loss injection are cleared (a blockage, being mechanical, is not).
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
        code = cp._checked_int('EMCY code', code, 0, cp.UINT16_MAX)
        if now is not None:
            self.update(now)
        if fault:
            self._fault(code)
        elif code == cp.EMCY_NO_ERROR:
            self._od[(0x1001, 0)].value = 0
            self._od[(0x603F, 0)].value = 0
            self._send_emcy(code)
        else:
            self._od[(0x1001, 0)].value |= _error_register_bits(code)
            self._od[(0x603F, 0)].value = code
            self._send_emcy(code)

    def set_encoder_noise(self, std_counts: float, seed: int | None = None) -> None:
        """Add Gaussian noise of ``std_counts`` (counts, ≥ 0) to the reported position."""
        if not (math.isfinite(std_counts) and std_counts >= 0):
            raise ValueError(f'encoder noise std_counts = {std_counts!r} must be finite and >= 0')
        self._noise_std_counts = float(std_counts)
        if seed is not None:
            self._rng = np.random.default_rng(seed)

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
        dt = (now - start) / steps
        initial_velocity = self._velocity
        for i in range(steps):
            self._step(dt, start + (i + 1) * dt)
        # Torque uses the mean acceleration of the interval, not that of the last sub-step.
        self._acceleration = (self._velocity - initial_velocity) / (now - start)
        self._time = now
        self._update_feedback_objects()
        self._check_heartbeat_consumer(now)

    def _motion_command(self) -> float | None:
        """θ target of the position loop, or None to brake to rest."""
        if self.state is not Cia402State.OPERATION_ENABLED:
            return None
        if self._previous_controlword & cp.CW_HALT_BIT:
            return None
        if self._od[(0x6060, 0)].value != cp.MODE_CYCLIC_SYNCHRONOUS_POSITION:
            return None
        return self.units.angle_from_counts(self._od[(0x607A, 0)].value)

    def _step(self, dt: float, t: float) -> None:
        model = self.model
        target = self._motion_command()
        if self._blocked:
            self._velocity = 0.0
            self._acceleration = 0.0
        else:
            if target is None:
                desired = 0.0
            else:
                error = target - self._theta
                tau = max(model.lag_time_constant, dt)
                desired = error / tau
                # Do not overshoot the target because of the deceleration limit.
                stop_speed = math.sqrt(2.0 * model.max_acceleration * abs(error))
                desired = math.copysign(min(abs(desired), stop_speed, model.max_velocity),
                                        desired)
            dv = min(max(desired - self._velocity, -model.max_acceleration * dt),
                     model.max_acceleration * dt)
            self._velocity += dv
            previous = self._theta
            self._theta += self._velocity * dt
            angle = self._blockage_angle
            if angle is not None and (previous - angle) * (self._theta - angle) <= 0:
                self._theta = angle
                self._jam()
        self._monitor_following_error(t)
        self._check_blockage_fault()
        # Fault reaction, quick stop: transitions once the motor is at rest.
        if self._velocity == 0.0 or abs(self._velocity) < 1e-9:
            if self.state is Cia402State.FAULT_REACTION_ACTIVE:
                self.state = Cia402State.FAULT                                   # 14
            elif self.state is Cia402State.QUICK_STOP_ACTIVE:
                self.state = Cia402State.SWITCH_ON_DISABLED                      # 12 (auto)

    def _jam(self) -> None:
        self._blocked = True
        self._velocity = 0.0
        self._acceleration = 0.0

    def _torque_permille(self) -> int:
        limit = self._od[(0x6072, 0)].value
        target = self._motion_command()
        error = 0.0 if target is None else target - self._theta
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
        window = self._od[(0x6065, 0)].value
        if (self.state is not Cia402State.OPERATION_ENABLED
                or window == _FOLLOWING_ERROR_MONITOR_OFF
                or self.blockage_mode == BlockageMode.SILENT
                or self._previous_controlword & cp.CW_HALT_BIT):
            self._following_error_since = None
            return
        error = abs(self._od[(0x607A, 0)].value - self.units.counts_from_angle(self._theta))
        if error <= window:
            self._following_error_since = None
            return
        if self._following_error_since is None:
            self._following_error_since = t
        if t - self._following_error_since > self._od[(0x6066, 0)].value / 1000.0:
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
        timeout = self.master_heartbeat_timeout
        last = self._last_master_heartbeat
        if timeout <= 0 or last is None or now - last <= timeout:
            return
        # Monitoring restarts with the next master heartbeat (CiA 301).
        self._last_master_heartbeat = None
        self._fault(cp.EMCY_HEARTBEAT_ERROR)

    def _fault(self, code: int) -> None:
        """Error event (transition 13): record, send EMCY, enter the fault reaction."""
        self._od[(0x603F, 0)].value = code
        self._od[(0x1001, 0)].value |= _error_register_bits(code)
        self._send_emcy(code)
        if self.state not in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
            self.state = Cia402State.FAULT_REACTION_ACTIVE
            if self._velocity == 0.0:
                self.state = Cia402State.FAULT                                   # 14
        self._update_feedback_objects()

    def _send_emcy(self, code: int) -> None:
        if self.nmt_state is NmtState.STOPPED or self.heartbeat_loss:
            return
        self._outbox.append(Frame(self._emcy, cp.encode_emcy(
            code, self._od[(0x1001, 0)].value)))

    # ----------------------------------------------------------------------------------
    # Frame handlers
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
            self.nmt_state = NmtState.OPERATIONAL
        elif command is NmtCommand.STOP:
            self.nmt_state = NmtState.STOPPED
        elif command is NmtCommand.PRE_OPERATIONAL:
            self.nmt_state = NmtState.PRE_OPERATIONAL
        elif command is NmtCommand.RESET_NODE:
            frames = self.reboot(now)  # reboot() replaces the outbox list
            self._outbox.extend(frames)
        elif command is NmtCommand.RESET_COMMUNICATION:
            self.nmt_state = NmtState.PRE_OPERATIONAL
            self._pending_rpdo = None
            self._last_master_heartbeat = None
            self._next_heartbeat = now + self.heartbeat_period
            self._outbox.append(self.bootup_frame())

    def _on_rpdo1(self, data: bytes) -> None:
        if self.nmt_state is not NmtState.OPERATIONAL:
            return
        try:
            self._pending_rpdo = cp.decode_rpdo1(data)
        except cp.ProtocolError:
            self.rx_errors += 1
            self._send_emcy(_EMCY_PDO_LENGTH)

    def _apply_controlword(self, controlword: int, now: float) -> None:
        previous = self._previous_controlword
        state = cp.next_state(self.state, controlword, previous)
        if self.state is Cia402State.FAULT and state is not Cia402State.FAULT:
            # Transition 15: the error is gone.
            self._od[(0x603F, 0)].value = 0
            self._od[(0x1001, 0)].value = 0
            self._following_error_flag = False
            self._send_emcy(cp.EMCY_NO_ERROR)
        if state is Cia402State.OPERATION_ENABLED and self.state is not state:
            # Entering operation: the reported blockage may fault again.
            self._blockage_reported = False
            self._following_error_since = None
        self.state = state
        self._previous_controlword = controlword
        self._od[(0x6040, 0)].value = controlword
        self._check_blockage_fault()

    def _on_sdo(self, data: bytes) -> None:
        if self.nmt_state is NmtState.STOPPED:
            return
        try:
            request = cp.decode_sdo_request(data)
        except cp.ProtocolError:
            self.rx_errors += 1
            if len(data) == 8:
                _cmd, index, sub = struct.unpack_from('<BHB', data)
                self._sdo_reply(cp.encode_sdo_abort(index, sub, cp.SDO_ABORT_COMMAND_SPECIFIER))
            return
        index, sub = request.index, request.subindex
        if request.kind is cp.SdoKind.ABORT:
            return
        entry = self._od.get((index, sub))
        if entry is None:
            code = (cp.SDO_ABORT_SUBINDEX_DOES_NOT_EXIST
                    if any(i == index for i, _ in self._od) else cp.SDO_ABORT_OBJECT_DOES_NOT_EXIST)
            self._sdo_reply(cp.encode_sdo_abort(index, sub, code))
            return
        if request.kind is cp.SdoKind.UPLOAD_REQUEST:
            self._update_feedback_objects()
            payload = struct.pack('<' + entry.fmt, entry.value)
            self._sdo_reply(cp.encode_sdo_upload_response(index, sub, payload))
            return
        # Download request.
        if not entry.writable:
            self._sdo_reply(cp.encode_sdo_abort(index, sub, cp.SDO_ABORT_READ_ONLY))
            return
        raw = request.data
        if not request.size_indicated:
            raw = raw[:entry.size]  # size not indicated: the object's own size
        if len(raw) != entry.size:
            self._sdo_reply(cp.encode_sdo_abort(index, sub, cp.SDO_ABORT_LENGTH_MISMATCH))
            return
        (value,) = struct.unpack('<' + entry.fmt, raw)
        abort = self._write_object(index, sub, value)
        if abort:
            self._sdo_reply(cp.encode_sdo_abort(index, sub, abort))
        else:
            self._sdo_reply(cp.encode_sdo_download_response(index, sub))

    def _write_object(self, index: int, sub: int, value: int) -> int:
        """Write a writable object; return 0 or an SDO abort code."""
        if index == 0x6060:
            if value != cp.MODE_CYCLIC_SYNCHRONOUS_POSITION:
                return cp.SDO_ABORT_VALUE_RANGE
        elif index == 0x6072 and not 1 <= value <= cp.INT16_MAX:
            return cp.SDO_ABORT_VALUE_RANGE
        elif index == 0x1016 and (value >> 16) & 0xFF80:
            return cp.SDO_ABORT_VALUE_RANGE
        if index == 0x6040:
            self._apply_controlword(value, self._time)
            return 0
        self._od[(index, sub)].value = value
        if index == 0x6060:
            self._od[(0x6061, 0)].value = value
        elif index == 0x1017:
            self._next_heartbeat = self._time + self.heartbeat_period
        elif index == 0x1016:
            self._last_master_heartbeat = None
        return 0

    def _sdo_reply(self, data: bytes) -> None:
        if not self.heartbeat_loss:
            self._outbox.append(Frame(self._sdo_tx, data))

    # ----------------------------------------------------------------------------------
    # Helpers
    # ----------------------------------------------------------------------------------
    def _measured_counts(self, *, noisy: bool) -> int:
        counts = self.units.counts_from_angle(self._theta)
        if noisy and self._noise_std_counts > 0:
            counts += int(round(self._rng.normal(0.0, self._noise_std_counts)))
        return max(cp.INT32_MIN, min(cp.INT32_MAX, counts))

    def _update_feedback_objects(self) -> None:
        position = self._measured_counts(noisy=False)
        self._od[(0x6064, 0)].value = position
        velocity = self.units.velocity_counts_from_rad_s(self._velocity)
        self._od[(0x606C, 0)].value = max(cp.INT32_MIN, min(cp.INT32_MAX, velocity))
        self._od[(0x6077, 0)].value = self._torque_permille()
        target_reached = (abs(self._od[(0x607A, 0)].value - position)
                          <= self._od[(0x6067, 0)].value and abs(self._velocity) < 1e-3)
        if self._previous_controlword & cp.CW_HALT_BIT:
            target_reached = abs(self._velocity) < 1e-9
        self._od[(0x6041, 0)].value = cp.statusword_for_state(
            self.state, target_reached=target_reached,
            following_error=self._following_error_flag)

    def _take_outbox(self) -> list[Frame]:
        frames, self._outbox = self._outbox, []
        return frames
