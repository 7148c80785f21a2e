"""CLI sub-command ``falsify``: search the envelope for the cases where a controller misses its requirements."""

from __future__ import annotations

from pathlib import Path

from ..core.errors import ParameterError
from .main import add_design_option, design_from_args, emit, plant_from_args

__all__ = ["register"]


def _whole(name: str, low: int, high: int | None = None):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ParameterError(f"--{name} {text!r} must be a whole number") from None
        if value < low or (high is not None and value > high):
            rng = f"[{low}, {high}]" if high is not None else f">= {low}"
            raise ParameterError(f"--{name} {value} is out of range: allowed {rng}")
        return value
    return parse


def cmd_falsify(args) -> None:
    from ..study.falsify import MAX_BUDGET, falsify

    budget = _whole("budget", 1, MAX_BUDGET)(args.budget)
    workers = _whole("workers", 1, 64)(args.workers)
    seed = _whole("seed", 0)(args.seed)
    plant = plant_from_args(args)
    design = design_from_args(args)
    res = falsify(plant, args.controller, out=args.out, requirements=args.requirements, budget=budget,
                  workers=workers, seed=seed, scheduler=args.scheduler, progress=not args.json,
                  controller_options=design)
    s = res.summary()
    lines = [f"falsify {args.controller}: {s['cases']} cases ({res.ran} run now, {res.elapsed_s:.0f} s), "
             f"{s['cases_with_violation']} with a violation; wrote {Path(args.out) / 'summary.json'}"]
    for name, w in s["worst"].items():
        lines.append(f"  {name}: " + ("not judged" if w is None else
                                      f"worst margin {w['margin']:+.3f}, {s['violations'][name]} violating"))
    emit(args, s, "\n".join(lines))


def register(sub, common) -> None:
    """Add ``falsify`` to the ``workbench`` parser."""
    sp = sub.add_parser("falsify", help="search the envelope for the worst closed-loop cases of a controller")
    common(sp)
    sp.add_argument("--controller", required=True, help="controller name (see the registry)")
    sp.add_argument("--requirements", default=None, help="requirements TOML (default: the shipped one)")
    sp.add_argument("--budget", default="2000", help="number of cases to run (default 2000)")
    sp.add_argument("--workers", default="1", help="local worker processes (default 1)")
    sp.add_argument("--seed", default="0", help="seed of the search (default 0)")
    sp.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://host:port (instead of workers)")
    sp.add_argument("--out", type=Path, required=True, help="output folder (resumed when it holds cases.jsonl)")
    add_design_option(sp)
    sp.set_defaults(func=cmd_falsify)
