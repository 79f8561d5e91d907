"""Workspace of the Canfield joint, nominal and with one motor stuck.

Closed form throughout, built on :mod:`canfield_ros.core.kinematics` (same conventions):

* For a pointing direction the mirror plane's normal ``n`` is fixed and the plunge ``p``
  only shifts the plane, so each arm's constraint ``sin(theta_i - delta_i) = s_i(p)`` is
  linear in ``p`` through ``s_i``. On the operating (knee-out) branch, the motor limits and
  full reach of each arm therefore give an *interval* of plunges; the direction is
  reachable when the three intervals and the plunge limits intersect.
* With motor k stuck at ``theta_k``, arm k's constraint fixes ``p`` uniquely for every
  direction; the direction is reachable when the two healthy arms reach the resulting
  plane within their limits on the operating branch.
* In the paper's ``(theta, p, phi)`` parametrisation (theta fixed), the boundary of the
  feasible ``phi`` set at a given ``p`` is made of the roots of one quartic (full reach)
  and of linear trigonometric equations (motor limits, vertical plane) per healthy arm,
  so it is found exactly rather than by sampling.

Directions are sampled on a tilt/azimuth grid whose cells carry their exact solid angle,
so reachable fractions of the upper hemisphere are cell-area weighted sums.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import polynomial as poly
from numpy.typing import ArrayLike, NDArray

from canfield_ros.core.kinematics import (
    ARM_COUNT,
    Failure,
    Geometry,
    Limits,
    arm_circle,
    arm_sine,
    base_angles_from_tpp,
    direction_from_tilt_azimuth,
    hinge_directions,
    mirror_normal,
    tilt_azimuth_from_direction,
)
from canfield_ros.core.validation import finite_array, integer_in_range, show

__all__ = [
    "DirectionGrid",
    "direction_grid",
    "plunge_interval",
    "NominalWorkspace",
    "nominal_workspace",
    "azimuth_extent",
    "StuckMotorSolution",
    "pointing_with_stuck_motor",
    "ReducedWorkspace",
    "reduced_workspace",
    "nearest_reachable_direction",
    "phi_intervals",
    "TppRegion",
    "tpp_feasible_region",
]

#: Unit vectors u_i toward the base hinges (rows) and the base frame's z axis.
_U = hinge_directions()
_Z = np.array([0.0, 0.0, 1.0])


def _arm_index(arm: int, name: str = "arm") -> int:
    """0-based index of arm (motor) ``arm`` = 1, 2 or 3, else ValueError naming it."""
    return integer_in_range(name, arm, 1, ARM_COUNT) - 1


_HALF_PI = 0.5 * np.pi
_HEMISPHERE = 2.0 * np.pi


@dataclass(frozen=True)
class DirectionGrid:
    """Cell-centred tilt/azimuth grid of pointing directions.

    Attributes
    ----------
    tilt : ndarray, shape (nt,)
        Cell-centre tilts, rad.
    azimuth : ndarray, shape (na,)
        Cell-centre azimuths in ``(-pi, pi)``, rad.
    directions : ndarray, shape (nt, na, 3)
        Unit pointing vectors in the base frame.
    solid_angle : ndarray, shape (nt, na)
        Exact solid angle of each cell, sr.
    """

    tilt: NDArray[np.float64]
    azimuth: NDArray[np.float64]
    directions: NDArray[np.float64]
    solid_angle: NDArray[np.float64]

    @property
    def shape(self) -> tuple[int, int]:
        """``(nt, na)``."""
        return (self.tilt.size, self.azimuth.size)

    @property
    def tilt_azimuth(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Tilt and azimuth of every cell, each shape (nt, na)."""
        return np.meshgrid(self.tilt, self.azimuth, indexing="ij")


def direction_grid(
    tilt_samples: int = 90, azimuth_samples: int = 360, max_tilt: float = _HALF_PI
) -> DirectionGrid:
    """Grid over the cap ``tilt <= max_tilt`` (default the upper hemisphere).

    Parameters
    ----------
    tilt_samples, azimuth_samples : int
        Cells along tilt and azimuth, each >= 1.
    max_tilt : float
        Cap half-angle in ``(0, pi)``, rad.

    Returns
    -------
    DirectionGrid
    """
    for name, value in (("tilt_samples", tilt_samples), ("azimuth_samples", azimuth_samples)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {show(value)}")
    max_tilt = float(max_tilt)
    if not 0.0 < max_tilt < np.pi:
        raise ValueError(f"max_tilt must lie in (0, pi), got {show(max_tilt)}")
    tilt_edges = np.linspace(0.0, max_tilt, int(tilt_samples) + 1)
    tilt = 0.5 * (tilt_edges[:-1] + tilt_edges[1:])
    step = 2.0 * np.pi / int(azimuth_samples)
    azimuth = -np.pi + step * (np.arange(int(azimuth_samples), dtype=np.float64) + 0.5)
    band = np.cos(tilt_edges[:-1]) - np.cos(tilt_edges[1:])
    solid_angle = np.repeat((band * step)[:, None], azimuth.size, axis=1)
    grid_tilt, grid_azimuth = np.meshgrid(tilt, azimuth, indexing="ij")
    return DirectionGrid(
        tilt=tilt,
        azimuth=azimuth,
        directions=direction_from_tilt_azimuth(grid_tilt, grid_azimuth),
        solid_angle=solid_angle,
    )


def _check_tilt(tilt: NDArray[np.float64]) -> None:
    if np.any(tilt < 0.0) or np.any(tilt >= np.pi):
        raise ValueError(f"tilt must lie in [0, pi), got {show(tilt[(tilt < 0) | (tilt >= np.pi)])}")


def plunge_interval(
    geometry: Geometry, limits: Limits, tilt: ArrayLike, azimuth: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Plunges at which a direction is reachable on the operating branch.

    Parameters
    ----------
    geometry : Geometry
    limits : Limits
    tilt, azimuth : array_like
        Pointing direction(s), rad; broadcast together; tilt in ``[0, pi)``.

    Returns
    -------
    lower, upper : ndarray
        The reachable plunges form the closed interval ``[lower, upper]``; both ``nan``
        where the direction is unreachable at every plunge.
    """
    tilt = finite_array("tilt", tilt)
    azimuth = finite_array("azimuth", azimuth)
    _check_tilt(tilt)
    tilt, azimuth = np.broadcast_arrays(tilt, azimuth)
    normal = mirror_normal(tilt, azimuth)
    along = np.einsum("...j,ij->...i", normal, _U)  # A_i
    n_z = normal[..., 2:3]
    delta = np.arctan2(along, n_z)
    scale = geometry.l * np.hypot(along, n_z)
    # Knee-out theta = pi + delta - alpha with alpha = asin(s) in [-pi/2, pi/2].
    alpha_low = np.maximum(np.pi + delta - limits.upper, -_HALF_PI)
    alpha_high = np.minimum(np.pi + delta - limits.lower, _HALF_PI)
    # p = (A r + l R s) / N is increasing in s, and s = sin(alpha) in alpha.
    lower_i = (along * geometry.r + scale * np.sin(alpha_low)) / n_z
    upper_i = (along * geometry.r + scale * np.sin(alpha_high)) / n_z
    lower_i = np.where(alpha_low <= alpha_high, lower_i, np.inf)
    upper_i = np.where(alpha_low <= alpha_high, upper_i, -np.inf)
    lower = np.maximum(lower_i.max(axis=-1), limits.plunge_lower)
    upper = np.minimum(upper_i.min(axis=-1), limits.plunge_upper)
    empty = ~(lower <= upper)
    return np.where(empty, np.nan, lower), np.where(empty, np.nan, upper)


@dataclass(frozen=True)
class NominalWorkspace:
    """Directions reachable with all three motors (see :func:`nominal_workspace`).

    Attributes
    ----------
    grid : DirectionGrid
    reachable : ndarray of bool, shape (nt, na)
    plunge_lower, plunge_upper : ndarray, shape (nt, na)
        Reachable plunge interval per direction (``nan`` where unreachable); with a fixed
        plunge both equal it where reachable.
    reachable_fraction : float
        Reachable share of the upper hemisphere's solid angle.
    """

    grid: DirectionGrid
    reachable: NDArray[np.bool_]
    plunge_lower: NDArray[np.float64]
    plunge_upper: NDArray[np.float64]
    reachable_fraction: float


def nominal_workspace(
    geometry: Geometry,
    limits: Limits,
    grid: DirectionGrid | None = None,
    plunge: float | None = None,
) -> NominalWorkspace:
    """Reachable directions of the healthy joint, at one plunge or over all plunges.

    Parameters
    ----------
    geometry : Geometry
    limits : Limits
    grid : DirectionGrid, optional
        Defaults to ``direction_grid()`` (1 degree cells over the upper hemisphere).
    plunge : float, optional
        When given, only this plunge is allowed; otherwise any plunge in the limits.

    Returns
    -------
    NominalWorkspace
    """
    grid = grid if grid is not None else direction_grid()
    tilt, azimuth = grid.tilt_azimuth
    lower, upper = plunge_interval(geometry, limits, tilt, azimuth)
    if plunge is None:
        reachable = np.isfinite(lower)
    else:
        value = float(plunge)
        if not np.isfinite(value):
            raise ValueError(f"plunge must be finite, got {show(plunge)}")
        with np.errstate(invalid="ignore"):
            reachable = (lower <= value) & (value <= upper)
        lower = np.where(reachable, value, np.nan)
        upper = lower
    fraction = float(np.sum(grid.solid_angle[reachable]) / _HEMISPHERE)
    return NominalWorkspace(grid, reachable, lower, upper, fraction)


@dataclass(frozen=True)
class StuckMotorSolution:
    """Poses with motor k stuck (see :func:`pointing_with_stuck_motor`).

    Attributes
    ----------
    plunge : ndarray, shape (...)
        The plunge fixed by the stuck arm's constraint.
    base_angles : ndarray, shape (..., 3)
        ``theta_k`` for the stuck motor, knee-out roots of the healthy ones; ``nan`` rows
        where unreachable.
    distal_center : ndarray, shape (..., 3)
        Distal plate centre ``P``; ``nan`` where unreachable.
    reachable : ndarray of bool, shape (...)
    failure : ndarray of int, shape (..., 3)
        Per-arm :class:`~canfield_ros.core.kinematics.Failure`; the stuck arm reports only the
        plunge limit.
    """

    plunge: NDArray[np.float64]
    base_angles: NDArray[np.float64]
    distal_center: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    failure: NDArray[np.int64]


def pointing_with_stuck_motor(
    geometry: Geometry,
    limits: Limits,
    stuck_motor: int,
    stuck_angle: float,
    tilt: ArrayLike,
    azimuth: ArrayLike,
    min_reach_margin: float = 0.0,
) -> StuckMotorSolution:
    """Solve pointing directions with motor ``stuck_motor`` frozen at ``stuck_angle``.

    Parameters
    ----------
    geometry : Geometry
    limits : Limits
    stuck_motor : int
        1, 2 or 3.
    stuck_angle : float
        Its base angle, rad.
    tilt, azimuth : array_like
        Requested direction(s), rad, broadcast together; tilt in ``[0, pi)``.
    min_reach_margin : float
        A healthy arm whose reach margin (:func:`~canfield_ros.core.kinematics.reach_margin`,
        rad) is below this counts as beyond full reach: keeps answers away from the
        full-reach singularity on the workspace boundary.

    Returns
    -------
    StuckMotorSolution
    """
    index = _arm_index(stuck_motor, "stuck_motor")
    theta_k = float(stuck_angle)
    if not np.isfinite(theta_k):
        raise ValueError(f"stuck_angle must be finite, got {show(stuck_angle)}")
    tilt = finite_array("tilt", tilt)
    azimuth = finite_array("azimuth", azimuth)
    _check_tilt(tilt)
    tilt, azimuth = np.broadcast_arrays(tilt, azimuth)
    normal = mirror_normal(tilt, azimuth)
    mid_k = (geometry.r - geometry.l * np.cos(theta_k)) * _U[index] + (
        geometry.l * np.sin(theta_k)
    ) * _Z
    n_z = normal[..., 2]
    # n.M_k = c = p n_z: linear in p, one plunge per direction.
    offset = normal @ mid_k
    plunge = offset / n_z
    delta, sine = arm_sine(geometry, normal, offset)
    with np.errstate(invalid="ignore"):
        reach_failure = ~(np.abs(sine) <= 1.0)
        if min_reach_margin > 0.0:
            reach_failure |= np.arccos(np.clip(np.abs(sine), 0.0, 1.0)) < min_reach_margin
    theta = np.pi + delta - np.arcsin(np.clip(sine, -1.0, 1.0))  # knee-out
    failure = np.where(reach_failure, Failure.FULL_REACH, Failure.NONE)
    outside = (theta < limits.lower) | (theta > limits.upper)
    failure = np.where((failure == 0) & outside, Failure.MOTOR_LIMIT, failure)
    failure[..., index] = Failure.NONE
    bad_plunge = (plunge < limits.plunge_lower) | (plunge > limits.plunge_upper)
    failure = np.where(bad_plunge[..., None], Failure.PLUNGE_LIMIT, failure)
    reachable = np.all(failure == 0, axis=-1)
    theta[..., index] = theta_k
    base_angles = np.where(reachable[..., None], theta, np.nan)
    center = np.where(reachable[..., None], (2.0 * offset)[..., None] * normal, np.nan)
    return StuckMotorSolution(plunge, base_angles, center, reachable, failure.astype(np.int64))


@dataclass(frozen=True)
class ReducedWorkspace:
    """Workspace with one motor stuck (see :func:`reduced_workspace`).

    Attributes
    ----------
    stuck_motor : int
    stuck_angle : float
        rad.
    grid : DirectionGrid
    reachable : ndarray of bool, shape (nt, na)
    plunge : ndarray, shape (nt, na)
        Plunge of each reachable direction (``nan`` elsewhere).
    distal_center : ndarray, shape (nt, na, 3)
    base_angles : ndarray, shape (nt, na, 3)
        Stuck angle and the healthy motors' angles.
    boundary : ndarray of bool, shape (nt, na)
        Reachable cells with an unreachable 4-neighbour (azimuth wraps around; tilt rows
        at the grid's edge count the outside as unreachable except at tilt 0).
    reachable_fraction : float
        Reachable share of the upper hemisphere's solid angle.
    """

    stuck_motor: int
    stuck_angle: float
    grid: DirectionGrid
    reachable: NDArray[np.bool_]
    plunge: NDArray[np.float64]
    distal_center: NDArray[np.float64]
    base_angles: NDArray[np.float64]
    boundary: NDArray[np.bool_]
    reachable_fraction: float
    extents: dict[str, tuple[float, float] | None] = field(default_factory=dict)

    def summary(self) -> dict[str, object]:
        """Plain-Python summary: fraction and tilt, azimuth and plunge ranges (rad)."""
        return {
            "stuck_motor": self.stuck_motor,
            "stuck_angle": self.stuck_angle,
            "reachable_fraction": self.reachable_fraction,
            **{key: (list(value) if value is not None else None) for key, value in self.extents.items()},
        }


def _boundary(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    up = np.vstack([mask[:1], mask[:-1]])  # the row before tilt 0 is the pole: itself
    down = np.vstack([mask[1:], np.zeros_like(mask[:1])])
    left = np.roll(mask, 1, axis=1)
    right = np.roll(mask, -1, axis=1)
    return mask & ~(up & down & left & right)


def azimuth_extent(
    azimuth: NDArray[np.float64], cell: float
) -> tuple[float, float] | None:
    """Smallest arc ``[start, end]`` (start may exceed end across +-pi) covering angles.

    Parameters
    ----------
    azimuth : ndarray, shape (n,)
        Azimuths (rad), any range.
    cell : float
        Azimuth spacing of the grid the angles come from (rad).

    Returns
    -------
    (start, end) or None
        The arc from ``start`` counter-clockwise to ``end``, both in [-pi, pi); ``(-pi,
        pi)`` when no gap wider than two grid cells ``cell`` is left; None for no angles.
    """
    if azimuth.size == 0:
        return None
    ordered = np.sort(np.unique(np.mod(azimuth, 2.0 * np.pi)))
    gaps = np.diff(np.concatenate([ordered, ordered[:1] + 2.0 * np.pi]))
    widest = int(np.argmax(gaps))
    if gaps[widest] <= 2.0 * cell:
        return (-float(np.pi), float(np.pi))
    start = ordered[(widest + 1) % ordered.size]
    end = ordered[widest]
    wrap = lambda angle: float(np.mod(angle + np.pi, 2.0 * np.pi) - np.pi)  # noqa: E731
    return (wrap(start), wrap(end))


def _range(values: NDArray[np.float64]) -> tuple[float, float] | None:
    return (float(values.min()), float(values.max())) if values.size else None


def reduced_workspace(
    geometry: Geometry,
    limits: Limits,
    stuck_motor: int,
    stuck_angle: float,
    grid: DirectionGrid | None = None,
) -> ReducedWorkspace:
    """Reachable directions with motor ``stuck_motor`` frozen at ``stuck_angle``.

    Parameters
    ----------
    geometry : Geometry
    limits : Limits
        Motor limits apply to the healthy motors; the plunge limits to every direction.
    stuck_motor : int
        1, 2 or 3.
    stuck_angle : float
        rad.
    grid : DirectionGrid, optional
        Defaults to ``direction_grid()``.

    Returns
    -------
    ReducedWorkspace
    """
    grid = grid if grid is not None else direction_grid()
    tilt, azimuth = grid.tilt_azimuth
    solved = pointing_with_stuck_motor(geometry, limits, stuck_motor, stuck_angle, tilt, azimuth)
    mask = solved.reachable
    fraction = float(np.sum(grid.solid_angle[mask]) / _HEMISPHERE)
    extents = {
        "tilt_range": _range(tilt[mask]),
        "azimuth_range": azimuth_extent(azimuth[mask], 2.0 * np.pi / grid.azimuth.size),
        "plunge_range": _range(solved.plunge[mask]),
    }
    return ReducedWorkspace(
        stuck_motor=int(stuck_motor),
        stuck_angle=float(stuck_angle),
        grid=grid,
        reachable=mask,
        plunge=np.where(mask, solved.plunge, np.nan),
        distal_center=solved.distal_center,
        base_angles=solved.base_angles,
        boundary=_boundary(mask),
        reachable_fraction=fraction,
        extents=extents,
    )


def nearest_reachable_direction(
    geometry: Geometry,
    limits: Limits,
    stuck_motor: int,
    stuck_angle: float,
    direction: ArrayLike,
    resolution: float = np.radians(0.01),
    min_reach_margin: float = 0.0,
    max_tilt: float = np.pi,
) -> tuple[NDArray[np.float64], float] | None:
    """Closest reachable direction on the sphere with one motor stuck.

    A coarse search over the upper hemisphere (1 degree cells) is refined around the best
    cell down to ``resolution``; the answer is exact when the direction is reachable.

    Parameters
    ----------
    geometry, limits, stuck_motor, stuck_angle
        As for :func:`reduced_workspace`.
    direction : array_like, shape (3,)
        Requested direction, any non-zero length.
    resolution : float
        Angular resolution of the search, rad.
    min_reach_margin : float
        Directions where a healthy arm is closer than this to full reach (rad) do not
        count as reachable (see :func:`pointing_with_stuck_motor`).
    max_tilt : float
        Directions tilted more than this (rad) do not count as reachable.

    Returns
    -------
    (direction, error) or None
        Unit reachable direction, shape (3,), and its angle to the request (rad); None
        when nothing is reachable.
    """
    tilt, azimuth = tilt_azimuth_from_direction(np.asarray(direction, dtype=float).reshape(3))
    target = direction_from_tilt_azimuth(tilt, azimuth)
    constraints = (min_reach_margin, max_tilt)
    if tilt < np.pi and tilt <= max_tilt:
        exact = pointing_with_stuck_motor(geometry, limits, stuck_motor, stuck_angle, tilt, azimuth,
                                          min_reach_margin)
        if bool(exact.reachable):
            return target, 0.0
    grid = direction_grid(90, 360, max_tilt=min(np.radians(179.0), max_tilt))
    candidates = grid.directions.reshape(-1, 3)
    best = _best_reachable(geometry, limits, stuck_motor, stuck_angle, candidates, target,
                           constraints)
    if best is None:
        return None
    step = np.radians(1.0)
    while step > resolution:
        # A local patch of +-2 steps around the best point, in its tangent plane.
        tangent_1 = np.cross(best, [0.0, 0.0, 1.0] if abs(best[2]) < 0.9 else [1.0, 0.0, 0.0])
        tangent_1 /= np.linalg.norm(tangent_1)
        tangent_2 = np.cross(best, tangent_1)
        offsets = np.linspace(-2.0, 2.0, 21) * step
        patch = (
            best
            + offsets[:, None, None] * tangent_1
            + offsets[None, :, None] * tangent_2
        ).reshape(-1, 3)
        patch /= np.linalg.norm(patch, axis=-1, keepdims=True)
        patch = patch[patch[:, 2] > -1.0 + 1e-9]
        refined = _best_reachable(geometry, limits, stuck_motor, stuck_angle, patch, target,
                                  constraints)
        if refined is not None:
            best = refined
        step /= 5.0
    error = float(np.arccos(np.clip(best @ target, -1.0, 1.0)))
    return best, error


def _best_reachable(
    geometry: Geometry,
    limits: Limits,
    stuck_motor: int,
    stuck_angle: float,
    candidates: NDArray[np.float64],
    target: NDArray[np.float64],
    constraints: tuple[float, float],
) -> NDArray[np.float64] | None:
    min_reach_margin, max_tilt = constraints
    tilt, azimuth = tilt_azimuth_from_direction(candidates)
    keep = (tilt < np.pi - 1e-9) & (tilt <= max_tilt)
    solved = pointing_with_stuck_motor(
        geometry, limits, stuck_motor, stuck_angle, tilt[keep], azimuth[keep], min_reach_margin
    )
    if not np.any(solved.reachable):
        return None
    reachable = candidates[keep][solved.reachable]
    return reachable[int(np.argmax(reachable @ target))]


# --------------------------------------------------------------------------------------
# The paper's (p, phi) parametrisation
# --------------------------------------------------------------------------------------


def _real_roots_phi(coefficients: NDArray[np.float64]) -> list[float]:
    """Angles phi = 2 atan(t) of the real roots t of a polynomial (ascending order)."""
    scale = np.max(np.abs(coefficients))
    if scale == 0.0:
        return []
    trimmed = poly.polytrim(coefficients / scale, 1e-13)
    if trimmed.size < 2:
        return []
    roots = poly.polyroots(trimmed)
    real = roots[np.abs(roots.imag) <= 1e-7 * (1.0 + np.abs(roots.real))].real
    return [float(2.0 * np.arctan(t)) for t in real]


def _trig_roots(h: NDArray[np.float64]) -> list[float]:
    """Solutions phi of ``h0 + h1 cos phi + h2 sin phi = 0``."""
    radius = float(np.hypot(h[1], h[2]))
    if radius == 0.0 or abs(h[0]) > radius:
        return []
    base = float(np.arctan2(h[2], h[1]))
    spread = float(np.arccos(np.clip(-h[0] / radius, -1.0, 1.0)))
    return [base + spread, base - spread]


# Ascending coefficients of (1 + t^2) (1, cos phi, sin phi) in t = tan(phi / 2).
_HALF_ANGLE = (np.array([1.0, 0.0, 1.0]), np.array([1.0, 0.0, -1.0]), np.array([0.0, 2.0, 0.0]))


def phi_intervals(
    geometry: Geometry, limits: Limits, theta: float, plunge: float, arm: int = 1
) -> list[tuple[float, float]]:
    """Exact feasible ``phi`` intervals for a fixed ``(theta, p)`` of reference arm ``arm``.

    A ``phi`` is feasible when the two other arms reach the mirror plane on the operating
    (knee-out) branch within their motor limits and ``p`` lies within the plunge limits.
    The interval ends are roots of the boundary equations (full reach: a quartic in
    ``tan(phi / 2)``; a motor at a limit or a vertical plane: ``a cos phi + b sin phi = c``),
    so they are exact to round-off.

    Parameters
    ----------
    geometry : Geometry
    limits : Limits
    theta : float
        Base angle of the reference arm, rad.
    plunge : float
        Plunge ``p``.
    arm : int
        Reference arm (1, 2 or 3).

    Returns
    -------
    list of (float, float)
        Disjoint, sorted intervals within ``(-pi, pi)``; empty when nothing is feasible
        (including the degenerate cases where phi is undefined).
    """
    index = _arm_index(arm)
    theta = float(theta)
    plunge = float(plunge)
    if not (np.isfinite(theta) and np.isfinite(plunge)):
        raise ValueError(f"theta and plunge must be finite, got {show(theta)}, {show(plunge)}")
    if not limits.plunge_lower <= plunge <= limits.plunge_upper:
        return []
    circle = arm_circle(geometry, index, np.asarray(theta), np.asarray(plunge))
    if int(circle.degeneracy) != 0:
        return []
    hinge = geometry.r * _U[index]
    m0 = circle.center - hinge
    rho = float(circle.radius)

    def harmonic(vector: NDArray[np.float64]) -> NDArray[np.float64]:
        # v.m(phi) = h0 + h1 cos phi + h2 sin phi with m = D_k - B_k.
        return np.array([vector @ m0, rho * (vector @ circle.e1), rho * (vector @ circle.e2)])

    candidates: list[float] = [-np.pi, np.pi]
    h_z = harmonic(_Z)
    candidates += _trig_roots(h_z)
    for other in (i for i in range(ARM_COUNT) if i != index):
        u = _U[other]
        h_g = harmonic(plunge * _Z - geometry.r * u)
        h_u = harmonic(u)
        form = np.outer(h_g, h_g) - geometry.l**2 * (np.outer(h_u, h_u) + np.outer(h_z, h_z))
        quartic = np.zeros(5)
        for a in range(3):
            for b in range(3):
                product = poly.polymul(_HALF_ANGLE[a], _HALF_ANGLE[b])
                quartic[: product.size] += form[a, b] * product
        candidates += _real_roots_phi(quartic)
        for bound in (limits.motor_lower[other], limits.motor_upper[other]):
            mid = (geometry.r - geometry.l * np.cos(bound)) * u + geometry.l * np.sin(bound) * _Z
            candidates += _trig_roots(harmonic(mid - plunge * _Z))
    wrapped = np.mod(np.asarray(candidates) + np.pi, 2.0 * np.pi) - np.pi
    edges = np.unique(np.concatenate([wrapped, [-np.pi, np.pi]]))
    if edges.size < 2:
        return []
    centres = 0.5 * (edges[:-1] + edges[1:])
    tpp = np.stack([np.full_like(centres, theta), np.full_like(centres, plunge), centres], axis=-1)
    feasible = base_angles_from_tpp(geometry, tpp, arm, limits).valid[:, 0]
    intervals: list[tuple[float, float]] = []
    for low, high, ok in zip(edges[:-1], edges[1:], feasible):
        if not ok or high - low <= 0.0:
            continue
        if intervals and abs(intervals[-1][1] - low) <= 1e-12:
            intervals[-1] = (intervals[-1][0], float(high))
        else:
            intervals.append((float(low), float(high)))
    return intervals


@dataclass(frozen=True)
class TppRegion:
    """Feasible ``(p, phi)`` region for a fixed theta (see :func:`tpp_feasible_region`).

    Attributes
    ----------
    theta : float
        rad.
    arm : int
    plunge : ndarray, shape (np,)
    phi : ndarray, shape (nphi,)
    feasible : ndarray of bool, shape (np, nphi)
        Operating configuration (knee-out on both other arms) exists within all limits.
    pointing : ndarray, shape (np, nphi, 3)
        ``(tilt, azimuth, plunge)`` where feasible, ``nan`` elsewhere.
    base_angles : ndarray, shape (np, nphi, 3)
    distal_center : ndarray, shape (np, nphi, 3)
    intervals : list of list of (float, float)
        Exact :func:`phi_intervals` for each plunge sample.
    """

    theta: float
    arm: int
    plunge: NDArray[np.float64]
    phi: NDArray[np.float64]
    feasible: NDArray[np.bool_]
    pointing: NDArray[np.float64]
    base_angles: NDArray[np.float64]
    distal_center: NDArray[np.float64]
    intervals: list[list[tuple[float, float]]]


def tpp_feasible_region(
    geometry: Geometry,
    limits: Limits,
    theta: float,
    arm: int = 1,
    plunge_samples: int = 60,
    phi_samples: int = 180,
) -> TppRegion:
    """The paper's bounds: feasible ``(p, phi)`` for the reference arm fixed at ``theta``.

    With ``arm`` the stuck motor and ``theta`` its angle, this is the reduced workspace
    in the paper's parametrisation.

    Parameters
    ----------
    geometry, limits
    theta : float
        rad.
    arm : int
        Reference arm (1, 2 or 3).
    plunge_samples, phi_samples : int
        Grid sizes over ``[plunge_lower, plunge_upper]`` and ``(-pi, pi)``.

    Returns
    -------
    TppRegion
    """
    index = _arm_index(arm)
    for name, value in (("plunge_samples", plunge_samples), ("phi_samples", phi_samples)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {show(value)}")
    plunge = np.linspace(limits.plunge_lower, limits.plunge_upper, int(plunge_samples))
    step = 2.0 * np.pi / int(phi_samples)
    phi = -np.pi + step * (np.arange(int(phi_samples), dtype=np.float64) + 0.5)
    grid_p, grid_phi = np.meshgrid(plunge, phi, indexing="ij")
    tpp = np.stack([np.full_like(grid_p, float(theta)), grid_p, grid_phi], axis=-1)
    configurations = base_angles_from_tpp(geometry, tpp, index + 1, limits)
    feasible = configurations.valid[..., 0]
    pointing = np.where(feasible[..., None], configurations.pointing, np.nan)
    normal = mirror_normal(pointing[..., 0], pointing[..., 1])
    center = 2.0 * (pointing[..., 2] * normal[..., 2])[..., None] * normal
    intervals = [phi_intervals(geometry, limits, theta, float(p), index + 1) for p in plunge]
    return TppRegion(
        theta=float(theta),
        arm=index + 1,
        plunge=plunge,
        phi=phi,
        feasible=feasible,
        pointing=pointing,
        base_angles=configurations.base_angles[..., 0, :],
        distal_center=center,
        intervals=intervals,
    )
