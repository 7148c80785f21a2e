"""Speed of the optimal-control problem and of the default dataset plan.

(i)  OCPs per minute on one core: the first ``--per-group`` scenarios of every group of the
     ``default`` plan solved in this process, after one warm-up solve that builds the solvers
     (reported separately); wall and CPU time (the machine is shared, the CPU time is the steadier).
     A scenario is one OCP per chunk (:mod:`workbench.dataset.plan`: re-planned at every change).
(ii) the ``default`` plan regenerated from scratch (empty cache, ``--workers`` processes) into a
     temporary folder: wall time, scenarios per minute, the CPU time of all processes (divided
     by the worker count: the wall time on otherwise idle cores), the dataset's sizes, and whether
     its SHA-256 equals the committed ``workbench/data/designs/dataset`` one (same plan, seed and code).

    python benchmarks/bench_ocp.py [--per-group 2] [--workers 2] [--no-plan] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time

import numpy as np

from workbench.core.io import atomic_write_json
from workbench.core.paths import designs_dir
from workbench.dataset.generate import generate_dataset, solve_scenario
from workbench.dataset.plan import load_plan, sample_scenarios


def bench_ocps(per_group: int) -> dict:
    plan = load_plan("default")
    plant = plan.plant()
    scenarios = sample_scenarios(plan, plant)
    picked = []
    for g in plan.groups:
        picked += [s for s in scenarios if s.group == g.name][:per_group]
    t0 = time.perf_counter()
    solve_scenario(plant, plan.ocp, picked[0])  # builds the solver of this horizon
    warm = time.perf_counter() - t0
    wall, cpu, iters, n_int = [], [], [], []
    for sc in picked:
        t, c = time.perf_counter(), time.process_time()
        rec = solve_scenario(plant, plan.ocp, sc)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        iters.append(int(rec["iterations"]))
        n_int.append(sc.n_intervals)
    solves = sum(len(s.chunks) for s in picked)
    return {"scenarios": len(picked), "ocps": solves, "first_solve_s": warm, "wall_s": float(np.sum(wall)), "cpu_s": float(np.sum(cpu)),
            "ocps_per_min_wall": 60.0 * solves / float(np.sum(wall)),
            "ocps_per_min_cpu": 60.0 * solves / float(np.sum(cpu)),
            "median_iterations": float(np.median(iters)), "median_intervals": float(np.median(n_int)),
            "slowest_s": float(np.max(wall))}


def _committed_sha():
    """SHA-256 of the committed default dataset (``workbench/data/designs/dataset``), if there is one."""
    path = designs_dir() / "dataset" / "manifest.json"
    return json.loads(path.read_text()).get("sha256") if path.exists() else None


def bench_plan(workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        s0 = resource.getrusage(resource.RUSAGE_SELF)
        data, stats = generate_dataset("default", tmp, workers=workers, progress=True)
        solves = sum(len(s["chunks"]) for s in data.manifest["scenarios"])
        wall = time.perf_counter() - t0
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        s1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu = sum(getattr(b, f) - getattr(a, f) for a, b in ((c0, c1), (s0, s1)) for f in ("ru_utime", "ru_stime"))
        return {"workers": stats.workers, "wall_s": wall, "cpu_s": cpu, "scenarios": stats.scenarios, "ocps": solves,
                "ocps_per_min_cpu": 60.0 * solves / cpu,
                "solved": stats.solved, "rejected": stats.rejected,
                "ocps_per_min": 60.0 * stats.scenarios / wall, "samples": data.n_samples,
                "wall_on_free_cores_s": cpu / stats.workers, "sha256": data.sha256,
                "same_as_committed": _committed_sha() == data.sha256,
                "dataset_bytes": (data.path / "dataset.npz").stat().st_size}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-group", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-plan", action="store_true", help="skip regenerating the default plan")
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    out = {"ocp": bench_ocps(args.per_group)}
    o = out["ocp"]
    print(f"OCP: {o['scenarios']} scenarios of the default plan = {o['ocps']} OCPs (median {o['median_intervals']:.0f} intervals, "
          f"{o['median_iterations']:.0f} IPOPT iterations): {o['ocps_per_min_wall']:.1f} OCPs/min wall, "
          f"{o['ocps_per_min_cpu']:.1f} OCPs/min CPU on one core (first solve incl. build {o['first_solve_s']:.2f} s, "
          f"slowest {o['slowest_s']:.2f} s)")
    if not args.no_plan:
        out["plan"] = p = bench_plan(args.workers)
        print(f"default plan: {p['scenarios']} scenarios ({p['rejected']} rejected) in {p['wall_s']:.1f} s wall on "
              f"{p['workers']} workers = {p['ocps_per_min']:.1f} scenarios/min; {p['ocps']} OCPs in {p['cpu_s']:.0f} CPU-s "
              f"({p['ocps_per_min_cpu']:.0f} OCPs per CPU-minute, = {p['wall_on_free_cores_s']:.0f} s on "
              f"{p['workers']} otherwise idle cores); {p['samples']} samples, "
              f"{p['dataset_bytes'] / 1e6:.2f} MB; byte-identical to workbench/data/designs/dataset: {p['same_as_committed']}")
    if args.json:
        atomic_write_json(args.json, out)


if __name__ == "__main__":
    main()
