"""Frequency response of the switched model vs the averaged linearisation at the nominal point.

Writes ``reports/frequency_response/``: ``sweep.json`` (switched, averaged and averaged x ZOH
responses with the errors) and ``overlay.png``.

Run: ``python -m workbench.pipeline.steps.frequency_response [--irradiance 1000] [--vref 250]``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from workbench.core.io import atomic_write_json
from workbench.model.plant import load_plant
from workbench.pipeline.steps._command import run_command
from workbench.sim.frequency_response import switched_frequency_response

log = logging.getLogger(__name__)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="default")
    ap.add_argument("--irradiance", type=float, default=1000.0)
    ap.add_argument("--vref", type=float, default=250.0)
    ap.add_argument("--out", type=Path, default=Path("reports/frequency_response"))
    args = ap.parse_args(argv)
    def work():
        sweep = switched_frequency_response(load_plant(args.plant), args.irradiance, args.vref)
        args.out.mkdir(parents=True, exist_ok=True)
        d = sweep.to_dict()
        atomic_write_json(args.out / "sweep.json", d)
        sweep.plot(args.out / "overlay.png")
        log.info(f"wrote {args.out}/: {len(sweep.f_hz)} frequencies {sweep.f_hz[0]:.0f}-{sweep.f_hz[-1]:.0f} Hz, "
                 f"max error vs averaged x ZOH {d['max_error_db']:.3f} dB, {d['max_error_deg']:.2f} deg")

    return run_command("frequency-response", work, log)


if __name__ == "__main__":
    raise SystemExit(main())
