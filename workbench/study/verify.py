"""Closed-loop verification of a controller on the switched simulation of a scenario.

Every controller of the workbench is judged here the same way: the scenario's profiles drive the
switched simulator (:func:`workbench.sim.switched.simulate`), the per-period averages of the output
are cut into segments (one per scenario segment) and measured with :mod:`workbench.sim.metrics`.
Each segment is first checked with the operating-point solver: a reference the module cannot
supply (for example 250 V at 500 W/m2 across 445 ohm) is marked power-limited and judged on the
highest reachable voltage, and on whether the PV voltage collapses (falls far left of the
maximum power point, where the module turns into a current source and the output sags).
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.io import atomic_path, atomic_write_json
from ..core.validation import CONTROLLER, MAPPING, NAME_OR_PATH, check_args
from ..model.operating import operating_point
from ..model.plant import Plant
from ..model.pv import characteristic
from ..model.topology import N_STATES
from ..sim.averaged_loop import AveragedRun, simulate_averaged
from ..sim.metrics import SegmentMetrics, segment_metrics, tail_window
from ..sim.switched import SwitchedResult, simulate
from .registry import make_controller
from .scenarios import Scenario, load_scenario, scenario_start

__all__ = ["SegmentVerdict", "Verification", "verify", "averaged_scenario", "WAVEFORM_COLUMNS",
           "PV_COLLAPSE_FRACTION", "VERIFY_FILES"]

#: The files :meth:`Verification.write` writes (a folder output holds exactly these).
VERIFY_FILES = ("waveform.csv", "metrics.json", "run.json")

#: A segment's PV voltage is "collapsed" when its tail mean falls below this fraction of V_mp.
PV_COLLAPSE_FRACTION = 0.7

WAVEFORM_COLUMNS = ("t_s", "v_ref_V", "v_out_V", "v_pv_V", "irradiance_W_m2", "duty", "load_ohm",
                    "i_L1_A", "i_L2_A", "i_L3_A", "v_C1_V", "i_pv_A")


@dataclass(frozen=True)
class SegmentVerdict:
    """Metrics of one segment plus the power-limit judgement.

    Attributes
    ----------
    metrics : SegmentMetrics
        Transient metrics (judged on ``v_target_V``).
    reason_infeasible : str or None
        ``"power_limit"`` / ``"duty_limit"`` from the operating-point solver, None if feasible.
    v_reachable_V : float
        Highest steady output voltage at the segment's irradiance and load [V].
    v_pv_tail_V : float
        Mean PV voltage over the segment's tail [V].
    v_mp_V : float
        The module's maximum-power voltage at the segment's irradiance [V].
    pv_collapsed : bool
        Tail PV voltage below ``PV_COLLAPSE_FRACTION * v_mp_V``.
    """

    metrics: SegmentMetrics
    reason_infeasible: str | None
    v_reachable_V: float
    v_pv_tail_V: float
    v_mp_V: float
    pv_collapsed: bool

    def summary_line(self, time_digits: int = 2) -> str:
        """One human-readable line: the segment, its metrics and its verdict."""
        m = self.metrics
        fmt = lambda x: "-" if x is None else f"{x:.4f}"  # noqa: E731
        verdict = "settled" if m.settled else f"not settled ({m.reason})"
        lim = "" if m.feasible else f" [power-limited: reachable {self.v_reachable_V:.1f} V]"
        return (f"  t = {m.t_start_s:.{time_digits}f}-{m.t_end_s:.{time_digits}f} s, {m.v_ref_V:g} V, "
                f"{m.irradiance_W_m2:g} W/m2{lim}: rise {fmt(m.rise_time_s)} s, overshoot {m.overshoot_pct:.2f} % "
                f"({m.overshoot_V:.2f} V), settling {fmt(m.settling_time_s)} s, "
                f"sse {m.steady_state_error_V:.3f} V, {verdict}" + (", PV voltage collapsed" if self.pv_collapsed else ""))

    def to_dict(self) -> dict:
        d = self.metrics.to_dict()
        d.update({"reason_infeasible": self.reason_infeasible, "v_reachable_V": self.v_reachable_V,
                  "v_pv_tail_V": self.v_pv_tail_V, "v_mp_V": self.v_mp_V, "pv_collapsed": self.pv_collapsed})
        return d


@dataclass(frozen=True)
class Verification:
    """A verified closed-loop run."""

    scenario: Scenario
    controller: str
    segments: tuple
    result: SwitchedResult = field(repr=False)
    wall_s: float = 0.0

    def to_dict(self) -> dict:
        # the device level the run simulated (the switched model's, or the co-simulated netlist's)
        return {"scenario": self.scenario.name, "controller": self.controller,
                "devices": getattr(self.result, "devices", None),
                "wall_s": self.wall_s, "segments": [s.to_dict() for s in self.segments]}

    def write(self, out_dir, every: int = 1) -> tuple[Path, Path]:
        """Write ``waveform.csv`` (per-period averages, every ``every``-th period) and ``metrics.json``.

        Both atomically; the metrics are computed on every period whatever ``every`` is.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        p = self.result.period
        cols = [p.t_s, p.v_ref_V, p.v_out_V, p.v_pv_V, p.irradiance_W_m2, p.duty, p.load_ohm,
                p.state("i_L1"), p.state("i_L2"), p.state("i_L3"), p.state("v_C1"), p.i_pv_A]
        wf = out / "waveform.csv"
        with atomic_path(wf) as tmp, open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(WAVEFORM_COLUMNS)
            for row in zip(*(c[::every] for c in cols)):
                w.writerow([f"{v:.9g}" for v in row])
        metrics = atomic_write_json(out / "metrics.json", [s.to_dict() for s in self.segments])
        atomic_write_json(out / "run.json", {k: v for k, v in self.to_dict().items() if k != "segments"})
        return wf, metrics


def judge_segments(plant: Plant, scenario: Scenario, result: SwitchedResult) -> tuple:
    """Cut a run into the scenario's segments, check each with the operating-point solver, measure."""
    p = result.period
    t, v, v_pv = p.t_s + 0.5 * result.t_sw_s, p.v_out_V, p.v_pv_V  # averages belong to mid-period
    out = []
    for seg, (t0, t1) in zip(scenario.segments, scenario.segment_bounds()):
        R = plant.load.R_load if seg.load_ohm is None else seg.load_ohm
        op = operating_point(plant, seg.irradiance_W_m2, seg.v_ref_V, scenario.temperature_C, R)
        target = seg.v_ref_V if op.feasible else op.v_out_max_V
        t1 = min(t1, t[-1])
        t0 = max(t0, t[0])
        m = segment_metrics(t, v, t_start=t0, t_end=t1, v_ref=seg.v_ref_V, irradiance=seg.irradiance_W_m2,
                            v_target=target, feasible=op.feasible)
        v_pv_tail = float(np.mean(v_pv[tail_window(t, t0, t1)]))
        v_mp = characteristic(plant.pv, seg.irradiance_W_m2, scenario.temperature_C).v_mp_V
        out.append(SegmentVerdict(m, op.reason, op.v_out_max_V, v_pv_tail, v_mp,
                                  bool(v_pv_tail < PV_COLLAPSE_FRACTION * v_mp)))
    return tuple(out)


def verify(plant: Plant, scenario, controller, *, controller_name: str | None = None,
           controller_options: dict | None = None, quantisation=None, **sim_options) -> Verification:
    """Run ``controller`` on ``scenario`` on the switched simulation and judge every segment.

    Parameters
    ----------
    plant : Plant
    scenario : Scenario, str or path-like
        A scenario or the name/path of a scenario file.
    controller : str or Controller
        A registered controller name (see :mod:`workbench.study.registry`) or a controller object.
    controller_name : str, optional
        Name recorded for a controller object.
    controller_options : dict, optional
        Passed to the registry's factory with a controller name (for example ``path=`` of a
        gains file).
    quantisation : workbench.sim.quantise.Quantisation, optional
        ADC resolution per measured signal and PWM timer counts: the controller sees quantised
        measurements and its duty is rounded to timer counts in the switched simulation
        (:class:`~workbench.sim.quantise.QuantisedController`).
    **sim_options
        Passed to :func:`workbench.sim.switched.simulate` (for example ``control_every``).
    """
    from ..sim.quantise import Quantisation

    check_args("verify", plant=(plant, Plant), scenario=(scenario, (Scenario, NAME_OR_PATH)),
               controller=(controller, (str, CONTROLLER)), controller_name=(controller_name, (str, None)),
               controller_options=(controller_options, (MAPPING, None)), quantisation=(quantisation, (Quantisation, None)))
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    scn.check_plant(plant)
    if isinstance(controller, str):
        name, ctrl = controller, make_controller(controller, plant, **(controller_options or {}))
    else:
        name, ctrl = controller_name or type(controller).__name__, controller
    if quantisation is not None:
        from ..sim.quantise import QuantisedController

        ctrl = QuantisedController(ctrl, quantisation, plant.converter.f_sw)
    prof = scn.profiles(plant)
    start = scenario_start(plant, scn)
    sim_options.setdefault("x0", start.x0)
    sim_options.setdefault("duty0", start.duty0)
    t0 = time.perf_counter()
    res = simulate(plant, ctrl, t_end=scn.t_end_s, irradiance=prof["irradiance"], v_ref=prof["v_ref"],
                   load=prof["load"], temperature_C=scn.temperature_C, record_raw=False, **sim_options)
    wall = time.perf_counter() - t0
    return Verification(scn, name, judge_segments(plant, scn, res), res, wall)


def averaged_scenario(plant: Plant, scenario, controller, *, controller_options: dict | None = None,
                      **options) -> AveragedRun:
    """Run ``controller`` on ``scenario`` in the averaged closed loop (:func:`workbench.sim.averaged_loop.simulate_averaged`).

    The quick large-signal counterpart of :func:`verify`: the same profiles and the same initial
    condition (:func:`~workbench.study.scenarios.scenario_start`; a steady start is the averaged
    equilibrium at the steady duty), without switching ripple or discontinuous conduction.

    Parameters
    ----------
    plant : Plant
    scenario : Scenario, str or path-like
        A scenario or the name/path of a scenario file.
    controller : str or Controller
        A registered controller name or a controller object.
    controller_options : dict, optional
        Passed to the registry's factory with a controller name.
    **options
        Passed to :func:`~workbench.sim.averaged_loop.simulate_averaged` (``control_every``,
        ``substeps``, ...; ``x0`` or ``duty0`` replace the scenario's start).

    Returns
    -------
    AveragedRun
        Per-period samples at the period starts.
    """
    check_args("averaged_scenario", plant=(plant, Plant), scenario=(scenario, (Scenario, NAME_OR_PATH)),
               controller=(controller, (str, CONTROLLER)), controller_options=(controller_options, (MAPPING, None)))
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    scn.check_plant(plant)
    ctrl = (make_controller(controller, plant, **(controller_options or {})) if isinstance(controller, str)
            else controller)
    prof = scn.profiles(plant)
    start = scenario_start(plant, scn)
    options.setdefault("x0", np.zeros(N_STATES) if start.x0 is None else None)  # None: the equilibrium at duty0
    options.setdefault("duty0", start.duty0)
    return simulate_averaged(plant, ctrl, t_end=scn.t_end_s, irradiance=prof["irradiance"], v_ref=prof["v_ref"],
                             load=prof["load"], temperature_C=scn.temperature_C, **options)
