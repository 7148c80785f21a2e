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
optimal-control constraints and the switched simulator).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca

from .plant import Plant
from .pv import casadi_current_function, casadi_desoto
from .topology import N_STATES, OFF, ON, STATE_NAMES, mode_equations

__all__ = ["AveragedModel", "averaged_model", "OUTPUT_NAMES"]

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

    on = mode_equations(x, i_in, R, c, ON)
    off = mode_equations(x, i_in, R, c, OFF)
    xdot_c = d * on.xdot + (1 - d) * off.xdot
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
