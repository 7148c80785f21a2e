"""Response of a discrete linear system to a sampled input, compiled.

``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` from ``x[0] = 0``: the recursion of
:func:`scipy.signal.dlsim` (which python-control's ``forced_response`` runs for a discrete system),
in a numba loop instead of a Python one.  The trade-off study of the PID design simulates 0.6 s of
its loop at the switching frequency (15 000 samples at 25 kHz) for every margin spec; there a
Python loop costs about a tenth of the design step.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..core.errors import ParameterError

__all__ = ["discrete_response"]


_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")


@nb.njit(**_JIT)
def _affine(M, N, x, u, out):  # pragma: no cover  (compiled)
    """``out = M x + N u``, each row summed left to right."""
    for i in range(M.shape[0]):
        s = 0.0
        for j in range(M.shape[1]):
            s += M[i, j] * x[j]
        for j in range(N.shape[1]):
            s += N[i, j] * u[j]
        out[i] = s


@nb.njit(**_JIT)
def _run(A, B, C, D, u, y):  # pragma: no cover  (compiled)
    x = np.zeros(A.shape[0])
    xn = np.zeros(A.shape[0])
    for k in range(u.shape[0]):
        _affine(C, D, x, u[k], y[k])
        _affine(A, B, x, u[k], xn)
        x, xn = xn, x


def discrete_response(sys, u) -> np.ndarray:
    """Output of the discrete system ``sys`` to the input samples ``u`` from rest.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Discrete-time system (any ``dt``; the samples are its steps).
    u : array_like, shape (n,) or (n, n_inputs)
        Input at each sample.

    Returns
    -------
    ndarray, shape (n,) for a single output, else (n, n_outputs)
    """
    import control

    if not isinstance(sys, control.LTI) or not sys.isdtime(strict=True):
        raise ParameterError(f"sys must be a discrete-time python-control system, got {sys!r}")
    ss = control.ss(sys)
    A, B, C, D = (np.ascontiguousarray(np.asarray(m, float)) for m in (ss.A, ss.B, ss.C, ss.D))
    uu = np.asarray(u, float)
    uu = uu[:, None] if uu.ndim == 1 else uu
    if uu.ndim != 2 or uu.shape[1] != B.shape[1] or not np.all(np.isfinite(uu)):
        raise ParameterError(f"u must be finite samples of {B.shape[1]} input(s), got shape {np.shape(u)}")
    if A.shape[0] == 0:  # a static gain
        y = uu @ D.T
    else:
        y = np.empty((uu.shape[0], C.shape[0]))
        _run(A, B, C, D, np.ascontiguousarray(uu), y)
    return y[:, 0] if y.shape[1] == 1 else y
