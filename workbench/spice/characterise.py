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

The capacitances and the diode line of the table are measured on the same models:

* :func:`output_charge`: the charge ``Q(V)`` of the IRFP264's output capacitance (drain charged by a
  constant current, the gate held at the source through the netlist's gate resistor, so the
  gate-drain capacitance below its knee counts as a datasheet's C_oss does) or of the MUR840's
  junction (reverse charged), with the energy ``E(V) = integral of v dq``; the ``[devices]``
  capacitances are the charge equivalents ``Q(V)/V`` at the nominal point's blocking voltages and
  ``e_oss`` the energy at ``v_sw_ref`` with the exponent of a power law fitted over 20-200 V;
* :func:`diode_line`: the MUR840's forward voltage at two currents (DC sweep), the line through them;
* :func:`diode_reverse_current`: the MUR840 model's current while blocked (DC): its ``-IS``, 664 uA,
  flat from a few volts to its breakdown (the part's datasheet gives 10 uA at 400 V and 25 degC;
  the netlist's model is what the ``full`` level follows).

Run ``python -m workbench.spice.characterise`` to print the figures written into the converter
file's ``[devices]`` table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .netlist import GATE_EDGE_S, GATE_HIGH_V, IRFP264_MODEL, MUR840_MODEL, R_GATE
from .ngspice import run_transient

__all__ = ["DoublePulse", "double_pulse_netlist", "double_pulse", "ChargeCurve", "output_charge_netlist",
           "output_charge", "diode_line", "diode_reverse_current", "BLOCKING_V"]

#: Blocking voltages at the nominal point (1000 W/m2, D = 0.53, 445 ohm; periodic steady state of
#: the full netlist: v_C1 = 76.8 V, v_out = 249.6 V) at which the ``[devices]`` capacitances are
#: the charge equivalents: S1 and D1 about 80 V, S2 and S3 (v_C1 + v_out)/2 about 165 V, Do
#: v_C1 + v_out about 330 V.
BLOCKING_V = {"S1": 80.0, "S2": 165.0, "S3": 165.0, "D1": 80.0, "Do": 330.0}

_T_ON1 = 2e-6  # first on-time [s]
_T_OFF = 2e-6  # off-time [s]
_WINDOW = 0.6e-6  # integration window after each gate edge [s]


@dataclass(frozen=True)
class DoublePulse:
    """Measured switching energies at ``v_V`` [V] and ``i_A`` [A]: ``e_on_J``, ``e_off_J`` [J], the diode's
    recovery charge ``q_rr_C`` [C] and energy ``e_rec_J`` [J]."""

    v_V: float
    i_A: float
    e_on_J: float
    e_off_J: float
    q_rr_C: float
    e_rec_J: float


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
    t, v_ds, i_d = res.t_s, res["v_ds"], res["i_d"]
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


@dataclass(frozen=True)
class ChargeCurve:
    """Charge of a device capacitance against its voltage, measured in ngspice.

    Attributes
    ----------
    part : str
        ``"IRFP264"`` (output capacitance, gate at the source) or ``"MUR840"`` (reverse junction).
    v_V, q_C : ndarray
        Voltage [V] (increasing, from 0) and charge [C] taken from 0 V.
    """

    part: str
    v_V: np.ndarray
    q_C: np.ndarray

    def charge(self, V: float) -> float:
        """``Q(V)`` [C]."""
        return float(np.interp(V, self.v_V, self.q_C))

    def energy(self, V: float) -> float:
        """Stored energy ``E(V) = integral_0^V v dq`` [J]."""
        v, q = self.v_V, self.q_C
        sel = v <= V
        vv = np.append(v[sel], V)
        qq = np.append(q[sel], self.charge(V))
        return float(np.sum(0.5 * (vv[1:] + vv[:-1]) * np.diff(qq)))

    def capacitance(self, V: float) -> float:
        """Small-signal capacitance ``dQ/dV`` at ``V`` [F]."""
        v, q = self.v_V, self.q_C
        return float(np.interp(V, 0.5 * (v[1:] + v[:-1]), np.diff(q) / np.diff(v)))

    def charge_equivalent(self, V: float) -> float:
        """``Q(V)/V`` [F]: the linear capacitance that takes the same charge (and time) to reach ``V``."""
        return self.charge(V) / V

    def energy_equivalent(self, V: float) -> float:
        """``2 E(V) / V^2`` [F]: the linear capacitance that stores the same energy at ``V``."""
        return 2.0 * self.energy(V) / V ** 2

    def energy_power_law(self, v_ref: float, v_lo: float = 20.0, v_hi: float = 200.0) -> tuple[float, float]:
        """``(E(v_ref), k)`` of the power law ``E(V) = E(v_ref) (V / v_ref)^k`` fitted over ``v_lo..v_hi``."""
        vv = np.geomspace(v_lo, min(v_hi, float(self.v_V[-1])), 40)
        ee = np.array([self.energy(x) for x in vv])
        k, _ = np.polyfit(np.log(vv / v_ref), np.log(ee), 1)
        return self.energy(v_ref), float(k)


_CHARGE_I = 0.01  # charging current [A]


def output_charge_netlist(part: str, v_max: float) -> str:
    """ngspice netlist charging the IRFP264's drain or the MUR840's cathode with 10 mA from 0 V."""
    if part == "IRFP264":
        dut = [IRFP264_MODEL, "M1 d g 0 IRFP264", f"RG g 0 {R_GATE:.12g}"]
        t_end = 16e-6 * v_max / 100.0 + 4e-6
    elif part == "MUR840":
        dut = [MUR840_MODEL, "D1 0 d MUR840"]
        t_end = 4e-6 * v_max / 100.0 + 1e-6
    else:
        raise ValueError(f"part = {part!r}: IRFP264 or MUR840")
    return "\n".join([
        f"* charge of the {part} capacitance: constant current {_CHARGE_I:g} A from 0 V",
        ".options TEMP=25 TNOM=25 method=gear reltol=1e-5",
        f"IC 0 d DC {_CHARGE_I:g}",
        *dut,
        f".tran 1n {t_end:.6g} 0 1n UIC",
        ".save v(d)",
        ".end",
        "",
    ])


def output_charge(part: str = "IRFP264", v_max: float | None = None) -> ChargeCurve:
    """Measure ``Q(V)`` of the IRFP264 output capacitance (to 240 V, below its 250 V breakdown) or the
    MUR840 junction (to 380 V) in ngspice: ``Q = I t`` at a constant charging current."""
    if v_max is None:
        v_max = 240.0 if part == "IRFP264" else 380.0
    res = run_transient(output_charge_netlist(part, v_max), vectors={"v": "v(d)"})
    t, v = res.t_s, res["v"]
    k = int(np.argmax(v >= v_max)) if np.any(v >= v_max) else len(v) - 1
    v, q = v[: k + 1], _CHARGE_I * t[: k + 1]
    keep = np.concatenate([[True], np.diff(v) > 0])  # strictly increasing for interpolation
    return ChargeCurve(part, np.ascontiguousarray(v[keep]), np.ascontiguousarray(q[keep]))


def diode_line(i_a: float = 0.1, i_b: float = 4.0) -> tuple[float, float]:
    """``(v_f, r_d)`` of the line through the MUR840 model's forward voltage at ``i_a`` and ``i_b`` [A]."""
    from ..model.plant import load_plant
    from .ngspice import diode_iv_sweep

    va, vb = diode_iv_sweep(load_plant(), np.array([i_a, i_b]), devices="full")
    r_d = (vb - va) / (i_b - i_a)
    return float(va - r_d * i_a), float(r_d)


def diode_reverse_current(v: float = 100.0) -> float:
    """Current [A] of the MUR840 model reverse biased at ``v`` [V] (DC), cathode to anode."""
    from .ngspice import run_dc

    text = "\n".join(["* MUR840 reverse current", ".options TEMP=25 TNOM=25", MUR840_MODEL, "VR k 0 DC 0",
                      "D1 0 k MUR840", f".dc VR {v:.12g} {v:.12g} 1", ".end", ""])
    return float(-run_dc(text, ["i(VR)"])["i(VR)"][0])


if __name__ == "__main__":  # pragma: no cover - the figures of the converter file
    r = double_pulse()
    print(f"double pulse at {r.v_V:g} V, {r.i_A:g} A: e_on = {r.e_on_J * 1e6:.3f} uJ, e_off = {r.e_off_J * 1e6:.3f} uJ, "
          f"diode recovery {r.e_rec_J * 1e6:.3f} uJ -> q_rr = {r.q_rr_C * 1e9:.2f} nC")
    m, d = output_charge("IRFP264"), output_charge("MUR840")
    for name, curve in (("S1", m), ("S2", m), ("S3", m), ("D1", d), ("Do", d)):
        V = BLOCKING_V[name]
        print(f"{name}: Q({V:g} V) = {curve.charge(V) * 1e9:.2f} nC -> Q/V = {curve.charge_equivalent(V) * 1e12:.0f} pF "
              f"(energy equivalent {curve.energy_equivalent(V) * 1e12:.0f} pF, small-signal {curve.capacitance(V) * 1e12:.0f} pF)")
    e100, k = m.energy_power_law(100.0)
    print(f"IRFP264 E_oss(100 V) = {e100 * 1e6:.3f} uJ, power law exponent {k:.3f} over 20-200 V "
          f"(E_oss(80 V) {m.energy(80.0) * 1e6:.3f} uJ, E_oss(165 V) {m.energy(165.0) * 1e6:.3f} uJ)")
    vf, rd = diode_line()
    print(f"MUR840 line through 0.1 A and 4 A: v_f = {vf:.4f} V, r_d = {rd * 1e3:.1f} mohm")
    print("MUR840 reverse current: " + ", ".join(f"{diode_reverse_current(v) * 1e6:.1f} uA at {v:g} V"
                                                 for v in (10.0, 100.0, 330.0)))
