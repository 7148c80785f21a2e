"""Steady-state anchors: equilibria and a local feedback law the network is trained to hold.

An imitation-trained duty network reproduces the optimal trajectories but nothing shapes its
loop near the equilibria, where the data are sparse: the paper's network settles with a
steady-state error and its linearised loop has a few degrees of phase margin (its sensitivity to
``v_out`` even has the wrong sign at some points).  Anchors add two terms to the MSE of the data
(paper eq. 6), at steady operating points over the envelope:

* value: the network's duty at ``v_out = v_ref`` (the plant's steady state there) is the steady
  duty ``d_ss`` -> no steady-state error where it holds;
* slope (Sobolev training): the network's gradient with respect to the measured signals is a
  chosen stabilising local law, here ``dd/dv_out = -k_p`` and ``dd/dv_pv = 0`` (a proportional
  output feedback whose margins over the envelope are checked by :mod:`workbench.tuning.margins`),
  ``dd/dv_ref`` left to the data (the large-signal reference response).

Loss of a run with anchors::

    MSE_data + w_value mean_a (f(s_a) - d_ss,a)^2 + w_slope mean_a,j ((df/ds_j(s_a) - g_j) / g_scale)^2

with ``s`` the signal vector of :class:`workbench.ann.network.FastAnn` (the network's inputs are linear
combinations of it, :data:`workbench.ann.network.INPUT_SIGNALS`).  The margins of the trained network are
then measured like any other controller's (:mod:`workbench.ann.analysis`); the anchors are a
training target, not a claim.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from ..core.errors import ParameterError
from ..core.validation import check_range
from .network import INPUT_SIGNALS

__all__ = ["Anchors", "steady_anchors", "input_matrix"]


def input_matrix(inputs, signals) -> np.ndarray:
    """``M`` (n_inputs, n_signals) with ``x = M s`` (:data:`~workbench.ann.network.INPUT_SIGNALS`)."""
    return np.array([[INPUT_SIGNALS[i].get(s, 0.0) for s in signals] for i in inputs], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Anchors:
    """Anchor points with their target duty and target slopes.

    Attributes
    ----------
    signals : tuple of str
        Names of the signal vector (``v_ref, v_out, v_pv`` for the paper's network).
    S : ndarray (m, n_signals)
        Signal values at the anchors [V].
    duty : ndarray (m,)
        Target duty [-].
    slopes : dict
        Signal name -> target ``dd/ds`` [1/V] at every anchor.
    slope_scale : float
        Scale of the slope error in the loss [1/V].
    w_value, w_slope : float
        Weights of the two terms [-].
    per_batch : int or None
        Anchors drawn (without replacement, seeded per step) for each minibatch; None: all.
    """

    signals: tuple
    S: np.ndarray
    duty: np.ndarray
    slopes: dict
    slope_scale: float = 1e-3
    w_value: float = 1.0
    w_slope: float = 1.0
    per_batch: int | None = None

    def __post_init__(self):
        S = np.ascontiguousarray(self.S, dtype=np.float64)
        d = np.ascontiguousarray(self.duty, dtype=np.float64).ravel()
        if S.ndim != 2 or S.shape[1] != len(self.signals) or S.shape[0] != d.size or d.size == 0:
            raise ParameterError(f"anchors: S {S.shape} and duty {d.shape} do not match {len(self.signals)} signals")
        if not (np.all(np.isfinite(S)) and np.all(np.isfinite(d))):
            raise ParameterError("anchors must be finite")
        unknown = [k for k in self.slopes if k not in self.signals]
        if unknown:
            raise ParameterError(f"anchor slopes for {unknown}: not among the signals {self.signals}")
        check_range("slope_scale", self.slope_scale, 0.0, None, "1/V", low_inclusive=False)
        check_range("w_value", self.w_value, 0.0, None)
        check_range("w_slope", self.w_slope, 0.0, None)
        if self.per_batch is not None:
            if isinstance(self.per_batch, bool) or not isinstance(self.per_batch, int) or self.per_batch < 1:
                raise ParameterError(f"per_batch = {self.per_batch!r} must be a positive integer or None")
        object.__setattr__(self, "S", S)
        object.__setattr__(self, "duty", d)
        object.__setattr__(self, "slopes", {k: float(v) for k, v in self.slopes.items()})
        object.__setattr__(self, "_tensors", {})  # torch forms per (inputs, dtype), see torch_terms

    @property
    def n(self) -> int:
        return int(self.duty.size)

    def sha256(self) -> str:
        """Checksum of the anchors and their weights (part of a training run's key)."""
        h = hashlib.sha256(repr((self.signals, sorted(self.slopes.items()), self.slope_scale, self.w_value,
                                 self.w_slope, self.per_batch)).encode())
        h.update(self.S.tobytes())
        h.update(self.duty.tobytes())
        return h.hexdigest()

    def to_dict(self) -> dict:
        """JSON-ready summary (not the points)."""
        return {"n": self.n, "signals": list(self.signals), "slopes": self.slopes, "slope_scale": self.slope_scale,
                "w_value": self.w_value, "w_slope": self.w_slope, "per_batch": self.per_batch,
                "sha256": self.sha256()}

    def batch(self, inputs, dtype, generator=None):
        """The anchors of one minibatch as a :class:`workbench.ann.gradients.AnchorBatch` (in the
        network's ``inputs``): :attr:`per_batch` of them drawn with ``generator`` when both are
        given (the same draw as :meth:`torch_terms`), else all."""
        import torch

        from .gradients import AnchorBatch

        MT, _S, duty, cols, target = self._torch(inputs, dtype)
        key = ("batch", tuple(inputs), dtype)
        if key not in self._tensors:  # the network's inputs at every anchor, and the slopes' directions
            self._tensors[key] = (torch.as_tensor(self.S @ input_matrix(inputs, self.signals).T, dtype=dtype), MT[cols])
        X, U = self._tensors[key]
        if generator is not None and self.per_batch is not None and self.per_batch < self.n:
            idx = torch.randperm(self.n, generator=generator)[:self.per_batch]
            X, duty = X[idx], duty[idx]
        w_slope = self.w_slope if self.slopes else 0.0
        return AnchorBatch(X, duty, U, target, self.w_value, w_slope, self.slope_scale)

    def _torch(self, inputs, dtype):
        import torch

        key = (tuple(inputs), dtype)
        if key not in self._tensors:  # converted once per training, not once per minibatch
            self._tensors[key] = (torch.as_tensor(input_matrix(inputs, self.signals), dtype=dtype).T,
                                  torch.as_tensor(self.S, dtype=dtype), torch.as_tensor(self.duty, dtype=dtype),
                                  [self.signals.index(k) for k in self.slopes],
                                  torch.as_tensor([self.slopes[k] for k in self.slopes], dtype=dtype))
        return self._tensors[key]

    def torch_terms(self, net, inputs, dtype, generator=None):
        """``(value_mse, slope_loss)`` of a torch module on these anchors (differentiable); on
        :attr:`per_batch` of them drawn with ``generator`` when both are given, else on all."""
        import torch

        MT, S, duty, cols, target = self._torch(inputs, dtype)
        if generator is not None and self.per_batch is not None and self.per_batch < self.n:
            idx = torch.randperm(self.n, generator=generator)[:self.per_batch]
            S, duty = S[idx], duty[idx]
        S = S.clone().requires_grad_(True)
        d = net(S @ MT)
        value = torch.mean((d - duty) ** 2)
        if not self.slopes or self.w_slope == 0.0:
            return value, torch.zeros((), dtype=dtype)
        (g,) = torch.autograd.grad(d.sum(), S, create_graph=True)
        slope = torch.mean(((g[:, cols] - target) / self.slope_scale) ** 2)
        return value, slope


def steady_anchors(plant, *, kp: float, v_pv_slope: float | None = None, irradiances=None, v_refs=None, load_factors=(0.5, 0.7, 1.0, 1.4, 2.0),
                   slope_scale: float = 1e-3, w_value: float = 1.0, w_slope: float = 1.0,
                   per_batch: int | None = None, temperatures=None) -> Anchors:
    """Anchors at the reachable steady operating points of an envelope grid (paper's signals).

    Parameters
    ----------
    plant : Plant
    kp : float
        Proportional output feedback of the local law [1/V] (``dd/dv_out = -kp``).
    v_pv_slope : float or None
        Target ``dd/dv_pv`` [1/V]; None leaves it to the values (along the anchors the steady duty
        itself falls with ``v_pv``, so a fixed slope conflicts with the value targets).
    irradiances, v_refs : array_like, optional
        Grid [W/m2], [V]; default 17 x 16 values over the envelope.
    load_factors : sequence of float
        Load over nominal [-].
    slope_scale, w_value, w_slope, per_batch
        See :class:`Anchors`.
    temperatures : sequence of float, optional
        Cell temperatures [degC] (default: the plant's default only).  The steady duty at given
        ``v_ref`` and ``v_pv`` is the converter's, whatever the temperature, but a hot or cold
        module puts ``v_pv`` where a network trained at 25 degC has never been; anchors there
        teach it the steady duty and the local law at those PV voltages too.
    """
    from ..model.operating import operating_point

    check_range("kp", kp, 0.0, 1.0, "1/V")
    env = plant.load
    G = np.linspace(env.irradiance_min, env.irradiance_max, 17) if irradiances is None else irradiances
    V = np.linspace(env.v_ref_min, env.v_ref_max, 16) if v_refs is None else v_refs
    T = (env.temperature_C,) if temperatures is None else tuple(float(t) for t in temperatures)
    rows = []
    for t in T:
        for g in G:
            for v in V:
                for f in load_factors:
                    op = operating_point(plant, float(g), float(v), temperature_C=t, R_load=env.R_load * float(f))
                    if op.feasible:
                        rows.append((float(v), op.v_out_V, op.v_pv_V, op.duty))
    if not rows:
        raise ParameterError("no reachable operating point on the anchor grid")
    arr = np.array(rows)
    slopes = {"v_out": -kp} if v_pv_slope is None else {"v_out": -kp, "v_pv": float(v_pv_slope)}
    return Anchors(("v_ref", "v_out", "v_pv"), arr[:, :3], arr[:, 3], slopes,
                   slope_scale=slope_scale, w_value=w_value, w_slope=w_slope, per_batch=per_batch)
