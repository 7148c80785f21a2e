"""Frequency response of the switched model vs the averaged linearisation at the nominal point.

Writes ``reports/frequency_response/``: ``sweep.json`` (switched, averaged and averaged x ZOH
responses with the errors) and ``overlay.png``.

Run: ``python -m workbench.pipeline.steps.frequency_response [--irradiance 1000] [--vref 250]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from workbench.core.errors import WorkbenchError
from workbench.core.io import atomic_write_json
from workbench.model.plant import load_plant
from workbench.sim.frequency_response import switched_frequency_response


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="default")
    ap.add_argument("--irradiance", type=float, default=1000.0)
    ap.add_argument("--vref", type=float, default=250.0)
    ap.add_argument("--out", type=Path, default=Path("reports/frequency_response"))
    args = ap.parse_args(argv)
    try:
        sweep = switched_frequency_response(load_plant(args.plant), args.irradiance, args.vref)
    except WorkbenchError as err:
        print(f"frequency_response: error: {err}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    d = sweep.to_dict()
    atomic_write_json(args.out / "sweep.json", d)
    sweep.plot(args.out / "overlay.png")
    print(f"wrote {args.out}/: {len(sweep.f_hz)} frequencies {sweep.f_hz[0]:.0f}-{sweep.f_hz[-1]:.0f} Hz, "
          f"max error vs averaged x ZOH {d['max_error_db']:.3f} dB, {d['max_error_deg']:.2f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
