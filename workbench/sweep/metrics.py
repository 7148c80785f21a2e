"""What the sweep measures of one variant with its PID in the loop (:func:`variant_metrics`).

* the PID's worst margins over its design and validation grids, read from the independent
  margins file, and the specification's verdict (:func:`pid_metrics`);
* the paper's scenarios (:data:`PAPER_SCENARIOS`) on the switched simulation, every segment judged
  on the requirements as ``workbench falsify`` judges its cases (:func:`scenario_metrics`);
* the nominal point (:func:`nominal_point`): the efficiency and ripple of the closed loop on the
  switched simulation, and the averaged plant's linearisation there (:func:`nominal_metrics`);
* with the ``full`` steps, the study's envelope searches (:func:`falsify_summaries`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..sim.metrics import tail_window
from .results import (
    FalsifySummary,
    NominalMetrics,
    PidMetrics,
    ScenarioMetrics,
    ScenarioRun,
    SegmentResult,
    SwitchedNominal,
    VariantMetrics,
)
from .spec import log

__all__ = ["PAPER_SCENARIOS", "NOMINAL_RUN_S", "NOMINAL_WINDOW_S", "SPEC_TOLERANCE", "nominal_point", "pid_metrics",
           "scenario_metrics", "nominal_metrics", "variant_metrics", "falsify_summaries"]

#: The scenarios every variant's PID runs on the switched simulation.
PAPER_SCENARIOS = ("paper-a", "paper-b", "paper-c", "paper-d")
#: The closed loop at the nominal point: run length and the tail the efficiency is measured over [s].
NOMINAL_RUN_S, NOMINAL_WINDOW_S = 0.05, 0.02
#: Relative tolerance of the margin-spec verdict (the design holds its constraints to ~1e-9).
SPEC_TOLERANCE = 1e-6


def pid_metrics(margins_file: Path) -> PidMetrics:
    """Worst margins over the design and validation grids, and the spec's verdict.

    Parameters
    ----------
    margins_file : Path
        The study's ``pid/margins.json`` or the sweep's ``sweep/pid_margins.json``.

    Returns
    -------
    PidMetrics
        A margin written as null (an infinite one) counts as met.
    """
    from ..controllers.pid import PIDGains
    from ..tuning.margins import MarginSpec

    m = json.loads(Path(margins_file).read_text())
    spec = m["spec"]["margins"]
    grids = [w for w in (m["pid"]["worst"], m["pid"].get("validation_worst")) if w]
    all_stable = all(bool(w["all_stable"]) for w in grids)
    cross = [float(w["slowest_crossover_rad_s"]) for w in grids if w.get("slowest_crossover_rad_s") is not None]
    worst = {}
    for k, f in (("worst_phase_margin_deg", min), ("worst_gain_margin_db", min), ("worst_ms", max), ("worst_mt", max)):
        have = [w for w in grids if w.get(k) is not None]
        w = f(have, key=lambda g: float(g[k])) if have else None
        worst[k] = (float(w[k]), w.get(k + "_at")) if w else (None, None)
    tol = 1 + SPEC_TOLERANCE
    pm, gm, ms, mt = (worst[k][0] for k in ("worst_phase_margin_deg", "worst_gain_margin_db", "worst_ms", "worst_mt"))
    met = bool(all_stable and (pm is None or pm * tol >= spec["pm_min_deg"])
               and (gm is None or gm * tol >= spec["gm_min_db"])
               and ms is not None and ms <= spec["ms_max"] * tol
               and (spec.get("mt_max") is None or (mt is not None and mt <= spec["mt_max"] * tol)))
    return PidMetrics(
        gains=PIDGains(**m["pid"]["gains"]), spec=MarginSpec(**spec), n_points=sum(int(w["n_points"]) for w in grids),
        all_stable=all_stable, slowest_crossover_hz=min(cross) / (2 * math.pi) if cross else None,
        worst_phase_margin_deg=pm, worst_phase_margin_deg_at=worst["worst_phase_margin_deg"][1],
        worst_gain_margin_db=gm, worst_gain_margin_db_at=worst["worst_gain_margin_db"][1],
        worst_ms=ms, worst_ms_at=worst["worst_ms"][1], worst_mt=mt, worst_mt_at=worst["worst_mt"][1], spec_met=met)


def nominal_point(plant) -> tuple[float, float]:
    """The nominal point ``(irradiance [W/m2], reference [V])``: 1000 W/m2 and 250 V (the paper's) where the
    plant's envelope holds them, else the envelope's highest irradiance and middle reference (as the study's
    frequency-response check)."""
    e = plant.load
    g = 1000.0 if e.irradiance_min <= 1000.0 <= e.irradiance_max else e.irradiance_max
    v = 250.0 if e.v_ref_min <= 250.0 <= e.v_ref_max else 0.5 * (e.v_ref_min + e.v_ref_max)
    return g, v


def scenario_metrics(plant, gains: Path, req) -> ScenarioMetrics:
    """The paper's scenarios with the variant's PID on the switched simulation, judged on the requirements.

    Parameters
    ----------
    plant : Plant
    gains : Path
        The PID gains file.
    req : Requirements

    Returns
    -------
    ScenarioMetrics
    """
    from ..study.cases import segment_margins
    from ..study.verify import verify

    per, settling, overshoot, violations, worst = {}, [], [], {}, None
    for scn in PAPER_SCENARIOS:
        v = verify(plant, scn, "pid", controller_options={"path": gains})
        p = v.result.period
        t = p.t_s + 0.5 * v.result.t_sw_s
        segs = []
        for k, verdict in enumerate(v.segments):
            m = verdict.metrics
            where = f"{scn} #{k + 1}"
            margins = None
            if m.feasible:  # a power-limited segment has no settling time to compare (judged on its hold)
                settling.append((m.settling_time_s if m.settled else None, where))
                overshoot.append((m.overshoot_pct, where))
            if not (v.scenario.start == "steady" and k == 0):  # a steady lead-in is the initial condition
                R = v.scenario.segments[k].load_ohm or plant.load.R_load
                tail = float(np.mean(p.v_out_V[tail_window(t, m.t_start_s, m.t_end_s)]))
                sm = segment_margins(plant, verdict, tail, req, v.scenario.temperature_C, R)
                margins = {name: float(val) for name, (val, _info) in sm.items()}
                for name, (val, _info) in sm.items():
                    val = float(val) if math.isfinite(val) else -1e3
                    if val < 0:
                        violations[name] = violations.get(name, 0) + 1
                    if worst is None or val < worst[0]:
                        worst = (val, name, where)
            segs.append(SegmentResult(k + 1, m.v_ref_V, m.irradiance_W_m2, m.feasible, m.settling_time_s, m.settled,
                                      m.overshoot_pct, m.steady_state_error_V, margins))
        per[scn] = ScenarioRun(v.wall_s, tuple(segs))
        log(f"{plant.converter.name}: {scn} in {v.wall_s:.1f} s on the switched simulation")
    unsettled = [w for ts, w in settling if ts is None]
    if unsettled:
        ts = (None, unsettled[0])
    else:
        ts = max(settling, default=(None, None))
    ov = max(overshoot, default=(None, None))
    return ScenarioMetrics(
        worst_settling_s=ts[0], worst_settling_at=ts[1], all_settled=not unsettled, unsettled=tuple(unsettled),
        worst_overshoot_pct=ov[0], worst_overshoot_at=ov[1], requirements_held=not violations, violations=violations,
        worst_margin=worst[0] if worst else None, worst_requirement=worst[1] if worst else None,
        worst_margin_at=worst[2] if worst else None, requirements=req, runs=per)


def nominal_metrics(plant, gains: Path) -> NominalMetrics:
    """Efficiency and ripple at the nominal point with the PID in the loop (switched simulation), and the
    averaged plant's linearisation there.

    Parameters
    ----------
    plant : Plant
    gains : Path
        The PID gains file.

    Returns
    -------
    NominalMetrics
        The efficiency from the periodic steady state over the last :data:`NOMINAL_WINDOW_S` of
        :data:`NOMINAL_RUN_S` (products of period averages).
    """
    from ..model.linear import linearise
    from ..sim.switched import simulate
    from ..study.registry import make_controller

    G, V = nominal_point(plant)
    lin = linearise(plant, G, V)
    op = lin.op
    poles = [complex(z) for z in lin.poles]
    cplx = [z for z in poles if z.imag > 1.0]
    res_pole = min(cplx, key=lambda z: -z.real / abs(z)) if cplx else None
    rhp = [complex(z) for z in lin.zeros() if z.real > 0]
    averaged = dict(
        irradiance_W_m2=G, v_ref_V=V, load_ohm=plant.load.R_load, temperature_C=plant.load.temperature_C,
        feasible=op.feasible, reason=op.reason, duty_averaged=op.duty,
        efficiency_averaged=op.efficiency if op.feasible else None,
        resonance_hz=abs(res_pole) / (2 * math.pi) if res_pole else None,
        resonance_damping=-res_pole.real / abs(res_pole) if res_pole else None,
        rhp_zero_hz=min(abs(z) for z in rhp) / (2 * math.pi) if rhp else None)
    if not op.feasible:
        return NominalMetrics(**averaged, note=f"the nominal point is not feasible ({op.reason})")
    c = plant.converter
    duty0 = min(max(op.duty, c.d_min), c.d_max)
    ctrl = make_controller("pid", plant, path=gains)
    res = simulate(plant, ctrl, t_end=NOMINAL_RUN_S, irradiance=G, v_ref=V, x0="pss", duty0=duty0,
                   thin_raw_before=NOMINAL_RUN_S - NOMINAL_WINDOW_S)
    per = res.period
    k = per.t_s >= res.t_end_s - NOMINAL_WINDOW_S - 1e-12
    p_out = float(np.mean(per.v_out_V[k] ** 2 / per.load_ohm[k]))
    p_pv = float(np.mean(per.v_pv_V[k] * per.i_pv_A[k]))
    raw = res.t_s >= per.t_s[k][0]
    starts = per.t_s[k]
    cut = np.searchsorted(res.t_s[raw], starts[1:])
    v_pp = [float(np.ptp(s)) for s in np.split(res.v_out_V[raw], cut) if s.size > 1]
    i_pp = [float(np.ptp(s)) for s in np.split(res.state("i_L1")[raw], cut) if s.size > 1]
    switched = SwitchedNominal(
        efficiency=p_out / p_pv, p_out_W=p_out, p_pv_W=p_pv, v_out_mean_V=float(np.mean(per.v_out_V[k])),
        duty_mean=float(np.mean(per.duty[k])), v_out_ripple_pp_V=max(v_pp), i_L1_ripple_pp_A=max(i_pp),
        window_s=NOMINAL_WINDOW_S, run_s=NOMINAL_RUN_S, devices=plant.devices)
    return NominalMetrics(**averaged, switched=switched)


def variant_metrics(plant, gains: Path, margins: Path, requirements) -> VariantMetrics:
    """What the sweep compares for one variant, every number computed here or read from the design's files.

    Parameters
    ----------
    plant : Plant
        The variant's plant (loaded from its study folder).
    gains : Path
        Its PID gains file.
    margins : Path
        Its margins file (the study's ``pid/margins.json`` or the sweep's ``sweep/pid_margins.json``).
    requirements : Requirements
        What the scenarios are judged on.

    Returns
    -------
    VariantMetrics
        ``pid``: the gains, the worst phase margin, gain margin, Ms and Mt over the design and
        validation grids and whether they meet the specification; ``scenarios``: the worst settling
        time and overshoot over the paper's scenarios (the switched simulation) and the
        requirements' verdict; ``nominal``: the efficiency at the nominal point from the switched
        simulation with the PID in the loop (products of period averages over the last
        :data:`NOMINAL_WINDOW_S`), the output-voltage and ``L1``-current ripple there, and the
        resonance and right-half-plane zero of the averaged plant's linearisation.
    """
    return VariantMetrics(pid_metrics(margins), scenario_metrics(plant, gains, requirements),
                          nominal_metrics(plant, gains))


def falsify_summaries(folder: Path) -> dict[str, FalsifySummary]:
    """``{controller: FalsifySummary}`` of the envelope searches in a study's folder (``falsify/*/summary.json``)."""
    out = {}
    for p in sorted((folder / "falsify").glob("*/summary.json")):
        s = json.loads(p.read_text())
        worst = [w["margin"] for w in (s.get("worst") or {}).values() if isinstance(w, dict) and w.get("margin") is not None]
        out[p.parent.name] = FalsifySummary(s.get("cases"), s.get("cases_with_violation"), min(worst) if worst else None)
    return out
