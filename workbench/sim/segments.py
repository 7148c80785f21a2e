"""Segments of a closed-loop run and the metrics of each: a run split where the reference or the
irradiance changes (:func:`find_segments`), each segment judged by
:func:`workbench.sim.metrics.segment_metrics` (:func:`scenario_metrics`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..core.errors import ParameterError
from ..core.validation import check_range
from .metrics import MIN_TAIL_SAMPLES, SegmentMetrics, _check_grid, _check_samples, segment_metrics

__all__ = ["find_segments", "scenario_metrics"]


def find_segments(
    t, v_ref, irradiance, *, rel_tol: float = 1e-9
) -> list[tuple[float, float, float, float]]:
    """Split a scenario into segments at the changes of reference and irradiance.

    A sample *changes* when its ``v_ref`` or irradiance differs from the previous sample's by
    more than ``rel_tol`` times the larger magnitude of the two.  A run of consecutive changing
    samples (a step is a run of one, a ramp a longer run) is one change region: the segment before
    it ends at the region's first sample, the next segment starts at its last sample.  The last
    segment ends at ``t[-1]``.  Segments holding fewer than 3 samples are dropped.

    Parameters
    ----------
    t : array_like, shape (n,)
        Strictly increasing sample times [s].
    v_ref : array_like, shape (n,) or scalar
        Reference voltage at ``t`` [V].
    irradiance : array_like, shape (n,) or scalar
        Irradiance at ``t`` [W/m2].
    rel_tol : float, optional
        Relative change that counts as a change, in [0, 1); default 1e-9.

    Returns
    -------
    list of tuple (t_start, t_end, v_ref, irradiance)
        Per segment: its interval [s] and its reference [V] and irradiance [W/m2] (their values
        at ``t_start``), as plain floats.

    Examples
    --------
    >>> t = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    >>> find_segments(t, [250, 250, 250, 200, 200, 200], 1000.0)
    [(0.0, 0.3, 250.0, 1000.0), (0.3, 0.5, 200.0, 1000.0)]
    """
    t = _check_grid(t)
    vr = _check_samples("v_ref", v_ref, t.size, allow_scalar=True)
    g = _check_samples("irradiance", irradiance, t.size, allow_scalar=True)
    rel_tol = check_range("rel_tol", rel_tol, 0.0, 1.0, high_inclusive=False)

    def changed(x: np.ndarray) -> np.ndarray:
        a, b = x[1:], x[:-1]
        return np.abs(a - b) > rel_tol * np.maximum(np.abs(a), np.abs(b))

    change = np.concatenate(([False], changed(vr) | changed(g)))
    idx = np.flatnonzero(change)
    starts, ends = [0], []
    if idx.size:
        breaks = np.flatnonzero(np.diff(idx) > 1)
        run_first = np.concatenate(([idx[0]], idx[breaks + 1]))
        run_last = np.concatenate((idx[breaks], [idx[-1]]))
        ends.extend(int(k) for k in run_first)
        starts.extend(int(k) for k in run_last)
    ends.append(t.size - 1)
    return [
        (float(t[i]), float(t[j]), float(vr[i]), float(g[i]))
        for i, j in zip(starts, ends)
        if j - i + 1 >= MIN_TAIL_SAMPLES
    ]


def _per_segment(name: str, spec, segments: list, default):
    if spec is None:
        return [default] * len(segments)
    if callable(spec):
        return [spec(seg) for seg in segments]
    if isinstance(spec, (str, bytes)) or not isinstance(spec, Sequence | np.ndarray):
        raise ParameterError(
            f"{name} must be None, a callable or a sequence with one entry per segment, "
            f"got {spec!r}"
        )
    if len(spec) != len(segments):
        raise ParameterError(
            f"{name} has {len(spec)} entries but the scenario has {len(segments)} segments"
        )
    return list(spec)


def scenario_metrics(
    t,
    v,
    v_ref,
    irradiance,
    *,
    targets: Sequence | Callable | None = None,
    feasibility: Sequence | Callable | None = None,
    rel_tol: float = 1e-9,
    **kw,
) -> list[SegmentMetrics]:
    """Split a run into segments (:func:`find_segments`) and compute each one's metrics.

    Parameters
    ----------
    t, v : array_like, shape (n,)
        Sample times [s] and output voltage [V].
    v_ref, irradiance : array_like, shape (n,) or scalar
        Reference voltage [V] and irradiance [W/m2] at ``t``.
    targets : sequence, callable or None, optional
        ``v_target`` per segment [V] (entries may be ``None``: judged on ``v_ref``), or a callable
        taking a segment tuple ``(t_start, t_end, v_ref, irradiance)`` and returning it.
        ``None`` (default) judges every segment on its reference.
    feasibility : sequence, callable or None, optional
        ``feasible`` per segment, in the same forms; ``None`` (default) means all feasible.
    rel_tol : float, optional
        Passed to :func:`find_segments`.
    **kw
        ``band``, ``tail_fraction``, ``min_dwell_s``: passed to :func:`segment_metrics`.

    Returns
    -------
    list of SegmentMetrics
        One per segment, in time order.
    """
    unknown = set(kw) - {"band", "tail_fraction", "min_dwell_s"}
    if unknown:
        raise ParameterError(
            f"unknown keyword(s) {sorted(unknown)}; allowed: band, tail_fraction, min_dwell_s"
        )
    segments = find_segments(t, v_ref, irradiance, rel_tol=rel_tol)
    tgts = _per_segment("targets", targets, segments, None)
    feas = _per_segment("feasibility", feasibility, segments, True)
    return [
        segment_metrics(
            t, v, t_start=a, t_end=b, v_ref=r, irradiance=g, v_target=tg, feasible=f, **kw
        )
        for (a, b, r, g), tg, f in zip(segments, tgts, feas)
    ]
