"""Design of the improved ANN controller, then the study of both ANN controllers.

What the paper's network does wrong on the switched simulation, and the remedy of each:

* **Start from discharged capacitors.**  The optimal start-ups of the dataset begin with the module
  connected and the converter idle at ``d_min`` (``precharged_state``); the scenarios begin with
  every capacitor at 0 V.  The network, fed inputs it never saw (``v_pv`` rising from 0 V, ``v_out``
  ringing up through the idle converter), asks for a large duty while the module voltage is still
  low and the PV voltage collapses.  Remedy: a start-up interlock holds ``d_min`` until
  ``v_pv >= precharge_v`` and ``v_out >= 0.9 v_pv``, the state the training start-ups begin in.
* **PV-voltage collapse.**  Near the maximum-power point the network's sensitivity to ``v_pv`` is
  positive feedback (a lower ``v_pv`` reads as "less input voltage, more duty needed"), and its
  training set has no sample left of the maximum-power point, so nothing tells it to back off.
  Remedy: the PV-voltage guard of the PID (:class:`workbench.pid.PVGuard`), a PI on
  ``v_pv - v_pv_min`` whose output caps the duty; ``v_pv_min`` = 95 % of the lowest
  maximum-power voltage over the envelope's irradiances.
* **No memory** (tried, not adopted).  A network on ``v_ref, v_out, v_pv, e`` is a static output
  feedback: the optimal duty right after a change depends on the inductor currents it cannot see,
  and nothing in its inputs can damp the 220 Hz resonance.  A network with one control interval
  of memory (:data:`workbench.ann.MEMORY_INPUTS`: the paper's four plus the previous duty and the
  change of ``v_out`` and ``v_pv`` over the interval; a NARX controller run at the dataset's
  control interval) is trained on the same dataset with the same loss, optimiser and selection
  rule, and judged like the others (:func:`memory_study`): its fit is better, but its linearised
  loop is unstable at many equilibria (imitation fixes the fit, not the loop; the averaged model
  confirms the limit cycle), so it is written to ``designs/ann_memory.json`` (registry
  ``ann-memory``) and reported, not used as ``ann-improved``.
* **Steady-state error** (a static network settles where its duty equals the steady duty): a
  residual integrator was tried.  The sweep below linearises network + integrator over the envelope:
  the network's own loop has only a few dB of gain margin at the 220 Hz resonance, and every
  integrator gain of the sweep takes margin away, so the improved controller has none (``ki = 0``);
  the sweep is reported as the evidence.

Writes ``designs/ann_improved.json`` (the paper's weights with the controller settings in
``meta.controller``), ``designs/ann_memory.json`` and ``reports/ann/memory/`` (the memory
network and its training report), ``reports/ann/improved.json`` / ``improved.md``, then runs
``designs/ann_study.py`` (closed loop on the paper's scenarios, steady-state error and margins over
the envelope for both controllers) and ``reports/ann/summary.md``.

Run: ``python designs/ann_improved.py [--weights designs/ann_weights.json] [--dataset DIR]
[--memory-candidates 8x8 16x16 32x32] [--no-study]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from pathlib import Path

import numpy as np

from dataclasses import replace

from workbench.ann import (DEFAULT_WEIGHTS, IMPROVED_WEIGHTS, MEMORY_INPUTS, MEMORY_WEIGHTS, AnnWeights,
                           load_weights, repo_root, save_weights)
from workbench.ann_train import select_architecture
from workbench.ann_workflow import dataset_for_training, finish_weights, write_training_report
from workbench.averaged_loop import simulate_averaged
from workbench.cli_ann import parse_hidden
from workbench.operating import operating_point
from workbench.ann_analysis import ann_envelope, ann_margin_table, guard_margin_table
from workbench.ann_controller import AnnController
from workbench.errors import WorkbenchError
from workbench.io import atomic_write_json, atomic_write_text
from workbench.margins import MarginSpec
from workbench.pid import PVGuard
from workbench.plant import load_plant
from workbench.pv import characteristic

KI_SWEEP = (0.0, 0.5, 1.0, 2.0, 5.0)  # residual-integrator gains tried [1/(V s)]
V_PV_MIN_FRACTION = 0.95
# Guard gains: kp 0.01 /V, ki 0.5 /(V s), tracking 0.1 s.  Tried on the start-up and the
# power-limited segment (paper-a, paper-c) against (0, 0.5, 0.1), which is linearly stable at the
# power limit but doubles the start-up time (the guard's cap rises at ki (v_pv - v_pv_min)), and
# (0, 5, 0.01), which oscillates there.  The chosen one leaves a limit cycle at the power limit
# (its linear loop there is unstable, see the guard table): the price of a start-up under 0.1 s.
GUARD_GAINS = {"kp": 0.01, "ki": 0.5, "tt_s": 0.1}


def guard_floor(plant) -> float:
    """``V_PV_MIN_FRACTION`` times the lowest maximum-power voltage over the envelope [V]."""
    env = plant.load
    vmp = [characteristic(plant.pv, float(g), env.temperature_C).v_mp_V
           for g in np.linspace(env.irradiance_min, env.irradiance_max, 9)]
    return round(V_PV_MIN_FRACTION * min(vmp), 2)


def integrator_sweep(plant, weights, spec: MarginSpec) -> list[dict]:
    """Worst margins over the envelope for the network with each residual-integrator gain."""
    out = []
    for ki in KI_SWEEP:
        c = AnnController(weights, d_min=plant.converter.d_min, d_max=plant.converter.d_max, ki=ki, z_max=0.1,
                          e_band=1e9)
        eqs = ann_envelope(plant, c)
        table, skipped = ann_margin_table(plant, c, eqs)
        w = table.worst()
        out.append({"ki": ki, "worst": w, "n_violations": len(table.violations(spec)), "no_equilibrium": len(skipped),
                    "n_unstable": sum(not r.margins.stable for r in table.rows)})
        sys.stderr.write(f"ki = {ki:g} 1/(V s): worst GM {w['worst_gain_margin_db']:.1f} dB, PM "
                         f"{w['worst_phase_margin_deg']:.1f} deg, Ms {w['worst_ms']:.2f}, "
                         f"{out[-1]['n_unstable']} unstable of {w['n_points']}\n")
    return out


def _load(filename: str, name: str):
    path = Path(__file__).with_name(filename)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _segments(plant, ctrl, name) -> list[dict]:
    from workbench.verify import verify

    rows = []
    for scn in ("paper-a", "paper-b", "paper-c", "paper-d"):
        v = verify(plant, scn, ctrl, controller_name=name)
        for k, seg in enumerate(v.segments):
            m = seg.metrics
            rows.append({"scenario": scn, "segment": k + 1, "feasible": bool(m.feasible), "v_target_V": m.v_target_V,
                         "settled": bool(m.settled), "settling_time_s": m.settling_time_s,
                         "overshoot_pct": m.overshoot_pct, "steady_state_error_V": m.steady_state_error_V})
    return rows


def _limit_cycle(plant, ctrl, irradiance=1000.0, v_ref=250.0, t_end=0.3, tail=0.05) -> dict:
    """Averaged closed loop started at the network's equilibrium nudged by the duty: the peak-to-peak
    output over the last ``tail`` seconds (a stable loop returns to the equilibrium)."""
    from workbench.ann_analysis import ann_equilibrium

    eq = ann_equilibrium(plant, ctrl, irradiance, v_ref)
    if not eq.exists or not math.isfinite(eq.v_out_V) or eq.note:
        return {"irradiance_W_m2": irradiance, "v_ref_V": v_ref, "equilibrium_v_out_V": None,
                "peak_to_peak_V": None, "t_end_s": t_end, "tail_s": tail, "note": eq.note or "no equilibrium"}
    op = operating_point(plant, irradiance, eq.v_out_V)
    r = simulate_averaged(plant, ctrl, t_end=t_end, irradiance=irradiance, v_ref=v_ref, x0=op.x,
                          duty0=eq.duty + 1e-3)
    n = int(round(tail * plant.converter.f_sw))
    v = r.v_out_V[-n:]
    return {"irradiance_W_m2": irradiance, "v_ref_V": v_ref, "equilibrium_v_out_V": eq.v_out_V,
            "peak_to_peak_V": float(v.max() - v.min()), "t_end_s": t_end, "tail_s": tail}


def memory_study(plant, dataset=None, out=None, reports=None, candidates=None, checkpoints=None,
                 guard=None, precharge_v=None, spec: MarginSpec | None = None) -> dict:
    """Train, store and judge the network with one control interval of memory (module docstring)."""
    root = repo_root()
    out = Path(out) if out else root / MEMORY_WEIGHTS
    reports = Path(reports) if reports else root / "reports" / "ann" / "memory"
    checkpoints = Path(checkpoints) if checkpoints else root / ".cache" / "ann_memory"
    train_script = _load("train_ann.py", "train_ann")
    candidates = tuple(candidates or train_script.CANDIDATES)
    spec = spec or MarginSpec()
    t0 = time.perf_counter()
    data = dataset_for_training(plant, dataset)
    cfg = replace(train_script.CONFIG, d_min=plant.converter.d_min, d_max=plant.converter.d_max, inputs=MEMORY_INPUTS)
    sel = select_architecture(data, [parse_hidden(c) for c in candidates], cfg, checkpoint_dir=checkpoints)
    w = finish_weights(sel, data, plant)
    train_s = time.perf_counter() - t0
    import json

    interval = float(json.loads((Path(data.source) / "manifest.json").read_text())["control_interval_s"])
    every = max(1, int(round(interval * plant.converter.f_sw)))
    ctrl = AnnController(w, d_min=plant.converter.d_min, d_max=plant.converter.d_max, guard=guard,
                         precharge_v=precharge_v, update_every=every)
    meta = dict(w.meta)
    meta.update({"controller": ctrl.settings(), "variant": "ann-memory",
                 "design": {"inputs": list(MEMORY_INPUTS), "control_interval_s": interval}})
    save_weights(AnnWeights(w.architecture, w.input_mean, w.input_scale, w.layers, meta), out)
    try:
        shown = out.relative_to(root)
    except ValueError:
        shown = out
    rep = write_training_report(sel, data, reports, weights_path=shown, elapsed_s=train_s,
                                title="the network with one control interval of memory")
    bare = AnnController(w, d_min=plant.converter.d_min, d_max=plant.converter.d_max, update_every=every)
    eqs = ann_envelope(plant, bare)
    table, skipped = ann_margin_table(plant, bare, eqs)
    atomic_write_text(reports / "margins.md", table.to_markdown(spec))
    worst = table.worst()
    result = {"weights_file": str(shown), "architecture": rep["architecture"], "inputs": list(MEMORY_INPUTS),
              "mse": {"train": sel.train_mse, "val": sel.val_mse, "test": sel.test_mse}, "training_s": train_s,
              "control_interval_s": interval, "update_every": every, "settings": ctrl.settings(),
              "margins_worst": worst, "n_equilibria": len(table.rows), "no_equilibrium": len(skipped),
              "n_unstable": sum(not r.margins.stable for r in table.rows),
              "n_violations": len(table.violations(spec)),
              "limit_cycle": _limit_cycle(plant, bare), "segments": _segments(plant, ctrl, "ann-memory")}
    sys.stderr.write(f"ann-memory: {rep['architecture']}, test RMS {math.sqrt(sel.test_mse):.4f}, "
                     f"{result['n_unstable']} of {result['n_equilibria']} equilibria unstable\n")
    return result


def run(weights_path=None, out=None, reports=None, plant_name: str = "default", study: bool = True,
        dataset=None, memory_candidates=None, memory_out=None, memory_checkpoints=None) -> dict:
    root = repo_root()
    weights_path = Path(weights_path) if weights_path else root / DEFAULT_WEIGHTS
    out = Path(out) if out else root / IMPROVED_WEIGHTS
    reports = Path(reports) if reports else root / "reports" / "ann"
    plant = load_plant(plant_name)
    t0 = time.perf_counter()
    w = load_weights(weights_path)
    spec = MarginSpec()
    v_min = guard_floor(plant)
    guard = PVGuard(v_pv_min_V=v_min, **GUARD_GAINS)
    ctrl = AnnController(w, d_min=plant.converter.d_min, d_max=plant.converter.d_max, guard=guard, precharge_v=v_min)
    sweep = integrator_sweep(plant, w, spec)
    gtable = guard_margin_table(plant, guard)
    memory = memory_study(plant, dataset, memory_out, reports / "memory", memory_candidates, memory_checkpoints,
                          guard=guard, precharge_v=v_min, spec=spec)
    settings = ctrl.settings()
    meta = dict(w.meta)
    meta.update({"controller": settings, "variant": "ann-improved",
                 "design": {"base_weights_sha256": w.sha256(), "v_pv_min_rule": f"{V_PV_MIN_FRACTION} x the lowest "
                            "maximum-power voltage over the envelope's irradiances"}})
    save_weights(AnnWeights(w.architecture, w.input_mean, w.input_scale, w.layers, meta), out)
    result = {"settings": settings, "integrator_sweep": sweep, "spec": spec.to_dict(), "memory": memory,
              "guard_margins": gtable.to_dict(), "elapsed_s": time.perf_counter() - t0}
    reports.mkdir(parents=True, exist_ok=True)
    atomic_write_json(reports / "improved.json", result)
    atomic_write_text(reports / "guard_margins.md", gtable.to_markdown(spec))
    atomic_write_text(reports / "improved.md", _markdown(result))
    if study:
        _load("ann_study.py", "ann_study").run(out=reports, plant_name=plant_name)
    return result


def _markdown(r: dict) -> str:
    s, g = r["settings"], r["settings"]["guard"]
    gw = r["guard_margins"]["worst"]
    lines = ["# Improved ANN (`ann-improved`): the paper's network with a start-up interlock and a PV guard", "",
             f"* start-up interlock: duty held at d_min until v_pv >= {s['precharge_v']:g} V and v_out >= 0.9 v_pv;",
             f"* PV guard: v_pv_min = {g['v_pv_min_V']:g} V, kp = {g['kp']:g} 1/V, ki = {g['ki']:g} 1/(V s), "
             f"tracking {g['tt_s']:g} s;",
             f"* residual integrator: ki = {s['ki']:g} (none, see the sweep).", "",
             "## Residual-integrator sweep (network + integrator linearised over the envelope, averaged model)", "",
             "| ki [1/(V s)] | worst GM [dB] | worst PM [deg] | worst Ms | unstable points | spec violations |",
             "|---:|---:|---:|---:|---:|---:|"]
    for row in r["integrator_sweep"]:
        w = row["worst"]
        lines.append(f"| {row['ki']:g} | {w['worst_gain_margin_db']:.1f} | {w['worst_phase_margin_deg']:.1f} | "
                     f"{w['worst_ms']:.2f} | {row['n_unstable']} of {w['n_points']} | {row['n_violations']} |")
    lines += ["", "## PV-guard loop at the power limit (guard in control, C_e = 0)", "",
              f"Worst over {gw['n_points']} points: GM {gw['worst_gain_margin_db']:.1f} dB, PM "
              f"{gw['worst_phase_margin_deg']:.1f} deg, Ms {gw['worst_ms']:.2f}, all stable: {gw['all_stable']} "
              "(an unstable linear guard loop shows as a limit cycle of the PV voltage when the reference is "
              "power-limited). Table: [guard_margins.md](guard_margins.md).", ""]
    lines += _memory_markdown(r["memory"])
    return "\n".join(lines) + "\n"


def _fmt_ms(v) -> str:
    return "-" if v is None else f"{v * 1e3:.1f}"


def _memory_markdown(m: dict) -> list[str]:
    e = m["mse"]
    w = m["margins_worst"]
    lc = m["limit_cycle"]
    feas = [s for s in m["segments"] if s["feasible"]]
    ok = [s for s in feas if s["settled"] and s["settling_time_s"] is not None and s["settling_time_s"] < 0.1
          and s["overshoot_pct"] < 5.0]
    out = ["## Tried and not adopted: a network with one control interval of memory (`ann-memory`)", "",
           f"Network {m['architecture']} on {', '.join(m['inputs'])} (the paper's four, the duty of the previous control "
           f"interval and the change of v_out and v_pv over it), run every {m['update_every']} switching periods "
           f"({m['control_interval_s'] * 1e3:g} ms, the dataset's interval) with the same interlock and PV guard; "
           f"same dataset, loss, optimiser and selection rule as the paper's network "
           f"([memory/training.md](memory/training.md), weights `{m['weights_file']}`).", "",
           f"* RMS duty error: training {math.sqrt(e['train']):.4f}, validation {math.sqrt(e['val']):.4f}, "
           f"test {math.sqrt(e['test']):.4f} (training {m['training_s']:.0f} s);",
           f"* linearised loop over the envelope (network alone, {m['n_equilibria']} equilibria, "
           f"{m['no_equilibrium']} points without one): {m['n_unstable']} unstable, worst GM "
           f"{w['worst_gain_margin_db']:.1f} dB, PM {w['worst_phase_margin_deg']:.1f} deg, Ms {w['worst_ms']:.2f}; "
           f"{m['n_violations']} spec violations ([memory/margins.md](memory/margins.md));",
           (f"* averaged closed loop at {lc['irradiance_W_m2']:g} W/m2, {lc['v_ref_V']:g} V started at the network's "
            f"equilibrium ({lc['equilibrium_v_out_V']:.2f} V) with a 0.001 duty nudge: output peak-to-peak "
            f"{lc['peak_to_peak_V']:.2f} V over the last {lc['tail_s'] * 1e3:g} ms of {lc['t_end_s'] * 1e3:g} ms "
            "(a stable loop returns to the equilibrium);") if lc["peak_to_peak_V"] is not None else
           (f"* no interior equilibrium of the network loop at {lc['irradiance_W_m2']:g} W/m2, {lc['v_ref_V']:g} V "
            f"({lc['note']});"),
           f"* paper scenarios on the switched simulation: {len(ok)} of {len(feas)} feasible segments settled in "
           "under 100 ms with overshoot under 5 % (a limit cycle inside the 2 % band counts as settled):", "",
           "| scenario | segment | v_target [V] | feasible | settling [ms] | overshoot [%] | steady-state error [V] |",
           "|---|---:|---:|---|---:|---:|---:|"]
    for s in m["segments"]:
        out.append(f"| {s['scenario']} | {s['segment']} | {s['v_target_V']:.1f} | {'yes' if s['feasible'] else 'no'} | "
                   f"{_fmt_ms(s['settling_time_s'])} | {s['overshoot_pct']:.2f} | {s['steady_state_error_V']:.2f} |")
    out += ["", "Memory lets the network fit the optimal duty better, but imitation does not shape its loop: "
            "where the linearised loop is unstable the output sits in a limit cycle. Not adopted as `ann-improved`.", ""]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None, help=f"the paper network's weights (default {DEFAULT_WEIGHTS})")
    ap.add_argument("--out", default=None, help=f"improved weights file (default {IMPROVED_WEIGHTS})")
    ap.add_argument("--reports", default=None)
    ap.add_argument("--plant", default="default")
    ap.add_argument("--dataset", default=None, help="dataset of the memory network (default: the default plan's)")
    ap.add_argument("--memory-candidates", nargs="+", default=None, help="hidden shapes of the memory network")
    ap.add_argument("--memory-out", default=None, help=f"memory network weights (default {MEMORY_WEIGHTS})")
    ap.add_argument("--memory-checkpoints", default=None, help="its checkpoints (default .cache/ann_memory)")
    ap.add_argument("--no-study", action="store_true", help="skip designs/ann_study.py")
    args = ap.parse_args(argv)
    try:
        run(args.weights, args.out, args.reports, args.plant, study=not args.no_study, dataset=args.dataset,
            memory_candidates=args.memory_candidates, memory_out=args.memory_out,
            memory_checkpoints=args.memory_checkpoints)
    except WorkbenchError as err:
        sys.stderr.write(f"ann_improved: error: {err}\n")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
