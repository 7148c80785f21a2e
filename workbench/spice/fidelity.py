"""Agreement of the switched model's device levels with ngspice on the matching netlist.

:func:`compare` runs one open-loop point on both: the switched simulation at a device level and
ngspice on the netlist of that level (``capacitive`` -> the plant's ``c_oss`` circuit with the
workbench's element models, ``full`` -> MUR840/IRFP264 device models, ``ideal`` -> the ideal
netlist, which carries the plant's ``c_oss`` as ngspice needs some switch capacitance).  Each runs
the same window from a periodic steady state and the averages are taken over its last 20 %.  The
efficiency is ``<v_out^2>/R / <v_pv i_pv>`` (ngspice: exact time averages of the products; the
switched model: products of the period averages, whose ripple terms are below 1e-4 here).

Two starts (``start``):

* ``"pss"`` (the default): each simulator from its *own* periodic steady state, the model's by
  shooting on the model and ngspice's by :func:`ngspice_periodic_steady_state` (quasi-Newton
  shooting on ngspice runs of 30 periods, Broyden-updated from the model's Jacobian).  This is the
  comparison of two steady states, which is what "the model agrees with ngspice" means.
* ``"model"``: both from the model's periodic steady state (ngspice's switch-node voltages at 0 V).
  Where the two circuits' steady states differ, ngspice then runs a transient for the whole
  window: at light load the capacitors C1 and Co (260 uF against a 2-4 kohm load) settle over
  hundreds of milliseconds and the L1-C1 pair rings at 180 Hz, so 4 ms averages of i_L1 and the
  efficiency measure that transient, not the circuit (:func:`power_budget` shows the watts going
  into C1 and Co).

:func:`power_budget` takes ngspice's per-device powers on the ``full`` netlist (MOSFET drain and
gate ports, gate resistors, diodes, each ESR and winding resistance, the netlist's DC-path
resistors, the energy stored in each capacitor and inductor over the window);
:func:`model_power_budget` the same items of the switched model.  :func:`linear_capacitance_netlist`
turns the ``full`` netlist's nonlinear device capacitances into the linear ones of the ``full``
level, to show how much of a difference is that nonlinearity.

Used by ``tests/test_devices_ngspice.py``, ``benchmarks/bench_devices.py`` and
``workbench/pipeline/steps/fidelity.py``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from ..core.errors import InfeasibleOperatingPoint, ParameterError, SolverFailed
from ..model.operating import steady_state_at_duty
from ..model.plant import Plant
from ..model.topology import STATE_NAMES
from ..sim.interface import ConstantDuty
from ..sim.switched import simulate
from .netlist import IRFP264_MODEL, MUR840_MODEL, R_FLOAT, R_GATE, netlist
from .ngspice import run_transient

__all__ = ["Agreement", "compare", "NETLIST_OF_LEVEL", "STARTS", "FIDELITY_POINTS", "model_start", "NgspiceSteadyState",
           "ngspice_periodic_steady_state", "PowerBudget", "power_budget", "model_power_budget",
           "linear_capacitance_netlist"]

#: Netlist device level that matches each level of the switched model.
NETLIST_OF_LEVEL = {"ideal": "ideal", "capacitive": "capacitive", "full": "full"}
#: Starting states of :func:`compare`.
STARTS = ("pss", "model")
#: The open-loop points the device levels are judged at against ngspice (``workbench/pipeline/steps/fidelity.py``
#: and ``tests/test_devices_ngspice.py``): irradiance [W/m2], duty [-], load [ohm], label; the
#: first is the nominal CCM point, the others are in DCM.
FIDELITY_POINTS = ((1000.0, 0.53, 445.0, "nominal, CCM"), (200.0, 0.30, 2000.0, "DCM (test point)"),
                   (1000.0, 0.30, 4450.0, "light-load DCM (test point)"), (600.0, 0.25, 3000.0, "light-load DCM (new)"))


#: The quantities :class:`Agreement` compares, with the unit suffix of their fields.
_COMPARED = {"v_out": "V", "v_pv": "V", "i_L1": "A", "v_C1": "V"}


@dataclass(frozen=True)
class Agreement:
    """One open-loop point on both simulators (averages over the last 20 % of the window).

    The point: ``irradiance_W_m2``, ``duty``, ``load_ohm`` and the window ``t_end_s``.  The
    averages ``v_out_*_V``, ``v_pv_*_V``, ``i_L1_*_A``, ``v_C1_*_V`` and the efficiencies ``eff_*``
    [-]: ``*_model_*`` from the switched simulation, ``*_ngspice_*`` from ngspice;
    ``wall_model_s`` and ``wall_ngspice_s`` their wall times [s] (ngspice's: the compared run only,
    ``wall_pss_s`` its steady-state search); ``start`` which states they started from
    (:data:`STARTS`), ``pss_iterations`` ngspice runs of that search (0 for ``start="model"``).
    """

    level: str
    irradiance_W_m2: float
    duty: float
    load_ohm: float
    t_end_s: float
    v_out_model_V: float
    v_out_ngspice_V: float
    v_pv_model_V: float
    v_pv_ngspice_V: float
    i_L1_model_A: float
    i_L1_ngspice_A: float
    eff_model: float
    eff_ngspice: float
    wall_model_s: float
    wall_ngspice_s: float
    start: str = "model"
    v_C1_model_V: float = float("nan")
    v_C1_ngspice_V: float = float("nan")
    pss_iterations: int = 0
    wall_pss_s: float = 0.0

    def rel(self, name: str) -> float:
        """Relative difference model/ngspice - 1 of ``v_out``, ``v_pv``, ``i_L1`` or ``v_C1``."""
        if name not in _COMPARED:
            raise ParameterError(f"name = {name!r} is not compared; allowed: {', '.join(_COMPARED)}")
        unit = _COMPARED[name]
        return getattr(self, f"{name}_model_{unit}") / getattr(self, f"{name}_ngspice_{unit}") - 1.0

    @property
    def eff_points(self) -> float:
        """Efficiency difference model - ngspice [percentage points]."""
        return 100.0 * (self.eff_model - self.eff_ngspice)

    def to_dict(self) -> dict:
        return dict(asdict(self), rel_v_out=self.rel("v_out"), rel_v_pv=self.rel("v_pv"), rel_i_L1=self.rel("i_L1"),
                    rel_v_C1=self.rel("v_C1"), eff_points=self.eff_points)


def model_start(plant: Plant, duty, g, R):
    """The level's periodic steady state (9 states), else the averaged ideal one, else discharged.

    ``duty`` [-], irradiance ``g`` [W/m2], load ``R`` [ohm].
    """
    from ..sim.device_switched import device_periodic_steady_state

    try:
        if plant.devices == "ideal":
            from ..sim.switched import periodic_steady_state

            return periodic_steady_state(plant, duty, g, R_load=R)
        return device_periodic_steady_state(plant, duty, g, R_load=R)
    except SolverFailed:
        try:
            return steady_state_at_duty(plant, duty, g, R_load=R)[0]
        except InfeasibleOperatingPoint:
            return np.zeros(6)


def _model_map(plant: Plant, duty, g, R, x, n):
    """The model's state (6,) after ``n`` periods from ``x`` (6 or 9 states)."""
    if plant.devices == "ideal":
        from ..sim.switched import period_map

        return period_map(plant, duty, g, np.asarray(x, float)[:6], R_load=R, n_periods=n)
    from ..sim.device_switched import device_period_map

    return device_period_map(plant, duty, g, x, R_load=R, n_periods=n)[:6]


@dataclass(frozen=True)
class NgspiceSteadyState:
    """ngspice's periodic steady state (:func:`ngspice_periodic_steady_state`).

    ``x`` (6,) the states of :data:`~workbench.model.topology.STATE_NAMES` at a period start;
    ``x_model`` the model's; ``drift`` (6,) what ``n_periods`` of ngspice from ``x`` still change;
    ``iterations`` ngspice runs; ``wall_s`` their total wall time [s].
    """

    x: np.ndarray
    x_model: np.ndarray
    drift: np.ndarray
    iterations: int
    wall_s: float
    n_periods: int


def _ngspice_states(plant, level, duty, g, R, x6, n, t_step_max, transform=None):
    T = plant.converter.t_sw
    text = netlist(plant, duty=duty, irradiance=g, R_load=R, t_end=n * T, x0=x6, devices=NETLIST_OF_LEVEL[level],
                   t_step_max=t_step_max)
    ng = run_transient(text if transform is None else transform(text))
    return np.array([np.interp(n * T, ng.t_s, ng[s]) for s in STATE_NAMES]), ng.wall_s


def ngspice_periodic_steady_state(plant: Plant, level: str, *, irradiance: float, duty: float, R_load: float,
                                  t_step_max: float | None = None, n_periods: int = 30, max_iter: int = 25,
                                  tol: float = 5e-5, transform=None) -> NgspiceSteadyState:
    """Periodic steady state of ngspice on the netlist of ``level`` (open loop, constant duty).

    Quasi-Newton shooting on ``G(x) = Phi(x) - x``, ``Phi`` the states after ``n_periods`` of ngspice
    from ``x`` (its switch nodes and gates from 0 V, as in :func:`compare`): started from the model's
    periodic steady state with the model's Jacobian of the same map (finite differences), updated by
    Broyden's rule from each ngspice run.  It stops when the step is below ``tol`` relative
    (voltages; currents relative to ``max(abs(i_L1), 0.05 A)``).  2-10 runs of 30 periods at the
    points of ``reports/fidelity.md`` (0.5-1 s each); the most at light load, where the map has a
    slow mode (0.996 per 30 periods at 4450 ohm: the step amplifies ngspice's own tolerance, reltol
    1e-3, about 200-fold).  ``transform``: a function of the netlist text applied before each run (for
    example :func:`linear_capacitance_netlist`).

    Raises
    ------
    SolverFailed
        If it has not converged within ``max_iter`` ngspice runs.
    """
    pl = plant.with_devices(level)
    T = pl.converter.t_sw
    t_step_max = T / 1000.0 if t_step_max is None else t_step_max
    xm = np.asarray(model_start(pl, duty, irradiance, R_load), dtype=float)
    base = _model_map(pl, duty, irradiance, R_load, xm, n_periods)
    J = np.empty((6, 6))
    for j in range(6):
        dx = 1e-4 * max(abs(xm[j]), 1.0) if j in (0, 2, 5) else 1e-4
        xp = xm.copy()
        xp[j] += dx
        J[:, j] = (_model_map(pl, duty, irradiance, R_load, xp, n_periods) - base) / dx
    B = J - np.eye(6)
    x = xm[:6].copy()
    i_scale = max(abs(x[1]), 0.05)
    scale = np.array([abs(x[0]), i_scale, abs(x[2]), i_scale, i_scale, abs(x[5])])
    F_prev = dx_prev = None
    wall = 0.0
    for it in range(1, max_iter + 1):
        px, w = _ngspice_states(pl, level, duty, irradiance, R_load, x, n_periods, t_step_max, transform)
        wall += w
        F = px - x
        if F_prev is not None:
            B = B + np.outer(F - F_prev - B @ dx_prev, dx_prev) / (dx_prev @ dx_prev)
        step = -np.linalg.solve(B, F)
        if np.all(np.abs(step) <= tol * scale):
            return NgspiceSteadyState(x + step, xm[:6].copy(), F, it, wall, n_periods)
        x = x + step
        F_prev, dx_prev = F, step
    raise SolverFailed(f"no ngspice periodic steady state within {max_iter} runs at G = {irradiance:g} W/m2, "
                       f"D = {duty:g}, R = {R_load:g} ohm (last step {np.round(step, 6)})")


def compare(plant: Plant, level: str, *, irradiance: float, duty: float, R_load: float, t_end: float,
            samples_per_period: int = 20, t_step_max: float | None = None, start: str = "pss",
            pss: NgspiceSteadyState | None = None, transform=None) -> Agreement:
    """Run one open-loop point on the switched model at ``level`` and on ngspice (see the module).

    ``t_step_max`` is ngspice's largest step [s] (default the netlist's ``T_sw / 200``; the
    steady-state search uses ``T_sw / 1000`` unless given).  In discontinuous conduction use
    ``T_sw / 1000`` or finer with ``start="model"``: with the default, ngspice's gear integration
    damps the ring of the switch capacitances with the inductors in the discontinuous intervals
    (about 90 kHz with 1 nF and 3 mH), which moves the energy taken at each turn-on.  ``pss``:
    ngspice's steady state if already found (:func:`ngspice_periodic_steady_state`); ``transform``
    a function of the netlist text applied before ngspice runs it (:func:`linear_capacitance_netlist`).
    """
    if start not in STARTS:
        raise ParameterError(f"start = {start!r} is unknown; allowed: {', '.join(STARTS)}")
    pl = plant.with_devices(level)
    x0 = np.asarray(model_start(pl, duty, irradiance, R_load), dtype=float)
    t = time.perf_counter()
    sw = simulate(pl, ConstantDuty(duty), t_end=t_end, irradiance=irradiance, load=R_load, x0=x0, duty0=duty,
                  samples_per_period=samples_per_period, record_raw=False)
    wall_sw = time.perf_counter() - t
    x_ng, iters, wall_pss = x0[:6], 0, 0.0
    if start == "pss":
        if pss is None:
            pss = ngspice_periodic_steady_state(pl, level, irradiance=irradiance, duty=duty, R_load=R_load,
                                                t_step_max=t_step_max, transform=transform)
        x_ng, iters, wall_pss = pss.x, pss.iterations, pss.wall_s
    text = netlist(pl, duty=duty, irradiance=irradiance, R_load=R_load, t_end=t_end, x0=x_ng,
                   devices=NETLIST_OF_LEVEL[level], t_step_max=t_step_max)
    ng = run_transient(text if transform is None else transform(text))
    n = len(sw.period.t_s)
    last = slice(n - n // 5, n)
    p = sw.period
    eff_sw = (p.v_out_V[last].mean() ** 2 / R_load) / np.mean(p.v_pv_V[last] * p.i_pv_A[last])
    fine = ng.resample(pl.converter.t_sw / 400)
    w = fine.window(0.2)
    v_out, v_pv = fine["v_out"][w], fine["v_pv"][w]
    i_pv = fine["i_L1"][w] + (v_pv - fine["v_Cin"][w]) / max(pl.converter.esr_Cin, 1e-6)
    eff_ng = (np.mean(v_out ** 2) / R_load) / np.mean(v_pv * i_pv)
    return Agreement(level, float(irradiance), float(duty), float(R_load), float(t_end),
                     float(p.v_out_V[last].mean()), ng.mean("v_out"), float(p.v_pv_V[last].mean()), ng.mean("v_pv"),
                     float(p.state("i_L1")[last].mean()), ng.mean("i_L1"), float(eff_sw), float(eff_ng),
                     wall_sw, float(ng.wall_s), start, float(p.state("v_C1")[last].mean()), ng.mean("v_C1"),
                     int(iters), float(wall_pss))


# ---------------------------------------------------------------------------------------------
# power budgets
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PowerBudget:
    """Period-averaged powers of one run [W] (over whole periods of its last 20 %).

    ``sources_W``: power put into the circuit (``pv``: the module's output; ngspice: ``driver1-3``,
    the gate drivers).  ``sinks_W``: where it goes (``load``, device losses, ``stored_*``: the rate
    of change of a capacitor's or inductor's energy over the window, zero in a periodic steady
    state).  ``residual_W`` = sum of sources - sum of sinks (numerical, and what a budget leaves
    out).  ``means``: averages ``v_out_V``, ``v_pv_V``, ``i_L1_A``, ``v_C1_V`` [V, A].
    """

    simulator: str
    sources_W: dict
    sinks_W: dict
    residual_W: float
    means: dict = field(default_factory=dict)

    @property
    def losses_W(self) -> float:
        """Sum of the sinks other than the load and the stored-energy terms [W]."""
        return sum(v for k, v in self.sinks_W.items() if k != "load" and not k.startswith("stored_"))

    @property
    def stored_W(self) -> float:
        """Sum of the stored-energy terms [W]."""
        return sum(v for k, v in self.sinks_W.items() if k.startswith("stored_"))

    @property
    def efficiency(self) -> float:
        """``load / pv``, what :func:`compare` reports as the efficiency."""
        return self.sinks_W["load"] / self.sources_W["pv"]

    def to_dict(self) -> dict:
        return dict(asdict(self), losses_W=self.losses_W, stored_W=self.stored_W, efficiency=self.efficiency)


_BUDGET_SAVE = ("v(p)", "v(s)", "v(c)", "v(a)", "v(r)", "v(o)", "v(xcin)", "v(xc1)", "v(xco)", "v(xl1)", "v(xl2)",
                "v(xl3)", "i(L1)", "i(L2)", "i(L3)", "v(g1)", "v(g2)", "v(g3)", "v(g1d)", "v(g2d)", "v(g3d)",
                "i(VSM1)", "i(VSM2)", "i(VSM3)", "i(VSD1)", "i(VSDO)")


def power_budget(plant: Plant, *, irradiance: float, duty: float, R_load: float, x0, t_end: float = 0.002,
                 t_step_max: float | None = None) -> PowerBudget:
    """Per-device power budget of ngspice on the ``full`` netlist from the states ``x0`` (6,).

    Instantaneous powers on ngspice's own time points, integrated (trapezoid) over the whole
    periods of the last 20 % of ``t_end``: each MOSFET's drain port ``v_DS i_D`` and gate port
    ``v_GS i_G`` (their sum is what the device dissipates, its internal gate resistance included),
    each external gate resistor, each diode ``v_AK i_A``, each ESR and winding resistance, the
    netlist's DC-path resistors (``R_FLOAT`` from five nodes to ground, not in the switched model),
    the load, the module's output and the gate drivers'; and the change of the energy stored in
    Cin, C1, Co, L1, L2, L3 between the window's ends.  ``t_step_max`` defaults to ``T_sw / 1000``.
    """
    pl = plant.with_devices("full")
    c = pl.converter
    T = c.t_sw
    text = netlist(pl, duty=duty, irradiance=irradiance, R_load=R_load, t_end=t_end, x0=np.asarray(x0, float)[:6],
                   devices="full", t_step_max=T / 1000.0 if t_step_max is None else t_step_max, save=_BUDGET_SAVE,
                   sense=True)
    ng = run_transient(text, vectors={s.replace("(", "_").replace(")", ""): s for s in _BUDGET_SAVE})
    t = ng.t_s
    n_per = int(round(t_end / T))
    k0 = n_per - max(1, int(round(0.2 * n_per)))
    ta, tb = k0 * T, n_per * T
    sel = t >= ta - 1e-15
    span = t[sel][-1] - t[sel][0]

    def V(n):
        return ng["v_" + n]

    def avg(y):
        return float(np.trapezoid(y[sel], t[sel]) / span)

    def at(y, tq):
        return float(np.interp(tq, t, y))

    vp, vs, vc, va, vr, vo = V("p"), V("s"), V("c"), V("a"), V("r"), V("o")
    i1, i2, i3 = ng["i_L1"], ng["i_L2"], ng["i_L3"]
    i_cin = (vp - V("xcin")) / c.esr_Cin
    sources = {"pv": avg(vp * (i1 + i_cin))}
    sinks = {"load": avg((vo - vr) ** 2 / R_load)}
    for k, (drain, src) in enumerate(((vs, 0.0), (va, 0.0), (vc, vr)), 1):
        vg, vgd = V(f"g{k}"), V(f"g{k}d")
        ig = (vgd - vg) / R_GATE
        sources[f"driver{k}"] = avg((vgd - src) * ig)
        sinks[f"S{k}_drain"] = avg((drain - src) * ng[f"i_VSM{k}"])
        sinks[f"S{k}_gate"] = avg((vg - src) * ig)
        sinks[f"R_gate{k}"] = avg(ig ** 2 * R_GATE)
    sinks["D1"] = avg((vs - vc) * ng["i_VSD1"])
    sinks["Do"] = avg((va - vo) * ng["i_VSDO"])
    sinks["esr_Cin"] = avg(i_cin ** 2 * c.esr_Cin)
    sinks["esr_C1"] = avg((vc - V("xc1")) ** 2 / c.esr_C1)
    sinks["esr_Co"] = avg((vo - V("xco")) ** 2 / c.esr_Co)
    sinks["r_L1"] = avg((V("xl1") - vs) ** 2 / c.r_L1)
    sinks["r_L2"] = avg((V("xl2") - va) ** 2 / c.r_L2)
    sinks["r_L3"] = avg(V("xl3") ** 2 / c.r_L3)
    sinks["R_float"] = avg((vs ** 2 + vc ** 2 + va ** 2 + vr ** 2 + vo ** 2) / R_FLOAT)
    dt = tb - ta
    for name, C, y in (("Cin", c.Cin, V("xcin")), ("C1", c.C1, V("xc1")), ("Co", c.Co, V("xco") - vr),
                       ("L1", c.L1, i1), ("L2", c.L2, i2), ("L3", c.L3, i3)):
        sinks[f"stored_{name}"] = 0.5 * C * (at(y, tb) ** 2 - at(y, ta) ** 2) / dt
    means = {"v_out_V": avg(vo - vr), "v_pv_V": avg(vp), "i_L1_A": avg(i1), "v_C1_V": avg(V("xc1"))}
    return PowerBudget("ngspice", sources, sinks, sum(sources.values()) - sum(sinks.values()), means)


def _branch_function(conv, dev, R):
    from ..model.device_topology import N_DEVICE_STATES, device_mode_equations, mode_flags, n_elements

    x = ca.SX.sym("x", N_DEVICE_STATES)
    u = ca.SX.sym("u")
    funs = {}
    for k in range(2 ** (n_elements(dev) + 1)):
        gate, flags = mode_flags(k, n_elements(dev))
        e = device_mode_equations(x, u, R, conv, dev, gate, flags)
        funs[k] = ca.Function("b", [x, u], [ca.vertcat(e.branches, e.i_d1, e.i_do, e.v_out, e.v_pv)])
    return funs


def model_power_budget(plant: Plant, *, irradiance: float, duty: float, R_load: float, n_periods: int = 5,
                       samples_per_period: int = 1000) -> PowerBudget:
    """The switched model's power budget at a device level (``capacitive`` or ``full``) in its periodic
    steady state, with the items of :func:`power_budget` where the model has them.

    From the raw samples of ``n_periods`` (``samples_per_period`` sub-steps, plus every edge and
    event) and the branch quantities of :func:`workbench.model.device_topology.device_mode_equations`,
    trapezoid over each interval in the mode it was simulated in.  Two items are not resolved by
    samples and are taken at each channel turn-on instead: the energy of the switch-node
    capacitances the channel dumps within picoseconds (``S*_cap_dump``, ``c V^2/2`` per node with
    the junction capacitances the level adds there), and the edge energies the kernel takes from C1
    and Co (``edges``: e_on, e_off, q_rr and the output-capacitance correction to ``E_oss(V)``).
    The channel conduction counts only samples with the node within 2 V of its source (after the
    dump).
    """
    from ..model.device_topology import BRANCH_NAMES
    from ..sim.device_switched import device_periodic_steady_state

    if plant.devices == "ideal":
        raise ParameterError("model_power_budget needs a device level (capacitive or full)")
    c, dev = plant.converter, plant.device_model()
    T = c.t_sw
    x0 = device_periodic_steady_state(plant, duty, irradiance, R_load=R_load)
    sw = simulate(plant, ConstantDuty(duty), t_end=n_periods * T, irradiance=irradiance, load=R_load, x0=x0,
                  duty0=duty, samples_per_period=samples_per_period)
    t, X, u, mode = sw.t_s, sw.x_devices, sw.i_pv_A, sw.mode.astype(np.int64) & 0xFF
    funs = _branch_function(c, dev, float(R_load))
    nb = len(BRANCH_NAMES)
    ends = [np.empty((len(t) - 1, nb + 4)) for _ in range(2)]
    for m in np.unique(mode[:-1]):
        k = np.flatnonzero(mode[:-1] == m)
        f = funs[int(m)].map(len(k))
        ends[0][k] = np.array(f(X[k].T, u[k][None, :])).T
        ends[1][k] = np.array(f(X[k + 1].T, u[k + 1][None, :])).T
    dt = np.diff(t)
    span = t[-1] - t[0]
    col = {n: j for j, n in enumerate(BRANCH_NAMES + ("i_d1", "i_do", "v_out", "v_pv"))}

    def avg(fn):
        return float(np.sum(0.5 * (fn(ends[0], X[:-1], u[:-1]) + fn(ends[1], X[1:], u[1:])) * dt) / span)

    sinks = {"load": avg(lambda e, x, i: e[:, col["v_out"]] ** 2 / R_load)}
    sources = {"pv": avg(lambda e, x, i: e[:, col["v_pv"]] * i)}
    def diode(name, v0, r):
        return lambda e, x, i: e[:, col[name]] * (v0 + r * e[:, col[name]])

    for k in range(3):
        def ch(e, x, i, k=k):
            return np.where(np.abs(x[:, 6 + k]) < 2.0, c.r_ds_on * e[:, col[f"i_ch{k + 1}"]] ** 2, 0.0)
        sinks[f"S{k + 1}_channel"] = avg(ch)
        sinks[f"S{k + 1}_body"] = avg(diode(f"i_b{k + 1}", dev.body_v_f, dev.body_r_d))
    # the diodes: v_D i_D, plus the reverse current while they block with the gate on, which the
    # level draws from C1 (D1: i_r v_C1) and from C1 and Co (Do: i_r (v_C1 + v_Co))
    i_r = dev.rect_i_r
    g_on_ = (mode[:-1] & 1).astype(float)
    sinks["D1"] = avg(lambda e, x, i: e[:, col["i_d1"]] * (x[:, 6] - e[:, col["v_c"]])
                      + i_r * g_on_ * x[:, 2])
    sinks["Do"] = avg(lambda e, x, i: e[:, col["i_do"]] * (x[:, 7] + x[:, 8] - e[:, col["v_c"]] - e[:, col["v_out"]])
                      + i_r * g_on_ * (x[:, 2] + x[:, 5]))
    sinks["bypass"] = avg(diode("i_bp", dev.bypass_v_f, dev.bypass_r_d))
    for name, r in (("esr_Cin", c.esr_Cin), ("esr_C1", c.esr_C1), ("esr_Co", c.esr_Co)):
        sinks[name] = avg(lambda e, x, i, r=r, j=col["i_" + name[4:].lower()]: r * e[:, j] ** 2)
    for name, r, s_ in (("r_L1", c.r_L1, 1), ("r_L2", c.r_L2, 3), ("r_L3", c.r_L3, 4)):
        sinks[name] = avg(lambda e, x, i, r=r, s_=s_: r * x[:, s_] ** 2)
    # the channel turn-ons: samples where the gate bit goes 0 -> 1 hold the voltages just before
    on = np.flatnonzero(((mode[1:] & 1) == 1) & ((mode[:-1] & 1) == 0)) + 1
    cj = dev.c_j_Do
    xs = X[on]
    sinks["S1_cap_dump"] = float(np.sum(0.5 * (dev.c_oss_S1 + dev.c_j_D1) * xs[:, 6] ** 2) / span)
    Cm = np.array([[dev.c_oss_S2 + cj, cj], [cj, dev.c_oss_S3 + cj]])
    sinks["S2S3_cap_dump"] = float(np.sum(0.5 * np.einsum("ni,ij,nj->n", xs[:, 7:9], Cm, xs[:, 7:9])) / span)
    sinks["edges"] = float(np.sum(sw.edge_energy_J) / (len(sw.edge_energy_J) * T))
    for name, C, s in (("Cin", c.Cin, 0), ("C1", c.C1, 2), ("Co", c.Co, 5), ("L1", c.L1, 1), ("L2", c.L2, 3),
                       ("L3", c.L3, 4)):
        sinks[f"stored_{name}"] = 0.5 * C * (X[-1, s] ** 2 - X[0, s] ** 2) / span
    p = sw.period
    means = {"v_out_V": float(p.v_out_V.mean()), "v_pv_V": float(p.v_pv_V.mean()),
             "i_L1_A": float(p.state("i_L1").mean()), "v_C1_V": float(p.state("v_C1").mean())}
    return PowerBudget(f"model ({plant.devices})", sources, sinks, sum(sources.values()) - sum(sinks.values()), means)


def linear_capacitance_netlist(text: str, plant: Plant) -> str:
    """The ``full`` netlist ``text`` with its device capacitances made linear: each MOSFET's the
    ``c_oss_S*`` of the plant's ``full`` level (a constant drain-source junction, ``m = 0``, and a
    constant 60 pF gate-drain capacitance within it), each diode's junction its ``c_j_*``; the
    I-V curves, gate drive and recovery stay the device models'.  ngspice on it against ngspice on
    ``text`` isolates what the capacitances' voltage dependence does."""
    dev = plant.with_devices("full").device_model()
    cgd = 60e-12
    if IRFP264_MODEL not in text or MUR840_MODEL not in text:
        raise ParameterError("linear_capacitance_netlist needs a netlist of the full device level")
    for piece in (".model IRFP264 ", "Cgdmax=2.4n Cgdmin=60p", "Cjo=3.8n Vj=0.8 m=0.5"):
        if piece not in IRFP264_MODEL:
            raise ParameterError(f"the IRFP264 model has no {piece!r} any more; update linear_capacitance_netlist")
    if "CJO=330p VJ=0.75 M=0.333" not in MUR840_MODEL:
        raise ParameterError("the MUR840 model's junction has changed; update linear_capacitance_netlist")
    mos = [IRFP264_MODEL.replace(".model IRFP264 ", f".model IRFP264L{k} ")
           .replace("Cgdmax=2.4n Cgdmin=60p", f"Cgdmax={cgd:.6g} Cgdmin={cgd * 0.999:.6g}")
           .replace("Cjo=3.8n Vj=0.8 m=0.5", f"Cjo={c - cgd:.6g} Vj=0.8 m=0")
           for k, c in ((1, dev.c_oss_S1), (2, dev.c_oss_S2), (3, dev.c_oss_S3))]
    dio = [MUR840_MODEL.replace(".model MUR840 ", f".model MUR840{n} ").replace(
        "CJO=330p VJ=0.75 M=0.333", f"CJO={cj:.6g} VJ=0.75 M=0") for n, cj in (("D1", dev.c_j_D1), ("DO", dev.c_j_Do))]
    out = text.replace(IRFP264_MODEL, "\n".join(mos)).replace(MUR840_MODEL, "\n".join(dio))
    for old, new in (("M1 s g1 0 IRFP264", "M1 s g1 0 IRFP264L1"), ("M2 a g2 0 IRFP264", "M2 a g2 0 IRFP264L2"),
                     ("M3 c g3 r IRFP264", "M3 c g3 r IRFP264L3"), ("D1 s c MUR840", "D1 s c MUR840D1"),
                     ("DO a o MUR840", "DO a o MUR840DO")):
        if old not in out:
            raise ParameterError(f"linear_capacitance_netlist: line {old!r} not in the netlist (sense = True?)")
        out = out.replace(old, new)
    return out
