"""Drive simulator: three simulated CiA 402 drives on one CAN bus, and its ROS node.

:class:`DriveSimulator` (no ROS) puts :class:`~canfield_ros.drive_model.SimulatedDrive`
objects on a python-can bus: a :class:`~canfield_ros.can_bus.FrameDispatcher` thread
answers SYNC with TPDOs, takes NMT, RPDO1, SDO and the master heartbeat; a tick thread
produces heartbeats and runs the motors and monitors between frames. Use it in the same
process as the nodes (``virtual`` bus) or from tests; fault injection goes through
:meth:`DriveSimulator.drive`, which is thread-safe.

:class:`DriveSimulatorNode` wraps it as the ROS node ``/canfield/drive_sim`` (executable
``drive_sim``) with its parameters, live fault-injection parameters ``fault.*``, the
std_srvs/Trigger services ``power_cycle_motor1..3`` and the ground truth
``drive_sim/ground_truth`` (sensor_msgs/JointState of the true motor angles).

Examples
--------
From the ROS command line, with the simulator running::

    ros2 run canfield_ros drive_sim --ros-args -p can_interface:=udp_multicast
    ros2 param set /canfield/drive_sim fault.blockage "[0, 1, 0]"      # motor 2 blocked
    ros2 param set /canfield/drive_sim fault.heartbeat_loss "[false, false, true]"
    ros2 service call /canfield/drive_sim/power_cycle_motor1 std_srvs/srv/Trigger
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
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from canfield_ros import canopen_protocol as cp
from canfield_ros.runner import run_node
from canfield_ros.qos import FEEDBACK_QOS
from canfield_ros.can_bus import FrameDispatcher, open_bus
from canfield_ros.canopen_protocol import Cia402State, MotorUnits, NmtState
from canfield_ros.drive_model import (DEFAULT_MASTER_NODE_ID, Frame, MotorModelParameters,
                                      SimulatedDrive)

__all__ = ['DriveSimulatorConfig', 'DriveSimulator', 'DriveHandle', 'DriveSimulatorNode',
           'main']

_logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DriveSimulatorConfig:
    """Static configuration of the simulated drives.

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
    master_node_id : int
        Node id of the master heartbeat the drives consume.
    heartbeat_period_ms : int
        Drives' producer heartbeat time (0x1017), ms.
    master_heartbeat_timeout_ms : int
        Drives' consumer heartbeat time (0x1016), ms; 0 disables the monitor.
    following_error_window : float
        0x6065 in θ radians (converted to counts per motor).
    following_error_timeout_ms : int
        0x6066, ms.
    seed : int
        Seed of the encoder noise (motor i uses ``seed + i``).
    """

    node_ids: tuple[int, ...] = (1, 2, 3)
    units: tuple[MotorUnits, ...] = field(
        default_factory=lambda: (MotorUnits(1048576, 100.0, 1, 0.0),) * 3)
    model: MotorModelParameters = field(default_factory=MotorModelParameters)
    initial_angles: tuple[float, ...] = (2.0, 2.0, 2.0)
    master_node_id: int = DEFAULT_MASTER_NODE_ID
    heartbeat_period_ms: int = 100
    master_heartbeat_timeout_ms: int = 1000
    following_error_window: float = 0.1
    following_error_timeout_ms: int = 100
    seed: int = 0

    def __post_init__(self) -> None:
        count = len(self.node_ids)
        if count == 0:
            raise ValueError('node_ids is empty')
        for node in self.node_ids:
            cp.validate_node_id(node)
        if len(set(self.node_ids)) != count:
            raise ValueError(f'node_ids {list(self.node_ids)} contain duplicates')
        if self.master_node_id in self.node_ids:
            raise ValueError(f'master_node_id {self.master_node_id} is also a drive node id')
        if len(self.units) != count:
            raise ValueError(f'{len(self.units)} MotorUnits for {count} node ids')
        if len(self.initial_angles) != count or \
                not all(math.isfinite(a) for a in self.initial_angles):
            raise ValueError(f'initial_angles {list(self.initial_angles)} must be {count} '
                             'finite angles')
        if not (math.isfinite(self.following_error_window) and self.following_error_window > 0):
            raise ValueError(f'following_error_window = {self.following_error_window!r} '
                             'must be > 0 (rad)')

    def make_drives(self, now: float) -> list[SimulatedDrive]:
        """One freshly booted :class:`SimulatedDrive` per node id."""
        drives = []
        for i, (node, units, angle) in enumerate(zip(self.node_ids, self.units,
                                                     self.initial_angles)):
            window = max(1, round(self.following_error_window / units.radians_per_count))
            drives.append(SimulatedDrive(
                node, units, self.model, initial_angle=angle, now=now,
                master_node_id=self.master_node_id,
                heartbeat_period_ms=self.heartbeat_period_ms,
                master_heartbeat_timeout_ms=self.master_heartbeat_timeout_ms,
                following_error_window=min(window, cp.UINT32_MAX - 1),
                following_error_timeout_ms=self.following_error_timeout_ms,
                seed=self.seed + i))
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
        return self._simulator._drives[self._index].node_id

    def _call(self, action: Callable[[SimulatedDrive, float], Any]) -> Any:
        return self._simulator._with_drive(self._index, action)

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
        self._call(lambda d, now: self._simulator._send(d.reboot(now)))

    def power_cycle(self, off_time: float = 0.5) -> None:
        """Power loss now, reboot after ``off_time`` seconds (in a timer thread)."""
        if not (math.isfinite(off_time) and off_time >= 0):
            raise ValueError(f'off_time = {off_time!r} must be >= 0 (s)')
        self.power_loss()
        self._simulator._schedule(off_time, self.reboot)

    def inject_emcy(self, code: int, fault: bool = False) -> None:
        """Send EMCY ``code``; with ``fault`` the drive also faults."""
        self._call(lambda d, now: d.inject_emcy(code, fault=fault, now=now))

    def set_encoder_noise(self, std_counts: float, seed: int | None = None) -> None:
        """Gaussian noise of ``std_counts`` counts on the reported position."""
        self._call(lambda d, now: d.set_encoder_noise(std_counts, seed))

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

    def object_value(self, index: int, subindex: int = 0) -> int:
        """Value of an object of the drive's object dictionary."""
        return self._call(lambda d, now: d.object_value(index, subindex))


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
            raise ValueError(f'tick_period = {tick_period!r} must be in (0, 0.1] s')
        self.config = config if config is not None else DriveSimulatorConfig()
        self._bus = bus
        self._owns_bus = bus is None
        self._bus_args = (interface, channel, bitrate)
        self._tick_period = tick_period
        self._clock = clock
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
        dispatcher.add_handler(cp.heartbeat_cob_id(self.config.master_node_id),
                               self._on_broadcast_frame)
        for index, node in enumerate(self.config.node_ids):
            handler = self._make_node_handler(index)
            dispatcher.add_handler(cp.rpdo1_cob_id(node), handler)
            dispatcher.add_handler(cp.sdo_rx_cob_id(node), handler)
        with self._lock:
            now = self._clock()
            frames = [drive.bootup_frame() for drive in self._drives]
            for drive in self._drives:
                drive.update(now)
            self._send(frames)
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
            raise ValueError(f'motor {motor!r} is not in 1..{count}')
        return DriveHandle(self, motor - 1)

    def frame_counts(self) -> dict[str, int]:
        """Received-frame counts of the dispatcher (see FrameDispatcher.counts)."""
        return self._dispatcher.counts() if self._dispatcher is not None else {}

    def _with_drive(self, index: int, action: Callable[[SimulatedDrive, float], Any]) -> Any:
        with self._lock:
            now = self._clock()
            drive = self._drives[index]
            result = action(drive, now)
            self._send(drive.poll(now))
            return result

    def _schedule(self, delay: float, action: Callable[[], None]) -> None:
        if self._stopping.is_set():
            return
        timer = threading.Timer(delay, action)
        timer.daemon = True
        self._timers = [t for t in self._timers if t.is_alive()] + [timer]
        timer.start()

    # -- threads -----------------------------------------------------------------------
    def _on_sync_frame(self, msg: can.Message) -> None:
        with self._lock:
            now = self._clock()
            frames: list[Frame] = []
            for drive in self._drives:
                frames.extend(drive.on_sync(now))
            self._send(frames)

    def _on_broadcast_frame(self, msg: can.Message) -> None:
        with self._lock:
            now = self._clock()
            frames: list[Frame] = []
            for drive in self._drives:
                frames.extend(drive.on_frame(msg.arbitration_id, msg.data, now))
            self._send(frames)

    def _make_node_handler(self, index: int) -> Callable[[can.Message], None]:
        def handle(msg: can.Message) -> None:
            with self._lock:
                drive = self._drives[index]
                self._send(drive.on_frame(msg.arbitration_id, msg.data, self._clock()))
        return handle

    def _tick_loop(self) -> None:
        period = self._tick_period
        next_tick = self._clock()
        while not self._stopping.is_set():
            with self._lock:
                now = self._clock()
                frames: list[Frame] = []
                for drive in self._drives:
                    frames.extend(drive.poll(now))
                self._send(frames)
            next_tick += period
            delay = next_tick - self._clock()
            if delay < 0:
                next_tick = self._clock()
                delay = 0.0
            self._stopping.wait(delay)

    def _send(self, frames: Sequence[Frame]) -> None:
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
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if integer_range is not None:
        descriptor.integer_range = [IntegerRange(from_value=integer_range[0],
                                                 to_value=integer_range[1], step=1)]
    if float_range is not None:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float_range[0], to_value=float_range[1], step=0.0)]
    return descriptor


class DriveSimulatorNode(Node):
    """ROS node ``drive_sim``: the drive simulator with live fault injection.

    Parameters (defaults equal config/drives.yaml and config/drive_sim.yaml)
    ----------------------------------------------------------------------
    Read-only: ``can_interface``, ``can_channel``, ``can_bitrate``, ``node_ids``,
    ``joint_names``, ``counts_per_rev``, ``gear_ratio``, ``direction``, ``zero_offset``,
    ``rated_torque``, ``master_node_id``, ``heartbeat_period_ms``,
    ``master_heartbeat_timeout_ms``, ``following_error_window`` (rad),
    ``following_error_timeout_ms``, ``initial_angles`` (rad), ``model.max_velocity``
    (rad/s), ``model.max_acceleration`` (rad/s²), ``model.lag_time_constant`` (s),
    ``model.torque_per_rad``, ``model.max_torque_permille``, ``encoder_noise_seed``,
    ``publish_ground_truth``, ``ground_truth_rate`` (Hz).

    Live, one entry per motor: ``fault.blockage`` (0 none, 1 reported, 2 silent),
    ``fault.blockage_angle`` (rad, NaN = where the motor is), ``fault.heartbeat_loss``,
    ``fault.power_off`` (true: power lost; back to false: reboot), ``fault.encoder_noise``
    (counts), ``fault.emcy_code`` (each set sends the codes ≥ 0 once); and
    ``fault.power_off_time`` (s) for the ``power_cycle_motorN`` services.
    """

    def __init__(self, *, node_name: str = 'drive_sim', namespace: str = '/canfield',
                 bus: can.BusABC | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, namespace=namespace, **kwargs)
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
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.simulator.start()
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
        declare('master_node_id', DEFAULT_MASTER_NODE_ID, _descriptor(
            'Node id of the master heartbeat the drives consume', integer_range=(1, 127)))
        declare('heartbeat_period_ms', 100, _descriptor(
            'Producer heartbeat time of the drives, 0x1017 [ms]', integer_range=(0, 65535)))
        declare('master_heartbeat_timeout_ms', 1000, _descriptor(
            'Consumer heartbeat time of the drives, 0x1016 [ms]; 0 = not monitored',
            integer_range=(0, 65535)))
        declare('following_error_window', 0.1, _descriptor(
            'Following error window of the drives, 0x6065 [rad]', float_range=(1e-6, 100.0)))
        declare('following_error_timeout_ms', 100, _descriptor(
            'Following error time-out of the drives, 0x6066 [ms]', integer_range=(0, 65535)))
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
                     'rated_torque', 'initial_angles')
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
            master_node_id=p('master_node_id'), heartbeat_period_ms=p('heartbeat_period_ms'),
            master_heartbeat_timeout_ms=p('master_heartbeat_timeout_ms'),
            following_error_window=p('following_error_window'),
            following_error_timeout_ms=p('following_error_timeout_ms'),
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
        self._fault_names = ('fault.blockage', 'fault.blockage_angle', 'fault.heartbeat_loss',
                             'fault.power_off', 'fault.encoder_noise', 'fault.emcy_code',
                             'fault.power_off_time')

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
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(self._param('joint_names'))
        for i in range(self._count):
            drive = self.simulator.drive(i + 1)
            msg.position.append(drive.true_angle)
            msg.velocity.append(drive.true_velocity)
            msg.effort.append(drive.torque_permille / 1000.0 * self._rated_torque[i])
        self._ground_truth_publisher.publish(msg)

    def destroy_node(self) -> None:
        """Stop the simulator (threads, then bus), then destroy the node."""
        self.simulator.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of the ``drive_sim`` executable."""
    run_node(DriveSimulatorNode, args)

if __name__ == '__main__':
    main()
