"""Workspaces as ROS messages: sensor_msgs/PointCloud2 and visualization_msgs/Marker.

Message types only, no rclpy: these are the converters the fault monitor publishes with
and that subscribers (tests, the controller, tools) read back with. This module is the
workspace half of the package's message conversions; everything else (commands,
trajectories, joint states, poses, markers of the mechanism, diagnostics) is in
:mod:`canfield_ros.ros.ros_conversions`. It stays a module of its own because it is the only
converter that needs the workspace computations.

Each reachable pointing direction of a workspace becomes one point: the distal-plate
centre ``P = C + p·a`` in the base frame (``docs/kinematics-conventions.md``), with its
tilt, azimuth (rad) and plunge (m). For the reduced workspace (one motor stuck) the
plunge of a direction is fixed by the stuck arm; for the nominal workspace a direction is
reachable over an interval of plunges and the point sits at the interval's middle
(reachable, as the interval is convex) -- the summary's ``plunge_range`` gives the full
extent.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from numpy.typing import NDArray
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker

from canfield_ros.core.kinematics import direction_from_tilt_azimuth
from canfield_ros.core.workspace import NominalWorkspace, ReducedWorkspace, azimuth_extent
from canfield_ros.core.validation import show

__all__ = [
    "CLOUD_FIELDS",
    "workspace_points",
    "workspace_summary",
    "point_cloud_from_points",
    "points_from_point_cloud",
    "marker_from_points",
    "format_range",
]

#: Field names of the published clouds, in memory order (float32 each).
CLOUD_FIELDS = ("x", "y", "z", "tilt", "azimuth", "plunge")

_DTYPE = np.dtype([(name, "<f4") for name in CLOUD_FIELDS])
_POINT_STEP = _DTYPE.itemsize


def workspace_points(workspace: ReducedWorkspace | NominalWorkspace) -> NDArray[np.float64]:
    """Reachable points of a workspace, one row per reachable grid direction.

    Parameters
    ----------
    workspace : ReducedWorkspace or NominalWorkspace

    Returns
    -------
    ndarray, shape (n, 6)
        Columns ``x, y, z`` (distal-plate centre, base frame, m), ``tilt, azimuth``
        (rad), ``plunge`` (m); rows in grid order (tilt-major).
    """
    tilt, azimuth = workspace.grid.tilt_azimuth
    mask = workspace.reachable
    if isinstance(workspace, ReducedWorkspace):
        centre = workspace.distal_center[mask]
        plunge = workspace.plunge[mask]
    elif isinstance(workspace, NominalWorkspace):
        plunge = 0.5 * (workspace.plunge_lower[mask] + workspace.plunge_upper[mask])
        direction = direction_from_tilt_azimuth(tilt[mask], azimuth[mask])
        # P = C + p a with C = (0, 0, p).
        centre = plunge[:, None] * (direction + np.array([0.0, 0.0, 1.0]))
    else:
        raise ValueError(f"workspace = {type(workspace).__name__} is not a ReducedWorkspace "
                         "or NominalWorkspace")
    return np.column_stack([centre.reshape(-1, 3), tilt[mask], azimuth[mask], plunge])


def _range(values: NDArray[np.float64]) -> tuple[float, float] | None:
    return (float(values.min()), float(values.max())) if values.size else None


def workspace_summary(workspace: ReducedWorkspace | NominalWorkspace
                      ) -> dict[str, object]:
    """Reachable fraction and tilt, azimuth and plunge ranges of either workspace.

    For a :class:`ReducedWorkspace` these are its own ``extents``; for a
    :class:`NominalWorkspace` they are computed the same way (the plunge range spans
    every reachable plunge interval).

    Returns
    -------
    dict
        ``reachable_fraction`` (float, share of the upper hemisphere's solid angle) and
        ``tilt_range``, ``azimuth_range``, ``plunge_range``: ``(low, high)`` in rad
        (azimuth: an arc from low to high, which may cross ±π) or m, or None when
        nothing is reachable.
    """
    if isinstance(workspace, ReducedWorkspace):
        return {"reachable_fraction": workspace.reachable_fraction,
                "tilt_range": workspace.extents.get("tilt_range"),
                "azimuth_range": workspace.extents.get("azimuth_range"),
                "plunge_range": workspace.extents.get("plunge_range")}
    if not isinstance(workspace, NominalWorkspace):
        raise ValueError(f"workspace = {type(workspace).__name__} is not a ReducedWorkspace "
                         "or NominalWorkspace")
    tilt, azimuth = workspace.grid.tilt_azimuth
    mask = workspace.reachable
    plunge = _range(np.concatenate([workspace.plunge_lower[mask], workspace.plunge_upper[mask]]))
    return {"reachable_fraction": workspace.reachable_fraction,
            "tilt_range": _range(tilt[mask]),
            "azimuth_range": azimuth_extent(azimuth[mask],
                                            2.0 * np.pi / workspace.grid.azimuth.size),
            "plunge_range": plunge}


def format_range(extent: Sequence[float] | None) -> str:
    """``"low,high"`` with ``repr`` floats, or ``""`` for None (the fault values' format)."""
    if extent is None:
        return ""
    return ",".join(repr(float(value)) for value in extent)


def point_cloud_from_points(points: NDArray[np.float64], frame_id: str,
                            stamp: Time | None = None) -> PointCloud2:
    """An unordered PointCloud2 with float32 fields ``x, y, z, tilt, azimuth, plunge``.

    Parameters
    ----------
    points : ndarray, shape (n, 6)
        As from :func:`workspace_points`; ``n`` may be 0 (an empty cloud).
    frame_id : str
        Frame of ``x, y, z`` (the base frame).
    stamp : builtin_interfaces/Time, optional

    Returns
    -------
    sensor_msgs/PointCloud2
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != len(CLOUD_FIELDS):
        raise ValueError(f"points must have shape (n, {len(CLOUD_FIELDS)}), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points must be finite")
    record = np.empty(points.shape[0], dtype=_DTYPE)
    for column, name in enumerate(CLOUD_FIELDS):
        record[name] = points[:, column]
    cloud = PointCloud2()
    cloud.header.frame_id = frame_id
    if stamp is not None:
        cloud.header.stamp = stamp
    cloud.height = 1
    cloud.width = int(points.shape[0])
    cloud.fields = [PointField(name=name, offset=4 * k, datatype=PointField.FLOAT32, count=1)
                    for k, name in enumerate(CLOUD_FIELDS)]
    cloud.is_bigendian = False
    cloud.point_step = _POINT_STEP
    cloud.row_step = _POINT_STEP * cloud.width
    cloud.is_dense = True
    cloud.data = record.tobytes()
    return cloud


def points_from_point_cloud(cloud: PointCloud2) -> NDArray[np.float64]:
    """Read a cloud made by :func:`point_cloud_from_points` back, shape (n, 6).

    Raises
    ------
    ValueError
        If the cloud does not have the float32 fields ``x, y, z, tilt, azimuth, plunge``
        (any offsets), little endian.
    """
    if cloud.is_bigendian:
        raise ValueError("big-endian PointCloud2 is not supported")
    offsets = {f.name: f for f in cloud.fields}
    missing = [name for name in CLOUD_FIELDS if name not in offsets]
    if missing:
        raise ValueError(f"PointCloud2 lacks the fields {missing}")
    for name in CLOUD_FIELDS:
        if offsets[name].datatype != PointField.FLOAT32:
            raise ValueError(f"PointCloud2 field {show(name)} has datatype "
                             f"{offsets[name].datatype}, not FLOAT32")
    count = cloud.width * cloud.height
    dtype = np.dtype({"names": list(CLOUD_FIELDS), "formats": ["<f4"] * len(CLOUD_FIELDS),
                      "offsets": [offsets[name].offset for name in CLOUD_FIELDS],
                      "itemsize": cloud.point_step})
    record = np.frombuffer(bytes(cloud.data), dtype=dtype, count=count)
    return np.column_stack([record[name].astype(np.float64) for name in CLOUD_FIELDS]) \
        if count else np.zeros((0, len(CLOUD_FIELDS)))


def marker_from_points(points: NDArray[np.float64], frame_id: str, stamp: Time | None = None,
                       *, namespace: str = "workspace",
                       color: tuple[float, float, float, float] = (0.1, 0.7, 0.2, 0.8),
                       scale: float = 0.002) -> Marker:
    """A POINTS marker of the distal-plate centres (RViz).

    Parameters
    ----------
    points : ndarray, shape (n, 6) or (n, 3)
        Only ``x, y, z`` are used; may be empty.
    frame_id : str
    stamp : builtin_interfaces/Time, optional
    namespace : str
        Marker namespace; the id is always 0, so each message replaces the last.
    color : (r, g, b, a)
        In [0, 1].
    scale : float
        Point width and height, m (> 0).

    Returns
    -------
    visualization_msgs/Marker
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must have shape (n, >=3), got {points.shape}")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale = {show(scale)} must be > 0 m")
    marker = Marker()
    marker.header.frame_id = frame_id
    if stamp is not None:
        marker.header.stamp = stamp
    marker.ns = namespace
    marker.id = 0
    marker.type = Marker.POINTS
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = float(scale)
    marker.color = ColorRGBA(r=float(color[0]), g=float(color[1]), b=float(color[2]),
                             a=float(color[3]))
    marker.frame_locked = False
    marker.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points[:, :3]]
    return marker
