"""The seed paper's question, what the joint can reach when one motor is stuck.

Computes the reduced workspace for a motor stuck at a list of angles (the paper's 80, 100,
120, 140 and 160 degrees by default), writes PNG figures and returns the figures as data.
Used by ``canfield-demo --paper`` and by the README.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from canfield_ros.core.kinematics import Geometry, Limits
from canfield_ros.core.workspace import (
    ReducedWorkspace,
    direction_grid,
    nominal_workspace,
    reduced_workspace,
)

__all__ = ["PAPER_STUCK_ANGLES_DEG", "StudyResult", "run_workspace_study", "format_study"]

PAPER_STUCK_ANGLES_DEG = (80.0, 100.0, 120.0, 140.0, 160.0)


@dataclass(frozen=True)
class StudyResult:
    """Reduced workspaces for one stuck motor at several angles.

    Attributes
    ----------
    nominal_fraction : float
        Reachable share of the upper hemisphere with three motors.
    workspaces : list of ReducedWorkspace
    figures : list of Path
        PNG files written (one per angle, then the panel figure).
    """

    nominal_fraction: float
    workspaces: list[ReducedWorkspace]
    figures: list[Path]

    def rows(self) -> list[dict[str, object]]:
        """One plain-Python summary per stuck angle (angles in degrees)."""
        rows = []
        for workspace in self.workspaces:
            extents = workspace.extents
            rows.append(
                {
                    "stuck_motor": workspace.stuck_motor,
                    "stuck_angle_deg": float(np.degrees(workspace.stuck_angle)),
                    "reachable_fraction": workspace.reachable_fraction,
                    "max_tilt_deg": (
                        float(np.degrees(extents["tilt_range"][1]))
                        if extents["tilt_range"] else None
                    ),
                    "plunge_range": list(extents["plunge_range"]) if extents["plunge_range"] else None,
                }
            )
        return rows


def run_workspace_study(
    geometry: Geometry,
    limits: Limits,
    out_dir: str | Path,
    stuck_motor: int = 1,
    stuck_angles_deg: Sequence[float] = PAPER_STUCK_ANGLES_DEG,
    plots: bool = True,
) -> StudyResult:
    """Compute (and draw) the reduced workspace at each stuck angle.

    Parameters
    ----------
    geometry, limits
    out_dir : str or Path
        Folder for the PNG figures.
    stuck_motor : int
    stuck_angles_deg : sequence of float
        Stuck angles in degrees.
    plots : bool
        Write the figures (matplotlib); False computes only.

    Returns
    -------
    StudyResult
    """
    grid = direction_grid(90, 360)
    nominal = nominal_workspace(geometry, limits, grid)
    workspaces = [
        reduced_workspace(geometry, limits, stuck_motor, float(np.radians(angle)), grid)
        for angle in stuck_angles_deg
    ]
    figures: list[Path] = []
    if plots:
        from canfield_ros.apps.plotting import plot_reduced_workspace, plot_workspace_panels

        out = Path(out_dir)
        for workspace in workspaces:
            name = f"reduced_workspace_motor{stuck_motor}_{np.degrees(workspace.stuck_angle):.0f}deg.png"
            figures.append(plot_reduced_workspace(out / name, geometry, workspace, nominal))
        figures.append(plot_workspace_panels(out / "reduced_workspace_panels.png", geometry,
                                             limits, workspaces))
    return StudyResult(nominal.reachable_fraction, workspaces, figures)


def format_study(result: StudyResult, geometry: Geometry, limits: Limits) -> str:
    """A short, readable text table of :func:`run_workspace_study`'s figures."""
    lines = [
        f"Canfield joint b = {geometry.b:g}, l = {geometry.l:g}; healthy motors "
        f"{np.degrees(limits.lower.min()):.0f}..{np.degrees(limits.upper.max()):.0f} deg, "
        f"plunge {limits.plunge_lower:g}..{limits.plunge_upper:g}",
        f"nominal workspace: {100 * result.nominal_fraction:.1f}% of the upper hemisphere",
        "stuck angle | reachable | max tilt | plunge range",
    ]
    for row in result.rows():
        plunge = row["plunge_range"]
        plunge_text = f"{plunge[0]:.4f}..{plunge[1]:.4f}" if plunge else "-"
        tilt = row["max_tilt_deg"]
        tilt_text = f"{tilt:6.1f} deg" if tilt is not None else "      -"
        lines.append(
            f"{row['stuck_angle_deg']:7.0f} deg | {100 * row['reachable_fraction']:7.1f}% "
            f"| {tilt_text} | {plunge_text}"
        )
    for figure in result.figures:
        lines.append(f"figure: {figure}")
    return "\n".join(lines)
