"""Piecewise-linear time profiles (irradiance, reference, load) for simulations.

A :class:`Profile` is given by breakpoints ``(t_i, v_i)``: linear between breakpoints, constant
before the first and after the last.  A repeated time is a step: at that instant the profile takes
the value of the *last* breakpoint with that time (right-continuous), just before it the value of
the first.

Examples
--------
>>> g = Profile.steps(1000.0, [(0.3, 500.0), (0.6, 800.0)])   # irradiance steps [W/m2]
>>> float(g.at(0.2)), float(g.at(0.3)), float(g.at(0.7))
(1000.0, 500.0, 800.0)
>>> r = Profile([0.0, 0.1], [250.0, 200.0])                    # a 100 ms ramp [V]
>>> float(r.at(0.05))
225.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

import numpy as np

from ..core.errors import ParameterError
from ..core.validation import check_array_finite

__all__ = ["Profile", "as_profile"]


@dataclass(frozen=True, eq=False)
class Profile:
    """Piecewise-linear function of time.

    Parameters
    ----------
    times : array_like (n,)
        Breakpoint times [s], finite, >= 0, non-decreasing (a repeated time is a step).
    values : array_like (n,)
        Values at the breakpoints (unit of the quantity), finite.
    name : str
        Name used in error messages.

    Raises
    ------
    ParameterError
        Empty, mismatched, non-finite, negative or out-of-order breakpoints (the message names the
        index).
    """

    times: np.ndarray
    values: np.ndarray
    name: str = "profile"

    def __post_init__(self):
        t = check_array_finite(f"{self.name} times", self.times).ravel()
        v = check_array_finite(f"{self.name} values", self.values).ravel()
        if t.size == 0:
            raise ParameterError(f"{self.name} needs at least one breakpoint")
        if t.size != v.size:
            raise ParameterError(f"{self.name}: {t.size} times but {v.size} values")
        neg = np.flatnonzero(t < 0.0)
        if neg.size:
            raise ParameterError(f"{self.name} times[{neg[0]}] = {t[neg[0]]:g} s is negative: "
                                 "breakpoint times must be >= 0")
        bad = np.flatnonzero(np.diff(t) < 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ParameterError(f"{self.name} times[{i}] = {t[i]:g} s is before times[{i - 1}] = "
                                 f"{t[i - 1]:g} s: times must be non-decreasing")
        t.setflags(write=False)
        v.setflags(write=False)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", v)

    @classmethod
    def constant(cls, value: float, name: str = "profile") -> Profile:
        """A constant profile."""
        return cls(np.array([0.0]), np.array([float(value)]), name)

    @classmethod
    def steps(cls, initial: float, changes, name: str = "profile") -> Profile:
        """Steps: ``initial`` until the first change, then ``(t, value)`` pairs (times ascending)."""
        pts_t, pts_v = [0.0], [float(initial)]
        prev = float(initial)
        for t, v in changes:
            pts_t += [float(t), float(t)]
            pts_v += [prev, float(v)]
            prev = float(v)
        return cls(np.array(pts_t), np.array(pts_v), name)

    @property
    def is_constant(self) -> bool:
        """Whether every breakpoint has the same value."""
        return bool(np.all(self.values == self.values[0]))

    def at(self, t):
        """Value(s) at time(s) ``t`` [s] (vectorised; float for a scalar ``t``)."""
        tt = np.asarray(t, dtype=float)
        ts, vs = self.times, self.values
        i = np.searchsorted(ts, tt, side="right") - 1  # last breakpoint with time <= t
        i = np.clip(i, 0, ts.size - 1)
        j = np.minimum(i + 1, ts.size - 1)
        dt = ts[j] - ts[i]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            w = np.where(dt > 0.0, (tt - ts[i]) / np.where(dt > 0.0, dt, 1.0), 0.0)
        w = np.clip(w, 0.0, 1.0)
        out = vs[i] + w * (vs[j] - vs[i])
        out = np.where(tt < ts[0], vs[0], out)
        return float(out) if out.ndim == 0 else out

    def _where(self, k: int, v: float, unit: str) -> str:
        """``"load = 0 ohm"`` for a constant profile, else with the breakpoint index and time."""
        shown = f"{v:g} {unit}".rstrip()
        if self.values.size == 1 or self.is_constant:
            return f"{self.name} = {shown}"
        return f"{self.name} values[{k}] = {shown} (at t = {self.times[k]:g} s)"

    def check_range(self, low: float | None, high: float | None, unit: str = "") -> Profile:
        """Raise :class:`ParameterError` unless every value lies in ``[low, high]`` (None: open)."""
        for k, v in enumerate(self.values):
            if (low is not None and v < low) or (high is not None and v > high):
                lo = "-inf" if low is None else f"{low:g}"
                hi = "inf" if high is None else f"{high:g}"
                raise ParameterError(f"{self._where(k, v, unit)} is out of range: "
                                     f"allowed [{lo}, {hi}] {unit}".rstrip())
        return self

    def check_positive(self, unit: str = "") -> Profile:
        """Raise :class:`ParameterError` unless every value is > 0."""
        bad = np.flatnonzero(self.values <= 0.0)
        if bad.size:
            k = int(bad[0])
            raise ParameterError(f"{self._where(k, self.values[k], unit)} is out of range: "
                                 f"must be > 0 {unit}".rstrip())
        return self


def as_profile(value, name: str) -> Profile:
    """A :class:`Profile` from a number or a Profile (renamed to ``name`` for messages)."""
    if isinstance(value, Profile):
        return value if value.name == name else Profile(value.times, value.values, name)
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise ParameterError(f"{name} must be a number or a Profile, got {type(value).__name__}")
    if not math.isfinite(float(value)):
        raise ParameterError(f"{name} must be finite, got {value}")
    return Profile.constant(float(value), name)
