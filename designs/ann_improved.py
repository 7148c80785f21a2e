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
* **Steady-state error** (a static network settles where its duty equals the steady duty): a
  residual integrator was tried.  The sweep below linearises network + integrator over the envelope:
  the network's own loop has only a few dB of gain margin at the 220 Hz resonance, and every
  integrator gain of the sweep takes margin away, so the improved controller has none (``ki = 0``);
  the sweep is reported as the evidence.

Writes ``designs/ann_improved.json`` (the paper's weights with the controller settings in
``meta.controller``), ``reports/ann/improved.json`` / ``improved.md``, then runs
``designs/ann_study.py`` (closed loop on the paper's scenarios, steady-state error and margins over
the envelope for both controllers) and ``reports/ann/summary.md``.

Run: ``python designs/ann_improved.py [--weights designs/ann_weights.json] [--no-study]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from pathlib import Path

import numpy as np

from workbench.ann import DEFAULT_WEIGHTS, IMPROVED_WEIGHTS, AnnWeights, load_weights, repo_root, save_weights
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


def run(weights_path=None, out=None, reports=None, plant_name: str = "default", study: bool = True) -> dict:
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
    settings = ctrl.settings()
    meta = dict(w.meta)
    meta.update({"controller": settings, "variant": "ann-improved",
                 "design": {"base_weights_sha256": w.sha256(), "v_pv_min_rule": f"{V_PV_MIN_FRACTION} x the lowest "
                            "maximum-power voltage over the envelope's irradiances"}})
    save_weights(AnnWeights(w.architecture, w.input_mean, w.input_scale, w.layers, meta), out)
    result = {"settings": settings, "integrator_sweep": sweep, "spec": spec.to_dict(),
              "guard_margins": gtable.to_dict(), "elapsed_s": time.perf_counter() - t0}
    reports.mkdir(parents=True, exist_ok=True)
    atomic_write_json(reports / "improved.json", result)
    atomic_write_text(reports / "guard_margins.md", gtable.to_markdown(spec))
    atomic_write_text(reports / "improved.md", _markdown(result))
    if study:
        _study().run(out=reports, plant_name=plant_name)
    return result


def _study():
    path = Path(__file__).with_name("ann_study.py")
    spec = importlib.util.spec_from_file_location("ann_study", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None, help=f"the paper network's weights (default {DEFAULT_WEIGHTS})")
    ap.add_argument("--out", default=None, help=f"improved weights file (default {IMPROVED_WEIGHTS})")
    ap.add_argument("--reports", default=None)
    ap.add_argument("--plant", default="default")
    ap.add_argument("--no-study", action="store_true", help="skip designs/ann_study.py")
    args = ap.parse_args(argv)
    try:
        run(args.weights, args.out, args.reports, args.plant, study=not args.no_study)
    except WorkbenchError as err:
        sys.stderr.write(f"ann_improved: error: {err}\n")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
