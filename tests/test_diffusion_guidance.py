"""Constraint guidance: sign, scaling, the gradient through the network, and its effect; classifier-free guidance."""

from __future__ import annotations

import torch

from gsc.diffusion import CosineSchedule, free_guided, guided, sample_dpmpp_2m
from gsc.diffusion.constraints import InsideRegion, compile_constraints
from gsc.diffusion.gaussian import Gaussian

SCHEDULE = CosineSchedule()


class PointView:
    """A chain view over a flat (N, 2) sample: one object "p" at one node."""

    num_nodes = 1

    def __init__(self, x0: torch.Tensor):
        self.x0 = x0

    def position(self, node: int, obj: str) -> torch.Tensor:
        assert obj == "p" and node in (0, -1)
        return self.x0

    def place_steps(self) -> list[int]:
        return []

    def placement(self, step: int) -> torch.Tensor:
        raise ValueError("no place steps")


def test_guidance_moves_samples_into_the_region_as_alpha_grows():
    prior = Gaussian(torch.zeros(2, dtype=torch.float64), torch.eye(2, dtype=torch.float64))
    region = InsideRegion(node=-1, obj="p", low=(1.5, -3.0), high=(3.0, 3.0), softness=0.05)
    log_h = compile_constraints([region], PointView)
    fractions = []
    for alpha in [0.0, 1.0, 4.0, 16.0]:
        g = torch.Generator().manual_seed(0)
        x_T = torch.randn(2000, 2, generator=g, dtype=torch.float64)
        x = sample_dpmpp_2m(guided(prior.eps_fn(SCHEDULE), SCHEDULE, log_h, alpha), x_T, SCHEDULE, steps=20)
        fractions.append(float(((x[:, 0] >= 1.5) & (x[:, 0] <= 3.0)).double().mean()))
    assert fractions[0] < 0.1  # P(1.5 < x < 3) = 0.07 under the prior
    assert all(a < b for a, b in zip(fractions, fractions[1:])), fractions
    assert fractions[-1] > 0.8, fractions


def test_the_gradient_flows_through_the_network():
    """For a Gaussian eps (linear in x_t) the guided eps has a closed form:
    x0_hat = (x - sigma eps(x)) / alpha, eps(x) = sigma P (x - alpha mu), P = (alpha^2 C + sigma^2 I)^-1,
    so d x0_hat / dx = (I - sigma^2 P) / alpha, and with log h = -|x0_hat - c|^2 / 2
    eps' = eps - alpha_g sigma (d x0_hat / dx)^T (c - x0_hat)."""
    g = torch.Generator().manual_seed(1)
    m = torch.randn(3, 3, generator=g, dtype=torch.float64)
    gaussian = Gaussian(torch.randn(3, generator=g, dtype=torch.float64), m @ m.T + 0.1 * torch.eye(3, dtype=torch.float64))
    c = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    log_h = lambda x0: -0.5 * ((x0 - c) ** 2).sum(-1)  # noqa: E731
    eps_fn = gaussian.eps_fn(SCHEDULE)
    x = torch.randn(5, 3, generator=g, dtype=torch.float64)
    t = torch.tensor([0.1, 0.3, 0.5, 0.7, 0.9], dtype=torch.float64)
    got = guided(eps_fn, SCHEDULE, log_h, 2.0)(x, t)

    alpha, sigma = SCHEDULE.alpha_sigma(t)
    eye = torch.eye(3, dtype=torch.float64)
    P = torch.linalg.inv(alpha[:, None, None] ** 2 * gaussian.cov + sigma[:, None, None] ** 2 * eye)  # (5, 3, 3)
    J = (eye - sigma[:, None, None] ** 2 * P) / alpha[:, None, None]
    x0 = SCHEDULE.denoised(x, t, eps_fn(x, t))
    grad = torch.einsum("nij,ni->nj", J, c - x0)
    torch.testing.assert_close(got, eps_fn(x, t) - 2.0 * sigma[:, None] * grad)

    # a guidance that ignored the network's dependence on x_t would use J = I / alpha instead
    assert not torch.allclose(got, eps_fn(x, t) - 2.0 * sigma[:, None] * (c - x0) / alpha[:, None], atol=1e-3)


def test_alpha_zero_is_the_unguided_eps_and_dims_restrict_the_update():
    prior = Gaussian(torch.zeros(2, dtype=torch.float64), torch.eye(2, dtype=torch.float64))
    eps_fn = prior.eps_fn(SCHEDULE)
    log_h = lambda x0: -(x0**2).sum(-1)  # noqa: E731
    assert guided(eps_fn, SCHEDULE, log_h, 0.0) is eps_fn
    x, t = torch.ones(4, 2, dtype=torch.float64), torch.full((4,), 0.5, dtype=torch.float64)
    only_y = guided(eps_fn, SCHEDULE, log_h, 3.0, dims=torch.tensor([False, True]))(x, t)
    full = guided(eps_fn, SCHEDULE, log_h, 3.0)(x, t)
    assert torch.equal(only_y[:, 0], eps_fn(x, t)[:, 0])
    torch.testing.assert_close(only_y[:, 1], full[:, 1])
    assert (full[:, 1] > eps_fn(x, t)[:, 1]).all()  # log h falls away from 0: the score is pushed back


def test_free_guidance_samples_the_conditional_tilted_away_from_the_bare_model():
    """With unit covariances, p_c^(1 + w) / p_u^w is N((1 + w) mu_c - w mu_u, I) at every noise level,
    so the guided eps is exactly that Gaussian's and the sampler must draw from it."""
    mu_c, mu_u = torch.tensor([1.0, -0.5, 0.0], dtype=torch.float64), torch.tensor([0.0, 0.5, 2.0], dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64)
    cond, bare = Gaussian(mu_c, eye).eps_fn(SCHEDULE), Gaussian(mu_u, eye).eps_fn(SCHEDULE)
    assert free_guided(cond, bare, 0.0) is cond
    g = torch.Generator().manual_seed(3)
    x = torch.randn(5, 3, generator=g, dtype=torch.float64)
    t = torch.tensor([0.05, 0.2, 0.5, 0.8, 0.95], dtype=torch.float64)
    for w in (0.5, 2.0):
        tilted = Gaussian((1 + w) * mu_c - w * mu_u, eye)
        assert torch.allclose(free_guided(cond, bare, w)(x, t), tilted.eps(x, t, SCHEDULE), atol=1e-12)
        x_T = torch.randn(4000, 3, generator=g, dtype=torch.float64)
        samples = sample_dpmpp_2m(free_guided(cond, bare, w), x_T, SCHEDULE, steps=20)
        assert torch.allclose(samples.mean(0), tilted.mean, atol=0.06), samples.mean(0)
        assert torch.allclose(samples.std(0), torch.ones(3, dtype=torch.float64), atol=0.05), samples.std(0)
