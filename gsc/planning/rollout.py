"""Rolling a skeleton's actions out through the skills' learned dynamics models s' = f(s, a).

Each step's model predicts the rows of its skill's order; what the chain holds fixed stays fixed
(the known dims, and every object the step leaves alone keeps its row, as in the GSC chain), and
Q(s, s') scores each predicted transition, or with `critic` Q(s, a) each action at its predicted
state (STAP's critic); with `logits`, the classifier's logit, which the CEM baselines rank by in
log space. The CEM baselines search through it; the GSC planner uses it to check its candidates'
actions (`gsc.planning.planner.rank`).
"""

from __future__ import annotations

import torch

from gsc.models.library import SkillLibrary
from gsc.planning.problem import ChainProblem, row_dims
from gsc.world import encoding as E


@torch.no_grad()
def advance(problem: ChainProblem, library: SkillLibrary, s: torch.Tensor, k: int, a: torch.Tensor,
            logits: bool = False, critic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Step k (1-based) from canonical states s (P, S) with actions a (P, 4): (s' (P, S), Q (P,)),
    Q(s, s') or with `critic` Q(s, a), or its logit (P,) with `logits`."""
    step = problem.skeleton[k - 1]
    dims = torch.as_tensor(row_dims(problem.perms[k - 1]))
    s2 = torch.empty_like(s)
    s2[:, dims] = library.dynamics(step.primitive)(s[:, dims], a)
    alone = torch.as_tensor(problem.left_alone(k)).repeat_interleave(E.F)  # (S,)
    s2 = torch.where(alone, s, s2)
    sl = problem.layout.state_slice(k)
    s2 = torch.where(problem.known.mask[sl], problem.known.values[sl], s2)
    q = library.critic(step.primitive) if critic else library.classifiers[step.primitive]
    return s2, (q.logits if logits else q)(s[:, dims], a if critic else s2[:, dims])


@torch.no_grad()
def rollout(problem: ChainProblem, library: SkillLibrary, actions: torch.Tensor,
            logits: bool = False, critic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll `actions` (P, K, 4) out from the start state: (states (P, K + 1, S), Q (P, K)), Q as in
    `advance`."""
    s = torch.as_tensor(problem.start.reshape(1, -1)).expand(actions.shape[0], -1)
    states, scores = [s], []
    for k in range(1, problem.num_links + 1):
        s, q = advance(problem, library, s, k, actions[:, k - 1], logits, critic)
        states.append(s)
        scores.append(q)
    return torch.stack(states, dim=1), torch.stack(scores, dim=1)
