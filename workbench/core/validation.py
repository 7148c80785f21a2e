"""One helper family for validating user-supplied values.

All messages name the parameter, its value and the allowed range, so a user can fix the input
without reading the code.
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np

from .errors import ParameterError

__all__ = ["check_real", "check_positive", "check_range", "check_duty", "check_array_finite"]


def _as_float(name: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise ParameterError(f"{name} must be a real number{_u(unit)}, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be finite{_u(unit)}, got {v}")
    return v


def _u(unit: str) -> str:
    return f" (in {unit})" if unit else ""


def _fmt(value: float, unit: str) -> str:
    return f"{value:g} {unit}".strip()


def check_real(name: str, value, unit: str = "") -> float:
    """Return ``value`` as a finite float or raise :class:`ParameterError`."""
    return _as_float(name, value, unit)


def check_positive(name: str, value, unit: str = "") -> float:
    """Return ``value`` as a float if it is finite and > 0."""
    v = _as_float(name, value, unit)
    if v <= 0.0:
        raise ParameterError(f"{name} = {_fmt(v, unit)} is out of range: it must be > 0{_u(unit)}")
    return v


def check_range(
    name: str,
    value,
    low: float | None = None,
    high: float | None = None,
    unit: str = "",
    *,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
) -> float:
    """Return ``value`` as a float if it lies in the given interval.

    Parameters
    ----------
    name : str
        Parameter name used in the error message.
    value : float
        Value to check.
    low, high : float or None
        Interval bounds; ``None`` means unbounded.
    unit : str
        Unit shown in the message.
    low_inclusive, high_inclusive : bool
        Whether the bounds belong to the interval.
    """
    v = _as_float(name, value, unit)
    ok_low = low is None or (v >= low if low_inclusive else v > low)
    ok_high = high is None or (v <= high if high_inclusive else v < high)
    if not (ok_low and ok_high):
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        lb = "[" if (low is not None and low_inclusive) else "("
        hb = "]" if (high is not None and high_inclusive) else ")"
        raise ParameterError(
            f"{name} = {_fmt(v, unit)} is out of range: allowed {lb}{lo}, {hi}{hb}{_u(unit)}"
        )
    return v


def check_duty(name: str, value) -> float:
    """Return a duty ratio in [0, 1)."""
    return check_range(name, value, 0.0, 1.0, high_inclusive=False)


def check_array_finite(name: str, values) -> np.ndarray:
    """Return ``values`` as a float array, raising if any entry is NaN or infinite."""
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr.ravel()))[0]
        raise ParameterError(f"{name} must be finite everywhere; entry {bad} is {arr.ravel()[bad]}")
    return arr
