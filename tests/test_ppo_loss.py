"""The fused PPO loss against the same loss in plain torch ops, and the gradient clip."""

from __future__ import annotations

import pytest
import torch

from uavflow.agents.base import LOG_SQRT_2PI, gaussian_logp
from uavflow.agents.optim import clip_grad_norm
from uavflow.agents.ppo_loss import METRICS, PPOCoefficients, ppo_loss


def ppo_loss_reference(mean, std, value, action, logp_old, adv, ret, mask,
                       coef: PPOCoefficients) -> tuple[torch.Tensor, dict[str, float]]:
    """:func:`ppo_loss` in plain torch ops (the implementation before the fused one): the
    differentiable loss and the same metrics."""
    denom = mask.sum().clamp_min(1.0)
    if coef.normalize_advantages:
        mu = (adv * mask).sum() / denom
        sd = (((adv - mu) ** 2 * mask).sum() / denom).sqrt()
        adv = (adv - mu) / (sd + 1e-8)
    logp = gaussian_logp(action, mean, std)
    log_ratio = logp - logp_old
    ratio = log_ratio.exp()
    surrogate = torch.min(ratio * adv, ratio.clamp(1 - coef.clip, 1 + coef.clip) * adv)
    policy_loss = -(surrogate * mask).sum() / denom
    value_loss = (((value - ret) ** 2) * mask).sum() / denom
    entropy = ((0.5 + LOG_SQRT_2PI + std.log()).sum(-1) * mask).sum() / denom
    loss = policy_loss + coef.value_coef * value_loss - coef.entropy_coef * entropy
    with torch.no_grad():
        metrics = {"loss": float(loss), "policy_loss": float(policy_loss),
                   "value_loss": float(value_loss), "entropy": float(entropy),
                   "approx_kl": float((((ratio - 1) - log_ratio) * mask).sum() / denom),
                   "clip_frac": float((((ratio - 1).abs() > coef.clip).float() * mask).sum()
                                      / denom),
                   "std": float((std.mean(-1) * mask).sum() / denom)}
    return loss, metrics


def _minibatch(seed: int, shape=(16, 80), act_dim: int = 2, spread: float = 0.3):
    g = torch.Generator().manual_seed(seed)
    mean = torch.randn(*shape, act_dim, generator=g, requires_grad=True)
    std = (torch.rand(*shape, act_dim, generator=g) * 0.5 + 0.05).requires_grad_()
    value = torch.randn(*shape, generator=g, requires_grad=True)
    action = mean.detach() + std.detach() * torch.randn(*shape, act_dim, generator=g)
    # old log-probabilities spread around the new ones: ratios on both sides of the clip range
    logp_old = (gaussian_logp(action, mean.detach(), std.detach())
                + spread * torch.randn(*shape, generator=g))
    adv = 3 * torch.randn(*shape, generator=g) + 0.5
    ret = torch.randn(*shape, generator=g)
    mask = (torch.rand(*shape, generator=g) > 0.15).float()
    return mean, std, value, action, logp_old, adv, ret, mask


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("shape", [(16, 80), (1280,)])
def test_loss_metrics_and_gradient_match_torch(normalize, shape):
    mean, std, value, action, logp_old, adv, ret, mask = _minibatch(1, shape)
    coef = PPOCoefficients(0.2, 0.5, 0.01, normalize)
    metrics, grads = ppo_loss(mean, std, value, action, logp_old, adv, ret, mask, coef)
    loss, ref = ppo_loss_reference(mean, std, value, action, logp_old, adv, ret, mask, coef)
    ref_grads = torch.autograd.grad(loss, (mean, std, value))
    assert set(metrics) == {"loss", *METRICS}
    assert 0.2 < ref["clip_frac"] < 0.8  # both branches of the surrogate are exercised
    for k in ref:  # float64 sums against torch's float32 ones
        assert metrics[k] == pytest.approx(ref[k], rel=1e-5, abs=1e-7), k
    for mine, theirs in zip(grads, ref_grads, strict=True):
        assert mine.shape == theirs.shape and mine.dtype == torch.float32
        torch.testing.assert_close(mine, theirs, rtol=1e-4, atol=1e-6 * theirs.abs().max())


def test_backward_through_the_gradient_reaches_the_parameters():
    """``torch.autograd.backward`` with the returned gradients gives a network the gradient
    autograd gives it through the reference loss."""
    torch.manual_seed(0)
    net = torch.nn.Linear(5, 5)
    x = torch.randn(300, 5)
    _m, _s, _v, action, logp_old, adv, ret, mask = _minibatch(2, (300,))

    def heads():
        out = net(x)
        return out[:, :2], torch.nn.functional.softplus(out[:, 2:4]) + 1e-3, out[:, 4]

    coef = PPOCoefficients(0.2, 0.5, 0.001, True)
    mean, std, value = heads()
    _metrics, grads = ppo_loss(mean, std, value, action, logp_old, adv, ret, mask, coef)
    torch.autograd.backward((mean, std, value), grads)
    mine = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    loss, _ = ppo_loss_reference(*heads(), action, logp_old, adv, ret, mask, coef)
    loss.backward()
    for a, b in zip(mine, (p.grad for p in net.parameters()), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)


def test_fully_masked_minibatch_has_zero_loss_and_gradient():
    mean, std, value, action, logp_old, adv, ret, mask = _minibatch(3, (40,))
    metrics, grads = ppo_loss(mean, std, value, action, logp_old, adv, ret, torch.zeros(40),
                              PPOCoefficients(0.2, 0.5, 0.01, True))
    assert all(v == 0.0 for v in metrics.values())
    assert all(not g.any() for g in grads)


def test_rejects_float64():
    args = [t.double() for t in _minibatch(4, (8,))]
    with pytest.raises(TypeError, match="float32"):
        ppo_loss(*args, PPOCoefficients(0.2, 0.5, 0.0, True))


@pytest.mark.parametrize("max_norm", [0.05, 1e6])
def test_clip_grad_norm_gives_torchs_bits(max_norm):
    g = torch.Generator().manual_seed(5)
    grads = [torch.randn(*s, generator=g) for s in ((64, 17), (64,), (32, 64), (1,), (2, 16))]
    params = [torch.zeros_like(x, requires_grad=True) for x in grads]
    for p, x in zip(params, grads, strict=True):
        p.grad = x.clone()
    torch.nn.utils.clip_grad_norm_(params, max_norm)
    clip_grad_norm(grads, max_norm)
    for p, x in zip(params, grads, strict=True):
        assert torch.equal(p.grad, x)
