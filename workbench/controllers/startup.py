"""Start-up charge at the module's maximum power, then hand-over; the same law as a maximum-power cap.

A start from discharged capacitors is power-limited: charging ``Co`` to the reference takes the
energy ``Co v_ref^2 / 2`` plus what the load draws meanwhile, and the module can give no more than
its maximum power.  The fastest start-up holds the PV voltage at the maximum-power voltage for as
long as the output is well below the reference.  A voltage-loop controller does not do that by
itself: the static networks let the module drift to 34-36 V (a third of its power lost at
700 W/m2) and ring at the 220 Hz input resonance; the PID charges at what its gains give.

:class:`ChargeLoop` is the classical remedy, a start-up mode in front of the voltage controller:

* **feedforward of the conversion ratio**: ``d_ff = ideal_duty(v_out / v_pv_set)``, the duty whose
  ideal gain ``(1 + d) / (1 - d)^2`` (:func:`workbench.model.operating.ideal_gain`) maps the set point
  ``v_pv_set`` to the measured output.  As ``v_out`` rises the duty follows, so the PV voltage
  stays near the set point whatever the irradiance;
* **integral trim on the PV voltage**: ``z <- clip(z + ki (v_pv - v_pv_set) dt, -z_max, z_max)``
  for the losses and the charging currents the ideal gain ignores.  There is no proportional
  term: ``dd/dv_pv`` feedback excites the input resonance (kp = 0.005 1/V with ki = 2
  grows a 200 Hz oscillation of +-5 V during the charge), and the integral gain is chosen by the
  margins of this loop (:func:`workbench.tuning.charge.charge_margin_table`);
* **hand-over**: when ``v_ref - v_out <= handover_V`` the mode ends for good (until the next
  reset) and the voltage controller takes over.  A reference that stays out of reach (a
  power-limited start) keeps the mode in control, which is then a maximum-power operating point.

``duty = clip(d_ff + z, d_min, d_max)``.  With ``cap`` set, the same law stays on after the
hand-over as an upper limit of the voltage controller's duty (:meth:`ChargeLoop.cap`, the
*maximum-power cap*): the duty that puts the module at the set point is the most the controller
may ask for, so a reference out of reach (or an integrator winding up against it) cannot pull the
PV voltage past the maximum-power point and collapse it.  The trim then integrates only while
the cap binds.  Its loop where it binds is the one :func:`workbench.tuning.charge.charge_margin_table` analyses.

The mode knows neither the irradiance nor the load: the
set point is a fixed voltage near the maximum-power voltage (which moves little with irradiance,
31.1-32.0 V over 200-1000 W/m2 for the default module at 25 degC; it falls about 0.4 %/K with
temperature, which a deployed converter would track with an MPPT).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import control

from ..core.errors import ParameterError
from ..core.validation import check_positive, check_range
from ..model.operating import ideal_duty
from . import startup_law as law

__all__ = ["StartupCharge", "ChargeLoop"]


@dataclass(frozen=True)
class StartupCharge:
    """Settings of the start-up charge mode.

    Parameters
    ----------
    v_pv_set_V : float
        PV-voltage set point during the charge [V], > 0 (near the maximum-power voltage).
    ki : float
        Integral gain of the PV-voltage trim [1/(V s)], >= 0.
    handover_V : float
        The mode ends when ``v_ref - v_out`` falls to this [V], >= 0.
    z_max : float
        Authority of the trim [-], in [0, 1].
    cap : bool
        After the hand-over, keep the law as a cap on the voltage controller's duty (the
        maximum-power cap, see :meth:`ChargeLoop.cap`).
    v_pv_fraction : float or None
        With a value, the set point follows the module: ``v_pv_fraction * V_mp(G, T)`` at the
        measured irradiance and temperature (the loop then needs the module's
        :class:`~workbench.controllers.mpp.MppMap`), and ``v_pv_set_V`` is the set point at the
        design condition only; None: the fixed ``v_pv_set_V``.
    """

    v_pv_set_V: float
    ki: float
    handover_V: float = 10.0
    z_max: float = 0.2
    cap: bool = False
    v_pv_fraction: float | None = None

    def __post_init__(self):
        check_positive("startup v_pv_set_V", self.v_pv_set_V, "V")
        check_range("startup ki", self.ki, 0.0, None, "1/(V s)")
        check_range("startup handover_V", self.handover_V, 0.0, None, "V")
        check_range("startup z_max", self.z_max, 0.0, 1.0)
        if not isinstance(self.cap, bool):
            raise ParameterError(f"startup cap must be true or false, got {self.cap!r}")
        if self.v_pv_fraction is not None:
            check_range("startup v_pv_fraction", self.v_pv_fraction, 0.0, 1.2, low_inclusive=False)

    def to_dict(self) -> dict:
        """JSON-ready dict (SI units)."""
        return asdict(self)

    @classmethod
    def coerce(cls, value) -> StartupCharge | None:
        """A :class:`StartupCharge` from itself, a dict of its fields, or None."""
        if value is None or isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = set(value) - set(cls.__dataclass_fields__)
            if unknown:
                raise ParameterError(f"startup has unknown fields {sorted(unknown)}; allowed: "
                                     f"{sorted(cls.__dataclass_fields__)}")
            return cls(**value)
        raise ParameterError(f"startup must be a StartupCharge, a dict of its fields or None, got {type(value).__name__}")

    def set_point_V(self, mpp, irradiance: float, temperature_C: float) -> float:
        """The PV-voltage set point [V] at the measured irradiance [W/m2] and temperature [degC]
        (``mpp``: the module's :class:`~workbench.controllers.mpp.MppMap`, read only when it follows
        ``V_mp``)."""
        if self.v_pv_fraction is None:
            return self.v_pv_set_V
        return self.v_pv_fraction * mpp(irradiance, temperature_C)

    def feedforward(self, v_out: float, v_set: float | None = None) -> float:
        """Feedforward duty ``ideal_duty(v_out / v_pv_set)`` [-] (unclipped); ``v_set`` [V] overrides
        the fixed set point."""
        return ideal_duty(max(float(v_out), 0.0) / (self.v_pv_set_V if v_set is None else v_set))

    def feedforward_slope(self, v_out: float, v_set: float | None = None) -> float:
        """``d d_ff / d v_out`` [1/V]: ``1 / (v_pv_set dM/dd)``, ``dM/dd = (3 + d) / (1 - d)^3``."""
        v_set = self.v_pv_set_V if v_set is None else v_set
        d = self.feedforward(v_out, v_set)
        if d <= 0.0:
            return 0.0
        return (1.0 - d) ** 3 / ((3.0 + d) * v_set)

    def loop_transfer_functions(self, dt: float, v_out: float, v_set: float | None = None):
        """``(C_e, C_pv)`` of the mode linearised at ``v_out`` [V] (set point ``v_set`` [V], default the
        fixed one), sample time ``dt`` [s].

        ``delta d = C_pv delta v_pv - slope delta v_out``, so ``C_e = -slope`` (the feedforward is a
        positive feedback of ``v_out``) and ``C_pv = ki dt z / (z - 1)``.
        """
        z = control.tf([1.0, 0.0], [1.0], dt)
        c_e = control.tf([-self.feedforward_slope(v_out, v_set)], [1.0], dt)
        c_pv = (self.ki * dt * z / (z - 1)) if self.ki > 0 else control.tf([0.0], [1.0], dt)
        return c_e, c_pv


class ChargeLoop:
    """The stateful start-up charge mode (see the module docstring).

    The law is :mod:`workbench.controllers.startup_law` (compiled); this class holds its parameter
    and state vectors.

    Parameters
    ----------
    spec : StartupCharge
    d_min, d_max : float
        Duty limits [-].
    mpp : MppMap, optional
        The module's ``V_mp(G, T)``, needed when the set point follows it.
    """

    def __init__(self, spec: StartupCharge, d_min: float, d_max: float, mpp=None):
        self.spec = StartupCharge.coerce(spec)
        if self.spec is None:
            raise ParameterError("ChargeLoop needs a StartupCharge")
        if self.spec.v_pv_fraction is not None and mpp is None:
            raise ParameterError("a start-up set point that follows V_mp(G, T) needs the module's MppMap (mpp=)")
        self.mpp = mpp
        self.d_min, self.d_max = float(d_min), float(d_max)
        self.params = law.pack(self.spec, self.d_min, self.d_max)
        self.state = law.new_state()

    @property
    def active(self) -> bool:
        """Whether the mode is (still) in control."""
        return bool(self.state[law.C_ACTIVE])

    def reset(self, t_s: float) -> None:
        """Start a run at ``t_s`` [s]: the mode active, the trim at 0."""
        law.charge_reset(self.state, float(t_s))

    def hold(self, t_s: float) -> None:
        """Note a step in which another part (an interlock) set the duty [s]."""
        self.state[law.C_T] = float(t_s)

    @property
    def trim(self) -> float:
        """Present trim ``z`` [-]."""
        return float(self.state[law.C_Z])

    def set_point(self, irradiance: float = math.nan, temperature_C: float = math.nan) -> float:
        """The PV-voltage set point [V] at the measured irradiance [W/m2] and temperature [degC]."""
        return self.spec.set_point_V(self.mpp, irradiance, temperature_C)

    def step(self, t_s: float, v_ref: float, v_out: float, v_pv: float, irradiance: float = math.nan,
             temperature_C: float = math.nan) -> float | None:
        """Duty of the mode [-], or None once it has handed over (for good, until :meth:`reset`)."""
        if not self.active:
            return None
        d = law.charge_step(self.params, self.state, float(t_s), float(v_ref), float(v_out), float(v_pv),
                            self.set_point(irradiance, temperature_C))
        return None if math.isnan(d) else d

    def cap(self, t_s: float, v_out: float, v_pv: float, binding: bool, irradiance: float = math.nan,
            temperature_C: float = math.nan) -> float:
        """The maximum-power cap after the hand-over [-]: the same law, ``d_ff(v_out) + z``, as an
        upper limit of the voltage controller's duty.  The trim integrates only while the cap was
        the binding limit of the previous output (``binding``), so it does not wind up while the
        PV voltage is right of the set point; frozen, it leaves the cap at the duty that puts the
        PV voltage at or right of the set point (the real gain is below the ideal one).
        """
        return law.charge_cap(self.params, self.state, float(t_s), float(v_out), float(v_pv), bool(binding),
                              self.set_point(irradiance, temperature_C))
