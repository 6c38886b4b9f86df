"""A skill library of small untrained networks: every code path of planning without checkpoints.

The tests, the studio benchmark and a studio started with `--untrained` use it; its plans are
noise, but they have the shapes, the trace and the scores of real ones.
"""

from __future__ import annotations

import torch

from gsc.diffusion.schedule import CosineSchedule
from gsc.models.classifier import ActionClassifier, ActionClassifierConfig, ClassifierConfig, SuccessClassifier
from gsc.models.dit import ScoreNet, ScoreNetConfig
from gsc.models.dynamics import DynamicsConfig, DynamicsModel
from gsc.models.library import SkillLibrary
from gsc.models.skill import SkillModel
from gsc.world.primitives import PRIMITIVES


def untrained_library(seed: int = 0) -> SkillLibrary:
    torch.manual_seed(seed)
    cfg = ScoreNetConfig(depth=1, hidden=32, heads=2)
    models = {s: SkillModel(s, ScoreNet(cfg).eval(), CosineSchedule(), PRIMITIVES[s].moves) for s in PRIMITIVES}
    classifiers = {s: SuccessClassifier(ClassifierConfig(hidden=16, layers=1)).eval() for s in PRIMITIVES}
    baseline = {**{("dynamics", s): DynamicsModel(DynamicsConfig(hidden=16, layers=1)).eval() for s in PRIMITIVES},
                **{("qa", s): ActionClassifier(ActionClassifierConfig(hidden=16, layers=1)).eval() for s in PRIMITIVES}}
    return SkillLibrary(models, classifiers, root=None, _baseline=baseline)
