"""Cost per call of the ANN's forms, for the once-per-switching-period controller call.

Cases (the committed weights ``workbench/data/designs/ann_weights.json`` when present, else a random 4-16-16-1
network):

* ``FastAnn(v_ref, v_out, v_pv)`` — the numpy form the switched simulation calls;
* ``AnnController.step(measurement)`` — the same plus the controller's bookkeeping;
* ``forward(weights, x)`` — the reference numpy forward pass on one sample and per sample of a
  batch of 10 000;
* the CasADi Function on one sample (numeric call);
* the registered ``ann-improved`` controller's step (network, interlock, PV guard) and the
  ``ann-memory`` controller's step averaged over its update interval (when their files exist).

Each figure is the best CPU (process) time of ``--repeat`` timing runs of ``--number`` calls (the
machine is shared: wall time depends on the other load, CPU time much less).  The target is under 10 us per call: at 30 kHz a period lasts 33 us.

    python benchmarks/bench_ann.py [--repeat 7] [--number 20000] [--json out.json]
"""

from __future__ import annotations

import argparse
import sys
import time
import timeit

import numpy as np

from workbench.ann.controller import AnnController
from workbench.ann.network import (
    DEFAULT_WEIGHTS,
    AnnArchitecture,
    FastAnn,
    casadi_function,
    forward,
    load_weights,
    random_weights,
)
from workbench.core.io import atomic_write_json
from workbench.sim.interface import Measurement


def _weights():
    path = DEFAULT_WEIGHTS
    if path.exists():
        return load_weights(path), path.name
    return random_weights(AnnArchitecture(hidden=(16, 16)), seed=0, input_mean=[220, 200, 34, 20],
                          input_scale=[45, 70, 3, 60]), "random 4-16-16-1"


def _best_us(fn, number: int, repeat: int) -> float:
    """Best CPU time per call [us] (process time: the machine is shared, wall time is not steady)."""
    t = timeit.Timer(fn, timer=time.process_time)
    return min(t.repeat(number=number, repeat=repeat)) / number * 1e6


def run(repeat: int = 7, number: int = 20000) -> dict:
    """Time every form; returns microseconds per call."""
    w, source = _weights()
    fast = FastAnn(w)
    ctrl = AnnController(w, d_min=w.architecture.d_min, d_max=w.architecture.d_max)
    m = Measurement(t_s=0.0, v_ref_V=250.0, v_out_V=241.0, v_pv_V=36.5, i_L1_A=6.0, i_L2_A=1.2, i_L3_A=1.2,
                    v_C1_V=80.0, v_Cin_V=36.5, v_Co_V=241.0, irradiance_W_m2=1000.0, duty_applied=0.52)
    ctrl.reset(m, 0.5)
    x = np.array([250.0, 241.0, 36.5, 9.0])
    X = np.tile(x, (10000, 1))
    f_ca = casadi_function(w)
    out = {
        "weights": source,
        "architecture": w.architecture.label,
        "fast_ann_us": _best_us(lambda: fast(250.0, 241.0, 36.5), number, repeat),
        "controller_step_us": _best_us(lambda: ctrl.step(m), number, repeat),
        "forward_single_us": _best_us(lambda: forward(w, x), number // 4, repeat),
        "forward_batch_per_sample_us": _best_us(lambda: forward(w, X), 20, repeat) / X.shape[0],
        "casadi_single_us": _best_us(lambda: f_ca(x), number // 4, repeat),
    }
    from workbench.core.errors import WorkbenchError
    from workbench.model.plant import load_plant
    from workbench.study.registry import make_controller

    for name in ("ann-improved", "ann-memory"):
        try:
            c = make_controller(name, load_plant())
        except WorkbenchError:
            continue
        c.reset(m, 0.5)
        out[f"{name}_step_us"] = _best_us(lambda c=c: c.step(m), number, repeat)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--number", type=int, default=20000)
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    r = run(args.repeat, args.number)
    print(f"ANN {r['architecture']} ({r['weights']}), CPU time per call, best of {args.repeat} runs:")
    for key, label in (("fast_ann_us", "FastAnn call (numpy, used per period)"),
                       ("controller_step_us", "AnnController.step"),
                       ("forward_single_us", "forward(), one sample"),
                       ("forward_batch_per_sample_us", "forward(), per sample of a 10 000 batch"),
                       ("casadi_single_us", "CasADi Function, one sample"),
                       ("ann-improved_step_us", "ann-improved controller step"),
                       ("ann-memory_step_us", "ann-memory step (mean over its updates)")):
        if key in r:
            print(f"  {label:42s} {r[key]:8.2f} us")
    verdict = "meets" if r["fast_ann_us"] < 10.0 else "MISSES"
    print(f"  per-period call {verdict} the 10 us target (a 30 kHz period is 33 us)")
    if args.json:
        atomic_write_json(args.json, r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
