"""Drive simulator: three simulated CiA 402 drives on one CAN bus (no ROS).

:class:`DriveSimulator` puts :class:`~canfield_ros.fieldbus.drive_model.SimulatedDrive`
objects, each with the object dictionary of its device file (``''``: the built-in
simulated drive), on a python-can bus: a :class:`~canfield_ros.fieldbus.can_bus.FrameDispatcher`
thread answers SYNC with the TPDOs due and takes NMT; every other frame goes to the drives
that listen to its COB-ID at that moment (SDO requests, RPDOs and consumed heartbeats, as
configured over SDO); a tick thread produces heartbeats and event-timer TPDOs and runs the
motors and monitors between frames. The drives start from their factory defaults and are
silent until a master (the bridge) configures them over SDO. Use it in the same process as
the nodes (``virtual`` bus) or from tests; fault injection goes through
:meth:`DriveSimulator.drive`, which is thread-safe.

The ROS node around it is :class:`canfield_ros.fieldbus.drive_simulator.DriveSimulatorNode`.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
from canopen import objectdictionary as cod

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.can_bus import FrameDispatcher, open_bus
from canfield_ros.fieldbus.canopen_protocol import Cia402State, MotorUnits, NmtState
from canfield_ros.fieldbus.drive_model import Frame, MotorModelParameters, SimulatedDrive
from canfield_ros.core.validation import show

__all__ = ['DriveSimulatorConfig', 'DriveSimulator', 'DriveHandle', 'DriveSimulatorStartError',
           'DEFAULT_HOME_SWITCH_ANGLE']

_logger = logging.getLogger(__name__)

#: Default θ of the home switch of each drive, rad (just above the default initial angle).
DEFAULT_HOME_SWITCH_ANGLE = 2.05


class DriveSimulatorStartError(RuntimeError):
    """The simulator cannot start: its CAN bus cannot be opened, or its configuration or
    a device file is wrong. The message says which and why."""


@dataclass(frozen=True)
class DriveSimulatorConfig:
    """Static configuration of the simulated drives.

    What the bridge configures over SDO at boot (heartbeats, PDOs, mode of operation,
    following error window and time-out, ...) is not here: the drives start from the
    factory defaults of their object dictionaries.

    Attributes
    ----------
    node_ids : tuple of int
        Node id of each drive, motor 1 first (default 1, 2, 3).
    units : tuple of MotorUnits
        Counts ↔ θ of each motor.
    model : MotorModelParameters
        Motor model, the same for every motor.
    initial_angles : tuple of float
        True θ of each motor at start, rad.
    device_files : tuple of str
        EDS or DCF of each drive, read with
        :func:`~canfield_ros.fieldbus.drive_description.load_object_dictionary` as the bridge reads
        it; ``''`` is the built-in simulated drive.
    incremental_encoder : tuple of bool
        Per drive: True for an incremental encoder (position 0 at power-up until homed),
        False for an absolute one.
    home_switch_angles : tuple of float
        Per drive: θ above which the home switch of homing method 19 is active, rad (the
        factory default of 0x2002); NaN keeps the dictionary's default.
    seed : int
        Seed of the encoder noise (motor i uses ``seed + i``).
    """

    node_ids: tuple[int, ...] = (1, 2, 3)
    units: tuple[MotorUnits, ...] = field(
        default_factory=lambda: (MotorUnits(1048576, 100.0, 1, 0.0),) * 3)
    model: MotorModelParameters = field(default_factory=MotorModelParameters)
    initial_angles: tuple[float, ...] = (2.0, 2.0, 2.0)
    device_files: tuple[str, ...] | None = None
    incremental_encoder: tuple[bool, ...] | None = None
    home_switch_angles: tuple[float, ...] | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        count = len(self.node_ids)
        if count == 0:
            raise ValueError('node_ids is empty')
        for node in self.node_ids:
            cp.validate_node_id(node)
        if len(set(self.node_ids)) != count:
            raise ValueError(f'node_ids {list(self.node_ids)} contain duplicates')
        if len(self.units) != count:
            raise ValueError(f'{len(self.units)} MotorUnits for {count} node ids')
        if len(self.initial_angles) != count or \
                not all(math.isfinite(a) for a in self.initial_angles):
            raise ValueError(f'initial_angles {list(self.initial_angles)} must be {count} '
                             'finite angles')
        # Per-drive tuples default to one entry per node id.
        device_files = ('',) * count if self.device_files is None else tuple(self.device_files)
        incremental = ((False,) * count if self.incremental_encoder is None
                       else tuple(self.incremental_encoder))
        switches = ((DEFAULT_HOME_SWITCH_ANGLE,) * count if self.home_switch_angles is None
                    else tuple(self.home_switch_angles))
        values: dict[str, tuple[Any, ...]] = {'device_files': device_files, 'incremental_encoder': incremental,
                                              'home_switch_angles': switches}
        for name, value in values.items():
            object.__setattr__(self, name, value)
            if len(value) != count:
                raise ValueError(f'{name} {list(value)} must have {count} entries, one per '
                                 f'node id in {list(self.node_ids)}')
        if not all(isinstance(f, str) for f in device_files):
            raise ValueError(f'device_files {list(device_files)} must be paths (strings)')
        if not all(isinstance(b, bool) for b in incremental):
            raise ValueError(f'incremental_encoder {list(incremental)} must be '
                             'booleans')
        if not all(isinstance(a, (int, float)) and not math.isinf(a)
                   and (math.isnan(a) or abs(a) < 2000.0) for a in switches):
            raise ValueError(f'home_switch_angles {list(switches)} must be '
                             'finite angles within ±2000 rad, or NaN')

    def object_dictionaries(self) -> list[cod.ObjectDictionary]:
        """Each drive's object dictionary, read from :attr:`device_files`.

        Raises
        ------
        DeviceFileError
            A file does not exist or does not parse (the message names it).
        """
        assert self.device_files is not None  # __post_init__ filled in the default
        return [dd.load_object_dictionary(path, node)
                for path, node in zip(self.device_files, self.node_ids)]

    def make_drives(self, now: float) -> list[SimulatedDrive]:
        """One freshly booted :class:`SimulatedDrive` per node id (factory defaults)."""
        # __post_init__ filled in the defaults.
        assert self.incremental_encoder is not None and self.home_switch_angles is not None
        drives = []
        for i, (node, units, angle, od, incremental, switch) in enumerate(zip(
                self.node_ids, self.units, self.initial_angles, self.object_dictionaries(),
                self.incremental_encoder, self.home_switch_angles)):
            drives.append(SimulatedDrive(
                node, units, self.model, od=od, initial_angle=angle, now=now,
                seed=self.seed + i, incremental_encoder=incremental,
                home_switch_angle=None if math.isnan(switch) else float(switch)))
        return drives


class DriveHandle:
    """Thread-safe access to one simulated drive of a running :class:`DriveSimulator`.

    Every method takes the simulator's lock, advances the drive to the current time and
    sends at once whatever the drive emits (EMCY, boot-up).
    """

    def __init__(self, simulator: DriveSimulator, index: int) -> None:
        self._simulator = simulator
        self._index = index

    @property
    def node_id(self) -> int:
        """CANopen node id of the drive."""
        return self._simulator.config.node_ids[self._index]

    def _call(self, action: Callable[[SimulatedDrive, float], Any]) -> Any:
        return self._simulator.with_drive(self._index, action)

    # -- fault injection ---------------------------------------------------------------
    def inject_blockage(self, angle: float | None = None, reported: bool = True) -> None:
        """Block the motor; see :meth:`SimulatedDrive.inject_blockage`."""
        self._call(lambda d, now: d.inject_blockage(angle, reported, now=now))

    def clear_blockage(self) -> None:
        """Remove the blockage."""
        self._call(lambda d, now: d.clear_blockage())

    def inject_heartbeat_loss(self, on: bool = True) -> None:
        """Mute (``on``) or unmute the drive's transmitter."""
        self._call(lambda d, now: d.inject_heartbeat_loss(on))

    def power_loss(self) -> None:
        """Cut the drive's power silently."""
        self._call(lambda d, now: d.power_loss())

    def reboot(self) -> None:
        """Power on / reset: boot-up frame, PRE_OPERATIONAL, SWITCH_ON_DISABLED."""
        self._call(lambda d, now: self._simulator.send(d.reboot(now)))

    def power_cycle(self, off_time: float = 0.5) -> None:
        """Power loss now, reboot after ``off_time`` seconds (in a timer thread)."""
        if not (math.isfinite(off_time) and off_time >= 0):
            raise ValueError(f'off_time = {show(off_time)} must be >= 0 (s)')
        self.power_loss()
        self._simulator.schedule(off_time, self.reboot)

    def inject_emcy(self, code: int, fault: bool = False) -> None:
        """Send EMCY ``code``; with ``fault`` the drive also faults."""
        self._call(lambda d, now: d.inject_emcy(code, fault=fault, now=now))

    def set_encoder_noise(self, std_counts: float, seed: int | None = None) -> None:
        """Gaussian noise of ``std_counts`` counts on the reported position."""
        self._call(lambda d, now: d.set_encoder_noise(std_counts, seed))

    def inject_sdo_abort(self, index: int, subindex: int | None = None,
                         code: int = cp.SDO_ABORT_STORE) -> None:
        """Answer every SDO access to ``index`` (``subindex`` None: every sub-index) with
        abort ``code`` (default 0x08000020); see :meth:`SimulatedDrive.inject_sdo_abort`."""
        self._call(lambda d, now: d.inject_sdo_abort(index, subindex, code))

    def inject_sdo_silence(self, index: int | None = None,
                           subindex: int | None = None) -> None:
        """Never answer SDO requests for ``index`` (None: never answer any SDO request)."""
        self._call(lambda d, now: d.inject_sdo_silence(index, subindex))

    def clear_sdo_faults(self) -> None:
        """Remove the SDO aborts and silences injected."""
        self._call(lambda d, now: d.clear_sdo_faults())

    def override_identity(self, vendor_id: int | None = None, product_code: int | None = None,
                          revision: int | None = None) -> None:
        """Report another identity in 0x1018 (None keeps the dictionary's value)."""
        self._call(lambda d, now: d.override_identity(vendor_id, product_code, revision))

    def clear_identity_override(self) -> None:
        """Report the dictionary's identity again."""
        self._call(lambda d, now: d.clear_identity_override())

    def write_object(self, index: int, subindex: int, value: Any) -> None:
        """Write an object as an SDO download would (SdoWriteError with the abort code)."""
        self._call(lambda d, now: d.write_object(index, subindex, value))

    # -- observation -------------------------------------------------------------------
    @property
    def true_angle(self) -> float:
        """True θ, rad."""
        return self._call(lambda d, now: d.true_angle)

    @property
    def true_velocity(self) -> float:
        """True dθ/dt, rad/s."""
        return self._call(lambda d, now: d.true_velocity)

    @property
    def torque_permille(self) -> int:
        """Torque actual (0x6077), per mille of rated torque."""
        return self._call(lambda d, now: d.object_value(0x6077))

    @property
    def state(self) -> Cia402State:
        """CiA 402 state."""
        return self._call(lambda d, now: d.state)

    @property
    def nmt_state(self) -> NmtState:
        """NMT state."""
        return self._call(lambda d, now: d.nmt_state)

    @property
    def powered(self) -> bool:
        """False after a power loss, until reboot."""
        return self._call(lambda d, now: d.powered)

    @property
    def blocked(self) -> bool:
        """True while a blockage holds the motor."""
        return self._call(lambda d, now: d.blocked)

    def object_value(self, index: int, subindex: int = 0) -> Any:
        """Value of an object of the drive's object dictionary."""
        return self._call(lambda d, now: d.object_value(index, subindex))

    @property
    def mode_of_operation(self) -> int:
        """Mode of operation in effect (0x6061)."""
        return self._call(lambda d, now: d.mode_of_operation)

    @property
    def homing_attained(self) -> bool:
        """The last homing completed."""
        return self._call(lambda d, now: d.homing_attained)

    @property
    def home_switch_active(self) -> bool:
        """The home switch of homing method 19."""
        return self._call(lambda d, now: d.home_switch_active)


class DriveSimulator:
    """Simulated drives on a CAN bus, with their receive and tick threads.

    Parameters
    ----------
    config : DriveSimulatorConfig or None
        Drives and motors (default: three drives, node ids 1, 2, 3).
    bus : can.BusABC or None
        Use this bus (not shut down by :meth:`stop`); None opens one from ``interface``,
        ``channel`` and ``bitrate`` with :func:`~canfield_ros.fieldbus.can_bus.open_bus`.
    interface, channel, bitrate
        Bus to open when ``bus`` is None.
    tick_period : float
        Period of the tick thread (heartbeats, monitors, motion between SYNCs), s.
    clock : callable
        Monotonic time source in seconds.
    logger : logging.Logger-like or None
        Receives ``warning(str)`` for send errors (throttled to one per second).
    """

    def __init__(self, config: DriveSimulatorConfig | None = None, *,
                 bus: can.BusABC | None = None, interface: str = 'virtual',
                 channel: str = 'canfield', bitrate: int | None = None,
                 tick_period: float = 0.002, clock: Callable[[], float] = time.monotonic,
                 logger: Any = None) -> None:
        if not (math.isfinite(tick_period) and 0 < tick_period <= 0.1):
            raise ValueError(f'tick_period = {show(tick_period)} must be in (0, 0.1] s')
        self.config = config if config is not None else DriveSimulatorConfig()
        self._bus = bus
        self._owns_bus = bus is None
        self._bus_args = (interface, channel, bitrate)
        self._tick_period = tick_period
        self._clock = clock
        # time.time() − time.monotonic(): frames carry wall-clock timestamps.
        self._wall_offset = time.time() - time.monotonic()
        self._logger = logger if logger is not None else _logger
        self._lock = threading.RLock()
        self._drives = self.config.make_drives(clock())
        self._dispatcher: FrameDispatcher | None = None
        self._tick_thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._timers: list[threading.Timer] = []
        self._last_send_warning = -math.inf
        self.send_errors = 0
        self.frames_sent = 0
        self._sync_listeners: list[Callable[[float, tuple[float, ...]], None]] = []

    # -- lifetime ----------------------------------------------------------------------
    @property
    def bus(self) -> can.BusABC | None:
        """The bus while running."""
        return self._bus

    @property
    def node_ids(self) -> tuple[int, ...]:
        """Node ids, motor 1 first."""
        return self.config.node_ids

    def start(self) -> DriveSimulator:
        """Open the bus (if not given), start the threads, send the boot-up frames."""
        if self._dispatcher is not None:
            raise RuntimeError('DriveSimulator already started')
        if self._bus is None:
            self._bus = open_bus(*self._bus_args)
        self._stopping.clear()
        dispatcher = FrameDispatcher(self._bus, on_error=self._on_bus_error)
        dispatcher.add_handler(cp.SYNC_COB_ID, self._on_sync_frame)
        dispatcher.add_handler(cp.NMT_COB_ID, self._on_broadcast_frame)
        # Everything else goes to the drives that listen to its COB-ID now: RPDO COB-IDs
        # and consumed heartbeats change over SDO.
        dispatcher.add_fallback(self._on_node_frame)
        with self._lock:
            now = self._clock()
            frames = [drive.bootup_frame() for drive in self._drives]
            for drive in self._drives:
                drive.update(now)
            self.send(frames)
        self._dispatcher = dispatcher.start()
        self._tick_thread = threading.Thread(target=self._tick_loop, name='drive_sim tick',
                                             daemon=True)
        self._tick_thread.start()
        return self

    def stop(self) -> None:
        """Stop the threads (notifier first), then shut the bus down if it was opened here."""
        self._stopping.set()
        for timer in self._timers:
            timer.cancel()
        self._timers.clear()
        if self._tick_thread is not None:
            self._tick_thread.join(timeout=2.0)
            self._tick_thread = None
        if self._dispatcher is not None:
            self._dispatcher.stop()
            self._dispatcher = None
        if self._owns_bus and self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> DriveSimulator:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- access ------------------------------------------------------------------------
    def drive(self, motor: int) -> DriveHandle:
        """Thread-safe handle of motor ``motor`` (1-based: 1, 2, 3).

        Raises
        ------
        ValueError
            If there is no such motor.
        """
        count = len(self._drives)
        if isinstance(motor, bool) or not isinstance(motor, int) or not 1 <= motor <= count:
            raise ValueError(f'motor {show(motor)} is not in 1..{count}')
        return DriveHandle(self, motor - 1)


    def with_drive(self, index: int, action: Callable[[SimulatedDrive, float], Any]) -> Any:
        """Run ``action(drive, now)`` on drive ``index`` (0-based) under the simulator's lock.

        ``now`` is the simulator's clock; what the drive emits once the action is done
        (EMCY, boot-up) is sent at once. Returns the action's result.
        """
        with self._lock:
            now = self._clock()
            drive = self._drives[index]
            result = action(drive, now)
            self.send(drive.poll(now))
            return result

    def schedule(self, delay: float, action: Callable[[], None]) -> None:
        """Run ``action`` after ``delay`` seconds in a daemon timer thread (not once stopping)."""
        if self._stopping.is_set():
            return
        timer = threading.Timer(delay, action)
        timer.daemon = True
        self._timers = [t for t in self._timers if t.is_alive()] + [timer]
        timer.start()

    # -- threads -----------------------------------------------------------------------
    def _frame_time(self, msg: can.Message) -> float:
        """When ``msg`` reached the bus, on the simulator's clock (now if unknown).

        A simulator process that was not scheduled for a while handles its queued frames
        late; taken at their own times, the drives see each target when a real drive
        would have, instead of all at once after a catch-up with the old one (which made
        a starved simulator fault a healthy drive on following error).
        """
        now = self._clock()
        if self._clock is not time.monotonic or not msg.timestamp:
            return now
        stamp = msg.timestamp - self._wall_offset
        return min(now, max(stamp, now - 1.0))

    def add_sync_listener(self, listener: Callable[[float, tuple[float, ...]], None]) -> None:
        """Call ``listener(time, true_angles)`` at every SYNC, with the simulator's clock time
        of the SYNC (s) and the true base angle of each drive then (rad, motor 1 first).

        For measurements on the ground truth (the tracking benchmark): it runs in the
        receive thread under the simulator's lock, so it must be quick.
        """
        self._sync_listeners.append(listener)

    def _on_sync_frame(self, msg: can.Message) -> None:
        with self._lock:
            now = self._frame_time(msg)
            frames: list[Frame] = []
            for drive in self._drives:
                frames.extend(drive.on_sync(now))
            self.send(frames)
            if self._sync_listeners:
                angles = tuple(drive.true_angle for drive in self._drives)
                for listener in self._sync_listeners:
                    listener(now, angles)

    def _on_broadcast_frame(self, msg: can.Message) -> None:
        with self._lock:
            now = self._frame_time(msg)
            data = bytes(msg.data)  # python-can's bytearray, as the immutable bytes drives read
            frames: list[Frame] = []
            for drive in self._drives:
                frames.extend(drive.on_frame(msg.arbitration_id, data, now))
            self.send(frames)

    def _on_node_frame(self, msg: can.Message) -> None:
        cob_id = msg.arbitration_id
        with self._lock:
            now = self._frame_time(msg)
            data = bytes(msg.data)  # python-can's bytearray, as the immutable bytes drives read
            frames: list[Frame] = []
            for drive in self._drives:
                if drive.powered and drive.listens_to(cob_id):
                    frames.extend(drive.on_frame(cob_id, data, now))
            self.send(frames)

    def _tick_loop(self) -> None:
        period = self._tick_period
        next_tick = self._clock()
        while not self._stopping.is_set():
            with self._lock:
                now = self._clock()
                frames: list[Frame] = []
                for drive in self._drives:
                    frames.extend(drive.poll(now))
                self.send(frames)
            next_tick += period
            delay = next_tick - self._clock()
            if delay < 0:
                next_tick = self._clock()
                delay = 0.0
            self._stopping.wait(delay)

    def send(self, frames: Sequence[Frame]) -> None:
        """Send ``frames`` (COB-ID, data) on the bus; nothing while the bus is closed."""
        bus = self._bus
        if bus is None:
            return
        for cob_id, data in frames:
            try:
                bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False),
                         timeout=0.01)
                self.frames_sent += 1
            except can.CanError as error:
                self.send_errors += 1
                now = time.monotonic()
                if now - self._last_send_warning >= 1.0:
                    self._last_send_warning = now
                    self._logger.warning(f'drive_sim: sending 0x{cob_id:03X} failed: {error} '
                                         f'({self.send_errors} send errors so far)')

    def _on_bus_error(self, error: Exception) -> None:
        now = time.monotonic()
        if now - self._last_send_warning >= 1.0:
            self._last_send_warning = now
            self._logger.warning(f'drive_sim: CAN receive error: {error}')
