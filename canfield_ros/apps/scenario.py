"""The failure scenario of the main job, driven through ROS topics and services.

Point the joint in every command scheme, lose a motor mid-slew, see the fault and the
reduced workspace, keep pointing with two motors, recover, go home. The client talks to
the nodes only through their ROS interfaces (as a user would with the ``ros2`` command
line); the drive simulator's fault injection is the one back door, standing in for the
physical blockage.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState, PointCloud2
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from canfield_ros.core import kinematics as kin
from canfield_ros.ros.config import load_geometry_and_limits
from canfield_ros.core.tracking import pointing_error
from canfield_ros.ros.qos import COMMAND_QOS, FEEDBACK_QOS, LATCHED_QOS
from canfield_ros.ros.ros_conversions import (duration_from_seconds, time_from_seconds,
                                          vector_from_diagnostic_value)
from canfield_ros.fieldbus.drive_simulator import DriveSimulator
from canfield_ros.core.validation import show

__all__ = [
    "FaultInjector",
    "SimulatorInjector",
    "ParameterInjector",
    "ScenarioOptions",
    "ScenarioReport",
    "ScenarioClient",
    "run_failure_scenario",
    "call_until_success",
]


class FaultInjector(Protocol):
    """How the scenario blocks a motor: the stand-in for a physical jam."""

    def inject_blockage(self, motor: int, angle: float, reported: bool) -> None:
        """Arm an obstacle for ``motor`` at base angle ``angle`` (rad)."""

    def clear_blockage(self, motor: int) -> None:
        """Remove it."""

    def blocked(self, motor: int) -> bool:
        """Whether the motor is jammed now (the blockage's onset)."""


class SimulatorInjector:
    """:class:`FaultInjector` over an in-process :class:`DriveSimulator`."""

    def __init__(self, simulator: DriveSimulator) -> None:
        self._simulator = simulator

    def inject_blockage(self, motor: int, angle: float, reported: bool) -> None:
        """``angle`` NaN: jammed where the motor is now (as :class:`ParameterInjector`)."""
        where = None if math.isnan(angle) else angle
        self._simulator.drive(motor).inject_blockage(angle=where, reported=reported)

    def clear_blockage(self, motor: int) -> None:
        """Remove the blockage of ``motor`` (1..3)."""
        self._simulator.drive(motor).clear_blockage()

    def blocked(self, motor: int) -> bool:
        """Whether the simulated drive of ``motor`` is jammed now."""
        return bool(self._simulator.drive(motor).blocked)

def _angle_between(first: Sequence[float], second: Sequence[float]) -> float:
    """Angle between two pointing directions given as (tilt, azimuth, ...), rad."""
    return float(pointing_error(kin.direction_from_tilt_azimuth(first[0], first[1]),
                                kin.direction_from_tilt_azimuth(second[0], second[1])))


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {item.key: item.value for item in status.values}


class ScenarioClient(Node):
    """A user of the system: publishes commands, calls services, records what it sees."""

    def __init__(self, namespace: str = "/canfield", **kwargs: Any) -> None:
        super().__init__("scenario_client", namespace=namespace, **kwargs)
        self._lock = threading.Lock()
        self.pointing_log: list[tuple[float, float, float, float]] = []  # t, tilt, az, p
        self.joint_log: list[tuple[float, list[float]]] = []
        self.statuses: list[tuple[float, DiagnosticStatus]] = []
        self.faults: list[tuple[float, DiagnosticStatus]] = []
        self.workspaces: list[tuple[float, PointCloud2]] = []
        self._command_publishers = {
            scheme: self.create_publisher(JointState, f"command/{scheme}", COMMAND_QOS)
            for scheme in ("base_angles", "tpp", "pointing")
        }
        self._direction = self.create_publisher(Vector3Stamped, "command/direction", COMMAND_QOS)
        self._track = self.create_publisher(JointTrajectory, "command/track", COMMAND_QOS)
        self.tracking_log: list[tuple[float, list[float]]] = []  # time.time(), state/tracking
        self.create_subscription(JointState, "state/tracking", self._on_tracking, FEEDBACK_QOS)
        self.create_subscription(JointState, "state/pointing", self._on_pointing,
                                 FEEDBACK_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joints,
                                 FEEDBACK_QOS)
        self.create_subscription(DiagnosticStatus, "status", self._on_status, LATCHED_QOS)
        self.create_subscription(DiagnosticStatus, "fault", self._on_fault, LATCHED_QOS)
        self.create_subscription(PointCloud2, "workspace", self._on_workspace, LATCHED_QOS)
        self._trigger_clients: dict[str, Any] = {}
        self._status_mark = 0  # index in statuses from which the next answer counts

    # ------------------------------------------------------------------ recording
    def _on_pointing(self, message: JointState) -> None:
        if len(message.position) == 3:
            with self._lock:
                self.pointing_log.append((time.monotonic(), *message.position))

    def _on_joints(self, message: JointState) -> None:
        with self._lock:
            self.joint_log.append((time.monotonic(), list(message.position)))

    def _on_tracking(self, message: JointState) -> None:
        with self._lock:
            stamp = message.header.stamp
            self.tracking_log.append((stamp.sec + 1e-9 * stamp.nanosec, list(message.position)))

    def tracking_states(self) -> list[tuple[float, list[float]]]:
        """A copy of the ``state/tracking`` messages received: (stamp s, values in the
        order of ``controller.TRACKING_STATE_NAMES``)."""
        with self._lock:
            return list(self.tracking_log)

    def _on_status(self, message: DiagnosticStatus) -> None:
        with self._lock:
            self.statuses.append((time.monotonic(), message))

    def _on_fault(self, message: DiagnosticStatus) -> None:
        with self._lock:
            self.faults.append((time.monotonic(), message))

    def _on_workspace(self, message: PointCloud2) -> None:
        with self._lock:
            self.workspaces.append((time.monotonic(), message))

    def latest_pointing(self) -> tuple[float, float, float] | None:
        """The last measured (tilt rad, azimuth rad, plunge m), or None before the first."""
        with self._lock:
            return tuple(self.pointing_log[-1][1:]) if self.pointing_log else None

    def latest_joints(self) -> list[float] | None:
        """The last measured base angles (rad), or None before the first joint state."""
        with self._lock:
            return list(self.joint_log[-1][1]) if self.joint_log else None

    # ------------------------------------------------------------------ acting
    def call(self, service: str, timeout: float = 5.0) -> Trigger.Response:
        """Call a std_srvs/Trigger service; raise RuntimeError when it fails."""
        client = self._trigger_clients.get(service)
        if client is None:
            client = self._trigger_clients[service] = self.create_client(Trigger, service)
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f"service {service} is not available")
        done = threading.Event()
        future = client.call_async(Trigger.Request())
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout):
            raise RuntimeError(f"service {service} did not answer within {timeout} s")
        response = future.result()
        if not response.success:
            raise RuntimeError(f"service {service} failed: {response.message}")
        return response

    def command(self, scheme: str, values: Sequence[float]) -> float:
        """Publish a JointState command; returns the time it was sent (monotonic)."""
        names = {"base_angles": ["theta1", "theta2", "theta3"], "tpp": ["theta", "p", "phi"],
                 "pointing": ["tilt", "azimuth", "plunge"]}[scheme]
        message = JointState(name=names, position=[float(v) for v in values])
        message.header.stamp = self.get_clock().now().to_msg()
        self._mark_status()
        self._command_publishers[scheme].publish(message)
        return time.monotonic()

    def command_direction(self, vector: Sequence[float], frame_id: str = "canfield_base") -> float:
        """Publish a pointing direction (x, y, z in ``frame_id``); returns when it was sent (monotonic s)."""
        message = Vector3Stamped()
        message.header.frame_id = frame_id
        message.header.stamp = self.get_clock().now().to_msg()
        message.vector.x, message.vector.y, message.vector.z = (float(v) for v in vector)
        self._mark_status()
        self._direction.publish(message)
        return time.monotonic()

    def command_track(self, start_time: float, times: Sequence[float],
                      poses: Sequence[Sequence[float]]) -> float:
        """Publish a target trajectory on ``command/track``.

        ``start_time`` is the ROS time (s, the system clock) of ``time_from_start`` 0,
        ``times`` the points' ``time_from_start`` (s), ``poses`` their
        ``(tilt, azimuth, plunge)``. Returns the time it was sent (monotonic).
        """
        message = JointTrajectory()
        message.header.stamp = time_from_seconds(start_time)
        message.joint_names = ["tilt", "azimuth", "plunge"]
        for t, pose in zip(times, poses):
            point = JointTrajectoryPoint()
            point.positions = [float(v) for v in pose]
            point.time_from_start = duration_from_seconds(float(t))
            message.points.append(point)
        self._mark_status()
        self._track.publish(message)
        return time.monotonic()

    def _mark_status(self) -> None:
        """Statuses from now on answer the command about to be sent."""
        with self._lock:
            self._status_mark = len(self.statuses)

    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        """Wait until ``predicate()`` holds; raise naming ``what`` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.005)
        raise RuntimeError(f"timed out after {timeout} s waiting for {what}")

    def wait_status(self, timeout: float = 5.0) -> dict[str, str]:
        """The controller's answer to the last command: accepted or rejected."""
        mark = self._status_mark

        def answered() -> bool:
            with self._lock:
                return any(
                    _values(status).get("result") in ("accepted", "rejected")
                    for _, status in self.statuses[mark:]
                )

        self.wait_for(answered, timeout, "the controller's status")
        with self._lock:
            for _, status in self.statuses[mark:]:
                values = _values(status)
                if values.get("result") in ("accepted", "rejected"):
                    values["message"] = status.message
                    return values
        raise RuntimeError("no status")  # unreachable: answered() was true

    def settle(self, status: dict[str, str]) -> tuple[float, float, float]:
        """Wait out an accepted motion and the joint coming to rest; the pointing then."""
        time.sleep(float(status.get("duration", "1.0")))
        self.wait_still()
        time.sleep(0.1)  # a few state samples at rest
        return self.latest_pointing()

    def wait_still(self, timeout: float = 10.0, window: float = 0.3, tolerance: float = 1e-7) -> None:
        """Wait until the measured base angles stop changing."""
        def still() -> bool:
            with self._lock:
                recent = [q for t, q in self.joint_log if t >= time.monotonic() - window]
            if len(recent) < 5:
                return False
            spread = np.ptp(np.asarray(recent), axis=0)
            return bool(np.all(spread <= tolerance))

        self.wait_for(still, timeout, "the joint to come to rest")


@dataclass(frozen=True)
class ScenarioOptions:
    """What the scenario does.

    Attributes
    ----------
    stuck_motor : int
        The motor that gets blocked (1..3).
    stuck_angle : float or None
        Where it jams, rad; None: halfway through the slew it is blocked in.
    reported : bool
        Whether the drive reports the blockage (EMCY 0x7121) or stays silent.
    seed : int
        Seed of the degraded-mode target list.
    degraded_targets : int
        How many pointing targets to try with the motor stuck.
    """

    stuck_motor: int = 2
    stuck_angle: float | None = None
    reported: bool = False
    seed: int = 7
    degraded_targets: int = 6


@dataclass
class ScenarioReport:
    """Figures of one scenario run (the keys of ``--report``)."""

    stuck_motor: int
    stuck_angle: float
    detection_latency_s: float
    workspace_latency_s: float
    reachable_fraction_nominal: float
    reachable_fraction_reduced: float
    max_pointing_error_normal_rad: float
    degraded_targets: list[dict[str, Any]]
    steps: list[str] = field(default_factory=list)
    fault_cause: str = ""
    fault_received_latency_s: float = math.nan
    timeline: dict[str, float] = field(default_factory=dict)
    duration_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """The figures as JSON-ready values, under the keys of ``--report``."""
        return {
            "stuck_motor": self.stuck_motor,
            "stuck_angle": self.stuck_angle,
            "detection_latency_s": self.detection_latency_s,
            "workspace_latency_s": self.workspace_latency_s,
            "reachable_fraction_nominal": self.reachable_fraction_nominal,
            "reachable_fraction_reduced": self.reachable_fraction_reduced,
            "max_pointing_error_normal_rad": self.max_pointing_error_normal_rad,
            "degraded_targets": self.degraded_targets,
            "fault_cause": self.fault_cause,
            "fault_received_latency_s": self.fault_received_latency_s,
            "duration_s": self.duration_s,
            "steps": self.steps,
        }


def _point_and_measure(client: ScenarioClient, send: Callable[[], float], what: str,
                       log: Callable[[str], None]) -> tuple[dict[str, str], float]:
    """Send a command, wait for it to be accepted and executed; pointing error at rest."""
    send()
    status = client.wait_status()
    if status.get("result") != "accepted":
        raise RuntimeError(f"{what} was rejected: {status.get('reason')}")
    measured = client.settle(status)
    target = vector_from_diagnostic_value(status["target_pointing"])
    error = _angle_between(target, measured)
    log(f"{what}: target tilt {target[0]:.4f} az {target[1]:.4f} p {target[2]:.4f}; "
        f"pointing error at rest {error:.2e} rad")
    return status, error


def call_until_success(client: ScenarioClient, service: str, timeout: float) -> None:
    """Call a Trigger service until it succeeds (RuntimeError after ``timeout`` s)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            client.call(service)
            return
        except RuntimeError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _reachable_fraction(status: DiagnosticStatus) -> float:
    values = _values(status)
    return float(values.get("reachable_fraction", "nan"))


def run_failure_scenario(
    client: ScenarioClient,
    injector: FaultInjector,
    options: ScenarioOptions,
    log: Callable[[str], None] = lambda line: None,
) -> ScenarioReport:
    """Run the scenario against a started system; returns its figures.

    Parameters
    ----------
    client : ScenarioClient
        Spinning on the system's executor.
    injector : FaultInjector
        Blocks the motor (e.g. :class:`SimulatorInjector`).
    options : ScenarioOptions
    log : callable
        Receives one readable line per step.
    """
    started = time.monotonic()
    steps: list[str] = []

    def note(line: str) -> None:
        steps.append(line)
        log(line)

    client.wait_for(lambda: client.latest_joints() is not None, 10.0, "joint_states")
    client.wait_for(lambda: bool(client.faults), 10.0, "the nominal workspace")
    nominal_fraction = _reachable_fraction(client.faults[-1][1])
    note(f"nominal workspace: {100 * nominal_fraction:.1f}% of the upper hemisphere")

    client.call("can_bridge/enable", timeout=10.0)
    client.call("enable")
    note("drives enabled (CiA 402 Operation Enabled), controller enabled")
    client.call("home")
    client.wait_status()
    client.wait_still()
    note("homed")

    errors = []
    for what, send in (
        ("base angles [2.2, 2.4, 2.3]", lambda: client.command("base_angles", [2.2, 2.4, 2.3])),
        ("(theta, p, phi) [2.2, 0.085, 0.4]", lambda: client.command("tpp", [2.2, 0.085, 0.4])),
        ("pointing tilt 0.35 az 1.0 p 0.09", lambda: client.command("pointing", [0.35, 1.0, 0.09])),
        ("direction (0.3, -0.2, 1.0)", lambda: client.command_direction([0.3, -0.2, 1.0])),
    ):
        _, error = _point_and_measure(client, send, what, note)
        errors.append(error)

    # Lose a motor mid-slew: from one side of the jam angle to the other.
    motor = options.stuck_motor
    index = motor - 1
    start_pose = [0.45, math.radians(120.0 * index) + math.pi, 0.09]
    end_pose = [0.45, math.radians(120.0 * index), 0.09]
    _point_and_measure(client, lambda: client.command("pointing", start_pose),
                       "slew start", note)
    q_start = client.latest_joints()
    geometry, _ = load_geometry_and_limits()
    q_end = kin.base_angles_from_pointing(geometry, end_pose).base_angles
    jam = options.stuck_angle if options.stuck_angle is not None else 0.5 * (q_start[index] + q_end[index])
    workspaces_before = len(client.workspaces)
    injector.inject_blockage(motor, jam, options.reported)
    client.command("pointing", end_pose)
    status = client.wait_status()
    if status.get("result") != "accepted":
        raise RuntimeError(f"fault slew rejected: {status.get('reason')}")
    fault_count = len(client.faults)
    onset = None
    onset_wall = math.nan
    deadline = time.monotonic() + float(status.get("duration", "2")) + 3.0
    while time.monotonic() < deadline:
        if onset is None and injector.blocked(motor):
            onset = time.monotonic()
            onset_wall = time.time()  # the clock of the monitor's ROS time stamps
        if onset is not None and any(
            f.level == DiagnosticStatus.ERROR for _, f in client.faults[fault_count:]
        ):
            break
        time.sleep(0.0005)
    if onset is None:
        raise RuntimeError(f"motor {motor} never reached the jam angle {jam:.4f} rad")
    client.wait_for(
        lambda: any(f.level == DiagnosticStatus.ERROR for _, f in client.faults[fault_count:]),
        3.0, "the fault")
    detected_at, fault = next((t, f) for t, f in client.faults[fault_count:]
                              if f.level == DiagnosticStatus.ERROR)
    fault_values = _values(fault)
    client.wait_for(lambda: len(client.workspaces) > workspaces_before, 3.0,
                    "the reduced workspace")
    workspace_at = client.workspaces[workspaces_before][0]
    # Latencies on the monitor's own clock (its ROS time is the system time): from the
    # jam to its detection, and from there to the workspace's stamp. Delivery to this
    # client is reported separately.
    detection_time = float(fault_values.get("time", "nan"))
    detection_latency = detection_time - onset_wall
    cloud_stamp = client.workspaces[workspaces_before][1].header.stamp
    cloud_time = cloud_stamp.sec + 1e-9 * cloud_stamp.nanosec
    workspace_latency = (cloud_time - detection_time if cloud_time > 0.0
                         else max(0.0, workspace_at - detected_at))
    delivery_latency = detected_at - onset
    stuck_angle = float(fault_values.get("stuck_angle", "nan"))
    reduced_fraction = _reachable_fraction(fault)
    note(f"motor {motor} blocked at {jam:.4f} rad ({'reported' if options.reported else 'silent'}); "
         f"fault detected after {1e3 * detection_latency:.1f} ms (received here after "
         f"{1e3 * delivery_latency:.1f} ms): {fault_values.get('cause', '')}")
    note(f"reduced workspace published {1e3 * workspace_latency:.1f} ms after detection: "
         f"{100 * reduced_fraction:.1f}% of the hemisphere (stuck at {stuck_angle:.4f} rad)")
    client.wait_still(timeout=5.0)

    # Keep pointing with two motors.
    rng = np.random.default_rng(options.seed)
    degraded = []
    for _ in range(options.degraded_targets):
        target = [float(rng.uniform(0.05, 0.8)), float(rng.uniform(-math.pi, math.pi)), 0.09]
        client.command("pointing", target)
        status = client.wait_status()
        if status.get("result") != "accepted":
            degraded.append({"commanded": target, "achieved": None, "error_rad": None,
                             "projected": None, "rejected": status.get("reason")})
            note(f"degraded target tilt {target[0]:.3f} az {target[1]:.3f}: rejected "
                 f"({status.get('reason')})")
            continue
        achieved = list(client.settle(status))
        error = _angle_between(target, achieved)
        projected = float(status.get("pointing_error", "0")) > 0.0
        joints = client.latest_joints()
        stuck_moved = abs(joints[index] - stuck_angle)
        degraded.append({"commanded": target, "achieved": achieved, "error_rad": error,
                         "projected": projected, "stuck_motor_motion_rad": stuck_moved})
        note(f"degraded target tilt {target[0]:.3f} az {target[1]:.3f}: "
             f"{'projected' if projected else 'reached'}, error {error:.4f} rad, "
             f"motor {motor} moved {stuck_moved:.1e} rad")

    # Recover and go home.
    injector.clear_blockage(motor)
    client.call("can_bridge/recover", timeout=10.0)
    # The monitor clears the fault only once the drive's feedback is healthy again.
    call_until_success(client, "clear_fault", timeout=3.0)
    client.wait_for(lambda: client.faults[-1][1].level == DiagnosticStatus.OK, 3.0,
                    "the fault to clear")
    time.sleep(0.2)
    client.call("home")
    client.wait_status()
    client.wait_still()
    note("recovered: drive reset, fault cleared, back in normal mode, homed")

    return ScenarioReport(
        stuck_motor=motor,
        stuck_angle=stuck_angle,
        detection_latency_s=detection_latency,
        workspace_latency_s=workspace_latency,
        reachable_fraction_nominal=nominal_fraction,
        reachable_fraction_reduced=reduced_fraction,
        max_pointing_error_normal_rad=max(errors),
        degraded_targets=degraded,
        steps=steps,
        fault_cause=fault_values.get("cause", ""),
        fault_received_latency_s=delivery_latency,
        timeline={"onset": onset, "detected": detected_at, "workspace": workspace_at},
        duration_s=time.monotonic() - started,
    )


# ======================================================================================
# Fault injection into a drive simulator in another process (through its parameters)
# ======================================================================================

class ParameterInjector:
    """:class:`FaultInjector` over a ``drive_sim`` node in another process.

    Blocks a motor through the simulator's live parameters ``fault.blockage`` (int per
    motor: 0 none, 1 reported, 2 silent) and ``fault.blockage_angle`` (rad per motor, NaN
    = where the motor is), set with the node's ``rcl_interfaces/srv/SetParameters``
    service; detects the onset from the simulator's ground truth
    (``<simulator>/ground_truth``, sensor_msgs/JointState of the true base angles): a
    motor is jammed when it stands (true velocity 0) at the jam angle.

    Parameters
    ----------
    node : rclpy.node.Node
        Node for the service clients and the ground-truth subscription; it must be
        spinning in another thread (the calls here wait on their futures).
    simulator : str
        Fully qualified name of the simulator node.
    timeout : float
        Longest wait for a service and its answer, s.

    Raises
    ------
    RuntimeError
        From the methods, when a service is not available, does not answer in time or
        refuses a parameter.
    """

    #: How close (rad) the true angle must be to the jam angle; the simulator sets it
    #: exactly, so this only absorbs float formatting.
    ANGLE_TOLERANCE = 1e-9

    def __init__(self, node: Node, simulator: str = "/canfield/drive_sim",
                 timeout: float = 5.0) -> None:
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout = {show(timeout)} must be > 0 s")
        self._node = node
        self._simulator = simulator.rstrip("/")
        self._timeout = timeout
        self._lock = threading.Lock()
        self._set_client = node.create_client(SetParameters, f"{self._simulator}/set_parameters")
        self._get_client = node.create_client(GetParameters, f"{self._simulator}/get_parameters")
        # Motor -> jam angle (rad; NaN: wherever the motor was when armed).
        self._armed: dict[int, float] = {}
        self._truth: JointState | None = None
        node.create_subscription(JointState, f"{self._simulator}/ground_truth",
                                 self._on_ground_truth, FEEDBACK_QOS)

    # ------------------------------------------------------------------ plumbing
    def _on_ground_truth(self, message: JointState) -> None:
        with self._lock:
            self._truth = message

    def _call(self, client: Any, request: Any) -> Any:
        if not client.wait_for_service(timeout_sec=self._timeout):
            raise RuntimeError(f"service {client.srv_name} is not available")
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(self._timeout):
            raise RuntimeError(f"service {client.srv_name} did not answer within "
                               f"{self._timeout} s")
        return future.result()

    def _get(self, names: list[str]) -> list[Any]:
        response = self._call(self._get_client, GetParameters.Request(names=names))
        if len(response.values) != len(names):
            raise RuntimeError(f"{self._simulator} answered {len(response.values)} values "
                               f"for {names}")
        values = [parameter_value_to_python(value) for value in response.values]
        missing = [name for name, value in zip(names, values) if value is None]
        if missing:
            raise RuntimeError(f"{self._simulator} has no parameters {missing}")
        return values

    def _set(self, parameters: list[Parameter]) -> None:
        """Set ``parameters`` one after the other, in this order (as the service does)."""
        request = SetParameters.Request(parameters=[p.to_parameter_msg() for p in parameters])
        response = self._call(self._set_client, request)
        for parameter, result in zip(parameters, response.results):
            if not result.successful:
                raise RuntimeError(f"{self._simulator} refused {parameter.name} = "
                                   f"{show(parameter.value)}: {result.reason}")

    def _fault_state(self, motor: int) -> tuple[list[int], list[float]]:
        if isinstance(motor, bool) or not isinstance(motor, int) or motor < 1:
            raise ValueError(f"motor {show(motor)} must be 1, 2 or 3")
        modes, angles, ground_truth = self._get(
            ["fault.blockage", "fault.blockage_angle", "publish_ground_truth"])
        if motor > len(modes):
            raise ValueError(f"motor {motor} is not one of the simulator's {len(modes)} motors")
        if not ground_truth:
            # Read-only: it can only be switched on at start-up.
            raise RuntimeError(f"{self._simulator} runs with publish_ground_truth false: start "
                               "it with -p publish_ground_truth:=true to detect the onset")
        return [int(m) for m in modes], [float(a) for a in angles]

    # ------------------------------------------------------------------ FaultInjector
    def inject_blockage(self, motor: int, angle: float, reported: bool) -> None:
        """Arm an obstacle for ``motor`` at base angle ``angle`` (rad; NaN: where it is).

        Returns once the simulator has applied it.
        """
        angle = float(angle)
        if math.isinf(angle):
            raise ValueError(f"blockage angle = {show(angle)} must be finite or NaN")
        modes, angles = self._fault_state(motor)
        modes[motor - 1] = 1 if reported else 2
        angles[motor - 1] = angle
        with self._lock:
            self._armed[motor] = angle
        # The angle first: the mode change is what arms the blockage, at the angle then set.
        self._set([Parameter("fault.blockage_angle", Parameter.Type.DOUBLE_ARRAY, angles),
                   Parameter("fault.blockage", Parameter.Type.INTEGER_ARRAY, modes)])

    def clear_blockage(self, motor: int) -> None:
        """Remove the blockage of ``motor``; returns once the simulator has applied it."""
        modes, angles = self._fault_state(motor)
        modes[motor - 1] = 0
        angles[motor - 1] = math.nan
        with self._lock:
            self._armed.pop(motor, None)
        # The mode first: a NaN angle with the blockage still set would jam it where it is.
        self._set([Parameter("fault.blockage", Parameter.Type.INTEGER_ARRAY, modes),
                   Parameter("fault.blockage_angle", Parameter.Type.DOUBLE_ARRAY, angles)])

    def blocked(self, motor: int) -> bool:
        """Whether the latest ground truth shows ``motor`` jammed: standing at the jam angle."""
        with self._lock:
            truth = self._truth
            angle = self._armed.get(motor)
        if truth is None or angle is None:
            return False
        index = motor - 1
        if index >= min(len(truth.position), len(truth.velocity)):
            return False
        at_angle = math.isnan(angle) or abs(truth.position[index] - angle) <= self.ANGLE_TOLERANCE
        return bool(at_angle and truth.velocity[index] == 0.0)

    def true_angles(self) -> list[float] | None:
        """The latest true base angles (rad), or None before the first ground truth."""
        with self._lock:
            return None if self._truth is None else list(self._truth.position)
