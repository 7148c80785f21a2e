"""Design of the improved ANN controller (``ann-improved``), then the study of both ANN controllers.

What the paper's network does wrong on the switched simulation, and the remedy of each:

* **Nothing shapes its loop near the equilibria.**  Imitation reproduces the optimal trajectories
  (where the data are), but the steady states are a small part of the data: the paper's network
  settles with volts of steady-state error, and its linearised loop has a few degrees of phase
  margin, with the wrong sign of ``dd/dv_out`` at some points.  Remedy: the same network, data,
  loss and selection rule, plus *steady-state anchors* (:mod:`workbench.ann.anchors`): at the
  reachable operating points of the envelope the network is trained to give the steady duty and
  to have the slopes of a local proportional law, ``dd/dv_out = -k_p``, ``dd/dv_pv = 0`` (see
  :data:`ANCHOR_SETTINGS` for why the ``v_pv`` slope is held).
  ``k_p`` is the largest gain of :data:`KP_SCAN` whose loop meets the PID's margin spec over the
  envelope (the plant sampled per period, as the network runs); the trained network's own margins
  are then measured like any controller's.
* **Start from discharged capacitors.**  The optimal start-ups of the dataset begin with the module
  connected and the converter idle at ``d_min`` (``precharged_state``); the scenarios begin with
  every capacitor at 0 V, inputs no network was trained on.  Remedy: a start-up interlock holds
  ``d_min`` until ``v_pv >= precharge_v`` and ``v_out >= 0.9 v_pv``, the state the training
  start-ups begin in.
* **Slow start-up.**  A start-up is power-limited, and the static network charges the output at
  what its imitation of the optimal start-ups gives: the PV voltage drifts to 34-36 V (a third of
  the module's power lost at 700 W/m2) and the 220 Hz input resonance rings.  Remedy: after the
  interlock, the start-up charge mode (:mod:`workbench.controllers.startup`) holds the PV voltage at a set
  point near the maximum-power voltage (conversion-ratio feedforward and an integral trim whose
  gain is the largest of :data:`CHARGE_KI_SCAN` whose loop meets the PID's margin spec at the
  mode's equilibria) and hands over to the network :data:`CHARGE_HANDOVER_V` below the reference.
* **PV-voltage collapse.**  Nothing tells the network to back off when the reference asks for
  more power than the module has.  Remedy: after the hand-over the charge mode's law stays on as
  a cap of the duty (the maximum-power cap, :meth:`workbench.controllers.startup.ChargeLoop.cap`): the duty
  that holds the PV voltage at the set point, so the module is never pulled left of its
  maximum-power point.  Its loop at the power limit is the one the trim gain was chosen on
  (:func:`workbench.tuning.charge.charge_margin_table`).  It is used instead of the PID's PV guard
  (:class:`workbench.controllers.pid.PVGuard`, a PI on ``v_pv - v_pv_min``): with gains that keep
  start-ups fast, that guard's loop at the power limit is linearly unstable (a limit cycle), and it
  does not stop a residual integrator from collapsing the output (CHANGELOG.md).
* **Steady-state error** (a static network settles where its duty equals the steady duty): a
  bounded residual integrator, running within :data:`INTEGRATOR_BAND_V` of the reference, is
  swept (network + integrator linearised over the envelope) and kept if it passes :data:`KI_RULE`.
  On the paper's network every gain destabilised the loop; on the anchored one small gains keep
  the margins, and with the maximum-power cap they also hold the power limit.
* **No memory** (tried, not adopted unless its loop meets the margin spec): ``workbench/pipeline/steps/ann_memory.py`` trains a
  network with one control interval of memory (NARX) and judges it the same way.

Writes ``workbench/data/designs/ann_improved.json`` (weights with the controller settings in ``meta.controller``),
``reports/ann/improved/`` (its training report), ``reports/ann/improved.json`` / ``improved.md``; the
report pipeline then runs ``workbench/pipeline/steps/ann_study.py`` (closed loop on the paper's scenarios,
steady-state error and margins over the envelope for both controllers) and
``reports/ann/summary.md``.  Training checkpoints in ``.cache/ann_improved/`` (an interrupted run
resumes).

Run: ``python -m workbench.pipeline.steps.ann_improved [--dataset DIR] [--candidates 8x8 16x16 32x32]``.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from dataclasses import replace
from pathlib import Path

from workbench.ann.anchors import steady_anchors
from workbench.ann.controller import AnnController
from workbench.ann.improved_design import (
    ANCHOR_SETTINGS,
    CHARGE_RULE,
    GOVERNOR_V,
    HANDOVER_RAMP_V_PER_S,
    INTEGRATOR_APPROACH_S,
    INTEGRATOR_AUTHORITY,
    INTEGRATOR_BAND_V,
    INTERLOCK_FRACTION,
    KI_RULE,
    RESIDUAL_RULE,
    VOLTAGE_SCALING,
    choose_charge,
    choose_ki,
    choose_residual,
    integrator_authority,
    integrator_sweep,
    local_law,
)
from workbench.ann.network import IMPROVED_WEIGHTS, AnnWeights, save_weights
from workbench.ann.train import select_architecture
from workbench.ann.workflow import (
    DEFAULT_CANDIDATES,
    TRAINING_CONFIG,
    dataset_for_training,
    display_path,
    finish_weights,
    parse_hidden,
    write_training_report,
)
from workbench.controllers.mpp import mpp_map
from workbench.core.io import atomic_write_json, atomic_write_text
from workbench.core.paths import cache_dir, designs_dir, reports_dir
from workbench.model.plant import load_plant
from workbench.pipeline.steps._command import run_command
from workbench.tuning.pid_design import load_spec

log = logging.getLogger(__name__)


def run(out=None, reports=None, plant_name: str = "default", dataset=None, candidates=None,
        checkpoints=None, workers: int = 1, scheduler: str | None = None) -> dict:
    out = Path(out) if out else IMPROVED_WEIGHTS
    reports = Path(reports) if reports else reports_dir() / "ann"
    checkpoints = Path(checkpoints) if checkpoints else cache_dir() / "ann_improved"
    candidates = tuple(candidates or DEFAULT_CANDIDATES)
    plant = load_plant(plant_name)
    t0 = time.perf_counter()
    spec = load_spec(designs_dir() / "pid_spec.toml").margins  # the PID's margin spec
    kp, kp_scan = local_law(plant, spec)
    # anchors at the default temperature only: anchored over -10/25/70 degC the network is unstable at
    # most equilibria (CHANGELOG.md); the interlock and charge mode follow V_mp(G, T)
    anchors = steady_anchors(plant, kp=kp, **ANCHOR_SETTINGS)
    data = dataset_for_training(plant, dataset)
    cfg = replace(TRAINING_CONFIG, d_min=plant.converter.d_min, d_max=plant.converter.d_max)
    sel = select_architecture(data, [parse_hidden(c) for c in candidates], cfg, checkpoint_dir=checkpoints,
                              anchors=anchors, workers=workers, scheduler=scheduler)
    w = finish_weights(sel, data, plant)
    train_s = sel.training_s
    mpp = mpp_map(plant.pv, plant.load.temperature_C)
    charge, charge_scan, ctable = choose_charge(plant, spec)

    z_max = INTEGRATOR_AUTHORITY

    def make(ki_, kp_r=0.0, kd_r=0.0):
        return AnnController(w, d_min=plant.converter.d_min, d_max=plant.converter.d_max,
                             precharge_fraction=INTERLOCK_FRACTION, mpp=mpp, ki=ki_, z_max=z_max,
                             e_band=INTEGRATOR_BAND_V, startup=charge, overvoltage_V=GOVERNOR_V,
                             voltage_scaling=VOLTAGE_SCALING, ramp_V_per_s=HANDOVER_RAMP_V_PER_S,
                             kp_residual=kp_r, kd_residual=kd_r, tf_residual_s=1.0 / plant.converter.f_sw,
                             approach_s=INTEGRATOR_APPROACH_S)

    # the integrator's authority from the network's steady duty error, the residual PD on the network,
    # then the integrator around both
    z_max, authority = integrator_authority(plant, make(0.0))
    log.info(f"integrator authority z_max = {z_max:g} (largest steady duty error {authority['max_error']:+.4f} "
                     f"at {authority['at']})\n")
    kp_r, kd_r, residual_scan = choose_residual(plant, lambda kp_, kd_: make(0.0, kp_, kd_), spec)
    tf_r = 1.0 / plant.converter.f_sw
    sweep = integrator_sweep(plant, w, spec, kp_residual=kp_r, kd_residual=kd_r, tf_residual_s=tf_r, z_max=z_max)
    ki = choose_ki(sweep, plant, lambda ki_: make(ki_, kp_r, kd_r), spec)
    ctrl = make(ki, kp_r, kd_r)
    settings = ctrl.settings()
    meta = dict(w.meta)
    meta.update({"controller": settings, "variant": "ann-improved",
                 "design": {"local_law": {"kp": kp, "v_pv_slope": 0.0}, "anchors": anchors.to_dict(),
                            "interlock_rule": f"{INTERLOCK_FRACTION} x the maximum-power voltage at the measured "
                            "irradiance and temperature", "ki_rule": KI_RULE, "startup_rule": CHARGE_RULE,
                            "residual_rule": RESIDUAL_RULE}})
    save_weights(AnnWeights(w.architecture, w.input_mean, w.input_scale, w.layers, meta), out)
    shown = display_path(out)
    rep = write_training_report(sel, data, reports / "improved", weights_path=shown, elapsed_s=train_s,
                                title="the improved network: the paper's, trained with steady-state anchors")
    result = {"settings": settings, "spec": spec.to_dict(), "kp": kp, "kp_scan": kp_scan,
              "anchors": w.meta.get("anchors"), "architecture": rep["architecture"],
              "mse": {"train": sel.train_mse, "val": sel.val_mse, "test": sel.test_mse}, "training_s": train_s,
              "integrator_sweep": sweep, "chosen_ki": ki, "ki_rule": KI_RULE, "integrator_authority": authority,
              "residual_scan": residual_scan, "residual_rule": RESIDUAL_RULE,
              "charge_scan": charge_scan, "charge_rule": CHARGE_RULE,
              "charge_margins": ctable.to_dict(), "elapsed_s": time.perf_counter() - t0}
    reports.mkdir(parents=True, exist_ok=True)
    atomic_write_json(reports / "improved.json", result)
    atomic_write_text(reports / "charge_margins.md", ctable.to_markdown(spec))
    atomic_write_text(reports / "improved.md", _markdown(result))
    log.info(f"ann-improved: {rep['architecture']} with anchors (kp = {kp:g} /V), test RMS "
                     f"{math.sqrt(sel.test_mse):.4f}, ki = {ki:g}; wrote {shown}\n")
    return result


def _n(x, fmt: str = "{:.1f}") -> str:
    """A number of the JSON data; '-' for a missing (non-finite) one (no crossover)."""
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def _markdown(r: dict) -> str:
    s = r["settings"]
    m, a = r["mse"], r["anchors"] or {}
    lines = ["# Improved ANN (`ann-improved`): the paper's network trained with steady-state anchors, a start-up "
             "interlock, a start-up charge mode and a maximum-power cap", "",
             f"* network {r['architecture']} on the paper's inputs (v_ref, v_out, v_pv, e), the paper network's data, "
             "loss, optimiser and selection rule, plus steady-state anchors: at "
             f"{a.get('n', 0)} reachable operating points of the envelope the steady duty (weight {a.get('w_value', 0):g}) "
             f"and the slopes of the local law dd/dv_out = -{r['kp']:g} 1/V, dd/dv_pv = 0 (weight "
             f"{a.get('w_slope', 0):g}, scale {a.get('slope_scale', 0):g} 1/V); reached: steady duty RMS error "
             f"{a.get('value_rms', float('nan')):.4f}, slope RMS error {a.get('slope_rms', float('nan')):.2e} 1/V;",
             f"* RMS duty error on the dataset: training {math.sqrt(m['train']):.4f}, validation "
             f"{math.sqrt(m['val']):.4f}, test {math.sqrt(m['test']):.4f} (training {r['training_s']:.0f} s; "
             "[improved/training.md](improved/training.md));",
             (f"* start-up interlock: duty held at d_min until v_pv >= {s['precharge_fraction']:g} x V_mp(G, T) "
              "(the maximum-power voltage at the measured irradiance and temperature) and v_out >= 0.9 v_pv;"
              if s.get("precharge_fraction") else
              f"* start-up interlock: duty held at d_min until v_pv >= {s['precharge_v']:g} V and v_out >= 0.9 v_pv;"),
             (f"* start-up charge mode: PV voltage held at {s['startup']['v_pv_fraction']:g} x V_mp(G, T) (the "
              "maximum-power voltage at the measured irradiance and temperature; "
              f"{s['startup']['v_pv_set_V']:g} V at the design condition)"
              if s["startup"].get("v_pv_fraction") else
              f"* start-up charge mode: PV voltage held at {s['startup']['v_pv_set_V']:g} V (the mean maximum-power "
              "voltage over the envelope's irradiances)") + " by the conversion-ratio feedforward and an integral trim "
             f"ki = {s['startup']['ki']:g} 1/(V s); the network takes over {s['startup']['handover_V']:g} V below "
             "the reference" + (f", the reference it sees ramped from there at {s['ramp_V_per_s']:g} V/s (once, after "
                                "the hand-over: the inductors still carry the module's maximum power);"
                                if s.get("ramp_V_per_s") else ";"),
             "* maximum-power cap: after the hand-over the same law caps the network's duty (the trim runs only "
             "while the cap binds);",
             (f"* conversion-ratio governor: beyond {s['overvoltage_V']:g} V from the reference the duty is kept on "
              "the side of the ideal conversion-ratio duty ideal_duty(v_ref / v_pv) that brings the output back "
              "(a static network has equilibria off its training data, for example with a cold module);"
              if s.get("overvoltage_V") else "* no conversion-ratio governor;"),
             ("* voltage scaling: the network sees the measured voltages times V_mp(G, 25 degC) / V_mp(G, T), "
              "which keeps the conversion ratio and brings a hot or cold module's PV voltage back into the range "
              "of the 25 degC data;" if s.get("voltage_scaling") else "* no voltage scaling;"),
             f"* residual integrator: ki = {s['ki']:g} 1/(V s)" + (" (none passed the rule, see the sweep);" if s["ki"] == 0
                                                                     else " (chosen by the sweep);")
             + (f" authority |z| <= {s['z_max']:g} ({a_['rule']}; the largest steady duty error of the network "
                f"{a_['max_error']:+.4f} at {a_['at']}, {a_['n_points']} reachable points);"
                if (a_ := r.get("integrator_authority")) else "")
             + (f" it rests while the output approaches the reference on its own faster than |e| / {s['approach_s'] * 1e3:g} ms;"
                if s.get("approach_s") else ""),
             (f"* residual PD: kp = {s['kp_residual']:g} 1/V on the error (clipped to the integrator's band), "
              f"kd = {s['kd_residual']:g} s/V on the measured output (filtered over {s['tf_residual_s'] * 1e6:.1f} us, "
              "clipped to the integrator's authority): the network's own local gain is weak, see the residual-PD table."
              if s.get("kp_residual") or s.get("kd_residual") else "* no residual PD (none met the margin spec)."), "",
             "## The local law (proportional output feedback, plant sampled per period, over the envelope grid)", "",
             f"Rule: the largest k_p whose loop meets the PID's spec (PM >= {r['spec']['pm_min_deg']:g} deg, "
             f"GM >= {r['spec']['gm_min_db']:g} dB, Ms <= {r['spec']['ms_max']:g}"
             + (f", Mt <= {r['spec']['mt_max']:g}" if r["spec"].get("mt_max") else "") + f"): **{r['kp']:g} 1/V**.", "",
             "| k_p [1/V] | worst GM [dB] | worst PM [deg] | worst Ms | spec violations |", "|---:|---:|---:|---:|---:|"]
    for row in r["kp_scan"]:
        w = row["worst"]
        lines.append(f"| {row['kp']:g} | {_n(w['worst_gain_margin_db'])} | {_n(w['worst_phase_margin_deg'])} | "
                     f"{_n(w['worst_ms'], '{:.2f}')} | {row['n_violations']} |")
    lines += ["", "## Residual-integrator sweep (network + residual PD + integrator linearised over the envelope, "
              "averaged model)", "",
              f"Rule: {r['ki_rule']}.", "",
              "| ki [1/(V s)] | worst GM [dB] | worst PM [deg] | worst Ms | unstable points | spec violations |",
              "|---:|---:|---:|---:|---:|---:|"]
    for row in r["integrator_sweep"]:
        w = row["worst"]
        lines.append(f"| {row['ki']:g} | {_n(w['worst_gain_margin_db'])} | {_n(w['worst_phase_margin_deg'])} | "
                     f"{_n(w['worst_ms'], '{:.2f}')} | {row['n_unstable']} of {w['n_points']} | {row['n_violations']} |")
    checked = [row for row in r["integrator_sweep"] if row.get("power_limit_check")]
    if checked:
        lines += ["", "Power-limit check of the gains that pass the linear part of the rule (averaged plant, "
                  "mean output over the last 50 ms):", "",
                  "| ki [1/(V s)] | G after the step [W/m2] | reachable [V] | v_ref [V] | mean v_out [V] | "
                  "peak-to-peak [V] | holds 97 % |", "|---:|---:|---:|---:|---:|---:|---|"]
        for row in checked:
            for c in row["power_limit_check"]:
                lines.append(f"| {row['ki']:g} | {c['irradiance_W_m2']:g} | {c['v_reachable_V']:.1f} | "
                             f"{c['v_ref_V']:.1f} | {c['v_out_mean_V']:.1f} | {c['v_out_pp_V']:.1f} | "
                             f"{'yes' if c['ok'] else 'no'} |")
        lines += ["", "A gain that fails here winds the integrator up against the power limit and pushes the PV "
                  "voltage past the maximum-power point."]
    if r.get("residual_scan"):
        lines += ["", "## Residual PD (network + PD, no integrator, linearised over the envelope, averaged model)", "",
                  f"Rule: {r['residual_rule']}.", "",
                  "| kp [1/V] | kd [s/V] | worst GM [dB] | worst PM [deg] | worst Ms | worst Mt | stable | "
                  "spec violations |", "|---:|---:|---:|---:|---:|---:|---|---:|"]
        for row in r["residual_scan"]:
            w = row["worst"]
            lines.append(f"| {row['kp']:g} | {row['kd']:g} | {_n(w['worst_gain_margin_db'])} | "
                         f"{_n(w['worst_phase_margin_deg'])} | {_n(w['worst_ms'], '{:.2f}')} | "
                         f"{_n(w['worst_mt'], '{:.2f}')} | {'yes' if w['all_stable'] else 'no'} | "
                         f"{row['n_violations']} |")
        lines.append("")
    cw = r["charge_margins"]["worst"]
    lines += ["## Start-up charge mode (its loop at its equilibria: PV voltage at the set point, reference out of "
              "reach)", "", f"Rule: {r['charge_rule']}.", "",
              "| trim ki [1/(V s)] | worst GM [dB] | worst PM [deg] | worst Ms | worst Mt | stable | spec violations | "
              "no equilibrium within the ratings |", "|---:|---:|---:|---:|---:|---|---:|---|"]
    for row in r["charge_scan"]:
        w = row["worst"]
        lines.append(f"| {row['ki']:g} | {_n(w['worst_gain_margin_db'])} | {_n(w['worst_phase_margin_deg'])} | "
                     f"{_n(w['worst_ms'], '{:.2f}')} | {_n(w['worst_mt'], '{:.2f}')} | "
                     f"{'yes' if w['all_stable'] else 'no'} | {row['n_violations']} | {'; '.join(row['skipped']) or '-'} |")
    lines += ["", f"Chosen: ki = {s['startup']['ki']:g} 1/(V s); worst over {cw['n_points']} points GM "
              f"{cw['worst_gain_margin_db']:.1f} dB, PM {cw['worst_phase_margin_deg']:.1f} deg, Ms {cw['worst_ms']:.2f}. "
              "Table: [charge_margins.md](charge_margins.md).", ""]
    lines += ["The network with one control interval of memory, with this charge mode and interlock (tried, not "
              "adopted): [memory.md](memory.md) (`workbench/pipeline/steps/ann_memory.py`).", ""]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="dataset folder (default: the default plan's, generated if missing)")
    ap.add_argument("--candidates", nargs="+", default=None, help="hidden shapes (default: the paper network's)")
    ap.add_argument("--checkpoints", default=None, help="checkpoint folder (default .cache/ann_improved)")
    ap.add_argument("--out", default=None, help=f"improved weights file (default {IMPROVED_WEIGHTS})")
    ap.add_argument("--reports", default=None)
    ap.add_argument("--plant", default="default")
    ap.add_argument("--workers", type=int, default=1, help="local worker processes for the candidates' runs")
    ap.add_argument("--scheduler", default=None, help="Dask scheduler address for the candidates' runs")
    args = ap.parse_args(argv)
    return run_command("ann-improved", lambda: run(
        args.out, args.reports, args.plant, dataset=args.dataset, candidates=args.candidates,
        checkpoints=args.checkpoints, workers=args.workers, scheduler=args.scheduler), log)


if __name__ == "__main__":
    raise SystemExit(main())
