"""Adapters between ROS messages and numpy arrays (no nodes, no rclpy).

The nodes of this package keep their logic in pure modules; this module and its
workspace half, :mod:`canfield_ros.ros.workspace_msgs` (workspaces as PointCloud2 and
Marker), are the only places that know how a command, a trajectory, a pose, the
mechanism drawing, a workspace or a diagnostic status is laid out in standard ROS
messages. Validation happens here, at the boundary: malformed messages raise ValueError
naming the bad value.

Conventions: angles in radians, lengths in the geometry's unit (metres), frames and names
as in ``docs/kinematics-conventions.md``; times are float seconds on the ROS clock.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped, Vector3Stamped
from numpy.typing import ArrayLike, NDArray
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from canfield_ros.core.validation import show

__all__ = [
    "seconds_from_time",
    "time_from_seconds",
    "duration_from_seconds",
    "values_from_joint_state",
    "points_from_joint_trajectory",
    "direction_from_vector3_stamped",
    "joint_trajectory_message",
    "joint_state_message",
    "quaternion_from_rotation",
    "pose_stamped_message",
    "mechanism_markers",
    "diagnostic_status",
    "diagnostic_values",
    "vector_from_diagnostic_value",
    "float_from_diagnostic_value",
    "summarize_values",
    "summarize_text",
    "MAX_SUMMARY_VALUES",
    "MAX_SUMMARY_CHARS",
    "MAX_DIAGNOSTIC_TEXT",
]

_NANO = 1_000_000_000

#: Most values of a command quoted in a reason or status (the rest is counted).
MAX_SUMMARY_VALUES = 6
#: Most characters of a user-supplied string (name, frame id) quoted in a reason.
MAX_SUMMARY_CHARS = 64
#: Most characters of any text in a ``diagnostic_msgs/DiagnosticStatus`` built here
#: (message, each value): a status names the problem, it never carries the payload.
MAX_DIAGNOSTIC_TEXT = 512


def summarize_text(text: object, limit: int = MAX_SUMMARY_CHARS) -> str:
    """``repr`` of a user-supplied string, cut to ``limit`` characters with its length.

    Parameters
    ----------
    text : object
        Usually a str (frame id, joint name).
    limit : int
        Most characters of the quoted part.

    Returns
    -------
    str
        E.g. ``'canfield_base'`` or ``'xxxx...' (100000 characters)``.
    """
    text = str(text)
    if len(text) <= limit:
        return repr(text)
    return f"{text[:limit]!r}... ({len(text)} characters)"


def summarize_values(values: Sequence[object], limit: int = MAX_SUMMARY_VALUES) -> str:
    """At most ``limit`` values of a sequence, then how many there are.

    Numbers as ``%.6g``, other items through :func:`summarize_text`.

    Returns
    -------
    str
        E.g. ``[1, 2, 3]`` or ``[1, 2, 3, 4, 5, 6, ...] (100000 values)``.
    """
    items = list(values[:limit]) if hasattr(values, "__getitem__") else list(values)[:limit]
    count = len(values) if hasattr(values, "__len__") else len(items)
    shown = []
    for item in items:
        if isinstance(item, (int, float, np.integer, np.floating)) and not isinstance(item, bool):
            shown.append(f"{float(item):.6g}")
        else:
            shown.append(summarize_text(item, 24))
    text = "[" + ", ".join(shown)
    if count > len(items):
        return text + f", ...] ({count} values)"
    return text + "]"


def _capped(text: str, limit: int = MAX_DIAGNOSTIC_TEXT) -> str:
    if len(text) <= limit:
        return text
    return text[: limit - 40] + f"... ({len(text)} characters, cut)"


def seconds_from_time(stamp: Time) -> float:
    """``builtin_interfaces/Time`` as float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def time_from_seconds(seconds: float) -> Time:
    """Float seconds (>= 0) as ``builtin_interfaces/Time``."""
    nanoseconds = int(round(seconds * _NANO))
    if nanoseconds < 0:
        raise ValueError(f"time must be >= 0 s, got {show(seconds)}")
    return Time(sec=nanoseconds // _NANO, nanosec=nanoseconds % _NANO)


def duration_from_seconds(seconds: float) -> Duration:
    """Float seconds (>= 0) as ``builtin_interfaces/Duration``."""
    nanoseconds = int(round(seconds * _NANO))
    if nanoseconds < 0:
        raise ValueError(f"duration must be >= 0 s, got {show(seconds)}")
    return Duration(sec=nanoseconds // _NANO, nanosec=nanoseconds % _NANO)


def values_from_joint_state(message: JointState, names: Sequence[str]) -> NDArray[np.float64]:
    """The three named values of a command carried in ``JointState.position``.

    Parameters
    ----------
    message : sensor_msgs/JointState
        ``position`` holds exactly three numbers. ``name`` is empty (then ``position`` is
        in the order of ``names``) or names exactly ``names``, in any order.
    names : sequence of str, length 3
        The scheme's field names, e.g. ``("tilt", "azimuth", "plunge")``.

    Returns
    -------
    ndarray, shape (3,)
        The values in the order of ``names``.

    Raises
    ------
    ValueError
        Wrong count, wrong or repeated names, non-finite values.
    """
    position = message.position
    if len(position) != len(names):
        raise ValueError(
            f"position must hold {len(names)} values ({', '.join(names)}), got {len(position)}"
        )
    given = message.name
    if len(given):
        given = list(given)
        if len(given) != len(names) or sorted(given) != sorted(names):
            raise ValueError(f"name must be empty or exactly {list(names)} in any order, "
                             f"got {summarize_values(given)}")
        order = [given.index(name) for name in names]
        position = [position[index] for index in order]
    values = np.asarray(position, dtype=float)
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{', '.join(names)} must be finite, got {show(values.tolist())}")
    return values


def points_from_joint_trajectory(message: JointTrajectory, names: Sequence[str], now: float,
                                 max_points: int) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """The time-stamped points of a trajectory of three named values (``command/track``).

    Parameters
    ----------
    message : trajectory_msgs/JointTrajectory
        ``joint_names`` exactly ``names`` in any order; each point's ``positions`` holds
        one value per name (velocities, accelerations and efforts are ignored: rates come
        from the points); ``header.stamp`` is the time of ``time_from_start`` 0, zero
        for ``now``.
    names : sequence of str, length 3
        E.g. ``("tilt", "azimuth", "plunge")``.
    now : float
        Clock time (s) that a zero stamp stands for.
    max_points : int
        More points are refused before any is read.

    Returns
    -------
    start_time : float
        Clock time of ``time_from_start`` 0, s.
    times : ndarray, shape (N,)
        ``time_from_start`` of each point, s.
    values : ndarray, shape (N, 3)
        The values in the order of ``names``.

    Raises
    ------
    ValueError
        Too many or no points, wrong or repeated names, a point with the wrong number of
        values.
    """
    count = len(message.points)
    if count == 0:
        raise ValueError("the trajectory has no points")
    if count > max_points:
        raise ValueError(f"the trajectory has {count} points, more than {max_points}")
    given = list(message.joint_names)
    if len(given) != len(names) or sorted(given) != sorted(names):
        raise ValueError(f"joint_names must be exactly {list(names)} in any order, got {summarize_values(given)}")
    order = [given.index(name) for name in names]
    times = np.empty(count)
    values = np.empty((count, len(names)))
    for k, point in enumerate(message.points):
        if len(point.positions) != len(names):
            raise ValueError(f"point {k} has {len(point.positions)} positions, expected {len(names)} "
                             f"({', '.join(given)})")
        times[k] = point.time_from_start.sec + 1e-9 * point.time_from_start.nanosec
        values[k] = [point.positions[i] for i in order]
    stamp = message.header.stamp
    start = now if stamp.sec == 0 and stamp.nanosec == 0 else seconds_from_time(stamp)
    return start, times, values


def direction_from_vector3_stamped(message: Vector3Stamped, base_frame_id: str) -> NDArray[np.float64]:
    """A direction command in the base frame.

    Parameters
    ----------
    message : geometry_msgs/Vector3Stamped
        ``header.frame_id`` must be ``base_frame_id`` or empty (taken as the base frame).
    base_frame_id : str

    Returns
    -------
    ndarray, shape (3,)
        The vector (any non-zero length).

    Raises
    ------
    ValueError
        Wrong frame, non-finite or zero vector.
    """
    frame = message.header.frame_id
    if frame not in ("", base_frame_id):
        raise ValueError(f"wrong frame: frame_id {summarize_text(frame)} must be {show(base_frame_id)} (or empty)")
    vector = np.array([message.vector.x, message.vector.y, message.vector.z], dtype=float)
    if not np.all(np.isfinite(vector)):
        raise ValueError(f"direction must be finite, got {show(vector.tolist())}")
    if not np.any(vector != 0.0):
        raise ValueError("direction must be non-zero, got [0.0, 0.0, 0.0]")
    return vector


def joint_trajectory_message(
    start_time: float,
    times: ArrayLike,
    positions: ArrayLike,
    velocities: ArrayLike,
    accelerations: ArrayLike,
    joint_names: Sequence[str],
    frame_id: str = "",
) -> JointTrajectory:
    """A ``trajectory_msgs/JointTrajectory`` from arrays.

    Parameters
    ----------
    start_time : float
        ROS time (s) of ``time_from_start`` = 0, written to ``header.stamp``.
    times : array_like, shape (N,)
        Seconds from the start.
    positions, velocities, accelerations : array_like, shape (N, J)
        rad, rad/s, rad/s^2, columns in the order of ``joint_names``.
    joint_names : sequence of str, length J
    frame_id : str
        ``header.frame_id``.
    """
    message = JointTrajectory()
    message.header.stamp = time_from_seconds(start_time)
    message.header.frame_id = frame_id
    message.joint_names = list(joint_names)
    nanoseconds = np.rint(np.asarray(times, dtype=float) * _NANO).astype(np.int64)
    seconds = (nanoseconds // _NANO).tolist()
    remainder = (nanoseconds % _NANO).tolist()
    position_rows = np.asarray(positions, dtype=float).tolist()
    velocity_rows = np.asarray(velocities, dtype=float).tolist()
    acceleration_rows = np.asarray(accelerations, dtype=float).tolist()
    message.points = [
        JointTrajectoryPoint(
            positions=p, velocities=v, accelerations=a, time_from_start=Duration(sec=s, nanosec=n)
        )
        for p, v, a, s, n in zip(position_rows, velocity_rows, acceleration_rows, seconds, remainder)
    ]
    return message


def joint_state_message(
    names: Sequence[str], positions: ArrayLike, stamp: Time, velocities: ArrayLike | None = None,
    efforts: ArrayLike | None = None,
) -> JointState:
    """A ``sensor_msgs/JointState`` (non-finite entries are published as NaN: unknown).

    ``velocities`` and ``efforts`` are optional (empty fields when None).
    """
    message = JointState()
    message.header.stamp = stamp
    message.name = list(names)
    message.position = [float(v) for v in np.asarray(positions, dtype=float).reshape(-1)]
    if velocities is not None:
        message.velocity = [float(v) for v in np.asarray(velocities, dtype=float).reshape(-1)]
    if efforts is not None:
        message.effort = [float(v) for v in np.asarray(efforts, dtype=float).reshape(-1)]
    return message


def quaternion_from_rotation(rotation: ArrayLike) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (3, 3), ``w >= 0``."""
    m = np.asarray(rotation, dtype=float).reshape(3, 3)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    # Shepperd's method: divide by the largest of the four candidates for accuracy.
    candidates = [trace, m[0, 0], m[1, 1], m[2, 2]]
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif k == 1:
        s = 2.0 * math.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0))
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif k == 2:
        s = 2.0 * math.sqrt(max(1.0 - m[0, 0] + m[1, 1] - m[2, 2], 0.0))
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 - m[0, 0] - m[1, 1] + m[2, 2], 0.0))
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    sign = 1.0 if w >= 0.0 else -1.0
    return (sign * x / norm, sign * y / norm, sign * z / norm, sign * w / norm)


def pose_stamped_message(
    distal_center: ArrayLike, distal_rotation: ArrayLike, frame_id: str, stamp: Time
) -> PoseStamped:
    """The distal plate's pose in the base frame.

    Parameters
    ----------
    distal_center : array_like, shape (3,)
        ``P`` in the base frame (length unit).
    distal_rotation : array_like, shape (3, 3)
        Columns ``x_D, y_D, z_D`` of the distal frame in the base frame.
    """
    message = PoseStamped()
    message.header.stamp = stamp
    message.header.frame_id = frame_id
    x, y, z = (float(v) for v in np.asarray(distal_center, dtype=float).reshape(3))
    message.pose.position.x, message.pose.position.y, message.pose.position.z = x, y, z
    qx, qy, qz, qw = quaternion_from_rotation(distal_rotation)
    orientation = message.pose.orientation
    orientation.x, orientation.y, orientation.z, orientation.w = qx, qy, qz, qw
    return message


def _points(rows: NDArray[np.float64]) -> list[Point]:
    return [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in rows]


def _marker(marker_type: int, marker_id: int, frame_id: str, stamp: Time, scale: float,
            color: tuple[float, ...]) -> Marker:
    marker = Marker()
    marker.header.frame_id = frame_id
    marker.header.stamp = stamp
    marker.ns = "canfield"
    marker.id = marker_id
    marker.type = marker_type
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = scale
    marker.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3])
    return marker


def mechanism_markers(
    base_hinges: ArrayLike,
    midpoints: ArrayLike,
    distal_hinges: ArrayLike,
    distal_center: ArrayLike,
    pointing: ArrayLike,
    frame_id: str,
    stamp: Time,
    link_length: float,
) -> MarkerArray:
    """RViz drawing of the closed chain from the forward kinematics (no URDF needed).

    Parameters
    ----------
    base_hinges, midpoints, distal_hinges : array_like, shape (3, 3)
        ``B_i``, ``M_i``, ``D_i`` (rows) in the base frame.
    distal_center : array_like, shape (3,)
        ``P``.
    pointing : array_like, shape (3,)
        Unit pointing vector ``a``.
    frame_id : str
        Base frame id.
    stamp : builtin_interfaces/Time
    link_length : float
        ``l``, sets the line widths and the arrow length.

    Returns
    -------
    visualization_msgs/MarkerArray
        Markers 0 base plate, 1 distal plate (line strips), 2 links (line list),
        3 joints (sphere list), 4 pointing arrow.
    """
    b = np.asarray(base_hinges, dtype=float).reshape(3, 3)
    m = np.asarray(midpoints, dtype=float).reshape(3, 3)
    d = np.asarray(distal_hinges, dtype=float).reshape(3, 3)
    p = np.asarray(distal_center, dtype=float).reshape(3)
    a = np.asarray(pointing, dtype=float).reshape(3)
    width = 0.04 * link_length
    base = _marker(Marker.LINE_STRIP, 0, frame_id, stamp, width, (0.5, 0.5, 0.5, 1.0))
    base.points = _points(np.vstack([b, b[:1]]))
    distal = _marker(Marker.LINE_STRIP, 1, frame_id, stamp, width, (0.2, 0.6, 1.0, 1.0))
    distal.points = _points(np.vstack([d, d[:1]]))
    links = _marker(Marker.LINE_LIST, 2, frame_id, stamp, 0.6 * width, (1.0, 0.6, 0.1, 1.0))
    links.points = _points(np.vstack([np.stack([b, m], axis=1).reshape(-1, 3),
                                      np.stack([m, d], axis=1).reshape(-1, 3)]))
    joints = _marker(Marker.SPHERE_LIST, 3, frame_id, stamp, 2.0 * width, (0.9, 0.9, 0.9, 1.0))
    joints.points = _points(np.vstack([b, m, d]))
    arrow = _marker(Marker.ARROW, 4, frame_id, stamp, width, (0.1, 0.9, 0.2, 1.0))
    arrow.scale.y = 2.0 * width
    arrow.scale.z = 3.0 * width
    arrow.points = _points(np.vstack([p, p + 0.5 * link_length * a]))
    return MarkerArray(markers=[base, distal, links, joints, arrow])


def received_time_ns(info: Mapping[str, Any] | None) -> int | None:
    """When the middleware received a message: ``received_timestamp`` of rclpy's message info.

    Parameters
    ----------
    info : mapping or None
        The second argument of a two-argument subscription callback.

    Returns
    -------
    int or None
        Nanoseconds of the system clock (:func:`time.time_ns`); None when the middleware
        gives no reception time.
    """
    if not info:
        return None
    stamp = info.get("received_timestamp", 0)
    return int(stamp) if stamp else None


def diagnostic_values(values: Mapping[str, object]) -> list[KeyValue]:
    """Key/value pairs; floats with full precision, arrays as ``[a, b, c]``."""
    pairs = []
    for key, value in values.items():
        if isinstance(value, (float, np.floating)):
            text = repr(float(value))
        elif isinstance(value, (list, tuple, np.ndarray)):
            text = "[" + ", ".join(repr(float(v)) for v in np.asarray(value, dtype=float).reshape(-1)) + "]"
        else:
            text = str(value)
        pairs.append(KeyValue(key=_capped(str(key), MAX_SUMMARY_CHARS), value=_capped(text)))
    return pairs


def vector_from_diagnostic_value(text: str) -> list[float]:
    """The floats of an array value written by :func:`diagnostic_values` (``[a, b, c]``).

    Raises
    ------
    ValueError
        If ``text`` is not such a list of numbers.
    """
    return [float(v) for v in text.strip().strip("[]").split(",")]


def float_from_diagnostic_value(text: str | None) -> float:
    """A number value of a diagnostic status as a float; NaN when it is missing (None) or
    not a number (e.g. ``never``)."""
    try:
        return float(text) if text is not None else math.nan
    except ValueError:
        return math.nan


def diagnostic_status(
    name: str, level: int, message: str, values: Mapping[str, object], hardware_id: str = ""
) -> DiagnosticStatus:
    """A ``diagnostic_msgs/DiagnosticStatus`` (level OK/WARN/ERROR/STALE as a byte).

    The message and every value are cut to :data:`MAX_DIAGNOSTIC_TEXT` characters, so that
    a status (often latched) stays small whatever text went into it.
    """
    return DiagnosticStatus(
        level=bytes([int(level)]),
        name=name,
        message=_capped(message),
        hardware_id=hardware_id,
        values=diagnostic_values(values),
    )
