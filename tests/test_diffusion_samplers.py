"""Schedule and samplers against an analytic Gaussian denoiser (exact eps in closed form)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.diffusion import SAMPLERS, CosineSchedule, sample_ancestral, sample_ddim, sample_dpmpp_2m, time_grid
from gsc.diffusion.gaussian import Gaussian
from gsc.diffusion.samplers import Langevin

SCHEDULE = CosineSchedule()
MEAN = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
_L = torch.tensor([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.1, 0.2, 0.3]], dtype=torch.float64)
COV = _L @ _L.T
TARGET = Gaussian(MEAN, COV)


def _noise(n: int, seed: int) -> tuple[torch.Tensor, torch.Generator]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, generator=g, dtype=torch.float64), g


def _exact_ode_map(x_T: torch.Tensor) -> torch.Tensor:
    """The probability-flow ODE from t = 1 to clean data, for a Gaussian: in the eigenbasis each
    coordinate keeps z = (x - alpha mu) / sqrt(alpha^2 lam + sigma^2), so x0 = mu + U sqrt(lam) z."""
    lam, U = torch.linalg.eigh(COV)
    alpha, sigma = SCHEDULE.alpha_sigma(torch.tensor(1.0, dtype=torch.float64))
    z = ((x_T - alpha * MEAN) @ U) / (alpha**2 * lam + sigma**2).sqrt()
    return MEAN + (z * lam.sqrt()) @ U.T


@given(t=st.floats(0.0, 1.0), seed=st.integers(0, 2**16))
@settings(max_examples=30, deadline=None)
def test_schedule_conversions_are_finite_and_invert(t, seed):
    g = torch.Generator().manual_seed(seed)
    x0, eps = torch.randn(4, 3, generator=g), torch.randn(4, 3, generator=g)
    tt = torch.full((4,), t)
    x_t = SCHEDULE.noise(x0, tt, eps)
    assert torch.isfinite(x_t).all()
    torch.testing.assert_close(SCHEDULE.denoised(x_t, tt, eps), x0, atol=1e-3, rtol=1e-3)
    torch.testing.assert_close(SCHEDULE.eps(x_t, tt, x0), eps, atol=1e-3, rtol=1e-3)


def test_alpha_bar_decreases_and_is_clipped_inside_the_unit_interval():
    ab = SCHEDULE.alpha_bar(torch.linspace(0, 1, 101))
    assert (ab[1:] <= ab[:-1]).all() and ab[0] < 1.0 and ab[-1] > 0.0
    grid = time_grid(8)
    assert grid.shape == (9,) and grid[0] == 1.0 and grid[-1] == 0.0 and (grid[1:] < grid[:-1]).all()


@pytest.mark.parametrize("sampler, steps, tol", [(sample_ancestral, 256, 0.06), (sample_ddim, 128, 0.05), (sample_dpmpp_2m, 20, 0.05)])
def test_each_sampler_recovers_a_gaussian(sampler, steps, tol):
    x_T, g = _noise(20000, 0)
    x = sampler(TARGET.eps_fn(SCHEDULE), x_T, SCHEDULE, steps=steps, generator=g)
    assert (x.mean(0) - MEAN).abs().max() < tol
    assert (torch.cov(x.T) - COV).abs().max() < tol


def test_dpmpp_2m_is_second_order_against_the_exact_ode():
    """At 20 steps DPM-Solver++ 2M lands far closer to the exact ODE solution than DDIM does."""
    x_T, _ = _noise(2000, 1)
    exact = _exact_ode_map(x_T)
    eps = TARGET.eps_fn(SCHEDULE)
    err_2m = (sample_dpmpp_2m(eps, x_T, SCHEDULE, steps=20) - exact).abs().max()
    err_ddim = (sample_ddim(eps, x_T, SCHEDULE, steps=20) - exact).abs().max()
    assert err_2m < 0.06 and err_2m < err_ddim / 5
    assert (sample_ddim(eps, x_T, SCHEDULE, steps=400) - exact).abs().max() < 0.02


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_sampling_is_deterministic_given_the_generator(name):
    def run(seed: int) -> torch.Tensor:
        x_T, g = _noise(64, seed)
        return SAMPLERS[name](TARGET.eps_fn(SCHEDULE), x_T, SCHEDULE, steps=10, generator=g, corrector=Langevin(1, 0.5))

    assert torch.equal(run(3), run(3))
    assert not torch.equal(run(3), run(4))


def test_stochastic_sampling_without_a_generator_is_refused():
    with pytest.raises(ValueError, match="Generator"):
        sample_ancestral(TARGET.eps_fn(SCHEDULE), torch.zeros(2, 3, dtype=torch.float64), SCHEDULE, steps=4)


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_callback_sees_every_step_and_the_last_denoised_is_returned(name):
    seen = []
    x_T, g = _noise(16, 5)
    x = SAMPLERS[name](TARGET.eps_fn(SCHEDULE), x_T, SCHEDULE, steps=7, generator=g, callback=seen.append)
    assert [s["i"] for s in seen] == list(range(7))
    ts = [s["t"] for s in seen]
    assert ts[0] == 1.0 and all(a > b > 0 for a, b in zip(ts, ts[1:]))
    assert all(s["x"].shape == s["denoised"].shape == (16, 3) for s in seen)
    torch.testing.assert_close(x, seen[-1]["denoised"])


def test_langevin_corrector_keeps_the_target_distribution():
    """Corrector steps with the exact score leave an exact sampler's answer where it was."""
    x_T, g = _noise(20000, 6)
    x = sample_ancestral(TARGET.eps_fn(SCHEDULE), x_T, SCHEDULE, steps=64, generator=g, corrector=Langevin(2, 0.5))
    assert (x.mean(0) - MEAN).abs().max() < 0.05
    assert (torch.cov(x.T) - COV).abs().max() < 0.06
