"""CLI sub-command ``dataset``: regenerate the optimal-trajectory training set from a plan.

``workbench dataset --plan NAME-or-FILE --out DIR [--workers N]`` solves every scenario of the plan
(:mod:`workbench.dataset.plan`; built-in names ``default`` and ``smoke``), with a progress bar on
stderr (none with ``--quiet``), and writes ``DIR/dataset.npz`` and ``DIR/manifest.json`` (:mod:`workbench.dataset.generate`).
Solved trajectories are cached in ``DIR/.cache/ocp``: an interrupted run resumes.
"""

from __future__ import annotations

from . import options
from .main import emit

__all__ = ["register", "cmd_dataset"]


def cmd_dataset(args) -> None:
    from ..dataset.generate import DATASET_ENTRIES, generate_dataset
    from ..dataset.identity import TOLERANCE
    from ..dataset.plan import load_plan
    from .outputs import check_out_folder

    check_out_folder(args.out, "dataset", DATASET_ENTRIES)
    plan = load_plan(args.plan)
    if args.scheduler is not None:
        from ..core.executor import check_scheduler

        check_scheduler(args.scheduler)  # an unreachable cluster stops here, before any output
    ds, stats = generate_dataset(plan, args.out, workers=args.workers,
                                 use_cache=not args.no_cache, scheduler=args.scheduler)
    sizes = ds.manifest["sizes"]
    d = {"out": str(args.out), "plan": plan.name, "seed": plan.seed, "sha256": ds.sha256, "identity": ds.identity, "sizes": sizes,
         "run": stats.to_dict()}
    per = ", ".join(f"{k} {v['trajectories']} ({v['samples']} samples)" for k, v in sizes["per_split"].items())
    text = (f"wrote {ds.path / 'dataset.npz'}: plan '{plan.name}' (seed {plan.seed}), {sizes['samples']} samples "
            f"from {sizes['trajectories']} trajectories ({sizes['rejected']} rejected)\n"
            f"  splits: {per}\n  sha256 {ds.sha256} (exact bytes)\n  identity {ds.identity} (values to "
            f"{TOLERANCE:g} of full scale: the same on every CPU)\n"
            f"  {stats.solved} solved, {stats.cached} from cache, {stats.elapsed_s:.1f} s on {stats.workers} worker(s)")
    emit(args, d, text)


def register(subparsers, common) -> None:
    """Add ``dataset`` to the ``workbench`` parser (the plan names the plant)."""
    sp = subparsers.add_parser("dataset", help="regenerate the optimal-trajectory dataset from a plan")
    options.add_input(sp, "--plan", "model", "plan name (default, smoke) or path to a plan TOML file", models="plans",
                      required=True, metavar=None)
    options.add_out(sp, "folder", "output folder (dataset.npz, manifest.json, .cache/): new, empty, or an earlier "
                                  "dataset's, which is resumed")
    options.add_workers(sp, "worker processes", "all cores")
    options.add_scheduler(sp, "the OCPs are solved on that cluster")
    sp.add_argument("--no-cache", action="store_true", help="neither read nor write the trajectory cache")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.set_defaults(func=cmd_dataset)
