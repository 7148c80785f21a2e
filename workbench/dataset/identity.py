"""A dataset's identity that survives a change of CPU: a hash over its values rounded to a stated tolerance.

Regenerating the dataset on another CPU gives the same trajectories, but not the same bytes: the
PV fit, the optimal-control solver and the integrators round differently in the last digits
(vector instructions, another libm), so the SHA-256 of ``dataset.npz`` differs.  The manifest
therefore records two hashes:

* ``sha256`` -- the exact bytes of ``dataset.npz`` (what :func:`~workbench.dataset.generate.load_dataset`
  verifies: the file is the one the manifest describes), identical on one machine;
* ``identity.sha256`` -- this module's hash over the *values*: every float column rounded to
  :data:`TOLERANCE` of its full scale (the power of ten at or above the column's largest magnitude,
  a few ulps above a round maximum such as 1000 W/m2 included:
  ``v_out`` up to 400 V is rounded to 1e-4 V, ``duty`` to 1e-7), integer and boolean arrays exact,
  with the names, dtypes and shapes.  It is the same on every CPU unless a value differs by more
  than the tolerance (or, very rarely, sits on a rounding boundary).

The solver's diagnostics (iteration counts, residuals against the check integration of order 1e-9) differ
between CPUs by more than any tolerance relative to their own scale and are not part of the data,
so they are left out (:data:`EXCLUDED`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping

import numpy as np

__all__ = ["IDENTITY_VERSION", "TOLERANCE", "EXCLUDED", "rounded", "values_identity", "identity_record"]

IDENTITY_VERSION = 1
#: Rounding step relative to each float column's full-scale decade.
TOLERANCE = 1e-7
#: Arrays left out of the identity: solver diagnostics, not data.
EXCLUDED = ("traj_iterations", "traj_residual_v_out_V", "traj_residual_state")


def rounded(values: np.ndarray, tolerance: float = TOLERANCE) -> np.ndarray:
    """Integers: the float array rounded to ``tolerance`` of its full-scale decade, per column of a 2-D array.

    Non-finite entries map to fixed sentinels.

    Examples
    --------
    >>> rounded(np.array([250.0, 250.00000000000003, 1.0]))
    array([2500000, 2500000,   10000])
    """
    a = np.asarray(values, dtype=float)
    cols = a.reshape(a.shape[0], -1) if a.ndim > 1 else a.reshape(-1, 1)
    finite = np.isfinite(cols)
    mag = np.max(np.where(finite, np.abs(cols), 0.0), axis=0, initial=0.0)
    # the decade at or above the largest magnitude; a round maximum (1000 W/m2, a few ulps either side on
    # another CPU) must not flip to the next decade, so the boundary sits 1e-6 decades above the power of ten
    scale = np.where(mag > 0, 10.0 ** np.ceil(np.log10(np.where(mag > 0, mag, 1.0)) - 1e-6), 1.0)
    q = np.rint(np.where(finite, cols, 0.0) / (scale * tolerance)).astype(np.int64)
    q = np.where(np.isnan(cols), np.iinfo(np.int64).min, q)
    q = np.where(np.isposinf(cols), np.iinfo(np.int64).max, q)
    q = np.where(np.isneginf(cols), np.iinfo(np.int64).min + 1, q)
    return q.reshape(a.shape)


def values_identity(arrays: Mapping[str, np.ndarray], order: Iterable[str] | None = None,
                    tolerance: float = TOLERANCE) -> str:
    """SHA-256 over the arrays' names, dtypes, shapes and values (floats :func:`rounded`), in ``order``."""
    h = hashlib.sha256(f"workbench dataset identity v{IDENTITY_VERSION}, tolerance {tolerance!r}\n".encode())
    for name in (order if order is not None else sorted(arrays)):
        if name in EXCLUDED:
            continue
        a = np.asarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}\n".encode())
        if a.dtype.kind == "f":
            h.update(rounded(a, tolerance).astype("<i8").tobytes())
        else:
            h.update(np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<")).tobytes())
    return h.hexdigest()


def identity_record(arrays: Mapping[str, np.ndarray], order: Iterable[str]) -> dict:
    """The manifest's ``identity`` entry: the hash, the rule and the tolerance."""
    return {"sha256": values_identity(arrays, order), "version": IDENTITY_VERSION, "tolerance": TOLERANCE,
            "rule": "float columns rounded to tolerance x their full-scale decade, integer and boolean arrays "
                    "exact; names, dtypes and shapes included",
            "excluded": list(EXCLUDED)}
