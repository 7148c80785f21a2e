"""The acceptance judge of closed-loop segments, and the closed loop of a registered controller on scenarios.

A feasible segment meets the targets when it settles into the 2 % band in under
:data:`SETTLE_TARGET_S` with an overshoot under :data:`OVERSHOOT_TARGET_PCT`; a power-limited
segment has no verdict here (it is judged against the reachable voltage by the harness).  One judge
serves the paper's scenarios and the start-up sweep of the ANN study.
"""

from __future__ import annotations

import logging

from .registry import make_controller
from .verify import verify

log = logging.getLogger(__name__)

__all__ = ["SETTLE_TARGET_S", "OVERSHOOT_TARGET_PCT", "PAPER_SCENARIOS", "meets_targets", "closed_loop"]

#: The paper's four scenarios.
PAPER_SCENARIOS = ("paper-a", "paper-b", "paper-c", "paper-d")
#: Settling-time target of a feasible segment [s].
SETTLE_TARGET_S = 0.1
#: Overshoot target of a feasible segment [%].
OVERSHOOT_TARGET_PCT = 5.0


def meets_targets(m) -> bool | None:
    """The verdict on a segment's metrics: settled within 2 % in under SETTLE_TARGET_S with
    overshoot under OVERSHOOT_TARGET_PCT; None for an infeasible (power-limited) segment."""
    if not m.feasible:
        return None
    return bool(m.settled and m.settling_time_s is not None and m.settling_time_s < SETTLE_TARGET_S
                and m.overshoot_pct < OVERSHOOT_TARGET_PCT)


def closed_loop(plant, name: str, scenarios=PAPER_SCENARIOS, **options) -> tuple[dict, dict]:
    """Verify one registered controller (``options`` to its factory, e.g. ``weights=``) on the
    scenarios: (JSON-ready verdicts with ``meets_targets``, period data for plots)."""
    out, waves = {}, {}
    for scn in scenarios:
        ctrl = make_controller(name, plant, **options)
        v = verify(plant, scn, ctrl, controller_name=name)
        segs = []
        for s in v.segments:
            d = s.to_dict()
            m = s.metrics
            step = m.feasible and abs(m.v_target_V - m.v_start_V) > 0.02 * m.v_target_V
            d["meets_targets"] = meets_targets(m)
            d["reference_step"] = bool(step)
            segs.append(d)
        out[scn] = {"wall_s": v.wall_s, "segments": segs}
        p = v.result.period
        waves[scn] = (p.t_s.copy(), p.v_out_V.copy(), p.v_ref_V.copy(), p.duty.copy(), p.v_pv_V.copy())
        log.info("%s %s: %.1f s", name, scn, v.wall_s)
    return out, waves
