"""The ANN as a sampled duty controller (the simulator's controller interface).

``ann`` (the paper's controller) applies the network's duty as it is.  ``ann-improved`` adds
classical parts around the same kind of network, each switchable and documented with its reason
(which ones it uses: ``designs/ann_improved.py``):

* a **start-up interlock** (``precharge_v``): ``d_min`` until the module has charged the
  capacitors through the diodes, the state the dataset's start-ups begin in;
* a **start-up charge mode** (:class:`workbench.controllers.startup.ChargeLoop`): after the interlock, while
  the output is far below the reference, the duty is the conversion-ratio feedforward that holds
  the PV voltage at its maximum-power value, with a slow integral trim; the network takes over
  ``handover_V`` below the reference.  A static network charges the output at what its
  imitation of the optimal trajectories gives; the mode charges at the module's maximum power,
  as the optimal start-ups do;
* a **hand-over ramp** (``ramp_V_per_s``): from the hand-over (or from a reset) the reference the
  network and the integrator see rises from the measured output to the reference at this rate,
  once; later changes of the reference reach the network as they are.  At the hand-over the
  converter draws the module's maximum power and its inductors and C1 carry that energy: a
  network that sees the whole remaining error keeps the duty up and overshoots (8-14 V on
  start-ups to low references with a cold module); with the ramp it sees a small error and gives
  about the steady duty of the ramp's present value;
* the **maximum-power cap** (``startup.cap``): after the hand-over the same law caps the duty,
  so neither the network nor the integrator can pull the module left of its maximum-power point
  when the reference asks for more power than it has;
* a **bounded residual integrator** ``z``: ``d = f(v_ref, v_out, v_pv) + z``,
  ``z <- clip(z + ki e dt, -z_max, z_max)``, running only for ``|e| <= e_band`` and held when the
  duty saturates in the direction of the error (clamping anti-windup, against the caps).  A
  static network settles where its duty equals the plant's steady duty; the integrator removes
  that steady-state error while the network keeps the large-signal response;
* a **residual PD** (``kp_residual``, ``kd_residual``): ``+ kp clip(e, -e_band, e_band)
  - clip(kd dv_out/dt, -z_max, z_max)``, the derivative of the measured output filtered over
  ``tf_residual_s``.  The network's own local gain is weak (about 0.0015 duty per volt, the
  PID's is 0.018): after an irradiance step up under a power-limited output the PV voltage jumps
  at the old duty and the output overshot by 10-12 V before the network and the slow integrator
  pulled the duty down; the residual PD adds loop gain (and the phase lead that keeps the
  margins) around the same equilibria;
* a **PV-voltage guard** (the override loop of :class:`workbench.controllers.pid.PVGuard`, optional): a PI on
  ``v_pv - v_pv_min`` whose output caps the duty, with back-calculation tracking of the applied
  duty.

Without them (``ki = 0``, ``guard = None``, ``startup = None``) the controller is the network alone.

A network with memory inputs (:data:`workbench.ann.network.MEMORY_INPUTS`: the duty of the previous
control update and the change of ``v_out`` and ``v_pv`` since then) is trained on the dataset's
control interval, so it must run at that interval: ``update_every`` switching periods per update,
the duty held in between (the dataset's 0.5 ms is 15 periods at 30 kHz).  The memory holds the
duty this controller returned at the previous update and the voltages measured then; after
:meth:`AnnController.reset` (and while the start-up interlock holds ``d_min``) it is the present
measurement and the present duty, the "resting" memory the dataset's first samples have.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from ..controllers.startup import ChargeLoop, StartupCharge
from ..core.errors import DatasetMismatch, ParameterError
from ..core.validation import check_range
from ..model.operating import ideal_duty
from .network import (
    DEFAULT_WEIGHTS,
    IMPROVED_WEIGHTS,
    MEMORY_SIGNALS,
    MEMORY_WEIGHTS,
    AnnWeights,
    FastAnn,
    load_weights,
)

#: The approach test of ``approach_s`` asks the output to cover this much more than the error within
#: ``approach_s`` [V]: a resting output's sampled noise and float32 rounding (one ulp of 250 V,
#: 15 uV, is 0.46 V/s of derivative at 30 kHz, 9 mV over 20 ms) stay far below it, so the test
#: does not flip on them in steady state (without it the float C export drifted 4.8e-5 of duty
#: from the Python over paper-d).
APPROACH_NOISE_V = 0.1

__all__ = ["AnnController", "trained_ann", "improved_ann", "memory_ann", "APPROACH_NOISE_V"]


class AnnController:
    """The network as a duty controller, optionally with a residual integrator and a PV guard.

    Parameters
    ----------
    weights : AnnWeights
        A network on the paper's inputs (``v_ref, v_out, v_pv, e``).
    d_min, d_max : float
        Output limits [-] (the converter's).
    ki : float
        Integral gain of the residual integrator [1/(V s)], >= 0 (0: none).
    z_max : float
        Authority of the integrator [-].
    e_band : float
        Error band in which the integrator runs [V].
    guard : workbench.controllers.pid.PVGuard or None
        PV-voltage override loop; None disables it.
    precharge_v : float or None
        Start-up interlock [V]: after :meth:`reset` the duty stays at ``d_min`` until
        ``v_pv >= precharge_v`` and ``v_out >= 0.9 v_pv`` (the converter idle at ``d_min`` passes
        the module voltage to the output), i.e. until the state is the one the training start-ups
        begin in; None disables it.
    precharge_fraction : float or None
        With a value, the interlock's threshold follows the module instead:
        ``precharge_fraction * V_mp(G, T)`` at the measured irradiance and temperature (a
        threshold fixed in volts at 25 degC can lie above a hot module's open-circuit voltage, and
        the interlock would never release); needs ``mpp``.
    update_every : int
        The network runs every this many calls (the duty held in between).
    startup : StartupCharge, dict or None
        Start-up charge mode and maximum-power cap (:class:`~workbench.controllers.startup.ChargeLoop`).
    mpp : MppMap, optional
        The module's ``V_mp(G, T)``, needed when the start-up set point follows it.
    overvoltage_V : float or None
        Conversion-ratio governor: while the output is more than this above the reference [V], the
        duty is capped at the ideal conversion-ratio duty of the reference,
        ``ideal_duty(v_ref / v_pv)`` (:func:`workbench.model.operating.ideal_duty`; the real gain
        is below the ideal one, so under that cap the output can only fall towards the
        reference); while it is more than this below, the duty is at least that duty (within the
        maximum-power cap, so a power-limited reference cannot collapse the PV voltage).  A static
        network has equilibria off its training data (a module far colder or hotter than the
        data's, a large step) where it holds the output tens of volts off the reference; the
        governor removes them.  None: off.
    voltage_scaling : bool
        Feed the network the measured voltages scaled by ``k = V_mp(G, T_design) / V_mp(G, T)``
        (the module's maximum-power voltage at the design temperature over that at the measured
        temperature; needs ``mpp``).  The converter's ideal gain depends on the conversion ratio
        only, so scaling every voltage by ``k`` keeps the duty the operating point needs, while
        it brings the PV voltage of a hot or cold module (25-26 V at 70 degC, 36-42 V at
        -10 degC) back to the range of the 25 degC data the network learnt.  Without it the
        network's steady duty was 0.03 off at 65-70 degC and at -10 degC: volts of steady-state
        error the bounded integrator could not remove, and start-up overshoots of 10-20 V.
    ramp_V_per_s : float or None
        Hand-over ramp rate [V/s]; None: off.
    kp_residual : float
        Residual proportional gain [1/V] on ``e = r - v_out`` (``r``: the ramped reference), the
        error clipped to ``e_band``; 0: off.
    kd_residual : float
        Residual derivative gain [s/V] on the measured output (not on the error, so reference
        steps give no kick), its contribution clipped to ``z_max``; 0: off.
    tf_residual_s : float
        Time constant of the derivative's first-order filter [s].
    approach_s : float or None
        The integrator also rests while the output approaches the reference on its own, faster
        than ``|e| / approach_s`` (``e dv_out/dt > 0`` and ``|dv_out/dt| approach_s > |e| +``
        :data:`APPROACH_NOISE_V`, the derivative filtered as the residual PD's) [s]; None: off.
        Within ``e_band`` of the reference after a large step down the load alone discharges the
        output: an integrator running there winds down while the duty has no say, the output
        undershoots and the slow integrator takes the rest of the segment to recover.
    """

    def __init__(self, weights: AnnWeights, *, d_min: float, d_max: float, ki: float = 0.0,
                 z_max: float = 0.05, e_band: float = 10.0, guard=None, precharge_v: float | None = None,
                 update_every: int = 1, startup=None, mpp=None, precharge_fraction: float | None = None,
                 overvoltage_V: float | None = None, voltage_scaling: bool = False,
                 ramp_V_per_s: float | None = None,
                 kp_residual: float = 0.0, kd_residual: float = 0.0, tf_residual_s: float = 1e-4,
                 approach_s: float | None = None):
        self.weights = weights
        self.net = FastAnn(weights)
        measured = tuple(s for s in self.net.signals if s not in MEMORY_SIGNALS)
        if measured != ("v_ref", "v_out", "v_pv"):
            raise ParameterError(f"AnnController needs a network on v_ref, v_out, v_pv (and e, and optionally "
                                 f"the memory signals {', '.join(MEMORY_SIGNALS)}); this one uses "
                                 f"{', '.join(self.net.signals)}")
        self._mem_names = self.net.memory
        if isinstance(update_every, bool) or not isinstance(update_every, int):
            raise ParameterError(f"update_every must be an integer, got {update_every!r}")
        self.update_every = int(check_range("update_every", update_every, 1, 1000))
        self.d_min = check_range("d_min", d_min, 0.0, 1.0, high_inclusive=False)
        self.d_max = check_range("d_max", d_max, self.d_min, 1.0, high_inclusive=False)
        self.ki = check_range("ki", ki, 0.0, None, "1/(V s)")
        self.z_max = check_range("z_max", z_max, 0.0, 1.0)
        self.e_band = check_range("e_band", e_band, 0.0, None, "V")
        if guard is not None:
            from ..controllers.pid import PVGuard

            if isinstance(guard, dict):
                guard = PVGuard(**guard)
            if not isinstance(guard, PVGuard):
                raise ParameterError(f"guard must be a PVGuard, a dict of its fields or None, got {type(guard).__name__}")
        self.guard = guard
        self.precharge_v = None if precharge_v is None else check_range("precharge_v", precharge_v, 0.0, None, "V")
        self.precharge_fraction = (None if precharge_fraction is None else
                                   check_range("precharge_fraction", precharge_fraction, 0.0, 1.2, low_inclusive=False))
        if self.precharge_fraction is not None and mpp is None:
            raise ParameterError("an interlock threshold that follows V_mp(G, T) needs the module's MppMap (mpp=)")
        self.mpp = mpp
        self.overvoltage_V = (None if overvoltage_V is None else
                              check_range("overvoltage_V", overvoltage_V, 0.0, None, "V", low_inclusive=False))
        if not isinstance(voltage_scaling, bool):
            raise ParameterError(f"voltage_scaling must be true or false, got {voltage_scaling!r}")
        if voltage_scaling and (mpp is None or self._mem_names):
            raise ParameterError("voltage_scaling needs the module's MppMap (mpp=) and a network without memory inputs")
        self.voltage_scaling = voltage_scaling
        self.ramp_V_per_s = (None if ramp_V_per_s is None else
                             check_range("ramp_V_per_s", ramp_V_per_s, 0.0, None, "V/s", low_inclusive=False))
        self.kp_residual = check_range("kp_residual", kp_residual, 0.0, None, "1/V")
        self.kd_residual = check_range("kd_residual", kd_residual, 0.0, None, "s/V")
        self.tf_residual_s = check_range("tf_residual_s", tf_residual_s, 0.0, None, "s", low_inclusive=False)
        self.approach_s = (None if approach_s is None else
                           check_range("approach_s", approach_s, 0.0, None, "s", low_inclusive=False))
        self._dv = 0.0
        self._vprev = 0.0
        self._r = None
        self._ramped = False
        self.startup = StartupCharge.coerce(startup)
        if self.startup is not None and self.startup.v_pv_fraction is not None and mpp is None:
            raise ParameterError("a start-up set point that follows V_mp(G, T) needs the module's MppMap (mpp=)")
        self._charge = None if self.startup is None else ChargeLoop(self.startup, self.d_min, self.d_max, mpp)
        self._armed = True
        self._capped = False
        self._z = 0.0
        self._t = None
        self._ig = 0.0
        self._ug = self.d_max
        self._u = self.d_min
        self._calls = 0
        self._mem = {"d_prev": self.d_min, "v_out_prev": 0.0, "v_pv_prev": 0.0}

    @property
    def initial_duty(self) -> float:
        """Duty before the first output [-]: the modulator's minimum."""
        return self.d_min

    @property
    def charging(self) -> bool:
        """Whether the start-up charge mode is in control."""
        return self._charge is not None and self._charge.active and self._armed

    @property
    def integrator(self) -> float:
        """Present integrator state [-]."""
        return self._z

    def settings(self) -> dict:
        """JSON-ready controller settings (what ``meta["controller"]`` of a weights file holds)."""
        return {"ki": self.ki, "z_max": self.z_max, "e_band": self.e_band,
                "guard": None if self.guard is None else self.guard.to_dict(), "precharge_v": self.precharge_v,
                "precharge_fraction": self.precharge_fraction, "overvoltage_V": self.overvoltage_V,
                "update_every": self.update_every, "voltage_scaling": self.voltage_scaling,
                "ramp_V_per_s": self.ramp_V_per_s,
                "kp_residual": self.kp_residual, "kd_residual": self.kd_residual, "tf_residual_s": self.tf_residual_s,
                "approach_s": self.approach_s,
                "startup": None if self.startup is None else self.startup.to_dict()}

    def reset(self, measurement, duty0: float) -> None:
        """Start a run at ``measurement`` with ``duty0`` applied.

        The guard's integrator is set so that its cap equals ``duty0``.  The residual integrator
        starts at 0, except at a steady start (the output within ``e_band`` of the reference and
        ``duty0`` above the modulator's minimum): then it takes up the difference between ``duty0``
        and the network's duty there, within its authority ``z_max``, so the first output is
        ``duty0`` (bumpless) as far as that authority allows.  A steady start also needs no
        start-up interlock or charge mode: the interlock arms and the charge mode hands over at the
        first step, as their conditions (PV voltage up, output near the reference) already hold.
        """
        self._z = 0.0
        self._t = measurement.t_s
        self._r = None
        self._ramped = False
        self._u = min(max(float(duty0), self.d_min), self.d_max)
        self._dv = 0.0
        if (self.ki > 0.0 and self._u > self.d_min and self.update_every == 1 and not self._mem_names
                and abs(measurement.v_ref_V - measurement.v_out_V) <= self.e_band):
            net = self._network(measurement)
            self._z = min(max(self._u - net, -self.z_max), self.z_max)
        self._armed = self.precharge_v is None and self.precharge_fraction is None
        self._calls = 0
        self._capped = False
        if self._charge is not None:
            self._charge.reset(measurement.t_s)
        self._remember(measurement, self._u)
        self._track_guard(self._u, measurement.v_pv_V)

    def _approaching(self, e: float) -> bool:
        """True while the output moves towards the reference faster than ``|e| / approach_s``."""
        return (self.approach_s is not None and e * self._dv > 0.0
                and abs(self._dv) * self.approach_s > abs(e) + APPROACH_NOISE_V)

    def voltage_scale(self, measurement) -> float:
        """The factor ``k`` of ``voltage_scaling`` at ``measurement`` [-] (1 without it)."""
        if not self.voltage_scaling:
            return 1.0
        g = measurement.irradiance_W_m2
        return self.mpp(g, self.mpp.t_default_C) / self.mpp(g, getattr(measurement, "temperature_C", math.nan))

    def _network(self, measurement, v_ref: float | None = None) -> float:
        """The network's duty at ``measurement`` (its voltages scaled by :meth:`voltage_scale`), at the
        reference ``v_ref`` [V] when given (the hand-over ramp's) instead of the measured one."""
        v_out, v_pv = measurement.v_out_V, measurement.v_pv_V
        v_ref = measurement.v_ref_V if v_ref is None else v_ref
        if not self.voltage_scaling:
            return self.net(v_ref, v_out, v_pv)
        k = self.voltage_scale(measurement)
        return self.net(k * v_ref, k * v_out, k * v_pv)

    def _track_guard(self, duty: float, v_pv: float) -> None:
        """Set the guard's integrator so that its cap equals ``duty`` at ``v_pv`` (bumpless)."""
        if self.guard is not None:
            self._ig = duty - self.guard.kp * (v_pv - self.guard.v_pv_min_V)
            self._ug = duty

    def _remember(self, m, duty: float) -> None:
        self._mem["d_prev"], self._mem["v_out_prev"], self._mem["v_pv_prev"] = duty, m.v_out_V, m.v_pv_V
        self._vprev = m.v_out_V  # the residual derivative's previous sample

    def step(self, measurement) -> float:
        """Duty for the next period [-]; raises :class:`ParameterError` on non-finite inputs.

        Every ``update_every``-th call (the first after :meth:`reset` included) computes a new
        duty; the calls in between return the held one.
        """
        k, self._calls = self._calls, self._calls + 1
        if k % self.update_every:
            return self._u
        v_ref, v_out, v_pv = measurement.v_ref_V, measurement.v_out_V, measurement.v_pv_V
        try:
            if self._mem_names:
                u = self.net.from_measurement(measurement, **self._mem)
            else:
                u = self._network(measurement)
        except ParameterError as err:
            raise ParameterError(f"ANN controller at t = {measurement.t_s:g} s: {err}") from None
        dt = 0.0 if self._t is None else measurement.t_s - self._t
        self._t = measurement.t_s
        g_meas, t_meas = measurement.irradiance_W_m2, getattr(measurement, "temperature_C", math.nan)
        if not self._armed:
            if self.precharge_fraction is not None:
                threshold = self.precharge_fraction * self.mpp(g_meas, t_meas)
            else:
                threshold = self.precharge_v
            if v_pv >= threshold and v_out >= 0.9 * v_pv:
                self._armed = True
            else:
                self._u = self.d_min
                if self._charge is not None:
                    self._charge.hold(measurement.t_s)
                self._remember(measurement, self._u)
                return self._u
        if self._charge is not None and self._charge.active:
            d = self._charge.step(measurement.t_s, v_ref, v_out, v_pv, g_meas, t_meas)
            if d is not None:
                self._u = d
                self._track_guard(d, v_pv)  # the guard's cap meets the applied duty at the hand-over
                self._remember(measurement, self._u)
                return self._u
        r = v_ref
        if self.ramp_V_per_s is not None and not self._ramped:
            # the hand-over ramp: starts at the output at the first step the network is in control
            self._r = min(v_out, v_ref) if self._r is None else min(v_ref, self._r + self.ramp_V_per_s * dt)
            if self._r >= v_ref:
                self._ramped = True
            else:
                r = self._r
                u = self._network(measurement, r)
        cap = self.d_max
        floor = self.d_min
        if self.overvoltage_V is not None and v_pv > 0.0 and abs(v_out - v_ref) > self.overvoltage_V:
            if v_out > v_ref:
                cap = min(cap, ideal_duty(v_ref / v_pv))
            else:
                floor = ideal_duty(v_ref / v_pv)
        if self._charge is not None and self.startup.cap:
            cap = min(cap, self._charge.cap(measurement.t_s, v_out, v_pv, self._capped, g_meas, t_meas))
        if self.guard is not None:
            g = self.guard
            eg = v_pv - g.v_pv_min_V
            self._ig += g.ki * dt * eg + (dt / max(g.tt_s, dt) if dt > 0 else 0.0) * (self._u - self._ug)
            self._ug = g.kp * eg + self._ig
            cap = min(cap, self._ug)
        if (self.kd_residual > 0.0 or self.approach_s is not None) and dt > 0.0:
            # filtered derivative of the measured output, first order (tf_residual_s)
            a = dt / (self.tf_residual_s + dt)
            self._dv += a * ((v_out - self._vprev) / dt - self._dv)
            if self.kd_residual > 0.0:
                u -= min(max(self.kd_residual * self._dv, -self.z_max), self.z_max)
        if self.kp_residual > 0.0:
            u += self.kp_residual * min(max(r - v_out, -self.e_band), self.e_band)
        held = False  # the integrator held by the cap: the cap is what limits the duty
        if self.ki > 0.0:
            e = r - v_out
            if abs(e) <= self.e_band and not self._approaching(e):
                z = min(max(self._z + self.ki * e * dt, -self.z_max), self.z_max)
                d = u + z
                held = d > cap and e > 0.0
                if not (held or (d < self.d_min and e < 0.0)):
                    self._z = z
            u += self._z
        u = max(u, min(floor, cap))  # the governor's floor, never above the caps
        # binding (the maximum-power cap's trim runs): the duty at the cap, or the integrator held
        # against it (its step would cross the cap while the duty sits just below it; without this
        # the two waited for each other and the output stayed 2 V under a reachable reference)
        self._capped = u >= cap or held
        self._u = min(max(min(u, cap), self.d_min), self.d_max)
        self._remember(measurement, self._u)
        return self._u

    def __repr__(self) -> str:
        return (f"AnnController({self.weights.architecture.label}, ki={self.ki:g}, "
                f"guard={'on' if self.guard else 'off'}, startup={'on' if self.startup else 'off'}, "
                f"update_every={self.update_every})")


# ---------------------------------------------------------------------------------------------
# controller factories (registry entries "ann" and "ann-improved")
# ---------------------------------------------------------------------------------------------

def trained_ann(plant, *, weights: str | os.PathLike = DEFAULT_WEIGHTS, **options):
    """The paper's ANN controller (the network alone) from the committed weights file.

    Parameters
    ----------
    plant : Plant
        Gives the duty limits.
    weights : path-like
        Weights file; default ``workbench/data/designs/ann_weights.json``.
    **options
        Passed to :class:`~workbench.ann.controller.AnnController` (``ki``, ``guard``, ...).

    Returns
    -------
    workbench.ann.controller.AnnController
    """
    w = load_weights(Path(weights))
    return AnnController(w, d_min=plant.converter.d_min, d_max=plant.converter.d_max, **options)


def improved_ann(plant, *, weights: str | os.PathLike | None = None, **options):
    """The improved ANN controller of ``workbench/data/designs/ann_improved.json``: its network with the integrator
    and PV guard whose settings that file stores in ``meta["controller"]``.

    Parameters
    ----------
    plant : Plant
    weights : path-like, optional
        Weights file; default ``workbench/data/designs/ann_improved.json``.
    **options
        Override the stored settings (``ki``, ``z_max``, ``e_band``, ``guard``).
    """
    path = Path(IMPROVED_WEIGHTS if weights is None else weights)
    w = load_weights(path)
    settings = dict(w.meta.get("controller", {}))
    if not settings:
        raise DatasetMismatch(f"{path} has no controller settings (meta.controller): not an improved-ANN file")
    settings.update(options)
    st = StartupCharge.coerce(settings.get("startup"))
    tracking = ((st is not None and st.v_pv_fraction is not None) or settings.get("precharge_fraction") is not None
                or bool(settings.get("voltage_scaling")))
    if tracking and "mpp" not in settings:
        from ..controllers.mpp import mpp_map

        settings["mpp"] = mpp_map(plant.pv, plant.load.temperature_C)
    return AnnController(w, d_min=plant.converter.d_min, d_max=plant.converter.d_max, **settings)


def memory_ann(plant, *, weights: str | os.PathLike | None = None, **options):
    """The network with one control interval of memory (``workbench/data/designs/ann_memory.json``, tried and not
    adopted: see ``reports/ann/improved.md``) with its stored controller settings."""
    return improved_ann(plant, weights=MEMORY_WEIGHTS if weights is None else weights, **options)
