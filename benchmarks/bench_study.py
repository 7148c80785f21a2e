"""Wall time of a study and of a converter sweep, each into a fresh folder (nothing cached).

* ``--converter FILE``: a fresh ``workbench study`` of the default plant with that converter file
  (a modified converter: other L, C, f_sw), full quality (``--fast`` for the toy sizes), with 1 and
  with 2 worker processes (``--workers 1 2``); printed: the wall time, each step's time (from the
  study's ``report_run.json``) and the ratio of the two wall times.  The full study takes tens of
  minutes per run here.
* ``sweep`` (the default): a 2-point grid (``Co`` at 130 and 260 uF on the default plant) with the
  ``pid`` steps, with 1 and with 2 worker processes (``--size fast``: the 2 x 2 PID grid, the
  default; ``--size full``: the full design grid); printed: the wall time, each variant's time and
  the rerun that skips them.
* ``study`` (``--study``): a fast ``workbench study`` of the default plant (about 4 minutes here).

Run from the checkout::

    python benchmarks/bench_study.py [--size fast|full] [--study] [--json out.json]
    python benchmarks/bench_study.py --converter my_conv.toml [--workers 1 2] [--fast] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from workbench.core.io import atomic_write_json

GRID = '[meta]\ndescription = "two output capacitors"\n\n[grid]\nCo = { values = [130.0, 260.0], unit = "uF" }\n'


def bench_sweep(size: str, workers: int) -> dict:
    from workbench.sweep import SweepSpec, run_sweep

    with tempfile.TemporaryDirectory() as tmp:
        grid = Path(tmp) / "grid.toml"
        grid.write_text(GRID)
        spec = SweepSpec(grid=grid, out=Path(tmp) / "sweep", fast=size == "fast", workers=workers)
        t0 = time.perf_counter()
        path = run_sweep(spec)
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_sweep(spec)  # every variant finished: skipped
        rerun = time.perf_counter() - t0
        rows = json.loads((path.parent / "sweep.json").read_text())["rows"]
    return {"size": size, "workers": workers, "wall_s": wall, "rerun_s": rerun,
            "variants": {r["variant"]: {"elapsed_s": r["elapsed_s"], "status": r["status"]} for r in rows}}


def bench_study() -> dict:
    from workbench.model.plant import load_plant
    from workbench.pipeline.study import StudySpec, run_study

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_study(StudySpec(out=Path(tmp) / "study", fast=True), load_plant())
        return {"fast_study_s": time.perf_counter() - t0}


def bench_converter_study(converter: str, workers: int, fast: bool) -> dict:
    """A fresh study of the default plant with ``converter``: wall time and each step's [s]."""
    from workbench.model.plant import load_plant
    from workbench.pipeline.study import StudySpec, run_study

    with tempfile.TemporaryDirectory() as tmp:
        spec = StudySpec(out=Path(tmp) / "study", converter=converter, fast=fast, workers=workers)
        t0 = time.perf_counter()
        run_study(spec, load_plant(converter=converter))
        wall = time.perf_counter() - t0
        run = json.loads((spec.out / "report_run.json").read_text())
    return {"converter": converter, "fast": fast, "workers": workers, "wall_s": wall, "steps": run["steps"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=("fast", "full"), default="fast", help="PID grid of the sweep's variants")
    ap.add_argument("--study", action="store_true", help="also time a fast study of the default plant")
    ap.add_argument("--json", default=None)
    ap.add_argument("--converter", default=None, help="time a fresh study with this converter file instead")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts of --converter's studies")
    ap.add_argument("--fast", action="store_true", help="--converter's studies at the toy sizes")
    args = ap.parse_args(argv)
    if args.converter is not None:
        runs = [bench_converter_study(args.converter, w, args.fast) for w in args.workers]
        for r in runs:
            steps = ", ".join(f"{k} {v:.0f} s" for k, v in r["steps"].items())
            print(f"study of {r['converter']} ({'fast' if r['fast'] else 'full'}, {r['workers']} worker(s)): "
                  f"{r['wall_s']:.0f} s ({r['wall_s'] / 60:.1f} min); steps: {steps}")
        if len(runs) > 1:
            print(f"wall-time ratio {runs[0]['workers']} / {runs[-1]['workers']} workers: "
                  f"{runs[0]['wall_s'] / runs[-1]['wall_s']:.2f}")
        if args.json:
            atomic_write_json(args.json, {"studies": runs})
        return 0
    out = {"sweep": [bench_sweep(args.size, w) for w in (1, 2)]}
    for r in out["sweep"]:
        per = ", ".join(f"{k} {v['elapsed_s']:.1f} s" for k, v in r["variants"].items())
        print(f"sweep ({r['size']}, 2 variants, {r['workers']} worker(s)): {r['wall_s']:.1f} s ({per}); "
              f"rerun {r['rerun_s']:.1f} s")
    if args.study:
        out["study"] = bench_study()
        print(f"fast study of the default plant: {out['study']['fast_study_s']:.0f} s")
    if args.json:
        atomic_write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
