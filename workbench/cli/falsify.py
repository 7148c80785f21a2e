"""CLI sub-command ``falsify``: search the envelope for the cases where a controller misses its requirements.

``--out DIR`` is new, empty, or an earlier search (recognised by its ``identity.json``), which is
resumed; a folder holding anything else (a user's notes, a figure of theirs in ``figures/``) is
refused before anything is written (:func:`workbench.cli.outputs.check_out_folder`).
"""

from __future__ import annotations

from pathlib import Path

from . import options
from .main import design_from_args, emit, plant_from_args

__all__ = ["register", "falsify_entries"]


def falsify_entries() -> dict:
    """What a search folder holds (:mod:`workbench.study.falsify`): ``{name: "file" or the files of a sub-folder}``."""
    from ..study.requirements import REQUIREMENT_NAMES

    return {"identity.json": "file", "cases.jsonl": "file", "summary.json": "file", "worst.md": "file",
            "counterexamples": tuple(f"{n}.toml" for n in REQUIREMENT_NAMES),
            "figures": tuple(f"{n}.png" for n in REQUIREMENT_NAMES)}


def _budget(text: str) -> int:
    from ..study.falsify import MAX_BUDGET  # imported only when falsify runs (the parser stays light)

    return options.whole_number("--budget", 1, MAX_BUDGET)(text)


def cmd_falsify(args) -> None:
    from ..study.falsify import falsify
    from .outputs import check_out_folder

    plant = plant_from_args(args)
    design = design_from_args(args)
    check_out_folder(args.out, "falsify", falsify_entries())
    res = falsify(plant, args.controller, out=args.out, requirements=args.requirements, budget=args.budget,
                  workers=args.workers or 1, seed=args.seed, scheduler=args.scheduler, progress=not args.json,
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
    options.add_input(sp, "--requirements", "file", "requirements TOML (default: the shipped one)", default=None)
    sp.add_argument("--budget", type=_budget, default=2000, metavar="N",
                    help="number of cases to run, a whole number from 1 to workbench.study.falsify.MAX_BUDGET "
                         "(default 2000)")
    options.add_workers(sp, "local worker processes", "1")
    options.add_seed(sp, "the search")
    options.add_scheduler(sp, "the cases run on that cluster")
    options.add_out(sp, "folder", "output folder (new, empty, or an earlier search, which is resumed)")
    options.add_design(sp)
    sp.set_defaults(func=cmd_falsify)
