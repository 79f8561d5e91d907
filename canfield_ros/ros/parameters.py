"""Parameter descriptors shared by the nodes."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

__all__ = ["GEOMETRY_PARAMETERS", "parameter_descriptor"]

#: Geometry and limits every node declares, with the defaults of config/geometry.yaml.
GEOMETRY_PARAMETERS: dict[str, Any] = {
    "geometry.b": 0.08,
    "geometry.l": 0.12,
    "motor_limits.lower": [0.35, 0.35, 0.35],
    "motor_limits.upper": [3.05, 3.05, 3.05],
    "plunge_limits.lower": 0.036,
    "plunge_limits.upper": 0.12,
}


def parameter_descriptor(
    description: str,
    *,
    read_only: bool = False,
    float_range: tuple[float, float] | None = None,
    integer_range: tuple[int, int] | None = None,
    constraints: str = "",
) -> ParameterDescriptor:
    """A ParameterDescriptor with an optional range (shown by ``ros2 param describe``).

    Parameters
    ----------
    description : str
        What the parameter is, with its unit.
    read_only : bool
        True where it cannot change while the node runs.
    float_range, integer_range : (low, high), optional
        Inclusive range, enforced by rclpy on every set.
    constraints : str
        Further constraints in words (checked by the node's own callback).
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only,
                                     additional_constraints=constraints)
    if float_range is not None:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(float_range[0]), to_value=float(float_range[1]), step=0.0)]
    if integer_range is not None:
        descriptor.integer_range = [IntegerRange(
            from_value=int(integer_range[0]), to_value=int(integer_range[1]), step=1)]
    return descriptor
