"""Physical lower bounds on the settling time of a change: the "physical limit" a requirement is relative to.

Charging the output capacitor from ``V1`` up to ``V2`` can go no faster than the module's maximum
power allows.  With the output node as ``Co`` in parallel with the load ``R`` fed by at most
``P = eta P_mp`` (``P_mp`` the module's maximum power at the irradiance and temperature, ``eta``
the converter's efficiency), the energy balance ``d(Co v^2 / 2)/dt <= P - v^2 / R`` integrates to::

    t_up >= R Co / 2 * ln((P - V1^2 / R) / (P - V2^2 / R))          (V2^2 / R < P)

Discharging cannot be faster than the load alone takes the charge away (the diodes stop energy
from flowing back into the module)::

    t_down >= R Co ln(V1 / V2)

Both ignore the energy of ``C1``, ``Cin`` and the inductors, so the true limit is a little longer
(they reproduce the optimal-control start-ups, 45 ms at 1000 W/m2 / 250 V and 79.5 ms at
700 W/m2 / 250 V, to a few ms; ``tests/test_falsify.py`` checks them against the OCP).  For
settling into a band of relative width ``b`` the targets are ``(1 - b) V2`` going up and
``(1 + b) V2`` going down.  A change that keeps the target (irradiance or load at a fixed
reference) has no energy bound: 0.
"""

from __future__ import annotations

import math

from ..core.validation import check_positive, check_range
from ..model.operating import operating_point
from ..model.plant import Plant
from ..model.pv import characteristic

__all__ = ["charge_time_bound", "discharge_time_bound", "settling_bound"]


def charge_time_bound(v1: float, v2: float, p_max: float, R: float, Co: float) -> float:
    """Least time [s] to charge ``Co || R`` from ``v1`` to ``v2`` [V] with at most ``p_max`` [W].

    Returns ``inf`` when ``v2^2 / R >= p_max`` (out of the power's reach) and 0 when ``v2 <= v1``.
    """
    check_positive("p_max", p_max, "W")
    check_positive("R", R, "ohm")
    check_positive("Co", Co, "F")
    v1, v2 = max(float(v1), 0.0), float(v2)
    if v2 <= v1:
        return 0.0
    if v2 * v2 / R >= p_max:
        return math.inf
    return 0.5 * R * Co * math.log((p_max - v1 * v1 / R) / (p_max - v2 * v2 / R))


def discharge_time_bound(v1: float, v2: float, R: float, Co: float) -> float:
    """Least time [s] for ``Co`` to fall from ``v1`` to ``v2`` [V] through the load ``R`` alone."""
    check_positive("R", R, "ohm")
    check_positive("Co", Co, "F")
    v1, v2 = float(v1), float(v2)
    if v2 >= v1:
        return 0.0
    check_positive("v2", v2, "V")
    return R * Co * math.log(v1 / v2)


def settling_bound(plant: Plant, v_from: float, v_to: float, irradiance: float, temperature_C: float,
                   R_load: float, band: float = 0.02) -> float:
    """Physical lower bound [s] on settling from ``v_from`` to within ``band`` of ``v_to`` [V].

    Parameters
    ----------
    plant : Plant
    v_from, v_to : float
        Output voltage before the change and the new target [V].
    irradiance : float
        Irradiance after the change [W/m2].
    temperature_C : float
        Cell temperature [degC].
    R_load : float
        Load after the change [ohm].
    band : float
        Relative settling band [-].

    Returns
    -------
    float
        The bound [s]; ``inf`` when the target is out of the module's power (judge it as
        power-limited instead); 0 when the output is already within the band.
    """
    check_range("band", band, 0.0, 0.5, low_inclusive=False)
    v_from, v_to = float(v_from), float(v_to)
    Co = plant.converter.Co
    if abs(v_from - v_to) <= band * v_to:
        return 0.0
    if v_to > v_from:
        p_mp = characteristic(plant.pv, float(irradiance), float(temperature_C)).p_mp_W
        op = operating_point(plant, float(irradiance), v_to, temperature_C=float(temperature_C), R_load=float(R_load))
        eta = op.efficiency if op.feasible and math.isfinite(op.efficiency) else 1.0
        return charge_time_bound(v_from, (1.0 - band) * v_to, min(eta, 1.0) * p_mp, R_load, Co)
    return discharge_time_bound(v_from, (1.0 + band) * v_to, R_load, Co)
