"""Switching energies of the netlist's device models by a simulated double-pulse test.

The ``full`` device level (:mod:`workbench.model.devices`) takes datasheet-style switching energies
per edge.  No datasheet of the IRFP264 lists E_on/E_off, so they are measured the way a lab would
measure them, on the same device models the ``full`` netlist uses (:data:`~workbench.spice.netlist.IRFP264_MODEL`
behind the netlist's gate resistor, :data:`~workbench.spice.netlist.MUR840_MODEL` freewheeling): a
clamped inductive load (an ideal current source ``I``) at ``V``, the MOSFET on, off, on again.

* ``e_off``: the integral of ``v_ds i_d`` over the turn-off (drain terminal current, so the output
  capacitance's charge is counted as a datasheet counts it);
* ``e_on``: the same over the second turn-on, less the conduction loss ``I^2 R_on`` of the window;
* ``q_rr``: the diode's recovery energy over the turn-on divided by ``V``, so that
  ``q_rr (I_F / I) V_R`` is its recovery loss at another point (an effective charge [C]).

Run ``python -m workbench.spice.characterise`` to print the figures written into the converter
file's ``[devices]`` table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .netlist import GATE_EDGE_S, GATE_HIGH_V, IRFP264_MODEL, MUR840_MODEL, R_GATE
from .ngspice import run_transient

__all__ = ["DoublePulse", "double_pulse_netlist", "double_pulse"]

_T_ON1 = 2e-6  # first on-time [s]
_T_OFF = 2e-6  # off-time [s]
_WINDOW = 0.6e-6  # integration window after each gate edge [s]


@dataclass(frozen=True)
class DoublePulse:
    """Measured switching energies at ``v`` [V] and ``i`` [A]: ``e_on``, ``e_off`` [J], ``q_rr`` [C]."""

    v: float
    i: float
    e_on: float
    e_off: float
    q_rr: float
    e_rec: float


def double_pulse_netlist(v: float, i: float) -> str:
    """ngspice netlist of the double-pulse test at ``v`` [V] and ``i`` [A]."""
    t_end = _T_ON1 + _T_OFF + 1.5e-6
    te = GATE_EDGE_S
    return "\n".join([
        f"* double-pulse test of the IRFP264 VDMOS model with a MUR840 freewheeling diode, {v:g} V, {i:g} A",
        ".options TEMP=25 TNOM=25 method=gear reltol=1e-4",
        f"VDD vdd 0 DC {v:.12g}",
        f"IL vdd d DC {i:.12g}",
        MUR840_MODEL,
        "DFW d dk MUR840",
        "VSD dk vdd DC 0",
        IRFP264_MODEL,
        "VSW d dm DC 0",
        "M1 dm g 0 IRFP264",
        f"VG gd 0 PULSE({GATE_HIGH_V:g} 0 {_T_ON1:.12g} {te:.12g} {te:.12g} {_T_OFF - te:.12g} 1)",
        f"RG gd g {R_GATE:.12g}",
        f".tran 0.2n {t_end:.12g} 0 0.2n",
        ".save v(dm) v(d) v(dk) i(VSW) i(VSD)",
        ".end",
        "",
    ])


def _integral(t, y, a, b):
    sel = (t >= a) & (t <= b)
    return float(np.trapezoid(y[sel], t[sel]))


def double_pulse(v: float = 100.0, i: float = 4.0) -> DoublePulse:
    """Run the double-pulse test at ``v`` [V] and ``i`` [A] in ngspice (about a second)."""
    res = run_transient(double_pulse_netlist(v, i), vectors={"v_ds": "v(dm)", "i_d": "i(VSW)",
                                                             "v_d": "v(d)", "i_f": "i(VSD)"})
    t, v_ds, i_d = res.t, res["v_ds"], res["i_d"]
    p = v_ds * i_d
    t_off = _T_ON1
    t_on = _T_ON1 + _T_OFF
    # conduction baseline: the power of the steady on-state just before the turn-off
    p_cond = _integral(t, p, t_off - 0.5e-6, t_off - 0.05e-6) / 0.45e-6
    e_off = _integral(t, p, t_off - 0.05e-6, t_off + _WINDOW)
    e_on = _integral(t, p, t_on - 0.05e-6, t_on + _WINDOW) - p_cond * (_WINDOW + 0.05e-6)
    # diode: v_AK i_F (negative while it recovers against the supply)
    p_d = (res["v_d"] - v) * res["i_f"]
    e_rec = max(_integral(t, -np.minimum(p_d, 0.0), t_on - 0.05e-6, t_on + _WINDOW), 0.0)
    return DoublePulse(v, i, e_on, e_off, e_rec / v, e_rec)


if __name__ == "__main__":  # pragma: no cover - the figures of the converter file
    r = double_pulse()
    print(f"double pulse at {r.v:g} V, {r.i:g} A: e_on = {r.e_on * 1e6:.3f} uJ, e_off = {r.e_off * 1e6:.3f} uJ, "
          f"diode recovery {r.e_rec * 1e6:.3f} uJ -> q_rr = {r.q_rr * 1e9:.2f} nC")
