"""Load the joint's geometry and limits from ROS parameter YAML files.

The files in ``config/`` are ordinary ROS 2 parameter files (``/**:`` or a node's full
name, then ``ros__parameters``). The nodes read them through ROS; this module gives the
same values to code outside ROS (the ``canfield-kin`` command, scripts, tests) without
importing rclpy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import yaml

from canfield_ros.core.kinematics import Geometry, Limits
from canfield_ros.core.validation import show

__all__ = [
    "default_config_dir",
    "load_parameters",
    "geometry_from_parameters",
    "limits_from_parameters",
    "load_geometry_and_limits",
]


def default_config_dir() -> Path:
    """The package's ``config/`` folder: the source tree's, or the installed share's."""
    source = Path(__file__).resolve().parents[2] / "config"
    if (source / "geometry.yaml").is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError as error:  # outside a ROS install and outside the source tree
        raise FileNotFoundError("cannot find canfield_ros/config/geometry.yaml") from error
    return Path(get_package_share_directory("canfield_ros")) / "config"


def _flatten(prefix: str, tree: Mapping[str, Any], out: dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            _flatten(name, value, out)
        else:
            out[name] = value


def load_parameters(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """Parameters that a ROS parameter file gives a node, flattened to dotted names.

    Parameters
    ----------
    path : str or Path
        A ROS 2 parameter YAML file.
    node : str, optional
        Fully qualified node name (e.g. ``/canfield/controller``); ``/**`` sections always
        apply, ``/**/controller`` and then ``/canfield/controller`` override them.

    Returns
    -------
    dict
        ``{"geometry.b": 0.08, ...}``.

    Raises
    ------
    ValueError
        If the file is not a ROS parameter file.
    """
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f"{path} is not valid YAML: {error}") from error
    if not isinstance(document, Mapping):
        raise ValueError(f"{path} is not a ROS parameter file (no top-level mapping)")
    merged: dict[str, Any] = {}
    # The same precedence as ROS: wildcards first, then `/**/name`, then the full name.
    sections = [key for key in document if key == "/**"]
    if node is not None:
        full = "/" + node.lstrip("/")
        sections += [key for key in document
                     if key.startswith("/**/") and full.endswith("/" + key[4:])]
        sections += [key for key in document if key in (full, full.lstrip("/"))]
    for key in sections:
        section = document[key]
        if not isinstance(section, Mapping) or not isinstance(
            section.get("ros__parameters"), Mapping
        ):
            raise ValueError(f"{path}: section {show(key)} has no ros__parameters mapping")
        _flatten("", section["ros__parameters"], merged)
    return merged


def geometry_from_parameters(parameters: Mapping[str, Any]) -> Geometry:
    """:class:`Geometry` from ``geometry.b`` and ``geometry.l``."""
    try:
        return Geometry(parameters["geometry.b"], parameters["geometry.l"])
    except KeyError as error:
        raise ValueError(f"missing parameter {show(error.args[0])}") from error


def limits_from_parameters(parameters: Mapping[str, Any], geometry: Geometry) -> Limits:
    """:class:`Limits` from ``motor_limits.*`` and ``plunge_limits.*``, checked against l."""
    try:
        limits = Limits(
            tuple(parameters["motor_limits.lower"]),
            tuple(parameters["motor_limits.upper"]),
            parameters["plunge_limits.lower"],
            parameters["plunge_limits.upper"],
        )
    except KeyError as error:
        raise ValueError(f"missing parameter {show(error.args[0])}") from error
    except TypeError as error:
        raise ValueError(f"bad limit parameters: {error}") from error
    return limits.check_geometry(geometry)


def load_geometry_and_limits(path: str | Path | None = None) -> tuple[Geometry, Limits]:
    """Geometry and limits from a parameter file (default: the package's geometry.yaml)."""
    path = Path(path) if path is not None else default_config_dir() / "geometry.yaml"
    parameters = load_parameters(path)
    geometry = geometry_from_parameters(parameters)
    return geometry, limits_from_parameters(parameters, geometry)
