"""Instructions per controller step of the exported C (callgrind), beside the 33 us switching period.

For each exportable controller and precision: the export is linked with the test driver of
:mod:`workbench.export.build` (``-O2``, output off), fed the measurements of a closed-loop run of
the paper's scenario A (the Python controller in the switched simulation, 18000 periods: start-up
interlock, charge mode, hand-over, the voltage loop), and run under
``valgrind --tool=callgrind --toggle-collect=<prefix>_step``, which counts the instructions executed
inside the step function and everything it calls (``tanh`` of the C library included).  The count
is of x86-64 instructions on this host; a Cortex-M4F executes Thumb-2 at about one instruction per
cycle (more for a libm call's soft parts), so the count divided by the clock (168 MHz: 5600 cycles
in a 33.3 us period) is the estimate of the share of a period the controller takes.  The
Cortex-M4F code and data sizes come from ``arm-none-eabi-size`` when the cross compiler is there.

    python benchmarks/bench_export.py [--json out.json] [--controllers pid,ann-improved]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from workbench.export.build import build_driver, cross_compile, tool
from workbench.export.emit import EXPORTABLE, build_exportable, export_c
from workbench.model.plant import load_plant
from workbench.study.verify import verify


def _inputs(plant, name: str) -> tuple[str, int]:
    class Rec:
        def __init__(self, c):
            self.c, self.rows = c, []
            self.initial_duty = c.initial_duty

        def reset(self, m, d0):
            self.rows.append((0, m, d0))
            self.c.reset(m, d0)

        def step(self, m):
            self.rows.append((1, m, 0.0))
            return self.c.step(m)

    rec = Rec(build_exportable(name, plant))
    verify(plant, "paper-a", rec)
    lines = [str(len(rec.rows))]
    for kind, m, d0 in rec.rows:
        vals = (m.t_s, m.v_ref_V, m.v_out_V, m.v_pv_V, m.irradiance_W_m2, m.temperature_C, d0)
        lines.append(f"{kind} " + " ".join(float(v).hex() for v in vals))
    return "\n".join(lines) + "\n", sum(1 for r in rec.rows if r[0] == 1)


def count(exe: Path, prefix: str, stdin: str, work: Path) -> int:
    """Instructions executed inside ``<prefix>_step`` (inclusive) over the driver's run."""
    out = work / "callgrind.out"
    r = subprocess.run([tool("valgrind"), "--tool=callgrind", f"--callgrind-out-file={out}",
                        f"--toggle-collect={prefix}_step", str(exe), "quiet"], input=stdin, capture_output=True,
                       text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-500:])
    m = re.search(r"^summary:\s*(\d+)", out.read_text(), re.M) or re.search(r"^totals:\s*(\d+)", out.read_text(), re.M)
    return int(m.group(1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--controllers", default=",".join(EXPORTABLE))
    args = ap.parse_args(argv)
    plant = load_plant()
    period_us = 1e6 / plant.converter.f_sw
    rows = []
    with tempfile.TemporaryDirectory(prefix="wb-bench-export-") as tmp:
        work = Path(tmp)
        for name in args.controllers.split(","):
            stdin, steps = _inputs(plant, name)
            for prec in ("double", "float"):
                d = export_c(name, plant, work / f"{name}-{prec}", precision=prec)
                exe = build_driver(d, work / f"drv-{name}-{prec}", opt="-O2")
                n = count(exe, name.replace("-", "_"), stdin, work)
                row = {"controller": name, "precision": prec, "steps": steps, "instructions_per_step": n / steps}
                if shutil.which("arm-none-eabi-gcc") and shutil.which("arm-none-eabi-size"):
                    s = cross_compile(d, work / f"{name}-{prec}.o")
                    row.update({k: s[k] for k in ("text_bytes", "data_bytes", "bss_bytes")})
                rows.append(row)
                size = (f", M4F text {row['text_bytes']} B" if "text_bytes" in row else "")
                print(f"{name:13s} {prec:6s}: {row['instructions_per_step']:8.0f} x86-64 instructions per step "
                      f"({row['instructions_per_step'] / 168.0:5.2f} us at 1 instruction per cycle and 168 MHz; "
                      f"period {period_us:.1f} us){size}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"period_us": period_us, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
