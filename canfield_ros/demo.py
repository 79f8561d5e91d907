"""``canfield-demo``: the project's main job.

Today it answers the seed paper's question (``--paper``, the default): the reduced
workspace for a motor stuck at 80, 100, 120, 140 and 160 degrees, as PNG figures and a
text table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from canfield_ros.config import load_geometry_and_limits
from canfield_ros.workspace_study import (
    PAPER_STUCK_ANGLES_DEG,
    format_study,
    run_workspace_study,
)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canfield-demo", description=__doc__)
    parser.add_argument("--paper", action="store_true",
                        help="the reduced-workspace study of the seed paper (the default)")
    parser.add_argument("--config", help="ROS parameter YAML with geometry and limits")
    parser.add_argument("--out", default="out/demo", help="folder for figures (default out/demo)")
    parser.add_argument("--motor", type=int, default=1, help="stuck motor 1, 2 or 3")
    parser.add_argument("--angles", type=float, nargs="+", default=list(PAPER_STUCK_ANGLES_DEG),
                        help="stuck angles in degrees")
    parser.add_argument("--report", help="write the figures as JSON to this file")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        geometry, limits = load_geometry_and_limits(args.config)
        result = run_workspace_study(geometry, limits, Path(args.out), args.motor, args.angles)
    except (ValueError, OSError) as error:
        sys.stderr.write(f"canfield-demo: error: {error}\n")
        return 2
    sys.stdout.write(format_study(result, geometry, limits) + "\n")
    if args.report:
        report = {
            "geometry": {"b": geometry.b, "l": geometry.l},
            "nominal_reachable_fraction": result.nominal_fraction,
            "reduced": result.rows(),
            "figures": [str(path) for path in result.figures],
        }
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
