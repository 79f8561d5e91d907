#!/usr/bin/env python3
"""Benchmark of the closed-form kinematics core (not a test: it prints figures).

Measures, in one run on this machine:
* scalar forward (pointing) and inverse calls/s, median time per call;
* vectorised inverse poses/s;
* reduced workspace over 10^5 directions;
* as the baseline, a generic numerical solve of the same loop-closure equations with
  scipy.optimize (what one would write without the closed form), and the ratio.

Run: ``.venv/bin/python scripts/bench_kinematics.py [--quick]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy import optimize

from canfield_ros.core import kinematics as kin
from canfield_ros.core import workspace as ws
from canfield_ros.ros.config import load_geometry_and_limits


def median_call_seconds(function, arguments, repeat: int) -> float:
    """Median wall time of one call over ``repeat`` calls cycling through ``arguments``."""
    samples = []
    for index in range(repeat):
        argument = arguments[index % len(arguments)]
        start = time.perf_counter()
        function(argument)
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def numerical_inverse(geometry: kin.Geometry, target: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """Base angles by Newton-type root finding on the loop closure (the baseline).

    The unknowns are the three base angles; the equations say that each midpoint lies on
    the mirror plane of the target pose, ``n.M_i(theta_i) - p n_z = 0``. Written without
    the closed form, it is solved jointly with scipy.optimize.root.
    """
    tilt, azimuth, plunge = target
    normal = np.array([np.sin(tilt / 2) * np.cos(azimuth), np.sin(tilt / 2) * np.sin(azimuth),
                       np.cos(tilt / 2)])
    hinges = kin.base_hinges(geometry)

    def residual(theta: np.ndarray) -> np.ndarray:
        mids = kin.midpoints(geometry, theta)
        # |M_i - B_i| = l holds by construction; the closure is |M_i - D_i| = l with D_i
        # the mirror image of B_i, i.e. M_i on the plane.
        distal = hinges - 2.0 * (hinges @ normal - plunge * normal[2])[:, None] * normal
        return np.linalg.norm(mids - distal, axis=-1) - geometry.l

    solution = optimize.root(residual, guess, method="hybr", tol=1e-12)
    return solution.x


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args()
    repeat = 2000 if args.quick else 20000
    geometry, limits = load_geometry_and_limits()
    rng = np.random.default_rng(1)

    poses = np.column_stack([rng.uniform(0.0, 1.0, 256), rng.uniform(-np.pi, np.pi, 256),
                             rng.uniform(0.06, 0.11, 256)])
    solved = kin.base_angles_from_pointing(geometry, poses, limits=limits)
    poses = poses[solved.reachable]
    angles = solved.base_angles[solved.reachable]

    forward_s = median_call_seconds(lambda t: kin.pointing_from_base_angles(geometry, t),
                                    list(angles), repeat)
    forward_full_s = median_call_seconds(lambda t: kin.forward_kinematics(geometry, t),
                                         list(angles), repeat)
    inverse_s = median_call_seconds(
        lambda p: kin.base_angles_from_pointing(geometry, p, limits=limits), list(poses), repeat
    )

    count = 10**6
    batch = np.column_stack([rng.uniform(0.0, 1.0, count), rng.uniform(-np.pi, np.pi, count),
                             rng.uniform(0.06, 0.11, count)])
    timings = []
    for _ in range(3 if args.quick else 5):
        start = time.perf_counter()
        kin.base_angles_from_pointing(geometry, batch, limits=limits)
        timings.append(time.perf_counter() - start)
    vector_rate = count / min(timings)

    grid = ws.direction_grid(200, 500)  # 10^5 directions
    workspace_times = []
    for _ in range(5 if args.quick else 20):
        start = time.perf_counter()
        ws.reduced_workspace(geometry, limits, 2, np.radians(120.0), grid)
        workspace_times.append(time.perf_counter() - start)
    workspace_s = statistics.median(workspace_times)

    # Baseline: the generic numerical solve, started from the home pose.
    guess = np.full(3, 2.3)
    baseline_count = 200 if args.quick else 1000
    start = time.perf_counter()
    worst = 0.0
    for pose, expected in zip(poses[:baseline_count], angles[:baseline_count]):
        theta = numerical_inverse(geometry, pose, guess)
        worst = max(worst, float(np.max(np.abs(theta - expected))))
    baseline_inverse_s = (time.perf_counter() - start) / min(baseline_count, len(poses))
    baseline_workspace_s = baseline_inverse_s * grid.directions.size / 3

    print("Canfield kinematics benchmark (this machine, one run)")
    print(f"  scalar forward (pointing)  : {forward_s * 1e6:8.2f} us/call  "
          f"({1 / forward_s:,.0f} calls/s)   target <= 20 us")
    print(f"  scalar forward (full pose) : {forward_full_s * 1e6:8.2f} us/call  "
          f"({1 / forward_full_s:,.0f} calls/s)")
    print(f"  scalar inverse             : {inverse_s * 1e6:8.2f} us/call  "
          f"({1 / inverse_s:,.0f} calls/s)   target <= 20 us")
    print(f"  vectorised inverse         : {vector_rate:,.0f} poses/s   target >= 2,000,000")
    print(f"  reduced workspace 1e5 dirs : {workspace_s * 1e3:8.2f} ms   target <= 50 ms")
    print(f"  baseline scipy root (IK)   : {baseline_inverse_s * 1e6:8.1f} us/call "
          f"(max deviation from the closed form {worst:.1e} rad)")
    print(f"  ratio closed/numerical, scalar inverse   : {baseline_inverse_s / inverse_s:8.0f} x")
    print(f"  ratio closed/numerical, reduced workspace: "
          f"{baseline_workspace_s / workspace_s:8.0f} x   target >= 100 x")


if __name__ == "__main__":
    main()
