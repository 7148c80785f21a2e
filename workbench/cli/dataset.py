"""CLI sub-command ``dataset``: regenerate the optimal-trajectory training set from a plan.

``workbench dataset --plan NAME-or-FILE --out DIR [--workers N]`` solves every scenario of the plan
(:mod:`workbench.dataset.plan`; built-in names ``default`` and ``smoke``), with a progress bar on
stderr (none with ``--quiet``), and writes ``DIR/dataset.npz`` and ``DIR/manifest.json`` (:mod:`workbench.dataset.generate`).
Solved trajectories are cached in ``DIR/.cache/ocp``: an interrupted run resumes.
"""

from __future__ import annotations

from .main import emit

__all__ = ["register", "cmd_dataset"]


def cmd_dataset(args) -> None:
    from ..core.errors import ParameterError
    from ..dataset.generate import check_dataset_dir, generate_dataset
    from ..dataset.identity import TOLERANCE
    from ..dataset.plan import load_plan

    if args.workers is not None and not 1 <= args.workers <= 256:
        raise ParameterError(f"--workers = {args.workers} is out of range: allowed [1, 256]")
    check_dataset_dir(args.out)
    plan = load_plan(args.plan)
    if args.scheduler:
        from ..core.executor import check_scheduler

        check_scheduler(args.scheduler)  # an unreachable cluster stops here, before any output
    ds, stats = generate_dataset(plan, args.out, workers=args.workers,
                                 use_cache=not args.no_cache, scheduler=args.scheduler or None)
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
    sp.add_argument("--plan", required=True, help="plan name (default, smoke) or path to a plan TOML file")
    sp.add_argument("--out", required=True, help="output folder (dataset.npz, manifest.json, .cache/)")
    sp.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    sp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="Dask scheduler tcp://host:port: the OCPs are solved on that cluster (instead of workers)")
    sp.add_argument("--no-cache", action="store_true", help="neither read nor write the trajectory cache")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.set_defaults(func=cmd_dataset)
