"""Transient metrics of a voltage-regulation study: THE definitions of the workbench.

The paper reports rise time, overshoot, settling time, steady-state error and "not settling" per
scenario segment without defining them.  This module defines them once; every script, report and
test of the workbench uses these functions and no other definition.

Inputs are samples of a closed-loop run on a strictly increasing time grid ``t`` [s]: the output
voltage ``v`` [V], the reference ``v_ref`` [V] and the irradiance [W/m2] (per-switching-period
averages or coarser).  Between samples every signal is taken as linear (linear interpolation), so
the metrics converge as the grid is refined instead of jumping by one sample.

Segments
--------
A segment starts at every sample where ``v_ref`` or the irradiance changes (:func:`workbench.sim.segments.find_segments`).
A run of consecutive changing samples (a ramp) is one change region: the segment before it ends
where the region begins and the next segment starts where it ends; the region itself belongs to no
segment.  A segment is the closed interval ``[t_start, t_end]``; the signal values at ``t_start``
and ``t_end`` are interpolated when they fall between samples.

Definitions (``s = sign(v_target - v_start)``, ``band_V = band * v_target``)
----------------------------------------------------------------------------
v_start
    ``v(t_start)``, the output voltage at the instant of the change (the first sample of the
    segment when ``t_start`` is on the grid).  The output is a capacitor voltage, continuous in
    time, so this is the segment's initial condition.
v_target
    The voltage the segment is judged on: ``v_ref`` by default, or the reachable voltage the caller
    gives for a power-limited segment.  The band, rise levels, overshoot and settling refer to it.
step
    ``v_target - v_start``.  The segment has a *reference step* when ``|step| > band_V``;
    otherwise (for example only the irradiance changed) it is a *disturbance segment*.
rise time
    Reference step only: time between the first crossings of ``v_start + 0.1 step`` and of
    ``v_start + 0.9 step``.  ``None`` when the 90 % level is never reached or for a disturbance
    segment.
overshoot_V
    Reference step: the largest excursion ``s * (v - v_target)`` after the first crossing of
    ``v_target``, 0 when ``v_target`` is never crossed.  For a down-step this is the excursion
    *below* the target.  Disturbance segment: the largest excursion ``v - v_target`` above the
    target over the whole segment.  Never negative.
overshoot_pct
    ``100 * overshoot_V / v_ref``: relative to the segment's final reference, as the paper does
    (30.96 V over 200 V = 15.48 %).
settling time
    With the band ``|v - v_target| <= band_V`` (``band`` = 0.02 by default): the time from
    ``t_start`` to the last entry into the band (interpolated), after which the signal stays
    inside up to ``t_end``; 0 when it never leaves.  The segment is *settled* only when the signal
    is inside at ``t_end`` and has stayed inside for at least the minimum dwell,
    ``max(0.05 s, 10 % of the segment length)`` by default, capped at the segment length.
    ``settling_time_s`` is ``None`` when the segment is not settled.
tail
    The last ``tail_fraction`` (0.1) of the segment, ``[t_end - tail_fraction * L, t_end]``
    (:func:`tail_window`); when it holds fewer than 3 samples it is extended back to the
    third-last sample.
steady_state_error_V
    Time average over the tail of ``|v_ref - v|`` (the paper's quantity, always against the
    reference), integrated exactly for the piecewise-linear signal.
    ``steady_state_error_target_V`` is the same against ``v_target``.
tail_ripple_V
    ``max(v) - min(v)`` over the tail (peak-to-peak).

Trajectories of node states
---------------------------
An optimal-control trajectory is a sequence of states at the nodes of its control intervals, not
samples of a waveform that is linear between them, and it ends with its horizon.  Its settling is
:func:`band_entry_time`: the first node after the last one outside the band, with no dwell (its
docstring gives the differences and why).

Not-settled reason (``reason``; ``None`` when settled)
------------------------------------------------------
The rules are tried in this order; the first that holds gives the reason.

``"power_limit"``
    The caller declared the segment infeasible (``feasible=False``) and the signal is held at or
    below the target: the tail ripple is at most ``band_V`` and the tail never exceeds
    ``v_target + band_V``.  Judged on ``v_ref`` this is the power-limited segment that settles to
    the lower reachable voltage; judged on that reachable voltage the same signal is settled.
``"oscillation"``
    In the tail the signal crosses ``v_target`` at least twice and the tail ripple exceeds
    ``band_V``; or the signal left the band again after having entered it from outside (a
    sample inside the band preceded by one outside it, later followed by one outside it).
``"end_of_segment"``
    Anything else: the segment ended before the signal settled without oscillating, typically
    still converging (outside the band, or inside it for less than the minimum dwell).  A steady
    offset larger than the band on a segment declared feasible also lands here; the steady-state
    error tells it apart.

Examples
--------
>>> import numpy as np
>>> t = np.linspace(0.0, 1.0, 10001)
>>> v = 250.0 * (1.0 - np.exp(-t / 0.05))
>>> m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0)
>>> round(m.rise_time_s / 0.05, 4), m.overshoot_V, m.settled, m.reason
(2.1972, 0.0, True, None)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ..core.errors import ParameterError
from ..core.validation import (
    ARRAY,
    BOOL,
    REAL,
    check_args,
    check_array_finite,
    check_positive,
    check_range,
    check_real,
)

__all__ = [
    "DEFAULT_BAND",
    "DEFAULT_TAIL_FRACTION",
    "RISE_LOW",
    "RISE_HIGH",
    "MIN_DWELL_S",
    "MIN_DWELL_FRACTION",
    "MIN_TAIL_SAMPLES",
    "REASONS",
    "SegmentMetrics",
    "segment_metrics",
    "tail_window",
    "default_min_dwell",
    "band_entry_time",
]

DEFAULT_BAND = 0.02
"""Default settling band, as a fraction of ``v_target``."""
DEFAULT_TAIL_FRACTION = 0.1
"""Default length of the steady-state tail, as a fraction of the segment length."""
RISE_LOW = 0.1
"""Lower rise-time level, as a fraction of the step."""
RISE_HIGH = 0.9
"""Upper rise-time level, as a fraction of the step."""
MIN_DWELL_S = 0.05
"""Shortest default dwell inside the band for a segment to count as settled [s]."""
MIN_DWELL_FRACTION = 0.1
"""Default dwell inside the band, as a fraction of the segment length."""
MIN_TAIL_SAMPLES = 3
"""Fewest samples the steady-state tail holds."""
REASONS = ("oscillation", "power_limit", "end_of_segment")
"""The possible values of :attr:`SegmentMetrics.reason` besides ``None``."""


@dataclass(frozen=True)
class SegmentMetrics:
    """Transient and steady-state metrics of one scenario segment.

    See the module docstring for the definitions.

    Attributes
    ----------
    t_start_s, t_end_s : float
        Segment interval [s].
    v_ref_V : float
        Reference voltage of the segment [V].
    irradiance_W_m2 : float
        Irradiance of the segment [W/m2]; NaN when unknown.
    v_start_V : float
        Output voltage at ``t_start_s`` [V].
    v_target_V : float
        Voltage the segment is judged on [V]: ``v_ref_V`` or the reachable voltage.
    feasible : bool
        Whether the caller declared ``v_ref_V`` reachable in this segment.
    rise_time_s : float or None
        10-90 % rise time [s]; ``None`` without a reference step or when 90 % is never reached.
    overshoot_V : float
        Overshoot beyond ``v_target_V`` [V], >= 0.
    overshoot_pct : float
        ``100 * overshoot_V / v_ref_V`` [%].
    settling_time_s : float or None
        Settling time from ``t_start_s`` [s]; ``None`` when not settled.
    settled : bool
        Inside the band at the end and for at least the minimum dwell.
    reason : str or None
        Why the segment is not settled: one of :data:`REASONS`; ``None`` when settled.
    steady_state_error_V : float
        Tail mean of ``|v_ref - v|`` [V].
    steady_state_error_target_V : float
        Tail mean of ``|v_target - v|`` [V].
    tail_ripple_V : float
        Peak-to-peak of ``v`` over the tail [V].
    """

    t_start_s: float
    t_end_s: float
    v_ref_V: float
    irradiance_W_m2: float
    v_start_V: float
    v_target_V: float
    feasible: bool
    rise_time_s: float | None
    overshoot_V: float
    overshoot_pct: float
    settling_time_s: float | None
    settled: bool
    reason: str | None
    steady_state_error_V: float
    steady_state_error_target_V: float
    tail_ripple_V: float

    def to_dict(self) -> dict:
        """Return the metrics as a JSON-ready dict of plain Python types.

        Floats become ``float``, flags ``bool``; ``None`` stays ``None`` and a NaN (unknown
        irradiance) becomes ``None``, so the result is valid strict JSON.
        """
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None or isinstance(value, str):
                out[f.name] = value
            elif isinstance(value, (bool, np.bool_)):
                out[f.name] = bool(value)
            else:
                x = float(value)
                out[f.name] = None if math.isnan(x) else x
        return out


# --------------------------------------------------------------------------------------------
# validation


def _check_grid(t, name: str = "t", min_samples: int = MIN_TAIL_SAMPLES) -> np.ndarray:
    arr = check_array_finite(name, t)
    if arr.ndim != 1:
        raise ParameterError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if arr.size < min_samples:
        raise ParameterError(
            f"{name} has {arr.size} samples; at least {min_samples} are needed"
        )
    steps = np.diff(arr)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise ParameterError(
            f"{name} must be strictly increasing; {name}[{k}] = {arr[k]:g} s "
            f"<= {name}[{k - 1}] = {arr[k - 1]:g} s"
        )
    return arr


def _check_samples(name: str, values, n: int, *, allow_scalar: bool = False) -> np.ndarray:
    arr = check_array_finite(name, values)
    if allow_scalar and arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.ndim != 1 or arr.size != n:
        raise ParameterError(f"{name} must have the shape of t ({n},), got shape {arr.shape}")
    return arr


def _check_irradiance(value) -> float:
    if isinstance(value, (float, np.floating)) and math.isnan(value):
        return float("nan")
    return check_range("irradiance", value, 0.0, None, "W/m2")


def _check_feasible(value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"feasible must be True or False, got {value!r}")
    return bool(value)


# --------------------------------------------------------------------------------------------
# piecewise-linear signal helpers


def _segment_arrays(t: np.ndarray, v: np.ndarray, t_start: float, t_end: float):
    """Samples on the closed interval, with interpolated values at its ends."""
    i0 = int(np.searchsorted(t, t_start, side="left"))
    i1 = int(np.searchsorted(t, t_end, side="right"))
    ts, vs = t[i0:i1], v[i0:i1]
    if ts.size == 0 or ts[0] > t_start:
        ts = np.concatenate(([t_start], ts))
        vs = np.concatenate(([np.interp(t_start, t, v)], vs))
    if ts[-1] < t_end:
        ts = np.concatenate((ts, [t_end]))
        vs = np.concatenate((vs, [np.interp(t_end, t, v)]))
    return ts, vs


def _first_crossing(ts: np.ndarray, d: np.ndarray) -> tuple[float, int] | None:
    """First time where ``d`` (linear between samples) reaches 0 from below, and its index."""
    hits = np.flatnonzero(d >= 0.0)
    if hits.size == 0:
        return None
    j = int(hits[0])
    if j == 0:
        return float(ts[0]), 0
    frac = -d[j - 1] / (d[j] - d[j - 1])
    return float(ts[j - 1] + frac * (ts[j] - ts[j - 1])), j


def _mean_abs(ts: np.ndarray, e: np.ndarray) -> float:
    """Exact time average of ``|e|`` for ``e`` linear between samples."""
    dt = np.diff(ts)
    a, b = e[:-1], e[1:]
    aa, ab = np.abs(a), np.abs(b)
    same = a * b >= 0.0
    denom = np.where(same, 1.0, aa + ab)
    area = np.where(same, 0.5 * (aa + ab), 0.5 * (a * a + b * b) / denom) * dt
    return float(np.sum(area) / (ts[-1] - ts[0]))


def _crossings(e: np.ndarray) -> int:
    """Number of sign changes of ``e`` (exact zeros skipped)."""
    sgn = np.sign(e)
    sgn = sgn[sgn != 0.0]
    return int(np.count_nonzero(sgn[1:] != sgn[:-1]))


def _check_tail_args(t_start, t_end, fraction) -> tuple[float, float, float]:
    t_start = check_real("t_start", t_start, "s")
    t_end = check_real("t_end", t_end, "s")
    if not t_end > t_start:
        raise ParameterError(
            f"t_end = {t_end:g} s is out of range: it must be > t_start = {t_start:g} s"
        )
    fraction = check_range("fraction", fraction, 0.0, 1.0, low_inclusive=False)
    return t_start, t_end, fraction


def _default_min_dwell(length: float) -> float:
    return min(max(MIN_DWELL_S, MIN_DWELL_FRACTION * length), length)


def _tail_start(t_start: float, t_end: float, fraction: float) -> float:
    # the one formula of the tail's first instant: every caller gets the same float
    return t_end - fraction * (t_end - t_start)


def _tail_slice(t: np.ndarray, t_start: float, t_end: float, fraction: float, include_end: bool) -> slice:
    # searchsorted "left" at the start is the first sample >= the tail's start; at the end "right"
    # keeps a sample on t_end, "left" drops it: the same comparisons as the masks
    # (t >= start) & (t <= t_end) and (t >= start) & (t < t_end) on an increasing grid
    i0 = int(np.searchsorted(t, _tail_start(t_start, t_end, fraction), side="left"))
    i1 = int(np.searchsorted(t, t_end, side="right" if include_end else "left"))
    return slice(i0, max(i0, i1))


def _tail(ts: np.ndarray, vs: np.ndarray, tail_fraction: float):
    t_tail = _tail_start(ts[0], ts[-1], tail_fraction)
    j = _tail_slice(ts, ts[0], ts[-1], tail_fraction, True).start
    if ts.size - j < MIN_TAIL_SAMPLES:
        j = ts.size - MIN_TAIL_SAMPLES
        return ts[j:], vs[j:]
    tt, vt = ts[j:], vs[j:]
    if tt[0] > t_tail:
        tt = np.concatenate(([t_tail], tt))
        vt = np.concatenate(([np.interp(t_tail, ts, vs)], vt))
    return tt, vt


# --------------------------------------------------------------------------------------------
# public functions


def default_min_dwell(length_s: float) -> float:
    """Default minimum dwell inside the band for a segment of ``length_s`` to count as settled [s].

    ``max(MIN_DWELL_S, MIN_DWELL_FRACTION * length_s)`` = ``max(0.05 s, 10 %)``, capped at the
    segment length: what :func:`segment_metrics` asks when ``min_dwell_s`` is ``None``, and what
    a requirement judged on a segment must leave after its settling limit.

    Parameters
    ----------
    length_s : float
        Segment length [s], > 0.

    Returns
    -------
    float
        The minimum dwell [s], in (0, ``length_s``].

    Raises
    ------
    ParameterError
        If ``length_s`` is not a finite positive number.

    Examples
    --------
    >>> default_min_dwell(0.19), default_min_dwell(1.0), default_min_dwell(0.02)
    (0.05, 0.1, 0.02)
    """
    return _default_min_dwell(check_positive("length_s", length_s, "s"))


def tail_window(
    t,
    t_start: float,
    t_end: float,
    *,
    fraction: float = DEFAULT_TAIL_FRACTION,
    include_end: bool = True,
) -> slice:
    """Index slice of the samples of ``t`` in the steady-state tail of a segment.

    The tail is the last ``fraction`` of the segment ``[t_start, t_end]``: the samples with
    ``t_end - fraction * (t_end - t_start) <= t <= t_end`` (``include_end``), or ``< t_end``
    without the sample on ``t_end``; every tail of the workbench starts at that one float.
    :func:`segment_metrics` takes its steady-state error and ripple over this window (there on
    the segment's samples with its interpolated ends, extended to 3 samples); code that averages
    other signals over "the tail" of a segment takes the window from here.

    Parameters
    ----------
    t : array_like, shape (n,)
        Strictly increasing sample times [s], n >= 1.
    t_start, t_end : float
        Segment interval [s], ``t_end > t_start``; it need not lie on the grid.
    fraction : float, optional
        Length of the tail as a fraction of the segment, in (0, 1]; default 0.1.
    include_end : bool, optional
        Whether a sample on ``t_end`` belongs to the tail (default True).  ``False`` suits samples
        that stand for the interval after their time stamp, such as per-period averages stamped
        at the period's start: the one on ``t_end`` belongs to the next segment.

    Returns
    -------
    slice
        ``slice(i0, i1)`` with ``t[i0:i1]`` the tail's samples (empty, ``i0 == i1``, when none
        falls in it).

    Raises
    ------
    ParameterError
        If ``t`` is not a finite, strictly increasing 1-D array, ``t_end <= t_start`` or
        ``fraction`` is out of (0, 1].

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> tail_window(t, 0.0, 1.0, fraction=0.3), tail_window(t, 0.0, 1.0, fraction=0.3, include_end=False)
    (slice(7, 11, None), slice(7, 10, None))
    """
    check_args("tail_window", t=(t, ARRAY), t_start=(t_start, REAL), t_end=(t_end, REAL),
               fraction=(fraction, REAL), include_end=(include_end, BOOL))
    t = _check_grid(t, min_samples=1)
    t_start, t_end, fraction = _check_tail_args(t_start, t_end, fraction)
    return _tail_slice(t, t_start, t_end, fraction, bool(include_end))


def segment_metrics(
    t,
    v,
    *,
    t_start: float,
    t_end: float,
    v_ref: float,
    irradiance: float = float("nan"),
    v_target: float | None = None,
    feasible: bool = True,
    band: float = DEFAULT_BAND,
    tail_fraction: float = DEFAULT_TAIL_FRACTION,
    min_dwell_s: float | None = None,
) -> SegmentMetrics:
    """Compute the transient metrics of one segment.

    Parameters
    ----------
    t : array_like, shape (n,)
        Strictly increasing sample times [s].
    v : array_like, shape (n,)
        Output voltage at ``t`` [V].
    t_start, t_end : float
        Segment interval [s], ``t[0] <= t_start < t_end <= t[-1]``; the interval must hold at
        least 3 points (samples plus its two ends).
    v_ref : float
        Reference voltage of the segment [V], > 0.
    irradiance : float, optional
        Irradiance of the segment [W/m2], >= 0; only recorded.  NaN (default) means unknown.
    v_target : float or None, optional
        Voltage the segment is judged on [V], > 0; ``None`` (default) means ``v_ref``.  For a
        power-limited segment pass the reachable voltage.
    feasible : bool, optional
        Whether ``v_ref`` is reachable in this segment (default True).  ``False`` enables the
        ``"power_limit"`` reason.
    band : float, optional
        Settling band as a fraction of ``v_target``, in (0, 0.5); default 0.02.
    tail_fraction : float, optional
        Length of the steady-state tail as a fraction of the segment, in (0, 1]; default 0.1.
    min_dwell_s : float or None, optional
        Minimum time [s] inside the band at the end for the segment to count as settled, >= 0.
        ``None`` (default) means ``max(0.05 s, 0.1 * (t_end - t_start))``, capped at the segment
        length.

    Returns
    -------
    SegmentMetrics
        The metrics, defined in the module docstring.

    Raises
    ------
    ParameterError
        If an input is not finite, has the wrong shape or lies out of its range.

    Examples
    --------
    A constant output 3 V below a 250 V reference is settled with a 3 V steady-state error:

    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 101)
    >>> m = segment_metrics(t, np.full(101, 247.0), t_start=0.0, t_end=1.0, v_ref=250.0)
    >>> m.settled, m.settling_time_s, m.steady_state_error_V
    (True, 0.0, 3.0)
    """
    check_args("segment_metrics", t=(t, ARRAY), v=(v, ARRAY), t_start=(t_start, REAL), t_end=(t_end, REAL),
               v_ref=(v_ref, REAL), irradiance=(irradiance, REAL), v_target=(v_target, (REAL, None)),
               feasible=(feasible, BOOL), band=(band, REAL), tail_fraction=(tail_fraction, REAL),
               min_dwell_s=(min_dwell_s, (REAL, None)))
    t = _check_grid(t)
    v = _check_samples("v", v, t.size)
    t_start = check_range("t_start", t_start, t[0], t[-1], "s")
    t_end = check_range("t_end", t_end, t[0], t[-1], "s")
    if not t_end > t_start:
        raise ParameterError(
            f"t_end = {t_end:g} s is out of range: it must be > t_start = {t_start:g} s"
        )
    v_ref = check_positive("v_ref", v_ref, "V")
    irradiance = _check_irradiance(irradiance)
    v_target = v_ref if v_target is None else check_positive("v_target", v_target, "V")
    feasible = _check_feasible(feasible)
    band = check_range("band", band, 0.0, 0.5, low_inclusive=False, high_inclusive=False)
    tail_fraction = check_range("tail_fraction", tail_fraction, 0.0, 1.0, low_inclusive=False)
    length = t_end - t_start
    if min_dwell_s is None:
        min_dwell_s = _default_min_dwell(length)
    else:
        min_dwell_s = check_range("min_dwell_s", min_dwell_s, 0.0, None, "s")

    ts, vs = _segment_arrays(t, v, t_start, t_end)
    if ts.size < MIN_TAIL_SAMPLES:
        raise ParameterError(
            f"the segment [{t_start:g}, {t_end:g}] s holds {ts.size} points; "
            f"at least {MIN_TAIL_SAMPLES} are needed"
        )
    v_start = float(vs[0])
    band_V = band * v_target
    step = v_target - v_start
    e = vs - v_target

    # rise time and overshoot
    rise_time = None
    if abs(step) > band_V:
        s = math.copysign(1.0, step)
        lo = _first_crossing(ts, s * (vs - (v_start + RISE_LOW * step)))
        hi = _first_crossing(ts, s * (vs - (v_start + RISE_HIGH * step)))
        if lo is not None and hi is not None:
            rise_time = hi[0] - lo[0]
        cross = _first_crossing(ts, s * e)
        overshoot = 0.0 if cross is None else float(np.max(s * e[cross[1]:]))
    else:
        overshoot = float(np.max(e))
    overshoot = max(overshoot, 0.0)

    # settling
    inside = np.abs(e) <= band_V
    t_settle = None
    if inside[-1]:
        outside = np.flatnonzero(~inside)
        if outside.size == 0:
            t_settle = float(ts[0])
        else:
            k = int(outside[-1])
            edge = math.copysign(band_V, e[k])
            frac = (edge - e[k]) / (e[k + 1] - e[k])
            t_settle = float(ts[k] + frac * (ts[k + 1] - ts[k]))
    settled = t_settle is not None and (t_end - t_settle) >= min_dwell_s - 1e-9 * length

    # tail
    tt, vt = _tail(ts, vs, tail_fraction)
    sse = _mean_abs(tt, v_ref - vt)
    sse_target = _mean_abs(tt, v_target - vt)
    ripple = float(np.max(vt) - np.min(vt))

    reason = None
    if not settled:
        entered = np.flatnonzero(inside[1:] & ~inside[:-1])
        re_exit = entered.size > 0 and bool(np.any(~inside[entered[0] + 1:]))
        if not feasible and ripple <= band_V and float(np.max(vt)) <= v_target + band_V:
            reason = "power_limit"
        elif (_crossings(vt - v_target) >= 2 and ripple > band_V) or re_exit:
            reason = "oscillation"
        else:
            reason = "end_of_segment"

    return SegmentMetrics(
        t_start_s=t_start,
        t_end_s=t_end,
        v_ref_V=v_ref,
        irradiance_W_m2=irradiance,
        v_start_V=v_start,
        v_target_V=v_target,
        feasible=feasible,
        rise_time_s=rise_time,
        overshoot_V=overshoot,
        overshoot_pct=100.0 * overshoot / v_ref,
        settling_time_s=(t_settle - t_start) if settled else None,
        settled=bool(settled),
        reason=reason,
        steady_state_error_V=sse,
        steady_state_error_target_V=sse_target,
        tail_ripple_V=ripple,
    )


def band_entry_time(t, v, v_target, band: float = DEFAULT_BAND) -> float | None:
    """Time stamp of the sample at which a sampled trajectory enters the band for good [s].

    The sample after the last one outside ``|v - v_target| <= band * v_target``: ``t[k + 1]``
    with ``k`` the last index where ``|v[k] - v_target[k]| > band * v_target[k]``.  ``None`` when
    the trajectory ends outside the band, or never leaves it (then it has no entry).

    This is not the settling time of :func:`segment_metrics`, and is for trajectories that are a
    sequence of node states rather than samples of a continuous waveform, such as the optimal
    trajectories of :mod:`workbench.dataset.ocp` (one node per control interval, the duty held
    between nodes):

    * the entry is a node, not the interpolated band crossing, because between nodes the
      trajectory is not linear and the nodes are where the optimiser fixes it (the continuous
      crossing lies in the interval before the returned node);
    * no minimum dwell is asked: an optimal trajectory ends with its horizon, where its terminal
      cost holds it near steady state, so "inside up to the last node" is the whole rule and a
      caller that wants a margin before the horizon's end asks for it itself;
    * the result is the time stamp ``t[k + 1]`` on the trajectory's own clock, not a duration from
      ``t[0]``, and ``None`` (not 0) for a trajectory that starts and stays inside: the quantity
      is how long a transient takes to arrive.

    Parameters
    ----------
    t : array_like, shape (n,)
        Strictly increasing node times [s], n >= 1.
    v : array_like, shape (n,)
        Output voltage at the nodes [V].
    v_target : float or array_like, shape (n,)
        Target voltage [V], > 0: one value, or one per node (a trajectory's reference).
    band : float, optional
        Band as a fraction of ``v_target``, in (0, 0.5); default 0.02.

    Returns
    -------
    float or None
        ``t[k + 1]`` [s], or ``None``.

    Raises
    ------
    ParameterError
        If an input is not finite, has the wrong shape or lies out of its range.

    Examples
    --------
    >>> band_entry_time([0.0, 1.0, 2.0, 3.0], [0.0, 240.0, 249.0, 251.0], 250.0)
    2.0
    >>> band_entry_time([0.0, 1.0, 2.0], [0.0, 240.0, 200.0], 250.0) is None
    True
    """
    check_args("band_entry_time", t=(t, ARRAY), v=(v, ARRAY), v_target=(v_target, (REAL, ARRAY)),
               band=(band, REAL))
    t = _check_grid(t, min_samples=1)
    v = _check_samples("v", v, t.size)
    target = _check_samples("v_target", v_target, t.size, allow_scalar=True)
    if np.any(target <= 0.0):
        k = int(np.flatnonzero(target <= 0.0)[0])
        raise ParameterError(f"v_target = {target[k]:g} V at sample {k} is out of range: allowed (0, inf) V")
    band = check_range("band", band, 0.0, 0.5, low_inclusive=False, high_inclusive=False)
    outside = np.flatnonzero(np.abs(v - target) > band * target)
    if outside.size == 0 or outside[-1] + 1 >= t.size:
        return None
    return float(t[outside[-1] + 1])
