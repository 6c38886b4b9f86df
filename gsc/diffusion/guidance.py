"""Constraint guidance: turn a log-likelihood of the denoised sample into a guided `EpsFn`.

The target is p(x0) h(x0)^alpha. At each call the denoised estimate x0_hat(x_t) is computed with
autograd enabled through the network, log h(x0_hat) (N,) is differentiated with respect to x_t,
and the score gains alpha times that gradient:

    score' = score + alpha * grad_{x_t} log h(x0_hat(x_t)),

which, since score = -eps / sigma_t, is

    eps' = eps - alpha * sigma_t * grad_{x_t} log h(x0_hat(x_t)).

So a positive alpha moves samples towards higher log h; alpha is in score units, independent of
the noise level (the paper's Eq. for eps~ drops the sigma_t factor, which makes its alpha noise-
level dependent). Samples must be independent rows: log h of row n depends only on row n, so the
gradient of the summed log h is the per-sample gradient.

`dims` (bool (D,)), when given, keeps the update to those dims, as the paper's Algorithm 1 does
with the nodes a constraint acts on: x0_hat is still differentiated through the network, but only
the gradient with respect to the constrained nodes' x_t is applied. Without it every dim moves;
through a rough network Jacobian that can kick nodes the constraint does not name.

`free_guided` is classifier-free guidance: given the eps of the same model with and without what
it is conditioned on, eps' = eps + w (eps - eps_bare) is the eps of p(x | c)^(1 + w) / p(x)^w =
p(x | c) p(c | x)^w / p(c)^w, the conditional weighted by the implicit classifier p(c | x) to the
power w (no classifier is trained; w = 0 leaves the conditional as it is).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from gsc.diffusion.schedule import CosineSchedule, EpsFn, per_sample

LogLikelihood = Callable[[Tensor], Tensor]  # denoised x0 (N, D) -> log h (N,)


def guided(
    eps_fn: EpsFn, schedule: CosineSchedule, log_likelihood: LogLikelihood, alpha: float, dims: Tensor | None = None
) -> EpsFn:
    """An EpsFn whose score is eps_fn's plus alpha * grad_{x_t} log h(x0_hat(x_t)) (on `dims` only)."""
    if alpha == 0.0:
        return eps_fn

    def eps(x_t: Tensor, t: Tensor) -> Tensor:
        with torch.enable_grad():
            x = x_t.detach().requires_grad_(True)  # (N, D)
            e = eps_fn(x, t)  # (N, D), differentiable through the network
            log_h = log_likelihood(schedule.denoised(x, t, e))  # (N,)
            if log_h.shape != x.shape[:1]:
                raise ValueError(f"log_likelihood must return shape ({x.shape[0]},), got {tuple(log_h.shape)}")
            (grad,) = torch.autograd.grad(log_h.sum(), x)  # (N, D)
        if dims is not None:
            grad = grad * dims.to(grad.device)
        _, sigma = schedule.alpha_sigma(t)
        return e.detach() - alpha * per_sample(sigma, x_t) * grad

    return eps


def free_guided(eps_fn: EpsFn, bare: EpsFn, weight: float) -> EpsFn:
    """Classifier-free guidance: eps_fn's eps pushed `weight` times further from `bare`'s (the same
    model not given the condition)."""
    if weight == 0.0:
        return eps_fn

    def eps(x_t: Tensor, t: Tensor) -> Tensor:
        e = eps_fn(x_t, t)
        return e + weight * (e - bare(x_t, t))

    return eps
