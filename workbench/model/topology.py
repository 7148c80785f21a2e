"""The high-gain boost converter's per-mode circuit equations, written once.

Topology (ground g is PV-; see ``docs/design.md``, "The converter")::

    PV -> node p;  Cin p-g
    boost stage:   L1 p-s;   S1 s-g;   D1 s(anode)-c;   C1 c-g
    ASL stage:     L2 c-a;   S2 a-g;   S3 c(drain)-r(source);   L3 r-g
    output:        Do a(anode)-o;   Co o-r;   R o-r      (the load floats on node r)

States ``x = (v_Cin, i_L1, v_C1, i_L2, i_L3, v_Co)``: capacitor voltages [V] behind their ESR and
inductor currents [A] (L1 p->s, L2 c->a, L3 r->g).  The PV terminal current ``i_pv`` [A] into node
p is an input here; the module model closes that loop (:mod:`workbench.model.averaged`).

Modes (the three switches share one gate):

* ``ON``: S1, S2, S3 conduct (resistance ``r_ds_on``); L1 charges from Cin, L2 and L3 charge in
  parallel from C1; D1 and Do are reverse biased.
* ``OFF`` with D1 and Do conducting (CCM): L1 and the PV charge C1 through D1; L2, C1 and L3 in
  series feed Co and R through Do.  L2 and L3 then carry one loop current; entering OFF from ON
  with unequal currents (only if L2 != L3 or their resistances differ) conserves the loop flux,
  :func:`off_entry_projection`.
* ``OFF`` with D1 blocked (``i_L1 = 0``), with Do blocked (``i_L2 = i_L3 = 0``), or both: the
  discontinuous sub-modes.  MOSFET channels conduct both ways, so DCM only happens in OFF.

Diodes are piecewise linear (threshold ``diode_v_f``, slope ``diode_r_d``).  Capacitor terminal
voltages include the ESR drop, so node voltages are affine in the states and ``i_pv``; every
consumer (averaged model, switched simulator, linearisation, optimal control, netlist checks)
derives from :func:`mode_equations`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .plant import ConverterParams

__all__ = [
    "STATE_NAMES",
    "STATE_COLUMNS",
    "N_STATES",
    "Mode",
    "ON",
    "OFF",
    "OFF_D1_BLOCKED",
    "OFF_DO_BLOCKED",
    "OFF_BOTH_BLOCKED",
    "MODES",
    "ModeEquations",
    "mode_equations",
    "mode_functions",
    "off_entry_projection",
]

STATE_NAMES = ("v_Cin", "i_L1", "v_C1", "i_L2", "i_L3", "v_Co")
#: The states as columns and JSON keys: each name with its SI unit (``docs/design.md``, "Names of quantities").
STATE_COLUMNS = ("v_Cin_V", "i_L1_A", "v_C1_V", "i_L2_A", "i_L3_A", "v_Co_V")
N_STATES = len(STATE_NAMES)
I_L1, I_L2, I_L3 = 1, 3, 4


@dataclass(frozen=True)
class Mode:
    """A conduction pattern: gate state and which diodes conduct (only meaningful when off)."""

    switch_on: bool
    d1_conducts: bool
    do_conducts: bool

    @property
    def name(self) -> str:
        if self.switch_on:
            return "on"
        if self.d1_conducts and self.do_conducts:
            return "off"
        if self.do_conducts:
            return "off_d1_blocked"
        if self.d1_conducts:
            return "off_do_blocked"
        return "off_both_blocked"


ON = Mode(True, False, False)
OFF = Mode(False, True, True)
OFF_D1_BLOCKED = Mode(False, False, True)
OFF_DO_BLOCKED = Mode(False, True, False)
OFF_BOTH_BLOCKED = Mode(False, False, False)
MODES = (ON, OFF, OFF_D1_BLOCKED, OFF_DO_BLOCKED, OFF_BOTH_BLOCKED)


@dataclass(frozen=True)
class ModeEquations:
    """Symbolic results of one mode (CasADi expressions of ``x``, ``i_pv``, ``R``).

    Attributes
    ----------
    xdot : casadi expression (6,)
        State derivatives [V/s, A/s].
    v_pv : expression
        PV terminal voltage (node p) [V].
    v_out : expression
        Load voltage v_o - v_r [V].
    i_d1, i_do : expression
        Diode currents [A].
    drive_d1, drive_do : expression
        For a blocked diode: ``L di/dt`` [V] its inductor would see if the diode conducted with
        zero current; the diode turns on when this becomes positive.  Zero for conducting diodes.
    """

    xdot: object
    v_pv: object
    v_out: object
    i_d1: object
    i_do: object
    drive_d1: object
    drive_do: object


def mode_equations(x, i_pv, R, c: ConverterParams, mode: Mode) -> ModeEquations:
    """Circuit equations of one mode, by Kirchhoff's laws on the topology above.

    Parameters
    ----------
    x : casadi SX/MX (6,)
        States ``(v_Cin, i_L1, v_C1, i_L2, i_L3, v_Co)`` [V, A, V, A, A, V].
    i_pv : casadi scalar
        PV terminal current into node p [A].
    R : casadi scalar
        Load resistance [ohm].
    c : ConverterParams
        Component values and parasitics (numbers, baked into the expressions).
    mode : Mode
        Conduction pattern.

    Returns
    -------
    ModeEquations
    """
    v_cin, i1, v_c1, i2, i3, v_co = (x[k] for k in range(N_STATES))
    k_out = R / (R + c.esr_Co)  # output divider of the Co ESR and the load

    v_p = v_cin + c.esr_Cin * (i_pv - i1)

    if mode.switch_on:
        i_c1 = -(i2 + i3)
        v_c = v_c1 + c.esr_C1 * i_c1
        di1 = (v_p - (c.r_L1 + c.r_ds_on) * i1) / c.L1
        di2 = (v_c - (c.r_L2 + c.r_ds_on) * i2) / c.L2
        di3 = (v_c - (c.r_L3 + c.r_ds_on) * i3) / c.L3
        i_d1 = 0.0 * i1
        i_do = 0.0 * i2
        v_out = k_out * v_co
        drive_d1 = 0.0 * i1
        drive_do = 0.0 * i2
    else:
        i_d1 = i1 if mode.d1_conducts else 0.0 * i1
        i_loop = (c.L2 * i2 + c.L3 * i3) / (c.L2 + c.L3)
        i_do = i_loop if mode.do_conducts else 0.0 * i2
        i_c1 = i_d1 - i_do
        v_c = v_c1 + c.esr_C1 * i_c1
        v_out = k_out * (v_co + c.esr_Co * i_do)
        # L1 voltage with D1 conducting (at the present i_L1 or, if blocked, at zero current)
        v_l1 = v_p - c.r_L1 * i_d1 - (v_c + c.diode_v_f + c.diode_r_d * i_d1)
        # L2 + L3 loop voltage with Do conducting (at the loop current or at zero)
        v_loop = v_c - v_out - c.diode_v_f - (c.diode_r_d + c.r_L2 + c.r_L3) * i_do
        di1 = v_l1 / c.L1 if mode.d1_conducts else 0.0 * i1
        di_loop = v_loop / (c.L2 + c.L3) if mode.do_conducts else 0.0 * i2
        di2 = di_loop
        di3 = di_loop
        drive_d1 = 0.0 * i1 if mode.d1_conducts else v_l1
        drive_do = 0.0 * i2 if mode.do_conducts else v_loop

    i_co = i_do - v_out / R
    xdot = ca.vertcat((i_pv - i1) / c.Cin, di1, i_c1 / c.C1, di2, di3, i_co / c.Co)
    return ModeEquations(xdot, v_p, v_out, i_d1, i_do, drive_d1, drive_do)


def mode_functions(c: ConverterParams) -> dict[str, ca.Function]:
    """One CasADi Function per mode: ``(x, i_pv, R) -> (xdot, v_pv, v_out, i_d1, i_do, drive_d1, drive_do)``."""
    x = ca.SX.sym("x", N_STATES)
    i_pv = ca.SX.sym("i_pv")
    R = ca.SX.sym("R")
    out = {}
    for m in MODES:
        e = mode_equations(x, i_pv, R, c, m)
        out[m.name] = ca.Function(
            f"hgbc_{m.name}",
            [x, i_pv, R],
            [e.xdot, e.v_pv, e.v_out, e.i_d1, e.i_do, e.drive_d1, e.drive_do],
            ["x", "i_pv", "R"],
            ["xdot", "v_pv", "v_out", "i_d1", "i_do", "drive_d1", "drive_do"],
        )
    return out


def off_entry_projection(x: np.ndarray, c: ConverterParams) -> np.ndarray:
    """State right after ON -> OFF with Do conducting: L2 and L3 come in series.

    Their flux ``L2 i_L2 + L3 i_L3`` is conserved and both take the loop current.  With matched
    inductors and resistances the currents are already equal and nothing changes.  The averaged
    model includes the jump's effect over a period (:mod:`workbench.model.averaged`).
    """
    x = np.array(x, dtype=float, copy=True)
    i_loop = (c.L2 * x[..., I_L2] + c.L3 * x[..., I_L3]) / (c.L2 + c.L3)
    x[..., I_L2] = i_loop
    x[..., I_L3] = i_loop
    return x
