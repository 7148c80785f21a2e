"""The plant file's physical limits, checked up front wherever a run or an operating point is asked for.

The converter file gives the modulator's duty range ``[d_min, d_max]`` and the highest admissible
output voltage ``v_out_max``; the load file gives the load envelope
``[load_factor_min, load_factor_max] x R_load``.  A request outside them (a reference above the
converter's rating, a duty the modulator cannot produce, a load the plant was not described for)
would produce numbers that mean nothing, so the command line, the scenarios and the run helpers
refuse it before any work, naming the parameter, its value and the allowed range.

Examples
--------
>>> from workbench.model.plant import load_plant
>>> plant = load_plant()
>>> check_plant_v_ref(plant, 250.0)
250.0
>>> check_plant_load(plant, 5000.0)
Traceback (most recent call last):
...
workbench.core.errors.ParameterError: load = 5000 ohm is out of range: allowed [222.5, 890] ohm (the load envelope of paper_default: 0.5-2 x 445 ohm)
"""

from __future__ import annotations

from ..core.errors import ParameterError
from ..core.validation import check_positive, check_range, check_real

__all__ = ["RUN_IRRADIANCE_MIN", "load_range", "check_plant_duty", "check_plant_v_ref", "check_plant_load",
           "check_run_irradiance"]

#: Smallest irradiance of a run or an operating point [W/m2] (0 W/m2 has no operating point).
RUN_IRRADIANCE_MIN = 1.0
#: Relative slack on the envelope's ends (a factor times R_load computed elsewhere rounds differently).
_REL = 1e-9


def load_range(plant) -> tuple[float, float]:
    """The plant's load envelope ``(low, high)`` [ohm]."""
    ld = plant.load
    return ld.load_factor_min * ld.R_load, ld.load_factor_max * ld.R_load


def check_plant_duty(plant, duty, name: str = "duty") -> float:
    """``duty`` within the converter's modulator range ``[d_min, d_max]``."""
    c = plant.converter
    v = check_real(name, duty)
    if not (c.d_min <= v <= c.d_max):
        raise ParameterError(f"{name} = {v:g} is out of range: allowed [{c.d_min:g}, {c.d_max:g}] "
                             f"(the duty limits of converter {c.name})")
    return v


def check_plant_v_ref(plant, v_ref, name: str = "v_ref") -> float:
    """An output reference in ``(0, v_out_max]`` [V]."""
    c = plant.converter
    v = check_real(name, v_ref, "V")
    if not (0.0 < v <= c.v_out_max):
        raise ParameterError(f"{name} = {v:g} V is out of range: allowed (0, {c.v_out_max:g}] V "
                             f"(v_out_max of converter {c.name})")
    return v


def check_plant_load(plant, R, name: str = "load") -> float:
    """A load resistance within the plant's load envelope [ohm]."""
    lo, hi = load_range(plant)
    v = check_positive(name, R, "ohm")
    if not (lo * (1 - _REL) <= v <= hi * (1 + _REL)):
        ld = plant.load
        raise ParameterError(f"{name} = {v:g} ohm is out of range: allowed [{lo:g}, {hi:g}] ohm (the load envelope "
                             f"of {ld.name}: {ld.load_factor_min:g}-{ld.load_factor_max:g} x {ld.R_load:g} ohm)")
    return v


def check_run_irradiance(irradiance, name: str = "irradiance") -> float:
    """An irradiance a run or an operating point can have: ``[1, 1500]`` W/m2."""
    from .pv import G_MAX

    return check_range(name, irradiance, RUN_IRRADIANCE_MIN, G_MAX, "W/m2")
