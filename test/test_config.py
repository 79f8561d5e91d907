"""ROS parameter files: section precedence as ROS applies it, and the shipped files."""

from __future__ import annotations

from pathlib import Path

import pytest

from canfield_ros.ros.config import default_config_dir, load_geometry_and_limits, load_parameters

CONFIG = default_config_dir()


def test_sections_apply_in_ros_order(tmp_path: Path):
    path = tmp_path / "p.yaml"
    path.write_text(
        "/canfield/n:\n  ros__parameters:\n    a: 3\n"
        "/**/n:\n  ros__parameters:\n    a: 2\n    b: 2\n"
        "/**:\n  ros__parameters:\n    a: 1\n    b: 1\n    c: 1\n"
        "/**/other:\n  ros__parameters:\n    c: 9\n"
    )
    assert load_parameters(path, "/canfield/n") == {"a": 3, "b": 2, "c": 1}
    assert load_parameters(path, "/elsewhere/n") == {"a": 2, "b": 2, "c": 1}
    assert load_parameters(path) == {"a": 1, "b": 1, "c": 1}


def test_bad_files_raise_value_error(tmp_path: Path):
    path = tmp_path / "bad.yaml"
    path.write_text("- just\n- a list\n")
    with pytest.raises(ValueError, match="not a ROS parameter file"):
        load_parameters(path)
    path.write_text("/**:\n  parameters: {}\n")
    with pytest.raises(ValueError, match="ros__parameters"):
        load_parameters(path)


def test_bus_parameters_live_only_in_the_shared_wildcard_file():
    # A node's own section would beat a launch argument or `-p` (both wildcards).
    for name in ("can_bridge", "drive_sim"):
        own = load_parameters(CONFIG / f"{name}.yaml", f"/canfield/{name}")
        assert not {"can_interface", "can_channel", "can_bitrate"} & set(own), name
    bus = load_parameters(CONFIG / "can_bus.yaml")
    assert bus["can_interface"] in ("socketcan", "virtual", "udp_multicast")


def test_shipped_geometry_loads():
    geometry, limits = load_geometry_and_limits()
    assert limits.plunge_upper <= geometry.l


def test_shared_geometry_defaults_equal_the_file():
    pytest.importorskip("rclpy")
    from canfield_ros.ros.parameters import GEOMETRY_PARAMETERS

    assert load_parameters(CONFIG / "geometry.yaml") == GEOMETRY_PARAMETERS
