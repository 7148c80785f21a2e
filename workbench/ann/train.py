"""Training of the ANN duty controller in torch: MSE (paper eq. 6), early stopping, model selection.

* Data: :class:`TrainingData`, the paper's four inputs and the target duty per sample, split by
  trajectory into train / validation / test (:func:`load_training_data` reads the dataset of
  :mod:`workbench.dataset.generate` and checks its manifest).
* One run (:func:`train`): Adam on minibatches of the MSE between target and predicted duty
  ``MSE = 1/n sum (D_i - D^_i)^2``, the learning rate decaying exponentially per epoch, the
  validation MSE evaluated after every epoch; the weights of the best validation epoch are kept
  and training stops after ``patience`` epochs without improvement.  A checkpoint is written
  atomically (NumPy ``.npz``, no pickle) at the end of an epoch once :data:`CHECKPOINT_EVERY_S`
  have passed since the last one, and at the last epoch, so an interrupted run resumes at most
  that much earlier and ends with bit-identical weights (every epoch's minibatch order is seeded
  by its number, the optimiser's state is in the checkpoint).
* A step's gradient is written out by hand (:mod:`workbench.ann.gradients`, the same as
  autograd's to rounding, in a third of the operations) and Adam is torch's fused one.
* Repeatability on CPU: the initial weights come from ``torch.manual_seed(seed)``, the minibatch
  order of epoch ``k`` from a generator seeded with ``(seed, k)``, deterministic algorithms are
  enforced and the thread count is fixed (``TrainConfig.threads``).
* Model selection (:func:`select_architecture`): one run per candidate hidden-layer shape, the
  choice by validation MSE (the smallest network within ``tolerance`` of the best); the test set
  is evaluated once, for the chosen network only.
* :func:`torch_module`: an :class:`~workbench.ann.network.AnnWeights` as a float64 torch module (the torch
  form of the three consistent forms).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
import zipfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.optim.adam import adam as _adam

from ..core.errors import DatasetMismatch, ParameterError
from ..core.io import atomic_path
from ..core.progress import progress_bar
from .gradients import loss_and_gradients
from .network import MEMORY_INPUTS, PAPER_INPUTS, AnnArchitecture, AnnWeights, forward

log = logging.getLogger(__name__)

__all__ = ["CHECKPOINT_EVERY_S", "TrainingData", "TrainConfig", "TrainResult", "Selection", "load_training_data", "train",
           "select_architecture", "torch_module", "mse", "memory_columns"]


@dataclass(frozen=True, eq=False)
class TrainingData:
    """Network inputs and target duties, split by trajectory.

    Attributes
    ----------
    X_train, X_val, X_test : ndarray (n, len(inputs))
        Inputs in the order of ``inputs`` [V or -]: the paper's ``v_ref, v_out, v_pv, e``
        (:data:`~workbench.ann.network.PAPER_INPUTS`), from a dataset also ``d_prev, dv_out, dv_pv``
        (:data:`~workbench.ann.network.MEMORY_INPUTS`).
    y_train, y_val, y_test : ndarray (n,)
        Target duty [-].
    sha256 : str
        Checksum identifying the data (the dataset's manifest checksum, or of the arrays).
    source : str
        Where the data came from (path or description).
    inputs : tuple of str
        Input names.
    """

    X_train: np.ndarray
    y_train: np.ndarray
    X_val: np.ndarray
    y_val: np.ndarray
    X_test: np.ndarray
    y_test: np.ndarray
    sha256: str = ""
    source: str = "arrays"
    inputs: tuple = PAPER_INPUTS

    def __post_init__(self):
        n_in = len(self.inputs)
        for part in ("train", "val", "test"):
            X = np.ascontiguousarray(getattr(self, f"X_{part}"), dtype=np.float64)
            y = np.ascontiguousarray(getattr(self, f"y_{part}"), dtype=np.float64).ravel()
            if X.ndim != 2 or X.shape[1] != n_in or X.shape[0] != y.shape[0]:
                raise DatasetMismatch(f"{part} split: X {X.shape}, y {y.shape}; expected (n, {n_in}) and (n,)")
            if X.shape[0] == 0 and part != "test":
                raise DatasetMismatch(f"{part} split is empty")
            if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
                raise DatasetMismatch(f"{part} split has non-finite values")
            object.__setattr__(self, f"X_{part}", X)
            object.__setattr__(self, f"y_{part}", y)
        if not self.sha256:
            h = hashlib.sha256()
            for part in ("train", "val", "test"):
                h.update(getattr(self, f"X_{part}").tobytes())
                h.update(getattr(self, f"y_{part}").tobytes())
            object.__setattr__(self, "sha256", h.hexdigest())

    @property
    def sizes(self) -> dict:
        """Samples per split."""
        return {p: int(getattr(self, f"y_{p}").size) for p in ("train", "val", "test")}

    def with_train_samples(self, X, y, label: str) -> TrainingData:
        """A copy with extra samples in the training split only (validation and test unchanged)."""
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64).ravel()
        h = hashlib.sha256(self.sha256.encode() + X.tobytes() + y.tobytes()).hexdigest()
        return TrainingData(np.vstack([self.X_train, X]), np.concatenate([self.y_train, y]), self.X_val,
                            self.y_val, self.X_test, self.y_test, sha256=h,
                            source=f"{self.source} + {label}", inputs=self.inputs)


#: Least time between two training checkpoints [s] (written at an epoch's end; one per epoch cost
#: about 6 % of a training's time).
CHECKPOINT_EVERY_S = 5.0
TRIM_UNSETTLED_S = 0.010  #: horizon tail dropped from trajectories that end unsettled [s]
SETTLED_BAND = 0.02       #: relative band of "settled at the end of the horizon" [-]


def load_training_data(path: str | os.PathLike, *, trim_unsettled_s: float = TRIM_UNSETTLED_S) -> TrainingData:
    """The ANN inputs and targets of a dataset written by :mod:`workbench.dataset.generate`.

    The dataset's own loader checks its manifest (SHA-256, version) and raises
    :class:`~workbench.core.errors.DatasetMismatch` on any mismatch.

    Parameters
    ----------
    path : path-like
        Dataset folder.
    trim_unsettled_s : float
        A finite-horizon optimum whose output has not reached its target (within
        :data:`SETTLED_BAND`) by the end of the horizon spends the stored energy in its last
        milliseconds (the PV voltage is pulled left of the maximum-power point, the duty rises): the
        horizon's artefact, not what a controller should learn.  The dataset already solves each
        OCP ``tail_ms`` beyond its kept samples (plan setting, 15 ms by default) and drops that
        tail; of such trajectories only the part of ``trim_unsettled_s`` the plan's tail does not
        cover is dropped here (0 keeps everything).
    """
    from ..dataset import generate as ds  # the dataset module is needed only here

    data = ds.load_dataset(path)
    return _from_dataset(data, str(path), trim_unsettled_s)


def _keep_mask(data, trim_s: float) -> np.ndarray:
    a = data.arrays
    keep = np.ones(a["duty"].size, dtype=bool)
    if trim_s <= 0:
        return keep
    dt = float(data.manifest["control_interval_s"])
    plan_tail_s = float(data.manifest.get("plan", {}).get("content", {}).get("plan", {}).get("tail_ms", 15.0)) / 1000
    n_trim = int(round(max(0.0, trim_s - plan_tail_s) / dt))
    if n_trim == 0:
        return keep
    for off, n, v_fin in zip(a["traj_offset"], a["traj_length"], a["traj_v_out_final"]):
        last = off + n - 1
        target = min(a["v_ref"][last], a["v_out_max"][last])
        if abs(v_fin - target) > SETTLED_BAND * target:
            keep[max(off, last + 1 - n_trim):last + 1] = False
    return keep


def memory_columns(arrays: dict) -> np.ndarray:
    """The memory inputs ``d_prev, dv_out, dv_pv`` of every dataset sample (n, 3) [-, V, V].

    ``d_prev`` is the duty of the previous control interval (the dataset's ``duty_prev``),
    ``dv_out, dv_pv`` the change of ``v_out, v_pv`` since the previous sample of the same
    trajectory; 0 at a trajectory's first sample, where the plant rests in its initial steady state.
    """
    traj = np.asarray(arrays["traj"])
    first = np.r_[True, traj[1:] != traj[:-1]]
    cols = [np.asarray(arrays["duty_prev"], dtype=np.float64)]
    for name in ("v_out", "v_pv"):
        v = np.asarray(arrays[name], dtype=np.float64)
        dv = np.r_[0.0, np.diff(v)]
        dv[first] = 0.0
        cols.append(dv)
    return np.column_stack(cols)


def _from_dataset(data, source: str, trim_s: float = TRIM_UNSETTLED_S) -> TrainingData:
    X, y, split = data.ann_inputs(), data.target_duty(), data.split()
    X = np.column_stack([X, memory_columns(data.arrays)])
    keep = _keep_mask(data, trim_s)
    parts = {p: np.flatnonzero((split == p) & keep) for p in ("train", "val", "test")}
    # the dataset's own checksum when nothing was dropped, else one that names the trimming too
    sha = data.sha256 if keep.all() else hashlib.sha256(
        data.sha256.encode() + f"|trim_unsettled_s={trim_s!r}".encode()).hexdigest()
    return TrainingData(X[parts["train"]], y[parts["train"]], X[parts["val"]], y[parts["val"]],
                        X[parts["test"]], y[parts["test"]], sha256=sha, source=source, inputs=MEMORY_INPUTS)


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of one training run.

    Parameters
    ----------
    hidden : tuple of int
        Neurons per hidden layer.
    epochs : int
        Largest number of epochs.
    batch_size : int
        Minibatch size.
    lr : float
        Initial Adam learning rate.
    lr_decay : float
        Learning-rate factor per epoch (``lr_k = lr lr_decay^k``).
    patience : int
        Early stopping: epochs without a validation improvement before stopping.
    min_delta : float
        Relative validation improvement that counts.
    weight_decay : float
        L2 penalty of Adam.
    seed : int
        Seed of the initial weights and the minibatch order.
    threads : int
        torch intra-op threads (fixed for repeatability).
    dtype : str
        ``"float64"`` or ``"float32"`` for training (the weights file is always float64).
    d_min, d_max : float
        Output range [-] (the converter's duty limits).
    inputs : tuple of str
        Network inputs, a subset of the data's (the paper's four by default).
    """

    hidden: tuple = (16, 16)
    epochs: int = 200
    batch_size: int = 512
    lr: float = 3e-3
    lr_decay: float = 0.98
    patience: int = 25
    min_delta: float = 1e-4
    weight_decay: float = 0.0
    seed: int = 0
    threads: int = 1
    dtype: str = "float32"
    d_min: float = 0.0
    d_max: float = 0.8
    inputs: tuple = PAPER_INPUTS

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "inputs", tuple(self.inputs))
        self.architecture  # noqa: B018  (validates)
        for name, lo in (("epochs", 1), ("batch_size", 1), ("patience", 1), ("threads", 1)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ParameterError(f"{name} = {v!r} must be an integer >= {lo}")
        if not (self.lr > 0 and 0 < self.lr_decay <= 1 and self.min_delta >= 0 and self.weight_decay >= 0):
            raise ParameterError("need lr > 0, 0 < lr_decay <= 1, min_delta >= 0, weight_decay >= 0")
        if self.dtype not in ("float32", "float64"):
            raise ParameterError(f"dtype = {self.dtype!r}; allowed: 'float32', 'float64'")

    @property
    def architecture(self) -> AnnArchitecture:
        return AnnArchitecture(hidden=self.hidden, inputs=self.inputs, d_min=self.d_min, d_max=self.d_max)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["inputs"] = list(self.inputs)
        return d


@dataclass(frozen=True, eq=False)
class TrainResult:
    """Outcome of one run.

    Attributes
    ----------
    weights : AnnWeights
        The network of the best validation epoch.
    train_mse, val_mse : tuple of float
        MSE per epoch [-^2] (train: over the whole training split after the epoch).
    best_epoch : int
        Epoch (1-based) of the kept weights.
    stopped : str
        ``"early_stopping"`` or ``"max_epochs"``.
    elapsed_s : float
        Training time of all its epochs [s]: those run in this call plus, after a resume, those
        the checkpoint holds (NaN for a checkpoint that did not record it).
    resumed_from : int
        Epochs read from a checkpoint (0: a fresh run).
    """

    weights: AnnWeights
    train_mse: tuple
    val_mse: tuple
    best_epoch: int
    stopped: str
    elapsed_s: float
    resumed_from: int = 0

    @property
    def best_val_mse(self) -> float:
        return self.val_mse[self.best_epoch - 1]

    def to_dict(self) -> dict:
        return {"architecture": self.weights.architecture.label, "best_epoch": self.best_epoch,
                "epochs_run": len(self.val_mse), "stopped": self.stopped, "best_val_mse": self.best_val_mse,
                "best_train_mse": self.train_mse[self.best_epoch - 1], "elapsed_s": self.elapsed_s,
                "resumed_from": self.resumed_from, "train_mse": list(self.train_mse),
                "val_mse": list(self.val_mse)}


def mse(weights: AnnWeights, X, y, inputs=PAPER_INPUTS) -> float:
    """Mean squared duty error of a network on a set [-^2] (float64 numpy forward).

    ``X`` has the columns ``inputs`` (the paper's four by default); the network's are picked.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.size == 0:
        return math.nan
    cols = [list(inputs).index(i) for i in weights.architecture.inputs]
    return float(np.mean((forward(weights, np.asarray(X)[:, cols]) - y) ** 2))


# ---------------------------------------------------------------------------------------------
# torch form
# ---------------------------------------------------------------------------------------------

class _Net(torch.nn.Module):
    """Sigmoid MLP on normalised inputs with a scaled-sigmoid output in [d_min, d_max]."""

    def __init__(self, arch: AnnArchitecture, mean, scale, dtype):
        super().__init__()
        sizes = arch.sizes
        self.linears = torch.nn.ModuleList(torch.nn.Linear(sizes[k], sizes[k + 1], dtype=dtype)
                                           for k in range(len(sizes) - 1))
        self.register_buffer("mean", torch.tensor(np.array(mean, dtype=np.float64), dtype=dtype))
        self.register_buffer("scale", torch.tensor(np.array(scale, dtype=np.float64), dtype=dtype))
        self.d_min, self.span = float(arch.d_min), float(arch.d_max - arch.d_min)
        # the layers as a plain tuple too: slicing the ModuleList built a new one on every call
        # (a tenth of a training's time)
        self._layers = tuple(self.linears)

    def forward(self, x):  # noqa: D401  (torch API)
        h = (x - self.mean) / self.scale
        for lin in self._layers[:-1]:
            h = torch.sigmoid(lin(h))
        return self.d_min + self.span * torch.sigmoid(self._layers[-1](h))[..., 0]

    def export(self, arch: AnnArchitecture, meta: dict) -> AnnWeights:
        layers = tuple((lin.weight.detach().to(torch.float64).numpy().copy(),
                        lin.bias.detach().to(torch.float64).numpy().copy()) for lin in self.linears)
        return AnnWeights(arch, self.mean.to(torch.float64).numpy().copy(),
                          self.scale.to(torch.float64).numpy().copy(), layers, meta)


def torch_module(weights: AnnWeights, dtype=torch.float64) -> torch.nn.Module:
    """The network as a torch module (float64 by default): ``module(X) -> duty`` for X (n, n_in)."""
    arch = weights.architecture
    net = _Net(arch, weights.input_mean, weights.input_scale, dtype)
    with torch.no_grad():
        for lin, (W, b) in zip(net.linears, weights.layers):
            lin.weight.copy_(torch.tensor(np.array(W), dtype=dtype))
            lin.bias.copy_(torch.tensor(np.array(b), dtype=dtype))
    return net


# ---------------------------------------------------------------------------------------------
# one training run
# ---------------------------------------------------------------------------------------------

#: How a step computes (part of a run's key: a checkpoint of other arithmetic is not resumed).
ARITHMETIC = "gradient by hand (workbench.ann.gradients), fused Adam"


def _run_key(data: TrainingData, cfg: TrainConfig, anchors=None) -> str:
    d = {"data": data.sha256, "config": cfg.to_dict(), "arithmetic": ARITHMETIC}
    if anchors is not None:
        d["anchors"] = anchors.sha256()
    blob = json.dumps(d, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()


def _save_checkpoint(path: Path, key: str, epoch: int, net, opt, best_state, best_val, bad,
                     hist_tr, hist_va, hist_obj, elapsed_s: float) -> None:
    arrays = {"key": np.frombuffer(key.encode(), dtype=np.uint8), "epoch": np.array(epoch),
              "elapsed_s": np.array(float(elapsed_s)),
              "best_val": np.array(best_val), "bad": np.array(bad),
              "hist_train": np.array(hist_tr, dtype=np.float64), "hist_val": np.array(hist_va, dtype=np.float64),
              "hist_obj": np.array(hist_obj, dtype=np.float64)}
    for k, v in net.state_dict().items():
        arrays[f"net/{k}"] = v.numpy()
    for k, v in best_state.items():
        arrays[f"best/{k}"] = v.numpy()
    st = opt.state_dict()
    for i, s in st["state"].items():
        for name in ("step", "exp_avg", "exp_avg_sq"):
            arrays[f"opt/{i}/{name}"] = torch.as_tensor(s[name]).numpy()
    arrays["sha256"] = np.frombuffer(_checkpoint_digest(arrays).encode(), dtype=np.uint8)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _checkpoint_digest(arrays) -> str:
    """SHA-256 over a checkpoint's members (names, dtypes, shapes, bytes), the ``sha256`` member excluded."""
    h = hashlib.sha256()
    for name in sorted(k for k in arrays if k != "sha256"):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}\n".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _load_checkpoint(path: Path, key: str, net, opt):
    """Resume state from a checkpoint of the run ``key`` (None: absent or of another run).

    Raises
    ------
    DatasetMismatch
        The checkpoint is truncated, unreadable or fails its SHA-256 (edited or corrupted): it is
        never resumed, and never silently replaced.
    """
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            members = {k: z[k] for k in z.files}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise DatasetMismatch(f"checkpoint {path} is unreadable ({type(err).__name__}: {err}); "
                              "delete it to train afresh") from None
    if "sha256" not in members:  # written before checkpoints carried one: not trusted, not resumed
        log.warning("ann: checkpoint %s has no SHA-256 (an older workbench wrote it); training afresh", path)
        return None
    if bytes(members["sha256"]).decode(errors="replace") != _checkpoint_digest(members):
        raise DatasetMismatch(f"checkpoint {path} fails its SHA-256 (edited or corrupted); delete it to train afresh")
    z = members
    if bytes(z["key"]).decode() != key:
        return None
    try:
        net.load_state_dict({k[4:]: torch.from_numpy(z[k].copy()) for k in z if k.startswith("net/")})
        best = {k[5:]: torch.from_numpy(z[k].copy()) for k in z if k.startswith("best/")}
        st = opt.state_dict()
        for i in range(len(st["param_groups"][0]["params"])):
            st["state"][i] = {n: torch.from_numpy(z[f"opt/{i}/{n}"].copy()) for n in ("step", "exp_avg", "exp_avg_sq")}
        opt.load_state_dict(st)
        hist_val = list(z["hist_val"])
        hist_obj = list(z["hist_obj"]) if "hist_obj" in z else list(hist_val)
        # the training time of the epochs it holds (NaN: written before checkpoints recorded it)
        spent = float(z["elapsed_s"]) if "elapsed_s" in z else math.nan
        return (int(z["epoch"]), best, float(z["best_val"]), int(z["bad"]),
                list(z["hist_train"]), hist_val, hist_obj, spent)
    except (KeyError, ValueError, RuntimeError) as err:
        raise DatasetMismatch(f"checkpoint {path} does not match this network ({type(err).__name__}: {err}); "
                              "delete it to train afresh") from None


class _AdamStep:
    """``opt.step()`` of a fused :class:`torch.optim.Adam` for given gradients, by the functional
    :func:`torch.optim.adam.adam` on the optimiser's own state (the same kernel, the same numbers;
    without the bookkeeping of ``Optimizer.step``, which cost twice the update of these small
    networks).  The first call goes through ``opt.step()``, which creates the state."""

    def __init__(self, opt: torch.optim.Adam):
        self.opt = opt
        self.params = list(opt.param_groups[0]["params"])
        self.state = None

    def __call__(self, grads) -> None:
        g = self.opt.param_groups[0]  # looked up each time: loading a checkpoint replaces the group
        if self.state is None:
            if not all(p in self.opt.state for p in self.params):
                for p, d in zip(self.params, grads):
                    p.grad = d
                self.opt.step()
                for p in self.params:
                    p.grad = None
                return
            st = [self.opt.state[p] for p in self.params]
            self.state = ([s["exp_avg"] for s in st], [s["exp_avg_sq"] for s in st], [s["step"] for s in st])
        exp_avg, exp_avg_sq, steps = self.state
        beta1, beta2 = g["betas"]
        _adam(self.params, list(grads), exp_avg, exp_avg_sq, [], steps, foreach=False, capturable=False,
              differentiable=False, fused=True, grad_scale=None, found_inf=None, has_complex=False, amsgrad=False,
              beta1=beta1, beta2=beta2, lr=g["lr"], weight_decay=g["weight_decay"], eps=g["eps"], maximize=False)


def _eval_mse(net, X, y, chunk: int = 65536) -> float:
    with torch.no_grad():
        s = 0.0
        for i in range(0, X.shape[0], chunk):
            r = net(X[i:i + chunk]) - y[i:i + chunk]
            s += float(torch.sum(r.to(torch.float64) ** 2))
    return s / max(X.shape[0], 1)


def train(data: TrainingData, config: TrainConfig = TrainConfig(), *, checkpoint: str | os.PathLike | None = None,
          progress: bool = True, stop_after: int | None = None, label: str = "", anchors=None) -> TrainResult:
    """Train one network.

    Parameters
    ----------
    data : TrainingData
    config : TrainConfig
    anchors : workbench.ann.anchors.Anchors, optional
        Steady-state anchors: their value and slope terms are added to every minibatch's loss and
        to the validation objective that picks the kept epoch (the reported validation MSE stays
        the data's).
    checkpoint : path-like, optional
        Checkpoint file (``.npz``), written atomically every :data:`CHECKPOINT_EVERY_S` (at an
        epoch's end) and when the run stops, and resumed from when it belongs to the same data and
        configuration (otherwise ignored and overwritten).
    progress : bool
        Show the epochs' progress bar on stderr (:func:`workbench.core.progress.progress_bar`).
    stop_after : int, optional
        Stop after this many epochs in this call, as an interruption would (for tests of resume).
    label : str
        Prefix of the progress line.

    Returns
    -------
    TrainResult
    """
    cfg = config
    dtype = torch.float64 if cfg.dtype == "float64" else torch.float32
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(cfg.seed)
    arch = cfg.architecture
    missing = [i for i in cfg.inputs if i not in data.inputs]
    if missing:
        raise ParameterError(f"inputs {missing} are not in the data (it has {', '.join(data.inputs)})")
    cols = [data.inputs.index(i) for i in cfg.inputs]
    X_train, X_val = data.X_train[:, cols], data.X_val[:, cols]
    mean = X_train.mean(axis=0)
    scale = X_train.std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    net = _Net(arch, mean, scale, dtype)
    # fused: Adam's update of every parameter in one call
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
    step = _AdamStep(opt)  # its parameters W_1, b_1, W_2, ...: the order of loss_and_gradients
    Ws = [lin.weight for lin in net._layers]
    bs = [lin.bias for lin in net._layers]
    Xtr, ytr = torch.as_tensor(X_train, dtype=dtype), torch.as_tensor(data.y_train, dtype=dtype)
    Xva, yva = torch.as_tensor(X_val, dtype=dtype), torch.as_tensor(data.y_val, dtype=dtype)
    key = _run_key(data, cfg, anchors)
    ck = None if checkpoint is None else Path(checkpoint)
    start, best_state, best_val, bad, hist_tr, hist_va, hist_obj, spent = 0, None, math.inf, 0, [], [], [], 0.0
    if ck is not None and ck.exists():
        got = _load_checkpoint(ck, key, net, opt)
        if got is not None:
            start, best_state, best_val, bad, hist_tr, hist_va, hist_obj, spent = got

    agen = torch.Generator()

    def anchor_loss():  # on all anchors, by autograd (the definition the hand-written gradient follows)
        v, sl = anchors.torch_terms(net, cfg.inputs, dtype)
        return anchors.w_value * v + anchors.w_slope * sl
    resumed = start
    if best_state is None:
        best_state = {k: v.clone() for k, v in net.state_dict().items()}
    n = Xtr.shape[0]
    gen = torch.Generator()
    t0 = t_saved = time.perf_counter()
    stopped = "max_epochs"
    epoch = start
    best_name = "best" if anchors is None else "best val + anchors"
    with progress_bar(cfg.epochs, f"{label}training", enabled=progress, unit="epoch", initial=start,
                      logger=log) as bar:
        while epoch < cfg.epochs and bad < cfg.patience:
            if stop_after is not None and epoch - resumed >= stop_after:
                break
            for g in opt.param_groups:
                g["lr"] = cfg.lr * cfg.lr_decay ** epoch
            gen.manual_seed(cfg.seed * 1_000_003 + epoch)
            agen.manual_seed(cfg.seed * 1_000_033 + epoch)
            perm = torch.randperm(n, generator=gen)
            net.train()
            with torch.no_grad():  # the gradient by hand (workbench.ann.gradients), not by autograd
                for i in range(0, n, cfg.batch_size):
                    idx = perm[i:i + cfg.batch_size]
                    batch = None if anchors is None else anchors.batch(cfg.inputs, dtype, generator=agen)
                    _terms, grads = loss_and_gradients(Ws, bs, net.mean, net.scale, net.d_min, net.span, Xtr[idx],
                                                       ytr[idx], batch)
                    step(grads)
            net.eval()
            tr, va = _eval_mse(net, Xtr, ytr), _eval_mse(net, Xva, yva)
            obj = va if anchors is None else va + float(anchor_loss().detach())
            hist_tr.append(tr)
            hist_va.append(va)
            hist_obj.append(obj)
            epoch += 1
            if obj < best_val * (1.0 - cfg.min_delta):
                best_val, bad = obj, 0
                best_state = {k: v.clone() for k, v in net.state_dict().items()}
            else:
                bad += 1
            if ck is not None:
                ends = (epoch >= cfg.epochs or bad >= cfg.patience
                        or (stop_after is not None and epoch - resumed >= stop_after))
                if ends or time.perf_counter() - t_saved >= CHECKPOINT_EVERY_S:
                    _save_checkpoint(ck, key, epoch, net, opt, best_state, best_val, bad, hist_tr, hist_va, hist_obj,
                                     spent + time.perf_counter() - t0)
                    t_saved = time.perf_counter()
            bar.set_postfix_str(f"train MSE {tr:.3e}, val MSE {va:.3e}, {best_name} {best_val:.3e}", refresh=False)
            bar.update(1)
    if bad >= cfg.patience:
        stopped = "early_stopping"
    net.load_state_dict(best_state)
    best_epoch = int(np.argmin(hist_obj)) + 1 if hist_obj else 0
    # the kept state is the first epoch reaching best_val (improvements below min_delta do not count)
    best_epoch = next((k + 1 for k, v in enumerate(hist_obj) if v == best_val), best_epoch)
    meta = {"dataset_sha256": data.sha256, "dataset": data.source, "train_config": cfg.to_dict(),
            "best_epoch": best_epoch, "torch_version": torch.__version__}
    if anchors is not None:
        with torch.enable_grad():
            v, sl = anchors.torch_terms(net, cfg.inputs, dtype)
        meta["anchors"] = dict(anchors.to_dict(), value_rms=math.sqrt(float(v.detach())),
                               slope_rms=math.sqrt(float(sl.detach())) * anchors.slope_scale)
    weights = net.export(arch, meta)
    return TrainResult(weights, tuple(hist_tr), tuple(hist_va), best_epoch, stopped,
                       spent + time.perf_counter() - t0, resumed)


# ---------------------------------------------------------------------------------------------
# model selection
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Selection:
    """Model selection over hidden-layer shapes and the chosen network's test MSE.

    Attributes
    ----------
    runs : dict
        Hidden shape label (``"16x16"``) -> :class:`TrainResult`.
    chosen : str
        Label of the chosen shape.
    rule : str
        The selection rule, in words.
    train_mse, val_mse, test_mse : float
        MSE of the chosen network on each split (float64 forward) [-^2].
    """

    runs: dict
    chosen: str
    rule: str
    train_mse: float
    val_mse: float
    test_mse: float

    @property
    def result(self) -> TrainResult:
        return self.runs[self.chosen]

    @property
    def weights(self) -> AnnWeights:
        return self.result.weights

    @property
    def training_s(self) -> float:
        """Training time of every candidate [s], the epochs a checkpoint held included (a resumed or
        finished run reports the training it took, not the seconds its resumption took)."""
        return float(sum(r.elapsed_s for r in self.runs.values()))

    def to_dict(self) -> dict:
        return {"chosen": self.chosen, "rule": self.rule, "train_mse": self.train_mse, "val_mse": self.val_mse,
                "test_mse": self.test_mse, "test_rms": math.sqrt(self.test_mse) if self.test_mse >= 0 else None,
                "candidates": {k: {"n_parameters": r.weights.architecture.n_parameters, "best_val_mse": r.best_val_mse,
                                   "best_epoch": r.best_epoch, "epochs_run": len(r.val_mse), "stopped": r.stopped,
                                   "elapsed_s": r.elapsed_s} for k, r in self.runs.items()}}


def _shape_label(hidden) -> str:
    return "x".join(str(h) for h in hidden)


def _train_candidate(task) -> TrainResult:
    """One candidate's run (a module-level function: the executor's worker processes take it)."""
    data, cfg, ck, progress, anchors, label = task
    return train(data, cfg, checkpoint=ck, progress=progress, anchors=anchors, label=label)


def select_architecture(data: TrainingData, candidates, config: TrainConfig = TrainConfig(), *,
                        tolerance: float = 0.05, checkpoint_dir: str | os.PathLike | None = None,
                        progress: bool = True, anchors=None, workers: int = 1,
                        scheduler: str | None = None) -> Selection:
    """Train every candidate shape, choose by validation MSE, report the test MSE once.

    Parameters
    ----------
    data : TrainingData
    candidates : sequence of tuple of int
        Hidden-layer shapes to try, e.g. ``[(8, 8), (16, 16), (32, 32)]``.
    config : TrainConfig
        Settings shared by all runs (its ``hidden`` is replaced by each candidate).
    tolerance : float
        The chosen network is the one with the fewest parameters whose best validation MSE is
        within ``(1 + tolerance)`` of the lowest.
    checkpoint_dir : path-like, optional
        Folder of per-candidate checkpoints (resume after an interruption).
    progress : bool
        Progress on stderr.
    anchors : workbench.ann.anchors.Anchors, optional
        Passed to every run (:func:`train`).
    workers, scheduler
        The candidates' runs through :func:`workbench.core.executor.make_executor`: one after the
        other in this process (``workers = 1``, the default), on local worker processes or on a
        Dask cluster.  Each run is seeded and single-threaded on its own, so the weights are the
        same wherever it runs; in worker processes a run shows no epoch line, this process one
        line per finished candidate.  On a cluster the runs keep no checkpoints (its machines
        need not see ``checkpoint_dir``): an interrupted run starts again.
    """
    from ..core.executor import make_executor

    candidates = [tuple(int(h) for h in c) for c in candidates]
    if not candidates:
        raise ParameterError("no candidate architecture given")
    ex = make_executor(workers, scheduler)  # checks the arguments before any work
    local = ex.workers == 1 and scheduler is None
    labels = [_shape_label(h) for h in candidates]
    tasks = [(data, replace(config, hidden=hidden),
              None if checkpoint_dir is None or scheduler else Path(checkpoint_dir) / f"ann_{lab}.ckpt.npz",
              progress and local, anchors, f"[{k + 1}/{len(candidates)} {lab}] ")
             for k, (hidden, lab) in enumerate(zip(candidates, labels))]

    def done(k, r):
        if progress and not local:
            log.info("%s%s after %d epochs, best validation MSE %.3e (%.0f s)", tasks[k][5], r.stopped,
                     len(r.train_mse), r.best_val_mse, r.elapsed_s)
    try:
        results = ex.map(_train_candidate, tasks, on_result=done)
    finally:
        ex.close()
    runs = dict(zip(labels, results))
    best = min(r.best_val_mse for r in runs.values())
    ok = [lab for lab, r in runs.items() if r.best_val_mse <= best * (1.0 + tolerance)]
    chosen = min(ok, key=lambda lab: (runs[lab].weights.architecture.n_parameters, runs[lab].best_val_mse))
    w = runs[chosen].weights
    rule = (f"fewest parameters among the candidates whose best validation MSE is within "
            f"{100 * tolerance:g} % of the lowest ({best:.3e})")
    return Selection(runs, chosen, rule, mse(w, data.X_train, data.y_train, data.inputs),
                     mse(w, data.X_val, data.y_val, data.inputs), mse(w, data.X_test, data.y_test, data.inputs))
