"""Known values (inpainting by overwriting the denoised estimate), against Gaussian denoisers."""

from __future__ import annotations

import pytest
import torch

from gsc.diffusion import SAMPLERS, ChainLayout, CosineSchedule, Known
from gsc.diffusion.gaussian import Gaussian

SCHEDULE = CosineSchedule()
_L = torch.tensor([[1.0, 0, 0, 0], [0.8, 0.6, 0, 0], [0.2, 0.1, 0.5, 0], [0.0, 0.3, 0.4, 0.6]], dtype=torch.float64)
CORRELATED = Gaussian(torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64), _L @ _L.T)
KNOWN, UNKNOWN = torch.tensor([0, 2]), torch.tensor([1, 3])
MASK = torch.tensor([True, False, True, False])
VALUES = torch.tensor([1.0, 0.0, 1.5, 0.0], dtype=torch.float64)


def _sample(name: str, gaussian: Gaussian, known: Known, n: int = 20000) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    x_T = torch.randn(n, 4, generator=g, dtype=torch.float64)
    steps = 32 if name == "dpmpp_2m" else 128
    return known.apply(SAMPLERS[name](known.wrap(gaussian.eps_fn(SCHEDULE), SCHEDULE), x_T, SCHEDULE, steps=steps, generator=g))


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_known_dims_are_exact_and_the_others_are_sampled(name):
    x = _sample(name, CORRELATED, Known(VALUES, MASK), n=2000)
    assert torch.equal(x[:, KNOWN], VALUES[KNOWN].expand(2000, 2))
    assert (x[:, UNKNOWN].std(0) > 0.3).all()


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_independent_unknown_dims_keep_their_exact_marginal(name):
    """Where the unknown dims are independent of the known ones, their eps never reads the known
    dims, so the masked sampler is exact for them: they keep their own Gaussian marginal."""
    cov = CORRELATED.cov.clone()
    cov[KNOWN[:, None], UNKNOWN[None, :]] = 0.0
    cov[UNKNOWN[:, None], KNOWN[None, :]] = 0.0
    gaussian = Gaussian(CORRELATED.mean, cov)
    x = _sample(name, gaussian, Known(VALUES, MASK))
    sub = gaussian.marginal(UNKNOWN)
    assert (x[:, UNKNOWN].mean(0) - sub.mean).abs().max() < 0.05
    assert (torch.cov(x[:, UNKNOWN].T) - sub.cov).abs().max() < 0.05


def test_correlated_unknown_dims_move_towards_the_conditional():
    """Overwriting x0_hat is the replacement method: not exact conditioning of a correlated
    Gaussian, but it moves the unknown dims from the prior mean towards the conditional mean."""
    C, mu = CORRELATED.cov, CORRELATED.mean
    conditional = mu[UNKNOWN] + C[UNKNOWN][:, KNOWN] @ torch.linalg.solve(C[KNOWN][:, KNOWN], VALUES[KNOWN] - mu[KNOWN])
    got = _sample("ancestral", CORRELATED, Known(VALUES, MASK))[:, UNKNOWN].mean(0)
    towards = (got - mu[UNKNOWN]) / (conditional - mu[UNKNOWN])  # 0 = prior, 1 = conditional
    assert (towards > 0.3).all() and (towards < 1.2).all()


def test_per_sample_values_and_masks_and_union():
    n = 6
    values = torch.arange(n * 4, dtype=torch.float64).reshape(n, 4)
    mask = torch.zeros(n, 4, dtype=torch.bool)
    mask[torch.arange(n), torch.arange(n) % 4] = True  # a different known dim per sample
    x = Known(values, mask).apply(torch.full((n, 4), -1.0, dtype=torch.float64))
    assert torch.equal(x[mask], values[mask]) and (x[~mask] == -1).all()
    both = Known(values, mask).union(Known(torch.full((4,), 9.0, dtype=torch.float64), torch.tensor([True, False, False, False])))
    y = both.apply(torch.zeros(n, 4, dtype=torch.float64))
    assert (y[:, 0] == 9.0).all() and torch.equal(y[:, 1:][mask[:, 1:]], values[:, 1:][mask[:, 1:]])
    with pytest.raises(ValueError, match="bool"):
        Known(values, mask.long())


def test_chain_layout_known_state_holds_a_node_or_some_of_its_dims():
    layout = ChainLayout(state_dim=3, action_dim=2, num_links=2)  # [s0 a1 s1 a2 s2], D = 13
    s0 = torch.tensor([[1.0, 2.0, 3.0]])
    known = layout.known_state(0, s0).union(layout.known_state(-1, torch.tensor([[7.0, 8.0, 9.0]]), dims=[2]))
    x = known.apply(torch.zeros(5, layout.dim))
    assert torch.equal(layout.state(x, 0), s0.expand(5, 3))
    assert torch.equal(layout.state(x, 2), torch.tensor([[0.0, 0.0, 9.0]]).expand(5, 3))
    assert int(known.mask.sum()) == 4


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_tied_dims_come_out_as_one_variable(name):
    isotropic = Gaussian(torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64), torch.eye(4, dtype=torch.float64))
    known = Known(VALUES, torch.tensor([True, False, False, False]), ties=torch.tensor([0, 1, 2, 1]))
    g = torch.Generator().manual_seed(0)
    x_T = torch.randn(4000, 4, generator=g, dtype=torch.float64)
    steps = 32 if name == "dpmpp_2m" else 128
    x = known.project(SAMPLERS[name](known.wrap(isotropic.eps_fn(SCHEDULE), SCHEDULE), x_T, SCHEDULE, steps=steps, generator=g))
    assert torch.equal(x[:, 1], x[:, 3]) and torch.equal(x[:, 0], VALUES[0].expand(4000))
    assert abs(float(x[:, 1].mean()) - 2.0) < 0.1  # N(1, 1) and N(3, 1) agreeing: mean 2
    assert abs(float(x[:, 2].mean()) - 2.0) < 0.1 and float(x[:, 2].std()) > 0.8  # an untied dim is untouched


def test_ties_must_name_every_dim():
    with pytest.raises(ValueError, match="ties"):
        Known(VALUES, MASK, ties=torch.tensor([0, 1]))
