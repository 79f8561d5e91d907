"""Parameter descriptors shared by the nodes."""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

__all__ = ["parameter_descriptor"]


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
