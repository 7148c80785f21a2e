"""Glue of the ANN design: where the dataset comes from, the weights' metadata, the training report.

Used by ``workbench/pipeline/steps/ann_paper.py`` and ``workbench train-ann``.  Figures follow the paper: Fig. 4
(MSE per epoch, training and validation) and Fig. 5 (MSE of the training, validation and test
sets).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import numpy as np

from ..core.errors import DatasetMismatch, ModelFileError, ParameterError
from ..core.io import atomic_savefig, atomic_write_json, atomic_write_text
from ..core.paths import cache_dir, checkout_root, designs_dir
from .network import AnnWeights
from .train import TrainConfig

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_CANDIDATES", "TRAINING_CONFIG", "parse_hidden", "display_path", "default_dataset_dir", "dataset_for_training", "check_dataset_values", "finish_weights", "plot_training_curves",
           "plot_split_mse", "write_training_report"]

#: Hidden shapes the paper's network is chosen from (by validation MSE).
DEFAULT_CANDIDATES = ("8x8", "16x16", "32x32")
# Adam at 1e-2 decaying 1 % per epoch, minibatches of 128 (76 steps per epoch on the default
# dataset): the validation MSE flattens near epoch 200-300 (batches of 512 at 3e-3 stopped at
# twice the RMS error).  One thread: faster than two for networks this small, and repeatable.
TRAINING_CONFIG = TrainConfig(epochs=300, batch_size=128, lr=1e-2, lr_decay=0.99, patience=40, seed=0, threads=1,
                     dtype="float32")


def parse_hidden(text: str) -> tuple:
    """``"16x16"`` -> ``(16, 16)``."""
    try:
        shape = tuple(int(t) for t in text.lower().replace(",", "x").split("x") if t)
    except ValueError:
        raise ParameterError(f"--hidden {text!r}: expected sizes such as 16x16") from None
    if not shape or any(h < 1 for h in shape):
        raise ParameterError(f"--hidden {text!r}: expected positive sizes such as 16x16")
    return shape


def default_dataset_dir(plan: str = "default") -> Path:
    """Folder of a built-in plan's dataset: the shipped ``workbench/data/designs/dataset`` for the
    ``default`` plan (where ``workbench/pipeline/steps/dataset.py`` writes it), else ``<cache>/dataset/<plan>`` (ignored by git; a
    dataset is regenerated bit for bit from its plan)."""
    if plan == "default":
        return designs_dir() / "dataset"
    return cache_dir() / "dataset" / plan


def display_path(path) -> str:
    """``path`` relative to the checkout when it lies inside it (for reports), else as given."""
    path = Path(path)
    try:
        return str(path.resolve().relative_to(checkout_root()))
    except (ValueError, TypeError):  # outside the checkout, or no checkout
        return str(path)


def dataset_for_training(plant, path: str | os.PathLike | None = None, *, plan: str = "default",
                         workers: int | None = None):
    """The training data of a dataset folder; generated from ``plan`` when ``path`` has none.

    Parameters
    ----------
    plant : Plant
        The plant the network is trained for: the dataset's manifest must record its fingerprint.
    path : path-like, optional
        Dataset folder; default :func:`default_dataset_dir` of ``plan``.  A given folder must
        exist; when it holds no dataset, ``plan`` is generated into it.
    plan : str
        Built-in plan name or plan file used to regenerate a missing dataset.
    workers : int, optional
        Worker processes for the regeneration.

    Returns
    -------
    workbench.ann.train.TrainingData

    Raises
    ------
    ModelFileError
        A given ``path`` does not exist, or ``plan`` is unknown or invalid.
    DatasetMismatch
        The dataset's files do not match its manifest.
    DesignMismatch
        The dataset was made for another plant than ``plant``, or its manifest records none.
    """
    from ..dataset import generate as ds
    from ..dataset.plan import load_plan
    from .train import _from_dataset

    folder = Path(path) if path is not None else default_dataset_dir(plan)
    if path is not None and not folder.is_dir():
        raise ModelFileError(f"dataset folder not found: {folder} (make it with `workbench dataset --out {folder}`, "
                             "or give an existing, possibly empty, folder to generate into)")
    have = [(folder / f).exists() for f in (ds.MANIFEST_FILE, ds.DATA_FILE)]
    if any(have) and not all(have):
        there, missing = (ds.MANIFEST_FILE, ds.DATA_FILE) if have[0] else (ds.DATA_FILE, ds.MANIFEST_FILE)
        raise DatasetMismatch(f"{folder} holds {there} but no {missing}: not regenerating over it "
                              "(remove it, or regenerate with `workbench dataset`)")
    if not all(have):
        from ..model.fingerprint import check_design_plant, plant_stamp

        plan = load_plan(plan)
        check_design_plant(f"'{plan.name}'", plant_stamp(plan.plant()), plant, what="dataset plan",
                           remedy="give a plan naming this plant (--plan FILE)")
        log.info("ann: no dataset in %s; generating plan '%s' (workbench dataset)", folder, plan.name)
        ds.generate_dataset(plan, folder, workers=workers)
    _check_dataset_plant(folder, plant)
    dataset = ds.load_dataset(folder)
    check_dataset_values(dataset, plant)
    return _from_dataset(dataset, display_path(folder))


#: Relative slack on a voltage limit: the OCP's solver meets its bounds to about 1e-8.
_SLACK = 1e-6


def check_dataset_values(dataset, plant) -> None:
    """Refuse a dataset whose training columns hold values ``plant`` cannot produce.

    A dataset made for the plant by :mod:`workbench.dataset.generate` keeps within these by
    construction (the optimal-control problem bounds the duty and the output, the profiles the
    reference), so a value outside is a dataset edited or made for other limits, and a network
    trained on it would learn duties the converter cannot apply.  The limits:

    * ``duty``, ``duty_prev``: the converter's ``[d_min, d_max]`` (the generator clips the duty to them);
    * ``v_ref``, ``v_out``: ``[0, v_out_max]`` of the converter; ``e``: ``[-v_out_max, v_out_max]``
      and equal to ``v_ref - v_out``;
    * ``v_pv``: from 0 to the module's open-circuit voltage at 1500 W/m2 and -40 degC (the
      highest it presents at any irradiance and temperature the workbench accepts);
    * ``irradiance``: [0, 1500] W/m2; ``temperature_C``: [-40, 100] degC; ``R_load``: above 0.

    Voltage limits have a relative slack of 1e-6 (the solver's bound tolerance).

    Raises
    ------
    DatasetMismatch
        One line naming the column, its range and the allowed one (a NaN fails too).
    """
    from ..model.pv import characteristic

    c = plant.converter
    v_max = c.v_out_max * (1.0 + _SLACK)
    v_oc = characteristic(plant.pv, 1500.0, -40.0).v_oc_V
    where = display_path(dataset.path)
    limits = (("duty", c.d_min, c.d_max, "", "the converter's duty limits [d_min, d_max]"),
              ("duty_prev", c.d_min, c.d_max, "", "the converter's duty limits [d_min, d_max]"),
              ("v_ref", 0.0, v_max, "V", "0 to the converter's v_out_max"),
              ("v_out", 0.0, v_max, "V", "0 to the converter's v_out_max"),
              ("e", -v_max, v_max, "V", "v_ref - v_out"),
              ("v_pv", 0.0, v_oc * (1.0 + _SLACK), "V", "0 to the module's open-circuit voltage at 1500 W/m2, -40 degC"),
              ("irradiance", 0.0, 1500.0, "W/m2", "the irradiance range"),
              ("temperature_C", -40.0, 100.0, "degC", "the temperature range"),
              ("R_load", 0.0, math.inf, "ohm", "a positive load"))
    for name, lo, hi, unit, why in limits:
        a = np.asarray(dataset.arrays[name], dtype=np.float64)
        if a.size == 0:
            continue
        a_lo, a_hi = float(np.min(a)), float(np.max(a))
        bad = not (lo <= a_lo and a_hi <= hi) or (name == "R_load" and a_lo <= 0.0)
        if bad:  # NaN compares false: refused too
            open_lo, u = "(" if name == "R_load" else "[", f" {unit}" if unit else ""
            raise DatasetMismatch(f"{where}: column {name} spans [{a_lo:.9g}, {a_hi:.9g}]{u}; allowed "
                                  f"{open_lo}{lo:.9g}, {hi:.9g}]{u} ({why}, plant {plant.name})")
    a = dataset.arrays
    gap = float(np.max(np.abs(a["e"] - (a["v_ref"] - a["v_out"])), initial=0.0))
    if not gap <= _SLACK * c.v_out_max:
        raise DatasetMismatch(f"{where}: column e differs from v_ref - v_out by up to {gap:.6g} V; allowed "
                              f"{_SLACK * c.v_out_max:.6g} V (e is the error v_ref - v_out)")


def _check_dataset_plant(folder: Path, plant) -> None:
    """Refuse a dataset whose manifest records another plant than ``plant`` (or none).

    A manifest without ``plant_fingerprint`` (written before designs knew their plant) is judged by
    the fingerprint of the plant record it stores (its exact parameters).
    """
    import json

    from ..dataset.generate import MANIFEST_FILE
    from ..model.fingerprint import DESCRIPTION_KEY, FINGERPRINT_KEY, check_design_plant, record_fingerprint

    try:
        man = json.loads((folder / MANIFEST_FILE).read_text())
    except (OSError, ValueError) as err:
        raise DatasetMismatch(f"{folder / MANIFEST_FILE}: unreadable manifest ({err})") from err
    man = man if isinstance(man, dict) else {}
    if FINGERPRINT_KEY not in man and isinstance(man.get("plant"), dict):
        # a manifest written before designs knew their plant: its plant record says which plant it is
        try:
            rec = man["plant"]
            man = {FINGERPRINT_KEY: record_fingerprint(rec),
                   DESCRIPTION_KEY: (f"{rec.get('name')}: module {rec['pv'].get('name')}, converter "
                                     f"{rec['converter'].get('name')}, load {rec['load'].get('name')}")}
        except (KeyError, TypeError, ValueError, AttributeError):
            man = {}
    check_design_plant(display_path(folder), man, plant, what="dataset",
                       remedy="generate a dataset for this plant (`workbench dataset --plan FILE --out DIR`, "
                       "a plan naming this plant)")


def finish_weights(selection, data, plant=None, extra: dict | None = None) -> AnnWeights:
    """The chosen network with its training record in ``meta`` (what the weights file keeps).

    With ``plant``, ``meta`` records its name, ``plant_fingerprint`` and ``plant_description``
    (:mod:`workbench.model.fingerprint`), covered by the weights file's checksum.
    """
    w = selection.weights
    meta = dict(w.meta)
    meta.update({"selection": selection.to_dict(), "sizes": data.sizes, "dataset_sha256": data.sha256,
                 "dataset": data.source,
                 "mse": {"train": selection.train_mse, "val": selection.val_mse, "test": selection.test_mse}})
    if plant is not None:  # the plant's name, fingerprint and description (workbench.model.fingerprint)
        from ..model.fingerprint import stamped

        meta["plant"] = plant.name
        meta = stamped(meta, plant)
    if extra:
        meta.update(extra)
    return AnnWeights(w.architecture, w.input_mean, w.input_scale, w.layers, meta)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_training_curves(selection, path) -> Path:
    """Fig. 4: MSE per epoch (training and validation) of every candidate; the chosen one bold."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (lab, r) in enumerate(selection.runs.items()):
        chosen = lab == selection.chosen
        c = colors[k % len(colors)]
        ep = np.arange(1, len(r.val_mse) + 1)
        lw, alpha = (2.0, 1.0) if chosen else (1.0, 0.45)
        ax.semilogy(ep, r.train_mse, "-", color=c, lw=lw, alpha=alpha, label=f"{lab} train")
        ax.semilogy(ep, r.val_mse, "--", color=c, lw=lw, alpha=alpha, label=f"{lab} validation")
        if chosen:
            ax.plot([r.best_epoch], [r.best_val_mse], "o", color=c, ms=7, label=f"best epoch {r.best_epoch}")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE of the duty [-]")
    ax.set_title(f"MSE per epoch (chosen network {selection.weights.architecture.label})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_split_mse(selection, path) -> Path:
    """Fig. 5: MSE of the chosen network on the training, validation and test sets."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 4))
    vals = [selection.train_mse, selection.val_mse, selection.test_mse]
    bars = ax.bar(["training", "validation", "test"], vals, color=["C0", "C1", "C2"])
    for b, v in zip(bars, vals):
        ax.text(b.get_x() + b.get_width() / 2, v, f"{v:.2e}\n(RMS {math.sqrt(v):.4f})", ha="center",
                va="bottom", fontsize=8)
    ax.set_ylabel("MSE of the duty [-]")
    ax.set_ylim(0, max(vals) * 1.35)
    ax.set_title(f"MSE per set, network {selection.weights.architecture.label}")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)
    return Path(path)


def write_training_report(selection, data, out_dir, *, weights_path=None, elapsed_s=None,
                          title: str = "the paper's network") -> dict:
    """``training.json``, ``training.md``, ``mse_per_epoch.png`` (Fig. 4) and ``mse_per_set.png``
    (Fig. 5) in ``out_dir``; every number in the Markdown is read from the JSON data."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = selection.to_dict()
    d.update({"dataset": data.source, "dataset_sha256": data.sha256, "sizes": data.sizes,
              "weights_file": None if weights_path is None else str(weights_path),
              "weights_sha256": selection.weights.sha256(), "elapsed_s": elapsed_s,
              "architecture": selection.weights.architecture.label,
              "n_parameters": selection.weights.architecture.n_parameters,
              "curves": {lab: {"train_mse": list(r.train_mse), "val_mse": list(r.val_mse)}
                         for lab, r in selection.runs.items()},
              "train_config": selection.weights.meta.get("train_config"), "title": title,
              "inputs": list(selection.weights.architecture.inputs)})
    atomic_write_json(out / "training.json", d)
    plot_training_curves(selection, out / "mse_per_epoch.png")
    plot_split_mse(selection, out / "mse_per_set.png")
    atomic_write_text(out / "training.md", _training_md(d))
    return d


_INPUT_WORDS = {"v_ref": "v_ref [V]", "v_out": "v_out [V]", "v_pv": "v_pv [V]", "e": "e = v_ref - v_out [V]",
                "d_prev": "d_prev (duty of the previous control interval) [-]",
                "dv_out": "dv_out (change of v_out over it) [V]", "dv_pv": "dv_pv (change of v_pv over it) [V]"}


def _training_md(d: dict) -> str:
    rows = "\n".join(f"| {lab} | {c['n_parameters']} | {c['best_val_mse']:.3e} | {c['best_epoch']} | "
                     f"{c['epochs_run']} | {c['stopped']} | {c['elapsed_s']:.1f} |"
                     for lab, c in d["candidates"].items())
    s = d["sizes"]
    cfg = d.get("train_config") or {}
    el = "" if d.get("elapsed_s") is None else f" Total training time {d['elapsed_s']:.0f} s."
    names = d.get("inputs") or ["v_ref", "v_out", "v_pv", "e"]
    inputs = ("v_ref, v_out, v_pv, e = v_ref - v_out [V]" if names == ["v_ref", "v_out", "v_pv", "e"] else
              ", ".join(_INPUT_WORDS.get(n, n) for n in names))
    return f"""# ANN training ({d.get('title', "the paper's network")})

Dataset `{d['dataset']}` (SHA-256 `{d['dataset_sha256'][:16]}...`): {s['train']} training,
{s['val']} validation and {s['test']} test samples, split by trajectory.
Inputs {inputs}; target the optimal duty; loss MSE (paper eq. 6).
Adam, batch {cfg.get('batch_size')}, learning rate {cfg.get('lr')} x {cfg.get('lr_decay')}^epoch,
early stopping after {cfg.get('patience')} epochs without validation improvement, seed {cfg.get('seed')}.{el}

## Model selection (validation MSE)

| hidden layers | parameters | best validation MSE | best epoch | epochs run | stopped | time [s] |
|---|---:|---:|---:|---:|---|---:|
{rows}

Rule: {d['rule']}. Chosen: **{d['architecture']}** ({d['n_parameters']} parameters).

## The chosen network (Fig. 5)

| set | MSE | RMS duty error |
|---|---:|---:|
| training | {d['train_mse']:.3e} | {math.sqrt(d['train_mse']):.4f} |
| validation | {d['val_mse']:.3e} | {math.sqrt(d['val_mse']):.4f} |
| test (evaluated once) | {d['test_mse']:.3e} | {math.sqrt(d['test_mse']):.4f} |

![MSE per epoch](mse_per_epoch.png)
![MSE per set](mse_per_set.png)
"""
