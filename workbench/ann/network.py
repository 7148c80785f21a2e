"""The paper's ANN duty controller: network, weights file, numpy and CasADi forms, factories.

The network of the paper (section II-B) maps the four signals ``v_ref``, ``v_out``, ``v_pv`` and
``e = v_ref - v_out`` [V] through two hidden layers with the logistic sigmoid
``s(a) = 1 / (1 + exp(-a))`` to one output, the duty ratio.  Here the output neuron is a scaled
sigmoid, so the duty stays inside the modulator's limits for any input::

    u = (x - mean) / scale                       input normalisation (stored with the weights)
    h1 = s(W1 u + b1),  h2 = s(W2 h1 + b2)
    d = d_min + (d_max - d_min) s(w3 . h2 + b3)  output normalisation (stored with the weights)

Three forms of the same function, agreeing to rounding (float64, tested to 1e-9):

* torch, for training (:mod:`workbench.ann.train`; torch is imported only there);
* numpy: :func:`forward` on batches, and :class:`FastAnn`, the per-period evaluator the
  switched simulation calls (input normalisation, the ``e`` combination and the sigmoid's
  ``0.5 + 0.5 tanh(a / 2)`` constants folded into the weights; a few microseconds per call);
* CasADi: :func:`casadi_function`, for Jacobians (linearisation, margins) and C code generation.

The weights file is JSON (no pickle): architecture, normalisation, layers and training metadata,
with the SHA-256 of the canonical payload checked on load.  The controller built on the network is
:class:`workbench.ann.controller.AnnController`; :func:`trained_ann` and :func:`improved_ann` are
the registry's factories.

Examples
--------
>>> w = random_weights(AnnArchitecture(hidden=(8, 8), d_min=0.0, d_max=0.8), seed=0)
>>> net = FastAnn(w)
>>> 0.0 <= net(250.0, 240.0, 36.0) <= 0.8
True
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import DatasetMismatch, ModelFileError, ParameterError
from ..core.io import atomic_write_text
from ..core.paths import designs_dir
from .law import net_eval as _net_eval
from .law import network_width, pack_network

__all__ = [
    "INPUT_SIGNALS", "PAPER_INPUTS", "MEMORY_INPUTS", "MEMORY_SIGNALS", "WEIGHTS_FORMAT", "WEIGHTS_VERSION", "AnnArchitecture",
    "AnnWeights", "random_weights", "forward", "FastAnn", "casadi_function", "save_weights",
    "load_weights", "DEFAULT_WEIGHTS",
    "IMPROVED_WEIGHTS", "MEMORY_WEIGHTS",
]

WEIGHTS_FORMAT = "workbench-ann"
WEIGHTS_VERSION = 1

# signals a network input may use, in the order of the fast form's input vector:
# name -> Measurement attribute (None: the controller's memory of its previous update)
_BASE = {"v_ref": "v_ref_V", "v_out": "v_out_V", "v_pv": "v_pv_V", "i_L1": "i_L1_A",
         "i_L2": "i_L2_A", "v_C1": "v_C1_V", "i_pv": "i_pv_A",
         "d_prev": None, "v_out_prev": None, "v_pv_prev": None}
#: Memory signals: the duty of the previous control update and the voltages measured then.
MEMORY_SIGNALS = ("d_prev", "v_out_prev", "v_pv_prev")
# network inputs as linear combinations of the signals
INPUT_SIGNALS: dict[str, dict[str, float]] = {name: {name: 1.0} for name in _BASE}
INPUT_SIGNALS["e"] = {"v_ref": 1.0, "v_out": -1.0}
INPUT_SIGNALS["dv_out"] = {"v_out": 1.0, "v_out_prev": -1.0}
INPUT_SIGNALS["dv_pv"] = {"v_pv": 1.0, "v_pv_prev": -1.0}
PAPER_INPUTS = ("v_ref", "v_out", "v_pv", "e")
#: The improved network's inputs: the paper's four and one control interval of memory (the duty
#: applied in the previous interval, the change of v_out and of v_pv over it).
MEMORY_INPUTS = PAPER_INPUTS + ("d_prev", "dv_out", "dv_pv")


#: The shipped weights files: the paper's network, the improved controller, the memory network.
DEFAULT_WEIGHTS = designs_dir() / "ann_weights.json"
IMPROVED_WEIGHTS = designs_dir() / "ann_improved.json"
MEMORY_WEIGHTS = designs_dir() / "ann_memory.json"


@dataclass(frozen=True)
class AnnArchitecture:
    """Shape of the network.

    Parameters
    ----------
    hidden : tuple of int
        Neurons per hidden layer (the paper has two hidden layers; any number >= 1 is accepted).
    inputs : tuple of str
        Input signals, names of :data:`INPUT_SIGNALS` [V or A]; the paper's four by default.
    d_min, d_max : float
        Range of the output duty ratio [-] (the converter's modulator limits).
    activation : str
        Hidden activation; only ``"sigmoid"`` (the paper's).
    """

    hidden: tuple = (16, 16)
    inputs: tuple = PAPER_INPUTS
    d_min: float = 0.0
    d_max: float = 0.8
    activation: str = "sigmoid"

    def __post_init__(self):
        hidden = tuple(self.hidden)
        if not hidden or any(not isinstance(h, (int, np.integer)) or isinstance(h, bool) or not 1 <= h <= 1024
                             for h in hidden):
            raise ParameterError(f"hidden = {self.hidden!r}: needs one or more layer sizes, integers in [1, 1024]")
        object.__setattr__(self, "hidden", tuple(int(h) for h in hidden))
        inputs = tuple(self.inputs)
        unknown = [n for n in inputs if n not in INPUT_SIGNALS]
        if not inputs or unknown or len(set(inputs)) != len(inputs):
            raise ParameterError(f"inputs = {self.inputs!r}: need distinct names from {', '.join(INPUT_SIGNALS)}")
        object.__setattr__(self, "inputs", inputs)
        if not (0.0 <= self.d_min < self.d_max < 1.0):
            raise ParameterError(f"duty range [{self.d_min}, {self.d_max}] must satisfy 0 <= d_min < d_max < 1")
        if self.activation != "sigmoid":
            raise ParameterError(f"activation = {self.activation!r} is unknown; allowed: 'sigmoid'")

    @property
    def sizes(self) -> tuple:
        """Layer widths from input to output."""
        return (len(self.inputs),) + self.hidden + (1,)

    @property
    def n_parameters(self) -> int:
        """Number of weights and biases."""
        s = self.sizes
        return sum(s[k + 1] * (s[k] + 1) for k in range(len(s) - 1))

    @property
    def label(self) -> str:
        """Short name such as ``4-16-16-1``."""
        return "-".join(str(n) for n in self.sizes)

    def to_dict(self) -> dict:
        return {"hidden": list(self.hidden), "inputs": list(self.inputs), "d_min": self.d_min,
                "d_max": self.d_max, "activation": self.activation}


def _frozen(a) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class AnnWeights:
    """A trained (or initial) network: architecture, normalisation, layers, metadata.

    Parameters
    ----------
    architecture : AnnArchitecture
    input_mean, input_scale : array (n_inputs,)
        Input normalisation ``u = (x - mean) / scale`` [units of each input]; ``scale > 0``.
    layers : tuple of (W, b)
        Per layer the matrix ``(n_out, n_in)`` and bias ``(n_out,)``, float64, input to output.
    meta : dict
        JSON-ready training metadata (dataset checksum, configuration, losses).
    """

    architecture: AnnArchitecture
    input_mean: np.ndarray
    input_scale: np.ndarray
    layers: tuple
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        arch = self.architecture
        n_in = len(arch.inputs)
        mean, scale = _frozen(self.input_mean).ravel(), _frozen(self.input_scale).ravel()
        if mean.shape != (n_in,) or scale.shape != (n_in,):
            raise DatasetMismatch(f"normalisation has {mean.size}/{scale.size} entries; the architecture "
                                  f"{arch.label} has {n_in} inputs")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise DatasetMismatch("normalisation must be finite with scale > 0")
        sizes = arch.sizes
        if len(self.layers) != len(sizes) - 1:
            raise DatasetMismatch(f"{len(self.layers)} layers for the architecture {arch.label} "
                                  f"({len(sizes) - 1} expected)")
        layers = []
        for k, (W, b) in enumerate(self.layers):
            W, b = _frozen(W), _frozen(b).ravel()
            if W.shape != (sizes[k + 1], sizes[k]) or b.shape != (sizes[k + 1],):
                raise DatasetMismatch(f"layer {k}: W {W.shape}, b {b.shape}; the architecture {arch.label} "
                                      f"needs W {(sizes[k + 1], sizes[k])}, b {(sizes[k + 1],)}")
            if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
                raise DatasetMismatch(f"layer {k} has non-finite weights")
            layers.append((W, b))
        object.__setattr__(self, "input_mean", mean)
        object.__setattr__(self, "input_scale", scale)
        object.__setattr__(self, "layers", tuple(layers))

    def payload(self) -> dict:
        """The JSON payload that the file's checksum covers."""
        return {"architecture": self.architecture.to_dict(),
                "normalisation": {"input_mean": self.input_mean.tolist(), "input_scale": self.input_scale.tolist(),
                                  "output": "d_min + (d_max - d_min) * sigmoid"},
                "layers": [{"W": W.tolist(), "b": b.tolist()} for W, b in self.layers],
                "meta": self.meta}

    def sha256(self) -> str:
        """SHA-256 of the canonical payload (what the weights file stores)."""
        return _digest(self.payload())


def _canonical(payload: dict) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _digest(payload: dict) -> str:
    return hashlib.sha256(_canonical(payload)).hexdigest()


def random_weights(arch: AnnArchitecture, seed: int = 0, *, input_mean=None, input_scale=None,
                   gain: float = 1.0) -> AnnWeights:
    """Random weights (uniform, ``gain`` times the Glorot bound) for tests and initialisation checks."""
    rng = np.random.default_rng(seed)
    n = len(arch.inputs)
    mean = np.zeros(n) if input_mean is None else input_mean
    scale = np.ones(n) if input_scale is None else input_scale
    sizes = arch.sizes
    layers = []
    for k in range(len(sizes) - 1):
        bound = gain * math.sqrt(6.0 / (sizes[k] + sizes[k + 1]))
        layers.append((rng.uniform(-bound, bound, (sizes[k + 1], sizes[k])),
                       rng.uniform(-bound, bound, sizes[k + 1])))
    return AnnWeights(arch, mean, scale, tuple(layers))


# ---------------------------------------------------------------------------------------------
# numpy forms
# ---------------------------------------------------------------------------------------------

_isfinite = math.isfinite


def _sigmoid(a):
    with np.errstate(over="ignore"):  # exp(-a) = inf for a << 0 gives the exact limit 0
        return 1.0 / (1.0 + np.exp(-a))


def forward(weights: AnnWeights, X) -> np.ndarray:
    """Reference numpy forward pass on a batch.

    Parameters
    ----------
    weights : AnnWeights
    X : array (n, n_inputs) or (n_inputs,)
        Network inputs in the order of ``weights.architecture.inputs`` [V or A].

    Returns
    -------
    ndarray (n,) or float
        Duty ratio [-] in ``[d_min, d_max]``.
    """
    X = np.asarray(X, dtype=np.float64)
    single = X.ndim == 1
    X = np.atleast_2d(X)
    n_in = len(weights.architecture.inputs)
    if X.shape[1] != n_in:
        raise ParameterError(f"X has {X.shape[1]} columns; the network has {n_in} inputs "
                             f"({', '.join(weights.architecture.inputs)})")
    h = (X - weights.input_mean) / weights.input_scale
    for W, b in weights.layers[:-1]:
        h = _sigmoid(h @ W.T + b)
    W, b = weights.layers[-1]
    arch = weights.architecture
    d = arch.d_min + (arch.d_max - arch.d_min) * _sigmoid(h @ W.T + b)[:, 0]
    return float(d[0]) if single else d


class FastAnn:
    """Per-sample evaluator of a network, for the once-per-period controller call.

    The input normalisation and the combination ``e = v_ref - v_out`` are folded into the first
    layer, every sigmoid is written ``s(a) = 0.5 + 0.5 tanh(a / 2)`` with the constants folded
    into the next layer, and the biases are a last column of each matrix.  A call is the compiled
    :func:`workbench.ann.law.net_eval` on those matrices: each neuron's products summed left to
    right with the bias last, and the C library's ``tanh``, a fixed sequence of IEEE operations
    on every machine (the exported C's order; ``numpy.dot`` and ``numpy.tanh`` are not: their
    kernels depend on the CPU).  Mathematically identical to :func:`forward` (they agree to
    rounding).

    Parameters
    ----------
    weights : AnnWeights

    Notes
    -----
    Call with the measured signals named by :attr:`signals` (``v_ref, v_out, v_pv`` [V] for the
    paper's inputs), in that order.  Non-finite inputs raise :class:`ParameterError`.
    """

    def __init__(self, weights: AnnWeights):
        arch = weights.architecture
        self.weights = weights
        self.signals = tuple(s for s in _BASE if any(s in INPUT_SIGNALS[i] for i in arch.inputs))
        M = np.array([[INPUT_SIGNALS[i].get(s, 0.0) for s in self.signals] for i in arch.inputs])
        W1, b1 = weights.layers[0]
        Ws = W1 / weights.input_scale                       # W1 ((M x - mean) / scale)
        A = Ws @ M
        c = b1 - Ws @ weights.input_mean
        mats, biases = [], []
        for W, b in weights.layers[1:]:
            # next layer on s = 0.5 + 0.5 t:  W s + b = 0.5 W t + (b + 0.5 W 1)
            mats.append(0.5 * A)
            biases.append(0.5 * c)
            A, c = 0.5 * W, b + 0.5 * W.sum(axis=1)
        # tanh(a/2) is taken on each hidden pre-activation, so the hidden matrices carry the 1/2;
        # each matrix gets its bias as a last column
        self._layers = []
        for Wk, bk in zip(mats, biases):
            buf = np.ones(Wk.shape[0] + 1)
            self._layers.append((np.ascontiguousarray(np.column_stack([Wk, bk])), buf[:-1], buf))
        self._w_out = np.ascontiguousarray(np.append(0.5 * A[0], 0.5 * c[0]))
        self._n = len(self.signals)
        self._lo = arch.d_min
        self._half_span = 0.5 * (arch.d_max - arch.d_min)
        self.block = pack_network(self)
        self.work_size = network_width(self)
        self._work = np.zeros(self.work_size)
        self._sig = np.zeros(self._n)

    def __call__(self, *signals: float) -> float:
        if len(signals) != self._n:
            raise ParameterError(f"FastAnn takes {self._n} signals ({', '.join(self.signals)}), got {len(signals)}")
        if not _isfinite(sum(signals)):
            raise ParameterError(f"ANN inputs must be finite: {dict(zip(self.signals, signals))}")
        x = self._sig
        x[:] = signals
        return _net_eval(self.block, 0, x, self._work)

    @property
    def memory(self) -> tuple:
        """The memory signals among :attr:`signals` (empty for the paper's network)."""
        return tuple(s for s in self.signals if s in MEMORY_SIGNALS)

    def from_measurement(self, m, **memory: float) -> float:
        """Duty [-] for a :class:`~workbench.sim.interface.Measurement` (and the memory
        signals of :attr:`memory` as keyword arguments)."""
        missing = [s for s in self.memory if s not in memory]
        if missing:
            raise ParameterError(f"this network needs the memory signals {', '.join(missing)}")
        return self(*[memory[s] if _BASE[s] is None else getattr(m, _BASE[s]) for s in self.signals])


# ---------------------------------------------------------------------------------------------
# CasADi form
# ---------------------------------------------------------------------------------------------

def casadi_function(weights: AnnWeights, *, name: str = "ann", signals: bool = False):
    """The network as a CasADi Function (SX graph), for Jacobians and C code generation.

    Parameters
    ----------
    weights : AnnWeights
    name : str
        Function name (also the C symbol of generated code).
    signals : bool
        If False (default) the input is the network's input vector ``x`` (order of
        ``architecture.inputs``); if True it is the signal vector of :class:`FastAnn`
        (``v_ref, v_out, v_pv`` for the paper's network, then any memory signals), with ``e``
        (and ``dv_out, dv_pv``) formed inside.

    Returns
    -------
    casadi.Function
        ``d = f(x)``, ``x`` a column of ``n`` inputs [V or A], ``d`` the duty [-].

    Examples
    --------
    >>> import casadi as ca
    >>> from workbench.ann.network import AnnArchitecture, casadi_function, random_weights
    >>> f = casadi_function(random_weights(AnnArchitecture(hidden=(4, 4))))
    >>> x = f.mx_in(0)   # one symbol: each call of mx_in makes a new one
    >>> J = ca.Function("J", [x], [ca.jacobian(f(x), x)])
    >>> J.size_out(0), J.nnz_out(0)   # d duty / d x: a dense row
    ((1, 4), 4)
    """
    import casadi as ca

    arch = weights.architecture
    if signals:
        names = tuple(s for s in _BASE if any(s in INPUT_SIGNALS[i] for i in arch.inputs))
        y = ca.SX.sym("y", len(names))
        x = ca.vertcat(*[sum(c * y[names.index(s)] for s, c in INPUT_SIGNALS[i].items()) for i in arch.inputs])
        arg, arg_name = y, "signals"
    else:
        x = ca.SX.sym("x", len(arch.inputs))
        arg, arg_name = x, "x"
    h = (x - ca.DM(weights.input_mean)) / ca.DM(weights.input_scale)
    sig = lambda a: 1.0 / (1.0 + ca.exp(-a))  # noqa: E731
    for W, b in weights.layers[:-1]:
        h = sig(ca.mtimes(ca.DM(W), h) + ca.DM(b))
    W, b = weights.layers[-1]
    d = arch.d_min + (arch.d_max - arch.d_min) * sig(ca.mtimes(ca.DM(W), h) + ca.DM(b))
    return ca.Function(name, [arg], [d], [arg_name], ["duty"])


# ---------------------------------------------------------------------------------------------
# weights file
# ---------------------------------------------------------------------------------------------

def save_weights(weights: AnnWeights, path: str | os.PathLike) -> Path:
    """Write the weights file (JSON, atomic) with the SHA-256 of its payload.

    Floats are written by Python's shortest round-trip representation, so loading returns the
    identical float64 values.
    """
    payload = weights.payload()
    doc = {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "sha256": _digest(payload), "payload": payload}
    return atomic_write_text(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")


#: SHA-256 of the bytes of weights files whose payload checksum was verified (the canonical JSON
#: of a payload costs more than its parsing: a falsification search loads the file once per case).
_VERIFIED: set = set()


def load_weights(path: str | os.PathLike, *, expect: AnnArchitecture | None = None) -> AnnWeights:
    """Read a weights file written by :func:`save_weights` (plain JSON, no pickle).

    Parameters
    ----------
    path : path-like
    expect : AnnArchitecture, optional
        Raise unless the file's architecture equals this one.

    Raises
    ------
    ModelFileError
        Missing or unreadable file, not JSON.
    DatasetMismatch
        Wrong format or version, SHA-256 mismatch (edited or corrupted file), shapes that do not
        match the stored architecture, or an architecture other than ``expect``.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
        doc = json.loads(raw.decode("utf-8"))
    except FileNotFoundError as err:
        raise ModelFileError(f"weights file {path} does not exist (train one: workbench train-ann)") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ModelFileError(f"weights file {path} is not readable JSON: {err}") from err
    if not isinstance(doc, dict) or doc.get("format") != WEIGHTS_FORMAT:
        raise DatasetMismatch(f"{path} is not a {WEIGHTS_FORMAT} weights file")
    if doc.get("version") != WEIGHTS_VERSION:
        raise DatasetMismatch(f"{path}: weights format version {doc.get('version')!r}; this workbench reads "
                              f"version {WEIGHTS_VERSION}")
    payload = doc.get("payload")
    if not isinstance(payload, dict):
        raise DatasetMismatch(f"{path}: no payload")
    file_digest = hashlib.sha256(raw).digest()
    if file_digest not in _VERIFIED:  # the payload's checksum, once per distinct file content
        try:
            digest = _digest(payload)
        except (TypeError, ValueError) as err:
            raise DatasetMismatch(f"{path}: payload is not canonical JSON ({err})") from err
        if digest != doc.get("sha256"):
            raise DatasetMismatch(f"{path}: SHA-256 mismatch (file {str(doc.get('sha256'))[:12]}..., "
                                  f"content {digest[:12]}...): the weights were edited or corrupted")
        if len(_VERIFIED) >= 64:
            _VERIFIED.clear()
        _VERIFIED.add(file_digest)
    try:
        a = payload["architecture"]
        arch = AnnArchitecture(hidden=tuple(a["hidden"]), inputs=tuple(a["inputs"]), d_min=float(a["d_min"]),
                               d_max=float(a["d_max"]), activation=a["activation"])
        norm = payload["normalisation"]
        layers = tuple((np.array(L["W"], dtype=np.float64), np.array(L["b"], dtype=np.float64))
                       for L in payload["layers"])
        weights = AnnWeights(arch, norm["input_mean"], norm["input_scale"], layers, payload.get("meta", {}))
    except (KeyError, TypeError, ValueError, ParameterError) as err:
        if isinstance(err, DatasetMismatch):
            raise DatasetMismatch(f"{path}: {err}") from err
        raise DatasetMismatch(f"{path}: malformed payload ({type(err).__name__}: {err})") from err
    if expect is not None and arch != expect:
        raise DatasetMismatch(f"{path}: architecture {arch} differs from the expected {expect}")
    return weights

