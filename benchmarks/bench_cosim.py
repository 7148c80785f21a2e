"""What a co-simulated second costs against a plain ngspice run of the same circuit.

Runs the same window of the converter at the nominal point (periodic steady state of the PI's
start duty, 1000 W/m2, 250 V) four ways and prints the wall times and their ratios::

    python benchmarks/bench_cosim.py [t_end] [devices] [repeats]

* ``batch``: ``ngspice -b`` on the open-loop netlist (PULSE gate at the fixed duty), the reference
  of :mod:`benchmarks.bench_ngspice_ref` (process start and raw-file writing included);
* ``library``: the same netlist in libngspice in this process (no external source);
* ``cosim-const``: :func:`workbench.cosim.cosimulate` with a constant duty (the co-simulation
  mechanism alone: external gate, breakpoints, a sample per period);
* ``cosim-pi``: the same with the harness PI (:func:`workbench.verify.simple_pi`).

The machine's load changes wall times between runs; the four are interleaved and the minimum
of ``repeats`` runs is printed.  The ``ideal`` device level uses c_oss = 10 pF (the switched
model's comparison setting), the ``spice`` level the plant file's values.
"""

from __future__ import annotations

import sys
import time

from workbench.control_interface import ConstantDuty, SimplePI
from workbench.cosim import SAVE_VECTORS, cosimulate
from workbench.libngspice import Client, shared
from workbench.netlist import netlist
from workbench.ngspice import run_transient
from workbench.operating import operating_point
from workbench.plant import load_plant
from workbench.switched import periodic_steady_state

__all__ = ["bench"]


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
    walls: dict[str, list[float]] = {"batch": [], "library": [], "cosim-const": [], "cosim-pi": []}
    points = {}
    for _ in range(repeats):
        walls["batch"].append(run_transient(text, vectors=("v_out",), timeout_s=3600.0).wall_s)
        ng.load(text)
        t0 = time.perf_counter()
        ng.run(Client())
        walls["library"].append(time.perf_counter() - t0)
        points["library"] = ng.vector("time").size
        r = cosimulate(plant, ConstantDuty(d), t_end=t_end, irradiance=1000.0, x0=x0, duty0=d, devices=devices)
        walls["cosim-const"].append(r.wall_s)
        points["cosim-const"] = r.n_points
        pi = SimplePI(1e-4, 0.05, d_min=c.d_min, d_max=c.d_max, duty0=d)
        r = cosimulate(plant, pi, t_end=t_end, irradiance=1000.0, v_ref=250.0, x0=x0, duty0=d, devices=devices)
        walls["cosim-pi"].append(r.wall_s)
        points["cosim-pi"] = r.n_points
    best = {k: min(v) for k, v in walls.items()}
    return {"t_end_s": t_end, "devices": devices, "wall_s": best, "points": points,
            "s_per_simulated_s": {k: v / t_end for k, v in best.items()},
            "ratio_to_batch": {k: v / best["batch"] for k, v in best.items()}}


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    t_end = float(argv[0]) if argv else 0.03
    devices = argv[1] if len(argv) > 1 else "ideal"
    repeats = int(argv[2]) if len(argv) > 2 else 2
    b = bench(t_end, devices, repeats)
    print(f"{t_end:g} s of the converter, devices '{devices}', minimum of {repeats} interleaved runs")
    for k, w in b["wall_s"].items():
        pts = b["points"].get(k)
        print(f"  {k:12s} {w:7.2f} s wall  {b['s_per_simulated_s'][k]:7.1f} s per simulated s  "
              f"{b['ratio_to_batch'][k]:5.2f} x batch" + (f"  ({pts} points)" if pts else ""))


if __name__ == "__main__":
    main()
