"""Controller node: pointing commands in any scheme -> coordinated base-angle trajectories.

A thin ROS adapter around :mod:`canfield_ros.core.motion_planner` (validation and planning)
and :mod:`canfield_ros.ros.ros_conversions` (message layouts). Relative names, default
namespace ``/canfield``.

Subscribed
----------
``command/base_angles`` (sensor_msgs/JointState)
    ``position`` = [theta1, theta2, theta3] rad; ``name`` empty or exactly those names.
``command/tpp`` (sensor_msgs/JointState)
    [theta, p, phi] (rad, m, rad) relative to the reference arm (the stuck arm in
    degraded mode); names ``theta, p, phi``.
``command/pointing`` (sensor_msgs/JointState)
    [tilt, azimuth, plunge] (rad, rad, m); names ``tilt, azimuth, plunge``.
``command/direction`` (geometry_msgs/Vector3Stamped)
    A direction in the base frame (any non-zero length; ``frame_id`` the base frame or
    empty). With a zero ``header.stamp``: executed as a constant-plunge slew at the current
    plunge. With a non-zero stamp: a sample of a moving target at that time; the target
    moves on the great circle through the last samples and is tracked at the current
    plunge (see ``command/track``).
``command/track`` (trajectory_msgs/JointTrajectory)
    A moving target: ``joint_names`` ``[tilt, azimuth, plunge]`` in any order, points with
    ``positions`` and ``time_from_start`` (strictly increasing, at most
    :data:`~canfield_ros.core.tracking.MAX_TRACK_POINTS` over
    :data:`~canfield_ros.core.tracking.MAX_TRACK_DURATION`), ``header.stamp`` the time of
    ``time_from_start`` 0 (zero: now). Followed continuously with feed-forward rates
    (:mod:`canfield_ros.core.tracking`): between points on great circles, past the last one
    for ``track_extrapolation`` s; each new trajectory replaces the previous one without
    stopping. Unreachable or too fast targets are followed as closely as the limits allow,
    and ``status`` says so; in degraded mode the nearest reachable direction is tracked.
``joint_states`` (sensor_msgs/JointState, sensor data)
    Measured base angles theta1..3 from the CAN bridge.
``/diagnostics`` (diagnostic_msgs/DiagnosticArray, best effort)
    The CAN bridge's drive statuses (``<bridge>: motor<i>``, key ``CiA 402 state``): while
    the controller is enabled, a drive (of a motor that is not stuck) reported out of
    OPERATION ENABLED makes it stop and hold; after ``DRIVE_ENABLE_GRACE`` commands are
    refused, naming the drive, until it is reported enabled again.
``fault`` (diagnostic_msgs/DiagnosticStatus, transient local)
    From the fault monitor: level ERROR with ``motor``, ``stuck_angle`` (rad) and
    ``cause`` enters degraded mode; level OK leaves it. ``faulted_motors`` (a drive fault,
    not a stuck motor: reboot, FAULT, lost heartbeat...) stops and holds the joint and
    refuses commands until the monitor clears it (mode ``fault``).

Published
---------
``joint_trajectory`` (trajectory_msgs/JointTrajectory, reliable, depth 10)
    The planned motion of theta1..3; ``header.stamp`` is the time of ``time_from_start``
    = 0, where the first point equals the current setpoint.
``state/pose`` (geometry_msgs/PoseStamped), ``state/pointing``, ``state/tpp``
    (sensor_msgs/JointState), sensor data: the measured pose through the forward
    kinematics (``state/tpp`` is NaN where phi is undefined).
``state/tracking`` (sensor_msgs/JointState, sensor data, while tracking)
    ``name`` :data:`TRACKING_STATE_NAMES`: the target, the commanded (projected) and the
    measured ``(tilt, azimuth, plunge)``, ``pointing_error`` (target to measured, rad),
    ``tracking_error`` (commanded to measured, rad), ``reachable`` and ``within_limits``
    (1 or 0), at ``state_rate``.
``status`` (diagnostic_msgs/DiagnosticStatus, transient local)
    Mode, last command, accepted or rejected with the reason, reach margin, condition
    number, pointing error in degraded mode, and ``command_latency_ms``: the command's
    reception by the middleware to its trajectory published.
``markers`` (visualization_msgs/MarkerArray)
    Plates, links, joints and the pointing arrow for RViz.

Services (std_srvs/Trigger): ``enable``, ``disable``, ``stop``, ``home``.
"""

from __future__ import annotations

import collections
import math
import re
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from numpy.typing import NDArray
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from canfield_ros.ros.runner import run_node
from canfield_ros.ros.parameters import GEOMETRY_PARAMETERS, parameter_descriptor
from canfield_ros.core.validation import show
from canfield_ros.ros.qos import (
    COMMAND_QOS,
    FEEDBACK_QOS,
    LATCHED_QOS,
    MARKER_QOS,
    TRAJECTORY_QOS,
)
from canfield_ros.core.kinematics import (
    Geometry,
    Limits,
    base_angles_from_pointing,
    forward_kinematics,
    tilt_azimuth_from_direction,
    tpp_from_base_angles,
)
from canfield_ros.core.motion_planner import (
    JOINT_NAMES,
    MAX_JOINT_ACCELERATION,
    MAX_JOINT_VELOCITY,
    MAX_PLAN_POINTS,
    POINTING_NAMES,
    TPP_NAMES,
    CommandRejected,
    MotionPlanner,
    MotionState,
    Plan,
    PlannerSettings,
    Trajectory,
)
from canfield_ros.core.tracking import (
    MAX_EXTRAPOLATION,
    MAX_TRACK_POINTS,
    Tracker,
    TrackingStatus,
    make_target_track,
    pointing_error,
)
from canfield_ros.ros.ros_conversions import (
    diagnostic_status,
    direction_from_vector3_stamped,
    joint_state_message,
    joint_trajectory_message,
    points_from_joint_trajectory,
    mechanism_markers,
    pose_stamped_message,
    received_time_ns,
    seconds_from_time,
    summarize_text,
    summarize_values,
    values_from_joint_state,
)

__all__ = [
    "DEFAULT_PARAMETERS",
    "DRIVE_ENABLE_GRACE",
    "ControllerNode",
    "settings_from_parameters",
    "main",
]

#: How long a drive may be reported out of OPERATION ENABLED while the controller is
#: enabled before commands are refused (s): longer than the bridge's report of an enable
#: takes to arrive, short against a user's next command.
DRIVE_ENABLE_GRACE = 0.5

#: Name of a drive status of the CAN bridge on /diagnostics (``<bridge>: motor<i>``).
_DRIVE_STATUS_NAME = re.compile(r": motor([1-3])$")

#: Stamped command/direction samples kept to build the moving target from (the newest
#: few: the target moves on the great circle through the last two).
_DIRECTION_SAMPLES = 3
#: A stamped direction sample more than this after the previous one (s) starts a new target.
_DIRECTION_SAMPLE_GAP = 1.0

#: A target trajectory may start at most this long after it is received (s): the joint
#: points at its first point and waits until then.
_LONGEST_TRACK_WAIT = 60.0

#: Names of ``state/tracking`` (sensor_msgs/JointState ``position``): the target, what is
#: commanded (the target or its projection), the measured pointing, the angle between the
#: target and the measured direction, between the commanded and the measured one, and
#: flags (1.0 / 0.0).
TRACKING_STATE_NAMES: tuple[str, ...] = (
    "target_tilt", "target_azimuth", "target_plunge",
    "tracked_tilt", "tracked_azimuth", "tracked_plunge",
    "measured_tilt", "measured_azimuth", "measured_plunge",
    "pointing_error", "tracking_error", "reachable", "within_limits")

#: Parameter defaults; equal to config/geometry.yaml and config/controller.yaml.
DEFAULT_PARAMETERS: dict[str, Any] = {
    **GEOMETRY_PARAMETERS,
    "max_tilt": 1.2,
    "min_reach_margin": 0.05,
    "max_condition_number": 20.0,
    "max_velocity": [2.0, 2.0, 2.0],
    "max_acceleration": [10.0, 10.0, 10.0],
    "max_slew_rate": 1.0,
    "reference_arm": 1,
    "base_frame_id": "canfield_base",
    "home_pointing": [0.0, 0.0, 0.09],
    "trajectory_point_period": 0.02,
    "joint_state_timeout": 0.5,
    "max_tracking_error": 0.2,
    "state_rate": 50.0,
    "marker_rate": 10.0,
    "stuck_angle_tolerance": 0.02,
    "track_extrapolation": 0.5,
    "track_horizon": 0.5,
    "track_update_period": 0.1,
}


_DESCRIPTORS: dict[str, ParameterDescriptor] = {
    "geometry.b": parameter_descriptor(
        "distance between two hinges of the same plate [m]",
        float_range=(1e-4, 10.0),
        read_only=True),
    "geometry.l": parameter_descriptor(
        "length of each of the two links of an arm [m]",
        float_range=(1e-4, 10.0),
        read_only=True),
    "motor_limits.lower": parameter_descriptor(
        "base-angle lower limit per motor theta1..3 [rad]",
        constraints="3 values, 0 <= lower < upper <= 2*pi"),
    "motor_limits.upper": parameter_descriptor(
        "base-angle upper limit per motor theta1..3 [rad]",
        constraints="3 values, 0 <= lower < upper <= 2*pi"),
    "plunge_limits.lower": parameter_descriptor(
        "lowest plunge p [m]",
        float_range=(1e-6, 10.0),
        constraints="0 < lower < upper <= geometry.l"),
    "plunge_limits.upper": parameter_descriptor(
        "highest plunge p [m]",
        float_range=(1e-6, 10.0),
        constraints="0 < lower < upper <= geometry.l"),
    "max_tilt": parameter_descriptor("largest tilt accepted [rad]", float_range=(0.01, 3.1)),
    "min_reach_margin": parameter_descriptor(
        "smallest per-arm reach margin (distance from full reach) accepted along a motion [rad]",
        float_range=(0.0, 1.5)),
    "max_condition_number": parameter_descriptor(
        "largest condition number of the pointing Jacobian accepted along a motion",
        float_range=(1.0, 1e6)),
    "max_velocity": parameter_descriptor(
        "per-motor velocity limit theta1..3 [rad/s]; at most the CAN bridge's max_velocity "
        "(it refuses faster trajectory points)",
        constraints=f"3 values in (0, {MAX_JOINT_VELOCITY:g}]; the longest motion within "
                    f"MAX_PLAN_POINTS = {MAX_PLAN_POINTS} points of trajectory_point_period"),
    "max_acceleration": parameter_descriptor(
        "per-motor acceleration limit theta1..3 [rad/s^2]",
        constraints=f"3 values in (0, {MAX_JOINT_ACCELERATION:g}]; the longest motion within "
                    f"MAX_PLAN_POINTS = {MAX_PLAN_POINTS} points"),
    "max_slew_rate": parameter_descriptor(
        "largest angular speed of the pointing direction [rad/s]",
        float_range=(1e-3, 100.0)),
    "reference_arm": parameter_descriptor(
        "reference arm k of the (theta, p, phi) scheme",
        integer_range=(1, 3)),
    "base_frame_id": parameter_descriptor(
        "frame id of the base frame (commands, pose, markers)",
        constraints="non-empty"),
    "home_pointing": parameter_descriptor(
        "pose of the home service: [tilt rad, azimuth rad, plunge m]",
        constraints="3 values, reachable"),
    "trajectory_point_period": parameter_descriptor(
        "time between published trajectory points [s]",
        float_range=(0.001, 0.5)),
    "joint_state_timeout": parameter_descriptor(
        "commands are refused when joint_states is older than this [s]",
        float_range=(0.01, 60.0)),
    "max_tracking_error": parameter_descriptor(
        "above this |setpoint - measured| [rad] a new motion starts from the measured position",
        float_range=(1e-4, 6.3)),
    "state_rate": parameter_descriptor(
        "largest rate of state/pose, state/pointing, state/tpp [Hz]",
        float_range=(0.1, 1000.0)),
    "marker_rate": parameter_descriptor("rate of the RViz markers [Hz], 0 = off", float_range=(0.0, 100.0)),
    "stuck_angle_tolerance": parameter_descriptor(
        "degraded mode: largest difference between a commanded and the stuck angle [rad]",
        float_range=(0.0, 1.0)),
    "track_extrapolation": parameter_descriptor(
        "tracking: how long a target goes on along its last great circle past its last point [s]",
        float_range=(0.0, MAX_EXTRAPOLATION)),
    "track_horizon": parameter_descriptor(
        "tracking: how far ahead each published base-angle trajectory reaches [s]",
        float_range=(0.05, 10.0), constraints=">= 2 track_update_period"),
    "track_update_period": parameter_descriptor(
        "tracking: period of the published base-angle trajectories [s]",
        float_range=(0.01, 1.0), read_only=True),
}


@dataclass(frozen=True)
class _Measured:
    position: NDArray[np.float64]
    received: float  # time.monotonic() at reception


def _settings_from(values: dict[str, Any]) -> PlannerSettings:
    """Planner settings from parameter values; ValueError naming a bad one."""
    geometry = Geometry(values["geometry.b"], values["geometry.l"])
    limits = Limits(
        tuple(values["motor_limits.lower"]), tuple(values["motor_limits.upper"]),
        values["plunge_limits.lower"], values["plunge_limits.upper"],
    )
    return PlannerSettings(
        geometry=geometry,
        limits=limits,
        max_velocity=np.asarray(values["max_velocity"], dtype=float),
        max_acceleration=np.asarray(values["max_acceleration"], dtype=float),
        max_slew_rate=values["max_slew_rate"],
        max_tilt=values["max_tilt"],
        min_reach_margin=values["min_reach_margin"],
        max_condition_number=values["max_condition_number"],
        reference_arm=values["reference_arm"],
        point_period=values["trajectory_point_period"],
        stuck_angle_tolerance=values["stuck_angle_tolerance"],
    )


def settings_from_parameters(values: dict[str, Any]) -> PlannerSettings:
    """Check the controller's parameter values against each other: the planner settings.

    Parameters
    ----------
    values : dict
        Every parameter of :data:`DEFAULT_PARAMETERS`, by name.

    Returns
    -------
    PlannerSettings

    Raises
    ------
    ValueError
        Naming the first value that breaks a rule (e.g. an unreachable ``home_pointing``).
    """
    settings = _settings_from(values)
    if not str(values["base_frame_id"]).strip():
        raise ValueError("base_frame_id must be non-empty")
    home = np.asarray(values["home_pointing"], dtype=float)
    if home.shape != (3,) or not np.all(np.isfinite(home)):
        raise ValueError("home_pointing must be 3 finite numbers [tilt, azimuth, plunge], "
                         f"got {show(values['home_pointing'])}")
    if not 0.0 <= home[0] <= settings.max_tilt:
        raise ValueError(f"home_pointing tilt {show(float(home[0]))} rad must lie in "
                         f"[0, max_tilt={show(settings.max_tilt)}]")
    ik = base_angles_from_pointing(settings.geometry, home, limits=settings.limits)
    if not bool(ik.reachable):
        raise ValueError(f"home_pointing {show(home.tolist())} is unreachable: {ik.reason()}")
    if float(values["track_horizon"]) < 2.0 * float(values["track_update_period"]):
        raise ValueError(f"track_horizon {float(values['track_horizon']):g} s must be at least twice "
                         f"track_update_period {float(values['track_update_period']):g} s, or the bridge "
                         "runs out of trajectory between two updates")
    return settings


class ControllerNode(Node):
    """The controller (see the module docstring for its interface).

    Parameters
    ----------
    node_name : str
        Default ``controller``.
    **kwargs
        Passed to :class:`rclpy.node.Node` (``namespace``, ``context``,
        ``parameter_overrides``, ...).

    Raises
    ------
    ValueError
        When the parameters given at start-up are inconsistent (e.g. unreachable home).
    """

    def __init__(self, node_name: str = "controller", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        for name, default in DEFAULT_PARAMETERS.items():
            self.declare_parameter(name, default, _DESCRIPTORS[name])
        self._values = {name: self.get_parameter(name).value for name in DEFAULT_PARAMETERS}
        self._planner = MotionPlanner(settings_from_parameters(self._values))
        self._pending_settings: PlannerSettings | None = None
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._enabled = False
        self._plan: Plan | None = None
        self._measured: _Measured | None = None
        self._last_state_publish = -math.inf
        self._last_marker_publish = -math.inf
        # Drive faults from the fault monitor (motor -> description): hold while any.
        self._drive_faults: dict[int, str] = {}
        # Motor -> (CiA 402 state reported by the bridge, time.monotonic() since when it is
        # not OPERATION_ENABLED or None).
        self._drive_states: dict[int, tuple[str, float | None]] = {}
        self._enabled_at = -math.inf
        # Tracking a moving target (command/track, or stamped command/direction samples).
        self._tracker: Tracker | None = None
        self._last_unreachable = False
        self._tracking_scheme = ""
        self._direction_samples: collections.deque[tuple[float, NDArray[np.float64]]] = collections.deque(
            maxlen=_DIRECTION_SAMPLES)
        self._last_status: dict[str, Any] = {"last_command": "none", "result": "none", "reason": ""}

        self._trajectory_pub = self.create_publisher(JointTrajectory, "joint_trajectory", TRAJECTORY_QOS)
        self._pose_pub = self.create_publisher(PoseStamped, "state/pose", FEEDBACK_QOS)
        self._pointing_pub = self.create_publisher(JointState, "state/pointing", FEEDBACK_QOS)
        self._tpp_pub = self.create_publisher(JointState, "state/tpp", FEEDBACK_QOS)
        self._status_pub = self.create_publisher(DiagnosticStatus, "status", LATCHED_QOS)
        self._marker_pub = self.create_publisher(MarkerArray, "markers", MARKER_QOS)
        self._tracking_pub = self.create_publisher(JointState, "state/tracking", FEEDBACK_QOS)

        self.create_subscription(JointState, "command/base_angles", self._on_base_angles, COMMAND_QOS)
        self.create_subscription(JointState, "command/tpp", self._on_tpp, COMMAND_QOS)
        self.create_subscription(JointState, "command/pointing", self._on_pointing, COMMAND_QOS)
        self.create_subscription(Vector3Stamped, "command/direction", self._on_direction, COMMAND_QOS)
        self.create_subscription(JointTrajectory, "command/track", self._on_track, COMMAND_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_states, FEEDBACK_QOS)
        self.create_subscription(DiagnosticStatus, "fault", self._on_fault, LATCHED_QOS)
        # Best effort on purpose: a reliable reader that dies (SIGKILL) can block the bridge's
        # reliable /diagnostics writer, and with it the bridge's SYNC thread (seen: 1 s, every
        # drive faulted). The bridge republishes its drive statuses every diagnostics_period.
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, FEEDBACK_QOS)

        self.create_service(Trigger, "enable", self._on_enable)
        self.create_service(Trigger, "disable", self._on_disable)
        self.create_service(Trigger, "stop", self._on_stop)
        self.create_service(Trigger, "home", self._on_home)
        self.create_timer(self._values["track_update_period"], self._on_track_timer)
        self._publish_status(DiagnosticStatus.OK, "disabled: call the enable service to accept commands")
        self.get_logger().info("controller ready (disabled until the enable service is called)")

    # ------------------------------------------------------------------ properties
    @property
    def planner(self) -> MotionPlanner:
        """The motion planner (degraded mode: ``planner.set_stuck_motor``)."""
        return self._planner

    @property
    def measured_position(self) -> NDArray[np.float64] | None:
        """The latest measured base angles from ``joint_states`` (rad, a copy), or None
        before the first one."""
        measured = self._measured
        return None if measured is None else measured.position.copy()

    @property
    def enabled(self) -> bool:
        """Whether commands are accepted."""
        return self._enabled

    @property
    def mode(self) -> str:
        """``disabled``, ``fault`` (a drive fault: holding), ``fixed`` (two motors stuck),
        ``degraded``, ``tracking`` (following a moving target), ``moving`` or ``idle``."""
        if not self._enabled:
            return "disabled"
        if self._drive_faults:
            return "fault"
        stuck = self._planner.stuck_motors
        if len(stuck) >= 2:
            return "fixed"
        if stuck:
            return "degraded"
        if self._tracker is not None:
            return "tracking"
        if self._plan is not None and self._now() < self._plan.trajectory.end_time:
            return "moving"
        return "idle"

    # ------------------------------------------------------------------ parameters
    def _validate_parameters(self, parameters: Sequence[Parameter]) -> SetParametersResult:
        values = dict(self._values)
        for parameter in parameters:
            if parameter.name in values:
                values[parameter.name] = parameter.value
        try:
            self._pending_settings = settings_from_parameters(values)
        except (ValueError, TypeError) as error:
            self._pending_settings = None
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: Sequence[Parameter]) -> None:
        for parameter in parameters:
            if parameter.name in self._values:
                self._values[parameter.name] = parameter.value
        if self._pending_settings is not None:
            self._planner.settings = self._pending_settings
        self.get_logger().info(
            "parameters changed: " + ", ".join(f"{p.name}={show(p.value)}" for p in parameters))

    # ------------------------------------------------------------------ helpers
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _start_state(self, now: float) -> MotionState:
        """The current setpoint: the plan in progress at ``now``, else the measured position."""
        measured = self._measured
        if measured is None:
            raise CommandRejected("no joint_states received: the measured position is unknown")
        age = time.monotonic() - measured.received
        if age > self._values["joint_state_timeout"]:
            raise CommandRejected(
                f"joint_states is stale: last message {age:.2f} s ago "
                f"(joint_state_timeout {self._values['joint_state_timeout']:g} s)")
        if self._tracker is not None or self._plan is not None:
            state = (self._tracker.state_at(now) if self._tracker is not None
                     else self._plan.trajectory.state_at(now))
            error = float(np.max(np.abs(state.position - measured.position)))
            if error <= self._values["max_tracking_error"]:
                return state
            self.get_logger().warning(
                f"setpoint and measured position differ by {error:.3f} rad (max_tracking_error "
                f"{self._values['max_tracking_error']:g} rad): planning from the measured position",
                throttle_duration_sec=1.0)
        return MotionState(measured.position.copy())

    def _publish_trajectory(self, trajectory: Trajectory) -> None:
        self._trajectory_pub.publish(joint_trajectory_message(
            trajectory.start_time, trajectory.times, trajectory.positions, trajectory.velocities,
            trajectory.accelerations, JOINT_NAMES, self._values["base_frame_id"]))

    def _publish_plan(self, plan: Plan) -> None:
        self._publish_trajectory(plan.trajectory)
        self._plan = plan
        self._tracker = None  # a slew or a stop ends tracking

    def _publish_status(self, level: bytes, message: str, **extra: Any) -> None:
        values: dict[str, Any] = {"mode": self.mode, **self._last_status, **extra}
        stuck = self._planner.stuck_motors
        if stuck:
            values["stuck_motors"] = ", ".join(f"{m}@{a:.4f}" for m, a in sorted(stuck.items()))
        self._status_pub.publish(diagnostic_status(
            f"{self.get_name()}", level[0] if isinstance(level, bytes) else int(level), message, values,
            hardware_id="canfield"))

    def _reject(self, scheme: str, command: str, reason: str) -> None:
        self._last_status = {"last_command": f"{scheme} {command}", "result": "rejected", "reason": reason}
        self._publish_status(DiagnosticStatus.WARN, f"rejected {scheme}: {reason}")
        self.get_logger().warning(f"rejected {scheme} {command}: {reason}", throttle_duration_sec=1.0)

    def _refusal(self) -> str:
        """Why no command is accepted now, or ``""``."""
        if not self._enabled:
            return "controller disabled: call the enable service first"
        if self._drive_faults:
            described = "; ".join(f"motor {m}: {text}" for m, text in sorted(self._drive_faults.items()))
            return (f"holding on a drive fault ({described}): recover the drive "
                    "(the bridge's recover service) first")
        not_enabled = self._drives_not_enabled()
        if not_enabled:
            described = ", ".join(f"motor {m} ({state}, {age:.2f} s)"
                                  for m, (state, age) in sorted(not_enabled.items()))
            return (f"drives not OPERATION ENABLED: {described}; enable them "
                    "(the bridge's enable or recover service) first")
        return ""

    def _execute(self, scheme: str, command: str, plan_with: Callable[[MotionState, float], Plan],
                 received_ns: int | None = None) -> Plan | None:
        """Plan from the current setpoint and publish; reject with the reason otherwise.

        ``received_ns`` is the command's reception time (system clock, ns, from the
        middleware's message info); ``status`` reports received -> trajectory published as
        ``command_latency_ms``.
        """
        refusal = self._refusal()
        if refusal:
            self._reject(scheme, command, refusal)
            return None
        now = self._now()
        try:
            plan = plan_with(self._start_state(now), now)
        except ValueError as error:  # CommandRejected, or a ValueError from the core
            self._reject(scheme, command, str(error))
            return None
        self._publish_plan(plan)
        latency_ms = (time.time_ns() - received_ns) * 1e-6 if received_ns else math.nan
        self._last_status = {
            "last_command": f"{scheme} {command}",
            "result": "accepted",
            "reason": plan.note,
        }
        level = DiagnosticStatus.WARN if plan.pointing_error > 0.0 else DiagnosticStatus.OK
        self._publish_status(
            level,
            f"accepted {scheme}: {plan.trajectory.duration:.3f} s" + (f"; {plan.note}" if plan.note else ""),
            reach_margin=plan.reach_margin,
            condition_number=plan.condition_number,
            duration=plan.trajectory.duration,
            target_base_angles=plan.target_base_angles,
            target_pointing=plan.target_pointing,
            pointing_error=plan.pointing_error,
            replacement=plan.replacement,
            command_latency_ms=latency_ms,
        )
        return plan

    # ------------------------------------------------------------------ commands
    def _on_joint_state_command(self, scheme: str, names: Sequence[str], message: JointState,
                                info: Mapping[str, Any] | None,
                                plan: Callable[[MotionState, Any, float], Plan]) -> None:
        try:
            values = values_from_joint_state(message, names)
        except ValueError as error:
            self._reject(scheme, f"{summarize_values(message.name)} {summarize_values(message.position)}",
                         str(error))
            return
        self._execute(scheme, _fmt(values), lambda start, now: plan(start, values, now), received_time_ns(info))

    # Two-argument callbacks: rclpy passes the message info (reception time) as well.
    def _on_base_angles(self, message: JointState, info: Mapping[str, Any] | None) -> None:
        self._on_joint_state_command("base_angles", JOINT_NAMES, message, info, self._planner.plan_base_angles)

    def _on_tpp(self, message: JointState, info: Mapping[str, Any] | None) -> None:
        self._on_joint_state_command("tpp", TPP_NAMES, message, info, self._planner.plan_tpp)

    def _on_pointing(self, message: JointState, info: Mapping[str, Any] | None) -> None:
        self._on_joint_state_command("pointing", POINTING_NAMES, message, info, self._planner.plan_pointing)

    def _on_direction(self, message: Vector3Stamped, info: Mapping[str, Any] | None) -> None:
        try:
            vector = direction_from_vector3_stamped(message, self._values["base_frame_id"])
        except ValueError as error:
            v = message.vector
            self._reject("direction", f"[{v.x}, {v.y}, {v.z}] in {summarize_text(message.header.frame_id)}",
                         str(error))
            return
        stamp = message.header.stamp
        if stamp.sec != 0 or stamp.nanosec != 0:
            self._on_direction_sample(stamp.sec + 1e-9 * stamp.nanosec, vector, received_time_ns(info))
            return
        self._direction_samples.clear()
        self._execute("direction", _fmt(vector),
                      lambda start, now: self._planner.plan_direction(start, vector, now), received_time_ns(info))

    def _on_direction_sample(self, stamp: float, vector: NDArray[np.float64], received_ns: int | None) -> None:
        """A stamped direction: a sample of a moving target, tracked at the current plunge."""
        samples = self._direction_samples
        if samples and stamp <= samples[-1][0]:
            self._reject("direction", f"{_fmt(vector)} at {stamp:.6f} s",
                         f"stamped direction samples must be in time order: {stamp:.6f} s is not after the "
                         f"previous sample at {samples[-1][0]:.6f} s")
            return
        if samples and stamp - samples[-1][0] > _DIRECTION_SAMPLE_GAP:
            samples.clear()
        samples.append((stamp, vector / np.linalg.norm(vector)))
        times = np.array([t for t, _ in samples])
        directions = np.array([d for _, d in samples])
        tilt, azimuth = tilt_azimuth_from_direction(directions)
        plunge = self._current_plunge()
        if plunge is None:
            self._reject("direction", _fmt(vector), "no joint_states received: the current plunge is unknown")
            return
        poses = np.stack([tilt, azimuth, np.full(times.size, plunge)], axis=-1)
        try:
            track = make_target_track(float(times[0]), times - times[0], poses,
                                      self._values["track_extrapolation"])
        except ValueError as error:
            self._reject("direction", _fmt(vector), str(error))
            return
        self._start_tracking("direction", f"{_fmt(vector)} at {stamp:.6f} s", track, received_ns)

    def _current_plunge(self) -> float | None:
        """The plunge commanded now (tracking) or measured."""
        if self._tracker is not None:
            return float(self._tracker.status_at(self._now()).tracked[2])
        if self._measured is None:
            return None
        fk = forward_kinematics(self._planner.settings.geometry, self._measured.position)
        return float(fk.plunge) if bool(fk.valid) else None

    def _on_track(self, message: JointTrajectory, info: Mapping[str, Any] | None) -> None:
        """A target trajectory of (tilt, azimuth, plunge): follow it continuously."""
        summary = f"{len(message.points)} points"
        try:
            start, times, poses = points_from_joint_trajectory(message, POINTING_NAMES, self._now(),
                                                               MAX_TRACK_POINTS)
            track = make_target_track(start, times, poses, self._values["track_extrapolation"])
        except ValueError as error:
            self._reject("track", summary, str(error))
            return
        summary = f"{summary} over {float(times[-1] - times[0]):.3f} s"
        now = self._now()
        if track.end_time < now:
            self._reject("track", summary, f"the trajectory ended {now - track.end_time:.3f} s ago "
                         "(header.stamp + the last time_from_start + track_extrapolation is in the past)")
            return
        if track.start_time + float(track.times[0]) > now + _LONGEST_TRACK_WAIT:
            starts_in = track.start_time + float(track.times[0]) - now
            self._reject("track", summary, f"the trajectory starts {starts_in:.1f} s "
                         f"from now, more than {_LONGEST_TRACK_WAIT:g} s")
            return
        self._start_tracking("track", summary, track, received_time_ns(info))

    def _start_tracking(self, scheme: str, command: str, track: Any, received_ns: int | None) -> None:
        refusal = self._refusal()
        if refusal:
            self._reject(scheme, command, refusal)
            return
        now = self._now()
        try:
            start = self._start_state(now)
            tracker = Tracker(self._planner.settings, track, start, now, self._planner.stuck_motors,
                              seed_direction=self._commanded_direction(now))
        except ValueError as error:  # CommandRejected, or a ValueError from the core
            self._reject(scheme, command, str(error))
            return
        self._tracker = tracker
        self._tracking_scheme = scheme
        self._plan = None
        self._publish_tracking_window(now)
        status = tracker.status_at(now)
        latency_ms = (time.time_ns() - received_ns) * 1e-6 if received_ns else math.nan
        self._last_status = {"last_command": f"{scheme} {command}", "result": "accepted",
                             "reason": status.limit_note}
        self._publish_tracking_status(now, f"tracking {scheme}: {command}", status, command_latency_ms=latency_ms)

    def _commanded_direction(self, now: float) -> NDArray[np.float64] | None:
        """Where the joint is commanded to point now (the projection searches from there)."""
        if self._tracker is not None:
            return self._tracker.status_at(now).tracked_direction
        measured = self._measured
        if measured is None:
            return None
        fk = forward_kinematics(self._planner.settings.geometry, measured.position)
        return np.asarray(fk.pointing, dtype=float).reshape(3) if bool(fk.valid) else None

    def _publish_tracking_window(self, now: float) -> None:
        tracker = self._tracker
        if tracker is None:
            return
        self._publish_trajectory(tracker.window(now, now + self._values["track_horizon"]))

    def _publish_tracking_status(self, now: float, message: str, status: TrackingStatus | None = None,
                                 **extra: Any) -> None:
        """``status`` with the tracker's state at ``now`` (``status``: already computed)."""
        tracker = self._tracker
        if tracker is None:
            return
        if status is None:
            status = tracker.status_at(now)
        note = status.limit_note
        if not status.reachable:
            note = (f"target unreachable: tracking the nearest admissible direction, "
                    f"{status.projection_error:.4f} rad away" + (f"; {note}" if note else ""))
        level = DiagnosticStatus.OK if status.reachable and status.within_limits else DiagnosticStatus.WARN
        self._publish_status(
            level, message + (f"; {note}" if note else ""),
            tracking=True, target_pointing=status.target, tracked_pointing=status.tracked,
            target_reachable=status.reachable, within_limits=status.within_limits,
            pointing_error=status.projection_error, acquisition_time=tracker.blend_duration,
            track_end_in=max(0.0, tracker.end_time - now), **extra)

    def _on_track_timer(self) -> None:
        """Extend the published trajectory of the target followed (a receding horizon)."""
        tracker = self._tracker
        if tracker is None:
            return
        now = self._now()
        if now >= tracker.end_time:
            self._tracker = None
            self._plan = None
            self._publish_plan(self._planner.plan_stop(tracker.state_at(now), now))
            self._last_status = {"last_command": f"{self._tracking_scheme} ended", "result": "accepted",
                                 "reason": "the target trajectory ended: holding"}
            self._publish_status(DiagnosticStatus.OK, "tracking ended: the target trajectory is over, holding")
            return
        self._publish_tracking_window(now)
        status = tracker.status_at(now)
        previous = self._last_status.get("reason", "")
        if ((status.limit_note and status.limit_note != previous)
                or (not status.reachable) != self._last_unreachable):
            self._last_unreachable = not status.reachable
            self._last_status = dict(self._last_status, reason=status.limit_note)
            self._publish_tracking_status(now, f"tracking {self._tracking_scheme}", status)

    # ------------------------------------------------------------------ feedback
    def _on_joint_states(self, message: JointState) -> None:
        try:
            position = values_from_joint_state(JointState(name=message.name, position=message.position), JOINT_NAMES)
        except ValueError as error:
            self.get_logger().warning(f"ignoring joint_states: {error}", throttle_duration_sec=5.0)
            return
        self._measured = _Measured(position, time.monotonic())
        now = time.monotonic()
        if now - self._last_state_publish < 1.0 / self._values["state_rate"]:
            return
        self._last_state_publish = now
        settings = self._planner.settings
        fk = forward_kinematics(settings.geometry, position)
        stamp = message.header.stamp
        frame = self._values["base_frame_id"]
        if not bool(fk.valid):
            self.get_logger().warning(f"measured base angles {position.tolist()} have no pose",
                                      throttle_duration_sec=5.0)
            return
        self._pose_pub.publish(pose_stamped_message(fk.distal_center, fk.distal_rotation, frame, stamp))
        self._pointing_pub.publish(joint_state_message(
            POINTING_NAMES, [float(fk.tilt), float(fk.azimuth), float(fk.plunge)], stamp))
        stuck = self._planner.stuck_motors
        arm = next(iter(stuck)) if len(stuck) == 1 else settings.reference_arm
        tpp = tpp_from_base_angles(settings.geometry, position, arm).tpp
        self._tpp_pub.publish(joint_state_message(TPP_NAMES, tpp, stamp))
        if self._tracker is not None:
            self._publish_tracking_state(fk, stamp)
        rate = self._values["marker_rate"]
        # Markers are the costliest feedback message: built only while someone (RViz)
        # listens, so that they never delay a command for nobody.
        if (rate > 0.0 and now - self._last_marker_publish >= 1.0 / rate
                and self._marker_pub.get_subscription_count() > 0):
            self._last_marker_publish = now
            self._marker_pub.publish(mechanism_markers(
                fk.base_hinges, fk.midpoints, fk.distal_hinges, fk.distal_center, fk.pointing,
                frame, stamp, settings.geometry.l))

    def _publish_tracking_state(self, fk: Any, stamp: Any) -> None:
        """``state/tracking``: the target, the commanded and the measured pointing, all at
        the time the measurement was taken (the stamp of its joint_states): compared at the
        time the message is handled, the errors would include the message's latency."""
        tracker = self._tracker
        assert tracker is not None
        measured_at = seconds_from_time(stamp)
        status = tracker.status_at(measured_at if measured_at > 0.0 else self._now())
        measured = np.array([float(fk.tilt), float(fk.azimuth), float(fk.plunge)])
        measured_direction = np.asarray(fk.pointing, dtype=float).reshape(3)
        values = [*status.target.tolist(), *status.tracked.tolist(), *measured.tolist(),
                  float(pointing_error(status.target_direction, measured_direction)),
                  float(pointing_error(status.tracked_direction, measured_direction)),
                  1.0 if status.reachable else 0.0, 1.0 if status.within_limits else 0.0]
        self._tracking_pub.publish(joint_state_message(TRACKING_STATE_NAMES, values, stamp))

    def _on_fault(self, message: DiagnosticStatus) -> None:
        """Degraded mode from the fault monitor: ERROR = motors stuck, OK = none stuck.

        The message carries the whole current fault state (``stuck_motors`` and
        ``stuck_angles``, or ``motor`` and ``stuck_angle`` for one motor), so the planner's
        set of stuck motors is replaced by it; a republished, unchanged state (e.g. from a
        restarted monitor) changes nothing.
        """
        values = {pair.key: pair.value for pair in message.values}
        level = message.level[0] if isinstance(message.level, bytes) else int(message.level)
        try:
            stuck = _stuck_motors_from_fault(values, level)
            faults = _drive_faults_from_fault(values, level)
        except ValueError as error:
            self.get_logger().error(f"ignoring malformed fault message: {error}", throttle_duration_sec=5.0)
            return
        if stuck is None or faults is None:
            return  # WARN/STALE: not a change of the fault state
        self._on_drive_faults(faults)
        previous = self._planner.stuck_motors
        if stuck == previous:
            return
        self._planner.clear_stuck_motor()
        for motor, angle in stuck.items():
            self._planner.set_stuck_motor(motor, angle)
        cause = values.get("cause", "")
        described = ", ".join(f"motor {m} at {a:.4f} rad" for m, a in sorted(stuck.items()))
        if set(stuck) - set(previous):
            tracker = self._tracker
            self.get_logger().error(f"stuck: {described} ({cause}): {self.mode} mode")
            self._hold_after_fault()
            if tracker is not None and len(stuck) == 1 and self._resume_tracking(tracker):
                self._last_status = {"last_command": "fault", "result": "degraded",
                                     "reason": f"stuck: {described} ({cause}); tracking the nearest reachable "
                                               "direction of the target"}
                self._publish_tracking_status(self._now(), f"{self.mode}: {described} stuck ({cause}); "
                                              "tracking with two motors")
                return
            self._last_status = {"last_command": "fault", "result": "degraded",
                                 "reason": f"stuck: {described} ({cause})"}
            self._publish_status(DiagnosticStatus.ERROR, f"{self.mode}: {described} stuck ({cause})")
        else:
            # Fewer stuck motors: replan from the measured position, never from a stale plan.
            self._plan = None
            if self._enabled and self._measured is not None:
                self._publish_plan_from_measured()
            cleared = ", ".join(str(m) for m in sorted(set(previous) - set(stuck)))
            self._last_status = {"last_command": "fault cleared",
                                 "result": "normal" if not stuck else "degraded",
                                 "reason": f"motor {cleared} cleared"}
            self.get_logger().info(f"fault cleared for motor {cleared}: {self.mode} mode")
            level_now = DiagnosticStatus.OK if not stuck else DiagnosticStatus.ERROR
            self._publish_status(level_now, f"{self.mode}: motor {cleared} cleared")

    def _on_diagnostics(self, message: DiagnosticArray) -> None:
        """Track the CiA 402 state of each drive the bridge reports; hold when one leaves
        OPERATION ENABLED while the controller is enabled."""
        left = []
        now = time.monotonic()
        for status in message.status:
            match = _DRIVE_STATUS_NAME.search(status.name)
            if match is None:
                continue
            state = next((kv.value for kv in status.values if kv.key == "CiA 402 state"), None)
            if state is None:
                continue
            motor = int(match.group(1))
            previous = self._drive_states.get(motor)
            if state == "OPERATION_ENABLED":
                self._drive_states[motor] = (state, None)
                continue
            since = previous[1] if previous is not None and previous[1] is not None else now
            self._drive_states[motor] = (state, since)
            if previous is not None and previous[0] == "OPERATION_ENABLED":
                left.append((motor, state))
        left = [(m, state) for m, state in left if m not in self._planner.stuck_motors]
        if left and self._enabled:
            described = ", ".join(f"motor {m} now {state}" for m, state in left)
            self.get_logger().error(f"drive left OPERATION ENABLED ({described}): stopping and holding")
            self._hold_after_fault()
            self._last_status = {"last_command": "drive state", "result": "holding",
                                 "reason": f"drive left OPERATION ENABLED: {described}"}
            self._publish_status(DiagnosticStatus.ERROR, f"holding: drive left OPERATION ENABLED ({described})")

    def _drives_not_enabled(self) -> dict[int, tuple[str, float]]:
        """Motors (not stuck) reported out of OPERATION ENABLED for longer than
        ``DRIVE_ENABLE_GRACE`` while the controller is enabled: motor -> (state, s)."""
        now = time.monotonic()
        stuck = self._planner.stuck_motors
        result = {}
        for motor, (state, since) in self._drive_states.items():
            if since is None or motor in stuck:
                continue
            age = now - max(since, self._enabled_at)
            if age > DRIVE_ENABLE_GRACE:
                result[motor] = (state, age)
        return result

    def _on_drive_faults(self, faults: dict[int, str]) -> None:
        """A drive fault (not a stuck motor): stop and hold, refuse commands until it clears.

        A drive that faulted, rebooted, dropped out of operation or went silent does not
        follow its setpoints: going on would leave the joint short of its plan (or jump
        when the drive comes back). The remedy is the bridge's recover service; the fault
        monitor clears the fault when the drive reports healthy, and the next motion starts
        from the measured position.
        """
        previous = self._drive_faults
        if faults == previous:
            return
        self._drive_faults = dict(faults)
        if faults:
            described = "; ".join(f"motor {m}: {text}" for m, text in sorted(faults.items()))
            self.get_logger().error(f"drive fault ({described}): stopping and holding until recovered")
            if set(faults) - set(previous):
                self._hold_after_fault()
            self._last_status = {"last_command": "fault", "result": "holding",
                                 "reason": f"drive fault: {described}"}
            self._publish_status(DiagnosticStatus.ERROR,
                                 f"holding: drive fault ({described}); recover the drive "
                                 "(the bridge's recover service)")
        else:
            self._plan = None  # the next motion starts from the measured position
            if self._enabled and self._measured is not None:
                self._publish_plan_from_measured()
            self._last_status = {"last_command": "fault cleared", "result": "normal",
                                 "reason": "drive faults cleared"}
            self.get_logger().info(f"drive faults cleared: {self.mode} mode")
            self._publish_status(DiagnosticStatus.OK, f"{self.mode}: drive faults cleared")

    def _hold_after_fault(self) -> None:
        """Brake the healthy motors and pin the stuck one where it is."""
        if not self._enabled or self._measured is None:
            self._plan = None
            return
        now = self._now()
        try:
            start = self._start_state(now)
        except CommandRejected:
            self._plan = None
            return
        self._publish_plan(self._planner.plan_stop(start, now))

    def _resume_tracking(self, previous: Tracker) -> bool:
        """Go on following ``previous``'s target with the planner's current stuck motors."""
        now = self._now()
        try:
            start = self._start_state(now)
            tracker = Tracker(self._planner.settings, previous.track, start, now, self._planner.stuck_motors,
                              seed_direction=self._commanded_direction(now))
        except ValueError as error:
            self.get_logger().error(f"cannot go on tracking: {error}")
            return False
        self._tracker = tracker
        self._plan = None
        self._publish_tracking_window(now)
        return True

    def _publish_plan_from_measured(self) -> None:
        now = self._now()
        self._publish_plan(self._planner.plan_stop(MotionState(self._measured.position.copy()), now))

    # ------------------------------------------------------------------ services
    def _on_enable(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._enabled:
            response.success, response.message = True, "already enabled"
            return response
        measured = self._measured
        if measured is None or time.monotonic() - measured.received > self._values["joint_state_timeout"]:
            response.success = False
            response.message = "cannot enable: no fresh joint_states (is the CAN bridge running?)"
            self._last_status = {"last_command": "enable", "result": "rejected", "reason": response.message}
            self._publish_status(DiagnosticStatus.WARN, response.message)
            return response
        self._enabled = True
        self._enabled_at = time.monotonic()
        self._plan = None  # the next motion starts from the measured position
        response.success, response.message = True, "enabled"
        self._last_status = {"last_command": "enable", "result": "accepted", "reason": ""}
        self._publish_status(DiagnosticStatus.OK, "enabled")
        self.get_logger().info("enabled")
        return response

    def _brake(self) -> Plan | None:
        now = self._now()
        try:
            start = self._start_state(now)
        except CommandRejected as error:
            self.get_logger().warning(f"stop: {error}", throttle_duration_sec=1.0)
            return None
        plan = self._planner.plan_stop(start, now)
        self._publish_plan(plan)
        return plan

    def _on_disable(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._enabled:
            self._brake()
        self._tracker = None
        self._enabled = False
        response.success, response.message = True, "disabled"
        self._last_status = {"last_command": "disable", "result": "accepted", "reason": ""}
        self._publish_status(DiagnosticStatus.OK, "disabled")
        self.get_logger().info("disabled")
        return response

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._enabled:
            response.success, response.message = True, "disabled: nothing is moving"
            return response
        plan = self._brake()
        if plan is None:
            response.success, response.message = False, "cannot stop: the measured position is unknown"
        else:
            response.success = True
            response.message = (f"stopping within {plan.trajectory.duration:.3f} s "
                                f"at {_fmt(plan.target_base_angles)} rad")
        self._last_status = {"last_command": "stop", "result": "accepted" if response.success else "rejected",
                             "reason": "" if response.success else response.message}
        self._publish_status(DiagnosticStatus.OK if response.success else DiagnosticStatus.WARN, response.message)
        return response

    def _on_home(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        home = np.asarray(self._values["home_pointing"], dtype=float)
        plan = self._execute("home", _fmt(home), lambda start, now: self._planner.plan_pointing(start, home, now))
        response.success = plan is not None
        response.message = (
            f"homing to {_fmt(home)} in {plan.trajectory.duration:.3f} s" if plan is not None
            else f"home rejected: {self._last_status['reason']}"
        )
        return response


def _fmt(values: Any) -> str:
    return "[" + ", ".join(f"{float(v):.6g}" for v in np.asarray(values, dtype=float).reshape(-1)) + "]"



def _stuck_motors_from_fault(values: dict[str, str], level: int) -> dict[int, float] | None:
    """Stuck motors and angles from a ``fault`` status; None for WARN or STALE.

    Raises
    ------
    ValueError
        A stall without motor or angle, a bad motor number or a non-finite angle.
    """
    if level == DiagnosticStatus.OK[0]:
        return {}
    if level != DiagnosticStatus.ERROR[0]:
        return None
    if not values.get("stuck_motors", "").strip() and not values.get("motor", "").strip() \
            and values.get("faulted_motors", "").strip():
        return {}  # only drive faults
    if values.get("stuck_motors", "").strip():
        motors = [m.strip() for m in values["stuck_motors"].split(",")]
        angles = [a.strip() for a in values.get("stuck_angles", "").split(",")]
    elif values.get("motor", "").strip() and "stuck_angle" in values:
        motors, angles = [values["motor"]], [values["stuck_angle"]]
    else:
        raise ValueError(f"a stall needs 'stuck_motors' and 'stuck_angles' (or 'motor' and "
                         f"'stuck_angle'), got keys {sorted(values)}")
    if len(motors) != len(angles):
        raise ValueError(f"stuck_motors {show(motors)} and stuck_angles {show(angles)} differ in length")
    stuck: dict[int, float] = {}
    for motor_text, angle_text in zip(motors, angles):
        motor = int(motor_text)
        if not 1 <= motor <= 3:
            raise ValueError(f"motor must be 1, 2 or 3, got {show(motor_text)}")
        angle = float(angle_text)
        if not math.isfinite(angle):
            raise ValueError(f"stuck angle of motor {motor} must be finite, got {show(angle_text)}")
        stuck[motor] = angle
    return stuck


def _drive_faults_from_fault(values: dict[str, str], level: int) -> dict[int, str] | None:
    """Motors with a drive fault (not stuck) and their descriptions; None for WARN or STALE.

    From the ``faulted_motors`` ("2,3") and ``drive_faults`` ("2: reboot: ...; 3: ...")
    values of the fault monitor; a status without them has none.

    Raises
    ------
    ValueError
        A bad motor number.
    """
    if level == DiagnosticStatus.OK[0]:
        return {}
    if level != DiagnosticStatus.ERROR[0]:
        return None
    text = values.get("faulted_motors", "").strip()
    if not text:
        return {}
    descriptions: dict[int, str] = {}
    for part in values.get("drive_faults", "").split("; "):
        head, _, rest = part.partition(": ")
        if head.strip().isdigit():
            descriptions[int(head)] = rest.strip()
    faults: dict[int, str] = {}
    for motor_text in text.split(","):
        motor = int(motor_text)
        if not 1 <= motor <= 3:
            raise ValueError(f"faulted motor must be 1, 2 or 3, got {show(motor_text)}")
        faults[motor] = descriptions.get(motor, "drive fault")
    return faults


def main(args: list[str] | None = None) -> None:
    """Run the controller in namespace ``/canfield`` (remappable) until shut down."""
    run_node(lambda: ControllerNode(namespace="/canfield"), args)

if __name__ == "__main__":
    main()
