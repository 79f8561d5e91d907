"""The drive simulator's ROS node (executable ``drive_sim``).

The simulated drives on a bus are
:class:`~canfield_ros.fieldbus.drive_simulator.DriveSimulator` (no ROS).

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
import math
import sys
from collections.abc import Callable
from typing import Any

import can
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.canopen_protocol import MotorUnits
from canfield_ros.fieldbus.drive_model import MotorModelParameters
from canfield_ros.fieldbus.drive_simulator import (DEFAULT_HOME_SWITCH_ANGLE, DriveSimulator, DriveSimulatorConfig,
                                          DriveSimulatorStartError)
from canfield_ros.ros.parameters import parameter_descriptor
from canfield_ros.ros.qos import FEEDBACK_QOS
from canfield_ros.ros.ros_conversions import joint_state_message
from canfield_ros.ros.runner import run_node

__all__ = ['DriveSimulatorNode', 'main']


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
    (:func:`~canfield_ros.fieldbus.drive_description.write_eds`) and exits; otherwise the node runs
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
