"""CLI sub-command ``study``: the whole pipeline of ``workbench report`` for the user's own plant."""

from __future__ import annotations

from pathlib import Path

from ..core.errors import ParameterError
from .main import emit, plant_from_args

__all__ = ["register"]

#: Most worker processes ``--workers`` takes.
MAX_WORKERS = 64


def _workers(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        raise ParameterError(f"--workers {text!r} must be a whole number: allowed [1, {MAX_WORKERS}]") from None
    if not 1 <= value <= MAX_WORKERS:
        raise ParameterError(f"--workers {value} is out of range: allowed [1, {MAX_WORKERS}]")
    return value


def cmd_study(args) -> None:
    from ..pipeline.run import run_report
    from ..pipeline.study import StudySpec, check_study, prepare_study

    workers = _workers(args.workers)
    if not str(args.out).strip():
        raise ParameterError("--out '' is empty: give the study's folder")
    plant = plant_from_args(args)
    spec = StudySpec(out=Path(args.out), plant=args.plant, module=args.module, converter=args.converter,
                     load=args.load_file, fast=args.fast, workers=workers, scheduler=args.scheduler or None,
                     force=args.force)
    check_study(spec, plant)  # every check before anything is written
    path = run_report(prepare_study(spec, plant))
    emit(args, {"report": str(path), "out": str(path.parent)}, f"wrote {path}")


def register(sub, common) -> None:
    """Add ``study`` to the ``workbench`` parser."""
    sp = sub.add_parser("study", help="the whole pipeline (designs, dataset, ANN, scenarios, searches, report) "
                                      "for your own plant, written under --out only")
    common(sp)
    sp.add_argument("--load", dest="load_file", default=None, metavar="LOAD",
                    help="load and envelope file (models/loads name or a path), overrides the plant's")
    sp.add_argument("--out", required=True, help="the study's folder (new, empty, or an earlier study of the "
                                                 "same plant, which is resumed)")
    sp.add_argument("--fast", action="store_true", help="toy sizes (smoke dataset, one 8x8 network, small searches)")
    sp.add_argument("--workers", default=None, help="worker processes of the dataset and the searches")
    sp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="Dask scheduler tcp://host:port: the envelope searches and the dataset's OCPs run on that cluster")
    sp.add_argument("--force", action="store_true", help="ignore the study's cached steps")
    sp.set_defaults(func=cmd_study)
