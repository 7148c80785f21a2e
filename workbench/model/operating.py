"""Steady operating points of the averaged plant, with an honest feasibility verdict.

For a fixed load the steady states form a one-parameter family that is best parametrised by the PV
voltage ``v_pv``: at each ``v_pv`` the module gives ``i_pv`` and the converter's averaged steady
state (duty and all states) follows by Newton's method.  The output voltage along this family rises
from 0 (at open circuit) to a maximum near the module's maximum power point and falls beyond it.
The *stable branch* is the part right of that maximum (PV voltage above it): there a higher duty
draws more current and the module voltage sags gracefully.

A reference above the maximum is *power-limited*: the module cannot feed ``v_ref**2 / R`` plus the
losses.  :func:`operating_point` then reports ``feasible = False`` with the highest reachable
output voltage and the duty that reaches it, instead of a silent wrong answer.

Along the family the duty rises as the PV voltage falls.  Every search keeps to the converter's
duty range ``[d_min, d_max]``: the highest reachable output (:func:`max_output`) is the highest
within it, so at very little light, where the family's maximum needs a duty below ``d_min`` (about
-0.29 at 1 W/m2 on the paper's converter), it is the steady state at ``d_min``, left of the
maximum, and no duty below ``d_min`` is ever reported.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy import optimize

from ..core.errors import SolverFailed
from ..core.validation import REAL, check_args, check_duty, check_positive, check_range
from .averaged import averaged_model
from .plant import Plant
from .pv import characteristic, current
from .topology import I_L1, I_L2, I_L3, N_STATES, ON, STATE_COLUMNS, STATE_NAMES, mode_functions

__all__ = ["OperatingPoint", "operating_point", "steady_state_at_pv_voltage", "steady_state_at_duty",
           "max_output", "MaxOutput", "ideal_gain", "ideal_duty", "conduction_margins"]


def ideal_gain(d):
    """Ideal voltage gain ``(1 + d) / (1 - d)**2`` of the converter [-]."""
    return (1.0 + d) / (1.0 - d) ** 2


def ideal_duty(gain: float) -> float:
    """Duty of the ideal gain ``gain`` (the inverse of :func:`ideal_gain`; 0 for ``gain <= 1``) [-]."""
    # (1+d) = g (1-d)^2  ->  g d^2 - (2g+1) d + (g-1) = 0, smaller root
    if gain <= 1.0:
        return 0.0
    return ((2 * gain + 1) - math.sqrt((2 * gain + 1) ** 2 - 4 * gain * (gain - 1))) / (2 * gain)


class _BufferedSolver:
    """A CasADi function evaluated through its buffer (:meth:`casadi.Function.buffer`): the inputs and
    outputs are numpy arrays bound once, so a call costs the evaluation and not the conversion of
    its arguments to ``DM`` and back (a third of the time of a steady state by the plain call; the
    same evaluation, so the same numbers).  One call at a time (a lock), the statistics of the last."""

    def __init__(self, fn: ca.Function):
        self.fn = fn  # the buffer evaluates it: kept alive with it
        self._buf, self._trigger = fn.buffer()
        self._args = [np.zeros(fn.nnz_in(k)) for k in range(fn.n_in())]
        self._res = [np.zeros(fn.nnz_out(k)) for k in range(fn.n_out())]
        for k, a in enumerate(self._args):
            self._buf.set_arg(k, memoryview(a))
        for k, r in enumerate(self._res):
            self._buf.set_res(k, memoryview(r))
        self._lock = threading.Lock()

    def __call__(self, *args) -> tuple[list[np.ndarray], dict]:
        """The outputs (fresh arrays) and the solver's statistics for the inputs ``args``."""
        with self._lock:
            for a, v in zip(self._args, args):
                a[:] = v
            self._trigger()
            return [r.copy() for r in self._res], self._buf.stats()


@functools.lru_cache(maxsize=32)
def _ss_solver(plant: Plant) -> _BufferedSolver:
    """The Newton root finder of the averaged steady state at a given PV voltage and current,
    through its buffer: ``rf(z0, (i_pv, v_pv, R)) -> ([z, v_out], stats)`` with ``z = (x, duty)``."""
    am = averaged_model(plant)
    # SX: scalar expression graphs, 1.7 times as fast per solve as MX through the buffer (37-44
    # against 63-73 us; the same roots, operating points within 3e-11 of MX's)
    z = ca.SX.sym("z", N_STATES + 1)  # states, duty
    prm = ca.SX.sym("p", 3)  # i_pv, v_pv, R
    x, d = z[:N_STATES], z[N_STATES]
    xdot, vout, vpv = am.f_conv(x, d, prm[0], prm[2])
    scale = ca.DM([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])  # derivatives are O(1e3..1e4)
    res = ca.vertcat(xdot * scale, vpv - prm[1])
    # the output voltage as an auxiliary output: evaluated at the solution within the same call
    g = ca.Function("ss_res", [z, prm], [res, vout])
    rf = ca.rootfinder("ss", "newton", g, {"abstol": SS_ABSTOL, "max_iter": 60, "error_on_fail": False,
                                               "show_eval_warnings": False})
    return _BufferedSolver(rf)


#: Residual tolerance of the steady-state Newton (scaled derivatives, V).
SS_ABSTOL = 1e-10


def _ideal_guess(v_pv: float, i_pv: float, R: float) -> np.ndarray:
    """Newton's start: the lossless converter at the module's power, :func:`ideal_duty` clamped to [0.05, 0.95]."""
    p = max(v_pv * i_pv, 1e-9)
    v_out = math.sqrt(p * R)
    d = ideal_duty(v_out / max(v_pv, 1e-9))
    d = min(max(d, 0.05), 0.95)
    i_loop = v_out / (R * (1 - d))
    return np.array([v_pv, i_pv, v_pv / (1 - d), i_loop, i_loop, v_out, d])


@functools.lru_cache(maxsize=4096)
def _pv_params(pv, irradiance: float, temperature_C: float):
    """``pv.at(G, T)`` for scalars (cached: the steady states of one operating point ask for it
    dozens of times)."""
    return pv.at(irradiance, temperature_C)


def steady_state_at_pv_voltage(plant: Plant, v_pv: float, irradiance: float,
                               temperature_C: float | None = None, R_load: float | None = None):
    """Averaged steady state with the PV terminal held at ``v_pv`` [V].

    Returns
    -------
    x : ndarray (6,)
        Steady states [V, A, V, A, A, V].
    duty : float
        Duty ratio [-].
    v_out : float
        Output voltage [V].
    i_pv : float
        PV current [A].

    Raises
    ------
    SolverFailed
        Newton did not converge (or converged to a duty outside (-5, 1)).
    """
    T = plant.load.temperature_C if temperature_C is None else temperature_C
    R = plant.load.R_load if R_load is None else R_load
    x, d, v_out, i_pv = _steady_state(plant, float(v_pv), float(irradiance), float(T), float(R))
    return x.copy(), d, v_out, i_pv


@functools.lru_cache(maxsize=1024)
def _steady_state(plant: Plant, v_pv: float, irradiance: float, T: float, R: float):
    """:func:`steady_state_at_pv_voltage` (cached, a pure function: the searches of an operating
    point come back to the points before them, a root search to its brackets and a maximum to its
    best point, a sixth of the calls)."""
    pvp = _pv_params(plant.pv, irradiance, T)
    rf = _ss_solver(plant)
    i_pv = float(current(v_pv, pvp))
    (z, vo), stats = rf(_ideal_guess(v_pv, i_pv, R), (i_pv, v_pv, R))
    if not stats["success"] or not np.all(np.isfinite(z)) or not (-5.0 < z[-1] < 1.0):
        raise SolverFailed(f"averaged steady state did not converge at v_pv = {v_pv:g} V, "
                           f"G = {irradiance:g} W/m2, R = {R:g} ohm")
    x, d = z[:N_STATES], float(z[N_STATES])
    x.setflags(write=False)  # shared by the cache's callers (each gets a copy)
    return x, d, float(vo[0]), i_pv


@dataclass(frozen=True)
class MaxOutput:
    """Highest output voltage reachable in steady state.

    Attributes
    ----------
    v_out_V : float
        Highest steady output voltage [V].
    duty : float
        Duty that reaches it [-].
    v_pv_V : float
        PV voltage there [V] (near the module's maximum power point).
    """

    v_out_V: float
    duty: float
    v_pv_V: float


@functools.lru_cache(maxsize=4096)
def max_output(plant: Plant, irradiance: float, temperature_C: float, R_load: float) -> MaxOutput:
    """Highest steady output voltage for an irradiance, temperature and load, within the
    converter's duty range ``[d_min, d_max]``.

    The family's maximum (near the maximum power point) when its duty lies in the range; the
    steady state at ``d_max`` on the stable branch when the maximum needs more; the steady state at
    ``d_min`` left of the maximum when it needs less (very little light), where every allowed duty
    lies left of it and the output falls as the duty rises.
    """
    peak = _peak_output(plant, irradiance, temperature_C, R_load)
    c = plant.converter
    if peak.v_out_V <= 0.0 or c.d_min <= peak.duty <= c.d_max:
        return peak
    if peak.duty > c.d_max:
        v_pv = _v_pv_at_duty(plant, c.d_max, irradiance, temperature_C, R_load, peak)
    else:
        v_pv = _v_pv_left_at_duty(plant, c.d_min, irradiance, temperature_C, R_load, peak)
    _x, d, v_out, _ = steady_state_at_pv_voltage(plant, v_pv, irradiance, temperature_C, R_load)
    return MaxOutput(v_out, min(max(d, c.d_min), c.d_max), float(v_pv))  # the limit, not its root's last ulps


@functools.lru_cache(maxsize=4096)
def _peak_output(plant: Plant, irradiance: float, temperature_C: float, R_load: float) -> MaxOutput:
    """The family's highest steady output voltage, whatever its duty: the top of the stable branch."""
    ch = characteristic(plant.pv, irradiance, temperature_C)
    if ch.p_mp_W <= 1e-6:
        return MaxOutput(0.0, 0.0, ch.v_oc_V)

    def neg_vout(v):
        return -steady_state_at_pv_voltage(plant, v, irradiance, temperature_C, R_load)[2]

    lo, hi = 0.5 * ch.v_mp_V, min(1.05 * ch.v_mp_V, 0.999 * ch.v_oc_V)
    res = optimize.minimize_scalar(neg_vout, bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-6})
    x, d, v_out, _ = steady_state_at_pv_voltage(plant, res.x, irradiance, temperature_C, R_load)
    return MaxOutput(v_out, d, float(res.x))


@functools.lru_cache(maxsize=4096)
def _v_pv_at_duty(plant, duty, G, T, R, mx) -> float:
    """PV voltage on the stable branch where the steady duty equals ``duty`` (cached: a pure function)."""
    ss = lambda v: steady_state_at_pv_voltage(plant, v, G, T, R)[1]  # noqa: E731
    if duty >= mx.duty:
        return mx.v_pv_V
    v_oc = characteristic(plant.pv, G, T).v_oc_V
    span = v_oc - mx.v_pv_V
    # back off from open circuit until the steady state exists below `duty`; by factors of 2, not
    # larger: with L2 != L3 the averaged model has no steady state at strongly negative duty, and
    # the band of PV voltage between that and duty 0 can be a few tens of mV wide (L1 = L2 = 1 mH,
    # L3 = 2 mH at 600 W/m2, 890 ohm: 12 mV), which steps of 4 jumped over
    for k in range(24):
        hi = v_oc - span * 1e-6 * 2.0 ** k
        try:
            if ss(hi) < duty:
                break
        except SolverFailed:
            continue
    else:
        raise SolverFailed(f"no stable-branch steady state with duty {duty:g} at G = {G:g} W/m2")
    return optimize.brentq(lambda v: ss(v) - duty, mx.v_pv_V, hi, xtol=1e-10)


@functools.lru_cache(maxsize=4096)
def _v_pv_left_at_duty(plant, duty, G, T, R, peak) -> float:
    """PV voltage left of the family's maximum where the steady duty equals ``duty`` (above the
    maximum's duty; the duty rises towards 1 as the PV voltage falls to 0)."""
    ss = lambda v: steady_state_at_pv_voltage(plant, v, G, T, R)[1]  # noqa: E731
    for k in range(1, 40):  # halve the PV voltage until the duty there exceeds `duty`
        lo = peak.v_pv_V * 0.5 ** k
        try:
            if ss(lo) > duty:
                break
        except SolverFailed:
            continue
    else:
        raise SolverFailed(f"no steady state with duty {duty:g} left of the maximum output at G = {G:g} W/m2")
    return optimize.brentq(lambda v: ss(v) - duty, lo, peak.v_pv_V, xtol=1e-10)


@dataclass(frozen=True)
class OperatingPoint:
    """A steady operating point of the averaged plant.

    Attributes
    ----------
    irradiance_W_m2, temperature_C, load_ohm, v_ref_V : float
        The request [W/m2, degC, ohm, V].
    feasible : bool
        Whether ``v_ref`` is reachable in steady state on the stable branch within the duty limits.
    reason : str or None
        Why not: ``"power_limit"`` (the module cannot supply the load at ``v_ref``),
        ``"duty_limit"`` (the duty needed lies outside ``[d_min, d_max]``) or ``"voltage_limit"``
        (reachable, but above the converter's ``v_out_max`` rating; the states are then those
        at ``v_ref``).
    duty : float
        Steady duty [-] (the one reaching ``v_out_max_V`` when power-limited).
    x : ndarray (6,)
        Steady states (named in :attr:`states`).
    v_out_V, v_pv_V, i_pv_A, p_pv_W, p_out_W : float
        Output and PV quantities at the point [V, V, A, W, W].
    v_out_max_V, duty_at_v_out_max, v_pv_at_v_out_max_V : float
        Highest reachable output voltage, its duty and PV voltage.
    """

    irradiance_W_m2: float
    temperature_C: float
    load_ohm: float
    v_ref_V: float
    feasible: bool
    reason: str | None
    duty: float
    x: np.ndarray = field(repr=False)
    v_out_V: float
    v_pv_V: float
    i_pv_A: float
    p_pv_W: float
    p_out_W: float
    v_out_max_V: float
    duty_at_v_out_max: float
    v_pv_at_v_out_max_V: float

    @property
    def states(self) -> dict[str, float]:
        """Steady states by name [V or A]."""
        return {n: float(v) for n, v in zip(STATE_NAMES, self.x)}

    @property
    def efficiency(self) -> float:
        """Output power over PV power [-]."""
        return self.p_out_W / self.p_pv_W if self.p_pv_W > 0 else float("nan")

    def to_dict(self) -> dict:
        """JSON-ready dict (SI units in the key names; the states as :data:`STATE_COLUMNS`)."""
        out = {
            "feasible": bool(self.feasible),
            "reason": self.reason,
            "irradiance_W_m2": self.irradiance_W_m2,
            "temperature_C": self.temperature_C,
            "load_ohm": self.load_ohm,
            "v_ref_V": self.v_ref_V,
            "duty": self.duty,
            "v_out_V": self.v_out_V,
            "v_pv_V": self.v_pv_V,
            "i_pv_A": self.i_pv_A,
            "p_pv_W": self.p_pv_W,
            "p_out_W": self.p_out_W,
            "efficiency": self.efficiency,
            "v_out_max_V": self.v_out_max_V,
            "duty_at_v_out_max": self.duty_at_v_out_max,
            "v_pv_at_v_out_max_V": self.v_pv_at_v_out_max_V,
        }
        out.update({c: float(v) for c, v in zip(STATE_COLUMNS, self.x)})
        return out


def _defaults(plant, temperature_C, R_load):
    T = plant.load.temperature_C if temperature_C is None else temperature_C
    R = plant.load.R_load if R_load is None else R_load
    check_range("temperature", T, -40.0, 100.0, "degC")
    check_positive("load", R, "ohm")
    return float(T), float(R)


def operating_point(plant: Plant, irradiance: float, v_ref: float,
                    temperature_C: float | None = None, R_load: float | None = None) -> OperatingPoint:
    """Solve duty and all states for an output reference on the stable branch.

    Parameters
    ----------
    plant : Plant
    irradiance : float
        Irradiance [W/m2], 0-1500.
    v_ref : float
        Output-voltage reference [V], > 0.
    temperature_C : float, optional
        Cell temperature [degC]; default the plant's.
    R_load : float, optional
        Load [ohm]; default the plant's.

    Returns
    -------
    OperatingPoint
        With ``feasible = False`` and the best reachable point when ``v_ref`` is out of reach.

    Examples
    --------
    >>> from workbench.model.plant import load_plant
    >>> op = operating_point(load_plant(), 1000.0, 250.0)
    >>> op.feasible, round(op.duty, 2), round(op.v_pv_V, 1), round(op.p_pv_W), round(op.p_out_W)
    (True, 0.53, 36.9, 145, 140)
    """
    check_args("operating_point", plant=(plant, Plant), irradiance=(irradiance, REAL), v_ref=(v_ref, REAL),
               temperature_C=(temperature_C, (REAL, None)), R_load=(R_load, (REAL, None)))
    check_range("irradiance", irradiance, 0.0, 1500.0, "W/m2")
    check_range("v_ref", v_ref, 0.0, None, "V", low_inclusive=False)
    T, R = _defaults(plant, temperature_C, R_load)
    return _operating_point(plant, float(irradiance), float(v_ref), float(T), float(R))


@functools.lru_cache(maxsize=4096)
def _operating_point(plant: Plant, G: float, v_ref: float, T: float, R: float) -> OperatingPoint:
    # a pure function of its (hashable) inputs, cached: a closed-loop case judges each segment at
    # its operating point, and a steady start and the settling bound ask for the same ones
    mx = _peak_output(plant, G, T, R)  # the top of the stable branch
    top = max_output(plant, G, T, R)  # the highest output within [d_min, d_max]
    d_min, d_max = plant.converter.d_min, plant.converter.d_max
    ss = lambda v: steady_state_at_pv_voltage(plant, v, G, T, R)  # noqa: E731
    reason = None
    if mx.v_out_V <= 0.0:  # no light: nothing to convert
        zero = np.zeros(N_STATES)
        zero.setflags(write=False)
        return OperatingPoint(G, T, R, float(v_ref), False, "power_limit", 0.0, zero, 0.0, 0.0, 0.0,
                              0.0, 0.0, 0.0, 0.0, 0.0)
    if mx.duty < d_min:
        # so little light that the stable branch needs duties below d_min: every allowed duty lies
        # left of the maximum, where the output falls as the duty rises, so no reference is held
        # there and the best is the highest output within the range, at d_min
        reason = "duty_limit"
        v_pv = top.v_pv_V
    elif mx.v_out_V < v_ref:
        reason = "power_limit"
        v_pv = mx.v_pv_V
    else:
        v_hi = _v_pv_at_duty(plant, d_min, G, T, R, mx)
        if ss(v_hi)[2] > v_ref:
            reason = "duty_limit"  # below what d_min gives
            v_pv = v_hi
        else:
            v_pv = optimize.brentq(lambda v: ss(v)[2] - v_ref, mx.v_pv_V, v_hi, xtol=1e-10, rtol=1e-12)
    if mx.duty >= d_min and (ss(v_pv)[1] > d_max or (reason == "power_limit" and mx.duty > d_max)):
        reason = "duty_limit"
        v_pv = _v_pv_at_duty(plant, d_max, G, T, R, mx)
    x, d, v_out, i_pv = ss(v_pv)
    if reason == "duty_limit":  # at a limit: the limit, not the last ulps of the root that found it
        d = min(max(d, d_min), d_max)
    if reason is None and v_ref > plant.converter.v_out_max:
        reason = "voltage_limit"  # reachable, but beyond the rating of the output stage
    if reason in (None, "voltage_limit"):
        v_best, d_best, vpv_best = top.v_out_V, top.duty, top.v_pv_V
    else:
        v_best, d_best, vpv_best = v_out, d, v_pv
    x = np.array(x, dtype=float)
    x.setflags(write=False)  # shared by every caller of the cache
    return OperatingPoint(
        irradiance_W_m2=G, temperature_C=T, load_ohm=R, v_ref_V=float(v_ref),
        feasible=reason is None, reason=reason, duty=float(d), x=x,
        v_out_V=float(v_out), v_pv_V=float(v_pv), i_pv_A=float(i_pv), p_pv_W=float(v_pv * i_pv),
        p_out_W=float(v_out ** 2 / R), v_out_max_V=float(v_best), duty_at_v_out_max=float(d_best),
        v_pv_at_v_out_max_V=float(vpv_best),
    )


def steady_state_at_duty(plant: Plant, duty: float, irradiance: float,
                         temperature_C: float | None = None, R_load: float | None = None):
    """Averaged steady state for a fixed duty, on the stable branch (PV right of the maximum); at so
    little light that the stable branch needs duties below ``d_min``, the steady state left of the
    maximum (the only one at an allowed duty).

    Returns
    -------
    x : ndarray (6,)
    v_pv : float
        PV voltage [V].
    v_out : float
        Output voltage [V].

    Raises
    ------
    InfeasibleOperatingPoint
        If ``duty`` exceeds the duty of the maximum output (no stable-branch steady state).
    """
    from ..core.errors import InfeasibleOperatingPoint

    check_duty("duty", duty)
    check_range("irradiance", irradiance, 0.0, 1500.0, "W/m2")
    T, R = _defaults(plant, temperature_C, R_load)
    G = float(irradiance)
    mx = _peak_output(plant, G, T, R)
    if duty > mx.duty and mx.duty >= plant.converter.d_min:
        raise InfeasibleOperatingPoint(
            f"duty = {duty:g} is beyond the stable branch at G = {G:g} W/m2, R = {R:g} ohm: "
            f"allowed [0, {mx.duty:.4f}] (maximum output {mx.v_out_V:.1f} V)")
    if duty > mx.duty:  # every allowed duty lies left of the maximum (little light): the state there
        v_pv = _v_pv_left_at_duty(plant, float(duty), G, T, R, mx)
    else:
        v_pv = _v_pv_at_duty(plant, duty, G, T, R, mx)
    x, _d, v_out, _ = steady_state_at_pv_voltage(plant, v_pv, G, T, R)
    return x, v_pv, v_out


def conduction_margins(plant: Plant, op: OperatingPoint) -> dict[str, float]:
    """How far an averaged steady state is from discontinuous conduction.

    The averaged model is the continuous-conduction (CCM) one.  A diode current's lowest value over
    a period is about its average less half its ripple, the ON slope times ``d T``; the margin is
    ``1 - ripple / (2 average)``: 1 without ripple, 0 at the CCM boundary, negative in DCM, where the
    averaged steady state is not the circuit's.  The paper's converter at 1000 W/m2, 250 V: 0.97
    for D1 / i_L1 and 0.81 for Do / the L2-L3 loop.  At 250 V with 2000 ohm the loop's margin is
    0.12 and the switched circuit stays in CCM (250.0 V); with 2500 ohm it is -0.10 and the circuit
    goes DCM at that duty (259.4 V).  With L1 = L2 = L3 = 300 uH at the nominal point it is -0.89
    (309 V).

    Returns
    -------
    dict
        ``{"d1": margin of i_L1, "do": margin of the L2/L3 loop current}`` [-]; NaN for a zero average.
    """
    c = plant.converter
    x = np.asarray(op.x, dtype=float)
    i_loop = (c.L2 * x[I_L2] + c.L3 * x[I_L3]) / (c.L2 + c.L3)
    xe = x.copy()
    xe[I_L2] = xe[I_L3] = i_loop
    xdot = np.array(mode_functions(c)[ON.name](xe, op.i_pv_A, op.load_ohm)[0], dtype=float).ravel()
    slope_loop = (c.L2 * xdot[I_L2] + c.L3 * xdot[I_L3]) / (c.L2 + c.L3)
    out = {}
    for key, avg, slope in (("d1", x[I_L1], xdot[I_L1]), ("do", i_loop, slope_loop)):
        ripple = abs(slope) * op.duty * c.t_sw
        out[key] = float(1.0 - ripple / (2.0 * avg)) if avg > 0.0 else float("nan")
    return out
