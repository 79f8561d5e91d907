"""Drive simulator: three simulated CiA 402 drives on one CAN bus, and its ROS node.

:class:`DriveSimulator` (no ROS) puts :class:`~canfield_ros.drive_model.SimulatedDrive`
objects, each with the object dictionary of its device file (``''``: the built-in
simulated drive), on a python-can bus: a :class:`~canfield_ros.can_bus.FrameDispatcher`
thread answers SYNC with the TPDOs due and takes NMT; every other frame goes to the drives
that listen to its COB-ID at that moment (SDO requests, RPDOs and consumed heartbeats, as
configured over SDO); a tick thread produces heartbeats and event-timer TPDOs and runs the
motors and monitors between frames. The drives start from their factory defaults and are
silent until a master (the bridge) configures them over SDO. Use it in the same process as
the nodes (``virtual`` bus) or from tests; fault injection goes through
:meth:`DriveSimulator.drive`, which is thread-safe.

:class:`DriveSimulatorNode` wraps it as the ROS node ``/canfield/drive_sim`` (executable
``drive_sim``) with its parameters, live fault-injection parameters ``fault.*``, the
std_srvs/Trigger services ``power_cycle_motor1..3`` and the ground truth
``drive_sim/ground_truth`` (sensor_msgs/JointState of the true motor angles).
``drive_sim --write-eds FILE`` writes the built-in drive's EDS and exits.

Examples
--------
From the ROS command line, with the simulator running::

    ros2 run canfield_ros drive_sim --ros-args -p can_interface:=udp_multicast
    ros2 param set /canfield/drive_sim fault.blockage "[0, 1, 0]"      # motor 2 blocked
    ros2 param set /canfield/drive_sim fault.heartbeat_loss "[false, false, true]"
    ros2 service call /canfield/drive_sim/power_cycle_motor1 std_srvs/srv/Trigger
    ros2 param set /canfield/drive_sim fault.sdo_abort_object "['0x6060', '', '']"
    ros2 param set /canfield/drive_sim fault.identity_product_code "[-1, 1234, -1]"
    ros2 run canfield_ros drive_sim --write-eds my_drive.eds
"""
from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
from canopen import objectdictionary as cod
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from canfield_ros import canopen_protocol as cp
from canfield_ros import drive_description as dd
from canfield_ros.runner import run_node
from canfield_ros.parameters import parameter_descriptor
from canfield_ros.ros_conversions import joint_state_message
from canfield_ros.qos import FEEDBACK_QOS
from canfield_ros.can_bus import FrameDispatcher, open_bus
from canfield_ros.canopen_protocol import Cia402State, MotorUnits, NmtState
from canfield_ros.drive_model import Frame, MotorModelParameters, SimulatedDrive
from canfield_ros.validation import show

__all__ = ['DriveSimulatorConfig', 'DriveSimulator', 'DriveHandle', 'DriveSimulatorNode',
           'DriveSimulatorStartError', 'DEFAULT_HOME_SWITCH_ANGLE', 'main']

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
        :func:`~canfield_ros.drive_description.load_object_dictionary` as the bridge reads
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
        defaults = {'device_files': ('',) * count, 'incremental_encoder': (False,) * count,
                    'home_switch_angles': (DEFAULT_HOME_SWITCH_ANGLE,) * count}
        for name, default in defaults.items():
            value = getattr(self, name)
            value = default if value is None else tuple(value)
            object.__setattr__(self, name, value)
            if len(value) != count:
                raise ValueError(f'{name} {list(value)} must have {count} entries, one per '
                                 f'node id in {list(self.node_ids)}')
        if not all(isinstance(f, str) for f in self.device_files):
            raise ValueError(f'device_files {list(self.device_files)} must be paths (strings)')
        if not all(isinstance(b, bool) for b in self.incremental_encoder):
            raise ValueError(f'incremental_encoder {list(self.incremental_encoder)} must be '
                             'booleans')
        if not all(isinstance(a, (int, float)) and not math.isinf(a)
                   and (math.isnan(a) or abs(a) < 2000.0) for a in self.home_switch_angles):
            raise ValueError(f'home_switch_angles {list(self.home_switch_angles)} must be '
                             'finite angles within ±2000 rad, or NaN')

    def object_dictionaries(self) -> list[cod.ObjectDictionary]:
        """Each drive's object dictionary, read from :attr:`device_files`.

        Raises
        ------
        DeviceFileError
            A file does not exist or does not parse (the message names it).
        """
        return [dd.load_object_dictionary(path, node)
                for path, node in zip(self.device_files, self.node_ids)]

    def make_drives(self, now: float) -> list[SimulatedDrive]:
        """One freshly booted :class:`SimulatedDrive` per node id (factory defaults)."""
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
        ``channel`` and ``bitrate`` with :func:`~canfield_ros.can_bus.open_bus`.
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
            frames: list[Frame] = []
            for drive in self._drives:
                frames.extend(drive.on_frame(msg.arbitration_id, msg.data, now))
            self.send(frames)

    def _on_node_frame(self, msg: can.Message) -> None:
        cob_id = msg.arbitration_id
        with self._lock:
            now = self._frame_time(msg)
            frames: list[Frame] = []
            for drive in self._drives:
                if drive.powered and drive.listens_to(cob_id):
                    frames.extend(drive.on_frame(cob_id, msg.data, now))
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


# ======================================================================================
# ROS node
# ======================================================================================
_FAULT_NONE, _FAULT_REPORTED, _FAULT_SILENT = 0, 1, 2


def _descriptor(description: str, *, read_only: bool = True,
                integer_range: tuple[int, int] | None = None,
                float_range: tuple[float, float] | None = None) -> ParameterDescriptor:
    """:func:`parameter_descriptor`, read-only unless told (most simulator parameters)."""
    return parameter_descriptor(description, read_only=read_only,
                                integer_range=integer_range, float_range=float_range)


class DriveSimulatorNode(Node):
    """ROS node ``drive_sim``: the drive simulator with live fault injection.

    Parameters (defaults equal config/drives.yaml and config/drive_sim.yaml)
    ----------------------------------------------------------------------
    Read-only: ``can_interface``, ``can_channel``, ``can_bitrate``, ``node_ids``,
    ``joint_names``, ``counts_per_rev``, ``gear_ratio``, ``direction``, ``zero_offset``,
    ``rated_torque``, ``device_files`` (EDS/DCF per motor, '' = built-in),
    ``incremental_encoder`` (per motor), ``home_switch_angles`` (rad, per motor),
    ``initial_angles`` (rad), ``model.max_velocity`` (rad/s), ``model.max_acceleration``
    (rad/s²), ``model.lag_time_constant`` (s), ``model.torque_per_rad``,
    ``model.max_torque_permille``, ``encoder_noise_seed``, ``publish_ground_truth``,
    ``ground_truth_rate`` (Hz). Heartbeats, PDOs, modes and the following-error window are
    not parameters: the bridge writes them into the drives over SDO at boot.

    Live, one entry per motor: ``fault.blockage`` (0 none, 1 reported, 2 silent),
    ``fault.blockage_angle`` (rad, NaN = where the motor is), ``fault.heartbeat_loss``,
    ``fault.power_off`` (true: power lost; back to false: reboot), ``fault.encoder_noise``
    (counts), ``fault.emcy_code`` (each set sends the codes ≥ 0 once),
    ``fault.sdo_abort_object`` ('0xIIII' or '0xIIII:SS', '' none) with
    ``fault.sdo_abort_code``, ``fault.sdo_silent_object`` ('0xIIII[:SS]', '*' every
    request, '' none), ``fault.identity_vendor_id`` and ``fault.identity_product_code``
    (-1: the device file's); and ``fault.power_off_time`` (s) for the
    ``power_cycle_motorN`` services.
    """

    def __init__(self, *, node_name: str = 'drive_sim', namespace: str = '/canfield',
                 bus: can.BusABC | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, namespace=namespace, **kwargs)
        self.simulator: DriveSimulator | None = None
        try:
            self._declare_static_parameters()
            config = self._config_from_parameters()
            count = len(config.node_ids)
            self._count = count
            self._declare_fault_parameters(count)
            self.simulator = DriveSimulator(
                config, bus=bus, interface=self._param('can_interface'),
                channel=self._param('can_channel'), bitrate=self._param('can_bitrate'),
                logger=self.get_logger())
            self._applied_blockage: list[tuple[int, float]] = [(_FAULT_NONE, math.nan)] * count
            self._applied_power_off = [False] * count
            self._applied_sdo: list[tuple[str, int, str]] = [('', cp.SDO_ABORT_STORE, '')] * count
            self._applied_identity: list[tuple[int, int]] = [(-1, -1)] * count
            self.add_on_set_parameters_callback(self._validate_parameters)
            self.add_post_set_parameters_callback(self._apply_parameters)
            self.simulator.start()
        except (ValueError, can.CanError, OSError) as error:
            reason = _start_failure(error, self._declared_or('can_interface'),
                                    self._declared_or('can_channel'))
            self.get_logger().fatal(reason)
            if self.simulator is not None:
                self.simulator.stop()
            super().destroy_node()
            raise DriveSimulatorStartError(reason) from error
        self._apply_fault_parameters([self.get_parameter(name) for name in self._fault_names])
        self._power_cycle_services = [
            self.create_service(Trigger, f'~/power_cycle_motor{i + 1}',
                                self._make_power_cycle_callback(i + 1))
            for i in range(count)]
        self._ground_truth_publisher = None
        if self._param('publish_ground_truth'):
            self._ground_truth_publisher = self.create_publisher(
                JointState, 'drive_sim/ground_truth', FEEDBACK_QOS)
            self.create_timer(1.0 / self._param('ground_truth_rate'),
                              self._publish_ground_truth)
        self.get_logger().info(
            f'simulating drives {list(config.node_ids)} on {self._param("can_interface")} '
            f'channel {self._param("can_channel")!r}')

    # -- parameters --------------------------------------------------------------------
    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _declared_or(self, name: str, default: Any = '?') -> Any:
        return self._param(name) if self.has_parameter(name) else default

    def _declare_static_parameters(self) -> None:
        declare = self.declare_parameter
        declare('can_interface', 'virtual', _descriptor(
            'CAN interface: socketcan, virtual or udp_multicast'))
        declare('can_channel', 'canfield', _descriptor(
            'CAN channel: vcan0/can0 for socketcan, a name (or multicast group) otherwise'))
        declare('can_bitrate', 1_000_000, _descriptor(
            'Nominal bit rate [bit/s] (SocketCAN: set with ip link)',
            integer_range=(10_000, 1_000_000)))
        declare('node_ids', [1, 2, 3], _descriptor('CANopen node id of each drive, motor 1 '
                                                   'first (1..127)'))
        declare('joint_names', ['theta1', 'theta2', 'theta3'], _descriptor(
            'Joint names of the ground truth, motor 1 first'))
        declare('counts_per_rev', [1048576, 1048576, 1048576], _descriptor(
            'Encoder counts per motor revolution, per motor'))
        declare('gear_ratio', [100.0, 100.0, 100.0], _descriptor(
            'Motor revolutions per joint revolution, per motor'))
        declare('direction', [1, 1, 1], _descriptor(
            '+1 if counts increase with theta, -1 if they decrease, per motor'))
        declare('zero_offset', [0.0, 0.0, 0.0], _descriptor(
            'Base angle theta at count 0 [rad], per motor'))
        declare('rated_torque', [2.0, 2.0, 2.0], _descriptor(
            'Rated torque (1000 per mille of 0x6077) [N m], per motor'))
        declare('device_files', ['', '', ''], _descriptor(
            'EDS or DCF of each drive, motor 1 first (read like the bridge reads it); an empty '
            'string is the built-in simulated drive (drive_sim --write-eds FILE writes it)'))
        declare('incremental_encoder', [False, False, False], _descriptor(
            'Per motor: true for an incremental encoder (position 0 at power-up until '
            'homed), false for an absolute one'))
        declare('home_switch_angles', [DEFAULT_HOME_SWITCH_ANGLE] * 3, _descriptor(
            'Per motor: theta above which the home switch of homing method 19 is active '
            '[rad] (factory default of 0x2002, in urad); NaN: the device file\'s default'))
        declare('initial_angles', [2.0, 2.0, 2.0], _descriptor(
            'True base angle theta of each motor at start [rad]'))
        declare('model.max_velocity', 3.0, _descriptor(
            'Motor velocity limit [rad/s]', float_range=(1e-3, 1000.0)))
        declare('model.max_acceleration', 20.0, _descriptor(
            'Motor acceleration limit [rad/s^2]', float_range=(1e-3, 1e5)))
        declare('model.lag_time_constant', 0.02, _descriptor(
            'Time constant of the first-order tracking lag [s]', float_range=(0.0, 10.0)))
        declare('model.torque_per_rad', 20000.0, _descriptor(
            'Torque per rad of tracking error [per mille / rad]', float_range=(0.0, 1e9)))
        declare('model.max_torque_permille', 2000, _descriptor(
            'Torque saturation, 0x6072 [per mille of rated torque]',
            integer_range=(1, 32767)))
        declare('encoder_noise_seed', 0, _descriptor(
            'Seed of the encoder noise generators (motor i uses seed + i)'))
        declare('publish_ground_truth', True, _descriptor(
            'Publish the true motor angles on drive_sim/ground_truth'))
        declare('ground_truth_rate', 50.0, _descriptor(
            'Rate of drive_sim/ground_truth [Hz]', float_range=(0.1, 1000.0)))

    def _config_from_parameters(self) -> DriveSimulatorConfig:
        p = self._param
        node_ids = tuple(p('node_ids'))
        count = len(node_ids)
        per_motor = ('joint_names', 'counts_per_rev', 'gear_ratio', 'direction', 'zero_offset',
                     'rated_torque', 'initial_angles', 'device_files', 'incremental_encoder',
                     'home_switch_angles')
        for name in per_motor:
            if len(p(name)) != count:
                raise ValueError(f'parameter {name} = {list(p(name))} must have {count} entries '
                                 f'(one per node id in {list(node_ids)})')
        if count != 3:
            self.get_logger().warning(f'simulating {count} drives; the joint has 3 motors')
        units = tuple(MotorUnits(int(c), float(g), int(d), float(z)) for c, g, d, z in zip(
            p('counts_per_rev'), p('gear_ratio'), p('direction'), p('zero_offset')))
        self._rated_torque = [float(t) for t in p('rated_torque')]
        model = MotorModelParameters(
            max_velocity=p('model.max_velocity'), max_acceleration=p('model.max_acceleration'),
            lag_time_constant=p('model.lag_time_constant'),
            torque_per_rad=p('model.torque_per_rad'),
            max_torque_permille=p('model.max_torque_permille'))
        return DriveSimulatorConfig(
            node_ids=node_ids, units=units, model=model,
            initial_angles=tuple(float(a) for a in p('initial_angles')),
            device_files=tuple(str(f) for f in p('device_files')),
            incremental_encoder=tuple(bool(b) for b in p('incremental_encoder')),
            home_switch_angles=tuple(float(a) for a in p('home_switch_angles')),
            seed=p('encoder_noise_seed'))

    def _declare_fault_parameters(self, count: int) -> None:
        live = {'read_only': False}
        declare = self.declare_parameter
        declare('fault.blockage', [0] * count, _descriptor(
            'Blockage per motor: 0 none, 1 blocked and reported (EMCY 0x7121, fault), '
            '2 silent (no EMCY, no own following-error fault)', **live))
        declare('fault.blockage_angle', [math.nan] * count, _descriptor(
            'Where each blockage is [rad]; NaN: where the motor is when it is set', **live))
        declare('fault.heartbeat_loss', [False] * count, _descriptor(
            'Per motor: the drive stops sending (heartbeat, TPDO, EMCY, SDO)', **live))
        declare('fault.power_off', [False] * count, _descriptor(
            'Per motor: true cuts the power silently; back to false reboots the drive',
            **live))
        declare('fault.encoder_noise', [0.0] * count, _descriptor(
            'Standard deviation of the reported position per motor [counts]', **live))
        declare('fault.emcy_code', [-1] * count, _descriptor(
            'Each set sends these EMCY codes once, per motor (0..65535; -1: none)', **live))
        declare('fault.power_off_time', 0.5, _descriptor(
            'Off time of the power_cycle_motorN services [s]', float_range=(0.0, 60.0),
            **live))
        declare('fault.sdo_abort_object', [''] * count, _descriptor(
            "Per motor: every SDO access to this object ('0x6060', '0x1018:2'; without a "
            "sub-index: all of them) is aborted with fault.sdo_abort_code; '' none", **live))
        declare('fault.sdo_abort_code', [cp.SDO_ABORT_STORE] * count, _descriptor(
            'Per motor: the abort code of fault.sdo_abort_object (default 0x08000020, data '
            'cannot be transferred or stored)', **live))
        declare('fault.sdo_silent_object', [''] * count, _descriptor(
            "Per motor: SDO requests for this object ('0x6060', '0x1018:2') are never "
            "answered; '*' none is answered at all; '' none", **live))
        declare('fault.identity_vendor_id', [-1] * count, _descriptor(
            'Per motor: vendor id reported in 0x1018 sub 1 instead of the device file\'s '
            '(0..0xFFFFFFFF; -1: the file\'s)', **live))
        declare('fault.identity_product_code', [-1] * count, _descriptor(
            'Per motor: product code reported in 0x1018 sub 2 instead of the device file\'s '
            '(0..0xFFFFFFFF; -1: the file\'s)', **live))
        self._fault_names = ('fault.blockage', 'fault.blockage_angle', 'fault.heartbeat_loss',
                             'fault.power_off', 'fault.encoder_noise', 'fault.emcy_code',
                             'fault.power_off_time', 'fault.sdo_abort_object',
                             'fault.sdo_abort_code', 'fault.sdo_silent_object',
                             'fault.identity_vendor_id', 'fault.identity_product_code')

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            name, value = parameter.name, parameter.value
            if not name.startswith('fault.') or name == 'fault.power_off_time':
                continue
            values = list(value) if value is not None else []
            if len(values) != self._count:
                return SetParametersResult(successful=False, reason=(
                    f'{name} = {values} must have {self._count} entries, one per motor'))
            if name == 'fault.blockage' and any(v not in (0, 1, 2) for v in values):
                return SetParametersResult(successful=False, reason=(
                    f'{name} = {values}: each entry must be 0 (none), 1 (reported) or '
                    '2 (silent)'))
            if name == 'fault.blockage_angle' and any(math.isinf(v) for v in values):
                return SetParametersResult(successful=False, reason=(
                    f'{name} = {values}: each entry must be finite or NaN'))
            if name == 'fault.encoder_noise' and \
                    any(not math.isfinite(v) or v < 0 for v in values):
                return SetParametersResult(successful=False, reason=(
                    f'{name} = {values}: each entry must be finite and >= 0 counts'))
            if name == 'fault.emcy_code' and any(not -1 <= v <= 0xFFFF for v in values):
                return SetParametersResult(successful=False, reason=(
                    f'{name} = {values}: each entry must be -1 or an error code 0..65535'))
            if name in ('fault.sdo_abort_object', 'fault.sdo_silent_object'):
                for v in values:
                    if v == '' or (v == '*' and name == 'fault.sdo_silent_object'):
                        continue
                    try:
                        dd.parse_address(v)
                    except ValueError as error:
                        return SetParametersResult(successful=False, reason=(
                            f'{name}: {error}' + (" ('*' for all, '' for none)"
                                                  if 'silent' in name else " ('' for none)")))
            if name == 'fault.sdo_abort_code' and \
                    any(not 1 <= v <= cp.UINT32_MAX for v in values):
                return SetParametersResult(successful=False, reason=(
                    f'{name} = {values}: each entry must be an abort code 1..0xFFFFFFFF'))
            if name in ('fault.identity_vendor_id', 'fault.identity_product_code') and \
                    any(not -1 <= v <= cp.UINT32_MAX for v in values):
                return SetParametersResult(successful=False, reason=(
                    f'{name} = {values}: each entry must be -1 (the device file\'s) or '
                    '0..0xFFFFFFFF'))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        self._apply_fault_parameters([p for p in parameters if p.name.startswith('fault.')])

    def _apply_fault_parameters(self, parameters: list[Parameter]) -> None:
        names = {p.name for p in parameters}
        logger = self.get_logger()
        if names & {'fault.blockage', 'fault.blockage_angle'}:
            modes = list(self._param('fault.blockage'))
            angles = list(self._param('fault.blockage_angle'))
            for i in range(self._count):
                wanted = (int(modes[i]), float(angles[i]))
                applied = self._applied_blockage[i]
                same_angle = (math.isnan(wanted[1]) and math.isnan(applied[1])) or \
                    wanted[1] == applied[1]
                if wanted[0] == applied[0] and (same_angle or wanted[0] == _FAULT_NONE):
                    continue
                drive = self.simulator.drive(i + 1)
                if wanted[0] == _FAULT_NONE:
                    drive.clear_blockage()
                    logger.info(f'motor {i + 1}: blockage cleared')
                else:
                    angle = None if math.isnan(wanted[1]) else wanted[1]
                    drive.inject_blockage(angle, reported=wanted[0] == _FAULT_REPORTED)
                    logger.info(f'motor {i + 1}: {"reported" if wanted[0] == 1 else "silent"} '
                                f'blockage at {"current angle" if angle is None else angle}')
                self._applied_blockage[i] = wanted
        if 'fault.heartbeat_loss' in names:
            for i, on in enumerate(self._param('fault.heartbeat_loss')):
                self.simulator.drive(i + 1).inject_heartbeat_loss(bool(on))
        if 'fault.power_off' in names:
            for i, off in enumerate(self._param('fault.power_off')):
                if bool(off) == self._applied_power_off[i]:
                    continue
                drive = self.simulator.drive(i + 1)
                if off:
                    drive.power_loss()
                    logger.info(f'motor {i + 1}: power off')
                else:
                    drive.reboot()
                    logger.info(f'motor {i + 1}: power on, rebooted')
                self._applied_power_off[i] = bool(off)
        if 'fault.encoder_noise' in names:
            for i, std in enumerate(self._param('fault.encoder_noise')):
                self.simulator.drive(i + 1).set_encoder_noise(float(std))
        if names & {'fault.sdo_abort_object', 'fault.sdo_abort_code',
                     'fault.sdo_silent_object'}:
            objects = list(self._param('fault.sdo_abort_object'))
            codes = list(self._param('fault.sdo_abort_code'))
            silent = list(self._param('fault.sdo_silent_object'))
            for i in range(self._count):
                wanted_sdo = (objects[i], int(codes[i]), silent[i])
                if wanted_sdo == self._applied_sdo[i]:
                    continue
                self._applied_sdo[i] = wanted_sdo
                drive = self.simulator.drive(i + 1)
                drive.clear_sdo_faults()
                if not objects[i] and not silent[i]:
                    logger.info(f'motor {i + 1}: SDO faults cleared')
                if objects[i]:
                    address = dd.parse_address(objects[i])
                    sub = address.subindex if ':' in objects[i] else None
                    drive.inject_sdo_abort(address.index, sub, int(codes[i]))
                    logger.info(f'motor {i + 1}: SDO access to {objects[i]} aborted with '
                                f'0x{codes[i]:08X} ({dd.describe_sdo_abort(codes[i])})')
                if silent[i] == '*':
                    drive.inject_sdo_silence()
                    logger.info(f'motor {i + 1}: SDO never answered')
                elif silent[i]:
                    address = dd.parse_address(silent[i])
                    sub = address.subindex if ':' in silent[i] else None
                    drive.inject_sdo_silence(address.index, sub)
                    logger.info(f'motor {i + 1}: SDO for {silent[i]} never answered')
        if names & {'fault.identity_vendor_id', 'fault.identity_product_code'}:
            vendors = list(self._param('fault.identity_vendor_id'))
            products = list(self._param('fault.identity_product_code'))
            for i in range(self._count):
                if (vendors[i], products[i]) == self._applied_identity[i]:
                    continue
                self._applied_identity[i] = (vendors[i], products[i])
                drive = self.simulator.drive(i + 1)
                drive.clear_identity_override()
                if vendors[i] < 0 and products[i] < 0:
                    logger.info(f'motor {i + 1}: identity of the device file')
                if vendors[i] >= 0 or products[i] >= 0:
                    drive.override_identity(
                        vendor_id=vendors[i] if vendors[i] >= 0 else None,
                        product_code=products[i] if products[i] >= 0 else None)
                    logger.info(f'motor {i + 1}: identity override vendor id {vendors[i]}, '
                                f'product code {products[i]} (-1: the file\'s)')
        if 'fault.emcy_code' in names:
            for i, code in enumerate(self._param('fault.emcy_code')):
                if code >= 0:
                    self.simulator.drive(i + 1).inject_emcy(int(code))
                    logger.info(f'motor {i + 1}: EMCY 0x{code:04X} '
                                f'({cp.describe_emcy_code(code)}) injected')

    def _make_power_cycle_callback(self, motor: int) -> Callable[[Trigger.Request,
                                                                  Trigger.Response],
                                                                 Trigger.Response]:
        def power_cycle(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            off_time = float(self._param('fault.power_off_time'))
            self.simulator.drive(motor).power_cycle(off_time)
            response.success = True
            response.message = f'motor {motor}: power off, reboot in {off_time:g} s'
            self.get_logger().info(response.message)
            return response
        return power_cycle

    # -- ground truth ------------------------------------------------------------------
    def _publish_ground_truth(self) -> None:
        if self._ground_truth_publisher is None:
            return
        drives = [self.simulator.drive(i + 1) for i in range(self._count)]
        self._ground_truth_publisher.publish(joint_state_message(
            self._param('joint_names'), [d.true_angle for d in drives],
            self.get_clock().now().to_msg(), velocities=[d.true_velocity for d in drives],
            efforts=[d.torque_permille / 1000.0 * rated
                     for d, rated in zip(drives, self._rated_torque)]))

    def destroy_node(self) -> None:
        """Stop the simulator (threads, then bus), then destroy the node."""
        if self.simulator is not None:
            self.simulator.stop()
        super().destroy_node()


def _start_failure(error: Exception, interface: Any, channel: Any) -> str:
    """One line saying why the simulator could not start."""
    if isinstance(error, dd.DeviceFileError):
        return f'drive_sim cannot start: {error}'
    if isinstance(error, (can.CanError, OSError)):
        detail = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
        return (f'drive_sim cannot open CAN interface {interface!r} channel {channel!r}: '
                f'{type(error).__name__}: {detail or "no reason given"} (check can_interface '
                'and can_channel; for socketcan the interface must exist and be up, e.g. '
                'scripts/vcan_up.sh)')
    return f'drive_sim cannot start: {error}'


def _argument_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='drive_sim', allow_abbrev=False,
        description='Three simulated CiA 402 drives on a CAN bus (ROS node '
                    '/canfield/drive_sim). ROS arguments follow --ros-args.')
    parser.add_argument('--write-eds', metavar='FILE',
                        help="write the built-in simulated drive's description as an EDS "
                             'to FILE and exit')
    return parser


def main(args: list[str] | None = None) -> None:
    """Entry point of the ``drive_sim`` executable.

    ``drive_sim --write-eds FILE`` writes the built-in description
    (:func:`~canfield_ros.drive_description.write_eds`) and exits; otherwise the node runs
    with the ROS arguments. A simulator that cannot start (CAN interface, device file,
    parameters) exits with status 1 and one line saying why, without a traceback.
    """
    argv = list(sys.argv[1:] if args is None else args)
    own = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    parser = _argument_parser()
    options, unknown = parser.parse_known_args(own)
    if unknown:
        parser.error(f'unrecognized arguments: {" ".join(unknown)} (ROS arguments go after '
                     '--ros-args)')
    if options.write_eds is not None:
        try:
            dd.write_eds(options.write_eds)
        except OSError as error:
            sys.exit(f'drive_sim: cannot write the EDS to {options.write_eds!r}: '
                     f'{error.strerror or error}')
        return
    try:
        run_node(DriveSimulatorNode, args)
    except DriveSimulatorStartError:
        sys.exit(1)   # the node logged the reason (FATAL); no traceback

if __name__ == '__main__':
    main()
