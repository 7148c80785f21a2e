"""Closed-loop cases per minute of the falsification search, with 1 and 2 local workers, in one run.

The same seeded cases (the search's Sobol start, ``--cases`` of them, up to 0.4 s of simulated
time each on the switched simulation) are run once in this process and once on a pool of two
worker processes, each into a fresh folder (nothing cached), after a warm-up run that compiles or
loads the simulator's kernel.  Printed: cases per minute for each, the speed-up, the mean
simulated time per case, and the time 2000 cases would take at the measured 2-worker rate.
``--full`` runs a whole 2000-case search with 2 workers instead of projecting it.

    python benchmarks/bench_falsify.py [--controller pid] [--cases 64] [--full] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from workbench.core.io import atomic_write_json
from workbench.model.plant import load_plant
from workbench.study.cases import Case
from workbench.study.falsify import falsify


def _run(plant, controller, cases, workers, budget=None):
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = falsify(plant, controller, out=Path(tmp) / "f", budget=budget or cases, workers=workers, seed=0,
                      progress=False, figures=False)
        wall = time.perf_counter() - t0
    sim_s = sum(Case.from_dict(r["case"]).scenario(plant).t_end_s for r in res.records.values())
    return {"workers": workers, "cases": len(res.order), "wall_s": wall, "cases_per_min": 60.0 * len(res.order) / wall,
            "mean_simulated_s": sim_s / max(1, len(res.order)), "violations": res.summary()["cases_with_violation"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pid")
    ap.add_argument("--cases", type=int, default=64)
    ap.add_argument("--full", action="store_true", help="run 2000 cases with 2 workers")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    plant = load_plant()
    _run(plant, args.controller, 2, 1)  # warm-up: the kernel's compile or cache load
    rows = [_run(plant, args.controller, args.cases, 1), _run(plant, args.controller, args.cases, 2)]
    for r in rows:
        print(f"{r['workers']} worker(s): {r['cases']} cases in {r['wall_s']:.1f} s = {r['cases_per_min']:.0f} cases/min "
              f"(mean {r['mean_simulated_s']:.3f} s simulated per case)")
    speedup = rows[1]["cases_per_min"] / rows[0]["cases_per_min"]
    print(f"speed-up with 2 workers: {speedup:.2f}x; 2000 cases at this rate: "
          f"{2000 / rows[1]['cases_per_min']:.1f} min (target < 10 min)")
    out = {"controller": args.controller, "rows": rows, "speedup": speedup,
           "projected_2000_min": 2000 / rows[1]["cases_per_min"]}
    if args.full:
        full = _run(plant, args.controller, 2000, 2)
        print(f"full search: 2000 cases with 2 workers in {full['wall_s'] / 60:.1f} min")
        out["full"] = full
    if args.json:
        atomic_write_json(args.json, out)
    else:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
