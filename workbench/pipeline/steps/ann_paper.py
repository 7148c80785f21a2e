"""Train the paper's ANN duty controller on the optimal-control dataset.

Reads the dataset of the ``default`` plan (``.cache/dataset/default``, regenerated through
:mod:`workbench.dataset.generate` when missing), trains one network per candidate hidden shape (two sigmoid
layers, as in the paper; sizes not given there, so chosen here by validation MSE), evaluates the
chosen one once on the test set and writes:

* ``workbench/data/designs/ann_weights.json`` — the weights file the ``ann`` controller loads;
* ``reports/ann/training.json``, ``training.md``, ``mse_per_epoch.png`` (the paper's Fig. 4) and
  ``mse_per_set.png`` (Fig. 5).

Each epoch is checkpointed in ``.cache/ann/`` (atomic ``.npz``): run the script again after an
interruption and it resumes where it stopped, ending with the same weights.

Run: ``python -m workbench.pipeline.steps.ann_paper [--dataset DIR] [--plan default] [--candidates 8x8 16x16 24x24]``.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace
from pathlib import Path

from workbench.ann.network import DEFAULT_WEIGHTS, save_weights
from workbench.ann.train import TrainConfig, select_architecture
from workbench.ann.workflow import (
    DEFAULT_CANDIDATES,
    TRAINING_CONFIG,
    dataset_for_training,
    display_path,
    finish_weights,
    parse_hidden,
    write_training_report,
)
from workbench.core.paths import cache_dir, reports_dir
from workbench.model.plant import load_plant
from workbench.pipeline.steps._command import run_command

log = logging.getLogger(__name__)

CANDIDATES = DEFAULT_CANDIDATES
CONFIG = TRAINING_CONFIG



def run(dataset=None, plan: str = "default", candidates=CANDIDATES, weights_out=None, reports=None,
        checkpoints=None, plant_name: str = "default", config: TrainConfig = CONFIG, workers: int = 1,
        scheduler: str | None = None) -> dict:
    weights_out = Path(weights_out) if weights_out else DEFAULT_WEIGHTS
    reports = Path(reports) if reports else reports_dir() / "ann"
    checkpoints = Path(checkpoints) if checkpoints else cache_dir() / "ann"
    plant = load_plant(plant_name)
    data = dataset_for_training(plant, dataset, plan=plan)
    cfg = replace(config, d_min=plant.converter.d_min, d_max=plant.converter.d_max)
    sel = select_architecture(data, [parse_hidden(c) for c in candidates], cfg, checkpoint_dir=checkpoints,
                              workers=workers, scheduler=scheduler)
    weights = finish_weights(sel, data, plant)
    save_weights(weights, weights_out)
    shown = display_path(weights_out)
    rep = write_training_report(sel, data, reports, weights_path=shown, elapsed_s=sel.training_s)
    log.info(f"ann: chose {rep['architecture']}; MSE train {rep['train_mse']:.3e}, validation "
                     f"{rep['val_mse']:.3e}, test {rep['test_mse']:.3e}; wrote {shown} and {reports}\n")
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="dataset folder (default: the plan's, generated if missing)")
    ap.add_argument("--plan", default="default", help="dataset plan to regenerate a missing dataset")
    ap.add_argument("--candidates", nargs="+", default=list(CANDIDATES), help="hidden shapes, e.g. 8x8 16x16")
    ap.add_argument("--out", default=None, help=f"weights file (default {DEFAULT_WEIGHTS})")
    ap.add_argument("--reports", default=None, help="report folder (default reports/ann)")
    ap.add_argument("--checkpoints", default=None, help="checkpoint folder (default .cache/ann)")
    ap.add_argument("--plant", default="default")
    ap.add_argument("--workers", type=int, default=1, help="local worker processes for the candidates' runs")
    ap.add_argument("--scheduler", default=None, help="Dask scheduler address for the candidates' runs")
    args = ap.parse_args(argv)
    return run_command("ann", lambda: run(args.dataset, args.plan, args.candidates, args.out, args.reports,
                                          args.checkpoints, args.plant, workers=args.workers,
                                          scheduler=args.scheduler), log)


if __name__ == "__main__":
    raise SystemExit(main())
