"""The network with one control interval of memory (``ann-memory``): trained, stored and judged.

Tried and not adopted unless its loop meets the margin spec (:mod:`workbench.ann.memory` says how it
is trained and judged).  It runs with the start-up interlock, charge mode and maximum-power cap of
``ann-improved``: the same rules (:func:`workbench.ann.improved_design.choose_charge`, the
maximum-power table, :data:`~workbench.ann.improved_design.INTERLOCK_FRACTION`), none of which
depends on a network, so this step needs only the dataset and runs beside the improved ANN's
design and its search.

Writes ``workbench/data/designs/ann_memory.json`` (weights with the controller settings),
``reports/ann/memory/`` (training report, margin table) and ``reports/ann/memory.json`` /
``memory.md``; training checkpoints in ``.cache/ann_memory/`` (an interrupted run resumes).

Run: ``python -m workbench.pipeline.steps.ann_memory [--dataset DIR] [--candidates 8x8 16x16 32x32] [--plant FILE]``.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from workbench.ann.improved_design import INTERLOCK_FRACTION, choose_charge
from workbench.ann.memory import memory_markdown, memory_study
from workbench.ann.workflow import DEFAULT_CANDIDATES, TRAINING_CONFIG
from workbench.controllers.mpp import mpp_map
from workbench.core.io import atomic_write_json, atomic_write_text
from workbench.core.paths import designs_dir, reports_dir
from workbench.model.plant import load_plant
from workbench.pipeline.steps._command import run_command
from workbench.study.acceptance import closed_loop
from workbench.tuning.pid_design import load_spec

log = logging.getLogger(__name__)


def run(out=None, reports=None, plant_name: str = "default", dataset=None, candidates=None,
        checkpoints=None, workers: int = 1, scheduler: str | None = None) -> dict:
    reports = Path(reports) if reports else reports_dir() / "ann"
    plant = load_plant(plant_name)
    t0 = time.perf_counter()
    spec = load_spec(designs_dir() / "pid_spec.toml").margins  # the PID's margin spec
    charge, _scan, _table = choose_charge(plant, spec)  # the improved ANN's charge mode, by its rule
    mpp = mpp_map(plant.pv, plant.load.temperature_C)
    result = memory_study(plant, TRAINING_CONFIG, tuple(candidates or DEFAULT_CANDIDATES), closed_loop, dataset, out,
                          reports / "memory", checkpoints, precharge_fraction=INTERLOCK_FRACTION, mpp=mpp, spec=spec,
                          startup=charge, workers=workers, scheduler=scheduler)
    result["elapsed_s"] = time.perf_counter() - t0
    reports.mkdir(parents=True, exist_ok=True)
    atomic_write_json(reports / "memory.json", result)
    atomic_write_text(reports / "memory.md", "\n".join(memory_markdown(result)) + "\n")
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="dataset folder (default: the default plan's, generated if missing)")
    ap.add_argument("--candidates", nargs="+", default=None, help="hidden shapes (default: the paper network's)")
    ap.add_argument("--out", default=None, help="weights file (default: the shipped ann_memory.json)")
    ap.add_argument("--checkpoints", default=None, help="checkpoint folder (default .cache/ann_memory)")
    ap.add_argument("--reports", default=None, help="report folder (default reports/ann)")
    ap.add_argument("--plant", default="default")
    ap.add_argument("--workers", type=int, default=1, help="local worker processes for the candidates' runs")
    ap.add_argument("--scheduler", default=None, help="Dask scheduler address for the candidates' runs")
    args = ap.parse_args(argv)
    return run_command("ann-memory", lambda: run(
        args.out, args.reports, args.plant, dataset=args.dataset, candidates=args.candidates,
        checkpoints=args.checkpoints, workers=args.workers, scheduler=args.scheduler), log)


if __name__ == "__main__":
    raise SystemExit(main())
