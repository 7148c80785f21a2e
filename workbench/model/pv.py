"""Photovoltaic module: De Soto / CEC single-diode model, its solution, and datasheet fitting.

The module current obeys the single-diode equation (written once, in
:func:`single_diode_residual`)::

    0 = I_L - I_o (exp((V + I R_s) / nNsVth) - 1) - (V + I R_s) / R_sh - I

whose five parameters follow irradiance and cell temperature by the De Soto model [1]_ (or its
CEC variant with the ``Adjust`` factor [2]_).  The equation is solved explicitly through the
Lambert W function [3]_; W itself is evaluated by the Fritsch-Shafer-Crowley iteration [4]_ from
Winitzki's starting value, in log form so that it never overflows, and the result is polished by
one Newton step on the residual.  The same expressions build the CasADi function, so the numpy
and the symbolic current are one algorithm.

References
----------
.. [1] W. De Soto, S. A. Klein, W. A. Beckman, "Improvement and validation of a model for
   photovoltaic array performance", Solar Energy 80 (2006) 78-88.
   doi:10.1016/j.solener.2005.06.010
.. [2] A. P. Dobos, "An improved coefficient calculator for the California Energy Commission
   6 parameter photovoltaic module model", J. Sol. Energy Eng. 134 (2012) 021011.
   doi:10.1115/1.4005759
.. [3] A. Jain, A. Kapoor, "Exact analytical solutions of the parameters of real solar cells
   using Lambert W-function", Sol. Energy Mater. Sol. Cells 81 (2004) 269-277.
   doi:10.1016/j.solmat.2003.11.018
.. [4] F. N. Fritsch, R. E. Shafer, W. P. Crowley, "Algorithm 443: solution of the
   transcendental equation w e^w = x", Commun. ACM 16 (1973) 123-124. doi:10.1145/361952.361970
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple

import casadi as ca
import numpy as np
from scipy import constants, optimize

from ..core.errors import ModelFileError, ParameterError, SolverFailed
from ..core.validation import REAL, check_args, check_array_finite, check_range
from .files import find_model_file, read_quantities, read_toml

__all__ = [
    "PVModule", "DiodeParams", "PVCharacteristic", "SingleDiodeFit",
    "single_diode_residual", "current", "current_derivative", "open_circuit_voltage",
    "mpp_voltage", "characteristic", "characteristic_of", "casadi_current_function",
    "casadi_desoto", "fit_single_diode", "load_pv_module",
]

K_B_EV = constants.value("Boltzmann constant in eV/K")  # [eV/K], the value pvlib uses
G_MAX = 1500.0  # [W/m2] upper end of the validated irradiance domain
G_MIN_POSITIVE = 1e-6  # [W/m2] smallest non-zero irradiance of the characteristic (below it the MPP search fails)
T_MIN_C, T_MAX_C = -40.0, 100.0  # [degC] validated cell-temperature domain
_N_FSC = 2  # Fritsch iterations: two reach machine precision for every ln(x) in [-700, 1e8]

_NP = SimpleNamespace(exp=np.exp, expm1=np.expm1, log=np.log, log1p=np.log1p,
                      fmax=np.maximum, fabs=np.abs)
_CA = SimpleNamespace(exp=ca.exp, expm1=ca.expm1, log=ca.log, log1p=ca.log1p,
                      fmax=ca.fmax, fabs=ca.fabs)


#: The same functions from :mod:`math`, for Python floats (a tenth of the cost of numpy's on scalars;
#: they raise on a domain error or an overflow where numpy returns nan or inf).
_MATH = SimpleNamespace(exp=math.exp, expm1=math.expm1, log=math.log, log1p=math.log1p, fmax=max, fabs=abs)


def _ops(*args) -> SimpleNamespace:
    """Elementary functions matching the argument types: casadi for SX/MX/DM, else numpy."""
    return _CA if any(isinstance(a, (ca.SX, ca.MX, ca.DM)) for a in args) else _NP


@dataclass(frozen=True)
class DiodeParams:
    """The five single-diode parameters at one operating condition (floats, arrays or symbols).

    Attributes
    ----------
    i_l : photo-generated current [A]
    i_o : diode saturation current [A]
    r_s : series resistance [ohm]
    r_sh : shunt resistance [ohm] (``inf`` in the dark)
    n_ns_vth : modified ideality factor n*Ns*k*T/q [V]
    """

    i_l: object
    i_o: object
    r_s: object
    r_sh: object
    n_ns_vth: object

    def __iter__(self):
        return iter((self.i_l, self.i_o, self.r_s, self.r_sh, self.n_ns_vth))


def _desoto(m: PVModule, g, t_c) -> DiodeParams:
    """De Soto / CEC equations (pvlib.pvsystem.calcparams_desoto), for numpy or casadi inputs."""
    ops = _ops(g, t_c)
    t_k, t_ref = t_c + 273.15, m.t_ref_C + 273.15
    e_g = m.eg_ref * (1 + m.deg_dt * (t_k - t_ref))
    alpha = m.alpha_sc * (1.0 - m.adjust / 100.0)
    i_l = g / m.g_ref * (m.i_l_ref + alpha * (t_k - t_ref))
    i_o = m.i_o_ref * (t_k / t_ref) ** 3 * ops.exp(m.eg_ref / (K_B_EV * t_ref) - e_g / (K_B_EV * t_k))
    with np.errstate(divide="ignore", over="ignore"):
        r_sh = m.r_sh_ref * (m.g_ref / g) if ops is _CA else m.r_sh_ref * np.divide(m.g_ref, g)
    return DiodeParams(i_l, i_o, m.r_s + 0.0 * g, r_sh, m.a_ref * (t_k / t_ref))


@dataclass(frozen=True)
class PVModule:
    """Single-diode (De Soto / CEC) PV module at reference conditions.

    Attributes
    ----------
    name : str
    n_s : int, cells in series
    i_l_ref, i_o_ref : photo and saturation current at reference [A]
    r_s, r_sh_ref : series and reference shunt resistance [ohm]
    a_ref : modified ideality factor n*Ns*k*T_ref/q [V]
    alpha_sc : short-circuit current temperature coefficient [A/K]
    beta_oc : open-circuit voltage temperature coefficient [V/K]
    gamma_pmp : maximum-power temperature coefficient [1/K] (informative; the model does not use it)
    adjust : CEC 'Adjust' [%]; the photocurrent uses alpha_sc*(1 - adjust/100); 0 is plain De Soto
    t_ref_C : reference cell temperature [degC]; g_ref : reference irradiance [W/m2]
    eg_ref : band gap at reference [eV]; deg_dt : relative band-gap temperature coefficient [1/K]
    i_sc_ref, v_oc_ref, v_mp_ref, i_mp_ref : datasheet values [A, V] or None
    """

    name: str
    n_s: int
    i_l_ref: float
    i_o_ref: float
    r_s: float
    r_sh_ref: float
    a_ref: float
    alpha_sc: float
    beta_oc: float
    gamma_pmp: float
    adjust: float
    t_ref_C: float = 25.0
    g_ref: float = 1000.0
    eg_ref: float = 1.121
    deg_dt: float = -0.0002677
    i_sc_ref: float | None = None
    v_oc_ref: float | None = None
    v_mp_ref: float | None = None
    i_mp_ref: float | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError(f"name must be a non-empty string, got {self.name!r}")
        if isinstance(self.n_s, bool) or not isinstance(self.n_s, (int, np.integer)) or not 1 <= self.n_s <= 1000:
            raise ParameterError(f"n_s = {self.n_s!r} is out of range: allowed integers [1, 1000] (cells)")
        object.__setattr__(self, "n_s", int(self.n_s))
        vth = self.n_s * K_B_EV * (float(self.t_ref_C) + 273.15) if isinstance(self.t_ref_C, (int, float)) else 1.0
        ranges = {  # field: (low, high, unit, low_inclusive)
            "i_l_ref": (0.0, 100.0, "A", False), "i_o_ref": (0.0, 1e-2, "A", False),
            "r_s": (0.0, 100.0, "ohm", False), "r_sh_ref": (0.0, 1e8, "ohm", False),
            "a_ref": (0.3 * vth, 5.0 * vth, "V", True), "alpha_sc": (-1.0, 1.0, "A/K", True),
            "beta_oc": (-10.0, 10.0, "V/K", True), "gamma_pmp": (-0.05, 0.05, "1/K", True),
            "adjust": (-100.0, 100.0, "%", True), "t_ref_C": (T_MIN_C, T_MAX_C, "degC", True),
            "g_ref": (0.0, G_MAX, "W/m2", False), "eg_ref": (0.1, 5.0, "eV", True),
            "deg_dt": (-0.01, 0.01, "1/K", True),
        }
        for key, (lo, hi, unit, lo_inc) in ranges.items():
            object.__setattr__(self, key, check_range(key, getattr(self, key), lo, hi, unit, low_inclusive=lo_inc))
        for key in ("i_sc_ref", "v_oc_ref", "v_mp_ref", "i_mp_ref"):
            if getattr(self, key) is not None:
                object.__setattr__(self, key, check_range(key, getattr(self, key), 0.0, 1e4,
                                                          "V" if key[0] == "v" else "A", low_inclusive=False))

    def at(self, irradiance, temperature_C) -> DiodeParams:
        """Single-diode parameters at effective irradiance [W/m2] and cell temperature [degC].

        Implements De Soto et al. (2006), doi:10.1016/j.solener.2005.06.010, exactly as
        ``pvlib.pvsystem.calcparams_desoto`` (``adjust = 0``) and ``calcparams_cec`` do::

            I_L = G/G_ref (I_L_ref + alpha_sc (1 - adjust/100) (T - T_ref))
            I_o = I_o_ref (T/T_ref)^3 exp(E_g,ref/(k T_ref) - E_g(T)/(k T)),
                  E_g(T) = E_g,ref (1 + dEg/dT (T - T_ref))
            R_sh = R_sh,ref G_ref / G,   nNsVth = a_ref T / T_ref,   R_s constant

        Parameters
        ----------
        irradiance : float or array_like
            Effective irradiance [W/m2] in [0, 1500]; arrays broadcast with ``temperature_C``.
        temperature_C : float or array_like
            Cell temperature [degC] in [-40, 100].

        Returns
        -------
        DiodeParams
            Floats for scalar inputs, broadcast arrays otherwise; ``r_sh`` is ``inf`` at G = 0.

        Examples
        --------
        >>> p = load_pv_module("jkm275pp60_cec").at(1000.0, 25.0)
        >>> round(float(p.i_l), 6)
        9.155723
        """
        g = _check_array_range("irradiance", irradiance, 0.0, G_MAX, "W/m2")
        t = _check_array_range("temperature_C", temperature_C, T_MIN_C, T_MAX_C, "degC")
        p = _desoto(self, g, t)
        if g.ndim == 0 and t.ndim == 0:
            return DiodeParams(*(float(x) for x in p))
        return DiodeParams(*np.broadcast_arrays(*p))


def _check_array_range(name, values, low, high, unit) -> np.ndarray:
    """Return ``values`` as a float array, every entry finite and in [low, high]."""
    arr = check_array_finite(name, values)
    bad = np.flatnonzero((arr.ravel() < low) | (arr.ravel() > high))
    if bad.size:
        check_range(name if arr.ndim == 0 else f"{name}[{bad[0]}]", arr.ravel()[bad[0]], low, high, unit)
    return arr


def single_diode_residual(i, v, i_l, i_o, r_s, r_sh, n_ns_vth):
    """Residual of the single-diode equation [A]; zero on the I-V curve.

    ``I_L - I_o (exp((V + I R_s)/nNsVth) - 1) - (V + I R_s)/R_sh - I``, for numpy arrays or
    casadi SX/MX symbols (the exponential is dispatched on the argument types).

    Parameters
    ----------
    i : module current [A];  v : module voltage [V]
    i_l, i_o : photo and saturation current [A];  r_s, r_sh : resistances [ohm]
    n_ns_vth : modified ideality factor [V]
    """
    ops = _ops(i, v, i_l, i_o, r_s, r_sh, n_ns_vth)
    v_d = v + i * r_s
    return i_l - i_o * ops.expm1(v_d / n_ns_vth) - v_d / r_sh - i


def _lambertw_log(log_x, ops):
    """Principal-branch W(x) from ln(x), without forming x (Winitzki start + Fritsch steps)."""
    lx = ops.fmax(log_x, -700.0)
    l1 = ops.fmax(lx, 0.0) + ops.log1p(ops.exp(-ops.fabs(lx)))  # ln(1 + x), overflow-free
    w = l1 * (1.0 - ops.log1p(l1) / (2.0 + l1))
    for _ in range(_N_FSC):
        z = lx - w - ops.log(w)
        q = 2.0 * (1.0 + w) * (1.0 + w + 2.0 * z / 3.0) - 2.0 * z
        w = w * (1.0 + z / (1.0 + w) * (q - z) / (q - 2.0 * z))
    return w


def _current_expr(v, i_l, i_o, r_s, r_sh, a, ops=None):
    """Lambert-W current plus one Newton step on the residual (numpy, casadi or ``ops``); needs r_s > 0."""
    ops = _ops(v, i_l, i_o, r_s, r_sh, a) if ops is None else ops
    g_sh = 1.0 / r_sh
    k = 1.0 + r_s * g_sh
    log_theta = ops.log(r_s * i_o / (a * k)) + (r_s * (i_l + i_o) + v) / (a * k)
    i0 = (i_l + i_o - v * g_sh) / k - (a / r_s) * _lambertw_log(log_theta, ops)
    v_d = v + i0 * r_s
    d_i = -(i_o * r_s / a) * ops.exp(v_d / a) - r_s * g_sh - 1.0
    residual = i_l - i_o * ops.expm1(v_d / a) - v_d / r_sh - i0  # single_diode_residual(i0, ...)
    return i0 - residual / d_i


def current(v, params: DiodeParams, r_series_extra: float = 0.0):
    """Module current [A] at voltage ``v`` [V] (vectorised; negative beyond Voc).

    Solves :func:`single_diode_residual` exactly (Lambert W form, relative error ~1e-14).

    Parameters
    ----------
    v : float or array_like
        Voltage [V]; with ``r_series_extra`` the voltage behind that resistance.
    params : DiodeParams
        Parameters from :meth:`PVModule.at`.
    r_series_extra : float
        Resistance in series with the module terminal [ohm], >= 0 (for example a capacitor
        ESR); it adds to ``r_s``.

    Returns
    -------
    float or numpy.ndarray
    """
    r_x = check_range("r_series_extra", r_series_extra, 0.0, None, "ohm")
    if isinstance(v, float) and all(isinstance(x, float) for x in params):
        return _current_scalar(v, params, r_x)
    i_l, i_o, r_s, r_sh, a = (np.asarray(x, dtype=float) for x in params)
    v = np.asarray(v, dtype=float)
    r_s = r_s + r_x
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        rs_pos = np.where(r_s > 0, r_s, 1.0)
        i = _current_expr(v, i_l, i_o, rs_pos, r_sh, a)
        i = np.where(r_s > 0, i, i_l - i_o * np.expm1(v / a) - v / r_sh)
    return float(i) if i.ndim == 0 else i


def _current_scalar(v: float, params: DiodeParams, r_x: float) -> float:
    """:func:`current` for a float voltage and float parameters by :mod:`math` on Python floats (the
    same formula; the libm functions agree with numpy's to an ulp), ten times as fast as the array
    path: the steady states of an operating point ask for it dozens of times.  Where a function
    leaves its domain or overflows (math raises) it takes numpy's scalars, as the array path."""
    if r_x == 0.0 and params.r_s > 0:
        try:
            return float(_current_expr(v, params.i_l, params.i_o, params.r_s, params.r_sh, params.n_ns_vth, _MATH))
        except (ValueError, OverflowError, ZeroDivisionError):
            pass
    f64 = np.float64
    i_l, i_o, r_s, r_sh, a = (f64(x) for x in params)
    v = f64(v)
    r_s = r_s + r_x
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if r_s > 0:
            return float(_current_expr(v, i_l, i_o, r_s, r_sh, a))
        return float(i_l - i_o * np.expm1(v / a) - v / r_sh)


def current_derivative(v, params: DiodeParams, r_series_extra: float = 0.0):
    """Slope dI/dV [A/V] of the I-V curve at ``v`` [V] (negative; implicit-function derivative).

    ``dI/dV = -(e + 1/R_sh) / (1 + R_s (e + 1/R_sh))`` with ``e = I_o/nNsVth exp((V+I R_s)/nNsVth)``.
    Together with :func:`current` it gives the module's Norton equivalent at ``v``.
    """
    i = np.asarray(current(v, params, r_series_extra))
    i_l, i_o, r_s, r_sh, a = (np.asarray(x, dtype=float) for x in params)
    r_s = r_s + float(r_series_extra)
    s = i_o / a * np.exp((np.asarray(v, dtype=float) + i * r_s) / a) + 1.0 / r_sh
    d = -s / (1.0 + r_s * s)
    return float(d) if d.ndim == 0 else d


def open_circuit_voltage(params: DiodeParams):
    """Open-circuit voltage [V] (Lambert W form, vectorised; 0 in the dark)."""
    i_l, i_o, _, r_sh, a = (np.asarray(x, dtype=float) for x in params)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g_sh = 1.0 / r_sh
        g_pos = np.where(g_sh > 0, g_sh, 1.0)
        log_x = np.log(i_o / (a * g_pos)) + (i_l + i_o) / (a * g_pos)
        v = np.where(g_sh > 0, (i_l + i_o) / g_pos - a * _lambertw_log(log_x, _NP), a * np.log1p(i_l / i_o))
        f = single_diode_residual(0.0, v, i_l, i_o, 0.0, r_sh, a)
        v = v + f / (i_o / a * np.exp(v / a) + g_sh)  # one Newton step
    v = np.where(i_l > 0, v, 0.0)
    return float(v) if v.ndim == 0 else v


@dataclass(frozen=True)
class PVCharacteristic:
    """Characteristic points of an I-V curve [A, V, W]."""

    i_sc_A: float
    v_oc_V: float
    p_mp_W: float
    v_mp_V: float
    i_mp_A: float


def mpp_voltage(params: DiodeParams) -> float:
    """Maximum-power-point voltage [V] of scalar ``params`` (root of dP/dV, bracketed on [0, Voc])."""
    v_oc = open_circuit_voltage(params)
    if v_oc <= 0.0:
        return 0.0

    def dp_dv(v):
        return current(v, params) + v * current_derivative(v, params)

    return float(optimize.brentq(dp_dv, 0.0, v_oc, xtol=1e-13, rtol=4 * np.finfo(float).eps))


def characteristic_of(params: DiodeParams) -> PVCharacteristic:
    """Short-circuit, open-circuit and maximum-power points of scalar ``params``."""
    v_mp = mpp_voltage(params)
    i_mp = current(v_mp, params)
    return PVCharacteristic(float(current(0.0, params)), float(open_circuit_voltage(params)),
                            v_mp * i_mp, v_mp, i_mp)


def characteristic(module: PVModule, irradiance: float, temperature_C: float) -> PVCharacteristic:
    """Characteristic points of ``module`` at irradiance [W/m2] and cell temperature [degC].

    Examples
    --------
    >>> c = characteristic(load_pv_module("jkm275pp60_paper"), 1000.0, 25.0)
    >>> round(c.v_oc_V, 3), round(c.i_sc_A, 3)
    (38.7, 9.38)
    """
    check_args("characteristic", module=(module, PVModule), irradiance=(irradiance, REAL),
               temperature_C=(temperature_C, REAL))
    g = check_range("irradiance", irradiance, 0.0, G_MAX, "W/m2")
    if 0.0 < g < G_MIN_POSITIVE:
        raise ParameterError(f"irradiance = {g:g} W/m2 is out of range: allowed 0 (dark) or "
                             f"[{G_MIN_POSITIVE:g}, {G_MAX:g}] W/m2")
    t = check_range("temperature_C", temperature_C, T_MIN_C, T_MAX_C, "degC")
    return _characteristic(module, float(g), float(t))


@functools.lru_cache(maxsize=4096)
def _characteristic(module: PVModule, g: float, t: float) -> PVCharacteristic:
    # a pure function of its (hashable) inputs; a closed-loop case asks the same few points many
    # times (each a Newton solve of V_oc and a bracketed root of dP/dV: 3 ms)
    return characteristic_of(module.at(g, t))


@functools.lru_cache(maxsize=16)
def casadi_current_function(r_series_extra: float = 0.0) -> ca.Function:
    """CasADi function ``pv_current(v, i_l, i_o, r_s, r_sh, n_ns_vth) -> i`` [A].

    The same closed-form Lambert-W expression as :func:`current` (a fixed number of Fritsch
    iterations and one Newton step on :func:`single_diode_residual`), built in SX, so it can be
    called on SX, MX or numbers and differentiated; its derivative equals the implicit-function
    derivative of the residual.  ``r_s + r_series_extra`` must be > 0.

    Parameters
    ----------
    r_series_extra : float
        Resistance in series with the terminal [ohm], >= 0; ``v`` is the voltage behind it.
    """
    r_x = check_range("r_series_extra", r_series_extra, 0.0, None, "ohm")
    names = ["v", "i_l", "i_o", "r_s", "r_sh", "n_ns_vth"]
    s = [ca.SX.sym(n) for n in names]
    i = _current_expr(s[0], s[1], s[2], s[3] + r_x, s[4], s[5])
    return ca.Function("pv_current", s, [i], names, ["i"])


def casadi_desoto(module: PVModule, irradiance_sym, temperature_sym) -> DiodeParams:
    """The De Soto / CEC parameters of :meth:`PVModule.at` as casadi expressions.

    Parameters
    ----------
    module : PVModule
    irradiance_sym : casadi.SX or casadi.MX
        Effective irradiance [W/m2] (``r_sh`` is infinite at exactly 0).
    temperature_sym : casadi.SX or casadi.MX
        Cell temperature [degC].

    Returns
    -------
    DiodeParams
        Iterable as ``(i_l, i_o, r_s, r_sh, n_ns_vth)``.
    """
    return _desoto(module, irradiance_sym, temperature_sym)


class SingleDiodeFit(NamedTuple):
    """Reference parameters fitted to a datasheet [A, A, ohm, ohm, V]."""

    i_l_ref: float
    i_o_ref: float
    r_s: float
    r_sh_ref: float
    a_ref: float


def fit_single_diode(i_sc, v_oc, v_mp, i_mp, n_s, beta_oc, alpha_sc, t_ref_C=25.0, *,
                     eg_ref=1.121, deg_dt=-0.0002677, adjust=0.0) -> SingleDiodeFit:
    """Fit the De Soto reference parameters to datasheet values.

    Solves the five equations of De Soto et al. (2006), doi:10.1016/j.solener.2005.06.010:
    I(0) = I_sc, I(V_oc) = 0, I(V_mp) = I_mp, dP/dV = 0 at (V_mp, I_mp), and
    dV_oc/dT = beta_oc at T_ref, with V_oc(T) from the De Soto temperature model (central
    difference over +-1 K; pvlib's ``fit_desoto`` uses a forward 2 K step).  Unknowns are scaled
    (I_o, R_s, R_sh through their logarithms, so they stay positive) and solved by
    ``scipy.optimize.least_squares``.

    Parameters
    ----------
    i_sc, i_mp : float  [A];  v_oc, v_mp : float  [V]
    n_s : int, cells in series
    beta_oc : float [V/K] (< 0);  alpha_sc : float [A/K]
    t_ref_C : float [degC];  eg_ref : float [eV];  deg_dt : float [1/K]
    adjust : float [%], CEC Adjust applied to alpha_sc in the temperature model

    Returns
    -------
    SingleDiodeFit
        ``(i_l_ref, i_o_ref, r_s, r_sh_ref, a_ref)``.

    Raises
    ------
    SolverFailed
        If the equations are not solved to 1e-9 or the result is not physical.
    """
    i_sc = check_range("i_sc", i_sc, 0.0, 1e4, "A", low_inclusive=False)
    v_oc = check_range("v_oc", v_oc, 0.0, 1e4, "V", low_inclusive=False)
    i_mp = check_range("i_mp", i_mp, 0.0, i_sc, "A", low_inclusive=False, high_inclusive=False)
    v_mp = check_range("v_mp", v_mp, 0.0, v_oc, "V", low_inclusive=False, high_inclusive=False)
    beta_oc = check_range("beta_oc", beta_oc, -10.0, 0.0, "V/K", high_inclusive=False)
    args = (i_sc, v_oc, v_mp, i_mp, int(n_s), beta_oc, float(alpha_sc), float(t_ref_C),
            float(eg_ref), float(deg_dt), float(adjust))
    return _fit_cached(*args)


@functools.lru_cache(maxsize=64)
def _fit_cached(i_sc, v_oc, v_mp, i_mp, n_s, beta_oc, alpha_sc, t_ref_C, eg_ref, deg_dt, adjust):
    a_th = n_s * K_B_EV * (t_ref_C + 273.15)  # [V] n = 1

    def unpack(x):
        return x[0] * i_sc, math.exp(x[1]), math.exp(x[2]), math.exp(x[3]), x[4] * a_th

    def equations(x):
        i_l, i_o, r_s, r_sh, a = unpack(x)
        try:
            m = PVModule("fit", n_s, i_l, i_o, r_s, r_sh, a, alpha_sc, beta_oc, 0.0, adjust,
                         t_ref_C, 1000.0, eg_ref, deg_dt)
        except ParameterError:
            return np.full(5, 1e3)
        p = DiodeParams(i_l, i_o, r_s, r_sh, a)
        e = i_o / a * np.exp((v_mp + i_mp * r_s) / a) + 1.0 / r_sh
        voc_hi, voc_lo = open_circuit_voltage(_desoto(m, 1000.0, np.array([t_ref_C + 1.0, t_ref_C - 1.0])))
        return np.array([
            single_diode_residual(i_sc, 0.0, *p) / i_sc,
            single_diode_residual(0.0, v_oc, *p) / i_sc,
            single_diode_residual(i_mp, v_mp, *p) / i_sc,
            (i_mp - v_mp * e / (1.0 + r_s * e)) / i_mp,
            ((voc_hi - voc_lo) / 2.0 - beta_oc) / abs(beta_oc),
        ])

    best = None
    for n0 in (1.1, 1.3, 1.6):  # physical starts: ideality n0, I_o from Voc, R_s from the MPP
        a0 = n0 * a_th
        i_o0 = i_sc / math.expm1(v_oc / a0)
        r_s0 = (a0 * math.log1p((i_sc - i_mp) / i_o0) - v_mp) / i_mp
        r_s0 = min(max(r_s0, 1e-3 * v_oc / i_sc), 0.3 * v_oc / i_sc)
        x0 = np.array([1.0, math.log(i_o0), math.log(r_s0), math.log(20.0 * v_oc / i_sc), n0])
        sol = optimize.least_squares(equations, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                     max_nfev=4000)
        if best is None or sol.cost < best.cost:
            best = sol
        if np.max(np.abs(sol.fun)) < 1e-10:
            break
    fit = SingleDiodeFit(*(float(x) for x in unpack(best.x)))
    err = float(np.max(np.abs(best.fun)))
    if err > 1e-9:
        hint = (" (R_s -> 0 or R_sh -> inf: the datasheet values need a negative resistance)"
                if fit.r_s < 1e-6 * v_oc / i_sc or fit.r_sh_ref > 1e6 * v_oc / i_sc else "")
        raise SolverFailed(f"single-diode fit to (Isc={i_sc:g} A, Voc={v_oc:g} V, Vmp={v_mp:g} V, "
                           f"Imp={i_mp:g} A, beta_oc={beta_oc:g} V/K) did not converge: largest "
                           f"scaled residual {err:.3g}{hint}; last parameters {fit}")
    n = fit.a_ref / a_th
    if not (0.5 <= n <= 3.0 and fit.r_sh_ref < 1e7 and fit.i_l_ref >= i_sc):
        raise SolverFailed(f"single-diode fit gave non-physical values {fit} (ideality n = {n:.3g}, "
                           "allowed 0.5-3; R_sh < 1e7 ohm; I_L >= I_sc): check the datasheet values and units")
    return fit


_COMMON = {"n_s": "1", "alpha_sc": "A/K", "beta_oc": "V/K", "gamma_pmp": "1/K", "adjust": "1",
           "t_ref": "degC", "g_ref": "W/m2", "eg_ref": "eV", "deg_dt": "1/K",
           "i_sc_ref": "A", "v_oc_ref": "V", "v_mp_ref": "V", "i_mp_ref": "A"}
_DEFAULTS = {"adjust": 0.0, "t_ref": 25.0, "g_ref": 1000.0, "eg_ref": 1.121, "deg_dt": -0.0002677}
_NONE = float("nan")
_SCHEMA = {
    "datasheet": ({**_COMMON, "p_mp_ref": "W"}, {**_DEFAULTS, "p_mp_ref": _NONE}),
    "single_diode": ({**_COMMON, "i_l_ref": "A", "i_o_ref": "A", "r_s": "ohm", "r_sh_ref": "ohm",
                      "a_ref": "V"}, {**_DEFAULTS, "i_sc_ref": _NONE, "v_oc_ref": _NONE,
                                      "v_mp_ref": _NONE, "i_mp_ref": _NONE}),
}


def load_pv_module(name_or_path: str | Path) -> PVModule:
    """Load a PV module from ``models/pv_modules/<name>.toml`` (or a path to a TOML file).

    ``[meta]`` holds ``name``, ``description`` and ``kind``: ``"datasheet"`` (datasheet values and
    temperature coefficients; the five parameters are fitted by :func:`fit_single_diode`) or
    ``"single_diode"`` (the five parameters given).  ``[parameters]`` holds quantities
    ``{ value, unit, source }``; ``adjust`` is in %, ``t_ref`` in degC.

    Raises
    ------
    ModelFileError
        Unknown module, malformed file, unknown kind, unknown/missing keys or bad units.
    """
    path = find_model_file("pv_modules", str(name_or_path))
    data = read_toml(path)
    extra = sorted(set(data) - {"meta", "parameters"})
    if extra or "meta" not in data or "parameters" not in data:
        raise ModelFileError(f"{path}: needs tables [meta] and [parameters] only; unknown: {extra}")
    meta = data["meta"]
    bad_meta = sorted(set(meta) - {"name", "description", "kind"})
    if bad_meta:
        raise ModelFileError(f"{path} [meta]: unknown key(s) {', '.join(bad_meta)}; allowed: name, description, kind")
    kind = meta.get("kind")
    if kind not in _SCHEMA:
        raise ModelFileError(f"{path} [meta]: kind = {kind!r} is unknown; allowed: {', '.join(_SCHEMA)}")
    schema, optional = _SCHEMA[kind]
    q = {k: v.value for k, v in read_quantities(data["parameters"], schema, f"{path} [parameters]", optional).items()}
    if not float(q["n_s"]).is_integer():
        raise ModelFileError(f"{path}: n_s = {q['n_s']} must be a whole number of cells")
    ds = {k: (None if math.isnan(q[k]) else q[k]) for k in ("i_sc_ref", "v_oc_ref", "v_mp_ref", "i_mp_ref")}
    common = dict(n_s=int(q["n_s"]), alpha_sc=q["alpha_sc"], beta_oc=q["beta_oc"], gamma_pmp=q["gamma_pmp"],
                  adjust=q["adjust"] * 100.0, t_ref_C=q["t_ref"], g_ref=q["g_ref"], eg_ref=q["eg_ref"],
                  deg_dt=q["deg_dt"], **ds)
    name = str(meta.get("name", path.stem))
    try:
        if kind == "datasheet":
            if not math.isnan(q["p_mp_ref"]) and abs(ds["v_mp_ref"] * ds["i_mp_ref"] / q["p_mp_ref"] - 1) > 0.02:
                raise ModelFileError(f"{path}: p_mp_ref = {q['p_mp_ref']:g} W differs from v_mp_ref*i_mp_ref "
                                     f"= {ds['v_mp_ref'] * ds['i_mp_ref']:g} W by more than 2 %")
            fit = fit_single_diode(ds["i_sc_ref"], ds["v_oc_ref"], ds["v_mp_ref"], ds["i_mp_ref"], common["n_s"],
                                   q["beta_oc"], q["alpha_sc"], q["t_ref"], eg_ref=q["eg_ref"],
                                   deg_dt=q["deg_dt"], adjust=common["adjust"])
            return PVModule(name, i_l_ref=fit.i_l_ref, i_o_ref=fit.i_o_ref, r_s=fit.r_s,
                            r_sh_ref=fit.r_sh_ref, a_ref=fit.a_ref, **common)
        return PVModule(name, i_l_ref=q["i_l_ref"], i_o_ref=q["i_o_ref"], r_s=q["r_s"],
                        r_sh_ref=q["r_sh_ref"], a_ref=q["a_ref"], **common)
    except ParameterError as err:
        raise ModelFileError(f"{path}: {err}") from err
