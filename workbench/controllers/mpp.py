"""The module's maximum-power voltage at the measured irradiance and temperature: a table for run-time use.

A PV-voltage level fixed in volts at 25 degC lands on the wrong side of the maximum-power point
when the module is hot or cold (``V_mp`` falls about 0.4 %/K: at 600 W/m2 it is 31.6 V at
25 degC and 26 V at 70 degC for the default module).  Controllers that hold or limit the PV
voltage near the maximum-power point therefore take the level from the model at the measured
condition: :class:`MppMap` tabulates ``V_mp(G, T)`` of the plant's module once (the single-diode
model, :func:`workbench.model.pv.characteristic`) and interpolates it bilinearly per call, a few
hundred nanoseconds, with the irradiance and temperature clipped to the table.  A measurement
without a temperature (NaN) uses the table's reference temperature.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..core.validation import check_range
from ..model.pv import PVModule, characteristic

__all__ = ["MppMap", "mpp_map"]


class MppMap:
    """``V_mp(G, T)`` of a PV module on a grid, interpolated bilinearly.

    Parameters
    ----------
    module : PVModule
    irradiances : sequence of float
        Irradiance grid [W/m2], increasing, > 0.
    temperatures : sequence of float
        Cell-temperature grid [degC], increasing.
    t_default_C : float
        Temperature used when a measurement has none [degC].
    """

    def __init__(self, module: PVModule, irradiances, temperatures, t_default_C: float = 25.0):
        g = np.asarray(irradiances, dtype=float)
        t = np.asarray(temperatures, dtype=float)
        if g.ndim != 1 or g.size < 2 or np.any(np.diff(g) <= 0) or g[0] <= 0:
            raise ValueError("irradiances must be an increasing grid of at least 2 values > 0")
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("temperatures must be an increasing grid of at least 2 values")
        self.g, self.t = g, t
        self.t_default_C = check_range("t_default_C", t_default_C, float(t[0]), float(t[-1]), "degC")
        self.table = np.array([[characteristic(module, float(gi), float(ti)).v_mp_V for ti in t] for gi in g])
        self._g = g.tolist()
        self._t = t.tolist()
        self._tab = self.table.tolist()
        self._memo: dict = {}  # (irradiance, temperature) -> V_mp: a run asks the same few points per period

    @staticmethod
    def _locate(grid: list, x: float) -> tuple[int, float]:
        if x <= grid[0]:
            return 0, 0.0
        if x >= grid[-1]:
            return len(grid) - 2, 1.0
        lo, hi = 0, len(grid) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if grid[mid] <= x:
                lo = mid
            else:
                hi = mid
        return lo, (x - grid[lo]) / (grid[lo + 1] - grid[lo])

    def __call__(self, irradiance: float, temperature_C: float = math.nan) -> float:
        """``V_mp`` [V] at ``irradiance`` [W/m2] and ``temperature_C`` [degC] (clipped to the grid)."""
        key = (irradiance, temperature_C)
        v = self._memo.get(key)
        if v is None:
            if len(self._memo) >= 256:
                self._memo.clear()
            v = self._memo[key] = self._interpolate(irradiance, temperature_C)
        return v

    def _interpolate(self, irradiance: float, temperature_C: float) -> float:
        t = self.t_default_C if not math.isfinite(temperature_C) else temperature_C
        g = irradiance if math.isfinite(irradiance) else self._g[-1]
        i, a = self._locate(self._g, g)
        j, b = self._locate(self._t, t)
        tab = self._tab
        return ((1 - a) * ((1 - b) * tab[i][j] + b * tab[i][j + 1])
                + a * ((1 - b) * tab[i + 1][j] + b * tab[i + 1][j + 1]))


@functools.lru_cache(maxsize=8)
def mpp_map(module: PVModule, t_default_C: float = 25.0) -> MppMap:
    """The run-time ``V_mp`` table of ``module``: 50-1500 W/m2 every 50 W/m2, -40 to 100 degC every 5 K."""
    g = np.arange(50.0, 1500.1, 50.0)
    return MppMap(module, g, np.arange(-40.0, 100.1, 5.0), t_default_C)
