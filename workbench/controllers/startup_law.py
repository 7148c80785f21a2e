"""The start-up charge mode's law as compiled functions on flat arrays (numba, nopython, cached).

The only implementation of :class:`workbench.controllers.startup.ChargeLoop`'s law (its module
docstring says what it does): the class keeps a parameter vector (:func:`pack`) and a state vector
and calls these functions, and the ANN controller's compiled law
(:mod:`workbench.ann.law`) calls the same ones on its own copy of the state.  The PV-voltage set
point is an input (fixed, or ``v_pv_fraction * V_mp(G, T)`` that the caller evaluates).

Parameter vector: ``ki`` [1/(V s)], ``handover_V`` [V], ``z_max`` [-], the duty limits [-] and the
exponent 2 of :func:`ideal_duty` (see there).  State vector: active (1/0), trim ``z`` [-], time of
the previous call [s] (NaN before the first).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["pack", "new_state", "ideal_duty", "charge_reset", "charge_step", "charge_cap", "feedforward"]

Q_KI, Q_HANDOVER, Q_ZMAX, Q_DMIN, Q_DMAX, Q_TWO = range(6)
N_PARAMS = 6
C_ACTIVE, C_Z, C_T = range(3)
N_STATE = 3

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
_JIT_BORROW = dict(_JIT, _nrt=False)  # per-sample functions: no reference counting (see workbench.sim.kernel)


def pack(spec, d_min: float, d_max: float) -> np.ndarray:
    """Parameter vector of a :class:`~workbench.controllers.startup.StartupCharge` and the duty limits [-]."""
    return np.array([spec.ki, spec.handover_V, spec.z_max, d_min, d_max, 2.0])


def new_state() -> np.ndarray:
    """State of a loop that was never reset: active, trim 0, no previous call."""
    return np.array([1.0, 0.0, np.nan])


@nb.njit(**_JIT_BORROW)
def ideal_duty(gain, two):
    """:func:`workbench.model.operating.ideal_duty` as Python computes it.

    ``(2 g + 1) ** 2`` is the C library's ``pow`` there; with a literal exponent LLVM folds it to
    ``a * a``, which can round one unit in the last place away, so the exponent ``two`` (= 2.0) is
    an argument.
    """
    if gain <= 1.0:
        return 0.0
    a = 2 * gain + 1
    return (a - math.sqrt(math.pow(a, two) - 4 * gain * (gain - 1))) / (2 * gain)


@nb.njit(**_JIT_BORROW)
def feedforward(q, v_out, v_set):
    """Feedforward duty ``ideal_duty(max(v_out, 0) / v_set)`` [-] (unclipped)."""
    return ideal_duty(max(v_out, 0.0) / v_set, q[Q_TWO])


@nb.njit(**_JIT_BORROW)
def charge_reset(c, t):
    """Start a run at ``t`` [s]: the mode active, the trim at 0."""
    c[C_ACTIVE] = 1.0
    c[C_Z] = 0.0
    c[C_T] = t


@nb.njit(**_JIT_BORROW)
def _tick(c, t):
    dt = 0.0 if math.isnan(c[C_T]) else max(t - c[C_T], 0.0)
    c[C_T] = t
    return dt


@nb.njit(**_JIT_BORROW)
def _trimmed(q, c, e, dt):
    return min(max(c[C_Z] + q[Q_KI] * e * dt, -q[Q_ZMAX]), q[Q_ZMAX])


@nb.njit(**_JIT_BORROW)
def charge_step(q, c, t, v_ref, v_out, v_pv, v_set):
    """Duty of the mode [-], or NaN once it has handed over (for good, until :func:`charge_reset`)."""
    if c[C_ACTIVE] == 0.0:
        return math.nan
    if v_ref - v_out <= q[Q_HANDOVER]:
        c[C_ACTIVE] = 0.0
        return math.nan
    dt = _tick(c, t)
    e = v_pv - v_set
    ff = feedforward(q, v_out, v_set)
    z = _trimmed(q, c, e, dt)
    d = ff + z
    if not ((d > q[Q_DMAX] and e > 0.0) or (d < q[Q_DMIN] and e < 0.0)):
        c[C_Z] = z
    return min(max(ff + c[C_Z], q[Q_DMIN]), q[Q_DMAX])


@nb.njit(**_JIT_BORROW)
def charge_cap(q, c, t, v_out, v_pv, binding, v_set):
    """The maximum-power cap after the hand-over [-] (the trim integrates only while ``binding``)."""
    dt = _tick(c, t)
    if binding:
        c[C_Z] = _trimmed(q, c, v_pv - v_set, dt)
    return feedforward(q, v_out, v_set) + c[C_Z]
