"""Sampled closed loop on the averaged model: any controller, the simulator's timing conventions.

The averaged plant ``xdot = f(x, d, G, T, R)`` (:mod:`workbench.model.averaged`) is integrated over each
switching period with the duty held (four RK4 steps per period by default, an order of magnitude
below the stability limit of its fastest pole).  The controller is sampled at the start of a period
every ``control_every`` periods, gets a :class:`~workbench.sim.interface.Measurement`, and its
duty is applied ``delay_periods`` periods later, saturated to the converter's limits: the same
conventions as :func:`workbench.sim.switched.simulate`, without switching ripple or discontinuous
conduction.  It serves to check a discrete controller against its linear design (small signals)
and to run quick large-signal studies.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..core.errors import ParameterError, SimulationDiverged
from ..core.validation import ARRAY, CONTROLLER, INTEGER, REAL, check_args, check_range
from ..model.averaged import averaged_model
from ..model.operating import steady_state_at_duty
from ..model.plant import Plant
from ..model.topology import N_STATES, STATE_NAMES
from .interface import Measurement
from .profiles import Profile
from .run_inputs import check_run_inputs

__all__ = ["AveragedRun", "simulate_averaged"]


@dataclass(frozen=True, eq=False)
class AveragedRun:
    """Per-period samples of an averaged closed-loop run (values at the period starts).

    Attributes
    ----------
    t_s : (n,) sampling instants [s]
    x : (n, 6) states [V, A]
    v_out_V, v_pv_V : (n,) output and PV voltage [V]
    duty : (n,) duty applied in the period that starts at ``t_s`` [-]
    v_ref_V, irradiance_W_m2, load_ohm : (n,) inputs [V, W/m2, ohm]
    """

    t_s: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    v_out_V: np.ndarray = field(repr=False)
    v_pv_V: np.ndarray = field(repr=False)
    duty: np.ndarray = field(repr=False)
    v_ref_V: np.ndarray = field(repr=False)
    irradiance_W_m2: np.ndarray = field(repr=False)
    load_ohm: np.ndarray = field(repr=False)


# Largest run (memory and time: one CasADi call a period).
MAX_PERIODS = 3_000_000


@functools.lru_cache(maxsize=16)
def _period_map(plant: Plant, substeps: int) -> ca.Function:
    am = averaged_model(plant)
    x = ca.SX.sym("x", N_STATES)
    d, G, T, R = ca.SX.sym("d"), ca.SX.sym("G"), ca.SX.sym("T"), ca.SX.sym("R")
    h = plant.converter.t_sw / substeps
    xk = x
    for _ in range(substeps):
        k1 = am.f(xk, d, G, T, R)
        k2 = am.f(xk + h / 2 * k1, d, G, T, R)
        k3 = am.f(xk + h / 2 * k2, d, G, T, R)
        k4 = am.f(xk + h * k3, d, G, T, R)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    y = am.h(x, d, G, T, R)
    return ca.Function("avg_period", [x, d, G, T, R], [xk, y], ["x", "d", "G", "T_C", "R"], ["x_next", "y"])


def simulate_averaged(plant: Plant, controller, *, t_end: float, irradiance, v_ref, load=None,
                      temperature_C: float | None = None, x0=None, duty0: float | None = None,
                      control_every: int = 1, delay_periods: int = 1, substeps: int = 4) -> AveragedRun:
    """Run a controller against the averaged plant, one switching period at a time.

    Parameters
    ----------
    plant : Plant
    controller : Controller
        Has ``reset(measurement, duty0)`` and ``step(measurement) -> duty``.
    t_end : float
        End time [s] (> 0), rounded up to whole periods.
    irradiance, v_ref : float or Profile
        [W/m2], [V].
    load : float or Profile, optional
        Load resistance [ohm]; default the plant's.
    temperature_C : float, optional
        Cell temperature [degC]; default the plant's.
    x0 : array (6,), optional
        Initial state; default the averaged steady state of ``duty0`` at the initial irradiance.
    duty0 : float, optional
        Duty applied before the controller's first output [-]; default the controller's
        ``initial_duty`` or ``d_min``.
    control_every, delay_periods : int
        Sampling every N periods; periods between a sample and its duty taking effect.
    substeps : int
        RK4 steps per period (>= 1).

    Raises
    ------
    ParameterError
        Bad input.
    SimulationDiverged
        Non-finite states or duty (time named).
    """
    check_args("simulate_averaged", plant=(plant, Plant), controller=(controller, CONTROLLER), t_end=(t_end, REAL),
               irradiance=(irradiance, (REAL, Profile)), v_ref=(v_ref, (REAL, Profile)),
               load=(load, (REAL, Profile, None)), temperature_C=(temperature_C, (REAL, None)),
               x0=(x0, (ARRAY, None)), duty0=(duty0, (REAL, None)), control_every=(control_every, INTEGER),
               delay_periods=(delay_periods, INTEGER), substeps=(substeps, INTEGER))
    conv = plant.converter
    T_sw = conv.t_sw
    t_end = check_range("t_end", t_end, 0.0, None, "s", low_inclusive=False)
    for name, v, lo in (("control_every", control_every, 1), ("delay_periods", delay_periods, 0),
                        ("substeps", substeps, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ParameterError(f"{name} must be an integer >= {lo}, got {v!r}")
    run_in = check_run_inputs(plant, controller, irradiance=irradiance, load=load, v_ref=v_ref,
                              temperature_C=temperature_C, duty0=duty0, v_ref_required=True)
    T_C, d0 = run_in.temperature_C, run_in.duty0
    n = max(1, int(math.ceil(t_end / T_sw - 1e-9)))
    if n > MAX_PERIODS:
        raise ParameterError(f"t_end = {t_end:g} s is out of range: at most {MAX_PERIODS * T_sw:g} s "
                             f"({MAX_PERIODS:g} switching periods of {T_sw:g} s) in one run")
    t = np.arange(n) * T_sw
    G = np.asarray(run_in.irradiance_W_m2.at(t), float).reshape(-1)
    VR = np.asarray(run_in.v_ref_V.at(t), float).reshape(-1)
    R = np.asarray(run_in.load_ohm.at(t), float).reshape(-1)
    if x0 is None:
        x = np.asarray(steady_state_at_duty(plant, d0, float(G[0]), T_C, float(R[0]))[0], float)
    else:
        x = np.asarray(x0, float).reshape(-1)
        if x.size != N_STATES or not np.all(np.isfinite(x)):
            raise ParameterError(f"x0 must hold {N_STATES} finite states, got {x0!r}")
    F = _period_map(plant, substeps)
    X = np.empty((n, N_STATES))
    Y = np.empty((n, 3))
    D = np.empty(n)
    pending: deque = deque()
    current = d0
    prev = d0
    for k in range(n):
        while pending and pending[0][0] <= k:
            current = pending.popleft()[1]
        x_next, y = F(x, current, G[k], T_C, R[k])
        y = np.asarray(y, float).ravel()
        if k % control_every == 0:
            m = Measurement(t_s=float(t[k]), v_ref_V=float(VR[k]), v_out_V=float(y[0]), v_pv_V=float(y[1]),
                            i_L1_A=float(x[1]), i_L2_A=float(x[3]), i_L3_A=float(x[4]), v_C1_V=float(x[2]),
                            v_Cin_V=float(x[0]), v_Co_V=float(x[5]), irradiance_W_m2=float(G[k]),
                            duty_applied=float(prev), i_pv_A=float(y[2]), temperature_C=float(T_C))
            if k == 0:
                controller.reset(m, d0)
            u = float(controller.step(m))
            if not math.isfinite(u):
                raise SimulationDiverged(f"controller returned duty = {u} at t = {t[k]:.9g} s; state {_state_text(x)}; "
                                         f"{_point_text(G[k], VR[k], R[k])}")
            pending.append((k + delay_periods, min(max(u, conv.d_min), conv.d_max)))
            if delay_periods == 0 and pending[0][0] <= k:
                current = pending.popleft()[1]
                x_next, y = F(x, current, G[k], T_C, R[k])
                y = np.asarray(y, float).ravel()
        X[k], Y[k], D[k] = x, y, current
        prev = current
        x_new = np.asarray(x_next, float).ravel()
        if not np.all(np.isfinite(x_new)):
            bad = STATE_NAMES[int(np.flatnonzero(~np.isfinite(x_new))[0])]
            raise SimulationDiverged(f"averaged simulation diverged at t = {t[k]:.9g} s: {bad} became "
                                     f"non-finite from state {_state_text(x)}; duty {current:g}, "
                                     f"{_point_text(G[k], VR[k], R[k])}")
        x = x_new
    return AveragedRun(t, X, Y[:, 0], Y[:, 1], D, VR, G, R)


def _state_text(x) -> str:
    return ", ".join(f"{name} = {v:.6g}" for name, v in zip(STATE_NAMES, x))


def _point_text(g, v_ref, r_load) -> str:
    return f"operating point {g:g} W/m2, v_ref {v_ref:g} V, load {r_load:g} ohm"
