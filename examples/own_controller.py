"""Write your own controller and verify it on the switched simulation of a paper scenario.

A controller is any object with ``reset(measurement, duty0)`` and ``step(measurement) -> duty``
(:class:`workbench.Controller`).  The simulator calls ``reset`` once with the first measurement and
the duty applied before the controller's first output, then ``step`` once per control sample (every
switching period by default) with a :class:`workbench.Measurement`; the returned duty is applied
after a one-period computation delay and saturated to the converter's limits.

Here: a discrete PI on the output voltage with back-calculation anti-windup, written from scratch,
run on scenario ``paper-b`` (1000 W/m2, Vref 250 -> 200 -> 220 V, discharged start).

Run: ``python examples/own_controller.py [--scenario paper-b] [--kp 2e-4] [--ki 0.05] [--out DIR]``
(default ``DIR``: ``./own_controller``).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import workbench as wb


class MyPI:
    """``u = kp e + z`` with ``e = v_ref - v_out``; ``z' = ki e + (sat(u) - u) / tt`` (back-calculation).

    The gains follow from the averaged model (``examples/operating_point_and_bode.py``): with a DC
    gain of about 1070 V per unit duty, ``ki = 0.05 /(V s)`` puts the integral crossover near
    55 rad/s, well below the 220 Hz (1.4 krad/s) input resonance, and ``kp = 2e-4 /V`` keeps the
    loop gain at the resonance peak (~55 dB) near -20 dB.  When the duty saturates (the start-up
    from discharged capacitors is power-limited, the 250 -> 200 V step drives the duty to d_min
    while the load discharges Co) the integrator is pulled back towards the limit with the
    tracking time ``tt`` instead of winding up.  Try ``--ki 0.1``: faster, but about 9 %
    overshoot on the start-up and the down-step.
    """

    def __init__(self, kp: float, ki: float, *, d_min: float, d_max: float, tt_s: float = 0.01):
        self.kp, self.ki, self.tt_s = kp, ki, tt_s
        self.d_min, self.d_max = d_min, d_max
        self.initial_duty = d_min  # the simulator applies this until the first output takes effect
        self._z = d_min
        self._t = None
        self._sat_error = 0.0  # sat(u) - u of the previous step

    def reset(self, measurement: wb.Measurement, duty0: float) -> None:
        # Bumpless start: the integrator holds the duty already applied.
        self._z = min(max(duty0, self.d_min), self.d_max)
        self._t = measurement.t_s
        self._sat_error = 0.0

    def step(self, measurement: wb.Measurement) -> float:
        e = measurement.v_ref_V - measurement.v_out_V
        if not math.isfinite(e):
            raise ValueError(f"MyPI needs a reference (v_ref = {measurement.v_ref_V} at t = {measurement.t_s} s)")
        dt = 0.0 if self._t is None else measurement.t_s - self._t  # sample time from the clock
        self._t = measurement.t_s
        self._z += (self.ki * e + self._sat_error / self.tt_s) * dt  # forward Euler, back-calculation
        u = self.kp * e + self._z
        duty = min(max(u, self.d_min), self.d_max)
        self._sat_error = duty - u
        return duty


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-b", help="scenario name or TOML path (default paper-b)")
    ap.add_argument("--kp", type=float, default=2e-4, help="proportional gain [1/V] (default 2e-4)")
    ap.add_argument("--ki", type=float, default=0.05, help="integral gain [1/(V s)] (default 0.05)")
    ap.add_argument("--out", type=Path, default=Path.cwd() / "own_controller", help="output folder")
    args = ap.parse_args(argv)

    plant = wb.load_plant()
    conv = plant.converter
    ctrl = MyPI(args.kp, args.ki, d_min=conv.d_min, d_max=conv.d_max)
    assert isinstance(ctrl, wb.Controller)  # the interface is a runtime-checkable Protocol

    # verify() accepts a registered name ("pid", "pi", ...) or any controller object.  It runs the
    # switched simulation of the scenario and judges every segment (power-limited ones on the
    # highest reachable voltage).
    ver = wb.verify(plant, args.scenario, ctrl, controller_name="my-pi")
    print(f"{ver.controller} on {ver.scenario.name} ({ver.scenario.description}); "
          f"simulated {ver.scenario.t_end_s:g} s in {ver.wall_s:.1f} s:")
    for seg in ver.segments:
        m = seg.metrics
        settling = "-" if m.settling_time_s is None else f"{m.settling_time_s:.4f} s"
        print(f"  segment {m.t_start_s:.2f}-{m.t_end_s:.2f} s, Vref {m.v_ref_V:g} V: settling {settling}, "
              f"overshoot {m.overshoot_pct:.2f} %, sse {m.steady_state_error_V:.3f} V, "
              f"{'settled' if m.settled else 'NOT settled (' + str(m.reason) + ')'}")
    n_settled = sum(s.metrics.settled for s in ver.segments)
    print(f"settled segments: {n_settled}/{len(ver.segments)}")

    # waveform.csv (per-period averages, every 10th period to keep it small), metrics.json, run.json
    wf, metrics = ver.write(args.out, every=10)
    print(f"wrote {wf}, {metrics}")
    return 0 if n_settled == len(ver.segments) else 1


if __name__ == "__main__":
    raise SystemExit(main())
