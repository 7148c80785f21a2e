"""Operating point, small-signal model and Bode plot of the default plant.

Solves the averaged steady state at 1000 W/m2 and Vref = 250 V (duty, PV voltage, power,
efficiency), linearises the averaged model there, prints its poles (the lightly damped input
resonance) and the right-half-plane zero of duty -> v_out, and writes a Bode plot of duty -> v_out.

Run: ``python examples/operating_point_and_bode.py [--irradiance 1000] [--v-ref 250] [--out DIR]``
(default ``DIR``: ``./operating_point_and_bode``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import workbench as wb
from workbench.model.linear import bode_plot  # plotting helper of the model stage (not in the public API)
from workbench.model.operating import ideal_duty  # inverse of the ideal gain (1 + D) / (1 - D)^2


def least_damped_pair(poles: np.ndarray) -> tuple[float, float]:
    """(natural frequency [Hz], damping ratio) of the least damped complex pole pair."""
    pairs = [p for p in poles if p.imag > 1.0]  # one of each conjugate pair
    p = min(pairs, key=lambda q: -q.real / abs(q))
    return abs(p) / (2 * np.pi), -p.real / abs(p)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--irradiance", type=float, default=1000.0, help="irradiance [W/m2] (default 1000)")
    ap.add_argument("--v-ref", type=float, default=250.0, help="output reference [V] (default 250)")
    ap.add_argument("--out", type=Path, default=Path.cwd() / "operating_point_and_bode", help="output folder")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    # The default plant: Jinko JKM275PP-60 module, the paper's HGBC, 445 ohm load.
    plant = wb.load_plant()

    # 1. Steady state.  An unreachable reference is not an error: op.feasible is False and
    #    op.reason says why (for example "power_limit").
    op = wb.operating_point(plant, irradiance=args.irradiance, v_ref=args.v_ref)
    print(f"operating point at {args.irradiance:g} W/m2, Vref = {args.v_ref:g} V "
          f"({'feasible' if op.feasible else 'NOT feasible: ' + str(op.reason)}):")
    print(f"  duty        = {op.duty:.4f}")
    print(f"  v_pv        = {op.v_pv_V:.3f} V   (i_pv = {op.i_pv_A:.3f} A)")
    print(f"  v_out       = {op.v_out_V:.2f} V")
    print(f"  p_pv, p_out = {op.p_pv_W:.2f} W, {op.p_out_W:.2f} W")
    print(f"  efficiency  = {100 * op.efficiency:.2f} %")
    print(f"  ideal duty of the gain v_out/v_pv = {ideal_duty(op.v_out_V / op.v_pv_V):.4f} "
          "(the difference is the parasitics)")

    # 2. Linearisation (exact CasADi Jacobians) at that point; states v_Cin, i_L1, ... (see lin.ss).
    lin = wb.linearise(plant, args.irradiance, args.v_ref)
    poles = lin.poles
    f_res, zeta = least_damped_pair(poles)
    zeros = lin.zeros("duty", "v_out")
    rhp = sorted(z.real for z in zeros if z.real > 1.0)  # non-minimum-phase zeros [rad/s]
    print(f"linearisation: {len(poles)} states, stable = {bool(np.all(poles.real < 0))}")
    print("  poles [Hz]  : " + ", ".join(f"{p.real / (2 * np.pi):.1f}{p.imag / (2 * np.pi):+.1f}j" for p in poles))
    print(f"  resonance   = {f_res:.1f} Hz, damping ratio {zeta:.4f}")
    if rhp:
        print(f"  RHP zero    = {rhp[0] / (2 * np.pi):.0f} Hz ({rhp[0]:.0f} rad/s) in duty -> v_out")
    else:
        print("  RHP zero    = none")
    print(f"  DC gain     = {lin.dc_gain():.1f} V per unit duty")

    # 3. Bode plot of the control path duty -> v_out (Agg backend, written atomically).
    png = args.out / "bode_duty_to_vout.png"
    bode_plot([lin.duty_to_vout], [f"duty -> v_out, {args.irradiance:g} W/m2, {args.v_ref:g} V"], png,
              omega=np.logspace(0, 5.5, 800), title="HGBC small-signal control path")
    summary = lin.to_dict()
    summary.update({"resonance_hz": f_res, "resonance_damping": zeta,
                    "rhp_zero_hz": rhp[0] / (2 * np.pi) if rhp else None})
    (args.out / "linearisation.json").write_text(json.dumps(summary, indent=2, default=float))
    print(f"wrote {png} and {args.out / 'linearisation.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
