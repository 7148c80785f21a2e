"""Instructions per controller step: the host's x86-64 build (callgrind) beside the Cortex-M4 build (QEMU).

For each exportable controller and precision, the export replays the ``reset``/``step`` calls of a
closed-loop run of the paper's scenario A by the Python controller (18000 periods: start-up
interlock, charge mode, hand-over, the voltage loop; :func:`workbench.study.recorded.recorded_rows`):

* host: the export linked with the test driver of :mod:`workbench.export.build` (``-O2``) under
  ``valgrind --tool=callgrind --toggle-collect=<prefix>_step`` (as ``benchmarks/bench_export.py``):
  x86-64 instructions inside the step and its callees, the mean per step;
* M4: the export built with :data:`~workbench.export.build.M4_FLAGS` and newlib's ``libm``, run on
  ``qemu-system-arm -M mps2-an386`` with instruction counting (:mod:`workbench.export.m4count`):
  Thumb-2 instructions of every step, the mean and the worst step.

The budget is half the switching period at 168 MHz (a Cortex-M4F at its usual top clock) and one
instruction per cycle: 2800 instructions at 30 kHz.  Instructions are not cycles: on the M4F a
``vldr`` takes 2 cycles, a ``vfma``/``vmla`` 3, a ``vdiv``/``vsqrt`` 14, a taken branch 2-4, and flash
wait states add more at 168 MHz, so the figures are a lower bound of the time.

    python benchmarks/bench_m4.py [--json reports/sil/m4_budget.json] [--controllers pid,ann-improved]
                                  [--precisions float,double] [--no-host]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_export import count as callgrind_count  # noqa: E402

from workbench.export.build import M4_FLAGS, build_driver, tool  # noqa: E402
from workbench.export.emit import EXPORTABLE, export_c  # noqa: E402
from workbench.export.m4count import BOARD, ICOUNT_SHIFT, count_export, qemu_version  # noqa: E402
from workbench.model.plant import load_plant  # noqa: E402
from workbench.study.recorded import recorded_rows  # noqa: E402

CLOCK_HZ = 168e6


def driver_input(rows) -> str:
    """The test driver's stdin for ``rows`` (:data:`workbench.export.build.DRIVER_C`'s format)."""
    lines = [str(len(rows))]
    for r in rows:
        lines.append(f"{int(r[0])} " + " ".join(float(v).hex() for v in r[1:]))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--controllers", default=",".join(EXPORTABLE))
    ap.add_argument("--precisions", default="float,double")
    ap.add_argument("--no-host", action="store_true", help="skip the callgrind count of the host build")
    args = ap.parse_args(argv)
    plant = load_plant()
    period_s = 1.0 / plant.converter.f_sw
    budget = int(round(0.5 * period_s * CLOCK_HZ))
    gcc = subprocess.run([tool("arm-none-eabi-gcc"), "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    print(f"{BOARD} on {qemu_version()}; {gcc}; budget {budget} instructions per step (half of "
          f"{period_s * 1e6:.1f} us at {CLOCK_HZ / 1e6:g} MHz, one instruction per cycle)", flush=True)
    print(f"{'controller':13s} {'prec':6s} {'host x86-64':>12s} {'M4 mean':>9s} {'M4 worst':>9s} "
          f"{'worst us':>9s}  fits", flush=True)
    rows_out = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="wb-bench-m4-") as tmp:
        work = Path(tmp)
        for name in args.controllers.split(","):
            rows = recorded_rows(plant, name)
            stdin = driver_input(rows)
            for prec in args.precisions.split(","):
                d = export_c(name, plant, work / f"{name}-{prec}", precision=prec)
                m4 = count_export(d, rows, work=work / f"m4-{name}-{prec}")
                row = m4.summary(CLOCK_HZ)
                if not args.no_host:
                    exe = build_driver(d, work / f"drv-{name}-{prec}", opt="-O2")
                    row["host_x86_64_mean"] = callgrind_count(exe, name.replace("-", "_"), stdin, work) / m4.steps
                row["fits_half_period"] = row["m4_max"] <= budget
                rows_out.append(row)
                host = f"{row['host_x86_64_mean']:12.0f}" if "host_x86_64_mean" in row else f"{'-':>12s}"
                print(f"{name:13s} {prec:6s} {host} {row['m4_mean']:9.0f} {row['m4_max']:9d} "
                      f"{row['m4_max_us_at_clock']:9.2f}  {'yes' if row['fits_half_period'] else 'no'}", flush=True)
    wall = time.perf_counter() - t0
    if args.json:
        doc = {"generated_by": "benchmarks/bench_m4.py", "scenario": "paper-a", "board": BOARD,
               "qemu": qemu_version(), "arm_gcc": gcc, "m4_flags": list(M4_FLAGS), "icount_shift": ICOUNT_SHIFT,
               "host": platform.machine(), "clock_hz": CLOCK_HZ, "period_us": period_s * 1e6,
               "budget_instructions": budget, "wall_s": round(wall, 1),
               "counting": "M4: Thumb-2 instructions of each step call, callees included (qemu -icount, SysTick "
                           "read around each call, the harness's share subtracted); host: callgrind's inclusive "
                           "x86-64 instructions of <prefix>_step, mean per step",
               "rows": rows_out}
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
