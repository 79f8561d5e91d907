"""Figures of the workspace (matplotlib, headless).

Kept apart from the kinematics core so that importing the core never imports matplotlib.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from canfield_ros.core.kinematics import Geometry, Limits, forward_kinematics
from canfield_ros.core.tracking import pointing_error
from canfield_ros.core.workspace import NominalWorkspace, ReducedWorkspace

__all__ = ["plot_pointing_timeline", "plot_reduced_workspace", "plot_tracking_passes", "plot_workspace_panels"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(figure, path: str | Path, dpi: int) -> Path:
    """Write ``figure`` as PNG to ``path`` (creating its folder) and free it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi)
    _pyplot().close(figure)
    return path


def _draw_joint(axes, geometry: Geometry, base_angles: Sequence[float]) -> None:
    fk = forward_kinematics(geometry, np.asarray(base_angles, dtype=float))
    if not bool(fk.valid):
        return
    base = np.vstack([fk.base_hinges, fk.base_hinges[:1]])
    distal = np.vstack([fk.distal_hinges, fk.distal_hinges[:1]])
    axes.plot(*base.T, color="0.3", lw=1.5)
    axes.plot(*distal.T, color="tab:blue", lw=1.5)
    for i in range(3):
        arm = np.vstack([fk.base_hinges[i], fk.midpoints[i], fk.distal_hinges[i]])
        axes.plot(*arm.T, color="0.5", lw=1.0)


def _scatter_workspace(axes, workspace: ReducedWorkspace, geometry: Geometry, title: str) -> None:
    centers = workspace.distal_center[workspace.reachable]
    if centers.size:
        color = workspace.plunge[workspace.reachable]
        axes.scatter(*centers.T, c=color, s=1.0, cmap="viridis", alpha=0.6)
    span = 2.2 * geometry.l
    axes.set_xlim(-span, span)
    axes.set_ylim(-span, span)
    axes.set_zlim(0.0, span)
    axes.set_title(title, fontsize=9)
    axes.set_xlabel("x")
    axes.set_ylabel("y")
    axes.set_zlabel("z")


def plot_reduced_workspace(
    path: str | Path,
    geometry: Geometry,
    workspace: ReducedWorkspace,
    nominal: NominalWorkspace | None = None,
) -> Path:
    """Write a PNG of one reduced workspace: distal-centre cloud and a polar direction map.

    Parameters
    ----------
    path : str or Path
        Output PNG file.
    geometry : Geometry
    workspace : ReducedWorkspace
    nominal : NominalWorkspace, optional
        Drawn underneath the reduced directions in the polar map.

    Returns
    -------
    Path
        The file written.
    """
    plt = _pyplot()
    figure = plt.figure(figsize=(10, 4.6))
    cloud = figure.add_subplot(1, 2, 1, projection="3d")
    title = (
        f"motor {workspace.stuck_motor} stuck at {np.degrees(workspace.stuck_angle):.0f} deg: "
        f"{100 * workspace.reachable_fraction:.1f}% of the hemisphere"
    )
    _scatter_workspace(cloud, workspace, geometry, "distal plate centres\n" + title)
    reachable = np.argwhere(workspace.reachable)
    if reachable.size:
        middle = reachable[len(reachable) // 2]
        _draw_joint(cloud, geometry, workspace.base_angles[tuple(middle)])
    polar = figure.add_subplot(1, 2, 2, projection="polar")
    tilt, azimuth = workspace.grid.tilt_azimuth
    if nominal is not None:
        polar.scatter(azimuth[nominal.reachable], np.degrees(tilt[nominal.reachable]),
                      s=0.5, color="0.85", label="nominal")
    polar.scatter(azimuth[workspace.reachable], np.degrees(tilt[workspace.reachable]),
                  s=0.5, color="tab:orange", label="reduced")
    polar.scatter(azimuth[workspace.boundary], np.degrees(tilt[workspace.boundary]),
                  s=0.8, color="tab:red", label="boundary")
    polar.set_rmax(90.0)
    polar.set_title("pointing directions (radius = tilt, deg)", fontsize=9)
    polar.legend(loc="lower left", fontsize=7, markerscale=8)
    figure.tight_layout()
    return _save(figure, path, 110)


def plot_workspace_panels(
    path: str | Path,
    geometry: Geometry,
    limits: Limits,
    workspaces: Sequence[ReducedWorkspace],
) -> Path:
    """Write the paper's figure: one distal-centre cloud per stuck angle, side by side."""
    plt = _pyplot()
    count = len(workspaces)
    columns = min(3, count)
    rows = int(np.ceil(count / columns))
    figure = plt.figure(figsize=(4.2 * columns, 4.0 * rows))
    for index, workspace in enumerate(workspaces):
        axes = figure.add_subplot(rows, columns, index + 1, projection="3d")
        title = (
            f"theta{workspace.stuck_motor} = {np.degrees(workspace.stuck_angle):.0f} deg: "
            f"{100 * workspace.reachable_fraction:.1f}%"
        )
        _scatter_workspace(axes, workspace, geometry, title)
    figure.suptitle(
        f"Reduced workspace, b = {geometry.b:g}, l = {geometry.l:g}, healthy motors "
        f"{np.degrees(limits.lower.min()):.0f}-{np.degrees(limits.upper.max()):.0f} deg",
        fontsize=10,
    )
    figure.tight_layout()
    return _save(figure, path, 100)


def plot_pointing_timeline(
    path: str | Path,
    statuses: Sequence[tuple[float, object]],
    pointing_log: Sequence[tuple[float, float, float, float]],
    timeline: dict[str, float],
) -> Path:
    """Commanded against achieved pointing over time, with the fault marked.

    Parameters
    ----------
    path : str or Path
        Output PNG.
    statuses : sequence of (time, diagnostic_msgs/DiagnosticStatus)
        The controller's status messages (accepted commands carry ``target_pointing``).
    pointing_log : sequence of (time, tilt, azimuth, plunge)
        Measured pointing (``state/pointing``).
    timeline : dict
        ``onset`` and ``detected`` times, same clock as the logs (s).
    """
    from canfield_ros.ros.ros_conversions import vector_from_diagnostic_value  # ROS-side only

    plt = _pyplot()
    log = np.asarray(pointing_log, dtype=float).reshape(-1, 4)
    figure, axes = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True)
    labels = ("tilt [rad]", "azimuth [rad]", "plunge [m]")
    commanded_t, commanded = [], []
    for stamp, status in statuses:
        values = {item.key: item.value for item in status.values}
        if values.get("result") == "accepted" and "target_pointing" in values:
            try:
                target = vector_from_diagnostic_value(values["target_pointing"])
            except ValueError:
                continue
            commanded_t.append(stamp)
            commanded.append(target)
    start = log[0, 0] if log.size else min(timeline.values(), default=0.0)
    planned = np.asarray(commanded, dtype=float).reshape(-1, 3)
    # Azimuths in (-pi, pi] on both curves, so one direction is drawn at one height.
    planned[:, 1] = np.angle(np.exp(1j * planned[:, 1]))
    for index, axis in enumerate(axes):
        if log.size:
            axis.plot(log[:, 0] - start, log[:, index + 1], color="tab:blue", lw=1.2,
                      label="achieved (measured)")
        if commanded:
            axis.step(np.asarray(commanded_t) - start, planned[:, index], where="post",
                      color="tab:orange", lw=1.0, ls="--",
                      label="planned target (projected in degraded mode)")
        for key, color in (("onset", "tab:red"), ("detected", "black")):
            if key in timeline:
                axis.axvline(timeline[key] - start, color=color, lw=0.8,
                             label={"onset": "blockage", "detected": "fault detected"}[key])
        axis.set_ylabel(labels[index])
    axes[0].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    figure.suptitle("Commanded against achieved pointing; a motor jams at the red line, "
                    "degraded mode from the black line", fontsize=10)
    figure.tight_layout()
    return _save(figure, path, 100)


def plot_tracking_passes(path: str | Path, normal, degraded, stuck_motor: int,
                         jam_time: float, detected_time: float) -> Path:
    """Commanded (target) against achieved pointing of two passes, and the error over time.

    Parameters
    ----------
    path : str or Path
        Output PNG.
    normal, degraded : TrackingRun
        :class:`~canfield_ros.apps.tracking_scenario.TrackingRun` of the pass in normal mode and
        of the pass in which ``stuck_motor`` jams at ``jam_time`` and is detected at
        ``detected_time`` (s from the pass start).
    """
    plt = _pyplot()
    figure = plt.figure(figsize=(11, 7.5))
    sky = figure.add_subplot(2, 2, 1, projection="polar")
    sky_degraded = figure.add_subplot(2, 2, 2, projection="polar")
    error_axis = figure.add_subplot(2, 1, 2)

    def sky_curve(axis, directions, **style):
        tilt = np.degrees(np.arctan2(np.hypot(directions[:, 0], directions[:, 1]), directions[:, 2]))
        azimuth = np.arctan2(directions[:, 1], directions[:, 0])
        axis.plot(azimuth, tilt, **style)

    for axis, run, title in ((sky, normal, "normal mode"),
                             (sky_degraded, degraded, f"motor {stuck_motor} stuck during the pass")):
        moving = run.times >= run.start
        sky_curve(axis, run.target[moving], color="tab:orange", lw=2.5, ls="--", label="target")
        commanded = moving & np.all(np.isfinite(run.commanded), axis=-1)
        if np.any(commanded):
            sky_curve(axis, run.commanded[commanded], color="tab:green", lw=1.5, ls=":",
                      label="commanded (nearest admissible)")
        sky_curve(axis, run.achieved[moving], color="tab:blue", lw=1.2, label="achieved (ground truth)")
        axis.set_rmax(70.0)
        axis.set_title(f"sky view, {title}\n(radius: tilt from the zenith [deg])", fontsize=9)
        axis.tick_params(labelsize=7)
    sky.legend(loc="lower left", fontsize=7, bbox_to_anchor=(-0.25, -0.15))
    for run, label, color in ((normal, "normal mode", "tab:blue"),
                              (degraded, f"motor {stuck_motor} stuck", "tab:red")):
        moving = run.times >= run.start
        error_axis.semilogy(run.times[moving] - run.start, np.maximum(run.error[moving], 1e-9),
                            color=color, lw=1.0, label=f"{label}: to the target")
        with np.errstate(invalid="ignore"):   # nan where nothing was commanded yet
            tracking = pointing_error(run.commanded, run.achieved)
        shown = moving & np.isfinite(tracking)
        error_axis.semilogy(run.times[shown] - run.start, np.maximum(tracking[shown], 1e-9), color=color,
                            lw=0.6, ls="--", alpha=0.7, label=f"{label}: to what is commanded")
    error_axis.axvline(jam_time, color="tab:red", lw=0.8, ls=":", label="motor jams")
    if np.isfinite(detected_time):
        error_axis.axvline(detected_time, color="black", lw=0.8, ls=":", label="fault detected")
    error_axis.axhline(1e-4, color="gray", lw=0.6, ls="--", label="0.1 mrad")
    error_axis.set_xlabel("time from the start of the pass [s]")
    error_axis.set_ylabel("pointing error [rad]")
    error_axis.legend(loc="upper right", fontsize=7)
    figure.suptitle("Tracking a target across the sky: commanded against achieved pointing, and the error",
                    fontsize=10)
    figure.tight_layout()
    return _save(figure, path, 100)
