"""Discrete PID duty controller with a PV-voltage guard: the workbench's PID, used everywhere.

The controller implements :class:`workbench.sim.interface.Controller`.  Every ``N`` switching
periods (its sample time ``dt = N / f_sw``) it computes, in parallel form with the error
``e = v_ref - v_out`` [V]::

    P[k] = kp (b v_ref[k] - v_out[k])                             proportional, set-point weight b
    I[k] = I[k-1] + ki dt e[k] + (dt / Tt) (u_applied[k-1] - u[k-1])     backward Euler + tracking
    D[k] = (Tf D[k-1] - kd (v_out[k] - v_out[k-1])) / (Tf + dt)   filtered derivative on v_out
    u[k] = P[k] + I[k] + D[k]

so that its feedback part is ``C(z) = kp + ki dt z/(z-1) + kd (z-1)/((Tf+dt) z - Tf)`` (what
:mod:`workbench.tuning.margins` analyses; the set-point weight ``b`` and the reference slew limits only
shape the reference response).  Anti-windup is clamping (the integrator runs up to the output
limit and no further) or back-calculation (the tracking term above, tracking time ``Tt``; Astrom &
Hagglund, *Advanced PID Control*, 2006, sec. 3.5).

A duty limit alone does not stop windup when the reference is *power-limited*: the integrator then
drives the duty past the module's maximum-power duty, the PV voltage collapses towards zero and
the output with it, and the loop stays latched there even when the irradiance returns.  The
optional PV-voltage guard (:class:`PVGuard`) is an override loop whose output caps the duty,
``u_applied = clip(min(u, cap), d_min, d_max)``: in control it is a PI on ``v_pv - v_pv_min``
(duty -> v_pv is monotone on both sides of the maximum power point, so this loop is stable where
the voltage loop is not), out of control it tracks the applied duty plus a headroom that closes as
``v_pv`` approaches the floor.  The voltage loop's clamping uses the cap as its limit, so neither
loop winds up and the hand-over is bumpless.  The guard is *in control* when its cap is below the
voltage loop's demand before that clamping and before the power-limit reference clamp of
``lead_V``, ``P + I + D`` plus ``(kp b + ki dt)`` times what that reference clamp took off.  (Not
the duty after the clamping: that duty sits on the previous cap itself, so a comparison with it is
decided by rounding, and the reference clamp it switches drops the demand below the cap the next
period; the flag then alternates from period to period, and a run on float32-rounded measurements,
as a float export sees them, departs from the double one by about 0.03 of duty.  The SIL figures:
``reports/sil/``; the measurements behind the rule: CHANGELOG.md.)

The start is bumpless: :meth:`DiscretePID.reset` sets the integrators so that the first output
equals the ``duty0`` the simulator applied before.  While the output runs ahead of a rising
rate-limited reference on its own (a discharged converter charges ``Co`` through its diodes and the
inductors' resonance to above ``v_pv`` at zero duty), the ramp follows the output and the loop
restarts from it the same way, its integrator set so that its output is the applied duty: the
set-point weight's ``kp (b - 1) v_out`` would otherwise hold the duty at ``d_min`` until the
integrator had made it up (14 ms of a start-up of a 4 mH / 330 uF converter).  For the same
reason, after a sample at ``d_min`` with the reference above the output, the integrator starts
from the limit (``I >= d_min - P``) instead of keeping the deficit the output's own rise took from
the proportional term (a start-up at low irradiance, where the output rises slower than the
ramp but faster than ``b`` times it).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import control

from ..core.errors import ModelFileError, ParameterError
from ..core.paths import designs_dir
from ..core.validation import check_duty, check_positive, check_range, check_real
from ..sim.interface import CompiledLaw, law_replaced, per_irradiance
from .pid_law import S_DIS, S_GACT, S_R, S_U, S_UA, S_UG, new_state, pack, pid_reset, pid_step, run_loop

__all__ = ["PIDGains", "PVGuard", "DiscretePID", "designed_pid", "baseline_pid", "gains_file", "guard_mpp",
           "pid_feedback_tf", "ANTI_WINDUP", "DISCHARGE_STALL_S"]

ANTI_WINDUP = ("back-calculation", "clamping")

#: The discharge mode ends when the output has not fallen to a new low for this long [s].
DISCHARGE_STALL_S = 5e-3


@dataclass(frozen=True)
class PIDGains:
    """Gains of the discrete PID.

    Parameters
    ----------
    kp : float
        Proportional gain [1/V], >= 0.
    ki : float
        Integral gain [1/(V s)], >= 0.
    kd : float
        Derivative gain [s/V], >= 0.
    tf_s : float
        Derivative filter time constant [s], > 0.
    b : float
        Set-point weight of the proportional term [-], in [0, 1].
    tt_s : float or None
        Tracking time constant of the back-calculation [s]; None: ``sqrt(Ti Td)`` for a PID and
        ``Ti`` for a PI (``Ti = kp/ki``, ``Td = kd/kp``), at least one sample.
    anti_windup : str
        ``"back-calculation"`` or ``"clamping"``.
    slew_V_per_s : float or None
        Rate limit of a falling reference [V/s] (a 2-DOF element like ``b``: it shapes the
        reference response only); None: steps pass unchanged.  The output can only fall as fast as
        the load discharges ``Co`` (``v / (R Co)``, about 1.7 kV/s at 200 V and 445 ohm); a
        reference falling faster drives the duty to zero, the inductor currents to zero, and the
        output undershoots when they have to be rebuilt.  The limited reference starts at the
        measured output and catches up with the output whenever the output is ahead of it.
    slew_up_V_per_s : float or None
        Rate limit of a rising reference [V/s]; None: the same as ``slew_V_per_s``.
    lead_V : float or None
        Largest distance [V] a falling rate-limited reference may run below the output (a reference
        governor): Co discharges only through the load, ``v / (R Co)``, 0.65-1.7 kV/s over the
        envelope, so a faster ramp leaves the output behind, winds the integrator down and
        undershoots at the end; with ``lead_V`` the ramp waits for the output.  A rising reference
        is limited the same way only while the PV guard holds the duty (the power limit): the loop
        then sees a reference ``lead_V`` above the output instead of one it cannot reach, so a
        later step of the reference down to a reachable value is no jump of the proportional term
        (which collapsed the duty and undershot by 15 %).  Otherwise a rising reference is not
        limited: the output rises by the loop's own action, which a reference kept close to it
        would slow down.  None: no limit.
    periods_per_sample : int
        Switching periods per control sample ``N`` (>= 1).
    discharge_V : float or None
        Threshold [V] of the discharge mode of a large downward step (a 2-DOF element: it shapes
        the reference response only, the loop of :func:`pid_feedback_tf` is unchanged).  When the
        output is more than ``discharge_V`` above the reference, the duty is the conversion-ratio
        feedforward ``ideal_duty(v_ref / v_pv) + delta`` (``delta``: the applied duty's offset from
        the ideal duty at the output when the mode begins, the converter's losses there), the
        integrator tracks it, and the rate limit and ``lead_V`` do not apply.  Below that duty no
        energy flows while the output is above the reference, so ``Co`` discharges through the
        load at the physical rate ``v / (R Co)``; as the output reaches the reference the
        converter takes up the load at about the right duty instead of rebuilding its inductor
        currents from zero duty.  The mode ends when the output is within ``lead_V`` (or 1 %)
        of the reference, or when it has not fallen to a new low for ``DISCHARGE_STALL_S`` (the
        entry's offset overstated the losses at the new reference and the output stopped above
        it; still ``discharge_V`` above, the mode starts again and measures the offset anew); the
        loop takes over bumplessly from the feedforward duty.  None: off.
    """

    kp: float
    ki: float
    kd: float = 0.0
    tf_s: float = 1e-4
    b: float = 1.0
    tt_s: float | None = None
    anti_windup: str = "back-calculation"
    slew_V_per_s: float | None = None
    slew_up_V_per_s: float | None = None
    periods_per_sample: int = 1
    lead_V: float | None = None
    discharge_V: float | None = None

    def __post_init__(self):
        check_range("kp", self.kp, 0.0, None, "1/V")
        check_range("ki", self.ki, 0.0, None, "1/(V s)")
        check_range("kd", self.kd, 0.0, None, "s/V")
        check_positive("tf_s", self.tf_s, "s")
        check_range("b", self.b, 0.0, 1.0)
        if self.tt_s is not None:
            check_positive("tt_s", self.tt_s, "s")
        if self.slew_V_per_s is not None:
            check_positive("slew_V_per_s", self.slew_V_per_s, "V/s")
        if self.slew_up_V_per_s is not None:
            check_positive("slew_up_V_per_s", self.slew_up_V_per_s, "V/s")
        if self.lead_V is not None:
            check_positive("lead_V", self.lead_V, "V")
        if self.discharge_V is not None:
            check_positive("discharge_V", self.discharge_V, "V")
        if self.anti_windup not in ANTI_WINDUP:
            raise ParameterError(f"anti_windup = {self.anti_windup!r} is unknown; allowed: {', '.join(ANTI_WINDUP)}")
        n = self.periods_per_sample
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ParameterError(f"periods_per_sample must be an integer >= 1, got {n!r}")

    def tracking_time(self, dt: float) -> float:
        """The back-calculation tracking time [s] used at sample time ``dt`` [s]."""
        if self.tt_s is not None:
            return max(self.tt_s, dt)
        if self.ki <= 0.0:
            return math.inf
        ti = self.kp / self.ki
        tt = math.sqrt(ti * self.kd / self.kp) if (self.kd > 0.0 and self.kp > 0.0) else ti
        return max(tt, dt)

    def to_dict(self) -> dict:
        """JSON-ready dict (SI units)."""
        return asdict(self)


@dataclass(frozen=True)
class PVGuard:
    """PV-voltage override loop: caps the duty so that ``v_pv`` stays above ``v_pv_min_V``.

    In control (its cap is the smaller output) the guard is a PI on ``e_g = v_pv - v_pv_min``:
    ``cap = kp e_g + I_g``, ``I_g += ki dt e_g``.  Out of control its integrator tracks the applied
    duty plus a headroom, ``cap -> u_applied + headroom_per_V * max(e_g, 0)``, down with the time
    constant ``tt_s`` and up at once (the cap never lags below that target while out of control):
    the cap then stays out of the voltage loop's way while ``v_pv`` is well above the floor and
    meets the applied duty as ``v_pv`` approaches it, whatever the guard's (slow,
    resonance-limited) integral gain.  (A cap lagging upwards too would meet a duty that rises faster
    than ``headroom / tt_s``, as after the passive part of a discharged start-up, while ``v_pv`` is
    still volts above the floor: the guard would take over and hold the start-up.)  In control, the
    cap is released by the same tracking, weighted from 0 at half the band above the floor to 1 at
    the band: within half the band the guard is its PI alone, beyond it the module has the margin
    and the cap follows the applied duty plus the headroom up within a few ``tt_s`` (its PI alone
    raises it by ``ki e_g`` only, 2.6 per second at 8 V above the floor: after a PV dip at the end
    of a discharged start-up's passive phase it holds the module near open circuit for tens of
    milliseconds).  The cases that set both rules are in CHANGELOG.md.

    The floor is either fixed, ``v_pv_min_V``, or follows the module's maximum-power voltage at
    the measured irradiance and temperature, ``v_pv_fraction * V_mp(G, T)`` (with
    ``v_pv_fraction`` set; the PID then needs the module's :class:`~workbench.controllers.mpp.MppMap`):
    a floor fixed at 25 degC lies far right of the maximum-power point of a hot module (it
    starves the converter) and left of it for a cold one.

    Parameters
    ----------
    v_pv_min_V : float
        PV-voltage floor [V], > 0 (a little below the module's maximum-power voltage); with
        ``v_pv_fraction`` the floor at the design condition (informative).
    kp : float
        Proportional gain [1/V], >= 0.
    ki : float
        Integral gain [1/(V s)], > 0.
    headroom : float
        Largest cap above the applied duty while out of control [-], in [0, 1].
    band_V : float
        PV-voltage band above the floor over which the headroom closes [V], > 0.
    tt_s : float
        Tracking time constant while out of control [s], > 0.
    v_pv_fraction : float or None
        Floor as a fraction of ``V_mp(G, T)`` [-], in (0, 1.2]; None: the fixed ``v_pv_min_V``.
    """

    v_pv_min_V: float
    kp: float
    ki: float
    headroom: float = 0.3
    band_V: float = 3.0
    tt_s: float = 1e-3
    v_pv_fraction: float | None = None

    def __post_init__(self):
        check_positive("v_pv_min_V", self.v_pv_min_V, "V")
        check_range("guard kp", self.kp, 0.0, None, "1/V")
        check_positive("guard ki", self.ki, "1/(V s)")
        check_range("guard headroom", self.headroom, 0.0, 1.0)
        check_positive("guard band_V", self.band_V, "V")
        check_positive("guard tt_s", self.tt_s, "s")
        if self.v_pv_fraction is not None:
            check_range("guard v_pv_fraction", self.v_pv_fraction, 0.0, 1.2, low_inclusive=False)

    def to_dict(self) -> dict:
        """JSON-ready dict (SI units)."""
        return asdict(self)


def pid_feedback_tf(gains: PIDGains, dt: float) -> control.TransferFunction:
    """Feedback part ``C(z)`` of the discrete PID, from ``e`` [V] to the duty [-], sample ``dt`` [s]."""
    z = control.tf([1.0, 0.0], [1.0], dt)
    c = gains.kp + gains.ki * dt * z / (z - 1)
    if gains.kd > 0.0:
        c = c + gains.kd * (z - 1) / ((gains.tf_s + dt) * z - gains.tf_s)
    return c


class DiscretePID:
    """The discrete PID of the module docstring (implements the controller interface).

    Parameters
    ----------
    gains : PIDGains
    f_sw_hz : float
        Switching frequency [Hz]; the sample time is ``gains.periods_per_sample / f_sw_hz``.
    d_min, d_max : float
        Duty limits [-] (use the converter's).
    guard : PVGuard or None
        PV-voltage override loop; None disables it.
    duty0 : float
        Duty the simulator applies before the first output [-] (``initial_duty``).
    mpp : MppMap, optional
        The module's ``V_mp(G, T)``, needed by a guard whose floor follows it.

    Examples
    --------
    >>> c = DiscretePID(PIDGains(kp=5e-4, ki=0.1), f_sw_hz=30e3, d_min=0.0, d_max=0.8)
    >>> c.dt
    3.3333333333333335e-05
    """

    def __init__(self, gains: PIDGains, *, f_sw_hz: float, d_min: float = 0.0, d_max: float = 0.8,
                 guard: PVGuard | None = None, duty0: float = 0.0, mpp=None):
        if not isinstance(gains, PIDGains):
            raise ParameterError(f"gains must be a PIDGains, got {type(gains).__name__}")
        if guard is not None and not isinstance(guard, PVGuard):
            raise ParameterError(f"guard must be a PVGuard or None, got {type(guard).__name__}")
        self.gains = gains
        self.guard = guard
        if guard is not None and guard.v_pv_fraction is not None and mpp is None:
            raise ParameterError("a PV guard whose floor follows V_mp(G, T) needs the module's MppMap (mpp=)")
        self.mpp = mpp
        self.f_sw_hz = check_positive("f_sw_hz", f_sw_hz, "Hz")
        self.d_min = check_duty("d_min", d_min)
        self.d_max = check_range("d_max", d_max, self.d_min, 1.0, high_inclusive=False)
        self.initial_duty = check_range("duty0", duty0, self.d_min, self.d_max)
        self.dt = gains.periods_per_sample / self.f_sw_hz
        self._tt = gains.tracking_time(self.dt)
        self._tt_g = max(guard.tt_s, self.dt) if guard is not None else math.inf
        self._stall_n = max(1, round(DISCHARGE_STALL_S / self.dt))
        self._p = pack(gains, guard, dt=self.dt, tt=self._tt, tt_g=self._tt_g, stall_n=self._stall_n,
                       d_min=self.d_min, d_max=self.d_max, duty0=self.initial_duty)
        self._s = new_state()

    # -- linear view -------------------------------------------------------------------------
    def loop_transfer_functions(self):
        """``(C_e, None)``: the feedback law in the linear range (guard inactive), for margins."""
        return pid_feedback_tf(self.gains, self.dt), None

    def guard_transfer_functions(self):
        """``(0, C_pv)``: the guard's law from ``v_pv`` when it is in control, for margins."""
        if self.guard is None:
            raise ParameterError("this PID has no PV-voltage guard")
        z = control.tf([1.0, 0.0], [1.0], self.dt)
        c_pv = self.guard.kp + self.guard.ki * self.dt * z / (z - 1)
        return control.tf([0.0], [1.0], self.dt), c_pv

    # -- controller interface ----------------------------------------------------------------
    def reset(self, measurement, duty0: float) -> None:
        """Start a run at ``measurement`` with ``duty0`` applied (bumpless start)."""
        d0 = check_real("duty0", duty0)
        y, r = self._read(measurement)
        v_pv, floor = self._pv(measurement)
        pid_reset(self._p, self._s, float(measurement.t_s), y, r, v_pv, floor, d0)

    def step(self, measurement) -> float:
        """Duty for the next period [-] (held between samples when ``N > 1``)."""
        y, r = self._read(measurement)
        v_pv, floor = self._pv(measurement)
        return pid_step(self._p, self._s, float(measurement.t_s), y, r, v_pv, floor)

    def _pv(self, measurement) -> tuple[float, float]:
        """PV voltage and the guard's floor [V] (0 without a guard: the law does not read them)."""
        if self.guard is None:
            return float(measurement.v_pv_V), 0.0
        return check_real("v_pv_V", measurement.v_pv_V, "V"), self.floor_V(measurement)

    def floor_V(self, measurement) -> float:
        """The guard's PV-voltage floor at ``measurement`` [V]."""
        return self._floor(measurement.irradiance_W_m2, getattr(measurement, "temperature_C", math.nan))

    def _floor(self, irradiance: float, temperature_C: float) -> float:
        gd = self.guard
        if gd.v_pv_fraction is None:
            return gd.v_pv_min_V
        return gd.v_pv_fraction * self.mpp(irradiance, temperature_C)

    def compiled_law(self, irradiance, temperature_C: float) -> CompiledLaw | None:
        """The law for the compiled closed loop (:mod:`workbench.sim.closed_loop`).

        Parameters
        ----------
        irradiance : array
            Irradiance of each period of the run [W/m2] (the guard's floor follows it).
        temperature_C : float
            The run's cell temperature [degC].

        Returns
        -------
        CompiledLaw or None
            None when ``step`` or ``reset`` was replaced (a subclass or an instance attribute):
            then the simulator calls them from Python.
        """
        if law_replaced(self, DiscretePID, ("step", "reset", "_floor")):
            return None
        t = float(temperature_C)
        floor = per_irradiance(irradiance, lambda g: (0.0 if self.guard is None else self._floor(g, t),))
        return CompiledLaw(run_loop, self._p, self._s, floor)

    # -- the law's state, read-only (for tests) -------------------------------------------------
    _r = property(lambda self: float(self._s[S_R]))
    _u = property(lambda self: float(self._s[S_U]))
    _u_applied = property(lambda self: float(self._s[S_UA]))
    _ug = property(lambda self: float(self._s[S_UG]))
    _guard_active = property(lambda self: bool(self._s[S_GACT]))
    _discharging = property(lambda self: bool(self._s[S_DIS]))

    @staticmethod
    def _read(measurement) -> tuple[float, float]:
        y, r = measurement.v_out_V, measurement.v_ref_V
        if not (math.isfinite(y) and math.isfinite(r)):
            raise ParameterError(f"the PID needs a finite reference and output voltage at t = "
                                 f"{measurement.t_s:g} s (v_ref = {r}, v_out = {y})")
        return float(y), float(r)

    def __repr__(self) -> str:
        g = self.gains
        return (f"DiscretePID(kp={g.kp:.4g}, ki={g.ki:.4g}, kd={g.kd:.4g}, tf_s={g.tf_s:.3g}, "
                f"b={g.b:g}, N={g.periods_per_sample}, guard={'on' if self.guard else 'off'})")


# ---------------------------------------------------------------------------------------------
# factories (registry entries "pid" and "baseline-pid")


def gains_file() -> Path:
    """Default gains file, ``workbench/data/designs/pid_gains.json`` (written by ``workbench/pipeline/steps/pid.py``)."""
    return designs_dir() / "pid_gains.json"


def _load_entry(path, key: str) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as err:
        raise ModelFileError(f"{path}: gains file not found; run workbench/pipeline/steps/pid.py") from err
    except json.JSONDecodeError as err:
        raise ModelFileError(f"{path}: not valid JSON ({err})") from err
    if key not in data or "gains" not in data[key]:
        raise ModelFileError(f"{path}: no '{key}' gains; keys: {', '.join(sorted(data))}")
    return data[key]


def guard_mpp(plant, guard: PVGuard | None):
    """The module's ``V_mp(G, T)`` table a guard whose floor follows it needs (None otherwise)."""
    if guard is None or guard.v_pv_fraction is None:
        return None
    from .mpp import mpp_map

    return mpp_map(plant.pv, plant.load.temperature_C)


def _from_entry(plant, entry: dict, path, *, guard: bool, duty0, **overrides) -> DiscretePID:
    try:
        g = dict(entry["gains"])
        g.update(overrides)
        gains = PIDGains(**g)
        pv_guard = PVGuard(**entry["pv_guard"]) if (guard and entry.get("pv_guard")) else None
    except TypeError as err:
        raise ModelFileError(f"{path}: bad gains entry ({err})") from err
    c = plant.converter
    d0 = c.d_min if duty0 is None else duty0
    return DiscretePID(gains, f_sw_hz=c.f_sw, d_min=c.d_min, d_max=c.d_max, guard=pv_guard, duty0=d0,
                       mpp=guard_mpp(plant, pv_guard))


def designed_pid(plant, *, path=None, guard: bool = True, duty0: float | None = None, **overrides) -> DiscretePID:
    """The optimised PID of ``workbench/data/designs/pid_gains.json`` (key ``"pid"``) for ``plant``.

    Parameters
    ----------
    plant : Plant
        Gives ``f_sw`` and the duty limits.
    path : path-like, optional
        Gains file; default :func:`gains_file`.
    guard : bool, optional
        Use the PV-voltage guard stored with the gains (default True).
    duty0 : float, optional
        Initial duty [-]; default ``d_min``.
    **overrides
        Replace :class:`PIDGains` fields (for example ``anti_windup="clamping"``).
    """
    path = gains_file() if path is None else path
    return _from_entry(plant, _load_entry(path, "pid"), path, guard=guard, duty0=duty0, **overrides)


def baseline_pid(plant, *, path=None, guard: bool = False, duty0: float | None = None, **overrides) -> DiscretePID:
    """The classical-rule baseline (key ``"baseline-pid"``), tuned at the nominal point only.

    Same parameters as :func:`designed_pid`; the guard is off by default (a plain PID).
    """
    path = gains_file() if path is None else path
    return _from_entry(plant, _load_entry(path, "baseline-pid"), path, guard=guard, duty0=duty0, **overrides)
