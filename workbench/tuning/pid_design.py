"""PID tuning over the operating envelope by convex-concave optimisation, and a classical baseline.

For a fixed derivative filter ``Tf`` the sampled loop at every grid point is affine in the gains
``k = (kp, ki, kd)``: ``L = P (kp + ki dt z/(z-1) + kd (z-1)/((Tf+dt) z - Tf))`` with ``P`` the exact
sampled plant (:mod:`workbench.tuning.margins`).  :func:`workbench.tuning.convex_concave.convex_concave`
maximises ``ki`` with the margin requirements of the spec at every point and frequency; ``Tf`` is
chosen by an outer search over candidates.  The result is checked by an independent margin
computation (:func:`workbench.tuning.margin_table.margin_table`: dense sweep, root finding, exact
closed-loop poles) on the design grid and on a denser validation grid; failing validation points
join the design grid and the design is repeated.  The reference path (set-point weight, slew
limit) does not change the margins and is chosen on the closed-loop step response.
"""

from __future__ import annotations

import copy
import json
import math
import time
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import control
import numpy as np

from ..controllers.pid import PIDGains, PVGuard, pid_feedback_tf
from ..core.errors import ModelFileError, ParameterError
from ..core.validation import CALLABLE, ITERABLE, check_args
from ..model.linear import linearise, linearise_at
from ..model.operating import operating_point, steady_state_at_pv_voltage
from ..model.plant import Plant
from ..model.pv import characteristic
from .convex_concave import convex_concave
from .lsim import discrete_response
from .margin_table import MarginTable, envelope_grid, margin_table
from .margins import MarginSpec, loop_margins, sampled_plant

__all__ = ["PIDSpec", "load_spec", "SpecInfeasible", "PIDDesign", "design_pid", "choose_setpoint_weight",
           "guard_temperatures", "guard_linearisations", "design_guard", "amigo_baseline", "linear_step_response", "tradeoff"]


class SpecInfeasible(ParameterError):
    """No gains meet the margin specification with the required speed.

    Attributes
    ----------
    binding : tuple of Binding
        The constraints that bind at the best design found.
    """

    def __init__(self, message: str, binding: tuple = ()):
        super().__init__(message)
        self.binding = binding


@dataclass(frozen=True)
class PIDSpec:
    """What the PID design must achieve (read from ``workbench/data/designs/pid_spec.toml``).

    Parameters
    ----------
    margins : MarginSpec
        Phase margin [deg], gain margin [dB], peak sensitivity at every grid point.
    irradiances, v_refs, load_factors : tuple of float
        Design grid [W/m2], [V], [-] (only the feasible points are used).
    validation_irradiances, validation_v_refs, validation_load_factors : tuple of float
        Denser grid checked after the design (empty: no validation).
    max_refinements : int
        How often failing validation points may join the design grid.
    structure : str
        ``"pid"`` or ``"pi"``.
    derivative_filter_samples : tuple of float
        Candidates for ``Tf`` in control samples.
    periods_per_sample, delay_periods : int
        Control sampling and computation delay [switching periods].
    setpoint_weight : float or None
        ``b`` of the proportional term [-] (shapes the reference response only); None (``"auto"``
        in the file): the ``b`` in 0, 0.1, ..., 1 with the shortest 2 % settling of a small
        reference step at 1000 W/m2, 250 V on the linear loop, among those overshooting < 5 %.
    slew_V_per_s, slew_up_V_per_s : float or None
        Rate limits of a falling and a rising reference [V/s] (reference response only).
    lead_V : float or None
        How far the rate-limited reference may run ahead of the output [V] (reference response only).
    discharge_V : float or None
        Threshold of the discharge mode of a large downward step [V] (reference response only;
        :class:`workbench.controllers.pid.PIDGains`).
    anti_windup : str
        ``"clamping"`` or ``"back-calculation"``.
    min_crossover_hz : float
        Slowest acceptable gain crossover over the grid [Hz]; below it the spec is infeasible.
    max_hf_gain_per_V : float or None
        Upper bound on ``|C(z=-1)|`` [1/V] (noise gain at the Nyquist frequency), None: none.
    n_frequencies : int
        Frequencies of the design sweep (log-spaced, ``w_min_rad_s`` to Nyquist).
    w_min_rad_s : float
        Lowest design frequency [rad/s].
    max_iterations : int
        Convex-concave iterations per filter candidate.
    guard_v_pv_fraction : float
        PV-voltage floor of the guard over the module's maximum-power voltage at the measured
        irradiance and temperature [-].
    guard_headroom, guard_band_V, guard_tt_s : float
        The guard's cap above the applied duty while out of control [-], the PV-voltage band over
        which it closes [V] and its tracking time [s] (:class:`workbench.controllers.pid.PVGuard`).
    """

    margins: MarginSpec = field(default_factory=MarginSpec)
    irradiances: tuple = (200.0, 400.0, 600.0, 800.0, 1000.0)
    v_refs: tuple = (150.0, 200.0, 250.0, 300.0)
    load_factors: tuple = (0.5, 1.0, 2.0)
    validation_irradiances: tuple = ()
    validation_v_refs: tuple = ()
    validation_load_factors: tuple = ()
    max_refinements: int = 3
    structure: str = "pid"
    derivative_filter_samples: tuple = (1.0, 2.0, 4.0, 8.0)
    periods_per_sample: int = 1
    delay_periods: int = 1
    setpoint_weight: float | None = None
    slew_V_per_s: float | None = None
    slew_up_V_per_s: float | None = None
    lead_V: float | None = None
    discharge_V: float | None = None
    anti_windup: str = "clamping"
    min_crossover_hz: float = 1.0
    max_hf_gain_per_V: float | None = None
    n_frequencies: int = 500
    w_min_rad_s: float = 1.0
    max_iterations: int = 60
    guard_v_pv_fraction: float = 0.99
    guard_headroom: float = 0.1
    guard_band_V: float = 10.0
    guard_tt_s: float = 1e-3

    def __post_init__(self):
        if self.structure not in ("pid", "pi"):
            raise ParameterError(f"structure = {self.structure!r} is unknown; allowed: 'pid', 'pi'")
        if not self.derivative_filter_samples or any(not (x > 0) for x in self.derivative_filter_samples):
            raise ParameterError("derivative_filter_samples must be a non-empty list of values > 0")
        for name in ("periods_per_sample", "n_frequencies", "max_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ParameterError(f"{name} must be an integer >= 1, got {v!r}")
        if self.n_frequencies < 20:
            raise ParameterError(f"n_frequencies must be >= 20, got {self.n_frequencies}")
        if self.setpoint_weight is not None and not (0.0 <= self.setpoint_weight <= 1.0):
            raise ParameterError(f"setpoint_weight = {self.setpoint_weight} is out of range: allowed [0, 1]")
        if not (self.min_crossover_hz >= 0.0):
            raise ParameterError(f"min_crossover_hz must be >= 0 Hz, got {self.min_crossover_hz}")
        if self.max_hf_gain_per_V is not None and not (self.max_hf_gain_per_V > 0):
            raise ParameterError(f"max_hf_gain_per_V must be > 0 (1/V), got {self.max_hf_gain_per_V}")
        PIDGains(kp=0.0, ki=0.0, b=1.0 if self.setpoint_weight is None else self.setpoint_weight, slew_V_per_s=self.slew_V_per_s,
                 slew_up_V_per_s=self.slew_up_V_per_s, anti_windup=self.anti_windup, lead_V=self.lead_V,
                 discharge_V=self.discharge_V)  # validates the reference-path options
        PVGuard(1.0, 0.0, 1.0, self.guard_headroom, self.guard_band_V, self.guard_tt_s)
        if not (0.5 < self.guard_v_pv_fraction <= 1.0):
            raise ParameterError(f"guard_v_pv_fraction = {self.guard_v_pv_fraction} is out of range: allowed (0.5, 1]")

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "margins"}
        d["margins"] = self.margins.to_dict()
        return d


_SPEC_KEYS = {
    "margins": {"phase_margin_min_deg", "gain_margin_min_db", "ms_max", "mt_max"},
    "envelope": {"irradiance_W_m2", "v_ref_V", "load_factor"},
    "validation": {"irradiance_W_m2", "v_ref_V", "load_factor", "max_refinements"},
    "controller": {"structure", "derivative_filter_samples", "periods_per_sample", "delay_periods",
                   "setpoint_weight", "slew_V_per_s", "slew_up_V_per_s", "lead_V", "discharge_V", "anti_windup",
                   "max_hf_gain_per_V"},
    "requirement": {"min_crossover_hz"},
    "solver": {"n_frequencies", "w_min_rad_s", "max_iterations"},
    "guard": {"v_pv_fraction", "headroom", "band_V", "tracking_time_s"},
}


def _weight(value):
    if value == "auto":
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"setpoint_weight must be a number in [0, 1] or \"auto\", got {value!r}")
    return float(value)


def load_spec(path) -> PIDSpec:
    """Read a PID specification file (TOML; strict keys, units in the key names).

    Raises
    ------
    ModelFileError
        Missing file, bad TOML, unknown table or key (the message names them).
    ParameterError
        A value out of range.
    """
    from ..core.targets import note_input

    path = Path(path)
    note_input(path)
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError as err:
        raise ModelFileError(f"{path}: specification file not found") from err
    except IsADirectoryError as err:
        raise ModelFileError(f"{path}: specification file is a folder, not a file") from err
    except UnicodeDecodeError as err:
        raise ModelFileError(f"{path}: not valid TOML (not UTF-8 text, byte {err.start})") from err
    except tomllib.TOMLDecodeError as err:
        raise ModelFileError(f"{path}: not valid TOML ({err})") from err
    except OSError as err:
        raise ModelFileError(f"{path}: cannot read the specification file ({err.strerror or err})") from err
    unknown = sorted(set(data) - set(_SPEC_KEYS) - {"meta"})
    if unknown:
        raise ModelFileError(f"{path}: unknown table(s) {', '.join(unknown)}; allowed: {', '.join(_SPEC_KEYS)}")
    for table in _SPEC_KEYS:
        if not isinstance(data.get(table, {}), dict):
            raise ModelFileError(f"{path}: {table} = {data[table]!r} must be a table [{table}] of keys")
    for table, keys in _SPEC_KEYS.items():
        bad = sorted(set(data.get(table, {})) - keys)
        if bad:
            raise ModelFileError(f"{path} [{table}]: unknown key(s) {', '.join(bad)}; allowed: {', '.join(sorted(keys))}")
    m, e = data.get("margins", {}), data.get("envelope", {})
    v, c = data.get("validation", {}), data.get("controller", {})
    r, s, g = data.get("requirement", {}), data.get("solver", {}), data.get("guard", {})
    tup = lambda x: tuple(float(a) for a in x)  # noqa: E731
    d = PIDSpec()
    try:
        margins = MarginSpec(m.get("phase_margin_min_deg", d.margins.pm_min_deg),
                             m.get("gain_margin_min_db", d.margins.gm_min_db),
                             m.get("ms_max", d.margins.ms_max), m.get("mt_max", d.margins.mt_max))
        return PIDSpec(
            margins=margins,
            irradiances=tup(e.get("irradiance_W_m2", d.irradiances)),
            v_refs=tup(e.get("v_ref_V", d.v_refs)),
            load_factors=tup(e.get("load_factor", d.load_factors)),
            validation_irradiances=tup(v.get("irradiance_W_m2", ())),
            validation_v_refs=tup(v.get("v_ref_V", ())),
            validation_load_factors=tup(v.get("load_factor", ())),
            max_refinements=int(v.get("max_refinements", d.max_refinements)),
            structure=c.get("structure", d.structure),
            derivative_filter_samples=tup(c.get("derivative_filter_samples", d.derivative_filter_samples)),
            periods_per_sample=c.get("periods_per_sample", d.periods_per_sample),
            delay_periods=c.get("delay_periods", d.delay_periods),
            setpoint_weight=_weight(c.get("setpoint_weight", "auto")),
            slew_V_per_s=c.get("slew_V_per_s", d.slew_V_per_s),
            slew_up_V_per_s=c.get("slew_up_V_per_s", d.slew_up_V_per_s),
            lead_V=c.get("lead_V", d.lead_V),
            discharge_V=c.get("discharge_V", d.discharge_V),
            anti_windup=c.get("anti_windup", d.anti_windup),
            max_hf_gain_per_V=c.get("max_hf_gain_per_V", d.max_hf_gain_per_V),
            min_crossover_hz=float(r.get("min_crossover_hz", d.min_crossover_hz)),
            n_frequencies=s.get("n_frequencies", d.n_frequencies),
            w_min_rad_s=float(s.get("w_min_rad_s", d.w_min_rad_s)),
            max_iterations=s.get("max_iterations", d.max_iterations),
            guard_v_pv_fraction=float(g.get("v_pv_fraction", d.guard_v_pv_fraction)),
            guard_headroom=float(g.get("headroom", d.guard_headroom)),
            guard_band_V=float(g.get("band_V", d.guard_band_V)),
            guard_tt_s=float(g.get("tracking_time_s", d.guard_tt_s)),
        )
    except (TypeError, ValueError) as err:
        if isinstance(err, ParameterError):
            raise ParameterError(f"{path}: {err}") from err
        raise ModelFileError(f"{path}: bad value ({err})") from err


# ---------------------------------------------------------------------------------------------
# the design


@dataclass(frozen=True)
class PIDDesign:
    """An optimised PID and its independent check.

    Attributes
    ----------
    gains : PIDGains
    spec : PIDSpec
    table : MarginTable
        Independent margins at every design-grid point.
    validation : MarginTable or None
        Independent margins on the validation grid.
    candidates : tuple of dict
        ``ki`` and gains for every derivative-filter candidate.
    binding : tuple of Binding
        Active constraints of the chosen design.
    refinements : int
        Validation points added to the design grid.
    elapsed_s : float
    """

    gains: PIDGains
    spec: PIDSpec
    table: MarginTable = field(repr=False)
    validation: MarginTable | None = field(repr=False)
    candidates: tuple = field(repr=False)
    binding: tuple = ()
    refinements: int = 0
    elapsed_s: float = 0.0

    def summary(self) -> dict:
        """Gains and worst-case margins (what ``workbench tune-pid --json`` prints)."""
        g = self.gains
        w = self.table.worst()
        out = {"kp": g.kp, "ki": g.ki, "kd": g.kd, "tf_s": g.tf_s, "b": g.b,
               "periods_per_sample": g.periods_per_sample, "structure": self.spec.structure}
        out.update(w)
        if self.validation is not None:
            out["validation"] = {k: v for k, v in self.validation.worst().items()}
        out["binding"] = [str(b) for b in self.binding]
        out["spec"] = self.spec.margins.to_dict()
        return out


def _response_function(lins, f_sw, spec: PIDSpec, channel: int = 0, sign: float = 1.0):
    """``omega -> (n_points, n_freq)`` responses of one duty channel of the sampled plants."""
    plants = [sampled_plant(lin, f_sw, periods_per_sample=spec.periods_per_sample,
                            delay_periods=spec.delay_periods) for lin in lins]
    return lambda w: sign * np.array([sp.frequency_response(w)[channel] for sp in plants])


def _design_grid(grid, plant, spec, omega, dt, progress):
    P = _response_function([pt.lin for pt in grid], plant.converter.f_sw, spec)
    labels = [pt.label for pt in grid]
    cands = []
    tfs = [1.0] if spec.structure == "pi" else spec.derivative_filter_samples
    for n_tf in tfs:
        res = convex_concave(P, omega, dt, spec.margins, tf_s=n_tf * dt, structure=spec.structure,
                             labels=labels, max_iterations=spec.max_iterations,
                             max_hf_gain_per_V=spec.max_hf_gain_per_V)
        cands.append(res)
        if progress:
            progress(f"Tf = {n_tf:g} samples: kp = {res.gains[0]:.4g}, ki = {res.gains[1]:.4g}, "
                     f"kd = {res.gains[2]:.4g} ({res.iterations} iterations)")
    return max(cands, key=lambda r: r.gains[1]), cands


def _validation_grid(plant, spec):
    if not (spec.validation_irradiances and spec.validation_v_refs and spec.validation_load_factors):
        return ()
    return envelope_grid(plant, spec.validation_irradiances, spec.validation_v_refs,
                         spec.validation_load_factors)


_BACKOFF = (0.25, 0.1, 0.99)
"""Design back-off: phase margin +0.25 deg, gain margin +0.1 dB, ``Ms - 1`` times 0.99."""


def design_pid(plant: Plant, spec: PIDSpec | None = None, *, grid=None, progress=None) -> PIDDesign:
    """Tune the PID over the envelope grid of ``spec`` and check it independently.

    Parameters
    ----------
    plant : Plant
    spec : PIDSpec, optional
        Default :class:`PIDSpec()` (PM >= 45 deg, GM >= 6 dB, Ms <= 1.7).
    grid : sequence of EnvelopePoint, optional
        Design grid; default the feasible points of the spec's grid.
    progress : callable, optional
        Called with one-line progress messages (scripts print them to stderr).

    Returns
    -------
    PIDDesign

    Raises
    ------
    ParameterError
        If the grid has no feasible point.
    SpecInfeasible
        If the best design's slowest gain crossover is below ``spec.min_crossover_hz`` or the
        independent check keeps failing (the message names the binding constraints and points).
    SolverFailed
        If a linear program fails.
    """
    check_args("design_pid", plant=(plant, Plant), spec=(spec, (PIDSpec, None)), grid=(grid, (ITERABLE, None)),
               progress=(progress, (CALLABLE, None)))
    spec = PIDSpec() if spec is None else spec
    t0 = time.perf_counter()
    f_sw = plant.converter.f_sw
    dt = spec.periods_per_sample / f_sw
    omega = np.logspace(math.log10(spec.w_min_rad_s), math.log10(math.pi / dt), spec.n_frequencies)
    grid = tuple(envelope_grid(plant, spec.irradiances, spec.v_refs, spec.load_factors) if grid is None else grid)
    if not grid:
        raise ParameterError("the design grid is empty")
    vgrid = _validation_grid(plant, spec)
    m0 = spec.margins  # the LP works with a small back-off that the sampled sweep may eat
    tight = MarginSpec(min(m0.pm_min_deg + _BACKOFF[0], 89.0), m0.gm_min_db + _BACKOFF[1],
                       1.0 + (m0.ms_max - 1.0) * _BACKOFF[2],
                       None if m0.mt_max is None else 1.0 + (m0.mt_max - 1.0) * _BACKOFF[2])
    refinements = 0
    while True:
        best, cands = _design_grid(grid, plant, replace(spec, margins=tight), omega, dt, progress)
        kp, ki, kd = (float(v) for v in best.gains)
        gains = PIDGains(kp=kp, ki=ki, kd=kd, tf_s=best.tf_s, b=1.0,
                         slew_V_per_s=spec.slew_V_per_s, slew_up_V_per_s=spec.slew_up_V_per_s, lead_V=spec.lead_V,
                         discharge_V=spec.discharge_V, anti_windup=spec.anti_windup,
                         periods_per_sample=spec.periods_per_sample)
        kw = dict(f_sw_hz=f_sw, periods_per_sample=spec.periods_per_sample, delay_periods=spec.delay_periods)
        ctl = pid_feedback_tf(gains, dt)
        table = margin_table(grid, ctl, **kw)
        bad = [r for r in table.rows if r.margins.violations(spec.margins)]
        if not bad and vgrid:
            vtable = margin_table(vgrid, ctl, **kw)
            bad = [r for r in vtable.rows if r.margins.violations(spec.margins)]
        else:
            vtable = None
        if not bad:
            break
        if refinements >= spec.max_refinements:
            msg = "; ".join(f"{r.point.label}: {', '.join(r.margins.violations(spec.margins))}" for r in bad[:5])
            raise SpecInfeasible(f"the design fails the independent margin check after {refinements} "
                                 f"refinements: {msg}", best.binding)
        refinements += 1
        known = {(p.irradiance_W_m2, p.v_ref_V, p.load_factor) for p in grid}
        new = [r.point for r in bad if (r.point.irradiance_W_m2, r.point.v_ref_V, r.point.load_factor) not in known]
        if not new:  # the sweep between design frequencies missed a dip: tighten slightly
            m = tight
            tight = MarginSpec(min(m.pm_min_deg + 0.5, 89.0), m.gm_min_db + 0.2, 1.0 + (m.ms_max - 1.0) * 0.98,
                               None if m.mt_max is None else 1.0 + (m.mt_max - 1.0) * 0.98)
        grid = grid + tuple(new)
        if progress:
            progress(f"refinement {refinements}: {len(new)} validation point(s) added, "
                     f"{len(bad)} failing")
    b = spec.setpoint_weight if spec.setpoint_weight is not None else choose_setpoint_weight(plant, gains, grid)
    gains = replace(gains, b=b)
    slowest = table.worst()["slowest_crossover_rad_s"]
    if not (slowest >= 2 * math.pi * spec.min_crossover_hz):
        raise SpecInfeasible(
            f"the margin spec (PM >= {spec.margins.pm_min_deg:g} deg, GM >= {spec.margins.gm_min_db:g} dB, "
            f"Ms <= {spec.margins.ms_max:g}) allows a slowest crossover of only "
            f"{slowest / (2 * math.pi):.3g} Hz < {spec.min_crossover_hz:g} Hz required: "
            + "; ".join(str(b) for b in best.binding), best.binding)
    cand = tuple({"tf_s": c.tf_s, "kp": float(c.gains[0]), "ki": float(c.gains[1]), "kd": float(c.gains[2]),
                  "iterations": c.iterations} for c in cands)
    return PIDDesign(gains, spec, table, vtable, cand, best.binding, refinements, time.perf_counter() - t0)


def choose_setpoint_weight(plant: Plant, gains: PIDGains, grid=(), *, overshoot_max_pct: float = 5.0) -> float:
    """Set-point weight with the fastest small reference step (2 % band) and < 5 % overshoot.

    Judged on the linear sampled loop at 1000 W/m2, 250 V and the nominal load (or the first grid
    point if that is not feasible); ``b`` in 0, 0.1, ..., 1.  If no ``b`` keeps the overshoot below
    the limit (a loop with a high resonance peak ``Mt``), the one with the least overshoot.
    """
    from ..sim.metrics import segment_metrics

    lin = linearise(plant, 1000.0, 250.0)
    if not lin.op.feasible and grid:
        lin = grid[0].lin
    scores = []
    for b in np.linspace(0.0, 1.0, 11):
        t, y, _ = linear_step_response(lin, replace(gains, b=float(b)), plant.converter.f_sw, t_end=0.1, duty=False)
        v = lin.op.v_out_V
        m = segment_metrics(t, v + y, t_start=0.0, t_end=float(t[-1]), v_ref=v + 1.0, band=0.02 / (v + 1.0),
                            min_dwell_s=0.01)
        ok = m.settled and 100.0 * m.overshoot_V <= overshoot_max_pct
        scores.append((not ok, m.settling_time_s if ok else m.overshoot_V, round(float(b), 1)))
    return min(scores)[2]


# ---------------------------------------------------------------------------------------------
# PV-voltage guard


def guard_temperatures(plant: Plant) -> tuple:
    """Cell temperatures the guard is designed at: the envelope's extremes and its default [degC]."""
    env = plant.load
    return tuple(sorted({env.temperature_min_C, env.temperature_C, env.temperature_max_C}))


def guard_linearisations(plant: Plant, spec: PIDSpec, fraction: float, temperatures=None):
    """Linearisations where the guard holds ``v_pv = fraction * V_mp(G, T)`` (power-limited), per
    temperature x irradiance x load (temperatures: :func:`guard_temperatures` by default)."""
    out = []
    for T in (guard_temperatures(plant) if temperatures is None else temperatures):
        for g in spec.irradiances:
            v_floor = fraction * characteristic(plant.pv, g, T).v_mp_V
            for f in spec.load_factors:
                R = plant.load.R_load * f
                op = operating_point(plant, g, plant.load.v_ref_max * 2.0, temperature_C=T, R_load=R)  # power-limited
                x, d, v_out, i_pv = steady_state_at_pv_voltage(plant, v_floor, g, T, R)
                op = replace(op, x=np.asarray(x), duty=float(d), v_out_V=float(v_out), v_pv_V=float(v_floor),
                             i_pv_A=float(i_pv), p_pv_W=float(v_floor * i_pv), p_out_W=float(v_out ** 2 / R))
                out.append((f"{T:g} degC, {g:g} W/m2, {f:g}x load, v_pv = {v_floor:.2f} V", linearise_at(plant, op)))
    return out


def design_guard(plant: Plant, spec: PIDSpec | None = None) -> tuple[PVGuard, MarginTable | None]:
    """Tune the PV-voltage guard (a PI from ``v_pv``) with the same margins, where it is active.

    The floor follows the module: ``spec.guard_v_pv_fraction`` times the maximum-power voltage at
    the measured irradiance and temperature (a floor fixed in volts at 25 degC starves a hot
    module and lets a cold one past its maximum-power point).  The gains are designed over the
    envelope's irradiances x loads x temperatures (:func:`guard_temperatures`).  Returns the
    guard and the worst margins over its grid (a dict).
    """
    spec = PIDSpec() if spec is None else spec
    f_sw = plant.converter.f_sw
    dt = spec.periods_per_sample / f_sw
    fraction = spec.guard_v_pv_fraction
    v_min = fraction * characteristic(plant.pv, min(spec.irradiances), plant.load.temperature_C).v_mp_V
    lins = guard_linearisations(plant, spec, fraction)
    omega = np.logspace(math.log10(spec.w_min_rad_s), math.log10(math.pi / dt), spec.n_frequencies)
    P = _response_function([lin for _, lin in lins], f_sw, spec, channel=1, sign=-1.0)
    res = convex_concave(P, omega, dt, spec.margins, tf_s=dt, structure="pi",
                         labels=[lab for lab, _ in lins], max_iterations=spec.max_iterations)
    kp, ki = float(res.gains[0]), float(res.gains[1])
    if not ki > 0:
        raise SpecInfeasible("the PV-voltage guard has no integral gain meeting the margin spec: "
                             + "; ".join(str(b) for b in res.binding), res.binding)
    guard = PVGuard(v_pv_min_V=v_min, kp=kp, ki=ki, headroom=spec.guard_headroom, band_V=spec.guard_band_V,
                    tt_s=spec.guard_tt_s, v_pv_fraction=fraction)
    z = control.tf([1.0, 0.0], [1.0], dt)
    c_pv = kp + ki * dt * z / (z - 1)
    zero = control.tf([0.0], [1.0], dt)
    ms = [(lab, loop_margins(lin, zero, c_pv, f_sw_hz=f_sw, periods_per_sample=spec.periods_per_sample,
                             delay_periods=spec.delay_periods)) for lab, lin in lins]
    worst = {"worst_phase_margin_deg": min(m.pm_deg for _, m in ms),
             "worst_gain_margin_db": min((m.gm_db for _, m in ms), key=abs),
             "worst_ms": max(m.ms for _, m in ms), "all_stable": all(m.stable for _, m in ms),
             "slowest_crossover_rad_s": min(m.w_gc_low_rad_s for _, m in ms),
             "points": [{"point": lab, **{k: v for k, v in m.to_dict().items() if k != "closed_loop_poles"}}
                        for lab, m in ms]}
    return guard, worst


# ---------------------------------------------------------------------------------------------
# baseline and responses


def amigo_baseline(plant: Plant, *, irradiance: float = 1000.0, v_ref: float = 250.0) -> tuple[PIDGains, dict]:
    """Classical PI at one operating point: AMIGO rule on a first-order-plus-dead-time fit.

    The FOPDT model ``K e^{-sL}/(1 + sT)`` comes from the area method on the averaged
    duty->v_out step response (Astrom & Hagglund, *Advanced PID Control*, 2006, sec. 2.7); the
    AMIGO PI rule (ibid., sec. 7.6) gives ``kp = (0.15 + (0.35 - LT/(L+T)^2) T/L)/K`` and
    ``Ti = 0.35 L + 13 L T^2/(T^2 + 12 L T + 7 L^2)``.  Returns the gains and the fit.
    """
    lin = linearise(plant, irradiance, v_ref)
    if not lin.op.feasible:
        raise ParameterError(f"the baseline point {irradiance:g} W/m2, {v_ref:g} V is not feasible ({lin.op.reason})")
    K = lin.dc_gain()
    t = np.linspace(0.0, 0.25, 25001)
    y = np.asarray(control.step_response(lin.duty_to_vout, t).outputs, float).ravel()
    t_ar = float(np.trapezoid(K - y, t)) / K
    m = t <= t_ar
    T = math.e * float(np.trapezoid(y[m], t[m])) / K
    L = max(t_ar - T, 1e-6)
    kp = (0.15 + (0.35 - L * T / (L + T) ** 2) * T / L) / K
    Ti = 0.35 * L + 13.0 * L * T ** 2 / (T ** 2 + 12.0 * L * T + 7.0 * L ** 2)
    gains = PIDGains(kp=kp, ki=kp / Ti, kd=0.0, tf_s=1.0 / plant.converter.f_sw, b=1.0)
    return gains, {"K_V_per_duty": K, "T_s": T, "L_s": L, "Ti_s": Ti, "irradiance_W_m2": irradiance, "v_ref_V": v_ref}


def linear_step_response(lin, gains: PIDGains, f_sw_hz: float, *, step_V: float = 1.0, t_end: float = 0.05,
                         delay_periods: int = 1, duty: bool = True):
    """Reference step response of the linear sampled loop (averaged model, exact ZOH and delay).

    The reference enters through ``b kp + ki dt z/(z-1)``, the output through the whole PID.
    Returns ``(t [s], v_out deviation [V], duty deviation [-])``; with ``duty=False`` the duty's
    response is not simulated (None: half the time, for callers that judge the output only).
    """
    N = gains.periods_per_sample
    sp = sampled_plant(lin, f_sw_hz, periods_per_sample=N, delay_periods=delay_periods)
    dt = sp.dt
    z = control.tf([1.0, 0.0], [1.0], dt)
    c_r = control.ss(gains.b * gains.kp + gains.ki * dt * z / (z - 1))
    c_y = control.ss(pid_feedback_tf(gains, dt))
    P = sp.ss[0, 0]
    y_r = control.series(c_r, control.feedback(P, c_y))
    n = int(round(t_end / dt)) + 1
    t = np.arange(n) * dt
    y = discrete_response(y_r, np.full(n, step_V))
    if not duty:
        return t, y, None
    one = control.ss([], [], [], [[1.0]], dt)
    u_r = control.series(c_r, control.feedback(one, control.series(P, c_y)))
    u = discrete_response(u_r, np.full(n, step_V))
    return t, y, u


def tradeoff(plant: Plant, spec: PIDSpec, specs, *, grid=None, progress=None, memo: dict | None = None,
             workers: int = 1, scheduler: str | None = None) -> list[dict]:
    """Design for each margin spec in ``specs`` and report the achievable speed.

    Returns one dict per spec: the margins asked, gains, slowest and nominal crossover [rad/s] and
    the 2 % settling time of a small reference step at the nominal point (linear loop) [s]; a
    spec without a design gets ``"infeasible"`` and the reason.  ``memo`` (a dict shared between
    calls on the same plant and grid) keeps each row by structure, filter candidates and margins,
    so the nominal spec that several trade-off families share is designed once.  ``workers``,
    ``scheduler``: the rows' designs through :func:`workbench.core.executor.make_executor` (in
    this process by default; each design is deterministic, so the rows are the same wherever
    they run).
    """
    from ..core.executor import make_executor

    grid = tuple(envelope_grid(plant, spec.irradiances, spec.v_refs, spec.load_factors) if grid is None else grid)
    ex = make_executor(workers, scheduler)  # checks the arguments before any work
    memo = {} if memo is None else memo
    points = tuple((p.irradiance_W_m2, p.v_ref_V, p.load_factor) for p in grid)
    keys, todo = [], {}
    for ms in specs:
        s = replace(spec, margins=ms, validation_irradiances=(), max_refinements=2, min_crossover_hz=0.0)
        key = (json.dumps(s.to_dict(), sort_keys=True), points)
        keys.append(key)
        if key not in memo:
            todo.setdefault(key, s)
    try:
        if todo and ex.workers == 1 and scheduler is None:
            nominal = linearise(plant, 1000.0, 250.0)
            for key, s in todo.items():
                memo[key] = _tradeoff_row(plant, s, grid, nominal, progress)
        elif todo:
            specs_todo = list(todo.values())

            def done(k, row):
                if progress and not row["infeasible"]:
                    progress(_tradeoff_line(specs_todo[k], row))
            rows = ex.map(_tradeoff_task, [(plant, s, grid) for s in specs_todo], on_result=done)
            memo.update(zip(todo, rows))
    finally:
        ex.close()
    return [copy.deepcopy(memo[key]) for key in keys]


def _tradeoff_task(task) -> dict:
    """One row of :func:`tradeoff` in a worker (a module-level function the executor can send)."""
    plant, s, grid = task
    return _tradeoff_row(plant, s, grid, linearise(plant, 1000.0, 250.0), None)


def _tradeoff_row(plant: Plant, s: PIDSpec, grid, nominal, progress) -> dict:
    """One row of :func:`tradeoff`: the design for ``s`` on ``grid`` and its nominal reference step."""
    from ..sim.metrics import segment_metrics

    row = {"spec": s.margins.to_dict()}
    try:
        d = design_pid(plant, s, grid=grid)
    except SpecInfeasible as err:
        return dict(row, infeasible=True, reason=str(err))
    t, y, _ = linear_step_response(nominal, d.gains, plant.converter.f_sw, t_end=0.6, duty=False)
    m = segment_metrics(t, 250.0 + y, t_start=0.0, t_end=float(t[-1]), v_ref=251.0, band=0.02 / 251.0,
                        min_dwell_s=0.02)
    w = d.table.worst()
    row.update({"infeasible": False, "kp": d.gains.kp, "ki": d.gains.ki, "kd": d.gains.kd, "tf_s": d.gains.tf_s,
                "slowest_crossover_rad_s": w["slowest_crossover_rad_s"],
                "settling_time_nominal_s": m.settling_time_s, "overshoot_nominal_pct_of_step": 100 * m.overshoot_V,
                "worst": {k: w[k] for k in ("worst_phase_margin_deg", "worst_gain_margin_db", "worst_ms")}})
    if progress:
        progress(_tradeoff_line(s, row))
    return row


def _tradeoff_line(s: PIDSpec, row: dict) -> str:
    """The progress line of a designed trade-off row."""
    return f"tradeoff {s.margins}: ki = {row['ki']:.4g}, settling {row['settling_time_nominal_s']}"
