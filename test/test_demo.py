"""``canfield-demo --paper``: the reduced-workspace study writes figures and a report."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXECUTABLE = shutil.which("canfield-demo", path=str(Path(sys.executable).parent))
pytestmark = pytest.mark.skipif(EXECUTABLE is None, reason="canfield-demo is not installed")


def test_paper_study_writes_figures_and_report(tmp_path):
    report = tmp_path / "report.json"
    done = subprocess.run(
        [EXECUTABLE, "--paper", "--out", str(tmp_path), "--angles", "100", "160",
         "--report", str(report)],
        capture_output=True, text=True, timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "100 deg" in done.stdout and "160 deg" in done.stdout
    data = json.loads(report.read_text())
    assert [row["stuck_angle_deg"] for row in data["reduced"]] == [100.0, 160.0]
    for row in data["reduced"]:
        assert 0.0 < row["reachable_fraction"] < data["nominal_reachable_fraction"]
    for figure in data["figures"]:
        assert Path(figure).read_bytes()[:4] == b"\x89PNG"
    assert len(data["figures"]) == 3
