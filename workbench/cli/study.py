"""CLI sub-command ``study``: the whole pipeline of ``workbench report`` for the user's own plant."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import options
from .main import emit, plant_from_args

__all__ = ["register", "MAX_WORKERS"]

#: Most worker processes ``--workers`` takes (the same on every command).
MAX_WORKERS = options.MAX_WORKERS


def _not_a_resistance(text: str) -> str:
    raise options.OptionError(f"study --load {text}: --load is a load resistance [ohm] on the open-loop commands; "
                         "the study's load and envelope file is --load-file (a models/loads name or a path)")


def cmd_study(args) -> None:
    from ..pipeline.run import run_report
    from ..pipeline.study import StudySpec, check_study, prepare_study

    plant = plant_from_args(args)
    spec = StudySpec(out=Path(args.out), plant=args.plant, module=args.module, converter=args.converter,
                     load=args.load_file, fast=args.fast, workers=args.workers, scheduler=args.scheduler,
                     force=args.force)
    check_study(spec, plant)  # every check before anything is written
    path = run_report(prepare_study(spec, plant))
    emit(args, {"report": str(path), "out": str(path.parent)}, f"wrote {path}")


def register(sub, common) -> None:
    """Add ``study`` to the ``workbench`` parser."""
    sp = sub.add_parser("study", help="the whole pipeline (designs, dataset, ANN, scenarios, searches, report) "
                                      "for your own plant, written under --out only")
    common(sp)
    options.add_input(sp, "--load-file", "model", "load and envelope file (models/loads name or a path), overrides "
                                                  "the plant's", models="loads", dest="load_file", default=None,
                      metavar="LOAD")
    # --load is a resistance elsewhere: refused here with a pointer (not listed in --help)
    sp.add_argument("--load", type=_not_a_resistance, default=None, help=argparse.SUPPRESS)
    options.add_out(sp, "folder", "the study's folder (new, empty, or an earlier study of the same plant, which is "
                                  "resumed)")
    sp.add_argument("--fast", action="store_true", help="toy sizes (smoke dataset, one 8x8 network, small searches)")
    options.add_workers(sp, "worker processes of the dataset and the searches", "up to 2, 1 with --fast")
    options.add_scheduler(sp, "the envelope searches and the dataset's OCPs run on that cluster")
    sp.add_argument("--force", action="store_true", help="ignore the study's cached steps")
    sp.set_defaults(func=cmd_study)
