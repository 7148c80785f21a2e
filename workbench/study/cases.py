"""Closed-loop cases of the operating envelope, and their requirement margins.

A :class:`Case` is an initial condition followed by one or two changes, at one module
temperature:

* the initial condition: discharged capacitors (a start-up to the first reference), or the steady
  state at an envelope point (irradiance, reference, load);
* a change: of the reference (anywhere in the envelope's range: large up and down steps
  included), of the irradiance (a step or a ramp of up to :data:`MAX_RAMP_S`), or of the load.

A discharged start is judged over :data:`STARTUP_S` and has one change; a steady start holds for
:data:`STEADY_LEAD_S` and has one or two.  Each change is judged over :data:`SEGMENT_S`, so no
case is longer than 0.4 s.  Every case maps to a point of the unit cube ``[0, 1]^N_DIMS``
(:func:`decode`) so that a space-filling design and an optimiser can search it, and to a scenario
file (:meth:`Case.scenario`) that ``workbench verify`` replays.

:func:`case_margins` turns a verified run into one margin per requirement
(:mod:`workbench.study.requirements`), positive when met, negative when violated, ``None`` where
the requirement does not apply: settling, overshoot and steady-state error of a power-limited
segment (judged on the power-limit hold instead), and settling and steady-state error of a change
whose settling limit is longer than its segment can show (the segment must end with
``max(50 ms, 10 %)`` inside the band).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from ..core.errors import ParameterError
from ..model.plant import Plant
from ..sim.metrics import default_min_dwell, tail_window
from .bounds import settling_bound
from .requirements import REQUIREMENT_NAMES, Requirements
from .scenarios import Scenario, Segment

__all__ = ["Change", "Case", "N_DIMS", "CHANGE_KINDS", "STARTUP_S", "STEADY_LEAD_S", "SEGMENT_S", "MAX_RAMP_S",
           "decode", "case_margins", "segment_margins"]

#: Kinds of change.
CHANGE_KINDS = ("reference", "irradiance", "load")
#: Length of the start-up segment of a discharged start [s].
STARTUP_S = 0.2
#: Steady lead-in before the first change of a steady start [s].
STEADY_LEAD_S = 0.02
#: Length over which a change is judged [s].
SEGMENT_S = 0.19
#: Longest irradiance ramp [s].
MAX_RAMP_S = 0.1
#: Dimensions of the search space: temperature, start, irradiance, reference, load, number of
#: changes, then (kind, value, ramp) for each of two changes.
N_DIMS = 12


@dataclass(frozen=True)
class Change:
    """One change of a case.

    Attributes
    ----------
    kind : str
        ``"reference"``, ``"irradiance"`` or ``"load"``.
    value : float
        New reference [V], irradiance [W/m2] or load factor [-] (times the plant's load).
    ramp_s : float
        Ramp length of an irradiance change [s] (0: a step).
    """

    kind: str
    value: float
    ramp_s: float = 0.0


@dataclass(frozen=True)
class Case:
    """An initial condition and its changes at one temperature (see the module docstring).

    Attributes
    ----------
    temperature_C : float
        Module (cell) temperature [degC].
    start : str
        ``"discharged"`` or ``"steady"``.
    irradiance_W_m2, v_ref_V, load_factor : float
        The initial point [W/m2, V, -].
    changes : tuple of Change
    """

    temperature_C: float
    start: str
    irradiance_W_m2: float
    v_ref_V: float
    load_factor: float
    changes: tuple = ()

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = asdict(self)
        d["changes"] = [asdict(c) for c in self.changes]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Case:
        """Inverse of :meth:`to_dict`."""
        return cls(float(d["temperature_C"]), str(d["start"]), float(d["irradiance_W_m2"]), float(d["v_ref_V"]),
                   float(d["load_factor"]), tuple(Change(str(c["kind"]), float(c["value"]), float(c["ramp_s"]))
                                                  for c in d["changes"]))

    def key(self) -> str:
        """Identity of the case: SHA-256 (first 16 hex digits) of its canonical JSON."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def describe(self) -> str:
        """One line for tables."""
        units = {"reference": "V", "irradiance": "W/m2", "load": "x load"}
        first = (f"start-up to {self.v_ref_V:g} V" if self.start == "discharged" else f"steady at {self.v_ref_V:g} V")
        parts = [f"{self.temperature_C:g} degC, {first}, {self.irradiance_W_m2:g} W/m2, {self.load_factor:g}x load"]
        for c in self.changes:
            ramp = f" (ramp {c.ramp_s * 1e3:g} ms)" if c.ramp_s else ""
            parts.append(f"{c.kind} -> {c.value:g} {units[c.kind]}{ramp}")
        return "; ".join(parts)

    def scenario(self, plant: Plant, name: str | None = None) -> Scenario:
        """The case as a scenario (segments at the change times)."""
        R0 = plant.load.R_load
        t = STARTUP_S if self.start == "discharged" else STEADY_LEAD_S
        segs = [Segment(0.0, self.v_ref_V, self.irradiance_W_m2, R0 * self.load_factor)]
        for c in self.changes:
            prev = segs[-1]
            v, g, r, ramp = prev.v_ref_V, prev.irradiance_W_m2, prev.load_ohm, 0.0
            if c.kind == "reference":
                v = c.value
            elif c.kind == "irradiance":
                g, ramp = c.value, c.ramp_s
            elif c.kind == "load":
                r = R0 * c.value
            else:
                raise ParameterError(f"change kind {c.kind!r}; allowed: {', '.join(CHANGE_KINDS)}")
            segs.append(Segment(round(t, 9), v, g, r, ramp))
            t += SEGMENT_S
        return Scenario(name=name or f"case-{self.key()}", description=self.describe(), t_end_s=round(t, 9),
                        segments=tuple(segs), start=self.start, temperature_C=self.temperature_C)


def _lerp(u: float, lo: float, hi: float) -> float:
    return lo + (hi - lo) * min(max(float(u), 0.0), 1.0)


def decode(u, plant: Plant) -> Case:
    """The case at the point ``u`` of the unit cube (``N_DIMS`` values in [0, 1]) of ``plant``'s envelope.

    Values are rounded (irradiance to 1 W/m2, voltages to 0.1 V, load factor to 0.01,
    temperature to 0.1 degC, ramps to 1 ms) so a case reads well and its file replays it exactly.
    """
    u = np.asarray(u, dtype=float).ravel()
    if u.size != N_DIMS or not np.all(np.isfinite(u)):
        raise ParameterError(f"a case point needs {N_DIMS} finite values in [0, 1], got {u.size}")
    env = plant.load
    T = round(_lerp(u[0], env.temperature_min_C, env.temperature_max_C), 1)
    start = "discharged" if u[1] < 0.5 else "steady"
    g0 = round(_lerp(u[2], env.irradiance_min, env.irradiance_max))
    v0 = round(_lerp(u[3], env.v_ref_min, env.v_ref_max), 1)
    f0 = round(_lerp(u[4], env.load_factor_min, env.load_factor_max), 2)
    n = 1 if (start == "discharged" or u[5] < 0.5) else 2
    changes = []
    for k in range(n):
        kind_u, val_u, ramp_u = u[6 + 3 * k: 9 + 3 * k]
        kind = CHANGE_KINDS[min(int(kind_u * len(CHANGE_KINDS)), len(CHANGE_KINDS) - 1)]
        if kind == "reference":
            changes.append(Change(kind, round(_lerp(val_u, env.v_ref_min, env.v_ref_max), 1)))
        elif kind == "irradiance":
            ramp = 0.0 if ramp_u < 0.5 else round(_lerp(2 * ramp_u - 1, 0.0, MAX_RAMP_S), 3)
            changes.append(Change(kind, float(round(_lerp(val_u, env.irradiance_min, env.irradiance_max))), ramp))
        else:
            changes.append(Change(kind, round(_lerp(val_u, env.load_factor_min, env.load_factor_max), 2)))
    return Case(T, start, float(g0), float(v0), float(f0), tuple(changes))


def segment_margins(plant: Plant, verdict, v_out_tail: float, req: Requirements, temperature_C: float,
                    R_load: float) -> dict:
    """Margins of one judged segment (see :func:`case_margins`) with the values behind them.

    Parameters
    ----------
    plant : Plant
    verdict : SegmentVerdict
        The harness's judgement of the segment (:func:`workbench.study.verify.judge_segments`).
    v_out_tail : float
        Mean output voltage over the segment's tail [V].
    req : Requirements
    temperature_C : float
        Module temperature [degC].
    R_load : float
        The segment's load [ohm].

    Returns
    -------
    dict
        ``{requirement: (margin, values)}`` for the requirements that apply to the segment.
    """
    m = verdict.metrics
    out = {}
    frac = req.pv_collapse_fraction
    out["pv_collapse"] = ((verdict.v_pv_tail_V - frac * verdict.v_mp_V) / (frac * verdict.v_mp_V),
                          {"v_pv_tail_V": verdict.v_pv_tail_V, "limit_V": frac * verdict.v_mp_V})
    seg_len = m.t_end_s - m.t_start_s
    dwell = default_min_dwell(seg_len)
    if not m.feasible:
        hold = req.power_limit_hold * verdict.v_reachable_V
        # judged where the module can bring the output there within the segment at all
        bound = settling_bound(plant, m.v_start_V, hold, m.irradiance_W_m2, temperature_C, R_load, 1e-9)
        if req.settling_limit(bound) <= seg_len - dwell:
            out["power_limit_hold"] = ((v_out_tail - hold) / hold, {"v_out_tail_V": v_out_tail, "limit_V": hold,
                                                                    "v_reachable_V": verdict.v_reachable_V,
                                                                    "bound_s": bound})
        return out
    target = m.v_target_V
    bound = settling_bound(plant, m.v_start_V, target, m.irradiance_W_m2, temperature_C, R_load,
                           req.settling_band)
    limit = req.settling_limit(bound)
    band_V = req.settling_band * target
    judged = limit <= seg_len - dwell  # else the change is physically slower than the segment shows
    if judged:
        if m.settled and m.settling_time_s is not None:
            ts = m.settling_time_s
            out["settling"] = ((limit - ts) / limit, {"settling_time_s": ts, "limit_s": limit, "bound_s": bound})
        else:
            miss = abs(v_out_tail - target) / band_V
            out["settling"] = (-1.0 - miss, {"settling_time_s": None, "limit_s": limit, "bound_s": bound,
                                             "tail_error_in_bands": miss})
    if abs(target - m.v_start_V) > band_V:  # a step: overshoot relative to the target, as the paper's
        ov = m.overshoot_V / target
        out["overshoot"] = ((req.overshoot_max - ov) / req.overshoot_max,
                            {"overshoot_of_target": ov, "overshoot_V": m.overshoot_V, "limit": req.overshoot_max})
    if judged:
        # judged where the module can bring the output within the error limit before the tail, by
        # the same rule as the settling: near the power limit the surplus power vanishes as the
        # output nears the reachable voltage, and reaching 0.5 % can take longer than the segment
        # even when the 2 % band does not (0.19 s against 0.09 s, 1 V below a reachable 206.4 V)
        sse_bound = settling_bound(plant, m.v_start_V, target, m.irradiance_W_m2, temperature_C, R_load,
                                   req.steady_state_error_max)
        if req.settling_limit(sse_bound) <= seg_len - dwell:
            sse_lim = req.steady_state_error_max * target
            out["steady_state_error"] = ((sse_lim - m.steady_state_error_V) / sse_lim,
                                         {"steady_state_error_V": m.steady_state_error_V, "limit_V": sse_lim,
                                          "bound_s": sse_bound})
    return out


def case_margins(plant: Plant, case: Case, verification, req: Requirements) -> dict:
    """Margins per requirement of a verified case: the worst over its judged segments.

    The lead-in of a steady start is the initial condition and is not judged.  Returns
    ``{"margins": {requirement: margin or None}, "detail": {requirement: values of the worst
    segment}, "worst": min margin, "segments": [...]}``.
    """
    p = verification.result.period
    t = p.t_s + 0.5 * verification.result.t_sw_s
    margins = {k: None for k in REQUIREMENT_NAMES}
    detail = {}
    segs = []
    for k, verdict in enumerate(verification.segments):
        if case.start == "steady" and k == 0:
            continue
        m = verdict.metrics
        v_tail = float(np.mean(p.v_out_V[tail_window(t, m.t_start_s, m.t_end_s)]))
        R = verification.scenario.segments[k].load_ohm or plant.load.R_load
        sm = segment_margins(plant, verdict, v_tail, req, case.temperature_C, R)
        segs.append({"segment": k, **{name: val[0] for name, val in sm.items()}})
        for name, (val, info) in sm.items():
            if not math.isfinite(val):
                val = -1e3
            if margins[name] is None or val < margins[name]:
                margins[name] = float(val)
                detail[name] = dict(info, segment=k)
    judged = [v for v in margins.values() if v is not None]
    return {"margins": margins, "detail": detail, "worst": min(judged) if judged else None, "segments": segs}
