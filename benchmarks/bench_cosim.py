"""What a co-simulated second costs against a plain ngspice run of the same circuit.

Runs the same window of the converter at the nominal point (periodic steady state of the PI's
start duty, 1000 W/m2, 250 V) four ways and prints the wall times and their ratios::

    python benchmarks/bench_cosim.py [t_end] [devices] [repeats]
    python benchmarks/bench_cosim.py scenario NAME [controller] [devices] [t_end] [out.json]

* ``batch``: ``ngspice -b`` on the open-loop netlist (PULSE gate at the fixed duty), the reference
  of :mod:`benchmarks.bench_ngspice_ref` (process start and raw-file writing included);
* ``library``: the same netlist in libngspice in this process (no external source);
* ``cosim-const``: :func:`workbench.study.cosim.cosimulate` with a constant duty (the co-simulation
  mechanism alone: external gate, breakpoints, a sample per period);
* ``cosim-pi``: the same with the harness PI (:func:`workbench.controllers.pi.simple_pi`).

The ``scenario`` form co-simulates a whole scenario and runs the same scenario on the switched
simulation (:func:`workbench.study.verify.verify`), then prints the co-simulation's speed and the
agreement of the two: per-period v_out, v_pv and duty, and every segment metric.

The machine's load changes wall times between runs: the four are interleaved, the minimum of
``repeats`` runs is printed, and the ratios are taken on CPU time (of the ngspice process for
``batch``, of this process otherwise), which a shared machine disturbs less.  The ``ideal`` device level uses c_oss = 10 pF (the switched
model's comparison setting), the ``spice`` level the plant file's values.
"""

from __future__ import annotations

import resource
import sys
import time

import numpy as np

from workbench.controllers.pi import SimplePI
from workbench.model.operating import operating_point
from workbench.model.plant import load_plant
from workbench.sim.interface import ConstantDuty
from workbench.sim.switched import periodic_steady_state
from workbench.spice.libngspice import Client, shared
from workbench.spice.netlist import netlist
from workbench.spice.ngspice import run_transient
from workbench.study.cosim import SAVE_VECTORS, cosimulate

__all__ = ["bench", "compare_scenario"]


def bench(t_end: float = 0.03, devices: str = "ideal", repeats: int = 2) -> dict:
    """Wall times [s] of the four runs (minimum over ``repeats``) and the cosim/batch ratios."""
    plant = load_plant()
    if devices == "ideal":
        plant = plant.with_converter(c_oss=10e-12)
    c = plant.converter
    op = operating_point(plant, 1000.0, 250.0)
    d = op.duty
    x0 = periodic_steady_state(plant, d, 1000.0)
    text = netlist(plant, duty=d, irradiance=1000.0, t_end=t_end, x0=x0, devices=devices, save=SAVE_VECTORS)
    ng = shared()
    keys = ("batch", "library", "cosim-const", "cosim-pi")
    walls: dict[str, list[float]] = {k: [] for k in keys}
    cpus: dict[str, list[float]] = {k: [] for k in keys}
    points = {}
    for _ in range(repeats):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        walls["batch"].append(run_transient(text, vectors=("v_out",), timeout_s=3600.0).wall_s)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus["batch"].append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
        ng.load(text)
        t0, c0 = time.perf_counter(), time.process_time()
        ng.run(Client())
        walls["library"].append(time.perf_counter() - t0)
        cpus["library"].append(time.process_time() - c0)
        points["library"] = ng.vector("time").size
        r = cosimulate(plant, ConstantDuty(d), t_end=t_end, irradiance=1000.0, x0=x0, duty0=d, devices=devices)
        walls["cosim-const"].append(r.wall_s)
        cpus["cosim-const"].append(r.cpu_s)
        points["cosim-const"] = r.n_points
        pi = SimplePI(1e-4, 0.05, d_min=c.d_min, d_max=c.d_max, duty0=d)
        r = cosimulate(plant, pi, t_end=t_end, irradiance=1000.0, v_ref=250.0, x0=x0, duty0=d, devices=devices)
        walls["cosim-pi"].append(r.wall_s)
        cpus["cosim-pi"].append(r.cpu_s)
        points["cosim-pi"] = r.n_points
    wall = {k: min(v) for k, v in walls.items()}
    cpu = {k: min(v) for k, v in cpus.items()}
    return {"t_end_s": t_end, "devices": devices, "wall_s": wall, "cpu_s": cpu, "points": points,
            "cpu_s_per_simulated_s": {k: v / t_end for k, v in cpu.items()},
            "cpu_ratio_to_batch": {k: v / cpu["batch"] for k, v in cpu.items()},
            "wall_ratio_to_batch": {k: v / wall["batch"] for k, v in wall.items()}}


def compare_scenario(name: str = "paper-b", controller: str = "pi", devices: str = "ideal",
                     t_end: float | None = None) -> dict:
    """Co-simulation against the switched simulation on one scenario: speed and differences."""
    from workbench.study.cosim import cosim_scenario, truncate_scenario
    from workbench.study.scenarios import load_scenario
    from workbench.study.verify import verify

    plant = load_plant()
    if devices == "ideal":
        plant = plant.with_converter(c_oss=10e-12)
    scn = load_scenario(name)
    if t_end is not None:
        scn = truncate_scenario(scn, t_end)
    sw = verify(plant, scn, controller)
    co = cosim_scenario(plant, scn, controller, devices=devices)
    a, b = sw.result.period, co.result.period
    diff = {}
    # the keys of the reports/cosim/*.json format, which workbench.report.markdown reads
    for q, field in (("v_out", "v_out_V"), ("v_pv", "v_pv_V"), ("duty", "duty"), ("i_pv", "i_pv_A")):
        x, y = getattr(a, field), getattr(b, field)
        big = np.abs(x) > 0.1 * np.max(np.abs(x))  # relative errors where the quantity is not near 0
        diff[q] = {"max_abs": float(np.max(np.abs(y - x))),
                   "max_rel_where_above_10pct_of_max": float(np.max(np.abs(y - x)[big] / np.abs(x[big]))),
                   "mean_abs": float(np.mean(np.abs(y - x)))}
    segs = []
    for s1, s2 in zip(sw.segments, co.segments):
        m1, m2 = s1.metrics.to_dict(), s2.metrics.to_dict()
        segs.append({k: {"switched": m1[k], "cosim": m2[k],
                         "difference": (m2[k] - m1[k]) if isinstance(m1[k], float) and isinstance(m2[k], float) else None}
                     for k in m1 if isinstance(m1[k], (float, bool)) or m1[k] is None})
    r = co.result
    return {"scenario": scn.name, "controller": controller, "devices": devices, "t_end_s": r.t_end_s,
            "c_oss_F": plant.converter.c_oss, "cosim_wall_s": r.wall_s, "switched_wall_s": sw.wall_s,
            "cosim_s_per_simulated_s": r.wall_s / r.t_end_s, "cosim_cpu_s": r.cpu_s,
            "cosim_cpu_s_per_simulated_s": r.cpu_s / r.t_end_s, "accepted_points": r.n_points,
            "late_samples": r.late_samples, "period_differences": diff, "segments": segs}


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "scenario":
        import json

        name = argv[1] if len(argv) > 1 else "paper-b"
        ctrl = argv[2] if len(argv) > 2 else "pi"
        dev = argv[3] if len(argv) > 3 else "ideal"
        t_end = float(argv[4]) if len(argv) > 4 and argv[4] != "-" else None
        res = compare_scenario(name, ctrl, dev, t_end)
        text = json.dumps(res, indent=1, default=float)
        if len(argv) > 5:
            from workbench.core.io import atomic_write_text

            atomic_write_text(argv[5], text + "\n")
        print(text)
        return
    t_end = float(argv[0]) if argv else 0.03
    devices = argv[1] if len(argv) > 1 else "ideal"
    repeats = int(argv[2]) if len(argv) > 2 else 2
    b = bench(t_end, devices, repeats)
    print(f"{t_end:g} s of the converter, devices '{devices}', minimum of {repeats} interleaved runs "
          "(CPU time: ngspice process for batch, this process otherwise)")
    for k, w in b["wall_s"].items():
        pts = b["points"].get(k)
        print(f"  {k:12s} {b['cpu_s'][k]:7.2f} s CPU {b['cpu_s_per_simulated_s'][k]:7.1f} s per simulated s  "
              f"{b['cpu_ratio_to_batch'][k]:5.2f} x batch   (wall {w:6.2f} s, {b['wall_ratio_to_batch'][k]:5.2f} x)"
              + (f"  {pts} points" if pts else ""))

if __name__ == "__main__":
    main()
