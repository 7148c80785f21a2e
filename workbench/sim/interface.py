"""The one interface between controllers and simulators: a measurement in, a duty ratio out.

A controller is any object with ``reset(measurement, duty0)`` and ``step(measurement) -> duty``
(:class:`Controller`).  The simulator samples it once per switching period (or every N periods),
hands it a :class:`Measurement` and applies the returned duty after the configured computation
delay, saturated to the converter's limits.  PID, ANN and any later controller plug in the same
way (the do-mpc pattern ``u = controller.step(measurement)``).

A controller whose law is compiled may also offer ``compiled_law(irradiance, temperature_C)``
returning a :class:`CompiledLaw` (or None when it cannot, for example because a subclass changed
``step``): the switched simulator then runs the whole closed loop in compiled code
(:mod:`workbench.sim.closed_loop`), with the same law on the same state, so the result is the one
of the Python loop.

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

import numpy as np

from ..core.validation import check_duty

__all__ = ["Measurement", "Controller", "ConstantDuty", "CompiledLaw", "law_replaced", "per_irradiance"]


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


@dataclass(frozen=True)
class CompiledLaw:
    """A controller's law as the compiled closed loop runs it (:mod:`workbench.sim.closed_loop`).

    Attributes
    ----------
    driver : numba function
        The law's closed-loop driver (arguments in :mod:`workbench.sim.closed_loop`), for example
        :func:`workbench.controllers.pid_law.run_loop`.
    params : ndarray
        The law's parameter vector.
    state : ndarray
        The controller's own state vector (updated in place: after the run the controller is
        where the Python loop would have left it).
    aux : ndarray (n_periods, m)
        The law's inputs per period that the controller computes from the run's irradiance and
        temperature beforehand (the PID: its guard's PV-voltage floor [V]).
    """

    driver: object
    params: np.ndarray
    state: np.ndarray
    aux: np.ndarray


def law_replaced(ctrl, base: type, names) -> bool:
    """Whether any of the methods ``names`` of ``ctrl`` is not ``base``'s own (a subclass, or an
    instance attribute, replaced it): then its compiled law is not the controller and the simulator
    must call it from Python."""
    cls = type(ctrl)
    return any(getattr(cls, n) is not getattr(base, n) for n in names) or bool(set(names) & set(vars(ctrl)))


def per_irradiance(irradiance, fn) -> np.ndarray:
    """``fn(G)`` (a sequence of floats) for every period's irradiance, evaluated once per distinct value.

    Returns
    -------
    ndarray (n_periods, m)
        Contiguous, for :attr:`CompiledLaw.aux`.
    """
    vals, inv = np.unique(np.asarray(irradiance, dtype=float), return_inverse=True)
    rows = np.array([list(fn(float(v))) for v in vals], dtype=float).reshape(vals.size, -1)
    return np.ascontiguousarray(rows[inv.reshape(-1)])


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
