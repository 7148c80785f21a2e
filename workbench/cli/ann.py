"""CLI sub-command of the ANN controller: ``train-ann`` (alias ``train``).

``workbench train-ann [--dataset DIR] --out FILE [--hidden 8x8 16x16 ...]`` trains the paper's
network on a dataset of :mod:`workbench.dataset.generate` (default: the ``default`` plan's folder,
regenerated when missing), chooses the hidden shape by validation MSE when several are given,
writes the weights file and prints the train / validation / test MSE.
"""

from __future__ import annotations

from .main import emit, plant_from_args

__all__ = ["register"]


def cmd_train_ann(args) -> None:
    from dataclasses import replace
    from pathlib import Path

    from ..ann.network import save_weights
    from ..ann.train import TrainConfig, select_architecture
    from ..ann.workflow import dataset_for_training, finish_weights, parse_hidden
    from ..core.targets import check_output_file, note_input

    plant = plant_from_args(args)
    if args.dataset and (Path(args.dataset) / "manifest.json").exists():  # a dataset, not a folder to generate into
        note_input(args.dataset, folder=True)
    check_output_file(args.out)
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
    sp.add_argument("--dataset", default=None, help="dataset folder (default: the default plan's, regenerated if missing)")
    sp.add_argument("--plan", default="default", help="plan used when the dataset must be generated")
    sp.add_argument("--out", required=True, help="weights file to write (JSON)")
    sp.add_argument("--hidden", nargs="+", default=["16x16"], help="hidden shapes to choose from, e.g. 8x8 16x16")
    sp.add_argument("--epochs", type=int, default=TrainDefaults.epochs, help="largest number of epochs")
    sp.add_argument("--seed", type=int, default=0, help="seed of the initial weights and minibatch order")
    sp.add_argument("--checkpoints", default=None, help="folder of per-epoch checkpoints (resume)")
    sp.set_defaults(func=cmd_train_ann)


class TrainDefaults:
    """Defaults shown in ``--help`` without importing torch."""

    epochs = 300
