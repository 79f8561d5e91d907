"""``canfield-demo --paper``: the reduced-workspace study writes figures and a report."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXECUTABLE = shutil.which("canfield-demo", path=str(Path(sys.executable).parent))


@pytest.fixture(autouse=True)
def installed():
    """The console script is part of the package: missing, the install is broken (a
    failure, not a skip that reads as "passed")."""
    assert EXECUTABLE is not None, (f"canfield-demo is not installed beside {sys.executable}: "
                                    "pip install -e . (scripts/setup_env.sh)")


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


@pytest.mark.ros
def test_main_job_runs_the_failure_scenario(tmp_path):
    """The README's first command, in one process: report keys and what they must say.

    It runs the simulator, the bridge's 100 Hz SYNC thread and three nodes on two cores.
    A scheduling stall of that process used to end in a false stuck motor (every drive's
    heartbeat age grows while the bridge is late); the monitor no longer takes an
    observer's stall as evidence, so no rerun.
    """
    report = tmp_path / "report.json"
    done = subprocess.run(
        [EXECUTABLE, "--out", str(tmp_path), "--report", str(report), "--motor", "3",
         "--pass-duration", "10"],
        capture_output=True, text=True, timeout=240,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    data = json.loads(report.read_text())
    for key in ("stuck_motor", "stuck_angle", "detection_latency_s", "workspace_latency_s",
                "reachable_fraction_nominal", "reachable_fraction_reduced",
                "max_pointing_error_normal_rad", "degraded_targets"):
        assert key in data, key
    assert data["stuck_motor"] == 3
    assert 0.0 < data["detection_latency_s"] < 1.0  # loose: timings are benchmarks
    assert 0.0 < data["reachable_fraction_reduced"] < data["reachable_fraction_nominal"]
    assert data["max_pointing_error_normal_rad"] <= 1e-6
    executed = [t for t in data["degraded_targets"] if t.get("error_rad") is not None]
    assert executed, data["degraded_targets"]
    for target in executed:
        assert set(target) >= {"commanded", "achieved", "error_rad", "projected"}
        assert target["stuck_motor_motion_rad"] <= 1e-6  # the stuck motor never moved
        if not target["projected"]:
            assert target["error_rad"] <= 1e-4
    # The tracking act: a pass across the sky in normal mode, then with the motor stuck.
    tracking = data["tracking"]
    assert tracking["normal"]["rms_error_rad"] < 0.01     # loose: the figures are the benchmark's
    degraded = tracking["degraded"]
    assert degraded["stuck_motor"] == 3
    assert degraded["jam_time_s"] < degraded["detected_time_s"] < tracking["pass_duration_s"]
    assert degraded["stuck_motor_motion_rad"] <= 1e-6     # tracked with the two others only
    assert any(Path(figure).name == "tracking_passes.png" for figure in data["figures"])
    for figure in data["figures"]:
        assert Path(figure).read_bytes()[:4] == b"\x89PNG"
