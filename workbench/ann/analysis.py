"""Steady state and stability margins of the ANN controller over the operating envelope.

A static network ``d = f(v_ref, v_out, v_pv)`` has no integrator, so its closed loop settles where
the network's duty equals the plant's steady duty, not necessarily at ``v_out = v_ref``.  On the
averaged model that equilibrium solves the scalar equation

    g(d) = f(v_ref, v_out(d), v_pv(d)) - d = 0

with ``v_out(d), v_pv(d)`` the steady state at duty ``d`` on the stable branch (PV voltage right
of the maximum-power point, :func:`workbench.model.operating.steady_state_at_duty`).  A root where ``g``
falls through zero is a statically stable equilibrium; its ``v_ref - v_out`` is the steady-state
error the network leaves (:func:`ann_equilibrium`).  When ``g`` stays positive up to the maximum-
power duty, the network asks for more than the module delivers and the loop has no equilibrium on
the stable branch: the PV voltage collapses.

For margins the network is linearised there by its CasADi Jacobian: ``delta d = f_vout delta
v_out + f_vpv delta v_pv``, i.e. the controller channels of :mod:`workbench.tuning.margins`
``C_e = -f_vout`` (from ``e = v_ref - v_out``) and ``C_pv = f_vpv`` (static gains; plus the residual
integrator ``ki dt z/(z-1)`` of the improved variant), and the loop is closed with the averaged
plant linearised at the same equilibrium, broken at the duty input with the exact sampling, ZOH and
one-period delay (:func:`ann_margin_table`, the same table as the PID's).

A network with memory inputs (the duty of the previous update ``d_prev`` and the voltages then)
is a dynamic controller: at its equilibrium the memory holds the equilibrium itself
(``d_prev = d``, ``dv_out = dv_pv = 0``), and its linearisation
``delta d_k = J_vo delta v_k + J_vo' delta v_{k-1} + J_pv delta p_k + J_pv' delta p_{k-1} + J_d delta d_{k-1}``
gives ``C_e(z) = -(J_vo z + J_vo') / (z - J_d)``, ``C_pv(z) = (J_pv z + J_pv') / (z - J_d)`` at the
controller's update interval (``update_every`` switching periods, the plant sampled accordingly).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import control
import numpy as np
from scipy import optimize

from ..core.errors import InfeasibleOperatingPoint, ParameterError
from ..model.linear import linearise
from ..model.operating import max_output, operating_point, steady_state_at_duty
from ..model.plant import Plant
from ..tuning.margin_table import EnvelopePoint, MarginTable, margin_table
from .controller import AnnController
from .network import MEMORY_SIGNALS, AnnWeights, FastAnn, casadi_function

__all__ = ["envelope_axes", "AnnEquilibrium", "ann_equilibrium", "ann_sensitivities", "ann_loop_channels", "steady_signals",
           "ann_envelope", "ann_margin_table", "guard_margin_table"]


@dataclass(frozen=True)
class AnnEquilibrium:
    """Closed-loop steady state of the network on the averaged model at one operating point.

    Attributes
    ----------
    irradiance_W_m2, v_ref_V, load_ohm : float
        The operating point requested [W/m2, V, ohm].
    exists : bool
        Whether a statically stable equilibrium exists on the stable branch.
    duty : float
        Equilibrium duty [-] (NaN when none).
    v_out_V, v_pv_V : float
        Equilibrium output and PV voltages [V] (NaN when none).
    error_V : float
        Steady-state error ``v_ref - v_out`` [V] (NaN when none).
    reference_feasible : bool
        Whether the plant can reach ``v_ref`` at all (else the best the net can do is the maximum).
    v_out_max_V : float
        Highest output voltage the plant can hold here [V].
    note : str
        Why no equilibrium exists, if so.
    """

    irradiance_W_m2: float
    v_ref_V: float
    load_ohm: float
    exists: bool
    duty: float
    v_out_V: float
    v_pv_V: float
    error_V: float
    reference_feasible: bool
    v_out_max_V: float
    note: str = ""

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def steady_signals(net_or_signals, v_ref: float, v_out: float, v_pv: float, duty: float) -> list[float]:
    """The signal vector (order :attr:`FastAnn.signals`, or the names given) at a steady state:
    the measured voltages and, for a network with memory, ``d_prev = duty`` and the previous
    voltages equal to the present ones."""
    names = getattr(net_or_signals, "signals", net_or_signals)
    vals = {"v_ref": v_ref, "v_out": v_out, "v_pv": v_pv, "d_prev": duty, "v_out_prev": v_out, "v_pv_prev": v_pv}
    return [vals[s] for s in names]


# The plant's steady states do not depend on the controller: every equilibrium search of a design
# (the residual-PD rows, the integrator sweep, the memory study) scans the same duties at the same
# irradiance, temperature and load, so they are computed once per process (plants are frozen, hashable).
@functools.lru_cache(maxsize=1 << 16)
def _steady_outputs(plant: Plant, duty: float, irradiance: float, T: float, R: float) -> tuple[float, float]:
    _, v_pv, v_out = steady_state_at_duty(plant, duty, irradiance, T, R)
    return v_out, v_pv


@functools.lru_cache(maxsize=1 << 12)
def _max_output(plant: Plant, irradiance: float, T: float, R: float):
    return max_output(plant, irradiance, T, R)


@functools.lru_cache(maxsize=1 << 12)
def _operating_point(plant: Plant, irradiance: float, v_ref: float, T: float, R: float):
    return operating_point(plant, irradiance, v_ref, T, R)


def ann_equilibrium(plant: Plant, controller, irradiance: float, v_ref: float, *,
                    R_load: float | None = None, temperature_C: float | None = None,
                    n_scan: int = 40) -> AnnEquilibrium:
    """Where the network's closed loop settles on the averaged model (module docstring).

    Parameters
    ----------
    plant : Plant
    controller : AnnController or AnnWeights
        The network (weights: the paper's controller without integrator).  With a residual
        integrator (``ki > 0``) the loop settles on ``v_out = v_ref`` when the integrator's
        authority ``z_max`` covers the network's duty error there; otherwise the integrator sits
        at its limit ``+-z_max`` (power-limited references: ``+z_max``) and the equilibrium of
        ``f + z - d = 0`` is solved as without integrator.
    irradiance : float
        [W/m2], > 0.
    v_ref : float
        Output reference [V].
    R_load, temperature_C : float, optional
        Load [ohm] and cell temperature [degC]; default the plant's.
    n_scan : int
        Duty values scanned for sign changes of ``g`` before Brent's method refines one.
    """
    if not (irradiance > 0 and v_ref > 0):
        raise ParameterError(f"need irradiance > 0 W/m2 and v_ref > 0 V, got {irradiance}, {v_ref}")
    T = plant.load.temperature_C if temperature_C is None else float(temperature_C)
    R = plant.load.R_load if R_load is None else float(R_load)
    weights = controller.weights if isinstance(controller, AnnController) else controller
    net = FastAnn(weights)
    mx = _max_output(plant, float(irradiance), T, R)
    feasible_ref = mx.v_out_V >= v_ref
    base = dict(irradiance_W_m2=float(irradiance), v_ref_V=float(v_ref), load_ohm=R,
                reference_feasible=bool(feasible_ref), v_out_max_V=float(mx.v_out_V))
    z = 0.0
    if isinstance(controller, AnnController) and controller.ki > 0:
        op = _operating_point(plant, float(irradiance), float(v_ref), T, R)
        floor = _pv_floor(controller)
        if op.feasible and floor is not None and op.v_pv_V < floor[0]:
            return _held_equilibrium(plant, floor, irradiance, v_ref, T, R, base)
        if op.feasible:
            z = op.duty - net(*steady_signals(net, v_ref, op.v_out_V, op.v_pv_V, op.duty))
            if abs(z) <= controller.z_max:
                return AnnEquilibrium(exists=True, duty=op.duty, v_out_V=op.v_out_V, v_pv_V=op.v_pv_V,
                                      error_V=v_ref - op.v_out_V, note=f"integrator at {z:+.4f}", **base)
        z = math.copysign(controller.z_max, z if op.feasible else 1.0)
    d_lo = plant.converter.d_min
    d_hi = min(mx.duty, plant.converter.d_max)

    def state(d):
        return _steady_outputs(plant, float(d), float(irradiance), T, R)

    def g(d):
        v_out, v_pv = state(d)
        return min(max(net(*steady_signals(net, v_ref, v_out, v_pv, d)) + z, plant.converter.d_min),
                   plant.converter.d_max) - d

    ds = np.linspace(d_lo, d_hi * (1 - 1e-9), n_scan)
    gs = np.array([g(d) for d in ds])
    falls = np.flatnonzero((gs[:-1] > 0) & (gs[1:] <= 0))
    note = "" if z == 0.0 else f"integrator at its limit {z:+.4f}"
    if gs[0] <= 0:  # the net asks for less than d_min already: the modulator's limit holds it
        v_out, v_pv = state(d_lo)
        return AnnEquilibrium(exists=True, duty=d_lo, v_out_V=v_out, v_pv_V=v_pv, error_V=v_ref - v_out,
                              note=(note + "; " if note else "") + "duty at d_min", **base)
    floor = _pv_floor(controller)
    if falls.size == 0:
        if floor is not None:
            return _held_equilibrium(plant, floor, irradiance, v_ref, T, R, base)
        nan = math.nan
        return AnnEquilibrium(exists=False, duty=nan, v_out_V=nan, v_pv_V=nan, error_V=nan,
                              note="the network asks for more than the maximum-power duty: PV-voltage collapse",
                              **base)
    i = int(falls[0])
    d = optimize.brentq(g, ds[i], ds[i + 1], xtol=1e-13, rtol=1e-12)
    v_out, v_pv = state(d)
    if floor is not None and v_pv < floor[0]:
        return _held_equilibrium(plant, floor, irradiance, v_ref, T, R, base)
    return AnnEquilibrium(exists=True, duty=float(d), v_out_V=float(v_out), v_pv_V=float(v_pv),
                          error_V=float(v_ref - v_out), note=note, **base)


HELD = "held by"  # the note of an equilibrium a PV-voltage limit holds (its loop is analysed apart)


def _pv_floor(controller) -> tuple[float, str] | None:
    """The PV-voltage floor a controller's limits hold, and their name: the PV guard's
    ``v_pv_min`` or the maximum-power cap's set point (the higher when both are on)."""
    floors = []
    guard = getattr(controller, "guard", None)
    if guard is not None:
        floors.append((guard.v_pv_min_V, "the PV guard at v_pv_min"))
    st = getattr(controller, "startup", None)
    if st is not None and st.cap:
        floors.append((st.v_pv_set_V, "the maximum-power cap at its set point"))
    return max(floors) if floors else None


def _held_equilibrium(plant, floor, irradiance, v_ref, T, R, base) -> AnnEquilibrium:
    """The limit holds ``v_pv`` at its floor (its integrator settles there)."""
    from ..model.operating import steady_state_at_pv_voltage

    v, who = floor
    _, d, v_out, _ = steady_state_at_pv_voltage(plant, v, irradiance, T, R)
    return AnnEquilibrium(exists=True, duty=float(d), v_out_V=float(v_out), v_pv_V=float(v),
                          error_V=float(v_ref - v_out), note=f"{HELD} {who}", **base)


def ann_sensitivities(weights: AnnWeights) -> ca.Function:
    """CasADi Function ``J(signals) -> dd/dsignals``: the duty's gradient with respect to the signal
    vector of :class:`~workbench.ann.network.FastAnn` (``v_ref, v_out, v_pv`` [1/V], then any memory
    signals ``d_prev`` [-], ``v_out_prev, v_pv_prev`` [1/V])."""
    f = casadi_function(weights, signals=True)
    y = ca.SX.sym("y", f.size1_in(0))
    return ca.Function("ann_jac", [y], [ca.jacobian(f(y), y)], ["signals"], ["jacobian"])


def ann_loop_channels(jac: ca.Function, v_ref: float, v_out: float, v_pv: float, dt: float, *,
                      ki: float = 0.0, signals=("v_ref", "v_out", "v_pv"), duty: float = math.nan,
                      kp: float = 0.0, kd: float = 0.0, tf_s: float = 1e-4):
    """The linearised network as the two channels of :mod:`workbench.tuning.margins`.

    Parameters
    ----------
    jac : casadi.Function
        From :func:`ann_sensitivities`.
    v_ref, v_out, v_pv : float
        Equilibrium [V].
    dt : float
        Control update interval [s].
    ki : float
        Residual-integrator gain [1/(V s)].
    kp : float
        Residual proportional gain [1/V] (:class:`~workbench.ann.controller.AnnController`'s
        ``kp_residual``), added to ``C_e``.
    kd, tf_s : float
        Residual derivative gain [s/V] on the measured output and its filter time constant [s]
        (``kd_residual``, ``tf_residual_s``): ``C_e += kd (a/dt) (z-1)/(z-(1-a))``,
        ``a = dt/(tf_s+dt)``, the controller's discrete filter.
    signals : tuple of str
        The network's signal names (:attr:`FastAnn.signals`).
    duty : float
        Equilibrium duty [-] (the memory ``d_prev``; needed by networks with memory).

    Returns
    -------
    c_e, c_pv : control.TransferFunction
        Discrete (``dt`` [s]).  Static network: ``C_e = -J_vo (+ ki dt z/(z-1))``, ``C_pv = J_pv``
        [1/V]; with memory: ``C_e = (-(J_vo z + J_vo') + ki dt z^2/(z-1)) / (z - J_d)``,
        ``C_pv = (J_pv z + J_pv') / (z - J_d)``.
    """
    x = steady_signals(signals, v_ref, v_out, v_pv, duty)
    if not all(math.isfinite(v) for v in x):
        raise ParameterError(f"ann_loop_channels: non-finite signal values {dict(zip(signals, x))} (duty needed?)")
    J = dict(zip(signals, np.array(jac(x)).ravel()))
    integ = control.tf([ki * dt, 0.0], [1.0, -1.0], dt) if ki > 0 else None
    if kd > 0:
        a = dt / (tf_s + dt)
        deriv = control.tf([kd * a / dt, -kd * a / dt], [1.0, -(1.0 - a)], dt)
        integ = deriv if integ is None else integ + deriv
    if not any(s in MEMORY_SIGNALS for s in signals):
        c_e = control.tf([kp - J["v_out"]], [1.0], dt)
        return (c_e if integ is None else c_e + integ), control.tf([J["v_pv"]], [1.0], dt)
    jd, jvo_p, jpv_p = (float(J.get(s, 0.0)) for s in MEMORY_SIGNALS)
    memory = control.tf([1.0, 0.0], [1.0, -jd], dt)    # 1 / (1 - J_d z^-1)
    c_e = control.tf([kp - J["v_out"], -jvo_p], [1.0, 0.0], dt)
    if integ is not None:
        c_e = c_e + integ
    c_e = c_e * memory
    c_pv = control.tf([J["v_pv"], jpv_p], [1.0, -jd], dt)
    return c_e, c_pv


def envelope_axes(plant: Plant) -> tuple:
    """The default grid of :func:`ann_envelope`: irradiances [W/m2] (5), references [V] (4) and load
    factors [-] (min, 1, max) over the plant's envelope."""
    env = plant.load
    return (np.linspace(env.irradiance_min, env.irradiance_max, 5), np.linspace(env.v_ref_min, env.v_ref_max, 4),
            sorted({env.load_factor_min, 1.0, env.load_factor_max}))


def ann_envelope(plant: Plant, controller, irradiances=None, v_refs=None, load_factors=None,
                 *, progress=None) -> list[AnnEquilibrium]:
    """:func:`ann_equilibrium` over an irradiance x Vref x load grid (defaults as
    :func:`workbench.tuning.margins.envelope_grid`)."""
    env = plant.load
    G0, V0, F0 = envelope_axes(plant)
    G = G0 if irradiances is None else irradiances
    V = V0 if v_refs is None else v_refs
    F = F0 if load_factors is None else load_factors
    out = []
    for g in G:
        for v in V:
            for f in F:
                out.append(ann_equilibrium(plant, controller, float(g), float(v), R_load=env.R_load * float(f)))
                if progress:
                    progress(len(out), len(G) * len(V) * len(F))
    return out


def ann_margin_table(plant: Plant, controller: AnnController, equilibria) -> tuple[MarginTable, list]:
    """Margins of the linearised ANN loop at each equilibrium that exists.

    Parameters
    ----------
    plant : Plant
    controller : AnnController
        Its network and integrator gain ``ki`` are linearised.
    equilibria : sequence of AnnEquilibrium
        From :func:`ann_envelope` for the same controller (points without equilibrium are skipped
        and returned as the second element).

    Returns
    -------
    table : MarginTable
        Rows labelled by the requested (irradiance, v_ref, load); the plant and the network are
        linearised at the network's equilibrium (``v_out = v_ref - error``).
    skipped : list of AnnEquilibrium
        Points without an equilibrium, or held by the PV guard or the maximum-power cap (their
        loops are analysed by :func:`guard_margin_table` and
        :func:`workbench.tuning.charge.charge_margin_table`).
    """
    jac = ann_sensitivities(controller.weights)
    signals = controller.net.signals
    f_sw = plant.converter.f_sw
    every = int(getattr(controller, "update_every", 1))
    dt = every / f_sw
    points, chans, skipped = [], {}, []
    for eq in equilibria:
        if not eq.exists or eq.note.startswith(HELD):
            skipped.append(eq)
            continue
        try:
            lin = linearise(plant, eq.irradiance_W_m2, eq.v_out_V, R_load=eq.load_ohm)
        except InfeasibleOperatingPoint:
            skipped.append(eq)
            continue
        pt = EnvelopePoint(eq.irradiance_W_m2, eq.v_ref_V, eq.load_ohm / plant.load.R_load, eq.load_ohm, lin)
        points.append(pt)
        chans[id(pt)] = ann_loop_channels(jac, eq.v_ref_V, eq.v_out_V, eq.v_pv_V, dt, ki=controller.ki,
                                          signals=signals, duty=eq.duty,
                                          kp=getattr(controller, "kp_residual", 0.0),
                                          kd=getattr(controller, "kd_residual", 0.0),
                                          tf_s=getattr(controller, "tf_residual_s", 1e-4))
    if not points:
        raise ParameterError("the ANN has no closed-loop equilibrium at any point of the grid")
    table = margin_table(points, lambda pt: chans[id(pt)], f_sw_hz=f_sw, periods_per_sample=every)
    return table, skipped


def guard_margin_table(plant, guard, irradiances=None, load_factors=None) -> MarginTable:
    """Margins of the PV-guard loop where it takes over: at the maximum-power point of each
    irradiance and load (the power limit), ``C_e = 0``, ``C_pv = kp + ki dt z/(z-1)``.

    The plant is linearised just right of the maximum-power point (``v_ref`` = 99.5 % of the
    highest reachable output), where the guard settles when the reference is out of reach.
    """
    env = plant.load
    G = np.linspace(env.irradiance_min, env.irradiance_max, 5) if irradiances is None else irradiances
    F = sorted({env.load_factor_min, 1.0, env.load_factor_max}) if load_factors is None else load_factors
    f_sw = plant.converter.f_sw
    dt = 1.0 / f_sw
    z = control.tf([1.0, 0.0], [1.0], dt)
    c_pv = guard.kp + guard.ki * dt * z / (z - 1)
    pts = []
    for g in G:
        for f in F:
            R = env.R_load * float(f)
            mx = max_output(plant, float(g), env.temperature_C, R)
            v = 0.995 * mx.v_out_V
            pts.append(EnvelopePoint(float(g), v, float(f), R, linearise(plant, float(g), v, R_load=R)))
    return margin_table(pts, (control.tf([0.0], [1.0], dt), c_pv), f_sw_hz=f_sw)
