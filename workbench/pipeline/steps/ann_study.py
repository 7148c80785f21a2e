"""Closed-loop verification, steady-state error and stability margins of the ANN controllers.

For the paper's network (``ann``, weights ``workbench/data/designs/ann_weights.json``) and the improved variant
(``ann-improved``, ``workbench/data/designs/ann_improved.json``), kept apart in every table:

1. the paper's four scenarios on the switched simulation (:func:`workbench.study.verify.verify`):
   per segment rise time, overshoot, settling time (2 % band), steady-state error, against the
   ANN design targets (settled < 100 ms, overshoot < 5 % for every feasible step);
2. the steady-state error over the envelope (irradiance 200-1000 W/m2, Vref 150-300 V, load
   0.5-2x) where the loop settles on the averaged model (:func:`workbench.ann.analysis.ann_envelope`);
3. gain margin, phase margin, Ms, delay margin and closed-loop poles of the network linearised at
   each of those equilibria (loop broken at the duty input, exact ZOH and one-period delay), in the
   table format of the PID (:class:`workbench.tuning.margins.MarginTable`).

Writes ``reports/ann/study.json``, ``study.md``, ``margins_<variant>.md``,
``closed_loop_<scenario>.png`` and ``summary.md`` (``training.md`` + ``improved.md`` + ``study.md``).
Every number in the Markdown is read from the JSON data.

Run: ``python -m workbench.pipeline.steps.ann_study [--variants ann ann-improved] [--out reports/ann]``.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from pathlib import Path

import numpy as np

from workbench.ann.analysis import ann_envelope, ann_margin_table
from workbench.core.io import atomic_savefig, atomic_write_json, atomic_write_text
from workbench.core.paths import reports_dir
from workbench.core.progress import progress_bar
from workbench.model.plant import load_plant
from workbench.pipeline.steps._command import run_command
from workbench.study.acceptance import OVERSHOOT_TARGET_PCT, SETTLE_TARGET_S, closed_loop, meets_targets
from workbench.study.registry import design_options, make_controller
from workbench.study.verify import verify
from workbench.tuning.margins import MarginSpec

log = logging.getLogger(__name__)

SCENARIOS = ("paper-a", "paper-b", "paper-c", "paper-d")
VARIANTS = ("ann", "ann-improved")


def _progress(label):
    """A ``progress(k, n)`` callback drawing the one progress bar (opened at the first call)."""
    bar = []

    def f(k, n):
        if not bar:
            bar.append(progress_bar(n, label, logger=log))
        bar[0].update(k - bar[0].n)
        if k == n:
            bar[0].close()
    return f


def _plot_scenario(scn, waves_by_variant, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2, a3) = plt.subplots(3, 1, sharex=True, figsize=(8, 7.5),
                                     gridspec_kw={"height_ratios": [3, 1.2, 1.2]})
    first = True
    for name, (t, v, vr, d, vpv) in waves_by_variant.items():
        if first:
            a1.plot(t, vr, "k--", lw=1, label="v_ref")
            first = False
        a1.plot(t, v, lw=1.2, label=f"v_out, {name}")
        a2.plot(t, d, lw=0.8, label=name)
        a3.plot(t, vpv, lw=0.8, label=name)
    a1.set_ylabel("v_out [V]")
    a2.set_ylabel("duty [-]")
    a3.set_ylabel("v_pv [V]")
    a3.set_xlabel("time [s]")
    a1.set_title(f"{scn} on the switched simulation")
    for a in (a1, a2, a3):
        a.grid(True, alpha=0.3)
    a1.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def _options(name: str, design) -> dict:
    """The factory options that build ``name`` from the design folder ``design`` (None: the shipped designs)."""
    return design_options(name, design) if design is not None else {}


def envelope_and_margins(plant, name: str, design=None) -> tuple[dict, str]:
    """Steady-state error and margins over the envelope for one controller."""
    ctrl = make_controller(name, plant, **_options(name, design))
    eqs = ann_envelope(plant, ctrl, progress=_progress(f"{name} equilibria"))
    table, skipped = ann_margin_table(plant, ctrl, eqs)
    spec = MarginSpec()
    worst = table.worst()
    feas = [e for e in eqs if e.exists and e.reference_feasible]
    d = {"equilibria": [e.to_dict() for e in eqs],
         "no_equilibrium": [f"{e.irradiance_W_m2:g} W/m2, {e.v_ref_V:g} V, {e.load_ohm:g} ohm"
                           + (" (held)" if e.exists else "") for e in skipped],
         "max_abs_error_feasible_V": max((abs(e.error_V) for e in feas), default=math.nan),
         "mean_abs_error_feasible_V": float(np.mean([abs(e.error_V) for e in feas])) if feas else math.nan,
         "n_points": len(eqs), "n_feasible": len([e for e in eqs if e.reference_feasible]),
         "margins": table.to_dict(), "worst": worst, "spec": spec.to_dict(),
         "violations": table.violations(spec),
         "integrator": ctrl.settings()}
    return d, table.to_markdown(spec)


def startup_bounds(plant, scenarios=SCENARIOS, band: float = 0.02) -> list[dict]:
    """The fastest start-up (:func:`workbench.dataset.optimal_startup.optimal_startup`) to each
    scenario's first segment."""
    from workbench.dataset.optimal_startup import optimal_startup
    from workbench.study.scenarios import load_scenario

    out, seen = [], {}
    for name in scenarios:
        seg = load_scenario(name).segments[0]
        R = plant.load.R_load if seg.load_ohm is None else float(seg.load_ohm)
        key = (float(seg.irradiance_W_m2), float(seg.v_ref_V), R)
        if key not in seen:
            seen[key] = optimal_startup(plant, *key, band=band).to_dict()
        out.append(dict(seen[key], scenario=name))
    return out


STARTUP_GRID_W_M2 = (300.0, 500.0, 700.0, 1000.0)
STARTUP_GRID_V = (150.0, 200.0, 250.0, 300.0)
STARTUP_CONTROLLERS = ("ann", "ann-improved", "pid")


def startup_sweep(plant, names=STARTUP_CONTROLLERS, design=None, irradiances=STARTUP_GRID_W_M2, v_refs=STARTUP_GRID_V,
                  t_end_s: float = 0.3) -> list[dict]:
    """Start-ups from discharged capacitors over an irradiance x reference grid (nominal load) on
    the switched simulation, for each controller, beside the optimal start-up of the reachable
    points (:func:`workbench.dataset.optimal_startup.optimal_startup`)."""
    from workbench.dataset.optimal_startup import optimal_startup
    from workbench.study.scenarios import Scenario, Segment

    rows = []
    step = _progress("start-up sweep")
    for G in irradiances:
        for v in v_refs:
            scn = Scenario(f"startup-{G:g}-{v:g}", f"start-up to {v:g} V at {G:g} W/m2", t_end_s,
                           (Segment(0.0, float(v), float(G)),))
            row = {"irradiance_W_m2": float(G), "v_ref_V": float(v), "controllers": {}}
            for name in names:
                ver = verify(plant, scn, make_controller(name, plant, **_options(name, design)), controller_name=name)
                sv, p = ver.segments[0], ver.result.period
                m = sv.metrics
                row["feasible"] = bool(m.feasible)
                row["v_reachable_V"] = float(sv.v_reachable_V)
                row["controllers"][name] = {
                    "settling_time_s": m.settling_time_s, "overshoot_pct": float(m.overshoot_pct),
                    "settled": bool(m.settled), "pv_collapsed": bool(sv.pv_collapsed),
                    "v_final_V": float(np.mean(p.v_out_V[p.t_s >= t_end_s - 0.02])),
                    "meets_targets": meets_targets(m)}
            row["optimal"] = (optimal_startup(plant, float(G), float(v), plant.load.R_load).to_dict()
                              if row["feasible"] else None)
            rows.append(row)
            step(len(rows), len(irradiances) * len(v_refs))
    return rows


def run(variants=VARIANTS, out=None, plant_name: str = "default", design=None) -> dict:
    out = Path(out) if out else reports_dir() / "ann"
    out.mkdir(parents=True, exist_ok=True)
    plant = load_plant(plant_name)
    t0 = time.perf_counter()
    result = {"plant": plant.name, "variants": {}, "targets": {"settling_s": SETTLE_TARGET_S,
                                                               "overshoot_pct": OVERSHOOT_TARGET_PCT}}
    waves = {}
    for name in variants:
        cl, w = closed_loop(plant, name, **_options(name, design))
        env, md = envelope_and_margins(plant, name, design)
        result["variants"][name] = {"closed_loop": cl, "envelope": env}
        atomic_write_text(out / f"margins_{name}.md", md)
        for scn, wv in w.items():
            waves.setdefault(scn, {})[name] = wv
    for scn, wv in waves.items():
        _plot_scenario(scn, wv, out / f"closed_loop_{scn}.png")
    result["startup_bounds"] = startup_bounds(plant)
    result["startup_sweep"] = startup_sweep(plant, design=design)
    result["elapsed_s"] = time.perf_counter() - t0
    atomic_write_json(out / "study.json", result)
    study_md = _markdown(result)
    atomic_write_text(out / "study.md", study_md)
    parts = [(out / n).read_text() for n in ("training.md", "improved.md") if (out / n).exists()]
    atomic_write_text(out / "summary.md", "\n".join(parts + [study_md]))
    return result


def _f(x, fmt="{:.3g}"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return fmt.format(x)


def _markdown(r: dict) -> str:
    lines = ["# ANN controllers: closed loop, steady-state error, margins", "",
             f"Plant `{r['plant']}`. Targets: every feasible step settled within 2 % in under "
             f"{1000 * r['targets']['settling_s']:.0f} ms with overshoot under {r['targets']['overshoot_pct']:g} %. "
             f"Study time {r['elapsed_s']:.0f} s.", ""]
    for name, v in r["variants"].items():
        env = v["envelope"]
        integ = env["integrator"]
        parts = []
        if integ["ki"] > 0:
            parts.append(f"residual integrator ki = {integ['ki']:.4g} 1/(V s), |z| <= {integ['z_max']:g}")
        if integ.get("guard"):
            parts.append(f"PV guard at {integ['guard']['v_pv_min_V']:g} V")
        if integ.get("precharge_v") is not None:
            parts.append(f"start-up interlock at {integ['precharge_v']:g} V")
        if integ.get("startup"):
            su = integ["startup"]
            parts.append(f"start-up charge at {su['v_pv_set_V']:g} V" + (", maximum-power cap" if su.get("cap") else ""))
        lines += [f"## `{name}`", "", "the network alone (the paper's controller)" if not parts else
                  "the network with " + ", ".join(parts), "",
                  "### Paper scenarios on the switched simulation", "",
                  "| scenario | segment | v_ref [V] | G [W/m2] | feasible | rise [ms] | overshoot [%] | "
                  "settling [ms] | steady-state error [V] | meets targets |",
                  "|---|---:|---:|---:|---|---:|---:|---:|---:|---|"]
        for scn, c in v["closed_loop"].items():
            for k, s in enumerate(c["segments"]):
                rise = None if s["rise_time_s"] is None else 1000 * s["rise_time_s"]
                st = None if s["settling_time_s"] is None else 1000 * s["settling_time_s"]
                feas = "yes" if s["feasible"] else f"no ({s['reason_infeasible']}, max {s['v_reachable_V']:.1f} V)"
                ok = {None: "n/a", True: "yes", False: "**no**"}[s["meets_targets"]]
                note = "" if s["settled"] else f" (not settled: {s['reason']})"
                lines.append(f"| {scn} | {k + 1} | {s['v_ref_V']:g} | {s['irradiance_W_m2']:g} | {feas} | "
                             f"{_f(rise, '{:.1f}')} | {_f(s['overshoot_pct'], '{:.2f}')} | {_f(st, '{:.1f}')}{note} | "
                             f"{_f(s['steady_state_error_V'], '{:.2f}')} | {ok} |")
        w = env["worst"]
        lines += ["", "### Envelope (averaged model)", "",
                  f"{env['n_points']} grid points, {env['n_feasible']} with a reachable reference. Steady-state "
                  f"error |v_ref - v_out| at the network's equilibrium over the reachable points: mean "
                  f"{_f(env['mean_abs_error_feasible_V'], '{:.2f}')} V, max {_f(env['max_abs_error_feasible_V'], '{:.2f}')} V. "
                  f"No equilibrium of the network loop (PV collapse), or (held) by a PV-voltage limit (its loop is "
                  f"analysed apart), at: "
                  f"{', '.join(env['no_equilibrium']) or 'none'}.", "",
                  f"Worst margins over the {w['n_points']} equilibria: PM {w['worst_phase_margin_deg']:.1f} deg "
                  f"({w['worst_phase_margin_at']}), GM {w['worst_gain_margin_db']:.1f} dB ({w['worst_gain_margin_at']}), "
                  f"Ms {w['worst_ms']:.3f} ({w['worst_ms_at']}); all stable: {w['all_stable']}. "
                  f"Spec PM >= {env['spec']['pm_min_deg']:g} deg, GM >= {env['spec']['gm_min_db']:g} dB, "
                  f"Ms <= {env['spec']['ms_max']:g}: {len(env['violations'])} violations. "
                  f"Full table: [margins_{name}.md](margins_{name}.md).", ""]
    if r.get("startup_bounds"):
        lines += ["## How fast can a start-up be?", "",
                  "Each scenario's first segment is a start-up. The optimal-control problem from the precharged state "
                  "(module connected, converter idle at d_min; the switched runs begin earlier, from discharged "
                  "capacitors), with the near-time-optimal default weights of `OCPConfig` (not the dataset's "
                  "smoother criterion), gives the fastest entry into the 2 % band the averaged plant allows:", "",
                  "| scenario | G [W/m2] | v_ref [V] | optimal settling from precharged [ms] |", "|---|---:|---:|---:|"]
        for b in r["startup_bounds"]:
            lines.append(f"| {b['scenario']} | {b['irradiance_W_m2']:g} | {b['v_ref_V']:g} | "
                         f"{_f(None if b['settling_time_s'] is None else 1000 * b['settling_time_s'], '{:.1f}')} |")
        lines += ["", "A start-up is power-limited: charging Co to the reference takes the module's power, so a "
                  "controller meets the 100 ms target there only within a few tens of percent of this optimum.", ""]
    if r.get("startup_sweep"):
        rows = r["startup_sweep"]
        names = list(rows[0]["controllers"])
        lines += ["## Start-ups over the envelope", "",
                  "From discharged capacitors to each reference at each irradiance (nominal load) on the switched "
                  "simulation: settling time into the 2 % band [ms] / overshoot [%], beside the optimal start-up "
                  "from the precharged state. A power-limited point (reference above the reachable voltage) is "
                  "judged by the voltage it holds at the end (0.3 s), not by settling.", "",
                  "| G [W/m2] | v_ref [V] | reachable | optimal [ms] | " + " | ".join(f"`{n}`" for n in names) + " |",
                  "|---:|---:|---|---:|" + "---:|" * len(names)]
        for row in rows:
            opt = row["optimal"]
            cells = []
            for n in names:
                c = row["controllers"][n]
                if not row["feasible"]:
                    cells.append(f"holds {c['v_final_V']:.1f} V" + (" (PV collapsed)" if c["pv_collapsed"] else ""))
                    continue
                st = "not settled" if c["settling_time_s"] is None else f"{1000 * c['settling_time_s']:.1f}"
                mark = "" if c["meets_targets"] else " **x**"
                cells.append(f"{st} / {c['overshoot_pct']:.1f}{mark}")
            lines.append(f"| {row['irradiance_W_m2']:g} | {row['v_ref_V']:g} | "
                         + ("yes" if row["feasible"] else f"no (max {row['v_reachable_V']:.1f} V)") + " | "
                         + (_f(None if opt is None or opt["settling_time_s"] is None else 1000 * opt["settling_time_s"],
                               "{:.1f}") if opt else "-") + " | " + " | ".join(cells) + " |")
        feas = [row for row in rows if row["feasible"]]
        summary = []
        for n in names:
            ok = sum(bool(row["controllers"][n]["meets_targets"]) for row in feas)
            summary.append(f"`{n}` {ok} of {len(feas)}")
        lines += ["", "Reachable start-ups settled under "
                  f"{1000 * r['targets']['settling_s']:.0f} ms with overshoot under {r['targets']['overshoot_pct']:g} % "
                  "(**x** marks a miss): " + ", ".join(summary) + ".", ""]
    lines += ["## Waveforms", ""] + [f"![{s}](closed_loop_{s}.png)" for s in SCENARIOS]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--out", default=None)
    ap.add_argument("--plant", default="default")
    ap.add_argument("--design", default=None, help="folder of the designs to study (default: the shipped ones)")
    args = ap.parse_args(argv)
    return run_command("ann-study", lambda: run(args.variants, args.out, args.plant, args.design), log)


if __name__ == "__main__":
    raise SystemExit(main())
