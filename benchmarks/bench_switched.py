"""Wall time of the switched simulator (our side of the ngspice comparison).

Cases:

(i)  open loop, 0.3 s, 1000 W/m2, D = 0.53, raw output (20 samples per period), from the
     averaged steady state (the start state of ``bench_ngspice_ref.py``);
(ii) closed loop, 1.5 s, :class:`~workbench.controllers.pi.SimplePI` on v_out
     (kp = 1e-4 1/V, ki = 0.05 1/(V s), clamping anti-windup), start-up from discharged capacitors,
     v_ref 250 V then 200 V from 0.75 s, the controller called from Python every period;
(iii) the paper's scenario B (1.8 s) with the designed ``pid`` and with ``ann-improved``, each
     twice: its closed loop in compiled code (the controller's ``compiled_law``) and the same
     controller behind a plain Python object (called from Python every period); printed: both
     times, their ratio, and that the duty sequences agree.

The JIT compile time is measured in a child process with an empty numba cache (``--no-compile``
skips it); the cases run after a warm-up in this process and report the best and the median of
``--repeat`` runs (wall and CPU time; the machine is shared, so the CPU time is the steadier).
``--ngspice`` also runs the ngspice reference of case (i) (about 20 s) for the speed ratio.
``--json PATH`` writes the figures.

    python benchmarks/bench_switched.py [--repeat 5] [--ngspice] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from workbench.controllers.pi import SimplePI
from workbench.core.io import atomic_write_json
from workbench.model.operating import steady_state_at_duty
from workbench.model.plant import load_plant
from workbench.sim.interface import ConstantDuty
from workbench.sim.profiles import Profile
from workbench.sim.switched import simulate

_COMPILE_SNIPPET = """
import time
t = time.perf_counter()
from workbench.model.plant import load_plant
from workbench.sim.interface import ConstantDuty
from workbench.sim.switched import simulate, periodic_steady_state
p = load_plant()
t1 = time.perf_counter()
simulate(p, ConstantDuty(0.53), t_end=1e-3, irradiance=1000.0)
periodic_steady_state(p, 0.53, 1000.0)
print(t1 - t, time.perf_counter() - t1)
"""


def compile_time() -> tuple[float, float]:
    """(import + plant load, first simulate + shooting incl. JIT) in a fresh process [s]."""
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        out = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET], env=env, check=True,
                             capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1])


def _timed(fn, repeat):
    wall, cpu, res = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        res = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"wall_min_s": min(wall), "wall_median_s": statistics.median(wall),
            "cpu_min_s": min(cpu), "cpu_median_s": statistics.median(cpu)}, res


class _PythonLoop:
    """A controller behind a plain object: the simulator calls it from Python every period."""

    def __init__(self, ctrl):
        self.ctrl, self.initial_duty = ctrl, ctrl.initial_duty

    def reset(self, m, duty0):
        self.ctrl.reset(m, duty0)

    def step(self, m):
        return self.ctrl.step(m)


def compiled_vs_python(plant, name: str, repeat: int) -> dict:
    """Paper scenario B with controller ``name``: compiled closed loop against the Python loop."""
    from workbench.study.registry import make_controller
    from workbench.study.verify import verify

    verify(plant, "paper-b", name)  # warm-up: the drivers' cache
    t_c, v_c = _timed(lambda: verify(plant, "paper-b", make_controller(name, plant)), repeat)
    t_p, v_p = _timed(lambda: verify(plant, "paper-b", _PythonLoop(make_controller(name, plant))), repeat)
    da, db = v_c.result.period.duty, v_p.result.period.duty
    return {"compiled": t_c, "python": t_p, "ratio": t_p["wall_min_s"] / t_c["wall_min_s"],
            "periods": int(da.size), "duties_equal": bool(np.array_equal(da, db)),
            "max_abs_duty_diff": float(np.max(np.abs(da - db)))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-compile", action="store_true", help="skip the fresh-cache compile timing")
    ap.add_argument("--ngspice", action="store_true", help="also time the ngspice reference of (i)")
    ap.add_argument("--json", help="write the figures to this JSON file")
    args = ap.parse_args(argv)

    out: dict = {}
    if not args.no_compile:
        imp, first = compile_time()
        out["compile"] = {"import_and_plant_s": imp, "first_call_with_jit_s": first}
        print(f"JIT: first simulate + shooting with an empty numba cache {first:.1f} s "
              f"(import and plant {imp:.1f} s)")

    plant = load_plant()
    conv = plant.converter
    x0 = steady_state_at_duty(plant, 0.53, 1000.0)[0]
    t0 = time.perf_counter()
    simulate(plant, ConstantDuty(0.53), t_end=1e-3, irradiance=1000.0)
    simulate(plant, SimplePI(1e-4, 0.05, d_min=conv.d_min, d_max=conv.d_max), t_end=1e-3,
             irradiance=1000.0, v_ref=250.0)
    out["warmup_s"] = time.perf_counter() - t0
    print(f"warm-up in this process (numba cache load) {out['warmup_s']:.2f} s")

    def case_i():
        return simulate(plant, ConstantDuty(0.53), t_end=0.3, irradiance=1000.0, x0=x0)

    t_i, res_i = _timed(case_i, args.repeat)
    n_i = res_i.t_s.size
    tail = res_i.period.t_s >= 0.24
    out["open_loop_0p3s"] = dict(t_i, raw_points=int(n_i), v_out_mean_last20pct_V=float(res_i.period.v_out_V[tail].mean()),
                                 periods=int(res_i.period.t_s.size))
    print(f"(i)  open loop 0.3 s, D = 0.53, 1000 W/m2, {n_i} raw points: "
          f"wall {t_i['wall_min_s'] * 1e3:.0f} ms (median {t_i['wall_median_s'] * 1e3:.0f} ms), "
          f"cpu {t_i['cpu_min_s'] * 1e3:.0f} ms; v_out mean (last 20 %) {out['open_loop_0p3s']['v_out_mean_last20pct_V']:.4f} V")

    v_ref = Profile.steps(250.0, [(0.75, 200.0)])

    def case_ii():
        pi = SimplePI(1e-4, 0.05, d_min=conv.d_min, d_max=conv.d_max)
        return simulate(plant, pi, t_end=1.5, irradiance=1000.0, v_ref=v_ref)

    t_ii, res_ii = _timed(case_ii, max(1, min(args.repeat, 3)))
    p = res_ii.period
    k1, k2 = np.searchsorted(p.t_s, 0.74), p.t_s.size - 1
    out["closed_loop_1p5s"] = dict(t_ii, raw_points=int(res_ii.t_s.size), v_out_at_0p74s_V=float(p.v_out_V[k1]),
                                   v_out_end_V=float(p.v_out_V[k2]), periods=int(p.t_s.size))
    print(f"(ii) closed loop 1.5 s, SimplePI every period, {p.t_s.size} controller calls: "
          f"wall {t_ii['wall_min_s']:.2f} s (median {t_ii['wall_median_s']:.2f} s), cpu {t_ii['cpu_min_s']:.2f} s; "
          f"v_out {p.v_out_V[k1]:.2f} V at 0.74 s, {p.v_out_V[k2]:.2f} V at the end")

    out["compiled_loop"] = {}
    for name in ("pid", "ann-improved"):
        rec = compiled_vs_python(plant, name, max(1, min(args.repeat, 3)))
        out["compiled_loop"][name] = rec
        print(f"(iii) paper-b with {name}, {rec['periods']} periods: compiled loop {rec['compiled']['wall_min_s']:.2f} s, "
              f"Python loop {rec['python']['wall_min_s']:.2f} s: {rec['ratio']:.1f}x; duties equal: {rec['duties_equal']}")

    if args.ngspice:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from bench_ngspice_ref import time_ngspice_open_loop

        wall, ref = time_ngspice_open_loop(0.3, 0.53, 1000.0, plant=plant, x0=x0)
        out["ngspice_open_loop_0p3s_s"] = wall
        out["speedup"] = wall / t_i["wall_min_s"]
        print(f"ngspice, same case: {wall:.1f} s -> speed-up {out['speedup']:.0f}x; "
              f"v_out mean (ngspice) {ref.mean('v_out'):.4f} V")
    if args.json:
        atomic_write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
