"""The hand-written loss gradient of the duty network against torch's autograd and finite differences."""

import numpy as np
import pytest
import torch

from workbench.ann.anchors import Anchors
from workbench.ann.gradients import loss_and_gradients
from workbench.ann.network import PAPER_INPUTS, AnnArchitecture
from workbench.ann.train import _Net

SIGNALS = ("v_ref", "v_out", "v_pv")


def _problem(hidden, seed, *, w_value=30.0, w_slope=1e-3, slopes=None, per_batch=16):
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    arch = AnnArchitecture(hidden=hidden, inputs=PAPER_INPUTS, d_min=0.05, d_max=0.8)
    X = rng.normal(size=(40, 4)) * [20, 20, 5, 3] + [250, 250, 30, 0]
    net = _Net(arch, X.mean(0), X.std(0), torch.float64)
    y = torch.as_tensor(rng.uniform(0.2, 0.7, 40))
    S = rng.normal(size=(25, 3)) * [20, 20, 3] + [250, 250, 30]
    slopes = {"v_out": -0.0015, "v_pv": 0.0} if slopes is None else slopes
    anc = Anchors(SIGNALS, S, rng.uniform(0.3, 0.6, 25), slopes, 1e-3, w_value, w_slope, per_batch)
    return net, torch.as_tensor(X), y, anc


def _hand(net, X, y, batch):
    Ws = [lin.weight.detach() for lin in net._layers]
    bs = [lin.bias.detach() for lin in net._layers]
    return loss_and_gradients(Ws, bs, net.mean, net.scale, net.d_min, net.span, X, y, batch)


def _autograd(net, X, y, anc, generator):
    net.zero_grad()
    loss = torch.mean((net(X) - y) ** 2)
    if anc is not None:
        v, sl = anc.torch_terms(net, PAPER_INPUTS, torch.float64, generator=generator)
        loss = loss + anc.w_value * v + anc.w_slope * sl
    loss.backward()
    return float(loss.detach()), [p.grad.clone() for p in net.parameters()]


@pytest.mark.parametrize("hidden", [(5,), (8, 8), (4, 6, 3)])
@pytest.mark.parametrize("terms", ["data", "value", "slope", "all"])
def test_gradient_equals_autograd(hidden, terms):
    w = {"data": (0.0, 0.0), "value": (30.0, 0.0), "slope": (0.0, 1.0), "all": (30.0, 0.1)}[terms]
    net, X, y, anc = _problem(hidden, 3, w_value=w[0], w_slope=w[1])
    use = None if terms == "data" else anc
    g1, g2 = torch.Generator(), torch.Generator()
    g1.manual_seed(5)
    g2.manual_seed(5)  # the same draw of anchors for both
    ref_loss, ref = _autograd(net, X, y, use, g1)
    batch = None if use is None else anc.batch(PAPER_INPUTS, torch.float64, generator=g2)
    out, grads = _hand(net, X, y, batch)
    assert float(out["loss"]) == pytest.approx(ref_loss, rel=1e-12)
    assert len(grads) == len(ref)
    for g, r in zip(grads, ref):
        assert g.shape == r.shape
        assert float((g - r).abs().max()) <= 1e-11 * float(r.abs().max()) + 1e-300
    if terms == "slope":  # the slope term is not negligible: the check above tests it
        assert float(out["slope"]) > 10 * float(out["data"])


def test_gradient_against_finite_differences():
    """Independent of autograd: central differences of the loss along each weight."""
    net, X, y, anc = _problem((6, 4), 7, per_batch=None)
    batch = anc.batch(PAPER_INPUTS, torch.float64)
    _, grads = _hand(net, X, y, batch)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        for p, g in zip(net.parameters(), grads):
            flat = p.view(-1)
            for i in rng.choice(flat.numel(), size=min(4, flat.numel()), replace=False):
                h = 1e-6
                old = float(flat[i])
                flat[i] = old + h
                lp = float(_hand(net, X, y, batch)[0]["loss"])
                flat[i] = old - h
                lm = float(_hand(net, X, y, batch)[0]["loss"])
                flat[i] = old
                fd = (lp - lm) / (2 * h)
                assert float(g.view(-1)[i]) == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_no_slopes_and_float32():
    net, X, y, anc = _problem((8, 8), 11, slopes={})
    batch = anc.batch(PAPER_INPUTS, torch.float64)
    out, grads = _hand(net, X, y, batch)
    assert float(out["slope"]) == 0.0
    ref_loss, ref = _autograd(net, X, y, anc, None)
    assert float(out["loss"]) == pytest.approx(ref_loss, rel=1e-12)
    # float32 (the training's dtype): the same gradient to float32 rounding
    net32 = _Net(net_arch(net), net.mean.numpy(), net.scale.numpy(), torch.float32)
    net32.load_state_dict({k: v.to(torch.float32) for k, v in net.state_dict().items()})
    b32 = anc.batch(PAPER_INPUTS, torch.float32)
    _, g32 = _hand(net32, X.to(torch.float32), y.to(torch.float32), b32)
    for g, r in zip(g32, grads):
        assert g.dtype == torch.float32
        assert float((g.double() - r).abs().max()) <= 1e-4 * float(r.abs().max())


def net_arch(net):
    sizes = [net._layers[0].in_features] + [lin.out_features for lin in net._layers]
    return AnnArchitecture(hidden=tuple(sizes[1:-1]), inputs=PAPER_INPUTS, d_min=net.d_min, d_max=net.d_min + net.span)


def test_needs_a_hidden_layer():
    W = [torch.zeros(1, 4, dtype=torch.float64)]
    b = [torch.zeros(1, dtype=torch.float64)]
    with pytest.raises(ValueError, match="hidden layer"):
        loss_and_gradients(W, b, torch.zeros(4, dtype=torch.float64), torch.ones(4, dtype=torch.float64), 0.0, 1.0,
                           torch.zeros(3, 4, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
