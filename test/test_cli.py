"""``canfield-kin`` through the installed console script."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from canfield_ros.core import kinematics as kin
from canfield_ros.ros.config import load_geometry_and_limits

EXECUTABLE = shutil.which("canfield-kin", path=str(Path(sys.executable).parent))


@pytest.fixture(autouse=True)
def installed():
    """The console script is part of the package: missing, the install is broken (a
    failure, not a skip that reads as "passed")."""
    assert EXECUTABLE is not None, (f"canfield-kin is not installed beside {sys.executable}: "
                                    "pip install -e . (scripts/setup_env.sh)")

GEOMETRY, LIMITS = load_geometry_and_limits()


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([EXECUTABLE, *args], capture_output=True, text=True, timeout=60)


def test_fk_gives_pointing_centre_and_tpp():
    done = run("fk", "2.0", "2.1", "2.2")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    fk = kin.forward_kinematics(GEOMETRY, [2.0, 2.1, 2.2])
    assert result["tilt"] == pytest.approx(float(fk.tilt), abs=1e-12)
    assert result["azimuth"] == pytest.approx(float(fk.azimuth), abs=1e-12)
    assert result["plunge"] == pytest.approx(float(fk.plunge), abs=1e-12)
    np.testing.assert_allclose(result["center"], fk.distal_center, atol=1e-12)
    assert set(result["tpp"]) == {"theta", "p", "phi"}
    assert result["tpp"]["theta"] == pytest.approx(2.0)


def test_ik_in_degrees_with_explicit_geometry():
    done = run("--b", "0.08", "--l", "0.12", "--deg", "ik", "--tilt", "20", "--azimuth", "30",
               "--plunge", "0.09")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    expected = kin.base_angles_from_pointing(GEOMETRY, [math.radians(20), math.radians(30), 0.09])
    np.testing.assert_allclose(np.radians(result["base_angles"]), expected.base_angles, atol=1e-12)
    assert len(result["branches"]) == 8
    assert result["branches"][0]["branches"] == ["out", "out", "out"]


def test_tpp_lists_every_configuration():
    done = run("tpp", "2.0", "0.09", "0.2", "--arm", "2")
    assert done.returncode == 0, done.stderr
    configurations = json.loads(done.stdout)["configurations"]
    assert 1 <= len(configurations) <= 4
    for theta in configurations:
        assert theta[1] == pytest.approx(2.0)
        back = kin.tpp_from_base_angles(GEOMETRY, theta, arm=2)
        np.testing.assert_allclose(back.tpp, [2.0, 0.09, 0.2], atol=1e-12)


def test_workspace_with_a_stuck_motor_and_plot(tmp_path):
    plot = tmp_path / "ws.png"
    done = run("--deg", "workspace", "--stuck-motor", "2", "--stuck-angle", "120",
               "--motor-range", "20", "175", "--plot", str(plot))
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert 0.0 < result["reachable_fraction"] < result["nominal_reachable_fraction"]
    assert result["tilt_range"][1] <= 90.0
    assert plot.stat().st_size > 10_000
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_infeasible_requests_exit_1_with_a_reason_naming_the_limit():
    done = run("ik", "--tilt", "0.2", "--azimuth", "0", "--plunge", "0.5")
    assert done.returncode == 1
    assert done.stderr.count("\n") == 1 and "plunge" in done.stderr
    assert done.stdout == ""
    done = run("ik", "--tilt", "1.5", "--azimuth", "0", "--plunge", "0.1")
    assert done.returncode == 1 and "arm" in done.stderr
    done = run("tpp", "2.0", "0.09", "3.141592653589793")
    assert done.returncode == 1 and "phi is undefined" in done.stderr


@pytest.mark.parametrize(
    "args",
    [
        ("fk", "1", "2"),
        ("fk", "nan", "2", "2"),
        ("fk", "a", "2", "2"),
        ("--b", "-1", "--l", "1", "fk", "2", "2", "2"),
        ("--b", "1", "fk", "2", "2", "2"),
        ("tpp", "2", "0.09", "0.1", "--arm", "4"),
        ("ik", "--tilt", "-1", "--azimuth", "0", "--plunge", "0.1"),
        ("workspace", "--stuck-motor", "1"),
        ("--config", "/nonexistent.yaml", "fk", "2", "2", "2"),
        ("frobnicate",),
    ],
)
def test_malformed_input_exits_2_with_usage_and_no_traceback(args):
    done = run(*args)
    assert done.returncode == 2
    assert "usage:" in done.stderr
    assert "Traceback" not in done.stderr
