"""Design rules of the improved ANN controller: each part around the network chosen by a stated rule.

* the local proportional law the anchors ask for (:func:`local_law`);
* the start-up interlock threshold and the charge mode's set point (:func:`interlock_threshold`,
  :func:`charge_set_point`) from the module's maximum-power voltages over the envelope;
* the charge mode's trim gain by its loop margins (:func:`choose_charge`);
* the residual integrator's gain by the linearised margins and a large-signal power-limit check
  (:func:`integrator_sweep`, :func:`power_limit_check`, :func:`choose_ki`);
* the residual PD's gains checked against the margin spec (:func:`choose_residual`).

``workbench/pipeline/steps/ann_improved.py`` orchestrates them (training, files, report).
"""

from __future__ import annotations

import logging
import math
from types import SimpleNamespace

import control
import numpy as np

from ..controllers.startup import StartupCharge
from ..core.errors import WorkbenchError
from ..model.operating import max_output, operating_point
from ..model.pv import characteristic
from ..sim.averaged_loop import simulate_averaged
from ..sim.profiles import Profile
from ..tuning.charge import charge_margin_table
from ..tuning.margin_table import envelope_grid, margin_table
from ..tuning.margins import MarginSpec
from .analysis import ann_envelope, ann_margin_table, envelope_axes
from .controller import AnnController

log = logging.getLogger(__name__)

__all__ = ["KI_SWEEP", "POWER_LIMIT_CHECK_W_M2", "POWER_LIMIT_KEEP", "KI_RULE", "INTEGRATOR_BAND_V",
           "INTEGRATOR_AUTHORITY", "INTEGRATOR_APPROACH_S", "AUTHORITY_FACTOR", "AUTHORITY_MAX", "integrator_authority", "KI_PM_RESERVE_DEG", "KP_SCAN", "ANCHOR_SETTINGS", "INTERLOCK_FRACTION", "CHARGE_KI_SCAN",
           "CHARGE_HANDOVER_V", "HANDOVER_RAMP_V_PER_S", "CHARGE_RULE", "CHARGE_V_PV_FRACTION", "GOVERNOR_V", "VOLTAGE_SCALING", "design_temperatures", "interlock_threshold", "charge_set_point", "choose_charge",
           "integrator_sweep", "power_limit_check", "choose_ki", "local_law", "RESIDUAL_KP", "RESIDUAL_KD",
           "RESIDUAL_RULE", "choose_residual"]

KI_SWEEP = (0.0, 0.05, 0.1, 0.2, 0.5, 1.0)  # residual-integrator gains swept [1/(V s)]
POWER_LIMIT_CHECK_W_M2 = (400.0, 700.0)  # irradiances of the large-signal check at the power limit
POWER_LIMIT_KEEP = 0.97  # fraction of the reachable output it must hold there
KI_RULE = ("the largest swept gain whose linearised loop (network, residual PD and integrator) is stable at every "
           "equilibrium, meets the PID's margin spec with a phase margin at least 10 deg above it (the margins are "
           "taken at the default temperature, the controller runs from -10 to 70 degC), has no more "
           "reachable references without equilibrium than without the integrator (ki = 0), and which holds 97 % of "
           "the reachable output when the irradiance steps from 1000 W/m2 down to 400 or 700 W/m2 under a reference "
           "3 % above it (averaged plant, the maximum-power cap in the loop); when no gain has the 10 deg reserve, "
           "the largest that meets the rest with the spec alone (an integrator within the spec beats none)")
#: Phase-margin reserve of the integrator rule [deg] (:data:`KI_RULE`).  The margins are taken at
#: 25 degC on the averaged model, and a gain that meets the spec by only a few degrees slows the
#: power-limited segments (paper-c #2); of the gains with the reserve the largest is taken, because
#: a slower integrator leaves steady-state error at the end of segments near the power limit.  When
#: no gain has the reserve (another plant), the largest gain within the spec alone is taken, not a
#: weaker residual PD: an integrator within the spec leaves far fewer steady-state errors than
#: none, and halving the PD to make room for it loses what the PD does without giving the
#: integrator its reserve.  Evidence: ``reports/ann/improved.md`` ("Residual-integrator sweep"),
#: ``reports/falsify/ann-improved/``; the measurements that set the rule are in CHANGELOG.md.
KI_PM_RESERVE_DEG = 10.0
# The integrator runs only within INTEGRATOR_BAND of the reference (no wind-up during start-ups and
# large steps, which the network handles) with the authority INTEGRATOR_AUTHORITY (the duty error
# the anchors leave on the paper's converter is below 0.01), or AUTHORITY_FACTOR times the largest
# steady duty error of the network over the envelope at the design temperatures when that is more
# (:func:`integrator_authority`; at most AUTHORITY_MAX): an integrator whose authority is below
# the error cannot hold the reference at all.  The largest error and where it lies are in the
# design report (``reports/ann/improved.md``, the residual integrator's line).
INTEGRATOR_BAND_V = 10.0
INTEGRATOR_AUTHORITY = 0.05
#: The integrator rests while the output approaches the reference on its own faster than the error
#: over this time (``AnnController(approach_s=)``) [s].  After a step down out of the power limit the
#: load alone discharges Co, for up to 100 ms at light load; an integrator running within its band
#: meanwhile winds down while the duty has no say, the output undershoots and the slow integrator
#: leaves the error for the rest of the segment (docs/design.md, "Temperature, power and the
#: fastest possible settling").  With 20 ms the measured case (CHANGELOG.md) ends within its limit
#: and the default plant's search finds no violation (``reports/falsify/ann-improved/``).
INTEGRATOR_APPROACH_S = 0.02
AUTHORITY_FACTOR = 1.5
AUTHORITY_MAX = 0.2
KP_SCAN = (0.0005, 0.001, 0.0015, 0.002, 0.0025, 0.003)  # local proportional laws scanned [1/V]
# Anchor weights: the value term at 30x the data MSE; the slope term scaled by 1e-3 /V and weighted
# 1e-3 (with 1 it dominates the data and the fit of the trajectories is lost, with 1e-4 the slopes
# are missed by about their own size); 128 anchors per minibatch.  dd/dv_pv = 0 is a target: left
# free, the values make the network copy the steady duty's fall with v_pv (about -0.01 1/V), which
# is positive feedback on the PV voltage (the steady duty is then met to 0.001, but equilibria of
# the envelope become unstable).  Held at 0 it conflicts with the values (the steady duty is met to about
# 0.007, volts of steady-state error), which the residual integrator then removes.
ANCHOR_SETTINGS = {"v_pv_slope": 0.0, "w_value": 30.0, "w_slope": 1e-3, "slope_scale": 1e-3, "per_batch": 128}
#: The start-up interlock releases at this fraction of the maximum-power voltage at the measured
#: irradiance and temperature (a level fixed in volts at 25 degC lies above a hot module's
#: open-circuit voltage at low irradiance, and the interlock would never release).
INTERLOCK_FRACTION = 0.95
#: The charge mode's set point and the maximum-power cap follow ``V_mp(G, T)`` at this fraction.
CHARGE_V_PV_FRACTION = 1.0
#: The conversion-ratio governor acts beyond this distance from the reference [V] (the residual
#: integrator's band): a static network has equilibria off its training data (a cold module after
#: a start-up to a low reference) tens of volts off the reference, which the governor removes; the
#: envelope-wide search checks it (``reports/falsify/ann-improved/``).
GOVERNOR_V = 10.0
#: Voltage scaling of the network's inputs by V_mp(G, 25 degC) / V_mp(G, T)
#: (:class:`workbench.ann.controller.AnnController`): the network learnt at 25 degC, and a hot or
#: cold module's PV voltage lies outside its data, where its steady duty is off by volts of
#: steady-state error; the scaling keeps the conversion ratio and brings that voltage back into the
#: data's range (docs/design.md, "Temperature, power and the fastest possible settling").
VOLTAGE_SCALING = True
# Start-up charge mode: integral trims scanned [1/(V s)] (no proportional term: it excites the input
# resonance, see workbench.controllers.startup) and the hand-over distance below the reference [V].
CHARGE_KI_SCAN = (0.25, 0.5, 1.0, 2.0)
#: Hand-over distance [V] and the hand-over ramp [V/s] (``AnnController(ramp_V_per_s=...)``): at the
#: hand-over the converter draws the module's maximum power and its inductors and C1 carry that energy,
#: so a network that sees the whole remaining error keeps the duty up and overshoots start-ups to low
#: references.  Handed over 30 V below the reference, the network sees a reference ramped from the
#: output at 2 kV/s, and so a small error; the ramp applies once, after the hand-over, because a ramp
#: on every rising reference slows later steps up (paper-b #3).  See docs/design.md, "Temperature,
#: power and the fastest possible settling"; the replays that chose 30 V and 2 kV/s are in CHANGELOG.md.
CHARGE_HANDOVER_V = 30.0
HANDOVER_RAMP_V_PER_S = 2000.0
#: Residual PD around the network (``AnnController(kp_residual=, kd_residual=)``) [1/V], [s/V]; the
#: derivative filtered over one switching period.  The network's own local gain is about 0.0015 /V,
#: too weak to pull the duty down after an irradiance step up under a power-limited output (the PV
#: voltage jumps at the old duty and the output overshoots).  kp = 0.005 /V is the proportional gain
#: that removes those overshoots in closed-loop replays of the envelope search's cases; alone it takes
#: most of the phase margin, and kd = 1e-5 s/V on the measured output gives it back.  The pair
#: 0.01 /V, 2e-5 s/V meets the margin spec too but slows the power-limited paper-c #2.  The margins:
#: ``reports/ann/improved.md`` ("Residual PD"); the replays that chose the pair are in CHANGELOG.md.
RESIDUAL_KP = 0.005
RESIDUAL_KD = 1e-5
RESIDUAL_RULE = ("kp = 0.005 /V and kd = 1e-5 s/V (chosen by the closed-loop replays, see the design module), "
                 "both halved until the loop of the network with the PD (no integrator; the integrator is "
                 "chosen afterwards, around both) meets the PID's margin spec at every equilibrium of the "
                 "envelope (at most 4 halvings, then none)")
CHARGE_RULE = ("the largest trim gain whose loop meets the PID's margin spec at every equilibrium of the mode "
               "(the power-limited start: PV voltage at the set point V_mp(G, T), envelope irradiances x loads at "
               "the default temperature)")


def _mpp_voltages(plant) -> list[float]:
    """The module's maximum-power voltage at 9 irradiances across the envelope [V]."""
    env = plant.load
    return [characteristic(plant.pv, float(g), env.temperature_C).v_mp_V
            for g in np.linspace(env.irradiance_min, env.irradiance_max, 9)]


def design_temperatures(plant) -> tuple:
    """Cell temperatures the improved controller is designed at: the envelope's extremes and its
    default [degC] (anchors, charge-mode margins)."""
    env = plant.load
    return tuple(sorted({env.temperature_min_C, env.temperature_C, env.temperature_max_C}))


def interlock_threshold(plant) -> float:
    """``INTERLOCK_FRACTION`` times the lowest maximum-power voltage over the envelope [V]."""
    return round(INTERLOCK_FRACTION * min(_mpp_voltages(plant)), 2)


def charge_set_point(plant) -> float:
    """The mean maximum-power voltage over the envelope's irradiances [V] (the start-up set point)."""
    return round(float(np.mean(_mpp_voltages(plant))), 2)


def choose_charge(plant, spec: MarginSpec):
    """The start-up charge mode chosen by :data:`CHARGE_RULE`: (settings, scan rows, its margin table).

    When no gain of the scan meets the spec (another plant), the stable one with the fewest
    violations is taken with a warning on stderr (the design report's table shows its margins);
    :class:`WorkbenchError` only when none gives a stable loop.

    The set point follows the module, :data:`CHARGE_V_PV_FRACTION` of ``V_mp(G, T)``; its loop's
    margins are taken at the equilibria over the envelope's irradiances and loads at the default
    temperature (over -10/25/70 degC no trim gain of the scan meets the spec at every point: the
    mode is then checked over temperature by the closed-loop search instead).
    """
    v_set = charge_set_point(plant)
    rows, best = [], None
    for ki in CHARGE_KI_SCAN:
        st = StartupCharge(v_pv_set_V=v_set, ki=ki, handover_V=CHARGE_HANDOVER_V, cap=True,
                           v_pv_fraction=CHARGE_V_PV_FRACTION)
        table, skipped = charge_margin_table(plant, st, temperatures=(plant.load.temperature_C,))
        w = table.worst()
        rows.append({"ki": ki, "worst": w, "n_violations": len(table.violations(spec)), "skipped": skipped})
        if w["all_stable"] and not rows[-1]["n_violations"]:
            best = (st, table)
        rows[-1]["_st"], rows[-1]["_table"] = st, table
    if best is None:
        # another plant: no gain meets the spec; the stable one with the fewest violations (then the
        # largest phase margin) is taken, and said, rather than stopping the whole study here
        stable = [r for r in rows if r["worst"]["all_stable"]]
        if not stable:
            raise WorkbenchError(f"no start-up trim gain of {CHARGE_KI_SCAN} gives a stable charge-mode loop "
                                 f"at every equilibrium (spec {spec})")
        pick = min(stable, key=lambda r: (r["n_violations"], -r["worst"]["worst_phase_margin_deg"]))
        log.warning("ann-improved: no start-up trim gain of %s meets the margin spec; taking ki = %g 1/(V s) "
                    "(%d violations, worst PM %.1f deg)", CHARGE_KI_SCAN, pick["ki"], pick["n_violations"],
                    pick["worst"]["worst_phase_margin_deg"])
        best = (pick["_st"], pick["_table"])
    for r in rows:
        r.pop("_st", None)
        r.pop("_table", None)
    return best[0], rows, best[1]


def integrator_authority(plant, ctrl) -> tuple[float, dict]:
    """The residual integrator's authority ``z_max`` [-] and how it was found.

    The network's steady duty error ``d_ss - f(v_ref, v_out, v_pv)`` at every reachable operating
    point of the envelope grid of :func:`~workbench.ann.analysis.ann_envelope` at each of
    :func:`design_temperatures`, the network fed as ``ctrl`` feeds it (its voltage scaling):
    ``z_max = min(max(INTEGRATOR_AUTHORITY, AUTHORITY_FACTOR * max |error|), AUTHORITY_MAX)``.

    Parameters
    ----------
    plant : Plant
    ctrl : AnnController
        The controller whose network is measured (its own ``z_max`` is not used).

    Returns
    -------
    z_max : float
    info : dict
        ``max_error``, where it was (``at``), the number of points and the rule.
    """
    G, V, F = envelope_axes(plant)
    worst, at, n = 0.0, None, 0
    for T in design_temperatures(plant):
        for g in G:
            for v_ref in V:
                for f in F:
                    R = plant.load.R_load * f
                    op = operating_point(plant, float(g), float(v_ref), T, R)
                    if not op.feasible:
                        continue
                    m = SimpleNamespace(irradiance_W_m2=float(g), temperature_C=T)
                    k = ctrl.voltage_scale(m)
                    err = op.duty - ctrl.net(k * float(v_ref), k * op.v_out_V, k * op.v_pv_V)
                    n += 1
                    if abs(err) > abs(worst):
                        worst, at = float(err), f"{g:g} W/m2, {v_ref:g} V, {R:.4g} ohm, {T:g} degC"
    z = min(max(INTEGRATOR_AUTHORITY, AUTHORITY_FACTOR * abs(worst)), AUTHORITY_MAX)
    return z, {"z_max": z, "max_error": worst, "at": at, "n_points": n,
               "rule": f"max({INTEGRATOR_AUTHORITY:g}, {AUTHORITY_FACTOR:g} x the largest steady duty error), "
                       f"at most {AUTHORITY_MAX:g}"}


def integrator_sweep(plant, weights, spec: MarginSpec, kp_residual: float = 0.0, kd_residual: float = 0.0,
                     tf_residual_s: float = 1e-4, z_max: float = INTEGRATOR_AUTHORITY) -> list[dict]:
    """Worst margins over the envelope for the network (with the residual PD given) and each
    residual-integrator gain of :data:`KI_SWEEP` (authority ``z_max``)."""
    out = []
    for ki in KI_SWEEP:
        c = AnnController(weights, d_min=plant.converter.d_min, d_max=plant.converter.d_max, ki=ki,
                          z_max=z_max, e_band=1e9, kp_residual=kp_residual,
                          kd_residual=kd_residual, tf_residual_s=tf_residual_s)
        eqs = ann_envelope(plant, c)
        table, skipped = ann_margin_table(plant, c, eqs)
        w = table.worst()
        out.append({"ki": ki, "worst": w, "n_violations": len(table.violations(spec)), "no_equilibrium": len(skipped),
                    "no_equilibrium_reachable": sum(e.reference_feasible for e in skipped),
                    "n_unstable": sum(not r.margins.stable for r in table.rows), "n_points": len(table.rows)})
        log.info("ki = %g 1/(V s): worst GM %.1f dB, PM %.1f deg, Ms %.2f, %d unstable of %d", ki,
                 w["worst_gain_margin_db"], w["worst_phase_margin_deg"], w["worst_ms"], out[-1]["n_unstable"],
                 w["n_points"])
    return out


def power_limit_check(plant, ctrl, irradiances=POWER_LIMIT_CHECK_W_M2, over: float = 1.03,
                      t_step: float = 0.1, t_end: float = 0.4) -> list[dict]:
    """Large-signal check at the power limit (the averaged plant, not a paper scenario): steady at
    1000 W/m2 with the reference ``over`` times the highest output reachable at ``G``, the
    irradiance steps down to ``G``; the mean output of the last 50 ms should stay near the
    reachable voltage (a controller that pushes the PV voltage past the maximum-power point, e.g. an
    integrator winding up against the power limit, loses it)."""
    T, R = plant.load.temperature_C, plant.load.R_load
    g0 = plant.load.irradiance_max
    rows = []
    for g in irradiances:
        mx = max_output(plant, float(g), T, R)
        v_ref = over * mx.v_out_V
        op = operating_point(plant, g0, v_ref)
        r = simulate_averaged(plant, ctrl, t_end=t_end, v_ref=v_ref, x0=op.x, duty0=op.duty,
                              irradiance=Profile.steps(g0, [(t_step, float(g))]))
        tail = r.v_out_V[r.t_s >= t_end - 0.05]
        rows.append({"irradiance_W_m2": float(g), "v_reachable_V": mx.v_out_V, "v_ref_V": v_ref,
                     "v_out_mean_V": float(tail.mean()), "v_out_pp_V": float(tail.max() - tail.min()),
                     "ok": bool(tail.mean() >= POWER_LIMIT_KEEP * mx.v_out_V)})
    return rows


def choose_ki(sweep: list[dict], plant=None, make=None, spec: MarginSpec | None = None) -> float:
    """The integrator gain of the sweep chosen by :data:`KI_RULE` (0 when none qualifies);
    ``make(ki)`` builds the controller for the power-limit check (skipped when None); ``spec``
    gives the phase-margin floor (spec + :data:`KI_PM_RESERVE_DEG`, then the spec itself when no
    gain has that reserve; without it only the violation counts of the rows count)."""
    base = next(r for r in sweep if r["ki"] == 0.0)
    ok = [r for r in sweep if r["ki"] > 0 and r["n_unstable"] == 0
          and r["no_equilibrium_reachable"] <= base["no_equilibrium_reachable"]
          and r["n_violations"] <= base["n_violations"]]
    floors = [-math.inf] if spec is None else [spec.pm_min_deg + KI_PM_RESERVE_DEG, spec.pm_min_deg]
    for pm_floor in floors:  # with the phase reserve; failing that, within the spec alone
        for r in sorted(ok, key=lambda r: -r["ki"]):
            if spec is not None and not r["worst"]["worst_phase_margin_deg"] >= pm_floor:
                continue
            if make is None:
                return r["ki"]
            if "power_limit_check" not in r:
                r["power_limit_check"] = power_limit_check(plant, make(r["ki"]))
            if all(c["ok"] for c in r["power_limit_check"]):
                return r["ki"]
    return 0.0


def choose_residual(plant, make, spec: MarginSpec, halvings: int = 4) -> tuple[float, float, list[dict]]:
    """The residual PD of :data:`RESIDUAL_RULE`: ``(kp, kd, rows)``.

    Parameters
    ----------
    plant : Plant
    make : callable
        ``make(kp, kd)`` builds the controller (the network and the rest, no integrator) with that PD.
    spec : MarginSpec
    halvings : int
        Halvings tried before giving up (then ``kp = kd = 0``).

    Returns
    -------
    kp, kd : float
        Chosen gains [1/V], [s/V].
    rows : list of dict
        The network without the PD, then each pair tried: gains, worst margins, spec violations.
    """
    rows = []
    for i, (kp, kd) in enumerate([(0.0, 0.0)] + [(RESIDUAL_KP / 2 ** k, RESIDUAL_KD / 2 ** k)
                                                   for k in range(halvings + 1)]):
        c = make(kp, kd)
        table, skipped = ann_margin_table(plant, c, ann_envelope(plant, c))
        w = table.worst()
        rows.append({"kp": kp, "kd": kd, "worst": w, "n_violations": len(table.violations(spec)),
                     "n_points": len(table.rows), "no_equilibrium": len(skipped)})
        log.info("residual PD kp = %g /V, kd = %g s/V: worst PM %.1f deg, GM %.1f dB, Ms %.2f, %d spec violations",
                 kp, kd, w["worst_phase_margin_deg"], w["worst_gain_margin_db"], w["worst_ms"],
                 rows[-1]["n_violations"])
        if i > 0 and w["all_stable"] and not rows[-1]["n_violations"]:
            return kp, kd, rows
    return 0.0, 0.0, rows


def local_law(plant, spec: MarginSpec) -> tuple[float, list[dict]]:
    """The largest ``k_p`` of :data:`KP_SCAN` whose per-period proportional loop (``C_e = k_p``,
    ``C_pv = 0``) meets ``spec`` over the envelope grid, and the scan."""
    grid = envelope_grid(plant)
    f_sw = plant.converter.f_sw
    dt = 1.0 / f_sw
    rows = []
    for kp in KP_SCAN:
        t = margin_table(grid, (control.tf([kp], [1.0], dt), control.tf([0.0], [1.0], dt)), f_sw_hz=f_sw)
        rows.append({"kp": kp, "worst": t.worst(), "n_violations": len(t.violations(spec))})
    ok = [r["kp"] for r in rows if r["n_violations"] == 0 and r["worst"]["all_stable"]]
    if not ok:
        raise WorkbenchError(f"no proportional gain of {KP_SCAN} meets the margin spec {spec}")
    return max(ok), rows
