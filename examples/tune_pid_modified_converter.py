"""Re-tune the PID for a modified converter (smaller L1 and Co) and compare with the default design.

The PID design (:func:`workbench.design_pid`) maximises the integral gain subject to phase margin,
gain margin, peak sensitivity and peak complementary sensitivity at every feasible point of an
envelope grid (convex-concave optimisation on the exact sampled loop), then re-checks the margins
independently.  The shipped design (``workbench/data/designs/pid_gains.json``) uses a 60-point grid
and a 315-point validation grid; to stay fast this example uses a coarse 2 x 2 x 3 grid, two
derivative-filter candidates and no validation grid, for both the default and the modified plant,
so the two designs are comparable with each other.

Run: ``python examples/tune_pid_modified_converter.py [--L1 1.5e-3] [--Co 100e-6] [--out DIR]``
(default ``DIR``: ``./tune_pid_modified_converter``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

import workbench as wb
from workbench.core.paths import designs_dir
from workbench.tuning.margin_table import envelope_grid
from workbench.tuning.pid_design import load_spec

# Coarse design grid: irradiance [W/m2] x Vref [V] x load factor (times the nominal 445 ohm).
COARSE = {"irradiances": (400.0, 1000.0), "v_refs": (200.0, 300.0), "load_factors": (0.5, 1.0, 2.0)}


def coarse_spec():
    """The shipped PID spec (PM >= 45 deg, GM >= 6 dB, Ms <= 1.7, Mt <= 1.3, crossover >= 5 Hz) on a coarse grid."""
    spec = load_spec(designs_dir() / "pid_spec.toml")
    return dataclasses.replace(spec, **COARSE, validation_irradiances=(), validation_v_refs=(),
                               validation_load_factors=(), derivative_filter_samples=(1.0, 4.0), n_frequencies=300)


def design(plant, spec):
    """PID design on the coarse grid; returns the design and the wall time [s]."""
    t0 = time.perf_counter()
    grid = envelope_grid(plant, spec.irradiances, spec.v_refs, spec.load_factors)  # feasible points only
    d = wb.design_pid(plant, spec, grid=grid)
    return d, time.perf_counter() - t0


def resonance_hz(plant) -> float:
    """Frequency of the least damped pole pair at 1000 W/m2, 250 V [Hz]."""
    poles = [p for p in wb.linearise(plant, 1000.0, 250.0).poles if p.imag > 1.0]
    return abs(min(poles, key=lambda p: -p.real / abs(p))) / (2 * np.pi)


def describe(label: str, d, wall_s: float) -> None:
    g, w = d.gains, d.table.worst()
    print(f"{label}: kp = {g.kp:.5g} 1/V, ki = {g.ki:.5g} 1/(V s), kd = {g.kd:.4g} s/V, "
          f"Tf = {g.tf_s * 1e6:.1f} us, b = {g.b:g}  ({w['n_points']} grid points, {wall_s:.1f} s)")
    print(f"    worst PM = {w['worst_phase_margin_deg']:.2f} deg ({w['worst_phase_margin_at']}), "
          f"worst GM = {w['worst_gain_margin_db']:.2f} dB, worst Ms = {w['worst_ms']:.3f}, "
          f"worst Mt = {w['worst_mt']:.3f}, slowest crossover = {w['slowest_crossover_rad_s'] / (2 * np.pi):.1f} Hz, "
          f"all stable: {w['all_stable']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L1", type=float, default=1.5e-3, help="input inductance of the modified converter [H] (default 1.5e-3)")
    ap.add_argument("--Co", type=float, default=100e-6, help="output capacitance of the modified converter [F] (default 100e-6)")
    ap.add_argument("--out", type=Path, default=Path.cwd() / "tune_pid_modified_converter", help="output folder")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    plant = wb.load_plant()
    # Any field of ConverterParams can be replaced (L1..L3, Cin, C1, Co, f_sw, parasitics, limits); the
    # result is a new frozen, validated Plant.
    modified = plant.with_converter(L1=args.L1, Co=args.Co)
    c0, c1 = plant.converter, modified.converter
    print(f"default converter : L1 = {c0.L1 * 1e3:g} mH, Co = {c0.Co * 1e6:g} uF, resonance {resonance_hz(plant):.1f} Hz")
    print(f"modified converter: L1 = {c1.L1 * 1e3:g} mH, Co = {c1.Co * 1e6:g} uF, resonance {resonance_hz(modified):.1f} Hz")

    # The shipped design of the default plant (full grid + validation), as the registry builds it.
    shipped = wb.make_controller("pid", plant).gains
    print(f"shipped design (default plant, full grid): kp = {shipped.kp:.5g} 1/V, ki = {shipped.ki:.5g} 1/(V s), "
          f"kd = {shipped.kd:.4g} s/V")

    spec = coarse_spec()
    d_def, t_def = design(plant, spec)
    describe("default plant, coarse grid ", d_def, t_def)
    d_mod, t_mod = design(modified, spec)
    describe("modified plant, coarse grid", d_mod, t_mod)
    g0, g1 = d_def.gains, d_mod.gains
    print(f"modified / default: kp x {g1.kp / g0.kp:.3f}, ki x {g1.ki / g0.ki:.3f}, kd x {g1.kd / g0.kd:.3f}")

    result = {"coarse_grid": COARSE, "spec": spec.margins.to_dict(),
              "shipped_default": dataclasses.asdict(shipped),
              "default": {"converter": c0.to_dict(), **d_def.summary()},
              "modified": {"converter": c1.to_dict(), **d_mod.summary()}}
    (args.out / "pid_designs.json").write_text(json.dumps(result, indent=2, default=float))
    (args.out / "margins_modified.md").write_text(d_mod.table.to_markdown(spec.margins))
    print(f"wrote {args.out / 'pid_designs.json'} and {args.out / 'margins_modified.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
