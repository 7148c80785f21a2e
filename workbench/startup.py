"""Start-up charge at the module's maximum power, then hand-over; the same law as a maximum-power cap.

A start from discharged capacitors is power-limited: charging ``Co`` to the reference takes the
energy ``Co v_ref^2 / 2`` plus what the load draws meanwhile, and the module can give no more than
its maximum power.  The fastest start-up holds the PV voltage at the maximum-power voltage for as
long as the output is well below the reference.  A voltage-loop controller does not do that by
itself: the static networks let the module drift to 34-36 V (a third of its power lost at
700 W/m2) and ring at the 220 Hz input resonance; the PID charges at what its gains give.

:class:`ChargeLoop` is the classical remedy, a start-up mode in front of the voltage controller:

* **feedforward of the conversion ratio**: ``d_ff = ideal_duty(v_out / v_pv_set)``, the duty whose
  ideal gain ``(1 + d) / (1 - d)^2`` (:func:`workbench.operating.ideal_gain`) maps the set point
  ``v_pv_set`` to the measured output.  As ``v_out`` rises the duty follows, so the PV voltage
  stays near the set point whatever the irradiance;
* **integral trim on the PV voltage**: ``z <- clip(z + ki (v_pv - v_pv_set) dt, -z_max, z_max)``
  for the losses and the charging currents the ideal gain ignores.  There is no proportional
  term: ``dd/dv_pv`` feedback excites the input resonance (tried: kp = 0.005 1/V with ki = 2
  grows a 200 Hz oscillation of +-5 V during the charge), and the integral gain is chosen by the
  margins of this loop (:func:`charge_margin_table`);
* **hand-over**: when ``v_ref - v_out <= handover_V`` the mode ends for good (until the next
  reset) and the voltage controller takes over.  A reference that stays out of reach (a
  power-limited start) keeps the mode in control, which is then a maximum-power operating point.

``duty = clip(d_ff + z, d_min, d_max)``.  With ``cap`` set, the same law stays on after the
hand-over as an upper limit of the voltage controller's duty (:meth:`ChargeLoop.cap`, the
*maximum-power cap*): the duty that puts the module at the set point is the most the controller
may ask for, so a reference out of reach (or an integrator winding up against it) cannot pull the
PV voltage past the maximum-power point and collapse it.  The trim then integrates only while
the cap binds.  Its loop where it binds is the one :func:`charge_margin_table` analyses.

The mode knows neither the irradiance nor the load: the
set point is a fixed voltage near the maximum-power voltage (which moves little with irradiance,
31.1-32.0 V over 200-1000 W/m2 for the default module at 25 degC; it falls about 0.4 %/K with
temperature, which a deployed converter would track with an MPPT).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import control
import numpy as np

from .errors import ParameterError
from .linear import linearise_at
from .margin_table import EnvelopePoint, MarginTable, margin_table
from .operating import OperatingPoint, ideal_duty, max_output, steady_state_at_pv_voltage
from .plant import Plant
from .validation import check_positive, check_range

__all__ = ["StartupCharge", "ChargeLoop", "charge_equilibrium", "charge_margin_table"]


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
    """

    v_pv_set_V: float
    ki: float
    handover_V: float = 10.0
    z_max: float = 0.2
    cap: bool = False

    def __post_init__(self):
        check_positive("startup v_pv_set_V", self.v_pv_set_V, "V")
        check_range("startup ki", self.ki, 0.0, None, "1/(V s)")
        check_range("startup handover_V", self.handover_V, 0.0, None, "V")
        check_range("startup z_max", self.z_max, 0.0, 1.0)
        if not isinstance(self.cap, bool):
            raise ParameterError(f"startup cap must be true or false, got {self.cap!r}")

    def to_dict(self) -> dict:
        """JSON-ready dict (SI units)."""
        return asdict(self)

    @classmethod
    def coerce(cls, value) -> "StartupCharge | None":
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

    def feedforward(self, v_out: float) -> float:
        """Feedforward duty ``ideal_duty(v_out / v_pv_set)`` [-] (unclipped)."""
        return ideal_duty(max(float(v_out), 0.0) / self.v_pv_set_V)

    def feedforward_slope(self, v_out: float) -> float:
        """``d d_ff / d v_out`` [1/V]: ``1 / (v_pv_set dM/dd)``, ``dM/dd = (3 + d) / (1 - d)^3``."""
        d = self.feedforward(v_out)
        if d <= 0.0:
            return 0.0
        return (1.0 - d) ** 3 / ((3.0 + d) * self.v_pv_set_V)

    def loop_transfer_functions(self, dt: float, v_out: float):
        """``(C_e, C_pv)`` of the mode linearised at ``v_out`` [V], sample time ``dt`` [s].

        ``delta d = C_pv delta v_pv - slope delta v_out``, so ``C_e = -slope`` (the feedforward is a
        positive feedback of ``v_out``) and ``C_pv = ki dt z / (z - 1)``.
        """
        z = control.tf([1.0, 0.0], [1.0], dt)
        c_e = control.tf([-self.feedforward_slope(v_out)], [1.0], dt)
        c_pv = (self.ki * dt * z / (z - 1)) if self.ki > 0 else control.tf([0.0], [1.0], dt)
        return c_e, c_pv


class ChargeLoop:
    """The stateful start-up charge mode (see the module docstring).

    Parameters
    ----------
    spec : StartupCharge
    d_min, d_max : float
        Duty limits [-].
    """

    def __init__(self, spec: StartupCharge, d_min: float, d_max: float):
        self.spec = StartupCharge.coerce(spec)
        if self.spec is None:
            raise ParameterError("ChargeLoop needs a StartupCharge")
        self.d_min, self.d_max = float(d_min), float(d_max)
        self.active = True
        self._z = 0.0
        self._t = None

    def reset(self, t_s: float) -> None:
        """Start a run at ``t_s`` [s]: the mode active, the trim at 0."""
        self.active = True
        self._z = 0.0
        self._t = float(t_s)

    def hold(self, t_s: float) -> None:
        """Note a step in which another part (an interlock) set the duty [s]."""
        self._t = float(t_s)

    def _tick(self, t_s: float) -> float:
        """Time since the previous call [s] (0 on the first), and note this one."""
        dt = 0.0 if self._t is None else max(t_s - self._t, 0.0)
        self._t = float(t_s)
        return dt

    def _trimmed(self, e: float, dt: float) -> float:
        """The trim after ``dt`` [s] of PV-voltage error ``e`` [V], within its authority."""
        s = self.spec
        return min(max(self._z + s.ki * e * dt, -s.z_max), s.z_max)

    @property
    def trim(self) -> float:
        """Present trim ``z`` [-]."""
        return self._z

    def step(self, t_s: float, v_ref: float, v_out: float, v_pv: float) -> float | None:
        """Duty of the mode [-], or None once it has handed over (for good, until :meth:`reset`)."""
        if not self.active:
            return None
        s = self.spec
        if v_ref - v_out <= s.handover_V:
            self.active = False
            return None
        dt = self._tick(t_s)
        e = v_pv - s.v_pv_set_V
        ff = s.feedforward(v_out)
        z = self._trimmed(e, dt)
        d = ff + z
        if not ((d > self.d_max and e > 0.0) or (d < self.d_min and e < 0.0)):
            self._z = z
        return min(max(ff + self._z, self.d_min), self.d_max)

    def cap(self, t_s: float, v_out: float, v_pv: float, binding: bool) -> float:
        """The maximum-power cap after the hand-over [-]: the same law, ``d_ff(v_out) + z``, as an
        upper limit of the voltage controller's duty.  The trim integrates only while the cap was
        the binding limit of the previous output (``binding``), so it does not wind up while the
        PV voltage is right of the set point; frozen, it leaves the cap at the duty that puts the
        PV voltage at or right of the set point (the real gain is below the ideal one).
        """
        dt = self._tick(t_s)
        if binding:
            self._z = self._trimmed(v_pv - self.spec.v_pv_set_V, dt)
        return self.spec.feedforward(v_out) + self._z


def charge_equilibrium(plant: Plant, spec: StartupCharge, irradiance: float, R_load: float,
                       temperature_C: float | None = None) -> OperatingPoint | None:
    """Averaged steady state the mode settles in when the reference stays out of reach: the PV
    voltage at the set point (the trim's integral action); None if that needs more than the
    converter's duty or output rating."""
    T = plant.load.temperature_C if temperature_C is None else float(temperature_C)
    x, d, v_out, i_pv = steady_state_at_pv_voltage(plant, spec.v_pv_set_V, irradiance, T, R_load)
    if not (plant.converter.d_min <= d <= plant.converter.d_max) or v_out > plant.converter.v_out_max:
        return None
    mx = max_output(plant, irradiance, T, R_load)
    v = spec.v_pv_set_V
    return OperatingPoint(
        irradiance_W_m2=float(irradiance), temperature_C=T, R_load=float(R_load), v_ref_V=float(v_out),
        feasible=False, reason="power_limit", duty=float(d), x=np.asarray(x), v_out_V=float(v_out),
        v_pv_V=float(v), i_pv_A=float(i_pv), p_pv_W=float(v * i_pv), p_out_W=float(v_out ** 2 / R_load),
        v_out_max_V=float(mx.v_out_V), duty_at_v_out_max=float(mx.duty), v_pv_at_v_out_max_V=float(mx.v_pv_V))


def charge_margin_table(plant: Plant, spec: StartupCharge, irradiances=None, load_factors=None
                        ) -> tuple[MarginTable, list[str]]:
    """Margins of the charge mode at its equilibria (:func:`charge_equilibrium`) over the
    envelope's irradiances and loads, loop broken at the duty input, the mode run once per period.

    Returns
    -------
    table : MarginTable
    skipped : list of str
        Points with no equilibrium inside the converter's duty and output ratings.
    """
    env = plant.load
    G = np.linspace(env.irradiance_min, env.irradiance_max, 5) if irradiances is None else irradiances
    F = sorted({env.load_factor_min, 1.0, env.load_factor_max}) if load_factors is None else load_factors
    f_sw = plant.converter.f_sw
    dt = 1.0 / f_sw
    pts, chans, skipped = [], {}, []
    for g in G:
        for f in F:
            R = env.R_load * float(f)
            op = charge_equilibrium(plant, spec, float(g), R)
            if op is None:
                skipped.append(f"{float(g):g} W/m2, {float(f):g}x load")
                continue
            pt = EnvelopePoint(float(g), op.v_out_V, float(f), R, linearise_at(plant, op))
            pts.append(pt)
            chans[id(pt)] = spec.loop_transfer_functions(dt, op.v_out_V)
    if not pts:
        raise ParameterError("the start-up charge mode has no equilibrium at any point of the grid")
    return margin_table(pts, lambda pt: chans[id(pt)], f_sw_hz=f_sw), skipped
