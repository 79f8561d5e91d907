"""``canfield-kin``: the kinematics core on the command line, JSON on stdout.

Exit codes: 0 success; 1 the request is well formed but infeasible (a one-line reason on
stderr names the arm or limit); 2 malformed input (usage on stderr). Never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any, Sequence

import numpy as np

from canfield_ros.core import kinematics as kin
from canfield_ros.core import workspace as ws
from canfield_ros.ros.config import (
    default_config_dir,
    geometry_from_parameters,
    limits_from_parameters,
    load_parameters,
)

EXIT_INFEASIBLE = 1
EXIT_USAGE = 2


class _Infeasible(Exception):
    """A well-formed request that the joint cannot satisfy."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's default exits 2 with usage too
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="canfield-kin",
        description="Canfield joint kinematics (conventions: docs/kinematics-conventions.md).",
    )
    parser.add_argument("--b", type=float, help="hinge spacing b (with --l)")
    parser.add_argument("--l", type=float, help="link length l (with --b)")
    parser.add_argument("--config", help="ROS parameter YAML with geometry and limits")
    parser.add_argument("--deg", action="store_true", help="angles in degrees, in and out")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fk = commands.add_parser("fk", help="base angles -> pointing, plunge, centre, (theta,p,phi)")
    for name in ("T1", "T2", "T3"):
        fk.add_argument(name, type=float, help=f"base angle {name[1]}")

    ik = commands.add_parser("ik", help="(tilt, azimuth, plunge) -> base angles")
    ik.add_argument("--tilt", type=float, required=True)
    ik.add_argument("--azimuth", type=float, required=True)
    ik.add_argument("--plunge", type=float, required=True)
    ik.add_argument("--branches", nargs=3, choices=("out", "in"), default=["out"] * 3,
                    metavar="{out,in}", help="branch of arms 1-3 (default: out out out)")

    tpp = commands.add_parser("tpp", help="(theta, p, phi) -> every configuration")
    tpp.add_argument("THETA", type=float, help="base angle of the reference arm")
    tpp.add_argument("P", type=float, help="plunge")
    tpp.add_argument("PHI", type=float, help="position of D_k on the circle K")
    tpp.add_argument("--arm", type=int, default=1, help="reference arm 1, 2 or 3")

    workspace = commands.add_parser("workspace", help="reduced workspace with a motor stuck")
    workspace.add_argument("--stuck-motor", type=int, required=True)
    workspace.add_argument("--stuck-angle", type=float, required=True)
    workspace.add_argument("--motor-range", type=float, nargs=2, metavar=("LO", "HI"))
    workspace.add_argument("--plunge-range", type=float, nargs=2, metavar=("LO", "HI"))
    workspace.add_argument("--plot", help="write a PNG of the workspace")
    return parser


def _geometry_and_limits(args: argparse.Namespace) -> tuple[kin.Geometry, kin.Limits]:
    """Geometry from --b/--l or --config (default: the package config); limits likewise.

    With --b/--l and no --config, the motors range over [0, 2 pi] and the plunge over
    (0, l]: pure geometry.
    """
    if (args.b is None) != (args.l is None):
        raise ValueError("--b and --l go together")
    if args.b is not None and args.config is not None:
        raise ValueError("give either --b/--l or --config, not both")
    if args.b is not None:
        geometry = kin.Geometry(args.b, args.l)
        limits = kin.Limits((0.0,) * 3, (2 * math.pi,) * 3, 1e-9 * geometry.l, geometry.l)
        return geometry, limits
    path = args.config if args.config is not None else default_config_dir() / "geometry.yaml"
    try:
        parameters = load_parameters(path)
    except OSError as error:
        raise ValueError(f"cannot read --config {path}: {error.strerror}") from error
    geometry = geometry_from_parameters(parameters)
    return geometry, limits_from_parameters(parameters, geometry)


def _angle_in(value: float, deg: bool) -> float:
    return math.radians(value) if deg else value


def _angle_out(value: float, deg: bool) -> float | None:
    if not np.isfinite(value):
        return None
    return float(math.degrees(value)) if deg else float(value)


def _fk(args: argparse.Namespace, geometry: kin.Geometry) -> dict[str, Any]:
    angles = np.array([_angle_in(v, args.deg) for v in (args.T1, args.T2, args.T3)])
    fk = kin.forward_kinematics(geometry, angles)
    if not bool(fk.valid):
        raise _Infeasible("no pose: the midpoints are collinear or the mirror plane is vertical")
    tpp = kin.tpp_from_base_angles(geometry, angles, arm=1)
    result: dict[str, Any] = {
        "tilt": _angle_out(float(fk.tilt), args.deg),
        "azimuth": _angle_out(float(fk.azimuth), args.deg),
        "plunge": float(fk.plunge),
        "center": [float(v) for v in fk.distal_center],
        "pointing_vector": [float(v) for v in fk.pointing],
    }
    if int(tpp.degeneracy) == 0:
        theta, p, phi = (float(v) for v in tpp.tpp)
        result["tpp"] = {"theta": _angle_out(theta, args.deg), "p": p, "phi": _angle_out(phi, args.deg)}
    else:
        result["tpp"] = None
        result["tpp_degenerate"] = kin.TppDegeneracy(int(tpp.degeneracy)).name.lower()
    return result


def _ik(args: argparse.Namespace, geometry: kin.Geometry, limits: kin.Limits) -> dict[str, Any]:
    pose = np.array([_angle_in(args.tilt, args.deg), _angle_in(args.azimuth, args.deg), args.plunge])
    requested = [kin.KNEE_IN if name == "in" else kin.KNEE_OUT for name in args.branches]
    solution = kin.base_angles_from_pointing(geometry, pose, requested, limits=limits)
    branches = kin.all_base_angle_branches(geometry, pose, limits=limits)
    if not bool(solution.reachable):
        others = int(np.count_nonzero(branches.reachable))
        hint = f" ({others} other branch combinations reach it: see --branches)" if others else ""
        raise _Infeasible(
            f"unreachable on branches {' '.join(args.branches)}: {solution.reason()}{hint}"
        )
    reachable = [
        {
            "branches": ["in" if b else "out" for b in branches.branches[i]],
            "base_angles": [_angle_out(v, args.deg) for v in branches.base_angles[i]],
        }
        for i in range(len(branches.branches))
        if branches.reachable[i]
    ]
    return {
        "base_angles": [_angle_out(v, args.deg) for v in solution.base_angles],
        "reach_margin": [_angle_out(v, args.deg) for v in solution.reach_margin],
        "branches": reachable,
    }


def _tpp(args: argparse.Namespace, geometry: kin.Geometry, limits: kin.Limits) -> dict[str, Any]:
    theta, p, phi = args.THETA, args.P, args.PHI
    values = np.array([_angle_in(theta, args.deg), p, _angle_in(phi, args.deg)])
    result = kin.base_angles_from_tpp(geometry, values, arm=args.arm, limits=limits)
    degeneracy = int(result.degeneracy)
    if degeneracy:
        name = kin.TppDegeneracy(degeneracy).name.lower().replace("_", " ")
        raise _Infeasible(f"phi is undefined for arm {args.arm}: {name}")
    configurations = [
        [_angle_out(v, args.deg) for v in result.base_angles[i]]
        for i in range(result.base_angles.shape[0])
        if result.valid[i]
    ]
    if not configurations:
        raise _Infeasible(
            "no configuration: " + "; ".join(kin.describe_failure(row) for row in result.failure)
        )
    tilt, azimuth, plunge = (float(v) for v in result.pointing)
    return {
        "configurations": configurations,
        "pointing": {"tilt": _angle_out(tilt, args.deg), "azimuth": _angle_out(azimuth, args.deg),
                     "plunge": plunge},
    }


def _workspace(
    args: argparse.Namespace, geometry: kin.Geometry, limits: kin.Limits
) -> dict[str, Any]:
    lower, upper = limits.motor_lower, limits.motor_upper
    if args.motor_range is not None:
        low, high = (_angle_in(v, args.deg) for v in args.motor_range)
        lower, upper = (low,) * 3, (high,) * 3
    plunge_low, plunge_high = limits.plunge_lower, limits.plunge_upper
    if args.plunge_range is not None:
        plunge_low, plunge_high = args.plunge_range
    limits = kin.Limits(lower, upper, plunge_low, plunge_high).check_geometry(geometry)
    stuck_angle = _angle_in(args.stuck_angle, args.deg)
    reduced = ws.reduced_workspace(geometry, limits, args.stuck_motor, stuck_angle)
    nominal = ws.nominal_workspace(geometry, limits, reduced.grid)

    def span(values: tuple[float, float] | None, angle: bool) -> list[float | None] | None:
        if values is None:
            return None
        return [_angle_out(v, args.deg) if angle else float(v) for v in values]

    result: dict[str, Any] = {
        "stuck_motor": args.stuck_motor,
        "stuck_angle": _angle_out(stuck_angle, args.deg),
        "reachable_fraction": reduced.reachable_fraction,
        "nominal_reachable_fraction": nominal.reachable_fraction,
        "tilt_range": span(reduced.extents["tilt_range"], True),
        "azimuth_range": span(reduced.extents["azimuth_range"], True),
        "plunge_range": span(reduced.extents["plunge_range"], False),
    }
    if args.plot:
        from canfield_ros.apps.plotting import plot_reduced_workspace

        result["plot"] = str(plot_reduced_workspace(args.plot, geometry, reduced, nominal))
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``canfield-kin``; returns the exit code (console-script entry point)."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    try:
        geometry, limits = _geometry_and_limits(args)
        if args.command == "fk":
            result = _fk(args, geometry)
        elif args.command == "ik":
            result = _ik(args, geometry, limits)
        elif args.command == "tpp":
            result = _tpp(args, geometry, limits)
        else:
            result = _workspace(args, geometry, limits)
    except _Infeasible as reason:
        sys.stderr.write(f"canfield-kin: infeasible: {reason}\n")
        return EXIT_INFEASIBLE
    except ValueError as error:
        parser.print_usage(sys.stderr)
        sys.stderr.write(f"canfield-kin: error: {error}\n")
        return EXIT_USAGE
    try:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
        sys.stdout.flush()
    except BrokenPipeError:
        # The reader went away (e.g. `| head`): not an error of ours, and no traceback
        # when Python flushes stdout again at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


if __name__ == "__main__":
    sys.exit(main())
