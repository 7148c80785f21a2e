"""State-space averaged model of the converter + PV module (CCM), derived from the per-mode equations.

In continuous conduction the converter alternates between :data:`~workbench.model.topology.ON` for a
fraction ``d`` of the period and :data:`~workbench.model.topology.OFF` for ``1 - d``.  Averaging the two
affine mode systems over the period gives (Middlebrook & Cuk, 1976, doi:10.1109/PESC.1976.7072895)::

    xdot = d f_on(x, i_pv) + (1 - d) f_off(x, i_pv),      y = d h_on + (1 - d) h_off

The PV terminal current closes the loop: the PV voltage is affine in the states and ``i_pv``
(``v_pv = a(x) + b i_pv``, ``b`` the Cin ESR), so ``i_pv`` solves the single-diode equation with the
series resistance ``r_s + b`` at the voltage ``a(x)``; :mod:`workbench.model.pv` provides it as a
differentiable CasADi function.  The averaged model lets inductor currents reverse (its diodes
conduct both ways): trajectories that need ``i_L1 < 0`` or ``i_L2 < 0`` are not physical (see the
optimal-control constraints and the switched simulator).  It is the continuous-conduction model:
where a diode current's ripple exceeds twice its average the circuit is discontinuous and the
averaged steady state is not its own (:func:`workbench.model.operating.conduction_margins` says how
far a steady state is from that).

Mismatched L2/L3 (``L2 != L3`` or ``r_L2 != r_L3``).  The plain average above is wrong there: it
lets ``i_L2 - i_L3`` integrate ``d (v_L2/L2 - v_L3/L3)`` for ever, so its steady state needs
``v_L2/L2 = v_L3/L3`` in ON and puts tens of amperes of opposite sign into L2 and L3 (at
``L2 = 1.5 L3`` on the paper's converter: 59 V out instead of 248 V at the nominal PV voltage).
In the circuit, the ON -> OFF edge puts L2 and L3 in series and equalises their currents every
period (:func:`~workbench.model.topology.off_entry_projection`, flux-conserving).  Written with
the loop current ``i = (L2 i_L2 + L3 i_L3)/(L2 + L3)`` (continuous at the edge) and the difference
``delta = i_L2 - i_L3`` (0 at the start of ON, reset to 0 at its end), ``delta`` ramps during ON
with ``a = v_L2/L2 - v_L3/L3`` evaluated at ``delta = 0``, so its mean over the ON interval is
``delta_on = a d T / 2`` (first order in the period, like every averaged model).  The averaged
model then takes the ON mode at ``i_L2 = i + delta_on L3/(L2+L3)``, ``i_L3 = i - delta_on
L2/(L2+L3)`` (which changes the C1 current and the resistive drops: the C1 term is the energy
``L2 L3/(L2+L3) delta^2 / 2`` the edge dissipates each period) and the OFF mode at
``i_L2 = i_L3 = i``; ``i`` follows the flux balance of both.  The difference of the averaged
states, which no output sees, relaxes to its period average ``d delta_on`` at the rate
``d kappa`` its own resistive decay has in ON (:func:`_mismatch_rate`; the same rate the plain
average gives a difference when L2 and L3 match).  So ``i_L2`` and ``i_L3`` of the steady state are
the period averages of the switched currents.  With matched inductors ``a = 0`` and these equations
reduce to the plain average, which is then used as it stands.  Measured against the switched
simulation: ``tests/test_generality.py`` and ``docs/design.md`` ("L2/L3 mismatch").
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca

from .plant import ConverterParams, Plant
from .pv import casadi_current_function, casadi_desoto
from .topology import I_L2, I_L3, N_STATES, OFF, ON, STATE_NAMES, mode_equations

__all__ = ["AveragedModel", "averaged_model", "matched_inductors", "OUTPUT_NAMES"]

OUTPUT_NAMES = ("v_out", "v_pv", "i_pv")


@dataclass(frozen=True)
class AveragedModel:
    """CasADi functions of the averaged plant.

    Attributes
    ----------
    plant : Plant
        The plant the functions were built for.
    f : casadi.Function
        ``f(x, d, G, T_C, R) -> xdot``: states (6) [V, A], duty [-], irradiance [W/m2], cell
        temperature [degC], load [ohm]; derivatives [V/s, A/s].
    h : casadi.Function
        ``h(x, d, G, T_C, R) -> y = (v_out, v_pv, i_pv)`` [V, V, A].
    f_conv : casadi.Function
        ``f_conv(x, d, i_pv, R) -> (xdot, v_out, v_pv)``: the converter alone with the PV
        current as an input (used by the operating-point solver).
    pv_current : casadi.Function
        ``pv_current(x, G, T_C) -> i_pv`` [A].
    """

    plant: Plant
    f: ca.Function
    h: ca.Function
    f_conv: ca.Function
    pv_current: ca.Function
    state_names: tuple = STATE_NAMES
    output_names: tuple = OUTPUT_NAMES


def matched_inductors(c: ConverterParams) -> bool:
    """Whether L2 and L3 match (equal inductances and resistances): their currents are then equal
    in every mode and the plain average of ON and OFF is the averaged model."""
    return c.L2 == c.L3 and c.r_L2 == c.r_L3


def _mismatch_rate(c: ConverterParams) -> float:
    """``kappa`` [1/s]: the resistive decay rate of ``i_L2 - i_L3`` in ON (``(r_L2 + r_ds_on) L3 /
    (L2 (L2 + L3)) + (r_L3 + r_ds_on) L2 / (L3 (L2 + L3))``; ``(r_L + r_ds_on)/L`` when they match).

    Without any of these resistances (an ideal converter) it would be 0 and leave the difference
    undetermined; it is then ``f_sw / 1000`` (the difference settles within about a thousand periods).
    No output depends on the difference, only the states ``i_L2`` and ``i_L3`` do.
    """
    s = c.L2 + c.L3
    kappa = (c.r_L2 + c.r_ds_on) * c.L3 / (c.L2 * s) + (c.r_L3 + c.r_ds_on) * c.L2 / (c.L3 * s)
    return kappa if kappa > 0.0 else c.f_sw / 1000.0


def _averaged_converter(x, d, i_in, R, c: ConverterParams, *, general: bool = False):
    """Averaged converter derivatives: ``(on, off, xdot)`` (the mode equations the outputs average).

    Matched L2/L3: ``d f_on(x) + (1 - d) f_off(x)``.  Otherwise (or with ``general``) the
    equations of the module docstring, with the ON mode at the mean currents of the ON interval.
    """
    if matched_inductors(c) and not general:
        on = mode_equations(x, i_in, R, c, ON)
        off = mode_equations(x, i_in, R, c, OFF)
        return on, off, d * on.xdot + (1 - d) * off.xdot
    b2, b3 = c.L2 / (c.L2 + c.L3), c.L3 / (c.L2 + c.L3)
    i_loop = b2 * x[I_L2] + b3 * x[I_L3]  # continuous through the ON -> OFF edge
    diff = x[I_L2] - x[I_L3]
    rest = [x[k] for k in range(N_STATES)]
    x_eq = ca.vertcat(*rest[:I_L2], i_loop, i_loop, *rest[I_L3 + 1:])
    on_eq = mode_equations(x_eq, i_in, R, c, ON)
    slope = on_eq.xdot[I_L2] - on_eq.xdot[I_L3]  # d(i_L2 - i_L3)/dt in ON from equal currents
    delta_on = d * c.t_sw * slope / 2  # mean of i_L2 - i_L3 over the ON interval
    x_on = ca.vertcat(*rest[:I_L2], i_loop + b3 * delta_on, i_loop - b2 * delta_on, *rest[I_L3 + 1:])
    on = mode_equations(x_on, i_in, R, c, ON)
    off = mode_equations(x_eq, i_in, R, c, OFF)
    avg = d * on.xdot + (1 - d) * off.xdot
    di_loop = b2 * avg[I_L2] + b3 * avg[I_L3]  # flux balance / (L2 + L3)
    ddiff = -d * _mismatch_rate(c) * (diff - d * delta_on)  # to the period average of i_L2 - i_L3
    xdot = ca.vertcat(*[avg[k] for k in range(I_L2)], di_loop + b3 * ddiff, di_loop - b2 * ddiff,
                      *[avg[k] for k in range(I_L3 + 1, N_STATES)])
    return on, off, xdot


@functools.lru_cache(maxsize=32)
def averaged_model(plant: Plant) -> AveragedModel:
    """Build (and cache) the averaged model of ``plant``."""
    c = plant.converter
    x = ca.SX.sym("x", N_STATES)
    d = ca.SX.sym("d")
    G = ca.SX.sym("G")
    T = ca.SX.sym("T_C")
    R = ca.SX.sym("R")
    i_in = ca.SX.sym("i_pv")

    on, off, xdot_c = _averaged_converter(x, d, i_in, R, c)
    vout_c = d * on.v_out + (1 - d) * off.v_out
    vpv_c = d * on.v_pv + (1 - d) * off.v_pv
    f_conv = ca.Function("hgbc_avg_conv", [x, d, i_in, R], [xdot_c, vout_c, vpv_c],
                         ["x", "d", "i_pv", "R"], ["xdot", "v_out", "v_pv"])

    # v_pv = a(x) + b * i_pv: the same in every mode (Cin sits on the PV terminal)
    same = ca.Function("dv", [x, i_in, R], [on.v_pv - off.v_pv])
    if float(ca.norm_inf(same(ca.DM.ones(N_STATES) * 3.7, 1.9, 100.0))) > 1e-12:
        raise ValueError("the PV terminal voltage must not depend on the switching mode")
    b_num = float(ca.evalf(ca.jacobian(on.v_pv, i_in)))
    a = ca.substitute(on.v_pv, i_in, 0)
    p = casadi_desoto(plant.pv, G, T)
    i_pv = casadi_current_function(b_num)(a, *p)
    pv_current = ca.Function("pv_current_of_state", [x, G, T], [i_pv], ["x", "G", "T_C"], ["i_pv"])

    xdot = ca.substitute(xdot_c, i_in, i_pv)
    y = ca.vertcat(ca.substitute(vout_c, i_in, i_pv), ca.substitute(vpv_c, i_in, i_pv), i_pv)
    f = ca.Function("hgbc_avg", [x, d, G, T, R], [xdot], ["x", "d", "G", "T_C", "R"], ["xdot"])
    h = ca.Function("hgbc_avg_out", [x, d, G, T, R], [y], ["x", "d", "G", "T_C", "R"], ["y"])
    return AveragedModel(plant, f, h, f_conv, pv_current)
