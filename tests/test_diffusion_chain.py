"""Chain composition against analytic Gaussian links.

A sum of noised scores is not in general the score of the noised product (Du et al. 2023): noise
on a shared state s_k breaks the conditional independence of its two sides. The constructions
here are ones where it *is* exact, because the product factorises into Gaussians over disjoint
blocks of chain dims (noising acts on each block independently, so the noised product is the
product of the noised blocks, and the composed eps is the exact eps of the product at every t):

- *agreeing marginals*: a shared state is independent of the rest of one of its two links, and
  both links give it the same marginal. Then that link's factor for s_k cancels against the
  subtracted marginal whatever gamma is, leaving the other link's full joint.
- *gamma*: a shared state is independent of the rest of both links, with Gaussian marginals of
  equal covariance M and means mu_k (link k) and nu_{k+1} (link k + 1). Its factor in the product
  is N(mu, M)^(1 - gamma) N(nu, M)^gamma = N((1 - gamma) mu + gamma nu, M), and the composed score
  (1 - gamma) score_t(mu) + gamma score_t(nu) is exactly that Gaussian's noised score.
- *forward / backward*: with gamma = 0 the link k + 1 factor of a shared state cancels, so if s_k
  is independent in link k + 1 (any marginal there), the chain is link k's joint times link k + 1's
  other parts: exact, and s_k is where link k takes it. gamma = 1 mirrors this.

And one where it is not: two links that each couple the shared state with the rest of their window.
The product is still a Gaussian (its precision the links' precisions added, the shared marginal's
taken away), but the sum of noised scores is not its noised score, so summed scores alone sample
the wrong covariance; Langevin steps at each noise level (`gsc.diffusion.samplers.Langevin`, the
MCMC correction of Du et al. 2023) bring the samples to it.
"""

from __future__ import annotations

import pytest
import torch

from gsc.diffusion import JOINT, S_IN, S_OUT, CosineSchedule, Link, compose_chain, sample_ancestral, sample_dpmpp_2m
from gsc.diffusion.gaussian import Gaussian, GaussianLink
from gsc.diffusion.samplers import Langevin

SCHEDULE = CosineSchedule()
S, A = 2, 1
W = 2 * S + A


def _spd(n: int, g: torch.Generator, scale: float = 0.5) -> torch.Tensor:
    m = scale * torch.randn(n, n, generator=g, dtype=torch.float64)
    return m @ m.T + 0.05 * torch.eye(n, dtype=torch.float64)


def _link(mean: torch.Tensor, cov: torch.Tensor) -> GaussianLink:
    return GaussianLink(Gaussian(mean, cov), S, A, SCHEDULE)


def _blocks(*gaussians: Gaussian) -> Gaussian:
    return Gaussian(torch.cat([g.mean for g in gaussians]), torch.block_diag(*[g.cov for g in gaussians]))


def _rand_gaussian(n: int, g: torch.Generator) -> Gaussian:
    return Gaussian(torch.randn(n, generator=g, dtype=torch.float64), _spd(n, g))


def _assert_exact(chain, target: Gaussian, g: torch.Generator) -> None:
    """The composed eps equals the target Gaussian's exact eps at random (x_t, t)."""
    x = 2 * torch.randn(64, target.mean.numel(), generator=g, dtype=torch.float64)
    t = torch.rand(64, generator=g, dtype=torch.float64)
    torch.testing.assert_close(chain(x, t), target.eps(x, t, SCHEDULE), atol=1e-8, rtol=1e-6)


def _errors(x: torch.Tensor, target: Gaussian) -> tuple[float, float]:
    """The samples' largest mean and covariance errors, both relative to the target's standard deviations."""
    std = target.cov.diagonal().sqrt()
    mean_err = float(((x.mean(0) - target.mean) / std).abs().max())
    cov_err = float(((torch.cov(x.T) - target.cov) / (std[:, None] * std[None, :])).abs().max())
    return mean_err, cov_err


def _assert_samples_match(chain, target: Gaussian, g: torch.Generator, tol: float = 0.05) -> None:
    """Sample mean and covariance within tol, both relative to the target's standard deviations."""
    x = sample_dpmpp_2m(chain, torch.randn(20000, target.mean.numel(), generator=g, dtype=torch.float64), SCHEDULE, steps=32)
    mean_err, cov_err = _errors(x, target)
    assert mean_err < tol and cov_err < tol, (mean_err, cov_err)


def _agreeing_chain(g: torch.Generator) -> tuple[list[GaussianLink], Gaussian]:
    """Three links: (s0 a1) x m1(s1); a full joint over (s1 a2 s2) with marginals m1, m2; m2(s2) x (a3 s3)."""
    head, middle, tail = _rand_gaussian(S + A, g), _rand_gaussian(W, g), _rand_gaussian(A + S, g)
    m1, m2 = middle.marginal(torch.arange(S)), middle.marginal(torch.arange(S + A, W))
    links = [_link(*_blocks(head, m1).__dict__.values()), _link(middle.mean, middle.cov), _link(*_blocks(m2, tail).__dict__.values())]
    return links, _blocks(head, middle, tail)  # chain [s0 a1 | s1 a2 s2 | a3 s3]


def test_agreeing_marginals_give_the_exact_product_for_any_gamma():
    g = torch.Generator().manual_seed(0)
    links, target = _agreeing_chain(g)
    models = {f"l{i}": link for i, link in enumerate(links)}
    for gammas in [(0.5, 0.5), (0.2, 0.9), (1.0, 0.0)]:
        chain = compose_chain(models, [Link("l0", gamma=gammas[0]), Link("l1", gamma=gammas[1]), Link("l2")], S, A)
        _assert_exact(chain, target, g)
    _assert_samples_match(chain, target, g)


def test_without_the_marginal_the_shared_state_is_overcounted():
    """The subtraction matters: a chain that skips it is not the product (guards the test above)."""
    g = torch.Generator().manual_seed(0)
    links, target = _agreeing_chain(g)
    models = {f"l{i}": link for i, link in enumerate(links)}

    class NoMarginal:
        def __init__(self, inner):
            self.inner = inner

        def eps(self, x, t, parts):
            return torch.where((parts == JOINT)[:, None], self.inner.eps(x, t, parts), 0.0)

    chain = compose_chain({k: NoMarginal(m) for k, m in models.items()}, [Link("l0"), Link("l1"), Link("l2")], S, A)
    x, t = torch.randn(8, target.mean.numel(), dtype=torch.float64), torch.full((8,), 0.5, dtype=torch.float64)
    assert not torch.allclose(chain(x, t), target.eps(x, t, SCHEDULE), atol=1e-3)


def _from_information(terms, D: int) -> Gaussian:
    """The Gaussian proportional to prod_i N_i(x[dims_i])^sign_i: signed precisions and precision-weighted means added."""
    precision, h = torch.zeros(D, D, dtype=torch.float64), torch.zeros(D, dtype=torch.float64)
    for gaussian, dims, sign in terms:
        inv = torch.linalg.inv(gaussian.cov)
        precision[dims[:, None], dims[None, :]] += sign * inv
        h[dims] += sign * inv @ gaussian.mean
    cov = torch.linalg.inv(precision)
    return Gaussian(cov @ h, (cov + cov.T) / 2)


def _coupled_chain(g: torch.Generator) -> tuple[GaussianLink, GaussianLink, Gaussian]:
    """Link 1 a full joint over (s0 a1 s1); link 2 a full joint over (s1 a2 s2) made to give s1 link 1's
    marginal m; the chain's product p1 p2 / m(s1) over [s0 a1 s1 a2 s2]."""
    first, raw = (Gaussian(torch.randn(W, generator=g, dtype=torch.float64), _spd(W, g, scale=1.0)) for _ in range(2))
    s_in, s_out, window = torch.arange(S), torch.arange(S + A, W), torch.arange(W)
    m = first.marginal(s_out)
    second = _from_information([(raw, window, 1), (raw.marginal(s_in), s_in, -1), (m, s_in, 1)], W)
    target = _from_information([(first, window, 1), (second, S + A + window, 1), (m, s_out, -1)], 2 * W - S)
    return _link(first.mean, first.cov), _link(second.mean, second.cov), target


def test_langevin_steps_sample_the_product_where_summed_scores_alone_do_not():
    g = torch.Generator().manual_seed(1)
    first, second, target = _coupled_chain(g)
    chain = compose_chain({"p": first, "q": second}, [Link("p"), Link("q")], S, A)
    D = target.mean.numel()
    x, t = torch.randn(8, D, generator=g, dtype=torch.float64), torch.full((8,), 0.5, dtype=torch.float64)
    assert not torch.allclose(chain(x, t), target.eps(x, t, SCHEDULE), atol=1e-3)  # not an exact case

    def sample(corrector):
        x_T = torch.randn(20000, D, generator=g, dtype=torch.float64)
        return sample_ancestral(chain, x_T, SCHEDULE, steps=64, generator=g, corrector=corrector)

    plain, corrected = _errors(sample(None), target), _errors(sample(Langevin(4, 0.5)), target)
    assert plain[1] > 0.1, plain  # summed scores alone: the covariance is off
    assert max(corrected) < 0.05, corrected  # with four Langevin steps per level: the product's mean and covariance


def _independent_state_links(g: torch.Generator, M: torch.Tensor, mu: torch.Tensor, nu: torch.Tensor):
    """Link 1 = q(s0 a1) x N(mu, M)(s1); link 2 = N(nu, M)(s1) x q(a2 s2)."""
    head, tail = _rand_gaussian(S + A, g), _rand_gaussian(A + S, g)
    first = _blocks(head, Gaussian(mu, M))
    second = _blocks(Gaussian(nu, M), tail)
    return _link(first.mean, first.cov), _link(second.mean, second.cov), head, tail


@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
def test_gamma_interpolates_the_shared_state_between_its_two_links(gamma):
    g = torch.Generator().manual_seed(1)
    M = _spd(S, g)
    mu, nu = torch.tensor([-1.0, 0.5], dtype=torch.float64), torch.tensor([1.5, -0.5], dtype=torch.float64)
    first, second, head, tail = _independent_state_links(g, M, mu, nu)
    chain = compose_chain({"a": first, "b": second}, [Link("a", gamma=gamma), Link("b")], S, A)
    target = _blocks(head, Gaussian((1 - gamma) * mu + gamma * nu, M), tail)
    _assert_exact(chain, target, g)
    _assert_samples_match(chain, target, g)


def test_gamma_is_per_link():
    """Three links, gamma_1 = 0 (s1 from link 1) and gamma_2 = 1 (s2 from link 3)."""
    g = torch.Generator().manual_seed(2)
    M = _spd(S, g)
    means = [torch.randn(S, generator=g, dtype=torch.float64) for _ in range(4)]  # s1 in l1, l2; s2 in l2, l3
    head, a2, tail = _rand_gaussian(S + A, g), _rand_gaussian(A, g), _rand_gaussian(A + S, g)
    l1 = _blocks(head, Gaussian(means[0], M))
    l2 = _blocks(Gaussian(means[1], M), a2, Gaussian(means[2], M))
    l3 = _blocks(Gaussian(means[3], M), tail)
    models = {"l1": _link(l1.mean, l1.cov), "l2": _link(l2.mean, l2.cov), "l3": _link(l3.mean, l3.cov)}
    chain = compose_chain(models, [Link("l1", gamma=0.0), Link("l2", gamma=1.0), Link("l3")], S, A)
    _assert_exact(chain, _blocks(head, Gaussian(means[0], M), a2, Gaussian(means[3], M), tail), g)


def test_gamma_zero_is_the_forward_rollout_and_one_the_backward_chain():
    """Correlated link on one side, s1 independent (other marginal) on the other side."""
    g = torch.Generator().manual_seed(3)
    full, side, other = _rand_gaussian(W, g), _rand_gaussian(A + S, g), _rand_gaussian(S, g)
    # forward: link 1 is the full joint; link 2 = other(s1) x side(a2 s2); gamma = 0 keeps link 1's s1.
    indep = _blocks(other, side)
    chain = compose_chain({"f": _link(full.mean, full.cov), "i": _link(indep.mean, indep.cov)}, [Link("f", gamma=0.0), Link("i")], S, A)
    _assert_exact(chain, _blocks(full, side), g)
    # backward: link 1 = head(s0 a1) x other(s1); link 2 the full joint; gamma = 1 keeps link 2's s1.
    head = _rand_gaussian(S + A, g)
    indep = _blocks(head, other)
    chain = compose_chain({"i": _link(indep.mean, indep.cov), "f": _link(full.mean, full.cov)}, [Link("i", gamma=1.0), Link("f")], S, A)
    _assert_exact(chain, _blocks(head, full), g)


class _Permuted:
    """The same link model, but it expects its states in its own order: own[j] = canonical[perm[j]]."""

    def __init__(self, inner: GaussianLink, perm: torch.Tensor):
        self.inner, n = inner, inner.state_dim
        self.index = torch.cat([perm, n + torch.arange(inner.action_dim), n + inner.action_dim + perm])
        self.joint = Gaussian(inner.joint.mean[self.index], inner.joint.cov[self.index][:, self.index])

    def eps(self, x, t, parts):
        return GaussianLink(self.joint, self.inner.state_dim, self.inner.action_dim, SCHEDULE).eps(x, t, parts)


def test_perm_is_applied_going_in_and_undone_coming_out():
    g = torch.Generator().manual_seed(4)
    n, a = 3, 2
    perm = torch.tensor([2, 0, 1])
    links = [GaussianLink(_rand_gaussian(2 * n + a, g), n, a, SCHEDULE) for _ in range(2)]
    canonical = compose_chain({"p": links[0], "q": links[1]}, [Link("p"), Link("q")], n, a)
    permuted_models = {"p": _Permuted(links[0], perm), "q": _Permuted(links[1], perm.flip(0))}
    permuted = compose_chain(permuted_models, [Link("p", perm=perm), Link("q", perm=perm.flip(0))], n, a)
    x = torch.randn(16, canonical.layout.dim, generator=g, dtype=torch.float64)
    t = torch.rand(16, generator=g, dtype=torch.float64)
    torch.testing.assert_close(permuted(x, t), canonical(x, t))
    ignoring_perm = compose_chain(permuted_models, [Link("p"), Link("q")], n, a)
    assert not torch.allclose(ignoring_perm(x, t), canonical(x, t))


class _Counting:
    def __init__(self, inner):
        self.inner, self.calls, self.rows, self.graph_rows = inner, 0, [], 0

    def eps(self, x, t, parts):
        self.calls += 1
        self.rows.append(parts.tolist())
        self.graph_rows += x.shape[0] if x.requires_grad else 0  # rows autograd records
        return self.inner.eps(x, t, parts)


@pytest.mark.parametrize("gamma, rows_p, rows_q", [(0.5, 5, 5), (1.0, 4, 3), (0.0, 3, 4)])
def test_one_model_call_per_distinct_model_per_step(gamma, rows_p, rows_q):
    """Links p q p q: 2 joints per model plus one marginal row per shared state and nonzero weight."""
    g = torch.Generator().manual_seed(5)
    p, q = _Counting(_link(*_rand_gaussian(W, g).__dict__.values())), _Counting(_link(*_rand_gaussian(W, g).__dict__.values()))
    chain = compose_chain({"p": p, "q": q}, [Link("p", gamma=gamma), Link("q", gamma=gamma), Link("p", gamma=gamma), Link("q")], S, A)
    N, steps = 7, 6
    sample_dpmpp_2m(chain, torch.randn(N, chain.layout.dim, generator=g, dtype=torch.float64), SCHEDULE, steps=steps)
    assert p.calls == q.calls == steps
    assert len(p.rows[0]) == rows_p * N and len(q.rows[0]) == rows_q * N
    expected_p = {0.5: [JOINT, JOINT, S_OUT, S_IN, S_OUT], 1.0: [JOINT, JOINT, S_OUT, S_OUT], 0.0: [JOINT, JOINT, S_IN]}[gamma]
    assert sorted(set(p.rows[0])) == sorted(set(expected_p))


def test_differentiating_the_chain_records_only_the_rows_the_gradient_reaches():
    """The gradient of anything read off the chain's eps is the whole chain's, however the rows it
    reaches change between calls; only the rows the last backward pass reached are recorded."""
    g = torch.Generator().manual_seed(7)
    gaussians = {key: _link(*_rand_gaussian(W, g).__dict__.values()) for key in "pq"}
    links = [Link("p"), Link("q"), Link("p"), Link("q")]
    counting = {key: _Counting(m) for key, m in gaussians.items()}
    chain = compose_chain(counting, links, S, A)
    N = 5
    x = torch.randn(N, chain.layout.dim, generator=g, dtype=torch.float64)
    t = torch.full((N,), 0.4, dtype=torch.float64)

    def grad(of, node: int) -> torch.Tensor:
        leaf = x.clone().requires_grad_(True)
        (out,) = torch.autograd.grad(of(leaf, t)[:, of.layout.state_slice(node)].pow(2).sum(), leaf)
        return out

    def recorded(node: int) -> tuple[torch.Tensor, int]:
        before = sum(m.graph_rows for m in counting.values())
        out = grad(chain, node)
        return out, sum(m.graph_rows for m in counting.values()) - before

    def exact(node: int) -> torch.Tensor:  # a fresh chain records every row
        return grad(compose_chain(gaussians, links, S, A), node)

    first, rows_first = recorded(0)
    again, rows_again = recorded(0)
    torch.testing.assert_close(first, exact(0))
    torch.testing.assert_close(again, exact(0))
    assert rows_first == 10 * N and rows_again == N  # s0: link 1's joint alone writes it
    moved, _ = recorded(4)  # the last state: a row the last pass did not reach, run again
    torch.testing.assert_close(moved, exact(4))
    assert not torch.allclose(moved, torch.zeros_like(moved))
    assert recorded(4)[1] == N  # link 4's joint, recorded now


def test_bad_links_are_refused():
    g = torch.Generator().manual_seed(6)
    model = {"p": _link(*_rand_gaussian(W, g).__dict__.values())}
    with pytest.raises(ValueError, match="no link model"):
        compose_chain(model, [Link("p"), Link("missing")], S, A)
    with pytest.raises(ValueError, match="perm"):
        compose_chain(model, [Link("p", perm=torch.tensor([0, 0]))], S, A)
    with pytest.raises(ValueError, match="gamma"):
        compose_chain(model, [Link("p", gamma=1.5), Link("p")], S, A)
