"""CLI sub-command ``report``: the whole study on the default plant."""

from __future__ import annotations

from pathlib import Path

from . import options
from .main import emit

__all__ = ["register"]


def cmd_report(args) -> None:
    from ..core.errors import ParameterError
    from ..model.plant import load_plant
    from ..pipeline.run import REPORT_CONTROLLERS, REPORT_SCENARIOS, ReportConfig, run_report
    from ..study.registry import known_controllers
    from ..study.scenarios import load_scenario

    load_plant(args.plant)

    controllers = tuple(args.controllers.split(",")) if args.controllers else REPORT_CONTROLLERS
    unknown = [c for c in controllers if c not in known_controllers()]
    if unknown:
        raise ParameterError(f"unknown controller(s) {', '.join(unknown)}; known: {', '.join(known_controllers())}")
    scenarios = tuple(args.scenarios.split(",")) if args.scenarios else REPORT_SCENARIOS
    for s in scenarios:
        load_scenario(s)
    extra = {"out": Path(args.out)} if args.out is not None else {}
    if args.out is not None and not str(args.out).strip():
        raise ParameterError("--out '' is empty: give the report's folder")
    cfg = ReportConfig(plant=args.plant, controllers=controllers, scenarios=scenarios, force=args.force, **extra)
    path = run_report(cfg)
    emit(args, {"report": str(path)}, f"wrote {path}")


def register(sub, common) -> None:
    """Add ``report`` to the ``workbench`` parser."""
    sp = sub.add_parser("report", help="run the whole study (cached) and write reports/report.md")
    common(sp, parts=False)  # a plant of other parts is a plant file (--plant) or workbench study
    sp.add_argument("--controllers", default=None, help="comma-separated registry names (default: all four)")
    sp.add_argument("--scenarios", default=None, help="comma-separated scenario names (default: paper-a..d)")
    sp.add_argument("--out", type=options.output_path("--out", "folder"), default=None, metavar="DIR",
                    help="report folder (default: the checkout's reports/, with the shipped designs, for the default "
                         "plant only; any other folder gets its own designs in OUT/designs)")
    sp.add_argument("--force", action="store_true", help="ignore cached steps")
    sp.set_defaults(func=cmd_report)
