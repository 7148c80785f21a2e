"""How the optimal-control criterion of the dataset shapes what the paper's network can learn.

The dataset's labels are the optimal duties of :mod:`workbench.dataset.ocp`.  With the duty-rate weight
small, the optimum is close to time-optimal: bang-like duty moves right after every change and a
braking manoeuvre at the end of a start-up that draws the module far left of its maximum-power
point, all of them functions of the inductor currents and of the irradiance, which a network on
``v_ref, v_out, v_pv, e`` does not see.  That error is information the network lacks, not a
fitting problem (a 5-nearest-neighbour fit on the same inputs does no better).  Penalising the
duty slew (``w_duty_rate``) and the PV excursion (``v_pv_min_V``) makes the optimum a smoother
function of what the network measures, at the price of slower optimal transients.

For each variant of :data:`VARIANTS` this script regenerates the default plan's dataset with
those two OCP settings (``.cache/ocp_weight_study/<label>/``, per-trajectory cache, resumable),
trains the paper's network on it with the paper network's settings and selection rule
(``workbench/pipeline/steps/ann_paper.py``), and measures:

* the test-set RMS duty error (target < 0.005), per scenario group;
* how much slower the optimum itself becomes: the mean time the start-up trajectories take to
  enter the 2 % band;
* the paper's network in closed loop on the paper's scenarios (switched simulation, the targets of
  ``workbench/pipeline/steps/ann_study.py``).

Writes ``reports/dataset/ocp_weights.json`` and ``ocp_weights.md``.  Not part of
``workbench report`` (six datasets take about 15 minutes on 2 cores); run it after a change of
the OCP or of the plan: ``python -m workbench.pipeline.steps.ocp_weights [--variants LABEL ...]``.
"""

from __future__ import annotations

import argparse
import logging
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from workbench.ann.network import forward, save_weights
from workbench.ann.train import select_architecture
from workbench.ann.workflow import (
    DEFAULT_CANDIDATES,
    TRAINING_CONFIG,
    dataset_for_training,
    finish_weights,
    parse_hidden,
)
from workbench.core.errors import WorkbenchError
from workbench.core.io import atomic_write_json, atomic_write_text
from workbench.core.paths import cache_dir, reports_dir
from workbench.dataset.generate import generate_dataset
from workbench.dataset.plan import load_plan
from workbench.model.plant import load_plant
from workbench.pipeline.steps._command import run_command
from workbench.sim.metrics import band_entry_time
from workbench.study.acceptance import closed_loop

log = logging.getLogger(__name__)

# (label, w_duty_rate, v_pv_min_V): the first is the criterion of the first dataset.
VARIANTS = (("rate0.01", 0.01, 0.0), ("rate0.01-pv", 0.01, 29.55), ("rate0.1-pv", 0.1, 29.55),
            ("rate0.3", 0.3, 0.0), ("rate0.3-pv", 0.3, 29.55), ("rate1", 1.0, 0.0), ("rate1-pv", 1.0, 29.55))
RMS_TARGET = 0.005


def _group_rms(ds, pred) -> dict:
    a = ds.arrays
    err = pred - a["duty"]
    test = a["split"] == 2
    rowg = np.repeat(a["traj_group"], a["traj_length"])
    out = {}
    for gi, g in enumerate(ds.manifest["groups"]):
        s = test & (rowg == gi)
        if s.any():
            out[g["name"] if isinstance(g, dict) else str(g)] = float(np.sqrt(np.mean(err[s] ** 2)))
    return out


def _startup_band_time(ds, band: float = 0.02) -> float:
    """Mean time the start-up trajectories of the dataset take to enter the band for good [s]
    (:func:`workbench.sim.metrics.band_entry_time`, on the OCP's nodes); power-limited ones and
    those without an entry (ending outside the band, or never leaving it) are left out."""
    a = ds.arrays
    kinds = ds.manifest["kinds"]
    k = kinds.index("startup")
    times = []
    for i in np.flatnonzero(a["traj_kind"] == k):
        o, n = int(a["traj_offset"][i]), int(a["traj_length"][i])
        if a["power_limited"][o:o + n].any():
            continue
        t = band_entry_time(a["t"][o:o + n], a["v_out"][o:o + n], a["v_ref"][o:o + n], band)
        if t is not None:
            times.append(t)
    return float(np.mean(times)) if times else math.nan


def run_variant(label: str, w_rate: float, v_pv_min: float, plant, workers: int | None = None) -> dict:
    folder = cache_dir() / "ocp_weight_study" / label
    plan = load_plan("default")
    plan = replace(plan, ocp=replace(plan.ocp, w_duty_rate=w_rate, v_pv_min_V=v_pv_min))
    t0 = time.perf_counter()
    ds, _ = generate_dataset(plan, folder, workers=workers, progress=True)  # from its cache once solved
    gen_s = time.perf_counter() - t0
    data = dataset_for_training(plant, folder)
    cfg = replace(TRAINING_CONFIG, d_min=plant.converter.d_min, d_max=plant.converter.d_max)
    sel = select_architecture(data, [parse_hidden(c) for c in DEFAULT_CANDIDATES], cfg, checkpoint_dir=folder / "ann")
    w = finish_weights(sel, data, plant)
    a = ds.arrays
    pred = forward(w, ds.ann_inputs())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "weights.json"
        save_weights(w, path)
        cl, _ = closed_loop(plant, "ann", weights=path)
    segs = [dict(s, scenario=scn, segment=k + 1) for scn, c in cl.items() for k, s in enumerate(c["segments"])]
    feas = [s for s in segs if s["feasible"]]
    return {"label": label, "w_duty_rate": w_rate, "v_pv_min_V": v_pv_min, "dataset_sha256": ds.manifest["sha256"],
            "n_trajectories": int(len(a["traj_id"])), "architecture": w.architecture.label,
            "test_rms": math.sqrt(sel.test_mse), "val_rms": math.sqrt(sel.val_mse), "group_rms": _group_rms(ds, pred),
            "ocp_startup_band_s": _startup_band_time(ds), "generation_s": gen_s,
            "segments": segs, "n_feasible": len(feas), "n_meet": sum(bool(s["meets_targets"]) for s in feas),
            "max_sse_feasible_V": max(s["steady_state_error_V"] for s in feas),
            "max_overshoot_feasible_pct": max(s["overshoot_pct"] for s in feas),
            "max_settling_feasible_s": (None if any(s["settling_time_s"] is None for s in feas)
                                        else max(s["settling_time_s"] for s in feas))}


def run(labels=None, out=None, workers: int | None = None) -> dict:
    out = Path(out) if out else reports_dir() / "dataset"
    plant = load_plant("default")
    chosen = [v for v in VARIANTS if labels is None or v[0] in labels]
    if not chosen:
        raise WorkbenchError(f"no variant among {labels}; known: {', '.join(v[0] for v in VARIANTS)}")
    default = load_plan("default").ocp
    rows = []
    for label, w, v in chosen:
        log.info(f"variant {label}: w_duty_rate {w:g}, v_pv_min {v:g} V")
        rows.append(run_variant(label, w, v, plant, workers))
        r = rows[-1]
        log.info(f"  test RMS {r['test_rms']:.4f}; closed loop {r['n_meet']}/{r['n_feasible']} segments")
    result = {"variants": rows, "rms_target": RMS_TARGET,
              "default_plan": {"w_duty_rate": default.w_duty_rate, "v_pv_min_V": default.v_pv_min_V}}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "ocp_weights.json", result)
    atomic_write_text(out / "ocp_weights.md", markdown(result))
    return result


def _ms(x) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{1000 * x:.1f}"


def markdown(r: dict) -> str:
    rows = r["variants"]
    groups = list(rows[0]["group_rms"])
    d = r["default_plan"]
    lines = ["# The optimal-control criterion of the dataset and what the paper's network learns", "",
             "Each row regenerates the default plan's dataset with the given duty-rate weight and PV-voltage floor "
             "of the optimal-control problem, trains the paper's network on it (same settings and selection rule) "
             "and runs it alone on the paper's scenarios (switched simulation). "
             f"The default plan uses w_duty_rate = {d['w_duty_rate']:g}, v_pv_min = {d['v_pv_min_V']:g} V. "
             f"Target: test RMS duty error < {r['rms_target']:g}.", "",
             "| variant | w_duty_rate | v_pv_min [V] | network | test RMS | optimal start-up into 2 % [ms] | "
             "feasible segments meeting the targets | max overshoot [%] | max settling [ms] | max sse [V] |",
             "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    for v in rows:
        mark = "" if v["test_rms"] < r["rms_target"] else " **x**"
        lines.append(f"| {v['label']} | {v['w_duty_rate']:g} | {v['v_pv_min_V']:g} | {v['architecture']} | "
                     f"{v['test_rms']:.4f}{mark} | {_ms(v['ocp_startup_band_s'])} | {v['n_meet']} of {v['n_feasible']} | "
                     f"{v['max_overshoot_feasible_pct']:.2f} | {_ms(v['max_settling_feasible_s'])} | "
                     f"{v['max_sse_feasible_V']:.2f} |")
    lines += ["", "Test RMS duty error per scenario group:", "",
              "| variant | " + " | ".join(groups) + " |", "|---|" + "---:|" * len(groups)]
    for v in rows:
        lines.append(f"| {v['label']} | " + " | ".join(f"{v['group_rms'].get(g, math.nan):.4f}" for g in groups) + " |")
    lines += ["", "Closed-loop segments that miss the targets (settled within 2 % in under 100 ms, overshoot under 5 %):", ""]
    for v in rows:
        miss = [f"{s['scenario']} #{s['segment']}" for s in v["segments"] if s["feasible"] and not s["meets_targets"]]
        lines.append(f"* {v['label']}: {', '.join(miss) or 'none'}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=None, help="labels of VARIANTS (default: all)")
    ap.add_argument("--out", default=None, help="report folder (default reports/dataset)")
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args(argv)
    return run_command("ocp-weights", lambda: run(args.variants, args.out, args.workers), log)


if __name__ == "__main__":
    raise SystemExit(main())
