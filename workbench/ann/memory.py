"""A network with one control interval of memory (``ann-memory``): trained, stored and judged.

A network on ``v_ref, v_out, v_pv, e`` is a static output feedback: the optimal duty right after
a change depends on the inductor currents it cannot see, and nothing in its inputs can damp the
220 Hz resonance.  Here the network gets one control interval of memory
(:data:`workbench.ann.network.MEMORY_INPUTS`: the paper's four inputs plus the duty applied in the
previous interval and the change of ``v_out`` and ``v_pv`` over it; a NARX controller run at the
dataset's control interval, the duty held in between), trained on the same dataset with the same
loss, optimiser and selection rule as the paper's network, with the start-up interlock and the
PV-voltage limits of ``ann-improved``, and judged like the others: RMS duty error, the linearised
loop over the envelope (:func:`workbench.ann.analysis.ann_margin_table`, memory included), an averaged run from
the nominal equilibrium (does it return, or sit in a limit cycle?) and the paper's scenarios on
the switched simulation.

Used by ``workbench/pipeline/steps/ann_memory.py`` (which reports it as tried and not adopted when its loop is
unstable or misses the margin spec, ``reports/ann/memory.md``); writes ``workbench/data/designs/ann_memory.json``
(registry ``ann-memory``) and ``reports/ann/memory/`` (training report, margin table).  Checkpoints in
``.cache/ann_memory/``.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import replace
from pathlib import Path

from ..core.io import atomic_write_text
from ..core.paths import cache_dir, require_checkout
from ..model.operating import operating_point
from ..sim.averaged_loop import simulate_averaged
from ..tuning.margins import MarginSpec
from .analysis import ann_envelope, ann_equilibrium, ann_margin_table
from .controller import AnnController
from .network import MEMORY_INPUTS, MEMORY_WEIGHTS, AnnWeights, save_weights
from .train import select_architecture
from .workflow import dataset_for_training, display_path, finish_weights, parse_hidden, write_training_report

log = logging.getLogger(__name__)

__all__ = ["memory_study", "memory_markdown"]


def _limit_cycle(plant, ctrl, irradiance=1000.0, v_ref=250.0, t_end=0.3, tail=0.05) -> dict:
    """Averaged closed loop started at the network's equilibrium nudged by the duty: the peak-to-peak
    output over the last ``tail`` seconds (a stable loop returns to the equilibrium)."""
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


def memory_study(plant, config, candidates, closed_loop, dataset=None, out=None, reports=None, checkpoints=None,
                 guard=None, precharge_v=None, spec: MarginSpec | None = None, startup=None,
                 precharge_fraction=None, mpp=None, workers: int = 1, scheduler: str | None = None) -> dict:
    """Train, store and judge the network with one control interval of memory (module docstring).

    ``config`` and ``candidates`` are the paper network's training settings and hidden shapes
    (:data:`workbench.ann.workflow.TRAINING_CONFIG`, :data:`~workbench.ann.workflow.DEFAULT_CANDIDATES`); ``closed_loop(plant, name, **options)`` is
    :func:`workbench.study.acceptance.closed_loop`, the verification of a registered controller on the paper scenarios;
    ``workers``, ``scheduler``: where the candidates' runs go (:func:`workbench.ann.train.select_architecture`).
    """
    out = Path(out) if out else MEMORY_WEIGHTS
    reports = Path(reports) if reports else require_checkout("the memory-network study") / "reports" / "ann" / "memory"
    checkpoints = Path(checkpoints) if checkpoints else cache_dir() / "ann_memory"
    spec = spec or MarginSpec()
    data = dataset_for_training(plant, dataset)
    cfg = replace(config, d_min=plant.converter.d_min, d_max=plant.converter.d_max, inputs=MEMORY_INPUTS)
    sel = select_architecture(data, [parse_hidden(c) for c in candidates], cfg, checkpoint_dir=checkpoints,
                              workers=workers, scheduler=scheduler)
    w = finish_weights(sel, data, plant)
    train_s = sel.training_s
    interval = float(json.loads((Path(data.source) / "manifest.json").read_text())["control_interval_s"])
    every = max(1, int(round(interval * plant.converter.f_sw)))
    ctrl = AnnController(w, d_min=plant.converter.d_min, d_max=plant.converter.d_max, guard=guard,
                         precharge_v=precharge_v, update_every=every, startup=startup,
                         precharge_fraction=precharge_fraction, mpp=mpp)
    meta = dict(w.meta)
    meta.update({"controller": ctrl.settings(), "variant": "ann-memory",
                 "design": {"inputs": list(MEMORY_INPUTS), "control_interval_s": interval}})
    save_weights(AnnWeights(w.architecture, w.input_mean, w.input_scale, w.layers, meta), out)
    shown = display_path(out)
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
              "limit_cycle": _limit_cycle(plant, bare),
              "segments": [dict(seg, scenario=scn, segment=k + 1)
                           for scn, c in closed_loop(plant, "ann-memory", weights=out)[0].items()
                           for k, seg in enumerate(c["segments"])]}
    log.info("ann-memory: %s, test RMS %.4f, %d of %d equilibria unstable", rep["architecture"],
             math.sqrt(sel.test_mse), result["n_unstable"], result["n_equilibria"])
    return result


def _fmt_ms(v) -> str:
    return "-" if v is None else f"{v * 1e3:.1f}"


def memory_markdown(m: dict) -> list[str]:
    e = m["mse"]
    w = m["margins_worst"]
    lc = m["limit_cycle"]
    feas = [s for s in m["segments"] if s["feasible"]]
    ok = [s for s in feas if s["meets_targets"]]
    out = ["## Tried and not adopted: a network with one control interval of memory (`ann-memory`)", "",
           f"Network {m['architecture']} on {', '.join(m['inputs'])} (the paper's four, the duty of the previous control "
           f"interval and the change of v_out and v_pv over it), run every {m['update_every']} switching periods "
           f"({m['control_interval_s'] * 1e3:g} ms, the dataset's interval) with the same interlock and PV-voltage limits as `ann-improved`; "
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
    if m["n_unstable"]:
        out += ["", f"Memory lets the network fit the optimal duty better (test RMS {math.sqrt(e['test']):.4f}), but "
                "imitation does not shape its loop: where the linearised loop is unstable the output sits in a limit "
                "cycle. Not adopted as `ann-improved`.", ""]
    elif m["n_violations"]:
        out += ["", f"Its linearised loop is stable at every equilibrium of the envelope, but far from the margin spec "
                f"the anchored network meets ({m['n_violations']} violations; worst GM {w['worst_gain_margin_db']:.1f} dB, "
                f"PM {w['worst_phase_margin_deg']:.1f} deg): memory lets the network fit the optimal duty better "
                f"(test RMS {math.sqrt(e['test']):.4f}), imitation does not give it margins. Not adopted as "
                "`ann-improved`.", ""]
    else:
        out += ["", "Its linearised loop is stable and meets the margin spec at every equilibrium of the envelope.", ""]
    return out
