"""Geometric paths of the motion planner, pure numpy (no ROS).

A :class:`JointPath` is a validated path of the base angles ``q(s)``, ``s`` in ``[0, 1]``,
sampled on a uniform grid: a straight line in base angles, or a path solved in closed form
at every ``s`` (the great circle of the pointing direction, see
:func:`great_circle_poses`). It gives ``q`` and its derivatives in ``s`` anywhere on the
path and the largest rates of ``s`` that keep every motor within its limits; the time law
(:mod:`canfield_ros.core.time_law`) then times it. The planner
(:mod:`canfield_ros.core.motion_planner`) builds and validates the paths.

Angles are radians; directions are unit vectors in the base frame; poses are
``(tilt, azimuth, plunge)`` (``docs/kinematics-conventions.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "CURVED_PATH_HEADROOM",
    "JointPath",
    "uniform_derivative",
    "slerp",
    "unit_vector",
    "great_circle_poses",
]

CURVED_PATH_HEADROOM: float = 0.97
"""Fraction of each limit that :meth:`JointPath.rate_caps` gives a path solved in closed
form (not linear), whose derivatives come from samples."""


@dataclass
class JointPath:
    """A validated geometric path ``q(s)`` of the base angles, ``s`` in ``[0, 1]``.

    Attributes
    ----------
    grid_s : ndarray, shape (K,)
        Validation samples of the path parameter, uniform from 0 to 1 (K >= 2).
    grid_q : ndarray, shape (K, 3)
        Base angles there, rad; ``grid_q[0]`` is the start, ``grid_q[-1]`` the target.
    end_pose : ndarray, shape (3,)
        ``(tilt, azimuth, plunge)`` of the target (rad, rad, length).
    slew : float
        Angle of the pointing direction per unit ``s``, rad (0 for base-angle paths).
    linear : bool
        ``q(s)`` is affine in ``s`` (base-angle paths): derivatives are exact.
    solve : callable or None
        ``s (N,) -> q (N, 3)`` exactly on the path (``nan`` rows where it leaves the
        limits); None for linear paths.
    reach_margin, condition_number : float
        Smallest reach margin (rad) and largest condition number over the samples.
    first, second : ndarray, shape (K, 3)
        ``dq/ds`` and ``d^2q/ds^2`` at the samples (rad), computed on construction: exact
        for linear paths, second-order finite differences of the samples otherwise.
    """

    grid_s: NDArray[np.float64]
    grid_q: NDArray[np.float64]
    end_pose: NDArray[np.float64]
    slew: float
    linear: bool
    solve: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None
    reach_margin: float
    condition_number: float
    first: NDArray[np.float64] = field(init=False)
    second: NDArray[np.float64] = field(init=False)

    def __post_init__(self) -> None:
        if self.linear or self.grid_s.size < 3:
            delta = self.grid_q[-1] - self.grid_q[0]
            self.first = np.broadcast_to(delta, self.grid_q.shape)
            self.second = np.zeros_like(self.grid_q)
        else:
            step = float(self.grid_s[1] - self.grid_s[0])  # uniform grids only
            self.first = uniform_derivative(self.grid_q, step)
            self.second = uniform_derivative(self.first, step)

    @property
    def stationary(self) -> bool:
        """The path does not move (already at the target)."""
        return self.slew < 1e-12 and float(np.max(np.abs(self.grid_q - self.grid_q[0]))) < 1e-12

    def derivatives(
        self, s: NDArray[np.float64], solved: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``q``, ``dq/ds`` and ``d^2q/ds^2`` at ``s``.

        Parameters
        ----------
        s : ndarray, shape (N,)
            Path parameters in ``[0, 1]``.
        solved : ndarray, shape (N, 3), optional
            ``solve(s)`` when the caller already has it.

        Returns
        -------
        q, first, second : ndarray, shape (N, 3)
            rad. ``q`` is exact on the path (``nan`` rows where a curved path leaves the
            limits); the derivatives of a curved path are interpolated linearly between
            the samples.
        """
        if self.linear or self.solve is None:
            start = self.grid_q[0]
            delta = self.grid_q[-1] - start
            q = start + s[:, None] * delta
            return q, np.broadcast_to(delta, q.shape), np.zeros_like(q)
        q = self.solve(s) if solved is None else solved
        # Linear interpolation of the sampled derivatives: the velocities feed only the
        # Hermite segments between exact positions, so their small error does not
        # accumulate.
        grid = self.grid_s
        index = np.clip(np.searchsorted(grid, s, side="right") - 1, 0, grid.size - 2)
        weight = ((s - grid[index]) / (grid[index + 1] - grid[index]))[:, None]
        first = self.first[index] * (1.0 - weight) + self.first[index + 1] * weight
        second = self.second[index] * (1.0 - weight) + self.second[index + 1] * weight
        return q, first, second

    def rate_caps(
        self,
        max_velocity: NDArray[np.float64],
        max_acceleration: NDArray[np.float64],
        max_slew_rate: float,
        budget: float = 1.0,
    ) -> tuple[float, float]:
        """Largest ``ds/dt`` and ``d^2s/dt^2`` that keep every motor within its limits.

        Parameters
        ----------
        max_velocity : ndarray, shape (3,)
            Motor velocity limits, rad/s.
        max_acceleration : ndarray, shape (3,)
            Motor acceleration limits, rad/s^2.
        max_slew_rate : float
            Limit of the pointing direction's angular rate, rad/s.
        budget : float, optional
            Fraction of every limit the path may use.

        Returns
        -------
        rate : float
            Cap of ``ds/dt``, 1/s.
        acceleration : float
            Cap of ``d^2s/dt^2`` at that rate, 1/s^2 (a curved path keeps at most half
            of each acceleration limit for its curvature term ``q'' (ds/dt)^2``).
            Both are ``inf`` for a stationary path.
        """
        if self.stationary:
            return math.inf, math.inf
        vmax = max_velocity * budget
        amax = max_acceleration * budget
        slew_cap = max_slew_rate * budget / self.slew if self.slew > 0.0 else math.inf
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.linear:
                delta = np.abs(self.grid_q[-1] - self.grid_q[0])
                rate = min(float(np.min(vmax / delta)), slew_cap)
                return rate, float(np.min(amax / delta))
            vmax = vmax * CURVED_PATH_HEADROOM
            amax = amax * CURVED_PATH_HEADROOM
            # Between samples the derivatives may exceed the sampled values a little.
            first = np.abs(self.first)
            second = np.abs(self.second)
            first = np.maximum(first, np.roll(first, 1, axis=0)) * 1.02
            second = np.maximum(second, np.roll(second, 1, axis=0)) * 1.1
            rate = min(float(np.min(vmax / first)), slew_cap)
            # Keep at most half of the acceleration for the curvature term q'' (ds/dt)^2.
            rate = min(rate, float(np.sqrt(np.min(0.5 * amax / second))))
            accel = float(np.nanmin((amax - second * rate**2) / first))
        return rate, accel


def uniform_derivative(values: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """Second-order finite-difference derivative along axis 0 of uniform samples.

    Parameters
    ----------
    values : ndarray, shape (K, ...)
        Samples ``step`` apart, K >= 3.
    step : float
        Spacing of the samples.

    Returns
    -------
    ndarray, shape (K, ...)
        Central differences inside, one-sided second-order ones at both ends.
    """
    out = np.empty_like(values)
    out[1:-1] = (values[2:] - values[:-2]) / (2.0 * step)
    out[0] = (-3.0 * values[0] + 4.0 * values[1] - values[2]) / (2.0 * step)
    out[-1] = (3.0 * values[-1] - 4.0 * values[-2] + values[-3]) / (2.0 * step)
    return out


def slerp(start: NDArray[np.float64], end: NDArray[np.float64], s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Great-circle interpolation between unit vectors, uniform in arc length.

    Parameters
    ----------
    start, end : ndarray, shape (3,)
        Unit vectors.
    s : ndarray, shape (N,)
        Fractions of the arc, 0 at ``start``, 1 at ``end``.

    Returns
    -------
    ndarray, shape (N, 3)
        ``start`` at every ``s`` when the two are within 1e-12 rad.
    """
    angle = float(np.arccos(np.clip(start @ end, -1.0, 1.0)))
    if angle < 1e-12:
        return np.broadcast_to(start, (s.size, 3)).copy()
    sin_angle = math.sin(angle)
    return (np.sin((1.0 - s) * angle)[:, None] * start + np.sin(s * angle)[:, None] * end) / sin_angle


def unit_vector(vector: ArrayLike) -> NDArray[np.float64]:
    """``vector`` (3,) divided by its Euclidean length (not checked for zero)."""
    vector = np.asarray(vector, dtype=float)
    return vector / math.sqrt(float(vector @ vector))


def great_circle_poses(
    start: NDArray[np.float64],
    end: NDArray[np.float64],
    angle: float,
    sin_angle: float,
    s: NDArray[np.float64],
    plunge: float,
    plunge_change: float,
) -> NDArray[np.float64]:
    """Poses along the great circle from ``start`` to ``end`` with a linear plunge.

    The arithmetic of :func:`slerp` followed by
    :func:`canfield_ros.core.kinematics.tilt_azimuth_from_direction`, without their checks.

    Parameters
    ----------
    start, end : ndarray, shape (3,)
        Unit directions ``angle`` apart, ``angle`` not within 1e-9 of pi (so every
        interpolated direction is a finite unit vector and needs no validation).
    angle : float
        Angle between them, rad.
    sin_angle : float
        ``sin(angle)``.
    s : ndarray, shape (N,)
        Fractions of the arc.
    plunge : float
        Plunge at ``s = 0``, length.
    plunge_change : float
        Plunge at ``s = 1`` minus ``plunge``.

    Returns
    -------
    ndarray, shape (N, 3)
        ``(tilt, azimuth, plunge + s plunge_change)``, rad, rad, length.
    """
    out = np.empty((s.size, 3))
    if angle < 1e-12:
        direction = np.broadcast_to(start, (s.size, 3))
    else:
        direction = (np.sin((1.0 - s) * angle)[:, None] * start + np.sin(s * angle)[:, None] * end) / sin_angle
    x, y = direction[:, 0], direction[:, 1]
    out[:, 0] = np.arctan2(np.hypot(x, y), direction[:, 2])
    out[:, 1] = np.arctan2(y, x)
    out[:, 2] = plunge + s * plunge_change
    return out
