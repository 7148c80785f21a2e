"""The training loss of the duty network and its gradient, written out by hand.

The network is :class:`workbench.ann.train._Net`: normalised inputs ``h0 = (x - mean) / scale``,
sigmoid hidden layers ``h_l = sigma(h_{l-1} W_l^T + b_l)`` and the output
``d = d_min + span sigma(h_L W_o^T + b_o)``.  Its training loss is the minibatch MSE

    L_data = 1/B sum_i (d(x_i) - y_i)^2

plus, with steady-state anchors (:class:`workbench.ann.anchors.Anchors`), their value and slope
(Sobolev) terms

    L_anchor = w_value 1/Na sum_a (d(x_a) - duty_a)^2
             + w_slope 1/(K Na) sum_{k, a} ((dd/ds_k (x_a) - t_k) / slope_scale)^2,

where ``dd/ds_k`` is the slope of the duty along the measured signal ``s_k`` (the input
direction ``u_k``; the inputs are linear in the signals).

:func:`loss_and_gradients` computes the loss and its gradient with respect to every weight and
bias in one pass: the slopes by forward-mode tangents (one per signal, a batched matrix product
per layer), then the reverse pass through both the values and the tangents.  It is what torch's
autograd computes (a double backward for the slope term), to rounding (see the tests), in about
a third of the operations (253 against 737 aten calls a step of the anchored 32x32 network): a
minibatch step of this small network is dominated by the number of torch calls, not by
arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["AnchorBatch", "loss_and_gradients"]


@dataclass(frozen=True)
class AnchorBatch:
    """Anchor points of one minibatch, in the network's inputs.

    Attributes
    ----------
    X : Tensor (Na, n_inputs)
        Network inputs at the anchors [V or -].
    duty : Tensor (Na,)
        The anchors' steady duties [-].
    U : Tensor (K, n_inputs)
        Input direction of each slope's signal (the row of the signal-to-input matrix) [-].
    target : Tensor (K,)
        Target slope of the duty along each signal [1/V].
    w_value, w_slope, slope_scale : float
        Weights of the value and slope terms [-], and the slope's scale [1/V].
    """

    X: torch.Tensor
    duty: torch.Tensor
    U: torch.Tensor
    target: torch.Tensor
    w_value: float
    w_slope: float
    slope_scale: float


def _consts(dtype, *values):
    """0-d tensors of ``values`` (a Python float in an operation with a tensor costs a conversion
    per call, twice the time of the operation itself at these sizes)."""
    key = (dtype, values)
    got = _CONSTS.get(key)
    if got is None:
        got = _CONSTS[key] = tuple(torch.tensor(v, dtype=dtype) for v in values)
        if len(_CONSTS) > 256:
            _CONSTS.pop(next(iter(_CONSTS)))
    return got


_CONSTS: dict = {}


def _forward(Ws, bs, mean, scale, X):
    """Hidden activations (input layer first) and the output sigmoid of every row."""
    h = (X - mean) / scale
    hs = [h]
    for W, b in zip(Ws[:-1], bs[:-1]):
        h = torch.sigmoid(torch.addmm(b, h, W.T))
        hs.append(h)
    so = torch.sigmoid(torch.addmm(bs[-1], h, Ws[-1].T))[:, 0]
    return hs, so


def loss_and_gradients(Ws, bs, mean, scale, d_min: float, span: float, X, y, anchors: AnchorBatch | None = None,
                       *, gradients: bool = True):
    """Minibatch loss of the duty network and its gradient (see the module docstring).

    Parameters
    ----------
    Ws, bs : sequence of Tensor
        Weights ``(n_out, n_in)`` and biases ``(n_out,)`` per layer, the output layer last (at
        least one hidden layer).
    mean, scale : Tensor (n_inputs,)
        Input normalisation [V or -].
    d_min, span : float
        Output range: ``d = d_min + span sigma(.)`` [-].
    X : Tensor (B, n_inputs)
        Inputs of the minibatch [V or -].
    y : Tensor (B,)
        Target duties [-].
    anchors : AnchorBatch, optional
        Steady-state anchors of the minibatch.
    gradients : bool
        False: the loss terms only.

    Returns
    -------
    terms : dict
        ``"data"`` (the MSE), and with anchors ``"value"`` and ``"slope"`` (unweighted) and
        ``"loss"`` (the weighted sum), as 0-d tensors.
    grads : list of Tensor or None
        Gradient of ``terms["loss"]`` for ``W_1, b_1, W_2, b_2, ...`` (the order of
        ``torch.nn.Module.parameters()`` of the network), None without ``gradients``.
    """
    nb = X.shape[0]
    L = len(Ws) - 1  # hidden layers
    if L < 1:
        raise ValueError("loss_and_gradients needs at least one hidden layer")
    dt = X.dtype
    c_dmin, c_span, c_data, c_nb = _consts(dt, float(d_min), float(span), 2.0 / nb, 1.0 / nb)
    Xall = X if anchors is None else torch.cat((X, anchors.X))
    hs, so = _forward(Ws, bs, mean, scale, Xall)
    d = torch.addcmul(c_dmin, c_span, so)
    r = d[:nb] - y
    terms = {"data": torch.dot(r, r) * c_nb}
    loss = terms["data"]
    slopes = anchors is not None and anchors.U.shape[0] > 0 and anchors.w_slope != 0.0
    if anchors is not None:
        na, K = anchors.X.shape[0], anchors.U.shape[0]
        c_wv, c_wva, c_ws, c_iss, c_gbar, c_na, c_kna = _consts(
            dt, float(anchors.w_value), 2.0 * anchors.w_value / na, float(anchors.w_slope), 1.0 / anchors.slope_scale,
            2.0 * anchors.w_slope / (anchors.slope_scale * max(K * na, 1)), 1.0 / na, 1.0 / max(K * na, 1))
        ra = d[nb:] - anchors.duty
        terms["value"] = torch.dot(ra, ra) * c_na
        loss = loss + c_wv * terms["value"]
        if not slopes:
            terms["slope"] = torch.zeros((), dtype=dt)
    ps = [h - h * h for h in hs[1:]]  # sigma' of each hidden layer
    po = so - so * so
    if slopes:
        # forward-mode tangents along each signal's input direction: zt[k] is the tangent of layer
        # k's pre-activation, (K, 1, n) for the first layer (the same for every anchor), then (K, Na, n)
        U = anchors.U / scale
        zt = [(U @ Ws[0].T)[:, None, :]]
        hts = []
        for k in range(L):
            ht = ps[k][nb:] * zt[k]
            hts.append(ht)
            zt.append(ht @ Ws[k + 1].T)
        zto = zt[L][..., 0]  # (K, Na)
        poa = po[nb:]
        g = (c_span * poa) * zto
        e = (g - anchors.target[:, None]) * c_iss
        ef = e.reshape(-1)
        terms["slope"] = torch.dot(ef, ef) * c_kna
        loss = loss + c_ws * terms["slope"]
    terms["loss"] = loss
    if not gradients:
        return terms, None

    # reverse pass: d(loss)/d(output sigmoid) of every row, then layer by layer
    dbar = c_data * r
    if anchors is not None:
        dbar = torch.cat((dbar, c_wva * ra))
    sobar = c_span * dbar
    if slopes:
        gbar = c_gbar * e  # (K, Na)
        pobar = c_span * (gbar * zto).sum(0)
        ztbar = (c_span * poa) * gbar  # (K, Na): adjoint of the output's tangent pre-activation
        sobar[nb:].add_(torch.addcmul(pobar, pobar, so[nb:], value=-2.0))  # sigma'' = sigma' (1 - 2 sigma)
    zobar = sobar * po
    grads = [None] * (2 * (L + 1))
    Wo = Ws[L]
    gW = zobar[None, :] @ hs[L]
    grads[2 * L + 1] = zobar.sum(0, keepdim=True)
    hbar = zobar[:, None] * Wo
    if slopes:
        n_L = hts[L - 1].shape[-1]
        gW = torch.addmm(gW, ztbar.reshape(1, -1), hts[L - 1].reshape(-1, n_L))
        htbar = ztbar[..., None] * Wo  # (K, Na, n_L)
    grads[2 * L] = gW
    for k in range(L - 1, -1, -1):
        s, W = hs[k + 1], Ws[k]
        sbar = hbar
        if slopes:
            sa = s[nb:]
            pbar = (htbar * zt[k]).sum(0)  # (Na, n)
            ztbar_l = ps[k][nb:] * htbar  # (K, Na, n)
            sbar[nb:].add_(torch.addcmul(pbar, pbar, sa, value=-2.0))  # sigma'' = sigma' (1 - 2 sigma)
        zbar = sbar * ps[k]
        gW = zbar.T @ hs[k]
        grads[2 * k + 1] = zbar.sum(0)
        if k > 0:
            hbar = zbar @ W
        if slopes:
            n_l = ztbar_l.shape[-1]
            if k > 0:
                gW = torch.addmm(gW, ztbar_l.reshape(-1, n_l).T, hts[k - 1].reshape(-1, hts[k - 1].shape[-1]))
                htbar = ztbar_l @ W
            else:
                gW = torch.addmm(gW, ztbar_l.sum(1).T, U)
        grads[2 * k] = gW
    return terms, grads
