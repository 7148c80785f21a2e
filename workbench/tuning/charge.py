"""Design analysis of the start-up charge mode: its equilibria and its loop margins over the envelope.

The run-time law is :class:`workbench.controllers.startup.ChargeLoop`; here its averaged
equilibrium where the reference stays out of reach (the PV voltage held at the set point) and the
margins of its loop there, which choose its integral gain.
"""

from __future__ import annotations

import numpy as np

from ..controllers.startup import StartupCharge
from ..core.errors import ParameterError
from ..model.linear import linearise_at
from ..model.operating import OperatingPoint, max_output, steady_state_at_pv_voltage
from ..model.plant import Plant
from ..model.pv import characteristic
from .margin_table import EnvelopePoint, MarginTable, margin_table

__all__ = ["set_point", "charge_equilibrium", "charge_margin_table"]


def charge_equilibrium(plant: Plant, spec: StartupCharge, irradiance: float, R_load: float,
                       temperature_C: float | None = None) -> OperatingPoint | None:
    """Averaged steady state the mode settles in when the reference stays out of reach: the PV
    voltage at the set point (the trim's integral action); None if that needs more than the
    converter's duty or output rating."""
    T = plant.load.temperature_C if temperature_C is None else float(temperature_C)
    v = set_point(plant, spec, irradiance, T)
    x, d, v_out, i_pv = steady_state_at_pv_voltage(plant, v, irradiance, T, R_load)
    if not (plant.converter.d_min <= d <= plant.converter.d_max) or v_out > plant.converter.v_out_max:
        return None
    mx = max_output(plant, irradiance, T, R_load)
    return OperatingPoint(
        irradiance_W_m2=float(irradiance), temperature_C=T, load_ohm=float(R_load), v_ref_V=float(v_out),
        feasible=False, reason="power_limit", duty=float(d), x=np.asarray(x), v_out_V=float(v_out),
        v_pv_V=float(v), i_pv_A=float(i_pv), p_pv_W=float(v * i_pv), p_out_W=float(v_out ** 2 / R_load),
        v_out_max_V=float(mx.v_out_V), duty_at_v_out_max=float(mx.duty), v_pv_at_v_out_max_V=float(mx.v_pv_V))


def set_point(plant: Plant, spec: StartupCharge, irradiance: float, temperature_C: float) -> float:
    """The mode's PV-voltage set point [V] at an irradiance [W/m2] and temperature [degC]."""
    if spec.v_pv_fraction is None:
        return spec.v_pv_set_V
    return spec.v_pv_fraction * characteristic(plant.pv, float(irradiance), float(temperature_C)).v_mp_V


def charge_margin_table(plant: Plant, spec: StartupCharge, irradiances=None, load_factors=None,
                        temperatures=None) -> tuple[MarginTable, list[str]]:
    """Margins of the charge mode at its equilibria (:func:`charge_equilibrium`) over the
    envelope's irradiances, loads and (for a set point that follows ``V_mp(G, T)``) temperatures
    (default: the envelope's extremes and its default), loop broken at the duty input, the mode run
    once per period.

    Returns
    -------
    table : MarginTable
    skipped : list of str
        Points with no equilibrium inside the converter's duty and output ratings.
    """
    env = plant.load
    G = np.linspace(env.irradiance_min, env.irradiance_max, 5) if irradiances is None else irradiances
    F = sorted({env.load_factor_min, 1.0, env.load_factor_max}) if load_factors is None else load_factors
    if temperatures is None:
        temperatures = ((env.temperature_C,) if spec.v_pv_fraction is None else
                        tuple(sorted({env.temperature_min_C, env.temperature_C, env.temperature_max_C})))
    f_sw = plant.converter.f_sw
    dt = 1.0 / f_sw
    pts, chans, skipped = [], {}, []
    for T in temperatures:
        for g in G:
            for f in F:
                R = env.R_load * float(f)
                op = charge_equilibrium(plant, spec, float(g), R, T)
                if op is None:
                    skipped.append(f"{float(T):g} degC, {float(g):g} W/m2, {float(f):g}x load")
                    continue
                pt = EnvelopePoint(float(g), op.v_out_V, float(f), R, linearise_at(plant, op))
                pts.append(pt)
                chans[id(pt)] = spec.loop_transfer_functions(dt, op.v_out_V, op.v_pv_V)
    if not pts:
        raise ParameterError("the start-up charge mode has no equilibrium at any point of the grid")
    return margin_table(pts, lambda pt: chans[id(pt)], f_sw_hz=f_sw), skipped
