"""The CEM baselines: STAP's loop on analytic objectives (optimum, bounds, elites kept, mean scored),
ranking in log space, parameter checks, and one tiny run of each baseline with the shipped models."""

import pytest
import torch

from gsc.planning.cem import CEMParams, cem_search, log_score

SMALL = CEMParams(population=200, iterations=10, elites=10)


def quadratic(target: torch.Tensor):
    """Log score -||x - x*||^2 / 0.1 over candidates (N, K, 4)."""
    return lambda x: -((x - target) ** 2).sum((-2, -1)) / 0.1


class Recording:
    """An objective that keeps every pool it scores."""

    def __init__(self, objective):
        self.objective, self.pools = objective, []

    def __call__(self, x):
        self.pools.append(x.clone())
        return self.objective(x)


def _search(objective, mean=None, std=1.0, params=SMALL, seed=0):
    mean = torch.zeros(2, 4) if mean is None else mean
    return cem_search(objective, mean, std, params, torch.Generator().manual_seed(seed))


def _contains(pool: torch.Tensor, rows: torch.Tensor) -> bool:
    return all(bool((pool == row).all((-2, -1)).any()) for row in rows)


def test_finds_the_optimum_inside_the_bounds():
    target = torch.tensor([[0.3, -0.5, 0.7, 0.0], [-0.8, 0.2, 0.5, -0.1]])
    result = _search(quadratic(target))
    assert torch.allclose(result.actions, target, atol=0.05), result.actions
    assert result.score == pytest.approx(float(quadratic(target)(result.actions[None])[0]))
    assert result.evaluated == SMALL.iterations * SMALL.population and len(result.round_best) == SMALL.iterations


def test_an_optimum_outside_the_bounds_gives_the_clipped_one_and_no_candidate_leaves_them():
    target = torch.tensor([[1.6, -0.5, -2.0, 0.3], [0.4, 3.0, -0.2, -1.4]])
    recording = Recording(quadratic(target))
    result = _search(recording)
    assert torch.allclose(result.actions, target.clamp(-1.0, 1.0), atol=0.05), result.actions
    assert all(pool.abs().max() <= 1.0 for pool in recording.pools)


def test_the_best_never_gets_worse_and_the_elites_are_scored_again_next_round():
    recording = Recording(quadratic(torch.full((2, 4), 0.4)))
    result = _search(recording, params=CEMParams(population=50, iterations=6, elites=5))
    assert all(b >= a for a, b in zip(result.round_best, result.round_best[1:]))
    assert result.score == result.round_best[-1]
    for pool, after in zip(recording.pools, recording.pools[1:]):
        scores = recording.objective(pool)
        elites = pool[torch.topk(scores, 5).indices]
        assert _contains(after, elites)


def test_the_mean_is_scored_every_round_starting_with_the_initial_one():
    prior = torch.tensor([[0.1, -0.2, 0.3, 0.9], [-0.7, 0.0, 0.5, 0.25]])
    recording = Recording(quadratic(torch.full((2, 4), -0.3)))
    _search(recording, mean=prior, std=0.3, params=CEMParams(population=40, iterations=4, elites=4))
    assert torch.equal(recording.pools[0][0], prior)
    for pool, after in zip(recording.pools, recording.pools[1:]):
        elites = pool[torch.topk(recording.objective(pool), 4).indices]
        assert torch.allclose(after[0], elites.mean(0))  # the refit mean, scored next round


def test_the_prior_itself_is_returned_when_nothing_beats_it():
    prior = torch.tensor([[0.1, -0.2, 0.3, 0.9], [-0.7, 0.0, 0.5, 0.25]])
    result = _search(quadratic(prior), mean=prior, std=0.3, params=CEMParams(population=20, iterations=2, elites=4))
    assert torch.equal(result.actions, prior) and result.score == 0.0


def test_log_score_ranks_where_the_probabilities_round_to_one():
    logits = torch.tensor([[20.0, 25.0], [30.0, 30.0], [18.0, 40.0]])
    assert torch.all(torch.sigmoid(logits).prod(-1) == 1.0)  # what the product of Q saw: a three-way tie
    scores = log_score(logits)
    assert torch.argsort(scores, descending=True).tolist() == [1, 0, 2]
    assert torch.allclose(scores, torch.nn.functional.logsigmoid(logits.double()).sum(-1))


def test_the_search_ranks_by_the_logits_where_every_probability_rounds_to_one():
    target = torch.tensor([[0.5, -0.5, 0.25, 0.0], [0.0, 0.75, -0.25, 0.5]])

    def objective(x):  # logits 24 or more everywhere in [-1, 1]: Q is 1.0 in fp32 for every candidate
        logits = 40.0 - ((x - target) ** 2).sum(-1)  # (N, K)
        assert torch.all(torch.sigmoid(logits) == 1.0)
        return log_score(logits)

    result = _search(objective)
    assert torch.allclose(result.actions, target, atol=0.1), result.actions


@pytest.mark.parametrize("fields, name", [
    ({"iterations": 0}, "iterations"), ({"elites": 0}, "elites"), ({"population": 0}, "population"),
    ({"population_per_dim": 0}, "population_per_dim"), ({"batch": 0}, "batch"), ({"prior": "uniform"}, "prior"),
    ({"elites": 11, "population": 10}, "elites"), ({"elites": 9, "population_per_dim": 2}, "elites"),
    ({"iterations": 2.5}, "iterations"), ({"population": True}, "population"), ({"objective": "q"}, "objective"),
])
def test_bad_parameters_are_refused_by_name(fields, name):
    with pytest.raises(ValueError, match=name) as e:
        CEMParams(**fields)
    assert repr(next(iter(fields.values()))) in str(e.value)  # and the value


def test_eval_config_refuses_bad_cem_parameters():
    from gsc.eval.evaluate import EvalConfig, EvalError

    with pytest.raises(EvalError, match="bad CEM parameters: elites"):
        EvalConfig(task="hook_reach/1", planner="policy_cem", cem={"elites": 0})
    assert EvalConfig(task="hook_reach/1", planner="policy_shooting").cem_params().prior == "policy"


def test_the_command_line_offers_the_evaluation_planners():
    from gsc import cli
    from gsc.eval.evaluate import PLANNERS

    assert cli.PLANNERS == PLANNERS


def test_both_baselines_run_on_the_shipped_models():
    from gsc.models.library import SkillLibrary
    from gsc.planning.cem import cem_plan, policy_actions, policy_shooting
    from gsc.planning.problem import build, row_dims
    from gsc.planning.rollout import rollout
    from gsc.world.tasks import get, sample_scene

    task = get("hook_reach/1")
    scene, library = sample_scene("hook_reach/1", 0), SkillLibrary.load()
    params = CEMParams(prior="policy", population=32, iterations=2, elites=4)
    p = cem_plan(scene, task.skeleton, params, torch.Generator().manual_seed(0), library)
    K = len(task.skeleton)
    assert p.actions.shape == (K, 4) and abs(p.actions).max() <= 1.0
    assert [p.timings[k] for k in ("population", "iterations", "evaluated")] == [32, 2, 64]
    log_q = torch.log(torch.as_tensor(p.scores, dtype=torch.float64)).sum()
    assert p.timings["log_score"] == pytest.approx(float(log_q), abs=1e-4)
    shot = policy_shooting(scene, task.skeleton, params, torch.Generator().manual_seed(0), library)
    problem = build(scene, task.skeleton, [0.5] * K)
    prior = policy_actions(scene, problem, library, torch.Generator().manual_seed(0))
    assert torch.equal(torch.as_tensor(shot.actions), prior) and shot.timings["evaluated"] == 1
    assert p.timings["log_score"] >= shot.timings["log_score"] - 1e-4  # round 1 scored the prior
    candidates = torch.rand(8, K, 4, generator=torch.Generator().manual_seed(1)) * 2 - 1
    (states, q), (same, logits) = rollout(problem, library, candidates), rollout(problem, library, candidates, logits=True)
    assert torch.equal(states, same) and torch.allclose(torch.sigmoid(logits), q)  # one rollout, two readings of Q
    also, q_sa = rollout(problem, library, candidates, critic=True)  # the same states, each action judged where it is taken
    assert torch.equal(also, states)
    for k, step in enumerate(problem.skeleton):
        dims = torch.as_tensor(row_dims(problem.perms[k]))
        assert torch.allclose(q_sa[:, k], library.critic(step.primitive)(states[:, k][:, dims], candidates[:, k]))
    assert p.params.objective == "q_sa" and torch.allclose(torch.as_tensor(p.scores), rollout(
        problem, library, torch.as_tensor(p.actions)[None], critic=True)[1][0], atol=1e-6)
