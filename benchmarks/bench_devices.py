"""Wall time of the switched model's device levels against ngspice on the same case.

Case: open loop at the nominal point (1000 W/m2, D = 0.53, 445 ohm), ``--t-end`` (default 30 ms)
from the level's periodic steady state, 20 samples per period, raw samples recorded; ngspice runs
the netlist of the same level (``ideal``: the ideal netlist with the plant's 1 nF, ``capacitive``:
the same circuit, ``full``: MUR840/IRFP264 device models) over the same window at its default step
(T_sw / 200).  Ours: best and median of ``--repeat`` runs after a warm-up (JIT and the propagators
are built once per converter, level and load).  Wall and CPU time of both (ngspice's CPU time is
its child process's); the machine is shared, so the ratio is taken on the CPU times (the best of
ours against ngspice's).

    python benchmarks/bench_devices.py [--repeat 3] [--t-end 0.03] [--json out.json]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np

from workbench.core.io import atomic_write_json
from workbench.model.plant import load_plant
from workbench.sim.interface import ConstantDuty
from workbench.sim.switched import simulate
from workbench.spice.fidelity import NETLIST_OF_LEVEL, _start
from workbench.spice.netlist import netlist
from workbench.spice.ngspice import run_transient

G, D, R = 1000.0, 0.53, 445.0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--t-end", type=float, default=0.03)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    base = load_plant()
    out = {"case": {"irradiance_W_m2": G, "duty": D, "load_ohm": R, "t_end_s": args.t_end}, "levels": {}}
    for level in ("ideal", "capacitive", "full"):
        plant = base.with_devices(level)
        x0 = np.asarray(_start(plant, D, G, R), dtype=float)
        kw = dict(t_end=args.t_end, irradiance=G, load=R, x0=x0, duty0=D, samples_per_period=20)
        t = time.perf_counter()
        simulate(plant, ConstantDuty(D), **kw)
        first = time.perf_counter() - t
        walls, cpus = [], []
        for _ in range(args.repeat):
            t, c = time.perf_counter(), time.process_time()
            simulate(plant, ConstantDuty(D), **kw)
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        ng = run_transient(netlist(plant, duty=D, irradiance=G, R_load=R, t_end=args.t_end, x0=x0[:6],
                                   devices=NETLIST_OF_LEVEL[level]))
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        ng_cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        row = {"first_call_s": first, "best_wall_s": min(walls), "median_wall_s": statistics.median(walls),
               "best_cpu_s": min(cpus), "ngspice_wall_s": ng.wall_s, "ngspice_cpu_s": ng_cpu,
               "ratio_cpu": ng_cpu / min(cpus), "ratio_wall": ng.wall_s / min(walls)}
        out["levels"][level] = row
        print(f"{level:10s} ours CPU {row['best_cpu_s'] * 1e3:7.1f} ms, wall {row['best_wall_s'] * 1e3:7.1f} ms "
              f"(median {row['median_wall_s'] * 1e3:.1f}; first call {first:.2f} s incl. propagators)   "
              f"ngspice CPU {ng_cpu:6.2f} s, wall {ng.wall_s:6.2f} s   ratio CPU {row['ratio_cpu']:5.0f}x, "
              f"wall {row['ratio_wall']:5.0f}x", flush=True)
    if args.json:
        atomic_write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
