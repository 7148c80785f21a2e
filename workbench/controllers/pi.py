"""A simple discrete PI on the output voltage: the harness's reference controller (registry ``pi``)."""

from __future__ import annotations

import math

from ..core.errors import ParameterError
from ..core.validation import check_duty, check_range, check_real
from ..model.plant import Plant
from ..sim.interface import Measurement

__all__ = ["SimplePI", "simple_pi"]


class SimplePI:
    """Discrete PI on the output voltage with clamping anti-windup.

    ``d = kp e + z``, ``e = v_ref - v_out``; the integrator ``z`` advances by ``ki e dt`` (``dt``
    from successive measurement times) unless the output is saturated and the error pushes further
    into the saturation.  The integrator starts at ``duty0`` (bumpless start).

    Parameters
    ----------
    kp : float
        Proportional gain [1/V].
    ki : float
        Integral gain [1/(V s)].
    d_min, d_max : float
        Output limits [-] (use the converter's).
    duty0 : float
        Duty before the first output [-]; the simulator's default initial duty.
    """

    def __init__(self, kp: float, ki: float, *, d_min: float = 0.0, d_max: float = 0.8,
                 duty0: float = 0.0):
        self.kp = check_range("kp", kp, 0.0, None, "1/V")
        self.ki = check_range("ki", ki, 0.0, None, "1/(V s)")
        self.d_min = check_duty("d_min", d_min)
        self.d_max = check_range("d_max", d_max, self.d_min, 1.0, high_inclusive=False)
        self.duty0 = check_range("duty0", duty0, self.d_min, self.d_max)
        self._z = self.duty0
        self._t = None

    @property
    def initial_duty(self) -> float:
        """Duty before the first output [-]."""
        return self.duty0

    def reset(self, measurement: Measurement, duty0: float) -> None:
        self._z = min(max(check_real("duty0", duty0), self.d_min), self.d_max)
        self._t = measurement.t_s

    def step(self, measurement: Measurement) -> float:
        e = measurement.v_ref_V - measurement.v_out_V
        if not math.isfinite(e):
            raise ParameterError(f"SimplePI needs a finite reference and output at t = "
                                 f"{measurement.t_s:g} s (v_ref = {measurement.v_ref_V}, "
                                 f"v_out = {measurement.v_out_V})")
        dt = 0.0 if self._t is None else measurement.t_s - self._t
        self._t = measurement.t_s
        z = self._z + self.ki * e * dt
        u = self.kp * e + z
        if (u > self.d_max and e > 0.0) or (u < self.d_min and e < 0.0):
            z = self._z  # clamp: do not integrate further into the saturation
            u = self.kp * e + z
        self._z = z
        return min(max(u, self.d_min), self.d_max)


def simple_pi(plant: Plant, kp: float = 1e-4, ki: float = 0.05) -> SimplePI:
    """The harness's reference controller: a slow, robust PI.

    ``ki = 0.05 /(V s)`` puts the integral crossover near ``ki * G0 = 50 rad/s`` for the nominal
    DC gain ``G0 ~ 1000 V`` per unit duty, a decade below the 220 Hz (1.4 krad/s) resonance;
    ``kp = 1e-4 /V`` keeps the loop gain at the resonance peak (about 55 dB) below -20 dB.
    It is a harness check, not a design: the optimised controller is :func:`workbench.controllers.pid.designed_pid`.
    """
    c = plant.converter
    return SimplePI(kp, ki, d_min=c.d_min, d_max=c.d_max, duty0=c.d_min)
