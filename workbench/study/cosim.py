"""Closed-loop co-simulation on ngspice: the workbench's controllers driving the SPICE circuit.

The circuit is the netlist of :func:`workbench.spice.netlist.netlist` (either device level) with its
gate written as an ``external`` source.  ngspice's shared library runs the transient in this
process (:mod:`workbench.spice.libngspice`) and asks Python for the gate voltage at every time point; the
driver here

* puts breakpoints at the gate edges (``ngSpice_SetBkpt``), so ngspice steps onto every edge as it
  does for a PULSE source, and at every period start ``t_k - t_e/2`` (the start of the rising
  edge, t_e = 10 ns: the instant "just before the gate edge" that the switched simulator samples);
* at the accepted time point of each period start reads the measurement (v_out = v(o,r), v_pv =
  v(p), inductor currents, capacitor voltages, i_pv by KCL at node p), calls the *same*
  controller object the switched simulator uses (``reset`` at the first sample, then ``step``),
  saturates the duty to ``[d_min, d_max]`` and applies it from the next period (delay 1, as
  :func:`workbench.sim.switched.simulate` does by default);
* drives irradiance and load as per-period staircases, the values the switched simulator holds
  over each period (``Profile.at(t_k)``), through PWL sources of the photocurrent, the module's
  shunt conductance and the load conductance (exact at every instant, free at run time).

Per-period averages are integrals of ngspice's piecewise-linear waveform over ``[kT, (k+1)T]``,
so the result has the :class:`~workbench.sim.switched.PeriodAverages` interface that
:func:`workbench.study.verify.judge_segments` and :meth:`workbench.study.verify.Verification.write` use.

Limits of libngspice (ngspice 39, Debian) the driver keeps clear of: ``V... dc 0 external``
crashes it before the first callback (the cause of the crash noted in docs/design.md,
"Co-simulation"; ``V... external`` works); callbacks from the background thread (``bg_run``) cost
about 20 us each against 1 us in the calling thread.

Measured here (``benchmarks/bench_cosim.py``, CPU time on a shared 2-core machine): a constant
duty through the external gate reproduces the batch run with the PULSE gate to 3e-10; the
co-simulation costs 1.5-1.6x the CPU time of ``ngspice -b`` on the same window (1.2x of that is
libngspice in-process with a Python callback per point), about 100 s per simulated second at the
ideal level and 150 s at the device level.  Against :func:`workbench.sim.switched.simulate` with the
harness PI on the whole of scenario paper-b (1.8 s, start-up from discharged capacitors, ideal
level with c_oss = 10 pF): per-period v_out within 0.025 V (1.2e-4 relative), duty within 2.4e-5,
rise and settling times within 20 us.

Examples
--------
The first 50 ms of a start-up under the harness PI.  It needs ``libngspice`` and takes several
seconds, so it is not run as a doctest; on a 2-core machine it takes about 6.5 s for 1500
periods and ends with ``res.period.v_out_V[-1]`` at 144.0 V (:func:`workbench.sim.switched.simulate` gives the
same to 1e-4 V) and ``res.speed`` at 0.009 simulated seconds per second:

.. code-block:: python

    from workbench.controllers.pi import simple_pi
    from workbench.model.plant import load_plant
    from workbench.study.cosim import cosimulate

    plant = load_plant().with_converter(c_oss=10e-12)
    res = cosimulate(plant, simple_pi(plant), t_end=0.05, irradiance=1000.0, v_ref=250.0)
    res.period.v_out_V[-1], res.speed
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import ParameterError, SimulationDiverged
from ..core.validation import check_positive
from ..model.plant import Plant
from ..model.topology import N_STATES, STATE_NAMES
from ..sim.interface import Controller, Measurement
from ..sim.run_inputs import check_controller, check_run_inputs
from ..sim.switched import PeriodAverages, periodic_steady_state
from ..spice.libngspice import Client, shared
from ..spice.netlist import GATE_EDGE_S, GATE_HIGH_V, R_MIN, netlist
from ..spice.ngspice import TransientResult
from .scenarios import Scenario, load_scenario, scenario_start

__all__ = ["CosimResult", "cosimulate", "cosim_scenario", "SAVE_VECTORS", "truncate_scenario"]

#: What the co-simulation netlist saves (ngspice stores every accepted point of these).
SAVE_VECTORS = ("v(p)", "v(o)", "v(r)", "v(xcin)", "v(xc1)", "v(xco)", "i(L1)", "i(L2)", "i(L3)")
_PLOT_NAMES = ("p", "o", "r", "xcin", "xc1", "xco", "l1#branch", "l2#branch", "l3#branch")
_SAMPLE_TOL = 1e-3 * GATE_EDGE_S  # an accepted point this close to a period start is its sample [s]


@dataclass(frozen=True, eq=False)
class CosimResult:
    """Result of :func:`cosimulate`: per-period data like :class:`~workbench.sim.switched.SwitchedResult`.

    Attributes
    ----------
    period : PeriodAverages
        Averages over each period (integrals of ngspice's waveforms) and the sampled values at
        each period start (``x_start``, ``v_out_start_V``, ...: what the controller saw).
    t_sw_s : float
        Switching period [s].
    t_end_s : float
        End of the last period [s].
    devices : str
        Device level of the netlist (``"ideal"`` or ``"spice"``).
    wall_s : float
        Wall time of the ngspice run, callbacks included [s].
    cpu_s : float
        CPU time of this process during the run [s] (less sensitive than ``wall_s`` to a loaded
        machine).
    n_points : int
        Accepted time points of the transient.
    late_samples : int
        Period starts that ngspice stepped over instead of onto (the first later point was used);
        0 unless a breakpoint was refused.
    netlist : str
        The netlist that ran.
    x_end : ndarray (6,)
        State at ``t_end_s``.
    waveforms : TransientResult or None
        The raw waveforms (``v_out``, ``v_pv``, states, ``i_pv``) when ``keep_waveforms`` was set.
    """

    period: PeriodAverages
    t_sw_s: float
    t_end_s: float
    devices: str
    wall_s: float
    cpu_s: float
    n_points: int
    late_samples: int
    netlist: str = field(repr=False)
    x_end: np.ndarray = field(repr=False)
    waveforms: TransientResult | None = field(default=None, repr=False)
    state_names: tuple = field(default=STATE_NAMES, repr=False)

    @property
    def speed(self) -> float:
        """Simulated seconds per wall-clock second."""
        return (self.t_end_s - float(self.period.t_s[0])) / self.wall_s if self.wall_s > 0 else math.inf


class _Driver(Client):
    """The ngspice client: gate voltage from the duty schedule, controller at each period start."""

    def __init__(self, ng, controller, T, n, duty0, d_lo, d_hi, G, VR, r_cin):
        self.ng, self.ctrl = ng, controller
        self.T, self.f, self.n = T, 1.0 / T, n
        self.h = 0.5 * GATE_EDGE_S
        self.d_lo, self.d_hi = d_lo, d_hi
        self.G, self.VR, self.r_cin = G, VR, r_cin
        self.duty = [duty0] * n          # duty applied in each period (after saturation)
        self.on = [self._on_time(duty0)] * n  # gate on-time [s] (0: off for the whole period)
        self.samples = np.full((n, 9), np.nan)
        self.k = 0                        # next period whose start we wait for
        self.t_next = -math.inf           # period 0: the first accepted point (ngspice sends none at t = 0)
        self.t_gate = -math.inf           # on_point works from this time on: t_next - tolerance
        self.late = 0
        self.idx = None

    def _on_time(self, d: float) -> float:
        """Gate on-time for duty ``d``: edges must fit into the period (else off / all but an edge)."""
        ton = d * self.T
        if ton < 2.0 * self.h:
            return 0.0
        return min(ton, self.T - 2.0 * self.h)

    def breakpoints(self, k: int) -> None:
        """Breakpoints of period ``k``: the sample at its start, and its gate edges."""
        T, h, ng = self.T, self.h, self.ng
        tk = k * T
        if k > 0:
            ng.set_breakpoint(tk - h)
        ton = self.on[k]
        if ton > 0.0:
            if k > 0:
                ng.set_breakpoint(tk + h)
            ng.set_breakpoint(tk + ton - h)
            ng.set_breakpoint(tk + ton + h)

    # ---- Client
    def on_init(self, names):
        self.idx = [self.ng.index(nm) for nm in _PLOT_NAMES]

    def vsrc(self, name, t):
        k = int((t + self.h) * self.f)
        if k >= self.n:
            k = self.n - 1
        ton = self.on[k]
        if ton <= 0.0:
            return 0.0
        tau = t - k * self.T
        h = self.h
        if tau < h:
            return GATE_HIGH_V if k == 0 else GATE_HIGH_V * (0.5 + 0.5 * tau / h)
        if tau < ton - h:
            return GATE_HIGH_V
        if tau < ton + h:
            return GATE_HIGH_V * (0.5 - 0.5 * (tau - ton) / h)
        return 0.0

    def on_point(self, t):
        if t < self.t_gate:
            return
        k = self.k
        if k > 0 and t > self.t_next + _SAMPLE_TOL:
            self.late += 1
        ng = self.ng
        p, o, r, xcin, xc1, xco, i1, i2, i3 = (ng.value(i) for i in self.idx)
        i_pv = i1 + (p - xcin) / self.r_cin
        self.samples[k] = (xcin, i1, xc1, i2, i3, xco - r, o - r, p, i_pv)
        m = Measurement(t_s=k * self.T, v_ref_V=float(self.VR[k]), v_out_V=o - r, v_pv_V=p,
                        i_L1_A=i1, i_L2_A=i2, i_L3_A=i3, v_C1_V=xc1, v_Cin_V=xcin, v_Co_V=xco - r,
                        irradiance_W_m2=float(self.G[k]),
                        duty_applied=self.duty[k - 1] if k > 0 else self.duty[0], i_pv_A=i_pv,
                        temperature_C=self.T_C)
        if k == 0:
            self.ctrl.reset(m, self.duty[0])
        d = self.ctrl.step(m)
        try:
            d = float(d)
        except (TypeError, ValueError) as err:
            raise ParameterError(f"controller returned {d!r} at t = {m.t_s:.9g} s; expected a float duty") from err
        if not math.isfinite(d):
            raise SimulationDiverged(f"controller returned duty = {d} at t = {m.t_s:.9g} s; "
                                     f"v_out = {m.v_out_V:.6g} V, v_pv = {m.v_pv_V:.6g} V")
        self.k = k + 1
        self.t_next = (k + 1) * self.T - self.h
        self.t_gate = self.t_next - _SAMPLE_TOL if k + 1 < self.n else math.inf
        if k + 1 < self.n:
            d = min(max(d, self.d_lo), self.d_hi)
            self.duty[k + 1] = d
            self.on[k + 1] = self._on_time(d)
            self.breakpoints(k + 1)


def _staircase(values, T: float):
    """PWL breakpoints (times, values) of per-period values, changing over each period's gate edge."""
    v = np.asarray(values, dtype=float)
    h = 0.5 * GATE_EDGE_S
    change = np.flatnonzero(v[1:] != v[:-1]) + 1
    if change.size == 0:
        return None
    t = [0.0]
    y = [v[0]]
    for k in change:
        t += [k * T - h, k * T + h]
        y += [v[k - 1], v[k]]
    return np.array(t), np.array(y)


def _initial_state(x0, plant, duty0, G0, T_C, R0):
    if x0 is None:
        return np.zeros(N_STATES)
    if isinstance(x0, str):
        if x0 != "pss":
            raise ParameterError(f"x0 = {x0!r} is unknown: give a state vector (6,), None (discharged) or 'pss'")
        return periodic_steady_state(plant, duty0, G0, T_C, R0)
    x = np.asarray(x0, dtype=float)
    if x.shape != (N_STATES,) or not np.all(np.isfinite(x)):
        raise ParameterError(f"x0 must be a finite state vector ({', '.join(STATE_NAMES)}), got {x0!r}")
    return x


def _period_integrals(t: np.ndarray, y: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Integrals of the piecewise-linear ``y(t)`` (columns) between consecutive ``edges``."""
    dt = np.diff(t)
    cum = np.vstack([np.zeros((1, y.shape[1])), np.cumsum(0.5 * (y[1:] + y[:-1]) * dt[:, None], axis=0)])
    i = np.clip(np.searchsorted(t, edges, side="right") - 1, 0, t.size - 2)
    w = np.clip((edges - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)[:, None]
    ye = y[i] + w * (y[i + 1] - y[i])
    at = cum[i] + 0.5 * (y[i] + ye) * (edges - t[i])[:, None]
    return np.diff(at, axis=0)


_QUANTITIES = STATE_NAMES + ("v_out", "v_pv", "i_pv")


def _averages(ng, t, n, T, r_cin, keep, wall):
    """Period averages (n, 9) of the states, v_out, v_pv, i_pv, their final values, the raw waveforms."""
    edges = np.arange(n + 1) * T
    vec = {}
    avg = np.empty((n, len(_QUANTITIES)))
    ends = np.empty(len(_QUANTITIES))
    waves = {}

    def get(name):
        if name not in vec:
            vec[name] = ng.vector(name)
        return vec[name]

    recipes = {"v_Cin": lambda: get("xcin"), "i_L1": lambda: get("l1#branch"), "v_C1": lambda: get("xc1"),
               "i_L2": lambda: get("l2#branch"), "i_L3": lambda: get("l3#branch"),
               "v_Co": lambda: get("xco") - get("r"), "v_out": lambda: get("o") - get("r"),
               "v_pv": lambda: get("p"), "i_pv": lambda: get("l1#branch") + (get("p") - get("xcin")) / r_cin}
    for j, q in enumerate(_QUANTITIES):
        y = recipes[q]()
        bad = np.flatnonzero(~np.isfinite(y))
        if bad.size:
            raise SimulationDiverged(f"ngspice returned a non-finite {q} at t = {t[bad[0]]:.6g} s")
        avg[:, j] = _period_integrals(t, y[:, None], edges)[:, 0] / T
        ends[j] = y[-1]
        if keep:
            waves[q] = np.array(y, copy=True)
    res = TransientResult(t, waves, {q: "cosim" for q in waves}, wall) if keep else None
    return avg, ends, res


def cosimulate(plant: Plant, controller: Controller, *, t_end: float, irradiance, v_ref=None, load=None,
               temperature_C: float | None = None, x0=None, duty0: float | None = None,
               devices: str = "ideal", t_step_max: float | None = None, keep_waveforms: bool = False,
               library: str | None = None) -> CosimResult:
    """Closed-loop co-simulation of converter and PV module on ngspice under a sampled controller.

    The arguments mean what they mean in :func:`workbench.sim.switched.simulate` (the controller is
    sampled once per period at the period start and its duty applies from the next period).

    Parameters
    ----------
    plant : Plant
    controller : Controller
        Any object with ``reset(measurement, duty0)`` and ``step(measurement) -> duty``.
    t_end : float
        End time [s]; rounded up to a whole number of switching periods.
    irradiance : float or Profile
        Irradiance [W/m2] in [0, 1500], held over each period at its value at the period start.
    v_ref : float or Profile, optional
        Output reference [V] passed to the controller; NaN when omitted.
    load : float or Profile, optional
        Load resistance [ohm] (> 0), held per period like the irradiance; default the plant's.
    temperature_C : float, optional
        Cell temperature [degC]; default the plant's.
    x0 : array (6,), None or 'pss'
        Initial state (capacitor voltages behind the ESR, inductor currents); None: discharged;
        ``'pss'``: the switched simulator's periodic steady state of ``duty0``.
    duty0 : float, optional
        Duty of period 0 (see Notes); default the controller's ``initial_duty``, else ``d_min``.
        Duties are saturated to ``[d_min, d_max]``; an on-time shorter than the two 10 ns gate
        edges keeps the gate off for the period.
    devices : {"ideal", "spice"}
        Netlist device level (:func:`workbench.spice.netlist.netlist`).
    t_step_max : float, optional
        Largest ngspice time step [s]; default ``T_sw / 200``.
    keep_waveforms : bool
        Keep the raw waveforms in the result (about 80 bytes per accepted point).
    library : str, optional
        The libngspice to load (default ``$WORKBENCH_LIBNGSPICE`` or the system's).

    Returns
    -------
    CosimResult

    Raises
    ------
    ExternalToolMissing
        libngspice is not installed.
    ParameterError
        Bad input, or ngspice rejected the netlist.
    SimulationDiverged
        ngspice did not converge (its message names the time and the node), or the controller
        returned a non-finite duty.
    Exception
        Whatever the controller raised (the run stops at that period; nothing is returned).

    Notes
    -----
    The controller's first output (from the sample at t = 0) applies from period 1, so period 0
    runs at ``duty0``, exactly as in :func:`workbench.sim.switched.simulate` with ``delay_periods=1``.
    """
    check_controller(controller)
    conv = plant.converter
    T = conv.t_sw
    t_end = check_positive("t_end", t_end, "s")
    run_in = check_run_inputs(plant, controller, irradiance=irradiance, load=load, v_ref=v_ref,
                              temperature_C=temperature_C, duty0=duty0)
    T_C, g_prof, r_prof, vr_prof, duty0 = (run_in.temperature_C, run_in.irradiance_W_m2, run_in.load_ohm, run_in.v_ref_V,
                                           run_in.duty0)

    n = max(1, int(math.ceil(t_end / T - 1e-9)))
    t_k = np.arange(n) * T
    G = np.asarray(g_prof.at(t_k), dtype=float).reshape(-1)
    R = np.asarray(r_prof.at(t_k), dtype=float).reshape(-1)
    VR = np.full(n, np.nan) if vr_prof is None else np.asarray(vr_prof.at(t_k), dtype=float).reshape(-1)
    x_init = _initial_state(x0, plant, duty0, float(G[0]), T_C, float(R[0]))

    ng = shared(library)
    text = netlist(plant, duty=duty0 if duty0 * T >= GATE_EDGE_S else 0.0, irradiance=float(G[0]),
                   temperature_C=T_C, R_load=float(R[0]), t_end=n * T, x0=x_init, t_step_max=t_step_max,
                   devices=devices, save=SAVE_VECTORS, gate="external",
                   irradiance_pwl=_staircase(G, T), load_pwl=_staircase(R, T))
    ng.load(text)
    r_cin = max(conv.esr_Cin, R_MIN)
    drv = _Driver(ng, controller, T, n, duty0, conv.d_min, conv.d_max, G, VR, r_cin)
    drv.T_C = float(T_C)
    drv.breakpoints(0)
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        ng.run(drv)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        t = ng.vector("time")
        if t.size < 2 or t[-1] < n * T * (1.0 - 1e-9):
            raise SimulationDiverged(f"ngspice stopped at t = {t[-1] if t.size else 0.0:.6g} s before the end "
                                     f"time {n * T:.6g} s: " + " | ".join(ng.log[-4:]))
        if drv.k < n:
            raise SimulationDiverged(f"the co-simulation sampled {drv.k} of {n} periods (ngspice ended early)")
        avg, ends, waves = _averages(ng, t, n, T, r_cin, keep_waveforms, wall)
    finally:
        ng.clear()
    s = drv.samples
    period = PeriodAverages(
        t_s=t_k, x=avg[:, :6], v_out_V=avg[:, 6], v_pv_V=avg[:, 7], i_pv_A=avg[:, 8],
        duty=np.asarray(drv.duty, dtype=float), v_ref_V=VR, irradiance_W_m2=G, load_ohm=R,
        x_start=s[:, :6], v_out_start_V=s[:, 6], v_pv_start_V=s[:, 7], i_pv_start_A=s[:, 8])
    return CosimResult(period=period, t_sw_s=T, t_end_s=n * T, devices=devices, wall_s=wall, cpu_s=cpu,
                       n_points=int(t.size), late_samples=drv.late, netlist=text, x_end=ends[:6],
                       waveforms=waves)


def truncate_scenario(scenario: Scenario, t_end: float) -> Scenario:
    """``scenario`` cut at ``t_end`` [s] (segments that start, or ramp, past it are dropped)."""
    t_end = check_positive("t_end", t_end, "s")
    if t_end >= scenario.t_end_s:
        return scenario
    segs = tuple(s for s in scenario.segments if s.t_start_s + s.ramp_s < t_end)
    return dataclasses.replace(scenario, t_end_s=t_end, segments=segs,
                               description=f"{scenario.description} (first {t_end:g} s)".strip())


def cosim_scenario(plant: Plant, scenario, controller, *, controller_name: str | None = None,
                   t_end: float | None = None, controller_options: dict | None = None, **options):
    """Co-simulate ``controller`` on ``scenario`` and judge every segment like :func:`workbench.study.verify.verify`.

    Parameters
    ----------
    plant : Plant
    scenario : Scenario or str
        A scenario or the name/path of a scenario file.
    controller : str or Controller
        A registered controller name or a controller object.
    controller_name : str, optional
        Name recorded for a controller object.
    t_end : float, optional
        Stop early [s]: the scenario is cut there (:func:`truncate_scenario`).
    controller_options : dict, optional
        Passed to :func:`workbench.study.registry.make_controller` with a controller name (for
        example ``design=DIR``).
    **options
        Passed to :func:`cosimulate` (``devices``, ``t_step_max``, ``library``, ...; ``x0`` or
        ``duty0`` replace the scenario's start, :func:`~workbench.study.scenarios.scenario_start`).

    Returns
    -------
    workbench.study.verify.Verification
        Its ``result`` is the :class:`CosimResult`; ``write(out_dir)`` writes the same
        ``waveform.csv`` and ``metrics.json`` as ``workbench verify``.
    """
    from .registry import make_controller
    from .verify import Verification, judge_segments

    scn = load_scenario(scenario) if isinstance(scenario, str) else scenario
    scn.check_plant(plant)
    if t_end is not None:
        scn = truncate_scenario(scn, t_end)
    if isinstance(controller, str):
        name, ctrl = controller, make_controller(controller, plant, **(controller_options or {}))
    else:
        name, ctrl = controller_name or type(controller).__name__, controller
    prof = scn.profiles(plant)
    start = scenario_start(plant, scn)  # the initial condition verify starts the scenario from
    options.setdefault("x0", start.x0)
    options.setdefault("duty0", start.duty0)
    t0 = time.perf_counter()
    res = cosimulate(plant, ctrl, t_end=scn.t_end_s, irradiance=prof["irradiance"], v_ref=prof["v_ref"],
                     load=prof["load"], temperature_C=scn.temperature_C, **options)
    wall = time.perf_counter() - t0
    return Verification(scn, name, judge_segments(plant, scn, res), res, wall)
