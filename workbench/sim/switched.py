"""Exact switched (PWM-level) simulation of the converter and its PV module.

The circuit is not written here.  For the present load resistance every mode of
:mod:`workbench.model.topology` is an affine system ``x' = A x + b i_pv + c`` with affine outputs
``y = C x + D i_pv + E`` (``y = v_pv, v_out, i_d1, i_do, drive_d1, drive_do``); the matrices are the
Jacobians of the CasADi mode functions, evaluated numerically (:func:`workbench.sim.affine.affine_modes`,
cached per load resistance).  The compiled kernel (:mod:`workbench.sim.kernel`) then integrates:

* **exactly between events.**  The gate is on for ``d T`` and off for the rest of each period; the
  switching instant is exact.  Each period is cut into ``samples_per_period`` equal sub-steps (and at
  the switching instant and at diode events); over a sub-step the solution for a PV current linear
  in time is exact: cached ``exp(A h)`` and input responses for full sub-steps, a Taylor series on
  vectors (truncation < 1e-16 relative, subdivided when ``||A|| s > 0.5``) otherwise.
* **the PV module by predictor-corrector.**  ``v_pv = a.x + r_esr i_pv``, so the single-diode
  equation is solved by Newton with the series resistance ``r_s + r_esr`` at the voltage ``a.x``;
  the sub-step is integrated with ``i_pv`` at its start (predictor), ``i_pv`` is re-evaluated at
  the predicted end and the sub-step repeated with ``i_pv`` linear in time between both ends
  (corrector), ``i_pv`` is evaluated once more at the corrected end and the ramp's end moved
  there (a free update: the input response is linear).  The error is second order in the
  sub-step: 1.4e-8 relative over three periods at 20 sub-steps per period against solve_ivp
  (rtol 1e-10) on the full nonlinear model, 5.7e-10 at 100.
* **discontinuous conduction.**  In OFF, D1 stops when ``i_L1`` reaches 0 and Do when the L2/L3
  loop current reaches 0; a blocked diode restarts when its ``drive`` (from the mode functions)
  becomes positive.  The events are roots of the exact solution (safeguarded Newton), and the
  current of a diode that stops is set to exactly 0.  ON -> OFF applies
  :func:`~workbench.model.topology.off_entry_projection`.

Per-period averages are exact integrals of the piecewise solution (not a quadrature of the raw
samples).  The controller is called from Python once per sample; a :class:`ConstantDuty` run
stays in compiled code.

Examples
--------
Open loop at a constant duty from discharged capacitors; after 0.3 s (9000 periods) the output
has settled at the averaged steady state of d = 0.53 (248.0 V from 36.9 V; the ideal gain
(1 + d) / (1 - d)^2 = 6.9 less the losses):

>>> from workbench.model.plant import load_plant
>>> from workbench.sim.switched import ConstantDuty, simulate
>>> res = simulate(load_plant(), ConstantDuty(0.53), t_end=0.3, irradiance=1000.0)
>>> len(res.period.v_out_V), round(float(res.period.v_out_V[-1]), 1), round(float(res.period.v_pv_V[-1]), 1)
(9000, 248.0, 36.9)
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections import deque
from dataclasses import dataclass, field
from numbers import Integral

import numpy as np

from ..core.errors import InfeasibleOperatingPoint, ParameterError, SimulationDiverged, SolverFailed
from ..core.validation import ARRAY, BOOL, CONTROLLER, INTEGER, REAL, check_args, check_duty, check_range
from ..model.plant import ConverterParams, Plant
from ..model.topology import I_L1, I_L2, I_L3, N_STATES, STATE_NAMES, off_entry_projection
from . import closed_loop
from . import kernel as K
from .affine import MODE_NAMES, _affine_array
from .device_switched import DeviceRun, device_initial_state
from .device_switched import pv_rows as _pv_rows
from .interface import ConstantDuty, Controller, Measurement
from .profiles import Profile
from .run_inputs import check_controller, check_run_inputs

__all__ = ["PeriodAverages", "SwitchedResult", "simulate", "periodic_steady_state", "period_map", "MODE_NAMES"]

if (MODE_NAMES != ("on", "off", "off_d1_blocked", "off_do_blocked", "off_both_blocked")
        or (I_L1, I_L2, I_L3) != (K.X_IL1, K.X_IL2, K.X_IL3) or N_STATES != K.N_X):
    raise ImportError("workbench.model.topology no longer matches the switched kernel's mode/state layout")

# Largest run (memory): per-period arrays take about 0.3 kB a period, raw samples about 0.1 kB each.
MAX_PERIODS = 3_000_000
MAX_RAW_SAMPLES = 10_000_000

_RAW_COLUMNS = ("t_s", "v_out_V", "v_pv_V", "i_L1_A", "i_L2_A", "i_L3_A", "v_C1_V", "duty",
                "v_Cin_V", "v_Co_V", "i_pv_A", "v_ref_V", "irradiance_W_m2")


@functools.lru_cache(maxsize=16)
def _projection(conv: ConverterParams) -> np.ndarray:
    # off_entry_projection is linear: its matrix column by column, flat row-major for the kernel
    return np.ascontiguousarray(off_entry_projection(np.eye(N_STATES), conv).T).ravel()


class _Sets:
    """Mode records (affine data + cached sub-step propagators) per load resistance."""

    def __init__(self, conv: ConverterParams, n_grid: int):
        self.conv, self.n_grid = conv, n_grid
        self.h = conv.t_sw / n_grid
        self.cache: dict[float, np.ndarray] = {}

    def records(self, R_values) -> tuple[np.ndarray, np.ndarray]:
        r = np.asarray(R_values, dtype=float)
        uniq, idx = np.unique(r, return_inverse=True)
        missing = [v for v in uniq if float(v) not in self.cache]
        if missing:
            recs = K.prepare_sets(_affine_array(self.conv, missing), self.h)
            for v, rec in zip(missing, recs):
                self.cache[float(v)] = rec
            if len(self.cache) > 1024:
                self.cache = {float(v): self.cache[float(v)] for v in uniq}
        sets = np.ascontiguousarray(np.stack([self.cache[float(v)] for v in uniq]))
        return sets, idx.astype(np.int64)


@functools.lru_cache(maxsize=32)
def _sets(conv: ConverterParams, n_grid: int) -> _Sets:
    return _Sets(conv, n_grid)




# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PeriodAverages:
    """Per-switching-period quantities (one row per period).

    Averages are exact integrals of the piecewise solution over ``[t_s, t_s + T_sw]``; ``x_start``
    and the ``*_start`` outputs are the instantaneous values at the period start, just before the
    gate edge (what the ``'instant'`` controller sample sees).

    Attributes
    ----------
    t_s : (n,) period start times [s]
    x : (n, 6) state averages [V, A]
    v_out_V, v_pv_V, i_pv_A : (n,) output averages [V, V, A]
    duty, v_ref_V, irradiance_W_m2, load_ohm : (n,) what was applied in the period [-, V, W/m2, ohm]
    x_start : (n, 6); v_out_start_V, v_pv_start_V, i_pv_start_A : (n,) [V, V, A]
    """

    t_s: np.ndarray
    x: np.ndarray
    v_out_V: np.ndarray
    v_pv_V: np.ndarray
    i_pv_A: np.ndarray
    duty: np.ndarray
    v_ref_V: np.ndarray
    irradiance_W_m2: np.ndarray
    load_ohm: np.ndarray
    x_start: np.ndarray
    v_out_start_V: np.ndarray
    v_pv_start_V: np.ndarray
    i_pv_start_A: np.ndarray

    def state(self, name: str) -> np.ndarray:
        """Average of the state ``name`` (one of ``STATE_NAMES``)."""
        return self.x[:, _state_index(name)]


def _state_index(name: str) -> int:
    try:
        return STATE_NAMES.index(name)
    except ValueError:
        raise ParameterError(f"unknown state '{name}'; known: {', '.join(STATE_NAMES)}") from None


@dataclass(frozen=True, eq=False)
class SwitchedResult:
    """Result of :func:`simulate`.

    Raw arrays hold the exact solution at every sub-step boundary (``samples_per_period`` per
    period), at each switching instant and at each diode event (the state after the event), and at
    the final time; a period thinned by ``thin_raw_before`` contributes only its start sample.

    Attributes
    ----------
    t_s : (m,) times [s];  x : (m, 6) states;  v_out_V, v_pv_V, i_pv_A : (m,) outputs [V, V, A]
    duty, v_ref_V, irradiance_W_m2 : (m,) values of the period the sample belongs to [-, V, W/m2]
    mode : (m,) int8 mode index into :data:`MODE_NAMES` (the mode after the sample instant)
    period : PeriodAverages
    x_end : (6,) state at ``t_end_s``;  t_end_s : float, end of the last whole period [s]
    samples_per_period : int;  t_sw_s : float, the switching period [s];  averaging : str (``'exact'``)
    devices : str
        Device level of the run (``plant.devices``).  For ``capacitive`` and ``full`` also:
        ``x_devices`` (m, 9) raw states with the switch-node voltages, ``x_devices_end`` (9,),
        ``period_x_devices`` (n, 9) period averages and ``edge_energy_J`` (n,) the switching energy
        taken in each period [J] (:mod:`workbench.sim.device_switched`); ``mode`` then indexes the
        device modes named in ``mode_names``.
    """

    t_s: np.ndarray
    x: np.ndarray
    v_out_V: np.ndarray
    v_pv_V: np.ndarray
    i_pv_A: np.ndarray
    duty: np.ndarray
    v_ref_V: np.ndarray
    irradiance_W_m2: np.ndarray
    mode: np.ndarray
    period: PeriodAverages
    x_end: np.ndarray
    t_end_s: float
    samples_per_period: int
    t_sw_s: float
    averaging: str = "exact"
    mode_names: tuple = field(default=MODE_NAMES)
    state_names: tuple = field(default=STATE_NAMES)
    devices: str = "ideal"
    x_devices: np.ndarray | None = None
    x_devices_end: np.ndarray | None = None
    period_x_devices: np.ndarray | None = None
    edge_energy_J: np.ndarray | None = None

    def state(self, name: str) -> np.ndarray:
        """Raw samples of the state ``name`` (one of ``STATE_NAMES``)."""
        return self.x[:, _state_index(name)]

    def columns(self, kind: str = "raw") -> dict:
        """The raw samples or the period averages as named columns (names carry the SI unit).

        Columns: ``t_s, v_out_V, v_pv_V, i_L1_A, i_L2_A, i_L3_A, v_C1_V, duty, v_Cin_V, v_Co_V,
        i_pv_A, v_ref_V, irradiance_W_m2``, then ``mode`` (raw) or ``load_ohm`` (period).  For
        ``kind='period'`` the time is the period start and the values are period averages.
        """
        if kind == "raw":
            x = self.x
            cols = [self.t_s, self.v_out_V, self.v_pv_V, x[:, 1], x[:, 3], x[:, 4], x[:, 2], self.duty,
                    x[:, 0], x[:, 5], self.i_pv_A, self.v_ref_V, self.irradiance_W_m2, self.mode]
            names = _RAW_COLUMNS + ("mode",)
        elif kind == "period":
            p = self.period
            x = p.x
            cols = [p.t_s, p.v_out_V, p.v_pv_V, x[:, 1], x[:, 3], x[:, 4], x[:, 2], p.duty,
                    x[:, 0], x[:, 5], p.i_pv_A, p.v_ref_V, p.irradiance_W_m2, p.load_ohm]
            names = _RAW_COLUMNS + ("load_ohm",)
        else:
            raise ParameterError(f"kind = {kind!r} is unknown; allowed: 'raw', 'period'")
        return {n: np.asarray(c) if n == "mode" else np.asarray(c, dtype=float) for n, c in zip(names, cols)}

    def to_csv(self, path, kind: str = "raw", fmt: str | None = None):
        """Write :meth:`columns` atomically as CSV (header row), Parquet or NPZ (``fmt``, default from
        the suffix; :func:`workbench.core.tables.write_table`)."""
        from ..core.tables import write_table

        return write_table(path, self.columns(kind), fmt)


# ---------------------------------------------------------------------------------------------
# the driver
# ---------------------------------------------------------------------------------------------

#: Periods per compiled call of a device-level open-loop run (a few ms each); the ideal level's
#: calls are sized by time (:class:`closed_loop.Slices`).  Each runs with the main thread free to
#: take a signal (:func:`closed_loop.call_released`).
DEVICE_OPEN_LOOP_CHUNK = 2000


class _Run:
    """Buffers and kernel calls of one simulation."""

    MAX_SETS = 256  # mode-record sets (load values) held at once; more are made chunk by chunk

    def __init__(self, plant, n_grid, t0, n_periods, duty, R, pvp, x0, full_from, record_raw):
        c = plant.converter
        self.T = c.t_sw
        self.n_grid, self.t0, self.n = n_grid, t0, n_periods
        self.duty, self.R, self.pvp = duty, R, pvp
        self.src = _sets(c, n_grid)
        self.proj = _projection(c)
        self.full_from, self.rec = int(full_from), bool(record_raw)
        n_full = max(0, n_periods - max(0, self.full_from))
        cap = (n_full * (n_grid + 3) + (n_periods - n_full) + 2 * (n_grid + K.MAX_EVENTS_PER_PERIOD) + 16
               if record_raw else 1)
        self.raw_f = np.empty((cap, K.N_RAW))
        self.raw_i = np.empty((cap, 2), dtype=np.int64)
        self.cnt = np.zeros(1, dtype=np.int64)
        self.per = np.empty((n_periods, K.N_PER))
        self.status = np.zeros(K.N_STATUS)
        self.carry = np.zeros(K.N_CARRY)
        self._lo = self._hi = 0
        if np.unique(R).size <= self.MAX_SETS:
            self._sets, self._idx = self.src.records(R)
            self._hi = n_periods
        sets, idx, _hi = self._sets_at(0)
        K.initial_carry(sets[idx[0]], np.ascontiguousarray(x0, dtype=float), pvp[0], self.carry)
        self.k = 0

    def _sets_at(self, k: int):
        """Mode records and per-period set indices of the chunk holding period ``k``."""
        if not self._lo <= k < self._hi:
            lo, hi = k, min(self.n, k + self.MAX_SETS)
            self._sets, self._idx = self.src.records(self.R[lo:hi])
            self._lo, self._hi = lo, hi
        return self._sets, self._idx[k - self._lo:], self._hi

    def advance(self, n: int) -> None:
        """Simulate the next ``n`` periods."""
        stop = self.k + n
        while self.k < stop:
            k = self.k
            sets, idx, hi = self._sets_at(k)
            end = min(stop, hi)
            done = K.run_periods(k, end - k, self.t0, self.T, self.n_grid, self.duty[k:end],
                                 idx[:end - k], sets, self.proj, self.pvp[k:end],
                                 self.carry, self.full_from, self.rec, self.raw_f, self.raw_i,
                                 self.cnt, self.per[k:end], self.status)
            self.k += done
            self._handle_status()

    def _handle_status(self) -> None:
        """After a kernel call: go on (fine, or the raw buffer grown), else raise its error."""
        code = int(self.status[0])
        if code == K.ST_OK:
            return
        if code == K.ST_BUFFER:
            self._grow()
            return
        t = self.status[1]
        if code == closed_loop.ST_CONTROLLER:
            raise SimulationDiverged(f"controller returned duty = {self.status[3]} at t = {t:.9g} s; state "
                                     f"{self._state_text()}, v_out = {self.carry[K.C_VOUT]:.6g} V")
        if code == K.ST_DIVERGED:
            i = int(self.status[2])
            raise SimulationDiverged(
                f"switched simulation diverged at t = {t:.9g} s: state {STATE_NAMES[i]} = "
                f"{self.status[3]:g} (limit {K.X_LIMIT:g}); duty {self.duty[self.k]:g}")
        if code == K.ST_PV_FAILED:
            raise SolverFailed(f"PV current did not converge at t = {t:.9g} s "
                               f"(state {self._state_text()})")
        raise SolverFailed(f"more than {K.MAX_EVENTS_PER_PERIOD} diode events in the period "
                           f"starting at {self.t0 + self.k * self.T:.9g} s (chattering near "
                           f"t = {t:.9g} s)")

    def _state_text(self) -> str:
        return ", ".join(f"{n} = {v:.6g}" for n, v in zip(STATE_NAMES, self.carry[:6]))

    def _grow(self) -> None:
        left = self.n - self.k
        extra = max(left * (self.n_grid + 3), 2 * (self.n_grid + K.MAX_EVENTS_PER_PERIOD)) + 16
        cap = self.raw_f.shape[0] + extra
        f = np.empty((cap, K.N_RAW))
        i = np.empty((cap, 2), dtype=np.int64)
        n = int(self.cnt[0])
        f[:n], i[:n] = self.raw_f[:n], self.raw_i[:n]
        self.raw_f, self.raw_i = f, i


def _as_int(name: str, value, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ParameterError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if v < low or (high is not None and v > high):
        raise ParameterError(f"{name} = {v} is out of range: allowed [{low}, {high if high is not None else 'inf'}]")
    return v


def _initial_state(x0, plant, duty0, G0, T_C, R0, n_grid) -> np.ndarray:
    if x0 is None:
        return np.zeros(N_STATES)
    if isinstance(x0, str):
        if x0 != "pss":
            raise ParameterError(f"x0 = {x0!r} is unknown: give a state vector (6,), None (discharged) "
                                 "or 'pss'")
        return periodic_steady_state(plant, duty0, G0, T_C, R0, samples_per_period=n_grid)
    return _check_state("x0", x0)


def _check_state(name: str, x0) -> np.ndarray:
    try:
        x = np.array(x0, dtype=float)
    except (TypeError, ValueError) as err:
        raise ParameterError(f"{name} must be a state vector ({', '.join(STATE_NAMES)}), got {x0!r}") from err
    if x.shape != (N_STATES,):
        raise ParameterError(f"{name} must have shape ({N_STATES},) ({', '.join(STATE_NAMES)}), got {x.shape}")
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise ParameterError(f"{name}[{bad[0]}] ({STATE_NAMES[bad[0]]}) = {x[bad[0]]} is not finite")
    return x


def simulate(plant: Plant, controller: Controller, *, t_end: float, irradiance, v_ref=None, load=None,
             temperature_C: float | None = None, x0=None, t0: float = 0.0, samples_per_period: int = 20,
             sample: str = "instant", control_every: int = 1, delay_periods: int = 1,
             record_raw: bool = True, thin_raw_before: float | None = None,
             duty0: float | None = None) -> SwitchedResult:
    """Switched simulation of converter and PV module under a sampled controller.

    Parameters
    ----------
    plant : Plant
    controller : Controller
        Called once per sample (see ``control_every``); a :class:`ConstantDuty` runs entirely in
        compiled code.
    t_end : float
        End time [s] (> ``t0``); rounded up to a whole number of switching periods.
    irradiance : float or Profile
        Irradiance [W/m2] in [0, 1500], evaluated at every period start.
    v_ref : float or Profile, optional
        Output reference [V] (> 0) passed to the controller; NaN when omitted.
    load : float or Profile, optional
        Load resistance [ohm] (> 0); default the plant's.
    temperature_C : float, optional
        Cell temperature [degC]; default the plant's.
    x0 : array (6,), None or 'pss'
        Initial state; None: discharged (zeros); ``'pss'``: the periodic steady state of ``duty0``
        at the initial irradiance and load.
    t0 : float
        Start time [s], >= 0.
    samples_per_period : int
        Sub-steps (raw samples) per period, 1-1000; the integration is exact at any value.
    sample : {'instant', 'average'}
        Controller measurement: the instantaneous values at the period start (just before the
        gate edge) or the averages over the period that just ended.
    control_every : int
        Sample the controller every N periods (>= 1).
    delay_periods : int
        The duty computed at period k is applied from period k + delay_periods (>= 0).
    record_raw : bool
        Record raw samples (else only per-period data).
    thin_raw_before : float, optional
        Before this time [s] record only one raw sample per period (the period start).
    duty0 : float, optional
        Duty applied until the controller's first output takes effect; default the controller's
        ``initial_duty`` attribute, else the converter's ``d_min``.

    Returns
    -------
    SwitchedResult

    Raises
    ------
    ParameterError
        Bad input (the message names the parameter).
    SimulationDiverged
        Non-finite or runaway states, or a non-finite controller output (time and state named).
    """
    check_args("simulate", plant=(plant, Plant), controller=(controller, CONTROLLER), t_end=(t_end, REAL),
               irradiance=(irradiance, (REAL, Profile)), v_ref=(v_ref, (REAL, Profile, None)),
               load=(load, (REAL, Profile, None)), temperature_C=(temperature_C, (REAL, None)),
               x0=(x0, (ARRAY, str, None)), t0=(t0, REAL), samples_per_period=(samples_per_period, INTEGER),
               sample=(sample, str), control_every=(control_every, INTEGER), delay_periods=(delay_periods, INTEGER),
               record_raw=(record_raw, BOOL), thin_raw_before=(thin_raw_before, (REAL, None)),
               duty0=(duty0, (REAL, None)))
    check_controller(controller)
    conv = plant.converter
    T = conv.t_sw
    t0 = check_range("t0", t0, 0.0, None, "s")
    t_end = check_range("t_end", t_end, max(t0, 0.0), None, "s", low_inclusive=False)
    n_grid = _as_int("samples_per_period", samples_per_period, 1, 1000)
    control_every = _as_int("control_every", control_every, 1)
    delay_periods = _as_int("delay_periods", delay_periods, 0)
    if sample not in ("instant", "average"):
        raise ParameterError(f"sample = {sample!r} is unknown; allowed: 'instant', 'average'")
    run_in = check_run_inputs(plant, controller, irradiance=irradiance, load=load, v_ref=v_ref,
                              temperature_C=temperature_C, duty0=duty0)
    T_C, g_prof, r_prof, vr_prof, duty0 = (run_in.temperature_C, run_in.irradiance_W_m2, run_in.load_ohm, run_in.v_ref_V,
                                           run_in.duty0)

    n_periods = max(1, int(math.ceil((t_end - t0) / T - 1e-9)))
    if n_periods > MAX_PERIODS:
        raise ParameterError(f"t_end = {t_end:g} s is out of range: at most {t0 + MAX_PERIODS * T:g} s "
                             f"({MAX_PERIODS:g} switching periods of {T:g} s) in one run")
    if thin_raw_before is None:
        full_from = 0
    else:
        thin = check_range("thin_raw_before", thin_raw_before, 0.0, None, "s")
        full_from = max(0, int(math.ceil((thin - t0) / T - 1e-9)))
    n_raw = (max(0, n_periods - full_from) * n_grid + min(full_from, n_periods)) if record_raw else 0
    if n_raw > MAX_RAW_SAMPLES:
        raise ParameterError(f"t_end = {t_end:g} s needs {n_raw:.3g} raw samples, more than {MAX_RAW_SAMPLES:g}: "
                             "record fewer (thin_raw_before / --thin-before, fewer samples_per_period, "
                             "or record_raw=False)")
    t_k = t0 + np.arange(n_periods) * T
    G = np.asarray(g_prof.at(t_k), dtype=float).reshape(-1)
    R = np.asarray(r_prof.at(t_k), dtype=float).reshape(-1)
    VR = np.full(n_periods, np.nan) if vr_prof is None else np.asarray(vr_prof.at(t_k), dtype=float).reshape(-1)
    pvp = _pv_rows(plant, G, T_C)
    duty = np.full(n_periods, duty0)
    if getattr(plant, "devices", "ideal") == "ideal":
        x_init = _initial_state(x0, plant, duty0, float(G[0]), T_C, float(R[0]), n_grid)
        run = _Run(plant, n_grid, t0, n_periods, duty, R, pvp, x_init, full_from, record_raw)
    else:
        x_init = device_initial_state(x0, plant, duty0, float(G[0]), T_C, float(R[0]), n_grid)
        run = DeviceRun(plant, n_grid, t0, n_periods, duty, R, pvp, x_init, full_from, record_raw)
    run.T_C = float(T_C)
    if type(controller) is ConstantDuty:  # open loop: entirely in compiled code
        duty[:] = min(max(controller.duty, conv.d_min), conv.d_max)
        if type(run) is _Run:
            slices = closed_loop.Slices()  # slices of about SLICE_S, the main thread free for a signal
            while run.k < n_periods:
                k = run.k
                closed_loop.call_released(run.advance, slices.stop(k, n_periods) - k)
                slices.ran(run.k - k)
        else:  # the device kernel's last digits (1e-9 V) depend on where its calls end: fixed chunks
            for k in range(0, n_periods, DEVICE_OPEN_LOOP_CHUNK):
                closed_loop.call_released(run.advance, min(DEVICE_OPEN_LOOP_CHUNK, n_periods - k))
    else:
        _closed_loop(run, controller, conv, duty0, duty, G, VR, sample, control_every, delay_periods)
    if getattr(plant, "devices", "ideal") == "ideal":
        return _result(run, G, VR, R, n_grid)
    run.finish()
    return dataclasses.replace(_result(run, G, VR, R, n_grid), **run.extras())


def _measurement(run: _Run, k: int, G, VR, sample: str, duty_prev: float) -> Measurement:
    t = run.t0 + k * run.T
    if sample == "average" and k > 0:
        row = run.per[k - 1]
        x, v_out, v_pv, i_pv = row[:6], row[6], row[7], row[8]
    else:
        c = run.carry
        x, v_out, v_pv, i_pv = c[:6], c[K.C_VOUT], c[K.C_VPV], c[K.C_U]
    return Measurement(t_s=t, v_ref_V=float(VR[k]), v_out_V=float(v_out), v_pv_V=float(v_pv),
                       i_L1_A=float(x[1]), i_L2_A=float(x[3]), i_L3_A=float(x[4]), v_C1_V=float(x[2]),
                       v_Cin_V=float(x[0]), v_Co_V=float(x[5]), irradiance_W_m2=float(G[k]),
                       duty_applied=float(duty_prev), i_pv_A=float(i_pv), temperature_C=run.T_C)


def _closed_loop(run, controller, conv, duty0, duty, G, VR, sample, every, delay):
    offer = getattr(controller, "compiled_law", None)
    if offer is not None and type(run) is _Run and np.all(np.isfinite(VR)):
        law = offer(G, run.T_C)
        if law is not None:
            return _closed_loop_compiled(run, controller, law, conv, duty0, duty, G, VR, sample, every, delay)
    n = run.n
    d_lo, d_hi = conv.d_min, conv.d_max
    pending: deque = deque()
    current = duty0
    controller.reset(_measurement(run, 0, G, VR, sample, duty0), duty0)
    k = 0
    while k < n:
        if k % every == 0:
            m = _measurement(run, k, G, VR, sample, duty[k - 1] if k > 0 else duty0)
            d = controller.step(m)
            try:
                d = float(d)
            except (TypeError, ValueError) as err:
                raise ParameterError(f"controller returned {d!r} at t = {m.t_s:.9g} s; expected a "
                                     "float duty") from err
            if not math.isfinite(d):
                raise SimulationDiverged(f"controller returned duty = {d} at t = {m.t_s:.9g} s; state "
                                         f"{run._state_text()}, v_out = {m.v_out_V:.6g} V")
            pending.append((k + delay, min(max(d, d_lo), d_hi)))
        while pending and pending[0][0] <= k:
            current = pending.popleft()[1]
        nxt = min(n, (k // every + 1) * every)
        if pending:
            nxt = min(nxt, pending[0][0])
        duty[k:nxt] = current
        run.advance(nxt - k)
        k = nxt


def _closed_loop_compiled(run, controller, law, conv, duty0, duty, G, VR, sample, every, delay):
    """The loop of :func:`_closed_loop` in compiled code (:mod:`workbench.sim.closed_loop`)."""
    controller.reset(_measurement(run, 0, G, VR, sample, duty0), duty0)
    pos = closed_loop.LoopState(duty0, every, delay)
    avg = sample == "average"
    slices = closed_loop.Slices()  # slices of about SLICE_S, the main thread free for a signal
    while pos.k < run.n:
        _sets, _idx, hi = run._sets_at(pos.k)
        k = pos.k
        closed_loop.call_released(
            law.driver, slices.stop(k, hi), run.n, pos.pos, pos.pend_k, pos.pend_d, law.params, law.state, VR,
            law.aux, avg, every, delay, conv.d_min, conv.d_max, run.t0, run.T, run.n_grid, duty, run._idx, run._lo,
            run._sets, run.proj, run.pvp, run.carry, run.full_from, run.rec, run.raw_f, run.raw_i, run.cnt,
            run.per, run.status)
        slices.ran(pos.k - k)
        run.k = pos.k
        run._handle_status()


def _result(run: _Run, G, VR, R, n_grid) -> SwitchedResult:
    n = run.n
    c = run.carry
    t_end = run.t0 + n * run.T
    if run.rec:
        if int(run.cnt[0]) >= run.raw_f.shape[0]:
            run._grow()
        m = int(run.cnt[0])
        run.raw_f[m, K.R_T] = t_end  # the final state closes the record
        run.raw_f[m, K.R_X:K.R_X + 6] = c[:6]
        run.raw_f[m, [K.R_VOUT, K.R_VPV, K.R_IPV]] = c[[K.C_VOUT, K.C_VPV, K.C_U]]
        run.raw_i[m] = (int(c[K.C_MODE]), n - 1)
        rf, ri = run.raw_f[:m + 1], run.raw_i[:m + 1]
    else:
        rf = np.empty((0, K.N_RAW))
        ri = np.empty((0, 2), dtype=np.int64)
    pk = ri[:, 1]
    per = run.per
    period = PeriodAverages(
        t_s=run.t0 + np.arange(n) * run.T, x=per[:, :6], v_out_V=per[:, 6], v_pv_V=per[:, 7],
        i_pv_A=per[:, 8], duty=run.duty, v_ref_V=VR, irradiance_W_m2=G, load_ohm=R, x_start=per[:, 9:15],
        v_out_start_V=per[:, 15], v_pv_start_V=per[:, 16], i_pv_start_A=per[:, 17])
    return SwitchedResult(
        t_s=rf[:, K.R_T], x=rf[:, K.R_X:K.R_X + 6], v_out_V=rf[:, K.R_VOUT], v_pv_V=rf[:, K.R_VPV],
        i_pv_A=rf[:, K.R_IPV], duty=run.duty[pk], v_ref_V=VR[pk], irradiance_W_m2=G[pk],
        mode=ri[:, 0].astype(np.int8), period=period, x_end=c[:6].copy(), t_end_s=t_end,
        samples_per_period=n_grid, t_sw_s=run.T)


# ---------------------------------------------------------------------------------------------
# periodic steady state
# ---------------------------------------------------------------------------------------------

def period_map(plant: Plant, duty: float, irradiance: float, x, temperature_C: float | None = None,
               R_load: float | None = None, *, n_periods: int = 1, samples_per_period: int = 20) -> np.ndarray:
    """State after ``n_periods`` switching periods at constant duty from ``x`` (start of a period)."""
    duty = check_duty("duty", duty)
    T_C = plant.load.temperature_C if temperature_C is None else temperature_C
    R = plant.load.R_load if R_load is None else R_load
    return _PeriodMap(plant, duty, irradiance, T_C, R, samples_per_period)(np.asarray(x, float), n_periods)


class _PeriodMap:
    def __init__(self, plant, duty, G, T_C, R, n_grid):
        conv = plant.converter
        self.T, self.n_grid = conv.t_sw, n_grid
        self.sets, _ = _sets(conv, n_grid).records([float(R)])
        self.pvp = _pv_rows(plant, float(G), float(T_C))
        self.proj = _projection(conv)
        self.d = min(max(float(duty), conv.d_min), conv.d_max)

    def __call__(self, x, n=1):
        carry = np.zeros(K.N_CARRY)
        K.initial_carry(self.sets[0], np.ascontiguousarray(x, dtype=float), self.pvp[0], carry)
        status = np.zeros(K.N_STATUS)
        cnt = np.zeros(1, dtype=np.int64)
        duty = np.full(n, self.d)
        idx = np.zeros(n, dtype=np.int64)
        pvp = np.ascontiguousarray(np.repeat(self.pvp, n, axis=0))
        per = np.empty((n, K.N_PER))
        raw_f = np.empty((1, K.N_RAW))
        raw_i = np.empty((1, 2), dtype=np.int64)
        done = K.run_periods(0, n, 0.0, self.T, self.n_grid, duty, idx, self.sets, self.proj, pvp,
                             carry, 0, False, raw_f, raw_i, cnt, per, status)
        if done < n:
            raise SimulationDiverged(f"period map failed at t = {status[1]:.9g} s from x = {x} "
                                     f"(status {int(status[0])})")
        return carry[:6].copy()


def periodic_steady_state(plant: Plant, duty: float, irradiance: float, temperature_C: float | None = None,
                          R_load: float | None = None, *, samples_per_period: int = 20, tol: float = 1e-9,
                          max_iter: int = 40, x_guess=None) -> np.ndarray:
    """State at the start of a period of the periodic steady state at constant duty (shooting).

    Newton on ``P(x) - x = 0`` for the one-period map ``P`` with a finite-difference Jacobian,
    started from the averaged steady state (:func:`workbench.model.operating.steady_state_at_duty`);
    when that fails (no averaged steady state, or Newton does not converge) the circuit is settled
    over many periods first and Newton restarted from there.

    Parameters
    ----------
    plant : Plant
    duty : float
        Duty ratio [-] in [0, 1) (saturated to the converter limits like in :func:`simulate`).
    irradiance : float
        [W/m2].
    temperature_C, R_load : float, optional
        Cell temperature [degC] and load [ohm]; default the plant's.
    tol : float
        Convergence: ``|P(x)_i - x_i| <= tol * max(|x_i|, 1e-3 max|x|)`` for every state.
    x_guess : array (6,), optional
        Initial guess instead of the averaged steady state (for example for a point left of the
        module's maximum power point, which :func:`~workbench.model.operating.steady_state_at_duty`
        does not cover).

    Returns
    -------
    ndarray (6,)
        The state at the period start (gate edge) [V, A].

    Raises
    ------
    SolverFailed
        If no periodic steady state is found.
    """
    from ..model.operating import steady_state_at_duty

    duty = check_duty("duty", duty)
    G = check_range("irradiance", irradiance, 0.0, 1500.0, "W/m2")
    T_C = plant.load.temperature_C if temperature_C is None else temperature_C
    T_C = check_range("temperature_C", T_C, -40.0, 100.0, "degC")
    R = plant.load.R_load if R_load is None else R_load
    R = check_range("R_load", R, 0.0, None, "ohm", low_inclusive=False)
    pmap = _PeriodMap(plant, duty, G, T_C, R, _as_int("samples_per_period", samples_per_period, 1, 1000))
    if x_guess is not None:
        x = _check_state("x_guess", x_guess)
    else:
        try:
            x = np.asarray(steady_state_at_duty(plant, pmap.d, G, T_C, R)[0], dtype=float)
        except (InfeasibleOperatingPoint, SolverFailed):
            x = None
    if x is not None:
        x = _shoot(pmap, x, tol, max_iter)
        if x is not None:
            return x
    # fallback: settle from the averaged guess or from zeros, then shoot again
    xs = np.zeros(N_STATES)
    last = None
    for _ in range(60):
        xs = pmap(xs, 500)
        if last is not None and np.max(np.abs(xs - last)) <= 1e-6 * max(np.max(np.abs(xs)), 1.0):
            break
        last = xs
    x = _shoot(pmap, xs, tol, max_iter)
    if x is None:
        raise SolverFailed(f"no periodic steady state found at duty = {duty:g}, G = {G:g} W/m2, "
                           f"R = {R:g} ohm (shooting did not converge to {tol:g})")
    return x


def _converged(F, x, tol):
    scale = np.maximum(np.abs(x), 1e-3 * max(np.max(np.abs(x)), 1e-12))
    return bool(np.all(np.abs(F) <= tol * scale))


def _shoot(pmap, x, tol, max_iter):
    x = x.copy()
    for _ in range(max_iter):
        try:
            px = pmap(x)
        except SimulationDiverged:
            return None
        F = px - x
        if _converged(F, x, tol):
            return px
        J = np.empty((N_STATES, N_STATES))
        for j in range(N_STATES):
            dx = 1e-6 * max(abs(x[j]), 1e-2 * max(np.max(np.abs(x)), 1.0))
            xp = x.copy()
            xp[j] += dx
            J[:, j] = (pmap(xp) - px) / dx
        try:
            step = np.linalg.solve(J - np.eye(N_STATES), -F)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(step)):
            return None
        x = x + step
    return None
