"""Time laws of the motion planner, pure numpy (no ROS): the trapezoid, the brake, the samples.

The planner (:mod:`canfield_ros.core.motion_planner`) moves all three motors along one
geometric path ``q(s)``, ``s`` in ``[0, 1]`` (:mod:`canfield_ros.core.planning_paths`), timed by
one :class:`TrapezoidTimeLaw` ``s(t)``, so the motors start and finish together. When a
new command replaces a motion in progress, a per-motor :class:`Brake` from the current
velocity is superposed. :func:`trajectory_sample_times` chooses the times at which the
resulting trajectory is sampled.

Times are seconds from the start of the motion (0), angles radians; ``s`` is
dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["TrapezoidTimeLaw", "Brake", "trajectory_sample_times"]


@dataclass(frozen=True)
class TrapezoidTimeLaw:
    """Trapezoidal ``s(t)`` from rest at ``s = 0`` to rest at ``s = 1``, starting at ``delay``.

    ``s`` accelerates at ``acceleration`` up to ``rate``, cruises, and decelerates at the
    same magnitude to rest at 1 (a triangle when ``rate`` is never reached). A law with
    ``rate <= 0`` does not move: it is at ``s = 1`` from the start (the path is already
    at its target). Build one with :meth:`fastest`, which clamps the caps.

    Attributes
    ----------
    rate : float
        Peak ``ds/dt``, 1/s.
    acceleration : float
        ``|d^2s/dt^2|`` while accelerating or decelerating, 1/s^2.
    delay : float
        Time at which the motion starts, s (at rest at 0 before it).
    """

    rate: float
    acceleration: float
    delay: float = 0.0

    # The derived quantities are read many times per plan: computed once per law
    # (cached_property writes the instance dict, which a frozen dataclass allows).
    @cached_property
    def ramp(self) -> float:
        """Duration of the acceleration phase (and of the deceleration phase), s."""
        return self.rate / self.acceleration if self.acceleration > 0.0 else 0.0

    @cached_property
    def cruise(self) -> float:
        """Duration of the constant-rate phase, s (0 for a triangle)."""
        return max(0.0, 1.0 / self.rate - self.ramp) if self.rate > 0.0 else 0.0

    @cached_property
    def duration(self) -> float:
        """Duration of the motion, s, not counting :attr:`delay`."""
        return 2.0 * self.ramp + self.cruise

    @property
    def knots(self) -> list[float]:
        """Times where the acceleration of ``s`` switches, s (from 0, the delay included):
        start, end of the ramp, start of the deceleration, end."""
        ramp, cruise = self.ramp, self.cruise
        return [self.delay, self.delay + ramp, self.delay + ramp + cruise, self.delay + self.duration]

    @staticmethod
    def fastest(rate: float, acceleration: float, delay: float = 0.0) -> "TrapezoidTimeLaw":
        """The fastest law within a rate cap and an acceleration cap.

        Parameters
        ----------
        rate : float
            Largest allowed ``ds/dt``, 1/s (may be ``inf``).
        acceleration : float
            Largest allowed ``|d^2s/dt^2|``, 1/s^2.
        delay : float, optional
            Start time, s.

        Returns
        -------
        TrapezoidTimeLaw
            A triangle when the cruise rate is never reached; a law that does not move
            (``rate`` 0) unless both caps are positive and ``acceleration`` is finite.
        """
        if not (rate > 0.0 and acceleration > 0.0 and math.isfinite(acceleration)):
            return TrapezoidTimeLaw(0.0, 0.0, delay)
        # The peak rate of a law over s in [0, 1] is at most sqrt(acceleration) (the
        # triangle): clamp first, so that a huge rate cap cannot overflow rate/acceleration
        # products into a "law" that does not move.
        rate = min(rate, math.sqrt(acceleration))
        return TrapezoidTimeLaw(rate, acceleration, delay)

    def evaluate(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``s``, ``ds/dt`` (1/s) and ``d^2s/dt^2`` (1/s^2) at times ``t``.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Times, s from 0.

        Returns
        -------
        s, rate, acceleration : ndarray, shape (N,)
        """
        if self.rate <= 0.0:
            ones = np.ones_like(t)
            return ones, np.zeros_like(t), np.zeros_like(t)
        # In plain floats per time: a trajectory has some tens of points, where the two
        # dozen numpy calls of a vectorised version cost more. Each branch is the
        # arithmetic of the phase it stands for (before the delay: at rest at 0; from
        # ``duration`` on: at rest at 1; ``tau**2`` as numpy squares, ``tau * tau``).
        a, v, ramp, duration, delay = self.acceleration, self.rate, self.ramp, self.duration, self.delay
        decel_start = ramp + self.cruise
        half_a = 0.5 * a
        cruise_base = 0.5 * a * ramp**2
        rows: list[tuple[float, float, float]] = []  # (s, ds/dt, d2s/dt2) at each time
        for time in t.tolist():
            tau = time - delay
            if tau < 0.0:  # t < delay exactly: the difference keeps the sign
                rows.append((0.0, 0.0, 0.0))
            elif tau >= duration:
                rows.append((1.0, 0.0, 0.0))
            elif tau < ramp:
                rows.append((half_a * (tau * tau), a * tau, a))
            elif tau > decel_start:
                back = duration - tau
                rows.append((1.0 - half_a * (back * back), a * back, -a))
            else:
                rows.append((cruise_base + v * (tau - ramp), v, 0.0))
        s, rate, accel = np.array(rows, dtype=float).reshape(-1, 3).T.copy()
        return s, rate, accel


@dataclass(frozen=True)
class Brake:
    """Each motor decelerates from ``velocity`` to rest at its own ``deceleration``.

    Attributes
    ----------
    velocity : ndarray, shape (3,)
        Motor velocities at ``t = 0``, rad/s.
    deceleration : ndarray, shape (3,)
        Magnitude of each motor's deceleration, rad/s^2, > 0.
    """

    velocity: NDArray[np.float64]
    deceleration: NDArray[np.float64]

    @cached_property
    def stop_times(self) -> NDArray[np.float64]:
        """Time to rest per motor, s, shape (3,) (computed once: read several times per plan)."""
        return np.abs(self.velocity) / self.deceleration

    @cached_property
    def stop_time_list(self) -> list[float]:
        """:attr:`stop_times` as plain floats."""
        return self.stop_times.tolist()

    @property
    def travel(self) -> NDArray[np.float64]:
        """Signed distance to rest per motor, rad, shape (3,)."""
        return self.velocity * self.stop_times * 0.5

    def evaluate(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Offset from the start (rad), rate (rad/s) and acceleration (rad/s^2) at times ``t``.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Times, s from 0.

        Returns
        -------
        offset, rate, acceleration : ndarray, shape (N, 3)
            Constant (at rest, at :attr:`travel`) once a motor has stopped.
        """
        stop = self.stop_times
        tau = np.minimum(t[:, None], stop)
        signed = np.sign(self.velocity) * self.deceleration
        offset = self.velocity * tau - 0.5 * signed * tau**2
        moving = t[:, None] < stop
        rate = np.where(moving, self.velocity - signed * tau, 0.0)
        accel = np.where(moving, -signed, 0.0)
        return offset, rate, accel


def trajectory_sample_times(
    duration: float,
    knots: Sequence[float],
    point_period: float,
    max_points: int,
    max_duration: float,
) -> NDArray[np.float64]:
    """Sample times of a motion: uniform, at most ``point_period`` apart, plus the knots.

    Parameters
    ----------
    duration : float
        Length of the motion, s.
    knots : sequence of float
        Times (s) where an acceleration switches (:attr:`TrapezoidTimeLaw.knots`,
        :attr:`Brake.stop_time_list`); those strictly inside the motion become points,
        unless within a millisecond (a quarter period for shorter periods) of another.
    point_period : float
        Largest spacing of the uniform points, s, > 0.
    max_points : int
        Most points allowed (the uniform ones plus every knot).
    max_duration : float
        Longest motion allowed, s.

    Returns
    -------
    ndarray, shape (N,)
        Strictly increasing times from 0 to ``duration`` exactly; ``[0.]`` when
        ``duration <= 0``.

    Raises
    ------
    ValueError
        When ``duration`` exceeds ``max_duration`` (or is nan), or the points would
        exceed ``max_points``; the message names the value and the limit.
    """
    if duration <= 0.0:
        return np.zeros(1)
    if not duration <= max_duration:
        raise ValueError(
            f"the motion would last {duration:.6g} s: longer than MAX_PLAN_DURATION = {max_duration:g} s")
    count = max(1, int(math.ceil(duration / point_period - 1e-9)))
    if count + 1 + len(knots) > max_points:
        raise ValueError(
            f"the motion would need {count + 1} trajectory points ({duration:.6g} s at point_period "
            f"{point_period:g} s): more than MAX_PLAN_POINTS = {max_points}")
    # np.linspace(0, duration, count + 1) in plain floats (its arithmetic: i * step,
    # or i / count * duration when the step underflows; the end exactly): a few tens
    # of points, where numpy's per-call costs dominate.
    step = duration / count
    if step == 0.0:
        uniform = [i / count * duration for i in range(count)]
    else:
        uniform = [i * step for i in range(count)]
    uniform.append(duration)
    # A point within a millisecond of the one before adds nothing (keep the ends); with
    # a point period of a few milliseconds, within a quarter period (the uniform points
    # themselves are a period apart and must all stay: a 1 ms period once lost every
    # interior point to this rule).
    close = min(1e-3, 0.25 * step) if step > 0.0 else 1e-3
    extra = [float(k) for k in knots if close < k < duration - close]
    if not extra:
        return np.array(uniform)
    merged = sorted(uniform + extra)
    last = len(merged) - 1
    times = [merged[0]]
    times.extend(merged[k] for k in range(1, len(merged)) if k == last or merged[k] - merged[k - 1] > close)
    if len(times) > 2 and times[-1] - times[-2] <= close:
        del times[-2]
    return np.array(times)
