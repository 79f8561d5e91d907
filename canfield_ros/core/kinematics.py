"""Closed-form kinematics of the Canfield joint.

Every frame, angle and branch follows ``docs/kinematics-conventions.md`` (a copy of the
project's shared conventions). In short:

* base frame: origin at the base-plate centre, ``z`` toward the distal plate, ``x`` toward
  base hinge 1; hinge ``i`` at ``B_i = r u_i`` with ``u_i = (cos a_i, sin a_i, 0)``,
  ``a_i = (i - 1) 120 deg`` and ``r = b / sqrt(3)``;
* base angle ``theta_i``: ``M_i = B_i + l (-cos theta_i u_i + sin theta_i z)``;
* the distal plate is the mirror image of the base plate in the plane ``Pi`` through the
  three midpoints ``M_i`` (``Pi = {x : n.x = c}``, ``n_z > 0``);
* plunge ``p = c / n_z``, pointing ``a = 2 n_z n - z``, tilt ``= acos(a_z)``, azimuth
  ``= atan2(a_y, a_x)``, distal centre ``P = C + p a`` with ``C = (0, 0, p)``.

All functions are vectorised: a pose is the last axis of length 3 (``(..., 3)``), so one
pose or any stack of poses can be passed. Angles are radians, lengths are in the unit of
the geometry. Arms and motors are numbered 1, 2, 3 as in the conventions.

Unreachable poses are never returned as numbers: their entries are ``nan`` and a failure
or degeneracy code says why (see :class:`Failure` and :class:`TppDegeneracy`). Malformed
input (non-finite values, wrong shapes, angles outside their domain, bad arm numbers)
raises :class:`ValueError` naming the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from canfield_ros.core.validation import finite_array, positive, show

__all__ = [
    "ARM_COUNT",
    "KNEE_OUT",
    "KNEE_IN",
    "BRANCH_COMBINATIONS",
    "Failure",
    "TppDegeneracy",
    "Geometry",
    "Limits",
    "ForwardKinematics",
    "ArmCircle",
    "InverseKinematics",
    "BranchSolutions",
    "TppResult",
    "TppConfigurations",
    "base_hinges",
    "hinge_directions",
    "hinge_axes",
    "midpoints",
    "mirror_normal",
    "arm_sine",
    "arm_circle",
    "direction_from_tilt_azimuth",
    "tilt_azimuth_from_direction",
    "forward_kinematics",
    "pointing_from_base_angles",
    "base_angles_from_pointing",
    "all_base_angle_branches",
    "tpp_from_base_angles",
    "base_angles_from_tpp",
    "pointing_from_tpp",
    "tpp_from_pointing",
    "reach_margin",
    "singularity_measures",
    "pointing_rows_unchecked",
    "knee_out_base_angles_unchecked",
    "singularity_measures_unchecked",
    "inspect_base_angles_scalar",
    "knee_out_base_angles_from_tpp_scalar",
    "pointing_jacobian",
    "condition_number",
    "constant_plunge_path",
    "describe_failure",
]

ARM_COUNT = 3
KNEE_OUT = 0
"""Branch code of the knee-out root (midpoint farther from the z axis)."""
KNEE_IN = 1
"""Branch code of the knee-in root."""

BRANCH_COMBINATIONS: NDArray[np.int64] = np.array(
    [[(k >> (2 - i)) & 1 for i in range(ARM_COUNT)] for k in range(2**ARM_COUNT)],
    dtype=np.int64,
)
"""All eight branch combinations, shape (8, 3); row 0 is knee-out on every arm."""

_TWO_PI = 2.0 * np.pi
# Relative tolerance (times the link length) under which a circle radius, a distance or
# a normal component counts as zero: well above round-off of the closed forms (~1e-15 l)
# and far below any physically meaningful size.
_DEGENERACY_TOL = 1e-10


class Failure(IntEnum):
    """Why an arm cannot take a requested pose (per-arm code, 0 = reachable)."""

    NONE = 0
    """The arm reaches the mirror plane within every limit."""
    FULL_REACH = 1
    """The mirror plane is beyond the arm's full reach (no real base angle)."""
    MOTOR_LIMIT = 2
    """The base angle on the requested branch lies outside the motor's limits."""
    PLUNGE_LIMIT = 3
    """The plunge lies outside the plunge limits."""
    TILT_RANGE = 4
    """The tilt is 180 degrees: there is no mirror plane with ``n_z > 0``."""


_FAILURE_TEXT = {
    Failure.NONE: "reachable",
    Failure.FULL_REACH: "beyond full reach",
    Failure.MOTOR_LIMIT: "outside the motor limits",
    Failure.PLUNGE_LIMIT: "plunge outside the plunge limits",
    Failure.TILT_RANGE: "tilt of 180 deg has no mirror plane",
}


class TppDegeneracy(IntEnum):
    """Why ``phi`` of the (theta, p, phi) scheme is undefined (0 = defined)."""

    NONE = 0
    CIRCLE_IS_POINT = 1
    """The l-sphere about ``M_k`` and the d-sphere about ``C`` touch in one point."""
    SPHERES_COINCIDE = 2
    """``d = l`` and ``M_k = C``: the spheres coincide, every point is a solution."""
    PHI_AT_HINGE = 3
    """``phi = +-pi``: the distal hinge ``D_k`` would sit on the base hinge ``B_k``."""
    NO_MIRROR_PLANE = 4
    """The bisector plane of ``B_k D_k`` is vertical or the pose has no mirror plane."""


def describe_failure(failure: ArrayLike) -> str:
    """Return a one-line reason for per-arm failure codes of one pose.

    Parameters
    ----------
    failure : array_like of int, shape (3,)
        Per-arm :class:`Failure` codes, as in :attr:`InverseKinematics.failure`.

    Returns
    -------
    str
        For example ``"arm 2: beyond full reach; arm 3: outside the motor limits"``, or
        ``"reachable"``.
    """
    codes = np.asarray(failure, dtype=np.int64).reshape(-1)
    if codes.shape != (ARM_COUNT,):
        raise ValueError(f"failure must hold {ARM_COUNT} codes, got shape {codes.shape}")
    if np.all(codes == Failure.PLUNGE_LIMIT):
        return _FAILURE_TEXT[Failure.PLUNGE_LIMIT]
    if np.all(codes == Failure.TILT_RANGE):
        return _FAILURE_TEXT[Failure.TILT_RANGE]
    parts = [
        f"arm {i + 1}: {_FAILURE_TEXT[Failure(int(c))]}" for i, c in enumerate(codes) if c
    ]
    return "; ".join(parts) if parts else _FAILURE_TEXT[Failure.NONE]


# --------------------------------------------------------------------------------------
# Geometry and limits
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Geometry:
    """Dimensions of a Canfield joint.

    Parameters
    ----------
    b : float
        Straight-line distance between any two hinges of the same plate (length unit).
    l : float
        Length of each of the two links of an arm (same unit).
    """

    b: float
    l: float  # noqa: E741 - the conventions' name for the link length

    def __post_init__(self) -> None:
        object.__setattr__(self, "b", positive("b", self.b))
        object.__setattr__(self, "l", positive("l", self.l))

    @property
    def r(self) -> float:
        """Circumradius of the hinge triangle, ``b / sqrt(3)``."""
        return self.b / np.sqrt(3.0)


@dataclass(frozen=True)
class Limits:
    """Motor and plunge limits.

    Parameters
    ----------
    motor_lower, motor_upper : sequence of float, length 3
        Per-motor base-angle limits in radians, ``0 <= lower < upper <= 2 pi`` (base angles
        are compared in ``[0, 2 pi)``).
    plunge_lower, plunge_upper : float
        Plunge limits in the geometry's length unit, ``0 < lower < upper``; checked against
        ``l`` by :meth:`check_geometry` (plunge lies in ``(0, l]``).
    """

    motor_lower: tuple[float, float, float]
    motor_upper: tuple[float, float, float]
    plunge_lower: float
    plunge_upper: float

    def __post_init__(self) -> None:
        lower = np.asarray(self.motor_lower, dtype=float)
        upper = np.asarray(self.motor_upper, dtype=float)
        for name, values in (("motor_lower", lower), ("motor_upper", upper)):
            if values.shape != (ARM_COUNT,):
                raise ValueError(f"{name} must hold 3 angles, got {show(values.tolist())}")
            if not np.all(np.isfinite(values)):
                raise ValueError(f"{name} must be finite, got {show(values.tolist())}")
        if np.any(lower < 0.0) or np.any(upper > _TWO_PI) or np.any(lower >= upper):
            raise ValueError(
                "motor limits must satisfy 0 <= lower < upper <= 2*pi, got "
                f"lower={show(lower.tolist())}, upper={show(upper.tolist())}"
            )
        plunge_lower = positive("plunge_lower", self.plunge_lower)
        plunge_upper = positive("plunge_upper", self.plunge_upper)
        if plunge_lower >= plunge_upper:
            raise ValueError(
                f"plunge_lower={show(plunge_lower)} must be below plunge_upper={show(plunge_upper)}"
            )
        object.__setattr__(self, "motor_lower", tuple(float(v) for v in lower))
        object.__setattr__(self, "motor_upper", tuple(float(v) for v in upper))
        object.__setattr__(self, "plunge_lower", plunge_lower)
        object.__setattr__(self, "plunge_upper", plunge_upper)

    def check_geometry(self, geometry: Geometry) -> "Limits":
        """Raise ValueError unless the plunge limits lie inside ``(0, l]``; return self."""
        if self.plunge_upper > geometry.l * (1.0 + 1e-12):
            raise ValueError(
                f"plunge_upper={show(self.plunge_upper)} exceeds the link length l={show(geometry.l)}"
            )
        return self

    @property
    def lower(self) -> NDArray[np.float64]:
        """Motor lower limits as an array, shape (3,)."""
        return np.asarray(self.motor_lower)

    @property
    def upper(self) -> NDArray[np.float64]:
        """Motor upper limits as an array, shape (3,)."""
        return np.asarray(self.motor_upper)


# --------------------------------------------------------------------------------------
# Input validation helpers
# --------------------------------------------------------------------------------------


def _as_poses(name: str, values: ArrayLike) -> NDArray[np.float64]:
    """Return ``values`` as a float array of shape (..., 3), rejecting bad input."""
    return finite_array(name, values, last=ARM_COUNT)


def _check_arm(arm: int, name: str = "arm") -> int:
    if isinstance(arm, bool) or not isinstance(arm, (int, np.integer)):
        raise ValueError(f"{name} must be 1, 2 or 3, got {show(arm)}")
    if not 1 <= int(arm) <= ARM_COUNT:
        raise ValueError(f"{name} must be 1, 2 or 3, got {show(arm)}")
    return int(arm) - 1


def _as_branches(branches: int | Sequence[int] | NDArray[np.int64]) -> NDArray[np.int64]:
    array = np.asarray(branches)
    if array.ndim == 0:
        array = np.full(ARM_COUNT, array)
    if array.shape[-1:] != (ARM_COUNT,) or not np.all(np.isin(array, (KNEE_OUT, KNEE_IN))):
        raise ValueError(
            f"branches must be KNEE_OUT (0) or KNEE_IN (1), one per arm, got {show(branches)}"
        )
    return array.astype(np.int64)


def _wrap_to_2pi(angle: NDArray[np.float64]) -> NDArray[np.float64]:
    wrapped = np.mod(angle, _TWO_PI)
    # np.mod can return 2*pi itself for tiny negative inputs.
    return np.where(wrapped >= _TWO_PI, 0.0, wrapped)


# --------------------------------------------------------------------------------------
# Fixed points of the mechanism
# --------------------------------------------------------------------------------------

_HINGE_AZIMUTHS = np.arange(ARM_COUNT) * (_TWO_PI / ARM_COUNT)
_U = np.stack([np.cos(_HINGE_AZIMUTHS), np.sin(_HINGE_AZIMUTHS), np.zeros(3)], axis=-1)
_T = np.stack([-np.sin(_HINGE_AZIMUTHS), np.cos(_HINGE_AZIMUTHS), np.zeros(3)], axis=-1)
_Z = np.array([0.0, 0.0, 1.0])


def hinge_directions() -> NDArray[np.float64]:
    """Unit vectors ``u_i`` from the base centre toward each base hinge, shape (3, 3)."""
    return _U.copy()


def hinge_axes() -> NDArray[np.float64]:
    """Hinge axes ``t_i = z x u_i`` (rows), shape (3, 3)."""
    return _T.copy()


def base_hinges(geometry: Geometry) -> NDArray[np.float64]:
    """Base hinge positions ``B_i = r u_i`` in the base frame (rows), shape (3, 3)."""
    return geometry.r * _U


def midpoints(geometry: Geometry, base_angles: ArrayLike) -> NDArray[np.float64]:
    """Spherical-joint positions ``M_i`` for given base angles.

    Parameters
    ----------
    geometry : Geometry
    base_angles : array_like, shape (..., 3)
        ``(theta_1, theta_2, theta_3)`` in radians.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``M_i`` in the base frame; axis -2 is the arm, axis -1 the coordinate.
    """
    theta = _as_poses("base_angles", base_angles)
    return _midpoints(geometry, theta)


def _midpoints(geometry: Geometry, theta: NDArray[np.float64]) -> NDArray[np.float64]:
    radial = geometry.r - geometry.l * np.cos(theta)
    height = geometry.l * np.sin(theta)
    return radial[..., None] * _U + height[..., None] * _Z


def direction_from_tilt_azimuth(tilt: ArrayLike, azimuth: ArrayLike) -> NDArray[np.float64]:
    """Unit pointing vector from tilt and azimuth.

    Parameters
    ----------
    tilt, azimuth : array_like
        Radians; broadcast together.

    Returns
    -------
    ndarray, shape (..., 3)
        ``(sin t cos a, sin t sin a, cos t)`` in the base frame.
    """
    tilt = np.asarray(tilt, dtype=float)
    azimuth = np.asarray(azimuth, dtype=float)
    sin_tilt = np.sin(tilt)
    return np.stack(
        np.broadcast_arrays(sin_tilt * np.cos(azimuth), sin_tilt * np.sin(azimuth), np.cos(tilt)),
        axis=-1,
    )


def tilt_azimuth_from_direction(
    direction: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tilt and azimuth of a direction of any non-zero length.

    Parameters
    ----------
    direction : array_like, shape (..., 3)
        Direction in the base frame.

    Returns
    -------
    tilt, azimuth : ndarray, shape (...)
        Radians; tilt in ``[0, pi]``, azimuth in ``(-pi, pi]`` (0 at tilt 0).
    """
    vector = _as_poses("direction", direction)
    norm = np.linalg.norm(vector, axis=-1)
    if np.any(norm == 0.0):
        raise ValueError(f"direction must be non-zero, got {show(vector.tolist())}")
    horizontal = np.hypot(vector[..., 0], vector[..., 1])
    tilt = np.arctan2(horizontal, vector[..., 2])
    azimuth = np.arctan2(vector[..., 1], vector[..., 0])
    return tilt, azimuth


def mirror_normal(tilt: NDArray[np.float64], azimuth: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit normal ``n`` of the mirror plane for a pointing direction (n = unit(a + z)).

    Parameters
    ----------
    tilt, azimuth : ndarray, shape (...)
        Pointing direction ``a`` (rad), see :func:`direction_from_tilt_azimuth`.

    Returns
    -------
    ndarray, shape (..., 3)
        ``n`` in the base frame; the distal plate is the base plate mirrored in the
        plane through ``plunge n / 2`` with normal ``n``.
    """
    half = 0.5 * tilt
    sin_half = np.sin(half)
    return np.stack(
        [sin_half * np.cos(azimuth), sin_half * np.sin(azimuth), np.cos(half)], axis=-1
    )


def _tilt_azimuth_from_normal(
    normal: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tilt and azimuth of ``a = 2 n_z n - z`` straight from ``n``.

    ``tilt = 2 atan2(|n_xy|, n_z)`` keeps full precision near tilt 0, where ``acos(a_z)``
    would lose half the digits.
    """
    tilt = 2.0 * np.arctan2(np.hypot(normal[..., 0], normal[..., 1]), normal[..., 2])
    azimuth = np.arctan2(normal[..., 1], normal[..., 0])
    return tilt, azimuth


# --------------------------------------------------------------------------------------
# Forward kinematics
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ForwardKinematics:
    """Result of :func:`forward_kinematics`. Leading shape ``...`` is the input's.

    Attributes
    ----------
    normal : ndarray, shape (..., 3)
        Unit normal ``n`` of the mirror plane, ``n_z > 0``.
    offset : ndarray, shape (...)
        ``c`` in ``Pi = {x : n.x = c}`` (length unit).
    tilt, azimuth, plunge : ndarray, shape (...)
        Pointing tilt and azimuth (rad) and plunge ``p`` (length unit).
    pointing : ndarray, shape (..., 3)
        Unit pointing vector ``a`` in the base frame.
    joint_center : ndarray, shape (..., 3)
        ``C = (0, 0, p)``.
    distal_center : ndarray, shape (..., 3)
        Distal plate centre ``P = C + p a``.
    distal_rotation : ndarray, shape (..., 3, 3)
        Rotation from the distal frame to the base frame, columns ``x_D, y_D, z_D``.
    base_hinges, midpoints, distal_hinges : ndarray, shape (..., 3, 3)
        ``B_i``, ``M_i``, ``D_i`` (axis -2 the arm), for drawing.
    valid : ndarray of bool, shape (...)
        False where the midpoints are collinear or the plane is vertical (no pose);
        the other fields are ``nan`` there.
    """

    normal: NDArray[np.float64]
    offset: NDArray[np.float64]
    tilt: NDArray[np.float64]
    azimuth: NDArray[np.float64]
    plunge: NDArray[np.float64]
    pointing: NDArray[np.float64]
    joint_center: NDArray[np.float64]
    distal_center: NDArray[np.float64]
    distal_rotation: NDArray[np.float64]
    base_hinges: NDArray[np.float64]
    midpoints: NDArray[np.float64]
    distal_hinges: NDArray[np.float64]
    valid: NDArray[np.bool_]

    @property
    def tilt_azimuth_plunge(self) -> NDArray[np.float64]:
        """``(tilt, azimuth, plunge)`` stacked, shape (..., 3)."""
        return np.stack([self.tilt, self.azimuth, self.plunge], axis=-1)


def forward_kinematics(geometry: Geometry, base_angles: ArrayLike) -> ForwardKinematics:
    """Pose of the joint for given base angles (closed form, any number of poses).

    Parameters
    ----------
    geometry : Geometry
    base_angles : array_like, shape (..., 3)
        ``(theta_1, theta_2, theta_3)`` in radians.

    Returns
    -------
    ForwardKinematics
        Mirror plane, pointing, plunge, distal plate pose and every joint point.

    Raises
    ------
    ValueError
        If ``base_angles`` is not finite or not of shape (..., 3).
    """
    theta = _as_poses("base_angles", base_angles)
    return _forward(geometry, theta)


def _forward(geometry: Geometry, theta: NDArray[np.float64]) -> ForwardKinematics:
    mid = _midpoints(geometry, theta)
    normal = np.cross(mid[..., 1, :] - mid[..., 0, :], mid[..., 2, :] - mid[..., 0, :])
    length = np.linalg.norm(normal, axis=-1)
    normal_z = normal[..., 2]
    # The plane is defined when the midpoints span it, and a pose exists when the plane
    # is not vertical (n_z > 0 after orientation).
    valid = (length > _DEGENERACY_TOL * geometry.l**2) & (
        np.abs(normal_z) > _DEGENERACY_TOL * np.maximum(length, np.finfo(float).tiny)
    )
    sign = np.where(normal_z < 0.0, -1.0, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = np.where(valid[..., None], normal * (sign / length)[..., None], np.nan)
    offset = np.einsum("...j,...j->...", normal, mid[..., 0, :])
    n_z = normal[..., 2]
    plunge = offset / n_z
    pointing = 2.0 * n_z[..., None] * normal - _Z
    tilt, azimuth = _tilt_azimuth_from_normal(normal)
    joint_center = plunge[..., None] * _Z
    distal_center = 2.0 * offset[..., None] * normal
    hinges = np.broadcast_to(geometry.r * _U, mid.shape)
    distances = np.einsum("...ij,...j->...i", hinges, normal) - offset[..., None]
    distal = hinges - 2.0 * distances[..., None] * normal[..., None, :]
    x_axis = distal[..., 0, :] - distal_center
    x_axis = x_axis / np.linalg.norm(x_axis, axis=-1, keepdims=True)
    y_axis = np.cross(pointing, x_axis)
    rotation = np.stack([x_axis, y_axis, pointing], axis=-1)
    return ForwardKinematics(
        normal=normal,
        offset=offset,
        tilt=tilt,
        azimuth=azimuth,
        plunge=plunge,
        pointing=pointing,
        joint_center=joint_center,
        distal_center=distal_center,
        distal_rotation=rotation,
        base_hinges=np.array(hinges),
        midpoints=mid,
        distal_hinges=distal,
        valid=valid,
    )


def pointing_from_base_angles(geometry: Geometry, base_angles: ArrayLike) -> NDArray[np.float64]:
    """``(tilt, azimuth, plunge)`` for given base angles, shape (..., 3).

    A thin, fast wrapper of :func:`forward_kinematics` (``nan`` where no pose exists).
    """
    single = _scalar_pose(base_angles)
    if single is not None:
        return _pointing_scalar(geometry, single)
    theta = _as_poses("base_angles", base_angles)
    return pointing_rows_unchecked(geometry, theta)


def pointing_rows_unchecked(geometry: Geometry, theta: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`pointing_from_base_angles` of a finite float array, not validated.

    Parameters
    ----------
    geometry : Geometry
    theta : ndarray, shape (..., 3)
        Base angles, rad; finite floats (not checked: the caller validated them).

    Returns
    -------
    ndarray, shape (..., 3)
        ``(tilt, azimuth, plunge)`` (rad, rad, geometry's length unit); ``nan`` rows where
        no pose exists.

    Notes
    -----
    The same closed form as :func:`_forward`, written per component: on small stacks
    numpy's per-call overhead (``np.cross``, ``einsum``, ``norm``) costs far more than the
    arithmetic, and the planner calls this for every inspection.
    """
    r, l = geometry.r, geometry.l
    radial = r - l * np.cos(theta)
    height = l * np.sin(theta)
    # M_i = (radial_i u_ix, radial_i u_iy, height_i).
    x, y = radial * _U[:, 0], radial * _U[:, 1]
    x0, y0, z0 = x[..., 0], y[..., 0], height[..., 0]
    ax, ay, az = x[..., 1] - x0, y[..., 1] - y0, height[..., 1] - z0
    bx, by, bz = x[..., 2] - x0, y[..., 2] - y0, height[..., 2] - z0
    nx = ay * bz - az * by
    ny = az * bx - ax * bz
    nz = ax * by - ay * bx
    if np.any(nz < 0.0):
        sign = np.where(nz < 0.0, -1.0, 1.0)
        nx, ny, nz = nx * sign, ny * sign, nz * sign
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    out = np.empty(theta.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        bad = ~(nz / length > _DEGENERACY_TOL)
        out[..., 2] = (nx * x0 + ny * y0 + nz * z0) / nz
    out[..., 0] = 2.0 * np.arctan2(np.hypot(nx, ny), nz)
    out[..., 1] = np.arctan2(ny, nx)
    if np.any(bad):
        out[bad] = np.nan
    return out


# --------------------------------------------------------------------------------------
# Inverse kinematics
# --------------------------------------------------------------------------------------


def arm_sine(
    geometry: Geometry, normal: NDArray[np.float64], offset: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-arm ``delta_i`` and ``s_i`` with ``sin(theta_i - delta_i) = s_i`` on ``Pi``.

    ``M_i`` lies on ``Pi`` iff ``A (r - l cos t) + N l sin t = c`` with ``A = n.u_i`` and
    ``N = n_z``, i.e. ``l R sin(t - delta) = c - A r`` with ``R = hypot(A, N)`` and
    ``delta = atan2(A, N)``.

    Parameters
    ----------
    geometry : Geometry
    normal : ndarray, shape (..., 3)
        Mirror-plane normal ``n`` (see :func:`mirror_normal`).
    offset : ndarray, shape (...)
        ``c``: the plane ``Pi`` is ``{x : n.x = c}`` (m).

    Returns
    -------
    delta, sine : ndarray, shape (..., 3)
        Per arm; ``|sine| > 1`` where the arm cannot reach ``Pi`` (NaN where ``n``
        makes the equation degenerate).
    """
    along = np.einsum("...j,ij->...i", normal, _U)  # A_i, shape (..., 3)
    n_z = normal[..., 2:3]
    delta = np.arctan2(along, n_z)
    scale = geometry.l * np.hypot(along, n_z)
    with np.errstate(invalid="ignore", divide="ignore"):
        sine = (offset[..., None] - along * geometry.r) / scale
    return delta, sine


def _roots(
    delta: NDArray[np.float64], sine: NDArray[np.float64], branch: NDArray[np.int64] | np.int64
) -> NDArray[np.float64]:
    """Base angle on a branch: knee-out ``pi + delta - asin s``, knee-in ``delta + asin s``.

    Knee-out is the root with the larger ``-cos theta``: the two roots differ in
    ``-cos theta`` by ``2 cos(delta) cos(asin s) >= 0`` since ``n_z > 0``.
    """
    alpha = np.arcsin(np.clip(sine, -1.0, 1.0))
    out = np.pi + delta - alpha  # in (0, 2 pi) already
    inner = _wrap_to_2pi(delta + alpha)
    return np.where(branch == KNEE_OUT, out, inner)


@dataclass(frozen=True)
class InverseKinematics:
    """Result of :func:`base_angles_from_pointing`. Leading shape ``...`` is the input's.

    Attributes
    ----------
    base_angles : ndarray, shape (..., 3)
        ``theta_i`` in ``[0, 2 pi)`` on the requested branches; ``nan`` where unreachable.
    reachable : ndarray of bool, shape (...)
        True where every arm reaches within every limit.
    failure : ndarray of int, shape (..., 3)
        Per-arm :class:`Failure` code; :func:`describe_failure` turns one row into text.
    reach_margin : ndarray, shape (..., 3)
        ``acos|s_i|`` in radians: half the angle between the arm's two roots, 0 at full
        reach; ``nan`` where the arm cannot reach.
    branches : ndarray of int, shape (..., 3)
        The branch used per arm.
    """

    base_angles: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    failure: NDArray[np.int64]
    reach_margin: NDArray[np.float64]
    branches: NDArray[np.int64]

    def reason(self, index: tuple[int, ...] = ()) -> str:
        """One-line reason for the pose at ``index`` (``()`` for a single pose)."""
        return describe_failure(self.failure[index])


def _check_pointing(pointing: ArrayLike) -> NDArray[np.float64]:
    pose = _as_poses("pointing", pointing)
    tilt = pose[..., 0]
    if np.any(tilt < 0.0) or np.any(tilt > np.pi):
        bad = tilt[(tilt < 0.0) | (tilt > np.pi)]
        raise ValueError(f"tilt must lie in [0, pi], got {show(bad.tolist())}")
    return pose


def _solve_arms(
    geometry: Geometry,
    pose: NDArray[np.float64],
    branches: NDArray[np.int64],
    limits: Limits | None,
) -> InverseKinematics:
    tilt, azimuth, plunge = pose[..., 0], pose[..., 1], pose[..., 2]
    normal = mirror_normal(tilt, azimuth)
    offset = plunge * normal[..., 2]
    delta, sine = arm_sine(geometry, normal, offset)
    with np.errstate(invalid="ignore"):
        tilt_failure = ~(normal[..., 2] > _DEGENERACY_TOL)
        reach_failure = ~(np.abs(sine) <= 1.0)
    theta = _roots(delta, sine, branches)
    failure = np.where(reach_failure, Failure.FULL_REACH, Failure.NONE).astype(np.int64)
    if limits is not None:
        outside = (theta < limits.lower) | (theta > limits.upper)
        failure = np.where((failure == 0) & outside, Failure.MOTOR_LIMIT, failure)
        bad_plunge = (plunge < limits.plunge_lower) | (plunge > limits.plunge_upper)
        failure = np.where(bad_plunge[..., None], Failure.PLUNGE_LIMIT, failure)
    failure = np.where(tilt_failure[..., None], Failure.TILT_RANGE, failure)
    reachable = np.all(failure == Failure.NONE, axis=-1)
    arm_ok = failure == Failure.NONE
    margin = np.where(
        arm_ok | (failure == Failure.MOTOR_LIMIT),
        np.arccos(np.clip(np.abs(sine), 0.0, 1.0)),
        np.nan,
    )
    base_angles = np.where(reachable[..., None], theta, np.nan)
    return InverseKinematics(
        base_angles=base_angles,
        reachable=reachable,
        failure=failure,
        reach_margin=margin,
        branches=np.broadcast_to(branches, failure.shape).copy(),
    )


# --------------------------------------------------------------------------------------
# Scalar fast paths: a single pose through numpy costs ~100 us of call overhead, which a
# 100 Hz-1 kHz control loop feels; the same formulas in plain floats cost a few us. The
# vectorised functions dispatch here for one well-formed pose and fall back to the array
# code (which also produces the error messages) for anything else.
# --------------------------------------------------------------------------------------

_UX = tuple(float(v) for v in _U[:, 0])
_UY = tuple(float(v) for v in _U[:, 1])


def _scalar_pose(values: object) -> tuple[float, float, float] | None:
    """Three finite floats when ``values`` is one pose, else None (use the array path)."""
    if isinstance(values, np.ndarray):
        if values.shape != (ARM_COUNT,) or values.dtype.kind not in "fiu":
            return None
        first, second, third = values.tolist()
    elif isinstance(values, (list, tuple)) and len(values) == ARM_COUNT:
        if not all(isinstance(v, (int, float, np.floating, np.integer)) for v in values):
            return None
        first, second, third = (float(v) for v in values)
    else:
        return None
    if not (math.isfinite(first) and math.isfinite(second) and math.isfinite(third)):
        return None
    return float(first), float(second), float(third)


def _scalar_branches(branches: object) -> tuple[int, int, int] | None:
    if isinstance(branches, (int, np.integer)) and not isinstance(branches, bool):
        code = int(branches)
        return (code, code, code) if code in (KNEE_OUT, KNEE_IN) else None
    if isinstance(branches, (list, tuple)) and len(branches) == ARM_COUNT:
        codes = tuple(int(b) for b in branches if isinstance(b, (int, np.integer)))
        if len(codes) == ARM_COUNT and all(c in (KNEE_OUT, KNEE_IN) for c in codes):
            return codes  # type: ignore[return-value]
    return None


def _pointing_scalar(geometry: Geometry, theta: tuple[float, float, float]) -> NDArray[np.float64]:
    r, l = geometry.r, geometry.l
    mids = []
    for i in range(ARM_COUNT):
        radial = r - l * math.cos(theta[i])
        mids.append((radial * _UX[i], radial * _UY[i], l * math.sin(theta[i])))
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = mids
    ax, ay, az = x1 - x0, y1 - y0, z1 - z0
    bx, by, bz = x2 - x0, y2 - y0, z2 - z0
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    if nz < 0.0:
        nx, ny, nz = -nx, -ny, -nz
    length = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not (length > 0.0 and nz / length > _DEGENERACY_TOL):
        return np.full(ARM_COUNT, np.nan)
    plunge = (nx * x0 + ny * y0 + nz * z0) / nz
    tilt = 2.0 * math.atan2(math.hypot(nx, ny), nz)
    return np.array([tilt, math.atan2(ny, nx), plunge])


def inspect_base_angles_scalar(
    geometry: Geometry, theta: Sequence[float]
) -> tuple[tuple[float, float, float], tuple[float, float, float], list[list[float]]] | None:
    """Pose, per-arm reach margins and the matrix whose condition number is the pointing
    Jacobian's, for one set of base angles, in plain floats.

    The arithmetic of :func:`pointing_from_base_angles` and
    :func:`singularity_measures_unchecked` for a single pose (the planner inspects a few
    poses at a time, where numpy's per-call overhead dominates).

    Parameters
    ----------
    geometry : Geometry
    theta : sequence of 3 float
        Base angles, rad; finite (not checked).

    Returns
    -------
    tuple or None
        ``((tilt, azimuth, plunge), (margin_1, margin_2, margin_3), matrix)``: the pose
        (rad, rad, length), the reach margins (rad, see :func:`reach_margin`) and a 3x3
        nested list whose condition number (ratio of its extreme singular values) is
        :func:`condition_number`'s. None when the pose does not exist or is at a
        singularity of the formulas (then the array functions decide).
    """
    r, l = geometry.r, geometry.l
    cos_t = [math.cos(t) for t in theta]
    sin_t = [math.sin(t) for t in theta]
    radial = [r - l * c for c in cos_t]
    height = [l * s for s in sin_t]
    x0, y0, z0 = radial[0] * _UX[0], radial[0] * _UY[0], height[0]
    ax, ay, az = radial[1] * _UX[1] - x0, radial[1] * _UY[1] - y0, height[1] - z0
    bx, by, bz = radial[2] * _UX[2] - x0, radial[2] * _UY[2] - y0, height[2] - z0
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    if nz < 0.0:
        nx, ny, nz = -nx, -ny, -nz
    length = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not (length > 0.0 and nz / length > _DEGENERACY_TOL):
        return None
    plunge = (nx * x0 + ny * y0 + nz * z0) / nz
    tilt = 2.0 * math.atan2(math.hypot(nx, ny), nz)
    azimuth = math.atan2(ny, nx)
    # The singularity measures of that pose (see singularity_measures_unchecked).
    half = 0.5 * tilt
    sin_half, n_z = math.sin(half), math.cos(half)
    cos_az, sin_az = math.cos(azimuth), math.sin(azimuth)
    if tilt >= 1e-3:
        f = sin_half / tilt
        g = (half * n_z - sin_half) / tilt**3
    else:
        f = 0.5 - tilt**2 / 48.0
        g = -1.0 / 24.0 + tilt**2 / 960.0
    v_x, v_y = tilt * cos_az, tilt * sin_az
    g_x, g_y = g * v_x, g * v_y
    half_f = -0.5 * f
    xx, yx, zx = f + g_x * v_x, g_y * v_x, half_f * v_x
    xy, yy, zy = g_x * v_y, f + g_y * v_y, half_f * v_y
    margins = []
    rows = []
    for i in range(ARM_COUNT):
        along = sin_half * cos_az * _UX[i] + sin_half * sin_az * _UY[i]
        sine = (plunge * n_z - along * r) / (l * math.hypot(along, n_z))
        margins.append(math.acos(min(abs(sine), 1.0)))
        f_theta = l * (sin_t[i] * along + cos_t[i] * n_z)
        if not abs(f_theta) > 1e-14 * l:
            return None
        r_x, r_y = radial[i] * _UX[i], radial[i] * _UY[i]
        lever = l * sin_t[i] - plunge
        rows.append([
            (r_x * xx + r_y * yx + lever * zx) / f_theta,
            (r_x * xy + r_y * yy + lever * zy) / f_theta,
            (-l * n_z) / f_theta,
        ])
    return (tilt, azimuth, plunge), (margins[0], margins[1], margins[2]), rows


def _inverse_scalar(
    geometry: Geometry,
    pose: tuple[float, float, float],
    branches: tuple[int, int, int],
    limits: Limits | None,
) -> InverseKinematics | None:
    tilt, azimuth, plunge = pose
    if not 0.0 <= tilt <= math.pi:
        return None
    half = 0.5 * tilt
    sin_half = math.sin(half)
    nx, ny, nz = sin_half * math.cos(azimuth), sin_half * math.sin(azimuth), math.cos(half)
    offset = plunge * nz
    r, l = geometry.r, geometry.l
    tilt_failure = not nz > _DEGENERACY_TOL
    plunge_failure = limits is not None and not (
        limits.plunge_lower <= plunge <= limits.plunge_upper
    )
    angles, failures, margins = [], [], []
    for i in range(ARM_COUNT):
        along = nx * _UX[i] + ny * _UY[i]
        delta = math.atan2(along, nz)
        scale = l * math.hypot(along, nz)
        sine = (offset - along * r) / scale if scale > 0.0 else math.inf
        if abs(sine) <= 1.0:
            alpha = math.asin(sine)
            failure = Failure.NONE
        else:
            alpha = math.copysign(0.5 * math.pi, sine) if math.isfinite(sine) else 0.0
            failure = Failure.FULL_REACH
        if branches[i] == KNEE_OUT:
            theta = math.pi + delta - alpha
        else:
            theta = (delta + alpha) % _TWO_PI
            if theta >= _TWO_PI:
                theta = 0.0
        if failure == Failure.NONE and limits is not None and not (
            limits.motor_lower[i] <= theta <= limits.motor_upper[i]
        ):
            failure = Failure.MOTOR_LIMIT
        if plunge_failure:
            failure = Failure.PLUNGE_LIMIT
        if tilt_failure:
            failure = Failure.TILT_RANGE
        margin = (
            math.acos(min(abs(sine), 1.0))
            if failure in (Failure.NONE, Failure.MOTOR_LIMIT)
            else math.nan
        )
        angles.append(theta)
        failures.append(int(failure))
        margins.append(margin)
    reachable = not any(failures)
    return InverseKinematics(
        base_angles=np.array(angles) if reachable else np.full(ARM_COUNT, np.nan),
        # A numpy bool scalar, as the vectorised solver's shape () result is; numpy's stubs
        # do not count a scalar as an NDArray of shape ().
        reachable=np.bool_(reachable),  # type: ignore[arg-type]
        failure=np.array(failures, dtype=np.int64),
        reach_margin=np.array(margins),
        branches=np.array(branches, dtype=np.int64),
    )


def knee_out_base_angles_unchecked(
    geometry: Geometry, pose: NDArray[np.float64], limits: Limits
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Knee-out base angles and reachability of valid poses, not validated.

    Equal to ``base_angles_from_pointing(geometry, pose, KNEE_OUT, limits)``'s
    ``base_angles`` and ``reachable`` without the failure codes, margins and the knee-in
    root: the planner solves every path sample with this and asks the full function only
    to explain a failure.

    Parameters
    ----------
    geometry : Geometry
    pose : ndarray, shape (N, 3)
        ``(tilt, azimuth, plunge)``, finite, tilt in ``[0, pi]`` (not checked).
    limits : Limits

    Returns
    -------
    base_angles : ndarray, shape (N, 3)
        rad; ``nan`` rows where unreachable.
    reachable : ndarray of bool, shape (N,)
        Every arm reaches the pose within the motor and plunge limits.
    """
    tilt, plunge = pose[:, 0], pose[:, 2]
    half = 0.5 * tilt
    sin_half, n_z = np.sin(half), np.cos(half)
    azimuth = pose[:, 1]
    along = (sin_half * np.cos(azimuth))[:, None] * _U[:, 0] + (sin_half * np.sin(azimuth))[:, None] * _U[:, 1]
    n_z3 = n_z[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        sine = ((plunge * n_z)[:, None] - along * geometry.r) / (geometry.l * np.hypot(along, n_z3))
        theta = np.pi + np.arctan2(along, n_z3) - np.arcsin(np.clip(sine, -1.0, 1.0))
        # Any failure (reach, motor limit, plunge limit, tilt) makes the pose unreachable.
        arm_ok = (np.abs(sine) <= 1.0) & (theta >= limits.lower) & (theta <= limits.upper)
    reachable = (
        np.all(arm_ok, axis=-1)
        & (n_z > _DEGENERACY_TOL)
        & (plunge >= limits.plunge_lower)
        & (plunge <= limits.plunge_upper)
    )
    if not np.all(reachable):
        theta[~reachable] = np.nan
    return theta, reachable


def base_angles_from_pointing(
    geometry: Geometry,
    pointing: ArrayLike,
    branches: int | Sequence[int] | NDArray[np.int64] = KNEE_OUT,
    limits: Limits | None = None,
) -> InverseKinematics:
    """Base angles that point the joint (closed form, any number of poses).

    Parameters
    ----------
    geometry : Geometry
    pointing : array_like, shape (..., 3)
        ``(tilt, azimuth, plunge)``: tilt in ``[0, pi]`` rad, azimuth rad, plunge in the
        geometry's unit.
    branches : int or array_like of int, shape (3,) or (..., 3)
        :data:`KNEE_OUT` (default, the operating branch) or :data:`KNEE_IN` per arm.
    limits : Limits, optional
        When given, motor and plunge limits are enforced and reported.

    Returns
    -------
    InverseKinematics
        Base angles (``nan`` where unreachable) and per-arm failure codes.

    Raises
    ------
    ValueError
        Non-finite input, wrong shape, tilt outside ``[0, pi]`` or a bad branch code.
    """
    single = _scalar_pose(pointing)
    codes = _scalar_branches(branches)
    if single is not None and codes is not None:
        fast = _inverse_scalar(geometry, single, codes, limits)
        if fast is not None:
            return fast
    pose = _check_pointing(pointing)
    return _solve_arms(geometry, pose, _as_branches(branches), limits)


@dataclass(frozen=True)
class BranchSolutions:
    """Every branch combination for a pose (see :func:`all_base_angle_branches`).

    Attributes
    ----------
    base_angles : ndarray, shape (..., 8, 3)
        Rows follow :data:`BRANCH_COMBINATIONS`; ``nan`` where that combination fails.
    reachable : ndarray of bool, shape (..., 8)
    failure : ndarray of int, shape (..., 8, 3)
    branches : ndarray of int, shape (8, 3)
    """

    base_angles: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    failure: NDArray[np.int64]
    branches: NDArray[np.int64]


def all_base_angle_branches(
    geometry: Geometry, pointing: ArrayLike, limits: Limits | None = None
) -> BranchSolutions:
    """All eight branch combinations of the inverse kinematics.

    Parameters
    ----------
    geometry : Geometry
    pointing : array_like, shape (..., 3)
        ``(tilt, azimuth, plunge)``.
    limits : Limits, optional

    Returns
    -------
    BranchSolutions
    """
    pose = _check_pointing(pointing)
    stacked = np.broadcast_to(pose[..., None, :], pose.shape[:-1] + BRANCH_COMBINATIONS.shape)
    result = _solve_arms(geometry, stacked, BRANCH_COMBINATIONS, limits)
    return BranchSolutions(
        base_angles=result.base_angles,
        reachable=result.reachable,
        failure=result.failure,
        branches=BRANCH_COMBINATIONS.copy(),
    )


# --------------------------------------------------------------------------------------
# The (theta, p, phi) scheme
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmCircle:
    """Circle K of arm k: centre q, radius rho, in-plane axes e1, e2; leading shape (...).

    Attributes
    ----------
    center : ndarray, shape (..., 3)
        Centre q (m, base frame).
    radius : ndarray, shape (...)
        Radius rho (m).
    e1, e2 : ndarray, shape (..., 3)
        Orthonormal axes of the circle's plane; ``e1`` points from q to the base hinge.
    degeneracy : ndarray of int, shape (...)
        :class:`TppDegeneracy` code per sample.
    """

    center: NDArray[np.float64]
    radius: NDArray[np.float64]
    e1: NDArray[np.float64]
    e2: NDArray[np.float64]
    degeneracy: NDArray[np.int64]


def arm_circle(
    geometry: Geometry, arm_index: int, theta: NDArray[np.float64], plunge: NDArray[np.float64]
) -> ArmCircle:
    """Circle K where sphere(M_k, l) meets sphere(C, d); both pass through B_k.

    Parameters
    ----------
    geometry : Geometry
    arm_index : int
        Arm k, 0-based.
    theta, plunge : ndarray, shape (...)
        Base angle theta_k (rad) and plunge p (m).

    Returns
    -------
    ArmCircle
        The circle on which arm k's distal hinge lies; shape (...).
    """
    u = _U[arm_index]
    hinge = geometry.r * u
    mid = (geometry.r - geometry.l * np.cos(theta))[..., None] * u + (
        geometry.l * np.sin(theta)
    )[..., None] * _Z
    center_c = plunge[..., None] * _Z
    axis = mid - center_c
    separation = np.linalg.norm(axis, axis=-1)
    d_squared = plunge**2 + geometry.r**2
    tol = _DEGENERACY_TOL * geometry.l
    coincide = separation <= tol
    safe = np.where(coincide, 1.0, separation)
    axis_unit = axis / safe[..., None]
    # Signed distance from C to the circle's plane along C->M_k.
    along = (d_squared - geometry.l**2 + separation**2) / (2.0 * safe)
    center = center_c + along[..., None] * axis_unit
    # rho = |q - B_k|: B_k lies on K by construction, and this form avoids the
    # cancellation of sqrt(d^2 - along^2) near tangency.
    to_center = center - hinge
    radius = np.linalg.norm(to_center, axis=-1)
    point = radius <= tol
    e1 = to_center / np.where(point, 1.0, radius)[..., None]
    e2 = np.broadcast_to(_T[arm_index], e1.shape)
    degeneracy = np.where(
        coincide,
        TppDegeneracy.SPHERES_COINCIDE,
        np.where(point, TppDegeneracy.CIRCLE_IS_POINT, TppDegeneracy.NONE),
    ).astype(np.int64)
    return ArmCircle(center=center, radius=radius, e1=e1, e2=np.array(e2), degeneracy=degeneracy)


@dataclass(frozen=True)
class TppResult:
    """``(theta, p, phi)`` of poses (see :func:`tpp_from_base_angles`).

    Attributes
    ----------
    tpp : ndarray, shape (..., 3)
        ``(theta, p, phi)``: theta = theta_k in ``[0, 2 pi)``, p the plunge, phi in
        ``(-pi, pi)``; the whole row is ``nan`` where ``degeneracy != 0``.
    degeneracy : ndarray of int, shape (...)
        :class:`TppDegeneracy` code.
    arm : int
        The reference arm (1, 2 or 3).
    """

    tpp: NDArray[np.float64]
    degeneracy: NDArray[np.int64]
    arm: int


def _phi_on_circle(circle: ArmCircle, distal_hinge: NDArray[np.float64]) -> NDArray[np.float64]:
    offset = distal_hinge - circle.center
    return np.arctan2(
        np.einsum("...j,...j->...", offset, circle.e2),
        np.einsum("...j,...j->...", offset, circle.e1),
    )


def _tpp_result(
    geometry: Geometry,
    arm_index: int,
    theta_k: NDArray[np.float64],
    plunge: NDArray[np.float64],
    distal_hinge: NDArray[np.float64],
    no_plane: NDArray[np.bool_],
) -> TppResult:
    with np.errstate(invalid="ignore"):
        circle = arm_circle(geometry, arm_index, theta_k, plunge)
        phi = _phi_on_circle(circle, distal_hinge)
        hinge = geometry.r * _U[arm_index]
        at_hinge = np.linalg.norm(distal_hinge - hinge, axis=-1) <= _DEGENERACY_TOL * geometry.l
    degeneracy = np.where(
        no_plane,
        TppDegeneracy.NO_MIRROR_PLANE,
        np.where(
            circle.degeneracy != 0,
            circle.degeneracy,
            np.where(at_hinge, TppDegeneracy.PHI_AT_HINGE, TppDegeneracy.NONE),
        ),
    ).astype(np.int64)
    tpp = np.stack([_wrap_to_2pi(theta_k), plunge, phi], axis=-1)
    tpp = np.where((degeneracy == 0)[..., None], tpp, np.nan)
    return TppResult(tpp=tpp, degeneracy=degeneracy, arm=arm_index + 1)


def tpp_from_base_angles(geometry: Geometry, base_angles: ArrayLike, arm: int = 1) -> TppResult:
    """``(theta, p, phi)`` relative to reference arm ``arm`` for given base angles.

    Parameters
    ----------
    geometry : Geometry
    base_angles : array_like, shape (..., 3)
        Radians.
    arm : int
        Reference arm k (1, 2 or 3).

    Returns
    -------
    TppResult
        ``nan`` rows with a degeneracy code where phi is undefined.
    """
    arm_index = _check_arm(arm)
    theta = _as_poses("base_angles", base_angles)
    fk = _forward(geometry, theta)
    return _tpp_result(
        geometry, arm_index, theta[..., arm_index], fk.plunge,
        fk.distal_hinges[..., arm_index, :], ~fk.valid,
    )


@dataclass(frozen=True)
class TppConfigurations:
    """Configurations for a ``(theta, p, phi)`` (see :func:`base_angles_from_tpp`).

    Attributes
    ----------
    base_angles : ndarray, shape (..., 4, 3)
        Up to four configurations; axis -2 runs over the branch pairs of the two other
        arms in :attr:`branches` order; ``nan`` where a configuration does not exist.
    valid : ndarray of bool, shape (..., 4)
    failure : ndarray of int, shape (..., 4, 3)
        Per-arm :class:`Failure` code of each configuration (the reference arm is only
        checked against its motor limits and the plunge limits).
    degeneracy : ndarray of int, shape (...)
        :class:`TppDegeneracy` code; all four configurations are ``nan`` where non-zero.
    branches : ndarray of int, shape (4, 3)
        Branch per arm of each configuration; ``-1`` for the reference arm, whose base
        angle is given.
    pointing : ndarray, shape (..., 3)
        ``(tilt, azimuth, plunge)`` shared by all four configurations.
    arm : int
        The reference arm.
    """

    base_angles: NDArray[np.float64]
    valid: NDArray[np.bool_]
    failure: NDArray[np.int64]
    degeneracy: NDArray[np.int64]
    branches: NDArray[np.int64]
    pointing: NDArray[np.float64]
    arm: int


def _check_tpp(tpp: ArrayLike) -> NDArray[np.float64]:
    values = _as_poses("tpp", tpp)
    phi = values[..., 2]
    if np.any(np.abs(phi) > np.pi):
        raise ValueError(f"phi must lie in [-pi, pi], got {show(phi[np.abs(phi) > np.pi].tolist())}")
    return values


def _plane_from_tpp(
    geometry: Geometry, arm_index: int, values: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """Mirror plane (n, c), degeneracy and D_k for (theta, p, phi) of arm k."""
    theta_k, plunge, phi = values[..., 0], values[..., 1], values[..., 2]
    circle = arm_circle(geometry, arm_index, theta_k, plunge)
    distal = circle.center + circle.radius[..., None] * (
        np.cos(phi)[..., None] * circle.e1 + np.sin(phi)[..., None] * circle.e2
    )
    hinge = geometry.r * _U[arm_index]
    chord = distal - hinge
    length = np.linalg.norm(chord, axis=-1)
    tol = _DEGENERACY_TOL * geometry.l
    at_hinge = (length <= tol) | (np.abs(phi) >= np.pi)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = chord / length[..., None]
        normal = normal * np.where(normal[..., 2:] < 0.0, -1.0, 1.0)
        offset = np.einsum("...j,...j->...", normal, 0.5 * (distal + hinge))
        vertical = ~(normal[..., 2] > _DEGENERACY_TOL)
    degeneracy = np.where(
        circle.degeneracy != 0,
        circle.degeneracy,
        np.where(
            at_hinge,
            TppDegeneracy.PHI_AT_HINGE,
            np.where(vertical, TppDegeneracy.NO_MIRROR_PLANE, TppDegeneracy.NONE),
        ),
    ).astype(np.int64)
    return normal, offset, degeneracy, distal


_TPP_BRANCH_PAIRS = np.array([[KNEE_OUT, KNEE_OUT], [KNEE_OUT, KNEE_IN],
                              [KNEE_IN, KNEE_OUT], [KNEE_IN, KNEE_IN]], dtype=np.int64)


def base_angles_from_tpp(
    geometry: Geometry, tpp: ArrayLike, arm: int = 1, limits: Limits | None = None
) -> TppConfigurations:
    """Every configuration for ``(theta, p, phi)`` relative to reference arm ``arm``.

    Parameters
    ----------
    geometry : Geometry
    tpp : array_like, shape (..., 3)
        ``(theta, p, phi)``: theta = theta_k (rad), p the plunge, phi in ``[-pi, pi]``
        (``+-pi`` is reported as :attr:`TppDegeneracy.PHI_AT_HINGE`).
    arm : int
        Reference arm k (1, 2 or 3).
    limits : Limits, optional
        When given, motor and plunge limits are enforced.

    Returns
    -------
    TppConfigurations
        At most four configurations (two roots for each of the two other arms).

    Raises
    ------
    ValueError
        Non-finite input, wrong shape, ``|phi| > pi`` or a bad arm number.
    """
    arm_index = _check_arm(arm)
    values = _check_tpp(tpp)
    normal, offset, degeneracy, _ = _plane_from_tpp(geometry, arm_index, values)
    theta_k = _wrap_to_2pi(values[..., 0])
    plunge = values[..., 1]
    delta, sine = arm_sine(geometry, normal, offset)
    others = [i for i in range(ARM_COUNT) if i != arm_index]
    branches = np.full((4, ARM_COUNT), -1, dtype=np.int64)
    branches[:, others] = _TPP_BRANCH_PAIRS
    branch_for_roots = np.where(branches < 0, KNEE_OUT, branches)
    with np.errstate(invalid="ignore"):
        theta = _roots(delta[..., None, :], sine[..., None, :], branch_for_roots)
        reach_failure = ~(np.abs(sine) <= 1.0)
    theta[..., arm_index] = theta_k[..., None]
    failure = np.where(reach_failure[..., None, :], Failure.FULL_REACH, Failure.NONE)
    failure = np.broadcast_to(failure, theta.shape).copy()
    failure[..., arm_index] = Failure.NONE
    if limits is not None:
        outside = (theta < limits.lower) | (theta > limits.upper)
        failure = np.where((failure == 0) & outside, Failure.MOTOR_LIMIT, failure)
        bad_plunge = (plunge < limits.plunge_lower) | (plunge > limits.plunge_upper)
        failure = np.where(bad_plunge[..., None, None], Failure.PLUNGE_LIMIT, failure)
    failure = failure.astype(np.int64)
    degenerate = degeneracy != 0
    valid = np.all(failure == 0, axis=-1) & ~degenerate[..., None]
    base_angles = np.where(valid[..., None], theta, np.nan)
    tilt, azimuth = _tilt_azimuth_from_normal(normal)
    pointing = np.stack([tilt, azimuth, plunge], axis=-1)
    pointing = np.where(degenerate[..., None], np.nan, pointing)
    return TppConfigurations(
        base_angles=base_angles,
        valid=valid,
        failure=failure,
        degeneracy=degeneracy,
        branches=branches,
        pointing=pointing,
        arm=arm_index + 1,
    )


def knee_out_base_angles_from_tpp_scalar(
    geometry: Geometry, tpp: Sequence[float], arm: int, limits: Limits
) -> tuple[float, float, float] | None:
    """Base angles of configuration 0 (both other arms knee-out) of one ``(theta, p, phi)``.

    The arithmetic of :func:`base_angles_from_tpp` for a single command in plain floats
    (numpy's functions on scalars for the transcendental ones, so the result is the same
    to the last bit in practice).

    Parameters
    ----------
    geometry : Geometry
    tpp : sequence of 3 float
        ``(theta, p, phi)`` relative to ``arm`` (rad, length, rad), finite (not checked).
    arm : int
        Reference arm, 1..3 (not checked).
    limits : Limits

    Returns
    -------
    tuple of 3 float or None
        ``base_angles_from_tpp(geometry, tpp, arm, limits).base_angles[0]`` (rad) when
        configuration 0 is valid within ``limits``; None for anything but the regular case
        (a degeneracy, an unreachable arm, a limit), where the caller asks
        :func:`base_angles_from_tpp` for the reason.
    """
    arm_index = arm - 1
    theta_k, plunge, phi = tpp
    if not abs(phi) < math.pi:
        return None
    r, l = float(geometry.r), geometry.l
    tol = _DEGENERACY_TOL * l
    ux, uy = _UX[arm_index], _UY[arm_index]
    cos_t, sin_t = float(np.cos(theta_k)), float(np.sin(theta_k))
    radial = r - l * cos_t
    # Circle K of the arm (see arm_circle).
    axis = (radial * ux, radial * uy, l * sin_t - plunge)
    separation = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    if not separation > tol:
        return None
    along = (plunge**2 + r**2 - l**2 + separation**2) / (2.0 * separation)
    center = [along * (c / separation) for c in axis]
    center[2] += plunge
    to_center = (center[0] - r * ux, center[1] - r * uy, center[2])
    radius = math.sqrt(to_center[0] * to_center[0] + to_center[1] * to_center[1] + to_center[2] * to_center[2])
    if not radius > tol:
        return None
    e1 = [c / radius for c in to_center]
    e2 = _T[arm_index].tolist()
    # Mirror plane (see _plane_from_tpp).
    cos_phi, sin_phi = float(np.cos(phi)), float(np.sin(phi))
    distal = [center[j] + radius * (cos_phi * e1[j] + sin_phi * e2[j]) for j in range(3)]
    hinge = (r * ux, r * uy, 0.0)
    chord = [distal[j] - hinge[j] for j in range(3)]
    length = math.sqrt(chord[0] * chord[0] + chord[1] * chord[1] + chord[2] * chord[2])
    if not length > tol:
        return None
    normal = [c / length for c in chord]
    if normal[2] < 0.0:
        normal = [-c for c in normal]
    if not normal[2] > _DEGENERACY_TOL:
        return None
    mid_chord = [0.5 * (distal[j] + hinge[j]) for j in range(3)]
    # Summed in the order numpy's einsum sums a 3-vector dot product.
    offset = (normal[0] * mid_chord[0] + normal[2] * mid_chord[2]) + normal[1] * mid_chord[1]
    if not (limits.plunge_lower <= plunge <= limits.plunge_upper):
        return None
    angles = []
    for i in range(ARM_COUNT):
        if i == arm_index:
            angle = theta_k % _TWO_PI
            angle = 0.0 if angle >= _TWO_PI else angle
        else:
            along_i = normal[0] * _UX[i] + normal[1] * _UY[i]
            sine = (offset - along_i * r) / (l * float(np.hypot(along_i, normal[2])))
            if not abs(sine) <= 1.0:
                return None
            angle = math.pi + float(np.arctan2(along_i, normal[2])) - float(np.arcsin(sine))
        if not limits.motor_lower[i] <= angle <= limits.motor_upper[i]:
            return None
        angles.append(angle)
    return angles[0], angles[1], angles[2]


def pointing_from_tpp(geometry: Geometry, tpp: ArrayLike, arm: int = 1) -> TppResult:
    """``(tilt, azimuth, plunge)`` for ``(theta, p, phi)`` (no reachability check).

    Returns
    -------
    TppResult
        Its ``tpp`` field holds ``(tilt, azimuth, plunge)`` here, ``nan`` where degenerate.
    """
    arm_index = _check_arm(arm)
    values = _check_tpp(tpp)
    normal, _, degeneracy, _ = _plane_from_tpp(geometry, arm_index, values)
    tilt, azimuth = _tilt_azimuth_from_normal(normal)
    result = np.stack([tilt, azimuth, values[..., 1]], axis=-1)
    result = np.where((degeneracy == 0)[..., None], result, np.nan)
    return TppResult(tpp=result, degeneracy=degeneracy, arm=arm_index + 1)


def tpp_from_pointing(
    geometry: Geometry,
    pointing: ArrayLike,
    arm: int = 1,
    branch: int = KNEE_OUT,
) -> TppResult:
    """``(theta, p, phi)`` of a pointing pose, with arm ``arm`` on ``branch``.

    ``nan`` with :attr:`TppDegeneracy.NO_MIRROR_PLANE` where the reference arm cannot
    reach the mirror plane (or the tilt is 180 degrees).
    """
    arm_index = _check_arm(arm)
    pose = _check_pointing(pointing)
    branch_code = int(_as_branches(branch)[0])
    normal = mirror_normal(pose[..., 0], pose[..., 1])
    plunge = pose[..., 2]
    offset = plunge * normal[..., 2]
    delta, sine = arm_sine(geometry, normal, offset)
    with np.errstate(invalid="ignore"):
        no_plane = ~(np.abs(sine[..., arm_index]) <= 1.0) | ~(normal[..., 2] > _DEGENERACY_TOL)
    theta_k = _roots(delta[..., arm_index], sine[..., arm_index], np.int64(branch_code))
    hinge = geometry.r * _U[arm_index]
    distance = np.einsum("...j,j->...", normal, hinge) - offset
    distal = hinge - 2.0 * distance[..., None] * normal
    return _tpp_result(geometry, arm_index, theta_k, plunge, distal, no_plane)


# --------------------------------------------------------------------------------------
# Singularity measures
# --------------------------------------------------------------------------------------


def singularity_measures(
    geometry: Geometry, base_angles: ArrayLike, pointing: ArrayLike | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Reach margin per arm and condition number of the pointing Jacobian, in one pass.

    Parameters
    ----------
    geometry : Geometry
    base_angles : array_like, shape (..., 3)
        rad.
    pointing : array_like, shape (..., 3), optional
        ``(tilt, azimuth, plunge)`` of the same poses when the caller already has it
        (saves the forward kinematics); computed when omitted.

    Returns
    -------
    margin : ndarray, shape (..., 3)
        See :func:`reach_margin`.
    cond : ndarray, shape (...)
        See :func:`condition_number`.
    """
    theta = _as_poses("base_angles", base_angles)
    pose = (
        pointing_from_base_angles(geometry, theta)
        if pointing is None
        else np.broadcast_to(np.asarray(pointing, dtype=float), theta.shape)
    )
    shape = theta.shape[:-1]
    theta = theta.reshape(-1, ARM_COUNT)
    pose = pose.reshape(-1, ARM_COUNT)
    margin, cond = singularity_measures_unchecked(geometry, theta, pose)
    return margin.reshape(shape + (ARM_COUNT,)), cond.reshape(shape)


def singularity_measures_unchecked(
    geometry: Geometry, theta: NDArray[np.float64], pose: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`singularity_measures` of validated float arrays, not validated again.

    Parameters
    ----------
    geometry : Geometry
    theta : ndarray, shape (N, 3)
        Base angles, rad, finite (not checked).
    pose : ndarray, shape (N, 3)
        ``(tilt, azimuth, plunge)`` of the same rows (:func:`pointing_rows_unchecked`);
        ``nan`` rows where no pose exists.

    Returns
    -------
    margin : ndarray, shape (N, 3)
        Reach margin per arm, rad (see :func:`reach_margin`); ``nan`` rows where ``pose``
        is ``nan``.
    cond : ndarray, shape (N,)
        Condition number of the pointing Jacobian (see :func:`condition_number`);
        ``inf`` at a singularity, ``nan`` where ``pose`` is ``nan``.

    Notes
    -----
    Written per component (no ``stack``/``eye``/``matmul``/``concatenate``), and the
    ``where`` guards for the rare cases (tilt near 0, a singular row, no pose) are applied
    only when one occurs: the planner calls this on a few to a few tens of rows per
    inspection, where numpy's per-call overhead dominates.
    """
    r, l = geometry.r, geometry.l
    tilt, azimuth, plunge = pose[:, 0], pose[:, 1], pose[:, 2]
    half = 0.5 * tilt
    sin_half, n_z = np.sin(half), np.cos(half)
    cos_az, sin_az = np.cos(azimuth), np.sin(azimuth)
    along = (sin_half * cos_az)[:, None] * _U[:, 0] + (sin_half * sin_az)[:, None] * _U[:, 1]
    n_z3 = n_z[:, None]
    with np.errstate(invalid="ignore"):
        sine = ((plunge * n_z)[:, None] - along * r) / (l * np.hypot(along, n_z3))
        # |sine| >= 0, so clipping to [0, 1] is a minimum with 1 (nan stays nan).
        margin = np.arccos(np.minimum(np.abs(sine), 1.0))
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    # dF_i/dtheta_i for F_i = n.M_i - p n_z.
    f_theta = l * (sin_t * along + cos_t * n_z3)
    # dF_i/d(v, p/l) with the tilt vector v = tilt (cos az, sin az): no coordinate
    # singularity at tilt 0, unlike the azimuth. With f = sin(tilt/2)/tilt and
    # g = f'(tilt)/tilt: dn_xy/dv = f I + g v v^T, dn_z/dv = -f v / 2.
    if tilt.min() >= 1e-3:
        f = sin_half / tilt
        g = (half * n_z - sin_half) / tilt**3
    else:
        # Series near tilt 0 (and nan rows, which the min above does not order).
        small = tilt < 1e-3
        safe = np.where(small, 1.0, tilt)
        f = np.where(small, 0.5 - tilt**2 / 48.0, np.sin(0.5 * safe) / safe)
        g = np.where(
            small,
            -1.0 / 24.0 + tilt**2 / 960.0,
            (0.5 * safe * np.cos(0.5 * safe) - np.sin(0.5 * safe)) / safe**3,
        )
    v_x, v_y = tilt * cos_az, tilt * sin_az
    g_x, g_y = g * v_x, g * v_y
    radial = r - l * cos_t
    r_x, r_y = radial * _U[:, 0], radial * _U[:, 1]
    lever = l * sin_t - plunge[:, None]
    half_f = -0.5 * f
    # Rows of F_y = (dF/dv_x, dF/dv_y, dF/d(p/l)), each (N, 3) over the arms.
    f_vx = r_x * (f + g_x * v_x)[:, None] + r_y * (g_y * v_x)[:, None] + lever * (half_f * v_x)[:, None]
    f_vy = r_x * (g_x * v_y)[:, None] + r_y * (f + g_y * v_y)[:, None] + lever * (half_f * v_y)[:, None]
    # J = -F_y^{-1} diag(F_theta) has the condition number of diag(1/F_theta) F_y.
    if not np.abs(f_theta).min() > 1e-14 * l:
        f_theta = np.where(np.abs(f_theta) <= 1e-14 * l, np.nan, f_theta)
    inverse_jacobian = np.empty((tilt.size, ARM_COUNT, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse_jacobian[:, :, 0] = f_vx / f_theta
        inverse_jacobian[:, :, 1] = f_vy / f_theta
        inverse_jacobian[:, :, 2] = (-l * n_z3) / f_theta
    finite = np.isfinite(inverse_jacobian.sum(axis=(-2, -1)))
    all_finite = bool(finite.all())
    if not all_finite:
        inverse_jacobian[~finite] = 0.0
    singular_values = np.linalg.svd(inverse_jacobian, compute_uv=False)
    smallest = singular_values[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = singular_values[:, 0] / smallest
    if not (all_finite and smallest.min() > 0.0):
        cond = np.where(finite & (smallest > 0.0), cond, np.inf)
    valid = np.isfinite(pose.sum(axis=-1))
    if not valid.all():
        margin = np.where(valid[:, None], margin, np.nan)
        cond = np.where(valid, cond, np.nan)
    return margin, cond


def reach_margin(geometry: Geometry, base_angles: ArrayLike) -> NDArray[np.float64]:
    """Per-arm distance from full reach, ``acos|sin(theta_i - delta_i)|``, rad.

    0 at full reach (knee-in and knee-out merge, a boundary singularity); ``pi/2`` with
    the arm's two roots opposite each other. Shape (..., 3); ``nan`` where no pose exists.
    """
    return singularity_measures(geometry, base_angles)[0]


def _adjugate_solve(
    rows: NDArray[np.float64], rhs_diag: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``-rows^{-1} diag(rhs_diag)`` for stacks of 3x3 matrices, ``nan`` where singular."""
    r0, r1, r2 = rows[..., 0, :], rows[..., 1, :], rows[..., 2, :]
    cofactor = np.stack([np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)], axis=-1)
    det = np.einsum("...j,...j->...", r0, cofactor[..., :, 0])
    scale = np.abs(rows).max(axis=(-2, -1)) ** 3
    singular = np.abs(det) <= 1e-14 * np.maximum(scale, np.finfo(float).tiny)
    with np.errstate(invalid="ignore", divide="ignore"):
        inverse = cofactor / np.where(singular, np.nan, det)[..., None, None]
    return -inverse * rhs_diag[..., None, :]


def _constraint_partials(
    geometry: Geometry, theta: NDArray[np.float64]
) -> tuple[ForwardKinematics, NDArray[np.float64], NDArray[np.float64]]:
    """Forward pose, ``dF_i/dtheta_i`` and ``M_i`` for ``F_i = n.M_i - p n_z = 0``."""
    fk = _forward(geometry, theta)
    derivative = geometry.l * (
        np.sin(theta)[..., None] * _U + np.cos(theta)[..., None] * _Z
    )
    f_theta = np.einsum("...ij,...j->...i", derivative, fk.normal)
    return fk, f_theta, fk.midpoints


def pointing_jacobian(geometry: Geometry, base_angles: ArrayLike) -> NDArray[np.float64]:
    """Jacobian of ``(tilt, azimuth, plunge)`` with respect to the base angles.

    From implicit differentiation of ``F_i = n(tilt, azimuth).M_i(theta_i) - p n_z = 0``.

    Parameters
    ----------
    geometry : Geometry
    base_angles : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Row j is the derivative of ``(tilt, azimuth, plunge)[j]``, column i that with
        respect to ``theta_i`` (rad/rad and length/rad). ``nan`` where the pose is
        singular: a direct singularity, or tilt 0 where the azimuth is undefined.
    """
    theta = _as_poses("base_angles", base_angles)
    fk, f_theta, mid = _constraint_partials(geometry, theta)
    half = 0.5 * fk.tilt
    cos_half, sin_half = np.cos(half), np.sin(half)
    cos_az, sin_az = np.cos(fk.azimuth), np.sin(fk.azimuth)
    dn_dtilt = 0.5 * np.stack([cos_half * cos_az, cos_half * sin_az, -sin_half], axis=-1)
    dn_dazimuth = np.stack([-sin_half * sin_az, sin_half * cos_az, 0.0 * sin_half], axis=-1)
    f_tilt = np.einsum("...ij,...j->...i", mid, dn_dtilt) + (0.5 * fk.plunge * sin_half)[..., None]
    f_azimuth = np.einsum("...ij,...j->...i", mid, dn_dazimuth)
    f_plunge = np.broadcast_to(-fk.normal[..., 2:3], f_tilt.shape)
    f_x = np.stack([f_tilt, f_azimuth, f_plunge], axis=-1)  # (..., arm, coordinate)
    return _adjugate_solve(f_x, f_theta)


def condition_number(geometry: Geometry, base_angles: ArrayLike) -> NDArray[np.float64]:
    """Condition number of the pointing Jacobian; ``inf`` at a singularity.

    The Jacobian used is that of the tilt vector and normalised plunge,
    ``(tilt cos az, tilt sin az, p / l)``, with respect to the base angles: it is
    dimensionless and, unlike ``(tilt, azimuth, plunge)``, has no coordinate singularity
    at tilt 0, so the number measures only the mechanism's own singularities (full reach
    of an arm, or a direct singularity of the closed chain).

    Parameters
    ----------
    geometry : Geometry
    base_angles : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (...)
        ``>= 1``; ``inf`` where singular, ``nan`` where no pose exists.
    """
    return singularity_measures(geometry, base_angles)[1]


# --------------------------------------------------------------------------------------
# Paths
# --------------------------------------------------------------------------------------


def constant_plunge_path(
    start: ArrayLike, end: ArrayLike, plunge: float, samples: int
) -> NDArray[np.float64]:
    """Great-circle path between two pointing directions at constant plunge.

    Parameters
    ----------
    start, end : array_like, shape (3,)
        Pointing directions in the base frame (any non-zero length).
    plunge : float
        Plunge held along the path (length unit).
    samples : int
        Number of samples including both ends, >= 2.

    Returns
    -------
    ndarray, shape (samples, 3)
        ``(tilt, azimuth, plunge)`` along the path, uniform in arc length.

    Raises
    ------
    ValueError
        Zero-length or antipodal directions (no unique great circle), ``samples < 2``,
        non-finite plunge.
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 2:
        raise ValueError(f"samples must be an integer >= 2, got {show(samples)}")
    plunge = float(plunge)
    if not np.isfinite(plunge):
        raise ValueError(f"plunge must be finite, got {show(plunge)}")
    a = _as_poses("start", start).reshape(3)
    e = _as_poses("end", end).reshape(3)
    norm_a, norm_e = np.linalg.norm(a), np.linalg.norm(e)
    if norm_a == 0.0 or norm_e == 0.0:
        raise ValueError(f"directions must be non-zero, got start={a.tolist()}, end={e.tolist()}")
    a, e = a / norm_a, e / norm_e
    cos_angle = float(np.clip(a @ e, -1.0, 1.0))
    angle = float(np.arccos(cos_angle))
    fractions = np.linspace(0.0, 1.0, int(samples))
    if angle < 1e-12:
        path = np.broadcast_to(a, (int(samples), 3))
    else:
        if np.pi - angle < 1e-9:
            raise ValueError(
                f"start={a.tolist()} and end={e.tolist()} are antipodal: no unique great circle"
            )
        sin_angle = np.sin(angle)
        path = (
            np.sin((1.0 - fractions) * angle)[:, None] * a
            + np.sin(fractions * angle)[:, None] * e
        ) / sin_angle
    tilt, azimuth = tilt_azimuth_from_direction(path)
    return np.stack([tilt, azimuth, np.full(int(samples), plunge)], axis=-1)
