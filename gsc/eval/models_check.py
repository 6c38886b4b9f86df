"""`gsc models check`: each skill model's own success in the simulator, beside its data's.

For each skill, `scenes` held-out scenes are drawn by `skill_scenes` from a random stream the
data never used. On each, the skill model samples the action conditioned on the current state
(a one-step skeleton through the planner, a single candidate: no ranking) and the simulator runs
it; the data-collection policy (heuristic plus noise, 10% uniform) is run on the same scene for the
data distribution's rate. `ranked_of` candidates ranked by Q are reported separately. `scene_set`
k > 0 draws another `scenes` held-out scenes, from stream CHECK_STREAM + k (disjoint from the data's
streams and from the other sets). The single samples are drawn with classifier-free guidance on
the start state (`PlanParams.start_guidance`) at weight `start_guidance`, 2 unless told otherwise:
one sample has no ranking to set back the places whose hand comes down beside a neighbour, and
guidance made them rarer (docs/history.md). Plans default to no guidance (0), their candidates
ranked and refined. Without `preset` a sample is the model's own (no repair, refinement or second
round); with one (`PlanParams.PRESETS`) it goes through that planner, the check's sampler settings
on top.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from gsc.data.collect import SKILL_IDS, VARIANT_WEIGHTS
from gsc.models.library import SKILLS, SkillLibrary
from gsc.planning.planner import PlanParams, plan
from gsc.world.primitives import PRIMITIVES
from gsc.world.sim import TableWorld
from gsc.world.skeleton import Step
from gsc.world.skill_scenes import SKILL_VARIANTS, sample_skill_scene

CHECK_STREAM = 7_777_777  # the data's streams are [seed, skill, shard]; this one is disjoint


@dataclass(frozen=True)
class ModelsCheckConfig:
    scenes: int = 200
    skills: tuple[str, ...] = SKILLS
    sampler: str = "fast"
    steps: int | None = None
    corrector: int = 0  # Langevin corrector steps per noise level (PlanParams.corrector)
    start_guidance: float = 2.0  # classifier-free guidance on the start state (PlanParams.start_guidance; 0: none, as plans)
    ranked_of: int = 8
    models: str | None = None  # checkpoint root (default: the shipped models)
    precision: str | None = None  # the score networks' ("fp32" or "bf16"; default: the library's default)
    scene_set: int = 0  # which held-out scenes: random stream CHECK_STREAM + scene_set
    preset: str | None = None  # plan each sample with this planner preset (default: the model's own sample)

    def __post_init__(self) -> None:
        if not (isinstance(self.scene_set, int) and self.scene_set >= 0):
            raise ValueError(f"scene_set must be a whole number >= 0, got {self.scene_set!r}")
        self.params()  # a bad preset or sampler setting fails here

    def params(self) -> PlanParams:
        """What each scene's one-step plan samples with."""
        sampling = {"sampler": self.sampler, "steps": self.steps, "candidates": self.ranked_of, "corrector": self.corrector,
                    "start_guidance": self.start_guidance}
        if self.preset is None:
            return PlanParams(**sampling, refine=0, rounds=1, constraints=())  # the model's own samples
        return PlanParams.preset(self.preset, **sampling)


def run_models_check(config: ModelsCheckConfig = ModelsCheckConfig(), progress: bool = True) -> dict:
    library = SkillLibrary.load(config.models, config.skills, config.precision)
    report: dict = {"skills": {}, "data_distribution": {}, f"ranked_of_{config.ranked_of}": {}, "scenes": config.scenes,
                    "sampler": config.sampler, "steps": config.params().num_steps,
                    "precision": library.precision, "corrector": config.corrector, "scene_set": config.scene_set,
                    "start_guidance": config.start_guidance, "preset": config.preset}
    bar = tqdm(total=config.scenes * len(config.skills), desc="models check", file=sys.stderr, disable=not progress)
    with TableWorld() as world:
        for skill in config.skills:
            rng = np.random.default_rng([CHECK_STREAM + config.scene_set, SKILL_IDS[skill]])
            variants = SKILL_VARIANTS[skill]
            weights = np.array([VARIANT_WEIGHTS[v] for v in variants])
            prim = PRIMITIVES[skill]
            wins = {"model": 0, "data": 0, "ranked": 0}
            for i in range(config.scenes):
                ss = sample_skill_scene(str(rng.choice(variants, p=weights / weights.sum())), world, rng)
                steps = [Step(skill, ss.args)]
                gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
                p = plan(ss.scene, steps, config.params(), gen, library)
                single = p.candidate_actions[0, 0]  # the first sample, as drawn: no ranking
                wins["model"] += prim.execute(world, ss.scene, ss.args, single).success
                wins["ranked"] += prim.execute(world, ss.scene, ss.args, p.actions[0]).success
                wins["data"] += prim.execute(world, ss.scene, ss.args, prim.sample(ss.scene, ss.args, rng)).success
                bar.update()
            report["skills"][skill] = wins["model"] / config.scenes
            report["data_distribution"][skill] = wins["data"] / config.scenes
            report[f"ranked_of_{config.ranked_of}"][skill] = wins["ranked"] / config.scenes
    bar.close()
    return report
