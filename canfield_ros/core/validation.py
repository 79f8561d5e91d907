"""Validators of the package's inputs: numbers, integers, ranges and vectors (pure).

Every module that checks a value at its boundary uses these, so that the same mistake
is refused with the same words everywhere. Each validator returns the value in its
checked form (a Python ``float`` or ``int``, or a float64 array) or raises
``ValueError`` whose message names the value (``name``) and shows it in plain Python
notation: numpy scalars print as numbers, never as ``np.float64(...)``, and long arrays
are shortened, so a message never holds a whole payload.
"""
from __future__ import annotations

import array
import math
import operator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MAX_SHOWN_ITEMS",
    "show",
    "number",
    "finite",
    "positive",
    "non_negative",
    "in_range",
    "integer_in_range",
    "finite_array",
    "vector",
]

#: Items of a sequence a message shows before it ends with ``...``.
MAX_SHOWN_ITEMS = 8


def show(value: Any) -> str:
    """``value`` as a message shows it: Python notation, numpy scalars as numbers.

    Parameters
    ----------
    value : Any
        A number, numpy scalar or array, sequence, string or anything else.

    Returns
    -------
    str
        ``repr`` of the plain Python value (``1.3``, ``'x'``, ``[1.0, nan]``); arrays
        and sequences longer than :data:`MAX_SHOWN_ITEMS` show their first items and
        ``...``; other objects show their type name only.
    """
    if isinstance(value, np.generic):
        return repr(value.item())
    if isinstance(value, (bool, int, float, str, bytes)) or value is None:
        return repr(value)
    if isinstance(value, np.ndarray):
        flat = value.reshape(-1)
        shown = ", ".join(show(item) for item in flat[:MAX_SHOWN_ITEMS])
        more = ", ..." if flat.size > MAX_SHOWN_ITEMS else ""
        if value.ndim > 1:
            return f"array of shape {value.shape} [{shown}{more}]"
        return f"[{shown}{more}]"
    if isinstance(value, (list, tuple, array.array)):
        shown = ", ".join(show(item) for item in value[:MAX_SHOWN_ITEMS])
        more = ", ..." if len(value) > MAX_SHOWN_ITEMS else ""
        return f"[{shown}{more}]"
    return f"a {type(value).__name__}"


def number(name: str, value: Any) -> float:
    """``value`` as a float; ValueError when it is no real number (a bool is none).

    NaN and infinities pass; :func:`finite` refuses them.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {show(value)}")
    return float(value)


def finite(name: str, value: Any) -> float:
    """``value`` as a finite float, else ValueError ("... is not finite")."""
    result = number(name, value)
    if not math.isfinite(result):
        raise ValueError(f"{name} = {show(result)} is not finite")
    return result


def positive(name: str, value: Any) -> float:
    """``value`` as a finite float > 0, else ValueError ("... must be finite and > 0")."""
    result = number(name, value)
    if not (math.isfinite(result) and result > 0.0):
        raise ValueError(f"{name} = {show(result)} must be finite and > 0")
    return result


def non_negative(name: str, value: Any) -> float:
    """``value`` as a finite float >= 0, else ValueError ("... must be finite and >= 0")."""
    result = number(name, value)
    if not (math.isfinite(result) and result >= 0.0):
        raise ValueError(f"{name} = {show(result)} must be finite and >= 0")
    return result


def in_range(name: str, value: Any, low: float, high: float) -> float:
    """``value`` as a finite float in ``[low, high]``, else ValueError ("... must lie in
    [low, high]")."""
    result = number(name, value)
    if not (math.isfinite(result) and low <= result <= high):
        raise ValueError(f"{name} = {show(result)} must lie in [{low:g}, {high:g}]")
    return result


def integer_in_range(name: str, value: Any, low: int, high: int) -> int:
    """``value`` as an ``int`` in ``[low, high]``, else ValueError.

    Anything with ``__index__`` (Python and numpy integers) is an integer; a bool and a
    float are not, even a whole float.
    """
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got bool {value!r}")
    try:
        as_int = operator.index(value)
    except TypeError:
        raise ValueError(
            f"{name} must be an integer, got {type(value).__name__} {show(value)}") from None
    if not low <= as_int <= high:
        raise ValueError(f"{name} = {as_int} is outside [{low}, {high}]")
    return as_int


def finite_array(name: str, value: ArrayLike, last: int | None = None) -> NDArray[np.float64]:
    """``value`` as a float64 array of finite numbers, of shape (..., ``last``) if given.

    Raises
    ------
    ValueError
        "... is not an array of numbers", "... must have shape (..., n), got shape s",
        or "... = [...] is not finite".
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} is not an array of numbers ({type(value).__name__})") from None
    if last is not None and (array.ndim == 0 or array.shape[-1] != last):
        raise ValueError(f"{name} must have shape (..., {last}), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} = {show(array)} is not finite")
    return array


def vector(name: str, value: ArrayLike, length: int) -> NDArray[np.float64]:
    """``value`` as a finite float64 vector of shape (``length``,).

    A nested sequence with ``length`` numbers in all (e.g. shape (1, 3)) is refused:
    the shape must be exactly (``length``,).

    Raises
    ------
    ValueError
        "... is not a sequence of numbers", "... must have n values, got shape s", or
        "... = [...] is not finite".
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} is not a sequence of numbers ({type(value).__name__})") from None
    if array.shape != (length,):
        raise ValueError(f"{name} must have {length} values, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} = {show(array)} is not finite")
    return array
