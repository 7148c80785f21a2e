"""The ANN as a sampled duty controller (the simulator's controller interface).

``ann`` (the paper's controller) applies the network's duty as it is.  ``ann-improved`` adds
classical parts around the same kind of network, each switchable and documented with its reason
(which ones it uses: ``workbench/pipeline/steps/ann_improved.py``):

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
  at the old duty, and the network and the slow integrator alone pull the duty down too late to
  keep the output from overshooting; the residual PD adds loop gain (and the phase lead that
  keeps the margins) around the same equilibria (:data:`workbench.ann.improved_design.RESIDUAL_KP`);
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

from ..controllers import startup_law as SL
from ..controllers.startup import StartupCharge
from ..core.errors import DatasetMismatch, ParameterError
from ..core.validation import check_range
from ..sim.interface import CompiledLaw, law_replaced, per_irradiance
from . import law
from .law import APPROACH_NOISE_V
from .network import (
    DEFAULT_WEIGHTS,
    IMPROVED_WEIGHTS,
    MEMORY_SIGNALS,
    MEMORY_WEIGHTS,
    AnnWeights,
    FastAnn,
    load_weights,
)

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
        -10 degC) back to the range of the 25 degC data the network learnt.  Outside that range
        the network's steady duty is about 0.03 off (at 65-70 degC and at -10 degC), volts of
        steady-state error beyond what the bounded integrator can remove (docs/design.md,
        "Temperature, power and the fastest possible settling").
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
        self._net = FastAnn(weights)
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
        self.startup = StartupCharge.coerce(startup)
        if self.startup is not None and self.startup.v_pv_fraction is not None and mpp is None:
            raise ParameterError("a start-up set point that follows V_mp(G, T) needs the module's MppMap (mpp=)")
        self._p = law.pack(self, self._net.block)
        self._s = law.new_state(self._net.work_size)
        s = self._s  # the state of a controller constructed and not yet reset
        s[law.S_UG], s[law.S_U], s[law.S_ARMED], s[law.S_MEM_D] = self.d_max, self.d_min, 1.0, self.d_min

    @property
    def net(self) -> FastAnn:
        """The network's evaluator (read-only: the law runs on the weights packed at construction)."""
        return self._net

    @property
    def initial_duty(self) -> float:
        """Duty before the first output [-]: the modulator's minimum."""
        return self.d_min

    @property
    def charging(self) -> bool:
        """Whether the start-up charge mode is in control."""
        s = self._s
        return self.startup is not None and bool(s[law.S_CHARGE + SL.C_ACTIVE]) and bool(s[law.S_ARMED])

    @property
    def integrator(self) -> float:
        """Present integrator state [-]."""
        return float(self._s[law.S_Z])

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
        m = measurement
        law.ann_reset(self._p, self._s, float(m.t_s), float(m.v_ref_V), float(m.v_out_V), float(m.v_pv_V),
                      float(duty0), self.voltage_scale(m))

    def voltage_scale(self, measurement) -> float:
        """The factor ``k`` of ``voltage_scaling`` at ``measurement`` [-] (1 without it)."""
        return self._scale(measurement.irradiance_W_m2, getattr(measurement, "temperature_C", math.nan))

    def _scale(self, g: float, t: float) -> float:
        if not self.voltage_scaling:
            return 1.0
        return self.mpp(g, self.mpp.t_default_C) / self.mpp(g, t)

    def _set_point(self, g: float, t: float) -> float:
        """The charge mode's PV-voltage set point [V] (0 without the mode)."""
        return 0.0 if self.startup is None else self.startup.set_point_V(self.mpp, g, t)

    def _threshold(self, g: float, t: float) -> float:
        """The start-up interlock's PV-voltage threshold [V] (0 without it)."""
        if self.precharge_fraction is not None:
            return self.precharge_fraction * self.mpp(g, t)
        return 0.0 if self.precharge_v is None else self.precharge_v

    def step(self, measurement) -> float:
        """Duty for the next period [-]; raises :class:`ParameterError` on non-finite inputs.

        Every ``update_every``-th call (the first after :meth:`reset` included) computes a new
        duty; the calls in between return the held one.
        """
        m = measurement
        v_ref, v_out, v_pv = float(m.v_ref_V), float(m.v_out_V), float(m.v_pv_V)
        s = self._s
        if s[law.S_CALLS] % self.update_every == 0 and not math.isfinite(v_ref + v_out + v_pv):
            raise ParameterError(f"ANN controller at t = {m.t_s:g} s: ANN inputs must be finite: "
                                 f"{dict(zip(('v_ref', 'v_out', 'v_pv'), (v_ref, v_out, v_pv)))}")
        g, t = m.irradiance_W_m2, getattr(m, "temperature_C", math.nan)
        return law.ann_step(self._p, s, float(m.t_s), v_ref, v_out, v_pv, self._set_point(g, t),
                            self._threshold(g, t), self._scale(g, t))

    def compiled_law(self, irradiance, temperature_C: float) -> CompiledLaw | None:
        """The law for the compiled closed loop (:mod:`workbench.sim.closed_loop`).

        Parameters
        ----------
        irradiance : array
            Irradiance of each period of the run [W/m2] (the ``V_mp(G, T)`` terms follow it).
        temperature_C : float
            The run's cell temperature [degC].

        Returns
        -------
        CompiledLaw or None
            None when a method of the law was replaced (a subclass or an instance attribute): then
            the simulator calls ``step`` from Python.
        """
        if law_replaced(self, AnnController, ("step", "reset", "_scale", "_set_point", "_threshold")):
            return None
        t = float(temperature_C)
        aux = per_irradiance(irradiance, lambda g: (self._set_point(g, t), self._threshold(g, t), self._scale(g, t)))
        return CompiledLaw(law.run_loop, self._p, self._s, aux)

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
    adopted: see ``reports/ann/memory.md``) with its stored controller settings."""
    return improved_ann(plant, weights=MEMORY_WEIGHTS if weights is None else weights, **options)
