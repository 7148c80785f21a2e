"""CLI sub-command ``sweep``: a grid of converter values, each variant an independent study, and their comparison."""

from __future__ import annotations

from pathlib import Path

from ..core.errors import ParameterError
from . import options
from .main import emit

__all__ = ["register"]


def cmd_sweep(args) -> None:
    from ..sweep import STEPS, SweepSpec, run_sweep

    if args.steps not in STEPS:
        raise ParameterError(f"--steps {args.steps!r} is unknown; allowed: {', '.join(STEPS)}")
    spec = SweepSpec(grid=Path(args.converter_grid), out=Path(args.out), steps=args.steps, fast=args.fast,
                     workers=args.workers, scheduler=args.scheduler, requirements=args.requirements,
                     force=args.force)
    path = run_sweep(spec)
    import json

    rec = json.loads((path.parent / "sweep.json").read_text())
    rows = rec["rows"]
    held = [r["variant"] for r in rows if r.get("requirements_held")]
    failed = [r["variant"] for r in rows if r.get("status") != "ok"]
    data = {"report": str(path), "json": str(path.parent / "sweep.json"),
            "plot": str(path.parent / "sweep.png") if (path.parent / "sweep.png").exists() else None,
            "variants": len(rows), "requirements_held": held, "failed": failed}
    emit(args, data, f"wrote {path} ({len(rows)} variants, {len(held)} holding every requirement"
                     + (f", {len(failed)} failed" if failed else "") + ")")


def register(sub, common) -> None:
    """Add ``sweep`` to the ``workbench`` parser."""
    sp = sub.add_parser("sweep", help="a small grid of converter values (e.g. L1 and Co at three values), each "
                                      "variant with its own PID design, compared in a table and a plot")
    options.add_input(sp, "--converter-grid", "file",
                      "grid file (TOML): [sweep] plant/converter, [grid] NAME = { values = [...], unit = \"...\" }; "
                      "see docs/sweep.md", required=True)
    options.add_out(sp, "folder", "the sweep's folder (new, empty, or an earlier sweep, which is resumed)")
    sp.add_argument("--steps", default="pid", metavar="STEPS",
                    help="what each variant runs: pid (PID design over the envelope, the paper's scenarios, "
                         "efficiency at the nominal point; default) or full (the whole study, about an hour each)")
    sp.add_argument("--fast", action="store_true", help="toy sizes: the 2 x 2 PID grid (pid), the study's --fast (full)")
    options.add_workers(sp, "variants run at once in local worker processes", "1")
    options.add_scheduler(sp, "the variants run on that cluster (its workers must see --out)")
    options.add_input(sp, "--requirements", "file", "requirements file the scenarios are judged on (default the "
                                                     "shipped one)", default=None)
    sp.add_argument("--force", action="store_true", help="rerun the finished variants and cached steps")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.set_defaults(func=cmd_sweep)
