"""Per-mode equations of the converter with capacitive switch nodes (device levels ``capacitive``, ``full``).

The circuit of :mod:`workbench.model.topology` (same nodes, same element values) with a capacitance
across each MOSFET, optional junction capacitances across the diodes and optional MOSFET body
diodes.  The switch-node voltages become states, so the diodes are continuous piecewise-linear
resistances (``i = (v - v_f) / r_d`` above the threshold, 0 below) and a diode turns on or off when
its voltage crosses the threshold: a *voltage event*, with no current projection and no
flux-conserving jump (L2 and L3 keep their own currents).  States::

    x = (v_Cin, i_L1, v_C1, i_L2, i_L3, v_Co, v_S1, v_S2, v_S3)

``v_S1 = v_s`` (S1 drain-source), ``v_S2 = v_a`` and ``v_S3 = v_c - v_r`` [V].  A mode is the gate
state and the conduction of each piecewise-linear element (:data:`ELEMENTS`: D1, Do and the body
diodes B1-B3 of S1-S3, which conduct when the switch voltage is below ``-body_v_f``, and Bp, the
PV module's bypass diodes seen at the input, which conduct when ``v_pv`` is below ``-bypass_v_f``);
its index is ``gate + 2 d1 + 4 do + 8 b1 + 16 b2 + 32 b3 + 64 bp`` (:func:`mode_index`).

Junction capacitances: D1 (s-c) sees node c held by C1 (260 uF against ~100 pF) and Do (a-o) sees
node o held to r by Co, so each is taken between its anode and that stiff node: D1's adds to the
capacitance of node s, Do's couples ``v_S2`` and ``v_S3`` (its voltage is ``v_S2 + v_S3 - v_c - v_out``
with ``v_c`` and ``v_out`` slow).  The error is the C1/Co voltage moved by the junction charge
(below 0.1 mV).

D1 and Do are the piecewise-linear line of the level (:meth:`~workbench.model.devices.DeviceParams.diode`:
the ``full`` level may carry its own, fitted to the device model over a wider current range).  While
the switches conduct, the blocked diodes' reverse current ``rect_i_r`` (the ``full`` level's; 0
below it) is taken from the capacitors that hold their reverse voltage: D1's from C1 (its loop
c-D1-s-S1-g), Do's from C1 and Co (o-Do-a-S2-g-C1-c-S3-r), i.e. ``2 i_r`` out of C1 and ``i_r``
out of Co, dissipating ``i_r v_C1`` and ``i_r (v_C1 + v_Co)``.  Not through the switch nodes: a
constant current there would hold a diode at its threshold (chattering in a collapsed run), where
the real junction's reverse current vanishes; and not in the off interval, where D1 conducts or
Do rings down from conduction.

With the capacitances taken to zero the equations become those of :mod:`workbench.model.topology`
(a singular perturbation: the switch voltages follow their algebraic values); ``tests/test_devices_model.py``
checks the limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .devices import DeviceParams
from .plant import ConverterParams

__all__ = ["DEVICE_STATE_NAMES", "N_DEVICE_STATES", "ELEMENTS", "BRANCH_NAMES", "DeviceModeEquations",
           "device_mode_equations", "mode_index", "mode_flags", "n_elements", "device_mode_names"]

DEVICE_STATE_NAMES = ("v_Cin", "i_L1", "v_C1", "i_L2", "i_L3", "v_Co", "v_S1", "v_S2", "v_S3")
N_DEVICE_STATES = len(DEVICE_STATE_NAMES)
ELEMENTS = ("D1", "Do", "B1", "B2", "B3", "Bp")  #: piecewise-linear elements, in mode-bit order
#: Branch quantities of :attr:`DeviceModeEquations.branches` [A, V]: the channel current of each
#: MOSFET (drain to source), each body diode's current (source to drain), the bypass diodes'
#: current, the current into each capacitor (through its ESR) and the voltage of node c.
BRANCH_NAMES = ("i_ch1", "i_ch2", "i_ch3", "i_b1", "i_b2", "i_b3", "i_bp", "i_cin", "i_c1", "i_co", "v_c")


def n_elements(dev: DeviceParams) -> int:
    """Piecewise-linear elements of a level: the two diodes, plus the three body diodes and the
    module's bypass diodes at the input if modelled."""
    return 6 if dev.body_diodes else 2


def mode_index(gate: bool, flags) -> int:
    """Mode index of a gate state and the conduction flags of :data:`ELEMENTS` (in order)."""
    k = int(bool(gate))
    for j, f in enumerate(flags):
        k |= int(bool(f)) << (j + 1)
    return k


def mode_flags(k: int, n_el: int) -> tuple[bool, tuple[bool, ...]]:
    """Inverse of :func:`mode_index`: ``(gate, flags)``."""
    return bool(k & 1), tuple(bool(k >> (j + 1) & 1) for j in range(n_el))


def device_mode_names(n_el: int) -> tuple[str, ...]:
    """Readable mode names, e.g. ``off+D1+Do``."""
    out = []
    for k in range(2 ** (n_el + 1)):
        g, fl = mode_flags(k, n_el)
        out.append("+".join(["on" if g else "off"] + [e for e, f in zip(ELEMENTS, fl) if f]))
    return tuple(out)


@dataclass(frozen=True)
class DeviceModeEquations:
    """Symbolic results of one mode (CasADi expressions of ``x``, ``i_pv``, ``R``).

    Attributes
    ----------
    xdot : expression (9,)
        State derivatives [V/s, A/s].
    v_pv, v_out : expression
        PV terminal voltage and load voltage [V].
    i_d1, i_do : expression
        Diode currents [A] (0 when blocked; their reverse current is drawn from C1 and Co).
    guards : expression (n_el,)
        Per element, voltage beyond its threshold [V]: ``v_D - v_f`` for D1 and Do, ``-v_S - body_v_f``
        for the body diodes, ``-v_pv - bypass_v_f`` for the bypass diodes; the element conducts where
        its guard is positive.
    branches : expression (len(BRANCH_NAMES),)
        :data:`BRANCH_NAMES`, for power budgets (:func:`workbench.spice.fidelity.model_power_budget`).
    """

    xdot: object
    v_pv: object
    v_out: object
    i_d1: object
    i_do: object
    guards: object
    branches: object = None


def device_mode_equations(x, i_pv, R, c: ConverterParams, dev: DeviceParams, gate: bool,
                          flags) -> DeviceModeEquations:
    """Circuit equations of one mode, by Kirchhoff's laws on the topology with capacitive switch nodes.

    Parameters
    ----------
    x : casadi SX (9,)
        States :data:`DEVICE_STATE_NAMES` [V, A].
    i_pv : casadi scalar
        PV terminal current into node p [A].
    R : casadi scalar
        Load resistance [ohm].
    c : ConverterParams
        Component values and parasitics.
    dev : DeviceParams
        Capacitances and body diodes of the level.
    gate : bool
        Gate on (all three channels conduct with ``r_ds_on``).
    flags : sequence of bool
        Conduction of :data:`ELEMENTS` (first ``n_elements(dev)`` entries).
    """
    v_cin, i1, v_c1, i2, i3, v_co, v_s, v_a, v_q = (x[k] for k in range(N_DEVICE_STATES))
    fl = list(flags) + [False] * (6 - len(flags))
    v_f, r_d = dev.diode(c)
    g_d1 = 1.0 / r_d if fl[0] else 0.0
    g_do = 1.0 / r_d if fl[1] else 0.0
    k_out = R / (R + c.esr_Co)
    e1, eo = c.esr_C1, c.esr_Co
    # input node p: the bypass diodes (g -> p) conduct below -bypass_v_f
    g_bp = 1.0 / dev.bypass_r_d if (dev.body_diodes and dev.bypass_r_d > 0.0 and fl[5]) else 0.0
    ec = c.esr_Cin
    v_p = (v_cin + ec * (i_pv - i1) - ec * g_bp * dev.bypass_v_f) / (1.0 + ec * g_bp)
    i_bp = g_bp * (-v_p - dev.bypass_v_f)
    # algebraic unknowns (v_c, i_d1, i_do, v_out): KCL at c, the two diodes, the output divider
    #   v_c - e1 i_d1 - e1 i_do         = v_C1 - e1 (i_L2 + i_L3)
    #   g_d1 v_c + i_d1                 = g_d1 (v_s - v_f)
    #   g_do v_c + i_do + g_do v_out    = g_do (v_a + v_q - v_f)
    #   -k eo i_do + v_out              = k (v_Co - eo i_r)       (i_r: the diodes' reverse current, gate on)
    i_r = dev.rect_i_r if gate else 0.0  # blocked diodes' reverse current, 2 i_r out of C1, i_r out of Co
    rhs = ca.vertcat(v_c1 - e1 * (i2 + i3 + 2.0 * i_r), g_d1 * (v_s - v_f), g_do * (v_a + v_q - v_f),
                     k_out * (v_co - eo * i_r))
    Ms = ca.SX(4, 4)
    Ms[0, 0], Ms[0, 1], Ms[0, 2] = 1.0, -e1, -e1
    Ms[1, 0], Ms[1, 1] = g_d1, 1.0
    Ms[2, 0], Ms[2, 2], Ms[2, 3] = g_do, 1.0, g_do
    Ms[3, 2], Ms[3, 3] = -k_out * eo, 1.0
    sol = ca.solve(Ms, rhs)
    v_c, i_d1, i_do, v_out = sol[0], sol[1], sol[2], sol[3]
    i_c1 = i_d1 - i2 - i3 + i_do - 2.0 * i_r
    v_r = v_c - v_q
    # switch branches: channel (gate on), body diode (reverse), capacitance
    g_on = 1.0 / c.r_ds_on if gate else 0.0
    g_b = [1.0 / dev.body_r_d if (dev.body_diodes and fl[2 + j]) else 0.0 for j in range(3)]
    vb = dev.body_v_f
    i_sw1 = i1 - i_d1 - g_on * v_s + g_b[0] * (-v_s - vb)
    i_sw2 = i2 - i_do - g_on * v_a + g_b[1] * (-v_a - vb)
    i_sw3 = i3 - i_do - g_on * v_q + g_b[2] * (-v_q - vb)
    # capacitance matrix of (v_S1, v_S2, v_S3): D1's junction adds to node s, Do's couples S2 and S3
    cj = dev.c_j_Do
    Cm = np.array([[dev.c_oss_S1 + dev.c_j_D1, 0.0, 0.0],
                   [0.0, dev.c_oss_S2 + cj, cj],
                   [0.0, cj, dev.c_oss_S3 + cj]])
    dv_sw = ca.mtimes(ca.DM(np.linalg.inv(Cm)), ca.vertcat(i_sw1, i_sw2, i_sw3))
    xdot = ca.vertcat(
        (i_pv + i_bp - i1) / c.Cin,
        (v_p - c.r_L1 * i1 - v_s) / c.L1,
        i_c1 / c.C1,
        (v_c - c.r_L2 * i2 - v_a) / c.L2,
        (v_r - c.r_L3 * i3) / c.L3,
        (i_do - v_out / R - i_r) / c.Co,
        dv_sw[0], dv_sw[1], dv_sw[2],
    )
    guards = [v_s - v_c - v_f, v_a + v_q - v_c - v_out - v_f]
    if dev.body_diodes:
        guards += [-v_s - vb, -v_a - vb, -v_q - vb, -v_p - dev.bypass_v_f]
    i_b = [g_b[0] * (-v_s - vb), g_b[1] * (-v_a - vb), g_b[2] * (-v_q - vb)]
    branches = ca.vertcat(g_on * v_s, g_on * v_a, g_on * v_q, *i_b, i_bp, i_pv + i_bp - i1, i_c1,
                          i_do - v_out / R - i_r, v_c)
    return DeviceModeEquations(xdot, v_p, v_out, i_d1, i_do, ca.vertcat(*guards), branches)
