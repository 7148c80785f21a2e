"""Design of the improved ANN controller (``ann-improved``), then the study of both ANN controllers.

What the paper's network does wrong on the switched simulation, and the remedy of each:

* **Nothing shapes its loop near the equilibria.**  Imitation reproduces the optimal trajectories
  (where the data are), but the steady states are a small part of the data: the paper's network
  settles with volts of steady-state error, and its linearised loop has a few degrees of phase
  margin, with the wrong sign of ``dd/dv_out`` at some points.  Remedy: the same network, data,
  loss and selection rule, plus *steady-state anchors* (:mod:`workbench.ann_anchors`): at the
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
  interlock, the start-up charge mode (:mod:`workbench.startup`) holds the PV voltage at a set
  point near the maximum-power voltage (conversion-ratio feedforward and an integral trim whose
  gain is the largest of :data:`CHARGE_KI_SCAN` whose loop meets the PID's margin spec at the
  mode's equilibria) and hands over to the network :data:`CHARGE_HANDOVER_V` below the reference.
* **PV-voltage collapse.**  Nothing tells the network to back off when the reference asks for
  more power than the module has.  Remedy: after the hand-over the charge mode's law stays on as
  a cap of the duty (the maximum-power cap, :meth:`workbench.startup.ChargeLoop.cap`): the duty
  that holds the PV voltage at the set point, so the module is never pulled left of its
  maximum-power point.  Its loop at the power limit is the one the trim gain was chosen on
  (:func:`workbench.startup.charge_margin_table`).  It replaces the PID's PV guard
  (:class:`workbench.pid.PVGuard`, a PI on ``v_pv - v_pv_min``) that this controller used before:
  with the gains that kept its start-ups fast, that guard's own loop at the power limit was
  linearly unstable (a limit cycle), and it did not stop a residual integrator from collapsing
  the output at the power limit.
* **Steady-state error** (a static network settles where its duty equals the steady duty): a
  bounded residual integrator, running within :data:`INTEGRATOR_BAND_V` of the reference, is
  swept (network + integrator linearised over the envelope) and kept if it passes :data:`KI_RULE`.
  On the paper's network every gain destabilised the loop; on the anchored one small gains keep
  the margins, and with the maximum-power cap they also hold the power limit.
* **No memory** (tried, not adopted unless its loop meets the margin spec): ``designs/ann_memory.py`` trains a
  network with one control interval of memory (NARX) and judges it the same way.

Writes ``designs/ann_improved.json`` (weights with the controller settings in ``meta.controller``),
``reports/ann/improved/`` (its training report), ``designs/ann_memory.json`` and
``reports/ann/memory/``, ``reports/ann/improved.json`` / ``improved.md``, then runs
``designs/ann_study.py`` (closed loop on the paper's scenarios, steady-state error and margins over
the envelope for both controllers) and ``reports/ann/summary.md``.  Training checkpoints per epoch
in ``.cache/ann_improved/`` and ``.cache/ann_memory/`` (an interrupted run resumes).

Run: ``python designs/ann_improved.py [--dataset DIR] [--candidates 8x8 16x16 32x32]
[--memory-candidates ...] [--no-study]``.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import math
import sys
import time
from pathlib import Path

from dataclasses import replace

import control
import numpy as np

from workbench.ann import IMPROVED_WEIGHTS, AnnWeights, repo_root, save_weights
from workbench.ann_anchors import steady_anchors
from workbench.ann_train import select_architecture
from workbench.ann_workflow import dataset_for_training, finish_weights, write_training_report
from workbench.cli_ann import parse_hidden
from workbench.margin_table import envelope_grid, margin_table
from workbench.pid_design import load_spec
from workbench.ann_analysis import ann_envelope, ann_margin_table
from workbench.ann_controller import AnnController
from workbench.errors import WorkbenchError
from workbench.io import atomic_write_json, atomic_write_text
from workbench.margins import MarginSpec
from workbench.plant import load_plant
from workbench.pv import characteristic
from workbench.startup import StartupCharge, charge_margin_table

KI_SWEEP = (0.0, 0.05, 0.1, 0.2, 0.5, 1.0)  # residual-integrator gains tried [1/(V s)]
POWER_LIMIT_CHECK_W_M2 = (400.0, 700.0)  # irradiances of the large-signal check at the power limit
POWER_LIMIT_KEEP = 0.97  # fraction of the reachable output it must hold there
KI_RULE = ("the largest swept gain whose linearised loop is stable at every equilibrium, with no more "
           "margin-spec violations and no more reachable references without equilibrium than the network alone "
           "(ki = 0), and which holds 97 % of the reachable output when the irradiance steps from 1000 W/m2 down "
           "to 400 or 700 W/m2 under a reference 3 % above it (averaged plant, the maximum-power cap in the loop)")
# The integrator runs only within INTEGRATOR_BAND of the reference (no wind-up during start-ups and
# large steps, which the network handles) with the authority INTEGRATOR_AUTHORITY (the duty error
# the anchors leave is below 0.01).
INTEGRATOR_BAND_V = 10.0
INTEGRATOR_AUTHORITY = 0.05
KP_SCAN = (0.0005, 0.001, 0.0015, 0.002, 0.0025, 0.003)  # local proportional laws tried [1/V]
# Anchor weights: the value term at 30x the data MSE; the slope term scaled by 1e-3 /V and weighted
# 1e-3 (with 1 it dominates the data and the fit of the trajectories is lost, with 1e-4 the slopes
# are missed by about their own size); 128 anchors per minibatch.  dd/dv_pv = 0 is a target: left
# free, the values make the network copy the steady duty's fall with v_pv (about -0.01 1/V), which
# is positive feedback on the PV voltage (tried: steady duty met to 0.001, but 5 equilibria of
# the envelope unstable).  Held at 0 it conflicts with the values (the steady duty is met to about
# 0.007, volts of steady-state error), which the residual integrator then removes.
ANCHOR_SETTINGS = {"v_pv_slope": 0.0, "w_value": 30.0, "w_slope": 1e-3, "slope_scale": 1e-3, "per_batch": 128}
INTERLOCK_FRACTION = 0.95
# Start-up charge mode: integral trims tried [1/(V s)] (no proportional term: it excites the input
# resonance, see workbench.startup) and the hand-over distance below the reference [V] (3-20 V give
# the same start-ups within 2 ms on paper-a and paper-d).
CHARGE_KI_SCAN = (0.25, 0.5, 1.0, 2.0)
CHARGE_HANDOVER_V = 10.0
CHARGE_RULE = ("the largest trim gain whose loop meets the PID's margin spec at every equilibrium of the mode "
               "(the power-limited start: PV voltage at the set point, envelope irradiances x loads)")


def _mpp_voltages(plant) -> list[float]:
    """The module's maximum-power voltage at 9 irradiances across the envelope [V]."""
    env = plant.load
    return [characteristic(plant.pv, float(g), env.temperature_C).v_mp_V
            for g in np.linspace(env.irradiance_min, env.irradiance_max, 9)]


def interlock_threshold(plant) -> float:
    """``INTERLOCK_FRACTION`` times the lowest maximum-power voltage over the envelope [V]."""
    return round(INTERLOCK_FRACTION * min(_mpp_voltages(plant)), 2)


def charge_set_point(plant) -> float:
    """The mean maximum-power voltage over the envelope's irradiances [V] (the start-up set point)."""
    return round(float(np.mean(_mpp_voltages(plant))), 2)


def choose_charge(plant, spec: MarginSpec):
    """The start-up charge mode chosen by :data:`CHARGE_RULE`: (settings, scan rows, its margin table)."""
    v_set = charge_set_point(plant)
    rows, best = [], None
    for ki in CHARGE_KI_SCAN:
        st = StartupCharge(v_pv_set_V=v_set, ki=ki, handover_V=CHARGE_HANDOVER_V, cap=True)
        table, skipped = charge_margin_table(plant, st)
        w = table.worst()
        rows.append({"ki": ki, "worst": w, "n_violations": len(table.violations(spec)), "skipped": skipped})
        if w["all_stable"] and not rows[-1]["n_violations"]:
            best = (st, table)
    if best is None:
        raise WorkbenchError(f"no start-up trim gain of {CHARGE_KI_SCAN} meets the margin spec {spec}")
    return best[0], rows, best[1]


def integrator_sweep(plant, weights, spec: MarginSpec) -> list[dict]:
    """Worst margins over the envelope for the network with each residual-integrator gain."""
    out = []
    for ki in KI_SWEEP:
        c = AnnController(weights, d_min=plant.converter.d_min, d_max=plant.converter.d_max, ki=ki,
                          z_max=INTEGRATOR_AUTHORITY, e_band=1e9)
        eqs = ann_envelope(plant, c)
        table, skipped = ann_margin_table(plant, c, eqs)
        w = table.worst()
        out.append({"ki": ki, "worst": w, "n_violations": len(table.violations(spec)), "no_equilibrium": len(skipped),
                    "no_equilibrium_reachable": sum(e.reference_feasible for e in skipped),
                    "n_unstable": sum(not r.margins.stable for r in table.rows), "n_points": len(table.rows)})
        sys.stderr.write(f"ki = {ki:g} 1/(V s): worst GM {w['worst_gain_margin_db']:.1f} dB, PM "
                         f"{w['worst_phase_margin_deg']:.1f} deg, Ms {w['worst_ms']:.2f}, "
                         f"{out[-1]['n_unstable']} unstable of {w['n_points']}\n")
    return out


def power_limit_check(plant, ctrl, irradiances=POWER_LIMIT_CHECK_W_M2, over: float = 1.03,
                      t_step: float = 0.1, t_end: float = 0.4) -> list[dict]:
    """Large-signal check at the power limit (the averaged plant, not a paper scenario): steady at
    1000 W/m2 with the reference ``over`` times the highest output reachable at ``G``, the
    irradiance steps down to ``G``; the mean output of the last 50 ms should stay near the
    reachable voltage (a controller that pushes the PV voltage past the maximum-power point, e.g. an
    integrator winding up against the power limit, loses it)."""
    from workbench.averaged_loop import simulate_averaged
    from workbench.operating import max_output, operating_point
    from workbench.profiles import Profile

    T, R = plant.load.temperature_C, plant.load.R_load
    g0 = plant.load.irradiance_max
    rows = []
    for g in irradiances:
        mx = max_output(plant, float(g), T, R)
        v_ref = over * mx.v_out_V
        op = operating_point(plant, g0, v_ref)
        r = simulate_averaged(plant, ctrl, t_end=t_end, v_ref=v_ref, x0=op.x, duty0=op.duty,
                              irradiance=Profile.steps(g0, [(t_step, float(g))]))
        tail = r.v_out_V[r.t_s >= t_end - 0.05]
        rows.append({"irradiance_W_m2": float(g), "v_reachable_V": mx.v_out_V, "v_ref_V": v_ref,
                     "v_out_mean_V": float(tail.mean()), "v_out_pp_V": float(tail.max() - tail.min()),
                     "ok": bool(tail.mean() >= POWER_LIMIT_KEEP * mx.v_out_V)})
    return rows


def choose_ki(sweep: list[dict], plant=None, make=None) -> float:
    """The integrator gain of the sweep chosen by :data:`KI_RULE` (0 when none qualifies);
    ``make(ki)`` builds the controller for the power-limit check (skipped when None)."""
    base = next(r for r in sweep if r["ki"] == 0.0)
    ok = [r for r in sweep if r["ki"] > 0 and r["n_unstable"] == 0
          and r["no_equilibrium_reachable"] <= base["no_equilibrium_reachable"]
          and r["n_violations"] <= base["n_violations"]]
    for r in sorted(ok, key=lambda r: -r["ki"]):
        if make is None:
            return r["ki"]
        r["power_limit_check"] = power_limit_check(plant, make(r["ki"]))
        if all(c["ok"] for c in r["power_limit_check"]):
            return r["ki"]
    return 0.0


def local_law(plant, spec: MarginSpec) -> tuple[float, list[dict]]:
    """The largest ``k_p`` of :data:`KP_SCAN` whose per-period proportional loop (``C_e = k_p``,
    ``C_pv = 0``) meets ``spec`` over the envelope grid, and the scan."""
    grid = envelope_grid(plant)
    f_sw = plant.converter.f_sw
    dt = 1.0 / f_sw
    rows = []
    for kp in KP_SCAN:
        t = margin_table(grid, (control.tf([kp], [1.0], dt), control.tf([0.0], [1.0], dt)), f_sw_hz=f_sw)
        rows.append({"kp": kp, "worst": t.worst(), "n_violations": len(t.violations(spec))})
    ok = [r["kp"] for r in rows if r["n_violations"] == 0 and r["worst"]["all_stable"]]
    if not ok:
        raise WorkbenchError(f"no proportional gain of {KP_SCAN} meets the margin spec {spec}")
    return max(ok), rows


@functools.lru_cache(maxsize=None)
def _load(filename: str, name: str):
    path = Path(__file__).with_name(filename)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run(out=None, reports=None, plant_name: str = "default", study: bool = True, dataset=None, candidates=None,
        checkpoints=None, memory_candidates=None, memory_out=None, memory_checkpoints=None) -> dict:
    root = repo_root()
    out = Path(out) if out else root / IMPROVED_WEIGHTS
    reports = Path(reports) if reports else root / "reports" / "ann"
    checkpoints = Path(checkpoints) if checkpoints else root / ".cache" / "ann_improved"
    train_script = _load("train_ann.py", "train_ann")
    candidates = tuple(candidates or train_script.CANDIDATES)
    plant = load_plant(plant_name)
    t0 = time.perf_counter()
    spec = load_spec(root / "designs" / "pid_spec.toml").margins  # the PID's margin spec
    kp, kp_scan = local_law(plant, spec)
    anchors = steady_anchors(plant, kp=kp, **ANCHOR_SETTINGS)
    data = dataset_for_training(plant, dataset)
    cfg = replace(train_script.CONFIG, d_min=plant.converter.d_min, d_max=plant.converter.d_max)
    sel = select_architecture(data, [parse_hidden(c) for c in candidates], cfg, checkpoint_dir=checkpoints,
                              anchors=anchors)
    w = finish_weights(sel, data, plant)
    train_s = time.perf_counter() - t0
    v_min = interlock_threshold(plant)
    sweep = integrator_sweep(plant, w, spec)
    charge, charge_scan, ctable = choose_charge(plant, spec)

    def make(ki_):
        return AnnController(w, d_min=plant.converter.d_min, d_max=plant.converter.d_max,
                             precharge_v=v_min, ki=ki_, z_max=INTEGRATOR_AUTHORITY, e_band=INTEGRATOR_BAND_V,
                             startup=charge)

    ki = choose_ki(sweep, plant, make)
    ctrl = make(ki)
    settings = ctrl.settings()
    meta = dict(w.meta)
    meta.update({"controller": settings, "variant": "ann-improved",
                 "design": {"local_law": {"kp": kp, "v_pv_slope": 0.0}, "anchors": anchors.to_dict(),
                            "interlock_rule": f"{INTERLOCK_FRACTION} x the lowest maximum-power voltage over the "
                            "envelope's irradiances", "ki_rule": KI_RULE, "startup_rule": CHARGE_RULE}})
    save_weights(AnnWeights(w.architecture, w.input_mean, w.input_scale, w.layers, meta), out)
    try:
        shown = out.relative_to(root)
    except ValueError:
        shown = out
    rep = write_training_report(sel, data, reports / "improved", weights_path=shown, elapsed_s=train_s,
                                title="the improved network: the paper's, trained with steady-state anchors")
    memory = _load("ann_memory.py", "ann_memory").memory_study(
        plant, train_script.CONFIG, tuple(memory_candidates or train_script.CANDIDATES),
        _load("ann_study.py", "ann_study").closed_loop, dataset, memory_out, reports / "memory", memory_checkpoints,
        precharge_v=v_min, spec=spec, startup=charge)
    result = {"settings": settings, "spec": spec.to_dict(), "kp": kp, "kp_scan": kp_scan,
              "anchors": w.meta.get("anchors"), "architecture": rep["architecture"],
              "mse": {"train": sel.train_mse, "val": sel.val_mse, "test": sel.test_mse}, "training_s": train_s,
              "integrator_sweep": sweep, "chosen_ki": ki, "ki_rule": KI_RULE, "memory": memory,
              "charge_scan": charge_scan, "charge_rule": CHARGE_RULE,
              "charge_margins": ctable.to_dict(), "elapsed_s": time.perf_counter() - t0}
    reports.mkdir(parents=True, exist_ok=True)
    atomic_write_json(reports / "improved.json", result)
    atomic_write_text(reports / "charge_margins.md", ctable.to_markdown(spec))
    atomic_write_text(reports / "improved.md", _markdown(result))
    sys.stderr.write(f"ann-improved: {rep['architecture']} with anchors (kp = {kp:g} /V), test RMS "
                     f"{math.sqrt(sel.test_mse):.4f}, ki = {ki:g}; wrote {shown}\n")
    if study:
        _load("ann_study.py", "ann_study").run(out=reports, plant_name=plant_name)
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
             f"* start-up interlock: duty held at d_min until v_pv >= {s['precharge_v']:g} V and v_out >= 0.9 v_pv;",
             f"* start-up charge mode: PV voltage held at {s['startup']['v_pv_set_V']:g} V (the mean maximum-power "
             f"voltage over the envelope's irradiances) by the conversion-ratio feedforward and an integral trim "
             f"ki = {s['startup']['ki']:g} 1/(V s); the network takes over {s['startup']['handover_V']:g} V below "
             "the reference;",
             "* maximum-power cap: after the hand-over the same law caps the network's duty (the trim runs only "
             "while the cap binds);",
             f"* residual integrator: ki = {s['ki']:g} 1/(V s)" + (" (none passed the rule, see the sweep)." if s["ki"] == 0
                                                                     else " (chosen by the sweep)."), "",
             "## The local law (proportional output feedback, plant sampled per period, over the envelope grid)", "",
             f"Rule: the largest k_p whose loop meets the PID's spec (PM >= {r['spec']['pm_min_deg']:g} deg, "
             f"GM >= {r['spec']['gm_min_db']:g} dB, Ms <= {r['spec']['ms_max']:g}"
             + (f", Mt <= {r['spec']['mt_max']:g}" if r["spec"].get("mt_max") else "") + f"): **{r['kp']:g} 1/V**.", "",
             "| k_p [1/V] | worst GM [dB] | worst PM [deg] | worst Ms | spec violations |", "|---:|---:|---:|---:|---:|"]
    for row in r["kp_scan"]:
        w = row["worst"]
        lines.append(f"| {row['kp']:g} | {_n(w['worst_gain_margin_db'])} | {_n(w['worst_phase_margin_deg'])} | "
                     f"{_n(w['worst_ms'], '{:.2f}')} | {row['n_violations']} |")
    lines += ["", "## Residual-integrator sweep (network + integrator linearised over the envelope, averaged model)", "",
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
    lines += _load("ann_memory.py", "ann_memory").memory_markdown(r["memory"])
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="dataset folder (default: the default plan's, generated if missing)")
    ap.add_argument("--candidates", nargs="+", default=None, help="hidden shapes (default: the paper network's)")
    ap.add_argument("--checkpoints", default=None, help="checkpoint folder (default .cache/ann_improved)")
    ap.add_argument("--out", default=None, help=f"improved weights file (default {IMPROVED_WEIGHTS})")
    ap.add_argument("--reports", default=None)
    ap.add_argument("--plant", default="default")
    ap.add_argument("--memory-candidates", nargs="+", default=None, help="hidden shapes of the memory network")
    ap.add_argument("--memory-out", default=None, help="memory network weights (default designs/ann_memory.json)")
    ap.add_argument("--memory-checkpoints", default=None, help="its checkpoints (default .cache/ann_memory)")
    ap.add_argument("--no-study", action="store_true", help="skip designs/ann_study.py")
    args = ap.parse_args(argv)
    try:
        run(args.out, args.reports, args.plant, study=not args.no_study, dataset=args.dataset,
            candidates=args.candidates, checkpoints=args.checkpoints, memory_candidates=args.memory_candidates,
            memory_out=args.memory_out, memory_checkpoints=args.memory_checkpoints)
    except WorkbenchError as err:
        sys.stderr.write(f"ann_improved: error: {err}\n")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
