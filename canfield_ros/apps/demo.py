"""``canfield-demo``: the project's main job, the whole system in simulation.

Starts the drive simulator on a virtual CAN bus, the CAN bridge, the controller and the
fault monitor in one process and runs the failure scenario: enable, home, point in every
command scheme, block one motor mid-slew, detect it, publish the reduced workspace, keep
pointing with two motors, recover, home. Then the tracking act: a target passing across
the sky (rising near the horizon, passing near the zenith, setting) is tracked in normal
mode, then the same pass with a motor jamming early in it, tracked with two motors.
Prints a short report and writes PNG figures (and ``--report FILE.json``).

``--idle`` starts the same system and runs until interrupted, for the ``ros2`` command
line. ``--paper`` instead answers the seed paper's question with the kinematics alone:
the reduced workspace for a motor stuck at 80, 100, 120, 140 and 160 degrees.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Sequence

from canfield_ros.ros.config import load_geometry_and_limits
from canfield_ros.apps.workspace_study import (
    PAPER_STUCK_ANGLES_DEG,
    format_study,
    run_workspace_study,
)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canfield-demo", description=__doc__.split("\n\n")[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--paper", action="store_true",
                      help="only the seed paper's reduced-workspace study (no ROS)")
    mode.add_argument("--idle", action="store_true",
                      help="start the system and run until interrupted (for the ros2 CLI)")
    parser.add_argument("--out", default="out/demo", help="folder for figures (default out/demo)")
    parser.add_argument("--report", help="write the figures of the run as JSON to this file")
    parser.add_argument("--motor", type=int, choices=(1, 2, 3),
                        help="the motor that gets blocked (default 2; --paper: 1)")
    parser.add_argument("--angle", type=float,
                        help="base angle where it jams, degrees (default: mid-slew)")
    parser.add_argument("--reported", action="store_true",
                        help="the drive reports the blockage (EMCY 0x7121); default silent")
    parser.add_argument("--seed", type=int, default=7, help="seed of the degraded targets")
    parser.add_argument("--angles", type=float, nargs="+", default=list(PAPER_STUCK_ANGLES_DEG),
                        help="--paper: stuck angles in degrees")
    parser.add_argument("--config", help="--paper: ROS parameter YAML with geometry and limits")
    parser.add_argument("--pass-duration", type=float, default=20.0,
                        help="tracking act: duration of each pass across the sky, s (default 20)")
    parser.add_argument("--no-tracking", action="store_true", help="skip the tracking act")
    return parser


def _write_json(path: str, data: dict) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(data, indent=2))


def _paper(args: argparse.Namespace) -> int:
    geometry, limits = load_geometry_and_limits(args.config)
    motor = args.motor if args.motor is not None else 1
    result = run_workspace_study(geometry, limits, Path(args.out), motor, args.angles)
    sys.stdout.write(format_study(result, geometry, limits) + "\n")
    if args.report:
        report = {
            "geometry": {"b": geometry.b, "l": geometry.l},
            "nominal_reachable_fraction": result.nominal_fraction,
            "reduced": result.rows(),
            "figures": [str(path) for path in result.figures],
        }
        _write_json(args.report, report)
    return 0


def _system(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from canfield_ros.apps.bringup import CanfieldSystem
    from canfield_ros.apps.scenario import (
        ScenarioClient,
        ScenarioOptions,
        SimulatorInjector,
        run_failure_scenario,
    )
    from canfield_ros.apps.tracking_scenario import GroundTruthRecorder, run_tracking_act

    rclpy.init()
    system = CanfieldSystem()
    try:
        if args.idle:
            sys.stdout.write("canfield-demo: system running in /canfield (Ctrl-C to stop)\n")
            sys.stdout.flush()
            try:
                system.spin_forever()
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            return 0
        client = ScenarioClient()
        system.add_node(client)
        system.start()
        options = ScenarioOptions(
            stuck_motor=args.motor if args.motor is not None else 2,
            stuck_angle=None if args.angle is None else math.radians(args.angle),
            reported=args.reported,
            seed=args.seed,
        )

        def say(line: str) -> None:
            sys.stdout.write(f"  {line}\n")
            sys.stdout.flush()

        sys.stdout.write("canfield-demo: the failure scenario\n")
        injector = SimulatorInjector(system.drive_sim.simulator)
        recorder = GroundTruthRecorder(system.drive_sim.simulator)
        report = run_failure_scenario(client, injector, options, say)
        tracking = None
        if not args.no_tracking:
            if not args.pass_duration >= 4.0:
                raise ValueError(f"--pass-duration must be at least 4 s, got {args.pass_duration:g}")
            sys.stdout.write("canfield-demo: the tracking act\n")
            tracking = run_tracking_act(client, recorder, injector, system.controller.planner.settings,
                                        args.pass_duration, stuck_motor=options.stuck_motor, log=say)
        figures = _figures(args, client, report, tracking)
        _summary(report, figures, tracking)
        if args.report:
            data = report.as_dict()
            if tracking is not None:
                data["tracking"] = tracking.as_dict()
            data["figures"] = [str(path) for path in figures]
            _write_json(args.report, data)
        if system.callback_errors:
            # The system went on, but a callback raising is a bug: the run is not clean.
            sys.stderr.write(f"canfield-demo: {system.callback_errors} callback(s) raised (logged above)\n")
            return 1
        return 0
    except RuntimeError as error:
        sys.stderr.write(f"canfield-demo: scenario failed: {error}\n")
        return 1
    finally:
        system.shutdown()
        if rclpy.ok():
            rclpy.shutdown()


def _figures(args: argparse.Namespace, client, report, tracking=None) -> list[Path]:
    from canfield_ros.apps.plotting import plot_pointing_timeline, plot_reduced_workspace, plot_tracking_passes
    from canfield_ros.core.workspace import nominal_workspace, reduced_workspace

    geometry, limits = load_geometry_and_limits()
    out = Path(args.out)
    reduced = reduced_workspace(geometry, limits, report.stuck_motor, report.stuck_angle)
    nominal = nominal_workspace(geometry, limits, reduced.grid)
    figures = [
        plot_reduced_workspace(out / "workspace_nominal_vs_reduced.png", geometry, reduced, nominal),
        plot_pointing_timeline(out / "pointing_timeline.png", client.statuses, client.pointing_log,
                               report.timeline),
    ]
    if tracking is not None:
        figures.append(plot_tracking_passes(
            out / "tracking_passes.png", tracking.runs["normal"], tracking.runs["degraded"],
            tracking.degraded["stuck_motor"], tracking.degraded["jam_time_s"],
            tracking.degraded["detected_time_s"]))
    return figures


def _summary(report, figures: Sequence[Path], tracking=None) -> None:
    reached = [t for t in report.degraded_targets if t.get("error_rad") is not None]
    projected = [t for t in reached if t["projected"]]
    lines = [
        "report:",
        f"  stuck motor {report.stuck_motor} at {report.stuck_angle:.4f} rad "
        f"({math.degrees(report.stuck_angle):.1f} deg); cause: {report.fault_cause}",
        f"  detection latency {1e3 * report.detection_latency_s:.1f} ms; workspace published "
        f"{1e3 * report.workspace_latency_s:.1f} ms after detection",
        f"  reachable fraction of the hemisphere: nominal {100 * report.reachable_fraction_nominal:.1f}%"
        f", reduced {100 * report.reachable_fraction_reduced:.1f}%",
        f"  max pointing error at rest in normal mode: {report.max_pointing_error_normal_rad:.2e} rad",
        f"  degraded mode: {len(reached)} targets executed ({len(projected)} projected onto the "
        f"reduced workspace), max error "
        f"{max((t['error_rad'] for t in reached), default=float('nan')):.4f} rad",
        f"  scenario time {report.duration_s:.1f} s",
    ]
    if tracking is not None:
        normal, degraded = tracking.normal, tracking.degraded
        lines += [
            f"  tracking a pass at {math.degrees(tracking.rate):.2f} deg/s: normal mode max error "
            f"{normal['max_error_rad']:.2e} rad, RMS {normal['rms_error_rad']:.2e} rad",
            f"  the same pass with motor {degraded['stuck_motor']} stuck: error to the target max "
            f"{degraded['max_error_rad']:.3f} rad; to the nearest reachable direction RMS "
            f"{degraded['rms_tracking_error_rad']:.1e} rad; stuck motor moved "
            f"{degraded['stuck_motor_motion_rad']:.1e} rad",
        ]
    lines += [f"  figure: {path}" for path in figures]
    sys.stdout.write("\n".join(lines) + "\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        if args.paper:
            return _paper(args)
        return _system(args)
    except (ValueError, OSError) as error:
        sys.stderr.write(f"canfield-demo: error: {error}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
