"""Response of a discrete linear system to a sampled input, compiled.

``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` from ``x[0] = 0``: the recursion of
:func:`scipy.signal.dlsim` (which python-control's ``forced_response`` runs for a discrete system),
in a numba loop instead of a Python one.  The trade-off study of the PID design simulates 0.6 s of
its loop at the switching frequency (15 000 samples at 25 kHz) for every margin spec; there the
Python loop took about a tenth of the design step.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..core.errors import ParameterError

__all__ = ["discrete_response"]


@nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def _run(A, B, C, D, u, y):  # pragma: no cover  (compiled)
    n, m = B.shape
    p = C.shape[0]
    x = np.zeros(n)
    xn = np.zeros(n)
    for k in range(u.shape[0]):
        for i in range(p):
            s = 0.0
            for j in range(n):
                s += C[i, j] * x[j]
            for j in range(m):
                s += D[i, j] * u[k, j]
            y[k, i] = s
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += A[i, j] * x[j]
            for j in range(m):
                s += B[i, j] * u[k, j]
            xn[i] = s
        for i in range(n):
            x[i] = xn[i]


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
