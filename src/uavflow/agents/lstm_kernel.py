"""The LSTM recurrence over masked chunks, forward and backward, compiled with numba.

PPO+LSTM trains on chunks of up to 80 steps whose recurrent state is zeroed where an episode
starts. Unrolled step by step with autograd, each of the ~30 tiny tensor ops per step costs
more in dispatch than in arithmetic (16 hidden units). These loops do the same arithmetic
with the chunk (batch) index innermost and contiguous, so the compiler vectorises across
chunks; the weight gradient is one matrix product afterwards. Gate order i, f, g, o and the
formulas are torch's, so results equal ``nn.LSTMCell`` up to rounding (a test checks values
and gradients against autograd in float64).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch


@nb.njit(cache=True)
def _forward(x, h, c, keep, w, hs, tcs, acts, hps, cps):  # pragma: no cover - compiled
    """x (L, 4H, B); h, c (H, B) initial states, updated in place to the final ones;
    keep (L, B); w (4H, H). Writes the (L, ., B) outputs."""
    n_t, n_g, n_b = x.shape
    n_h = n_g // 4
    acc = np.empty(n_b, x.dtype)
    for t in range(n_t):
        for j in range(n_h):
            for b in range(n_b):
                hps[t, j, b] = h[j, b] * keep[t, b]
                cps[t, j, b] = c[j, b] * keep[t, b]
        for r in range(n_g):
            for b in range(n_b):
                acc[b] = x[t, r, b]
            for j in range(n_h):
                wv = w[r, j]
                for b in range(n_b):
                    acc[b] += wv * hps[t, j, b]
            if 2 * n_h <= r < 3 * n_h:
                for b in range(n_b):
                    acts[t, r, b] = math.tanh(acc[b])
            else:
                for b in range(n_b):
                    acts[t, r, b] = 1.0 / (1.0 + math.exp(-acc[b]))
        for j in range(n_h):
            for b in range(n_b):
                cj = acts[t, n_h + j, b] * cps[t, j, b] + acts[t, j, b] * acts[t, 2 * n_h + j, b]
                c[j, b] = cj
                tc = math.tanh(cj)
                tcs[t, j, b] = tc
                h[j, b] = acts[t, 3 * n_h + j, b] * tc
                hs[t, j, b] = h[j, b]


@nb.njit(cache=True)
def _backward(dhs, keep, w, tcs, acts, cps, dg, dh, dc):  # pragma: no cover - compiled
    """dhs (L, H, B) -> dg (L, 4H, B) (= d xproj); dh, dc (H, B) end as d h0, d c0."""
    n_t, n_h, n_b = dhs.shape
    n_g = 4 * n_h
    dh[:] = 0.0
    dc[:] = 0.0
    acc = np.empty(n_b, dhs.dtype)
    for t in range(n_t - 1, -1, -1):
        for j in range(n_h):
            for b in range(n_b):
                i = acts[t, j, b]
                f = acts[t, n_h + j, b]
                g = acts[t, 2 * n_h + j, b]
                o = acts[t, 3 * n_h + j, b]
                tc = tcs[t, j, b]
                dhj = dh[j, b] + dhs[t, j, b]
                dg[t, 3 * n_h + j, b] = dhj * tc * o * (1.0 - o)
                dcj = dc[j, b] + dhj * o * (1.0 - tc * tc)
                dg[t, j, b] = dcj * g * i * (1.0 - i)
                dg[t, n_h + j, b] = dcj * cps[t, j, b] * f * (1.0 - f)
                dg[t, 2 * n_h + j, b] = dcj * i * (1.0 - g * g)
                dc[j, b] = dcj * f * keep[t, b]
        for j in range(n_h):
            for b in range(n_b):
                acc[b] = 0.0
            for r in range(n_g):
                wv = w[r, j]
                for b in range(n_b):
                    acc[b] += wv * dg[t, r, b]
            for b in range(n_b):
                dh[j, b] = acc[b] * keep[t, b]


def _lbt(a: torch.Tensor) -> np.ndarray:
    """(B, L, K) tensor -> contiguous (L, K, B) array."""
    return a.detach().permute(1, 2, 0).contiguous().numpy()


def _run_forward(xproj, h0, c0, keep, w_hh):
    n_b, n_t, n_g = xproj.shape
    x = _lbt(xproj)
    w = w_hh.detach().contiguous().numpy()
    k = keep.detach().to(xproj.dtype).t().contiguous().numpy()
    hs = np.empty((n_t, n_g // 4, n_b), x.dtype)
    tcs, hps, cps = np.empty_like(hs), np.empty_like(hs), np.empty_like(hs)
    acts = np.empty_like(x)
    h = h0.detach().t().contiguous().numpy().copy()
    c = c0.detach().t().contiguous().numpy().copy()
    _forward(x, h, c, k, w, hs, tcs, acts, hps, cps)
    return hs, h, c, (k, w, tcs, acts, hps, cps)


class _MaskedLSTM(torch.autograd.Function):
    @staticmethod
    def forward(ctx, xproj, h0, c0, keep, w_hh):
        hs, _h, _c, ctx.saved = _run_forward(xproj, h0, c0, keep, w_hh)
        return torch.from_numpy(hs).permute(2, 0, 1)

    @staticmethod
    def backward(ctx, dhs):
        k, w, tcs, acts, hps, cps = ctx.saved
        d = _lbt(dhs)
        n_t, n_h, n_b = d.shape
        dg = np.empty_like(acts)
        dh0, dc0 = np.empty((n_h, n_b), d.dtype), np.empty((n_h, n_b), d.dtype)
        _backward(d, k, w, tcs, acts, cps, dg, dh0, dc0)
        dg_t, hp_t = torch.from_numpy(dg), torch.from_numpy(hps)
        dw = torch.einsum("tgb,thb->gh", dg_t, hp_t)
        return (dg_t.permute(2, 0, 1), torch.from_numpy(dh0).t(), torch.from_numpy(dc0).t(),
                None, dw)


def masked_lstm(xproj: torch.Tensor, h0: torch.Tensor, c0: torch.Tensor, keep: torch.Tensor,
                w_hh: torch.Tensor) -> torch.Tensor:
    """Hidden states (B, L, H) of an LSTM over chunks.

    ``xproj`` (B, L, 4H) is the projected input ``x W_ih^T + b_ih + b_hh``; ``h0, c0`` (B, H)
    the chunks' initial states; ``keep`` (B, L) is 0 where the state is zeroed before the step
    (an episode starts) and 1 elsewhere; ``w_hh`` (4H, H). Differentiable in xproj, h0, c0 and
    w_hh.
    """
    return _MaskedLSTM.apply(xproj, h0, c0, keep, w_hh)


def lstm_steps(xproj: torch.Tensor, h0: torch.Tensor, c0: torch.Tensor, keep: torch.Tensor,
               w_hh: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Like :func:`masked_lstm` without gradients, also returning the final (h, c) (B, H):
    the rollout's one-step update uses the same arithmetic as training."""
    hs, h, c, _saved = _run_forward(xproj, h0, c0, keep, w_hh)
    return (torch.from_numpy(hs).permute(2, 0, 1), torch.from_numpy(h).t(),
            torch.from_numpy(c).t())
