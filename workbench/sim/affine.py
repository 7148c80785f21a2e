"""The modes of the converter as numbers: for a load resistance, every mode of
:mod:`workbench.model.topology` is the affine system ``x' = A x + b i_pv + c`` with affine outputs
``y = C x + D i_pv + E``, its matrices the Jacobians of the CasADi mode functions (the switched
simulator's input, :mod:`workbench.sim.switched`)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..core.errors import SolverFailed
from ..core.validation import check_range
from ..model.plant import ConverterParams
from ..model.topology import MODES, N_STATES, mode_functions
from . import kernel as K

__all__ = ["AffineMode", "affine_modes", "MODE_NAMES", "OUTPUT_ROWS"]

MODE_NAMES = tuple(m.name for m in MODES)
OUTPUT_ROWS = ("v_pv", "v_out", "i_d1", "i_do", "drive_d1", "drive_do")


@dataclass(frozen=True)
class AffineMode:
    """One mode as numbers: ``x' = A x + b i_pv + c``, ``y = C x + D i_pv + E``.

    ``y`` stacks :data:`OUTPUT_ROWS` = ``(v_pv, v_out, i_d1, i_do, drive_d1, drive_do)``.
    """

    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    C: np.ndarray
    D: np.ndarray
    E: np.ndarray


@functools.lru_cache(maxsize=16)
def _affine_function(conv: ConverterParams) -> ca.Function:
    fs = mode_functions(conv)
    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("i_pv")
    R = ca.SX.sym("R")
    z = ca.vertcat(x, u)
    z0 = ca.DM.zeros(N_STATES + 1)
    parts = []
    for m in MODES:
        out = fs[m.name](x, u, R)
        xdot, y = out[0], ca.vertcat(*out[1:])
        A, b = ca.jacobian(xdot, x), ca.jacobian(xdot, u)
        Cy, Dy = ca.jacobian(y, x), ca.jacobian(y, u)
        for name, e in (("A", A), ("b", b), ("C", Cy), ("D", Dy)):
            if ca.depends_on(e, z):
                raise SolverFailed(f"mode {m.name}: {name} depends on the state or the PV current; "
                                   "the switched simulator needs affine mode equations")
        parts += [ca.reshape(A.T, -1, 1), b, ca.substitute(xdot, z, z0),
                  ca.reshape(Cy.T, -1, 1), Dy, ca.substitute(y, z, z0)]
    return ca.Function("hgbc_affine_modes", [R], [ca.vertcat(*parts)], ["R"], ["affine"])


def _affine_array(conv: ConverterParams, R_values) -> np.ndarray:
    """Affine data (n, 5, N_AFFINE) for load resistances ``R_values`` [ohm]."""
    r = np.atleast_1d(np.asarray(R_values, dtype=float))
    f = _affine_function(conv)
    flat = np.array(f.map(r.size)(r.reshape(1, -1)), dtype=float)  # (5*96, n)
    return np.ascontiguousarray(flat.T.reshape(r.size, len(MODES), K.N_AFFINE))


def affine_modes(converter: ConverterParams, R: float) -> dict[str, AffineMode]:
    """Numeric affine matrices of every mode at load ``R`` [ohm] (Jacobians of the mode functions).

    Returns
    -------
    dict
        Mode name (:data:`MODE_NAMES`) -> :class:`AffineMode`.
    """
    R = check_range("load", R, 0.0, None, "ohm", low_inclusive=False)
    a = _affine_array(converter, [R])[0]
    out = {}
    for k, name in enumerate(MODE_NAMES):
        v = a[k]
        out[name] = AffineMode(v[K.O_A:K.O_A + 36].reshape(6, 6).copy(), v[K.O_B:K.O_B + 6].copy(),
                               v[K.O_C:K.O_C + 6].copy(), v[K.O_CY:K.O_CY + 36].reshape(6, 6).copy(),
                               v[K.O_DY:K.O_DY + 6].copy(), v[K.O_EY:K.O_EY + 6].copy())
    return out
