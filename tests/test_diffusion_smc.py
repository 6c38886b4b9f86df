"""The population search inside the sampler (gsc.diffusion.smc): its resampling, and on an analytic
Gaussian that it samples the prior tilted by exp(reward), where plain sampling samples the prior."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.diffusion import CosineSchedule, sample_ddim, sample_dpmpp_2m
from gsc.diffusion.gaussian import Gaussian
from gsc.diffusion.samplers import Langevin
from gsc.diffusion.smc import SMC, capped, effective_size, systematic

SCHEDULE = CosineSchedule()
PRIOR = Gaussian(torch.tensor([1.0, -2.0], dtype=torch.float64), torch.tensor([[1.0, 0.3], [0.3, 0.5]], dtype=torch.float64))
PULL, SPREAD = torch.tensor([2.0, -1.0], dtype=torch.float64), 0.25  # the reward: log N(x; PULL, SPREAD I) up to a constant


def _reward(d: torch.Tensor) -> torch.Tensor:
    return -((d - PULL) ** 2).sum(1) / (2 * SPREAD)


def _tilted() -> Gaussian:
    """The prior times exp(reward): a Gaussian with precision C^-1 + I / SPREAD."""
    precision = torch.linalg.inv(PRIOR.cov) + torch.eye(2, dtype=torch.float64) / SPREAD
    cov = torch.linalg.inv(precision)
    return Gaussian(cov @ (torch.linalg.inv(PRIOR.cov) @ PRIOR.mean + PULL / SPREAD), cov)


weights = st.lists(st.floats(0.0, 1e3), min_size=1, max_size=40).filter(lambda w: sum(w) > 1e-6)


@given(w=weights, cap=st.floats(0.01, 1.0))
@settings(max_examples=200, deadline=None)
def test_capped_weights_sum_to_one_stay_under_the_cap_and_keep_the_ratios_below_it(w, cap):
    w = torch.tensor(w, dtype=torch.float64)
    w = w / w.sum()
    out = capped(w, cap)
    bound = max(cap, 1.0 / len(w))
    assert abs(float(out.sum()) - 1.0) < 1e-9
    assert float(out.max()) <= bound * (1 + 1e-9)
    assert (out >= 0).all()
    below = (out < bound * (1 - 1e-9)) & (w > 1e-200)  # the entries the cap did not touch keep their proportions (subnormals aside)
    if below.sum() >= 2:
        ratio = out[below] / w[below]
        assert float(ratio.max() - ratio.min()) <= 1e-9 * float(ratio.max())


@given(w=weights, seed=st.integers(0, 2**16))
@settings(max_examples=200, deadline=None)
def test_systematic_resampling_draws_each_index_floor_or_ceil_of_its_share(w, seed):
    w = torch.tensor(w, dtype=torch.float64)
    w = w / w.sum()
    idx = systematic(w, torch.Generator().manual_seed(seed))
    counts = torch.bincount(idx, minlength=len(w)).double()
    share = len(w) * w
    assert len(idx) == len(w)
    assert ((counts >= share.floor() - 1e-9 - 1) & (counts <= share.ceil() + 1e-9)).all()
    assert (counts[w == 0] == 0).all()


def test_effective_size_is_n_for_equal_weights_and_one_for_a_single_weight():
    assert effective_size(torch.zeros(8)) == pytest.approx(8.0)
    assert effective_size(torch.tensor([0.0, -1e4, -1e4])) == pytest.approx(1.0)


@pytest.mark.parametrize("sampler, steps, parting, last, mean_error", [
    (sample_ddim, 32, {"moves": Langevin(2, 0.5)}, 32, 0.15),
    (sample_dpmpp_2m, 10, {"moves": Langevin(2, 0.5)}, 10, 0.15),
    # parted by the next step's noise: the step to the clean level adds none, so the search ends a step before it
    (sample_ddim, 32, {"moves": Langevin(0), "eta": 1.0}, 31, 0.2),
])
def test_the_search_samples_the_prior_tilted_by_the_reward_where_plain_sampling_does_not(sampler, steps, parting, last,
                                                                                          mean_error):
    target, n = _tilted(), 4000
    g = torch.Generator().manual_seed(0)
    x_T = torch.randn(n, 2, generator=g, dtype=torch.float64)
    plain = sampler(PRIOR.eps_fn(SCHEDULE), x_T, SCHEDULE, steps, g)
    search = SMC(_reward, tuple(range(steps // 2, last)), cap=1.0, ess=1.0, **parting)
    searched = sampler(PRIOR.eps_fn(SCHEDULE), x_T, SCHEDULE, steps, g, search=search)
    std = target.cov.diagonal().sqrt()
    assert float(((plain.mean(0) - target.mean) / std).abs().max()) > 1.0  # plain sampling follows the prior
    assert float(((searched.mean(0) - target.mean) / std).abs().max()) < mean_error
    assert float(((torch.cov(searched.T) - target.cov) / torch.outer(std, std)).abs().max()) < 0.15


def test_the_cap_keeps_several_parents_where_one_sample_holds_nearly_all_the_weight():
    n, seen = 16, []
    best = torch.zeros(2, dtype=torch.float64)

    def reward(d: torch.Tensor) -> torch.Tensor:
        nearest = int(((d - best) ** 2).sum(1).argmin())
        return torch.where(torch.arange(len(d)) == nearest, 0.0, -50.0).double()  # one chain takes everything

    g = torch.Generator().manual_seed(3)
    search = SMC(reward, (4,), cap=0.25, moves=Langevin(1, 0.5))
    sample_dpmpp_2m(PRIOR.eps_fn(SCHEDULE), torch.randn(n, 2, generator=g, dtype=torch.float64), SCHEDULE, 10, g,
                    lambda info: seen.append(info["ancestors"]), search=search)
    ancestors = seen[4]
    assert all(a is None for i, a in enumerate(seen) if i != 4)
    assert int(torch.bincount(ancestors).max()) == 4  # the winner fills its quarter and no more
    assert len(set(ancestors.tolist())) == 13  # the other twelve slots go to twelve other chains, one each


def test_an_ancestral_step_parts_the_copies_without_calling_the_network_again():
    calls, seen = [], []
    eps_fn = PRIOR.eps_fn(SCHEDULE)

    def counted(x, t):
        calls.append(len(x))
        return eps_fn(x, t)

    def reward(d: torch.Tensor) -> torch.Tensor:
        return torch.where(torch.arange(len(d)) < 2, 0.0, -50.0).double()  # two chains take everything

    g = torch.Generator().manual_seed(1)
    search = SMC(reward, (5,), cap=0.5, moves=Langevin(0), eta=1.0)
    sample_dpmpp_2m(counted, torch.randn(8, 2, generator=g, dtype=torch.float64), SCHEDULE, 10, g,
                    lambda info: seen.append(info["x"].clone()), search=search)
    assert len(calls) == 10  # one call a step: the copies are parted by the step's own noise
    assert len(torch.unique(seen[5], dim=0)) == 2  # resampled at step 5: four copies of each of the two
    assert len(torch.unique(seen[6], dim=0)) == 8  # after the ancestral step each copy is its own chain


def test_a_population_whose_weights_stay_even_is_not_resampled():
    seen = []
    g = torch.Generator().manual_seed(0)
    search = SMC(lambda d: torch.zeros(len(d)), (2, 5, 8))
    sample_dpmpp_2m(PRIOR.eps_fn(SCHEDULE), torch.randn(8, 2, generator=g, dtype=torch.float64), SCHEDULE, 10, g,
                    lambda info: seen.append(info["ancestors"]), search=search)
    assert seen == [None] * 10


def test_search_settings_are_checked_and_randomness_is_an_argument():
    for bad in ({"beta": -1.0}, {"beta": float("nan")}, {"cap": 0.0}, {"ess": 1.5}, {"eta": 1.5}):
        with pytest.raises(ValueError, match="SMC needs"):
            SMC(_reward, (1,), **bad)
    with pytest.raises(ValueError, match="steps"):
        SMC(_reward, (-1,))
    with pytest.raises(ValueError, match="torch.Generator"):
        sample_ddim(PRIOR.eps_fn(SCHEDULE), torch.zeros(2, 2), SCHEDULE, 4, search=SMC(_reward, (1,)))
