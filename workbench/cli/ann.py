"""CLI sub-command of the ANN controller: ``train-ann`` (alias ``train``).

``workbench train-ann [--dataset DIR] --out FILE [--hidden 8x8 16x16 ...]`` trains the paper's
network on a dataset of :mod:`workbench.dataset.generate` (default: the ``default`` plan's folder,
regenerated when missing), chooses the hidden shape by validation MSE when several are given,
writes the weights file and prints the train / validation / test MSE.
"""

from __future__ import annotations

from . import options
from .main import emit, plant_from_args

__all__ = ["register"]


def cmd_train_ann(args) -> None:
    from dataclasses import replace
    from pathlib import Path

    from ..ann.network import save_weights
    from ..ann.train import TrainConfig, select_architecture
    from ..ann.workflow import dataset_for_training, finish_weights, parse_hidden
    from ..core.targets import check_output_dir, check_output_file, note_input

    plant = plant_from_args(args)
    if args.dataset and (Path(args.dataset) / "manifest.json").exists():  # a dataset, not a folder to generate into
        note_input(args.dataset, folder=True)
    check_output_file(args.out)
    if args.checkpoints is not None:  # resumed: it may hold the checkpoints of earlier runs, nothing else
        check_output_dir(args.checkpoints, CHECKPOINT_ENTRIES, command="train-ann")
    shapes = [parse_hidden(h) for h in args.hidden]
    cfg = replace(TrainConfig(batch_size=128, lr=1e-2, lr_decay=0.99, patience=40), epochs=args.epochs, seed=args.seed, d_min=plant.converter.d_min,
                  d_max=plant.converter.d_max)
    data = dataset_for_training(plant, args.dataset, plan=args.plan)
    if args.dataset:
        note_input(args.dataset, folder=True)
    sel = select_architecture(data, shapes, cfg, checkpoint_dir=args.checkpoints)
    weights = finish_weights(sel, data, plant)
    save_weights(weights, args.out)
    d = sel.to_dict()
    d.update({"out": str(args.out), "dataset": data.source, "dataset_sha256": data.sha256, "sizes": data.sizes})
    text = (f"wrote {args.out}: network {weights.architecture.label} ({sel.rule})\n"
            f"  MSE train {sel.train_mse:.3e}  validation {sel.val_mse:.3e}  test {sel.test_mse:.3e} "
            f"(test RMS duty error {d['test_rms']:.4f})")
    emit(args, d, text)


def register(subparsers, common) -> None:
    """Add ``train-ann`` to the ``workbench`` parser."""
    sp = subparsers.add_parser("train-ann", aliases=["train"], help="train the ANN duty controller on a dataset")
    common(sp)
    options.add_input(sp, "--dataset", "folder", "dataset folder (default: the default plan's, regenerated if missing; "
                                               "an empty or new folder is generated into)", default=None)
    options.add_input(sp, "--plan", "model", "plan used when the dataset must be generated (default, smoke or a file)",
                      models="plans", default="default", metavar=None)
    options.add_out(sp, "file", "weights file to write (JSON)")
    sp.add_argument("--hidden", nargs="+", default=["16x16"], help="hidden shapes to choose from, e.g. 8x8 16x16")
    sp.add_argument("--epochs", type=int, default=TrainDefaults.epochs, help="largest number of epochs")
    options.add_seed(sp, "the initial weights and the minibatch order")
    sp.add_argument("--checkpoints", type=options.output_path("--checkpoints", "folder"), default=None, metavar="DIR",
                    help="folder of per-epoch checkpoints (resumed; it may hold checkpoints only)")
    sp.set_defaults(func=cmd_train_ann)


#: What a ``--checkpoints`` folder may hold: one checkpoint per hidden shape (:func:`workbench.ann.train.select_architecture`).
CHECKPOINT_ENTRIES = {"ann_*.ckpt.npz": "file"}


class TrainDefaults:
    """Defaults shown in ``--help`` without importing torch."""

    epochs = 300
