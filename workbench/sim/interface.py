"""The one interface between controllers and simulators: a measurement in, a duty ratio out.

A controller is any object with ``reset(measurement, duty0)`` and ``step(measurement) -> duty``
(:class:`Controller`).  The simulator samples it once per switching period (or every N periods),
hands it a :class:`Measurement` and applies the returned duty after the configured computation
delay, saturated to the converter's limits.  PID, ANN and any later controller plug in the same
way (the do-mpc pattern ``u = controller.step(measurement)``).

Examples
--------
>>> c = ConstantDuty(0.5)
>>> m = Measurement(t_s=0.0, v_ref_V=250.0, v_out_V=0.0, v_pv_V=38.0, i_L1_A=0.0, i_L2_A=0.0,
...                 i_L3_A=0.0, v_C1_V=0.0, v_Cin_V=38.0, v_Co_V=0.0, irradiance_W_m2=1000.0,
...                 duty_applied=0.0)
>>> c.reset(m, 0.0)
>>> c.step(m)
0.5
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from ..core.validation import check_duty

__all__ = ["Measurement", "Controller", "ConstantDuty"]


@dataclass(frozen=True)
class Measurement:
    """What a controller sees at one sampling instant (SI units).

    Attributes
    ----------
    t_s : float
        Sampling time [s] (start of a switching period).
    v_ref_V : float
        Output-voltage reference [V] (NaN when the run has none).
    v_out_V, v_pv_V : float
        Load and PV terminal voltage [V].
    i_L1_A, i_L2_A, i_L3_A : float
        Inductor currents [A].
    v_C1_V, v_Cin_V, v_Co_V : float
        Capacitor voltages [V].
    irradiance_W_m2 : float
        Irradiance [W/m2].
    duty_applied : float
        Duty ratio applied in the period that just ended [-].
    i_pv_A : float
        PV terminal current [A].
    temperature_C : float
        Module (cell) temperature [degC], as a sensor on the module's back gives it; NaN when
        not measured.
    """

    t_s: float
    v_ref_V: float
    v_out_V: float
    v_pv_V: float
    i_L1_A: float
    i_L2_A: float
    i_L3_A: float
    v_C1_V: float
    v_Cin_V: float
    v_Co_V: float
    irradiance_W_m2: float
    duty_applied: float
    i_pv_A: float = math.nan
    temperature_C: float = math.nan


@runtime_checkable
class Controller(Protocol):
    """A sampled duty-ratio controller."""

    def reset(self, measurement: Measurement, duty0: float) -> None:
        """Start a run: the first measurement and the duty applied before the first output."""

    def step(self, measurement: Measurement) -> float:
        """Next duty ratio [-] from a measurement (saturated by the simulator)."""


class ConstantDuty:
    """Open loop: the same duty every period.

    Parameters
    ----------
    duty : float
        Duty ratio [-] in [0, 1).  The simulator runs such a controller entirely in compiled code.
    """

    def __init__(self, duty: float):
        self.duty = check_duty("duty", duty)

    @property
    def initial_duty(self) -> float:
        """Duty applied from the first period [-]."""
        return self.duty

    def reset(self, measurement: Measurement, duty0: float) -> None:
        return None

    def step(self, measurement: Measurement) -> float:
        return self.duty

    def __repr__(self) -> str:
        return f"ConstantDuty({self.duty!r})"
