"""Can the plant work over its envelope?  Checked before a study spends any time on it.

Two questions, answered with :func:`workbench.model.operating.operating_point` on a coarse grid
of the envelope (its irradiance, cell-temperature and load-factor corners and midpoints):

* is there any feasible operating point at all (an envelope whose every reference lies above what
  the module can deliver has nothing to design a controller for), and
* does the converter's duty limit ``d_max`` reach the envelope's highest reference wherever the
  module has the power for it (``reason == "duty_limit"`` at ``v_ref_max`` while the same plant with
  a duty limit of 0.98 is feasible there: the converter, not the sun, is short).
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

from ..core.errors import ParameterError
from .operating import operating_point
from .plant import Plant

__all__ = ["FeasibilityPoint", "feasibility_grid", "check_envelope"]

#: Highest duty tried when telling the user what ``d_max`` would have to be [-].
_D_PROBE = 0.98


@dataclass(frozen=True)
class FeasibilityPoint:
    """One point of the envelope grid.

    Attributes
    ----------
    irradiance_W_m2 : float
        Irradiance [W/m2].
    temperature_C : float
        Cell temperature [degC].
    load_ohm : float
        Load resistance [ohm].
    """

    irradiance_W_m2: float
    temperature_C: float
    load_ohm: float

    def describe(self) -> str:
        return f"{self.irradiance_W_m2:g} W/m2, {self.temperature_C:g} degC, {self.load_ohm:g} ohm"


def _three(lo: float, hi: float) -> tuple:
    return tuple(sorted({float(lo), 0.5 * (lo + hi), float(hi)}))


def feasibility_grid(plant: Plant) -> list[FeasibilityPoint]:
    """The envelope's corners and midpoints (up to 3 x 3 x 3 points; irradiance 0 left out).

    Parameters
    ----------
    plant : Plant

    Returns
    -------
    list of FeasibilityPoint
    """
    e = plant.load
    gs = [g for g in _three(e.irradiance_min, e.irradiance_max) if g > 0.0]
    ts = _three(e.temperature_min_C, e.temperature_max_C)
    fs = _three(e.load_factor_min, e.load_factor_max)
    return [FeasibilityPoint(g, t, f * e.R_load) for g, t, f in itertools.product(gs, ts, fs)]


def check_envelope(plant: Plant) -> None:
    """Raise if the plant's envelope has no feasible point or its ``d_max`` cannot reach ``v_ref_max``.

    Parameters
    ----------
    plant : Plant

    Raises
    ------
    ParameterError
        One line naming the load file's envelope (no feasible operating point at any grid point, for
        references from ``v_ref_min`` to ``v_ref_max``), or the converter's ``d_max``, its value,
        the grid point and the duty that point needs (the allowed range of ``d_max``).
    """
    e, conv = plant.load, plant.converter
    grid = feasibility_grid(plant)
    if not grid:
        raise ParameterError(f"irradiance_max = {e.irradiance_max:g} W/m2 of load {e.name}: the envelope has no "
                             "light; allowed (0, 1500] W/m2")
    any_feasible = False
    for p in grid:
        for v in _three(e.v_ref_min, e.v_ref_max):
            op = operating_point(plant, p.irradiance_W_m2, v, p.temperature_C, p.load_ohm)
            if op.reason == "duty_limit" and v == e.v_ref_max:
                probe = dataclasses.replace(plant, converter=dataclasses.replace(conv, d_max=max(_D_PROBE, conv.d_max)))
                need = operating_point(probe, p.irradiance_W_m2, v, p.temperature_C, p.load_ohm)
                if need.feasible:  # the module has the power there: only the duty limit is short
                    raise ParameterError(
                        f"d_max = {conv.d_max:g} of converter {conv.name} cannot reach v_ref_max = {e.v_ref_max:g} V "
                        f"of load {e.name}'s envelope at {p.describe()}: that point needs a duty of {need.duty:.3f}; "
                        f"allowed d_max [{need.duty:.3f}, 1)")
            any_feasible = any_feasible or op.feasible
    if not any_feasible:
        raise ParameterError(
            f"the envelope of load {e.name} (irradiance [{e.irradiance_min:g}, {e.irradiance_max:g}] W/m2, v_ref "
            f"[{e.v_ref_min:g}, {e.v_ref_max:g}] V, load factor [{e.load_factor_min:g}, {e.load_factor_max:g}] x "
            f"{e.R_load:g} ohm) has no feasible operating point with module {plant.pv.name} and converter "
            f"{conv.name}: every point is beyond the module's power, the duty limits or v_out_max = "
            f"{conv.v_out_max:g} V")
