"""Write a scenario of your own, load it and verify the shipped PID on it.

A scenario file has a ``[meta]`` table (``name``, ``description``), a ``[scenario]`` table
(``t_end_s``, ``start`` = ``"discharged"`` or ``"steady"``, ``temperature_C``) and an array of
``[[segments]]``, each with ``t_start_s``, ``v_ref_V``, ``irradiance_W_m2`` and optionally
``load_ohm`` (default: the plant's 445 ohm) and ``ramp_s`` (a linear ramp from the previous
segment's values instead of a step).  The first segment starts at 0 s.  See
``workbench/data/models/scenarios/*.toml`` for the paper's scenarios.

This one: a start-up at 900 W/m2 to 230 V on a warm module (45 degC), a cloud (irradiance ramp
900 -> 600 W/m2 in 50 ms), a reference step to 200 V, then a load step 445 -> 600 ohm together
with a reference step to 240 V.

Run: ``python examples/custom_scenario.py [--controller pid] [--out DIR]``
(default ``DIR``: ``./custom_scenario``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import workbench as wb

SCENARIO_TOML = """\
# A user scenario for examples/custom_scenario.py (format: workbench/study/scenarios.py).
[meta]
name = "my-cloud-and-load-step"
description = "start-up 900 W/m2 -> 230 V at 45 degC; cloud 900 -> 600 W/m2; Vref 200 V; 600 ohm and Vref 240 V"

[scenario]
t_end_s = 1.7
start = "discharged"
temperature_C = 45.0

[[segments]]
t_start_s = 0.0
v_ref_V = 230.0
irradiance_W_m2 = 900.0

[[segments]]          # a cloud: the irradiance ramps down over 50 ms, the reference stays
t_start_s = 0.5
ramp_s = 0.05
v_ref_V = 230.0
irradiance_W_m2 = 600.0

[[segments]]          # reference step down
t_start_s = 0.9
v_ref_V = 200.0
irradiance_W_m2 = 600.0

[[segments]]          # a lighter load and a reference step up at the same instant
t_start_s = 1.3
v_ref_V = 240.0
irradiance_W_m2 = 600.0
load_ohm = 600.0
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pid",
                    help="registered controller name (default pid; see workbench.known_controllers())")
    ap.add_argument("--out", type=Path, default=Path.cwd() / "custom_scenario", help="output folder")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    # 1. Write the scenario file and load it back (load_scenario takes a bundled name or a path;
    #    the file is checked strictly: unknown keys, out-of-order segments and bad ranges are errors).
    path = args.out / "my_scenario.toml"
    path.write_text(SCENARIO_TOML)
    scn = wb.load_scenario(str(path))
    print(f"scenario {scn.name!r}: {scn.description}")
    print(f"  {len(scn.segments)} segments over {scn.t_end_s:g} s, start {scn.start}, {scn.temperature_C:g} degC")

    # 2. Verify a registered controller on it (switched simulation, every segment judged; a segment whose
    #    reference the module cannot supply would be judged on the highest reachable voltage).
    plant = wb.load_plant()
    ver = wb.verify(plant, scn, args.controller)
    print(f"{ver.controller} on {scn.name} (simulated in {ver.wall_s:.1f} s):")
    for seg in ver.segments:
        print(seg.summary_line())
    n_settled = sum(s.metrics.settled for s in ver.segments)
    sse = max(s.metrics.steady_state_error_V for s in ver.segments)
    settling = [s.metrics.settling_time_s for s in ver.segments if s.metrics.settling_time_s is not None]
    print(f"settled segments: {n_settled}/{len(ver.segments)}")
    print(f"largest steady-state error: {sse:.4f} V, longest settling time: {max(settling, default=float('nan')):.4f} s")

    wf, metrics = ver.write(args.out / "verification", every=10)
    print(f"wrote {path}, {wf}, {metrics}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
