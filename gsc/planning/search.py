"""The `search` preset's potential: what the planner's ranking reads of a chain, as one log-number,
for the population search inside the sampler (gsc.diffusion.smc).

A chain's log-potential is the sum over its links of log Q(s, s') on its states, plus log Q along
its actions' rollout through the dynamics where the ranking reads that, plus `CHECK_WEIGHT` per
physical check passed (fractions count in part). The ranking sorts by the checks first, so a check
is worth more than any Q short of a near-certain failure.
"""

from __future__ import annotations

import numpy as np

CHECK_WEIGHT = 4.0  # log-potential per check passed: a passed check outweighs Q down to e^-4 = 0.02
Q_FLOOR = 1e-6  # Q below this counts as this: one hopeless link does not sink a chain below every other
START = 0.3  # the first search step, as a fraction of the sampler's steps: earlier estimates say little


def log_potential(assessed: dict) -> np.ndarray:
    """(N,) from an assessment of N chains (the planner's `_assess`: "scores" (N, K), "rollout_scores"
    (N, K) or None, "checks" name -> (N,))."""
    total = np.log(np.clip(assessed["scores"], Q_FLOOR, 1.0)).sum(1)
    if assessed["rollout_scores"] is not None:
        total = total + np.log(np.clip(assessed["rollout_scores"], Q_FLOOR, 1.0)).sum(1)
    for passed in assessed["checks"].values():
        total = total + CHECK_WEIGHT * passed
    return total


def search_steps(steps: int, levels: int) -> tuple[int, ...]:
    """`levels` sampler steps spread from `START` of the way to the one before the last (the last
    step's estimate is the chain itself: choosing there is the ranking's work)."""
    if levels <= 0:
        return ()
    first, last = min(int(round(START * steps)), steps - 2), steps - 2
    if last < 0:
        return (0,)
    return tuple(sorted({int(round(v)) for v in np.linspace(max(first, 0), last, levels)}))
