"""One helper family for validating user-supplied values.

All messages name the parameter, its value and the allowed range, so a user can fix the input
without reading the code.

:func:`check_args` is the entry check of the public functions (``workbench.__all__``): each
argument against what it may be (an :class:`ArgType`, a class, ``None``, or a tuple of these).
A wrong type raises :class:`~workbench.core.errors.ParameterTypeError` naming the function, the
argument, the type it got (its name only: the repr of a plant or an array would fill the screen)
and what is allowed.

Examples
--------
>>> check_args("operating_point", irradiance=(1000, REAL), v_ref=(np.float32(250.0), REAL),
...            R_load=(None, (REAL, None)))
>>> check_args("load_scenario", name=(3.0, NAME_OR_PATH))
Traceback (most recent call last):
...
workbench.core.errors.ParameterTypeError: load_scenario: name must be a name or a path (str or os.PathLike), got float
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from .errors import ParameterError, ParameterTypeError

__all__ = ["check_real", "check_positive", "check_range", "check_duty", "check_array_finite",
           "ArgType", "check_args", "REAL", "INTEGER", "BOOL", "PATH", "NAME_OR_PATH", "ARRAY", "NUMBERS", "ITERABLE", "CALLABLE",
           "MAPPING", "CONTROLLER"]


@dataclass(frozen=True)
class ArgType:
    """What an argument may be: a test and the words that say it after "must".

    Parameters
    ----------
    need : str
        What follows "must" in the message, e.g. ``"be a real number"``.
    test : callable
        ``test(value) -> bool``, True if ``value`` is allowed.
    """

    need: str
    test: Callable[[object], bool]


def _is_real(v) -> bool:  # numpy scalars count; bool is a flag, never a number
    if type(v) is float or type(v) is int:  # the common case without the ABC check
        return True
    return isinstance(v, (Real, np.floating, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_array(v) -> bool:  # anything numpy turns into an array of numbers, not a scalar or text
    if isinstance(v, (str, bytes, Mapping)):
        return False
    return isinstance(v, (np.ndarray, Sequence)) or hasattr(v, "__array__")


def _has_controller_methods(v) -> bool:
    return callable(getattr(v, "step", None)) and callable(getattr(v, "reset", None))


REAL = ArgType("be a real number", _is_real)
INTEGER = ArgType("be an integer", lambda v: isinstance(v, (Integral, np.integer)) and not isinstance(v, (bool, np.bool_)))
BOOL = ArgType("be True or False", lambda v: isinstance(v, (bool, np.bool_)))
PATH = ArgType("be a path (str or os.PathLike)", lambda v: isinstance(v, (str, os.PathLike)))
#: a bundled model's name (``default``) or the path of a file of the user's own
NAME_OR_PATH = ArgType("be a name or a path (str or os.PathLike)", PATH.test)
ARRAY = ArgType("be an array of numbers", _is_array)
NUMBERS = ArgType("be a number or an array of numbers", lambda v: _is_real(v) or _is_array(v))
ITERABLE = ArgType("be a sequence", lambda v: isinstance(v, Iterable) and not isinstance(v, (str, bytes, Mapping)))
CALLABLE = ArgType("be callable", callable)
MAPPING = ArgType("be a dict", lambda v: isinstance(v, Mapping))
#: the closed-loop interface (:class:`workbench.sim.interface.Controller`), by its methods
CONTROLLER = ArgType("have reset(measurement, duty0) and step(measurement)", _has_controller_methods)
_NONE = ArgType("be None", lambda v: v is None)


_ARG_TYPES: dict = {}  # allowed (a class, None or a tuple) -> its ArgType, built once


def _as_arg_type(allowed) -> ArgType:
    if isinstance(allowed, ArgType):
        return allowed
    kind = _ARG_TYPES.get(allowed)
    if kind is None:
        kind = _ARG_TYPES[allowed] = _build_arg_type(allowed)
    return kind


def _build_arg_type(allowed) -> ArgType:
    if isinstance(allowed, ArgType):
        return allowed
    if allowed is None:
        return _NONE
    if isinstance(allowed, type):
        name = allowed.__name__
        article = "an" if name[:1].upper() in "AEIOU" else "a"
        return ArgType(f"be {article} {name}", lambda v: isinstance(v, allowed))
    if isinstance(allowed, tuple) and allowed:
        kinds = [_build_arg_type(a) for a in allowed]
        words = [k.need.removeprefix("be ") if i else k.need for i, k in enumerate(kinds)]
        need = words[0] if len(words) == 1 else f"{', '.join(words[:-1])} or {words[-1]}"
        return ArgType(need, lambda v: any(k.test(v) for k in kinds))
    raise TypeError(f"check_args: {allowed!r} is not an ArgType, a class, None or a tuple of these")


def check_args(func: str, **args) -> None:
    """Raise :class:`ParameterTypeError` unless every argument is of an allowed type.

    Parameters
    ----------
    func : str
        The public function checked, named first in the message.
    **args : (value, allowed)
        Per argument name its value and what it may be: an :class:`ArgType`, a class, ``None``,
        or a tuple of these (any of them).

    Raises
    ------
    ParameterTypeError
        One line: ``"<func>: <argument> must <need>, got <type name>"``.
    """
    for name, (value, allowed) in args.items():
        kind = _as_arg_type(allowed)
        if not kind.test(value):
            raise ParameterTypeError(f"{func}: {name} must {kind.need}, got {type(value).__name__}")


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


def _digits(value: float, bounds) -> int:
    """Significant digits that show ``value`` apart from each bound it differs from (6 when ``:g`` does)."""
    for n in range(6, 18):
        text = f"{value:.{n}g}"
        if all(b is None or b == value or f"{b:.{n}g}" != text for b in bounds):
            return n
    return 17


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
        # enough digits to show why: 1500.0000001 is not "1500"
        shown = f"{v:.{_digits(v, (low, high))}g} {unit}".strip()
        raise ParameterError(
            f"{name} = {shown} is out of range: allowed {lb}{lo}, {hi}{hb}{_u(unit)}"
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
