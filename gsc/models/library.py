"""Loading the skill models: the shipped checkpoints in `assets/models/` unless told otherwise."""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, fields
from pathlib import Path

import torch

from gsc.diffusion.schedule import CosineSchedule
from gsc.memory import keep_freed_memory
from gsc.models import checkpoint as ckpt
from gsc.models.checkpoint import CheckpointError
from gsc.models.classifier import ActionClassifier, ActionClassifierConfig, ClassifierConfig, SuccessClassifier
from gsc.models.dit import ScoreNet, ScoreNetConfig
from gsc.models.dynamics import DynamicsConfig, DynamicsModel
from gsc.models.skill import SkillModel
from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES

DEFAULT_ROOT = Path(__file__).resolve().parents[2] / "assets" / "models"
SKILLS = tuple(PRIMITIVES)
PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16}  # the score networks' compute precision, by name


@functools.cache
def native_bf16() -> bool:
    """Whether this CPU computes bf16 in hardware (AVX-512 BF16 or AMX flags in /proc/cpuinfo)."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:  # not Linux: assume not
        return False
    return re.search(r"\b(avx512_bf16|amx_bf16)\b", flags) is not None


def default_precision() -> str:
    """bf16 where the CPU computes it natively (success matched fp32's: docs/results/models_check.json
    and README), fp32 elsewhere, where bf16 arithmetic is emulated and slower than fp32."""
    return "bf16" if native_bf16() else "fp32"


def resolve_precision(name: str | None) -> str:
    """`name` checked against PRECISIONS, or `default_precision()` for None."""
    name = name or default_precision()
    if name not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {name!r}")
    return name


def _dataclass_from(cls, data, path: Path):
    if not isinstance(data, dict):
        raise CheckpointError(f"{path.with_suffix('.json')}: architecture must be an object")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise CheckpointError(f"{path.with_suffix('.json')}: unknown architecture fields {unknown}")
    return cls(**data)


def load_skill_model(skill: str, root: str | Path | None = None, precision: torch.dtype = torch.float32) -> SkillModel:
    path = Path(root or DEFAULT_ROOT) / skill / "score"
    config = ckpt.read_config(path)
    ckpt.expect(config, "kind", "score_net", path)
    ckpt.expect(config, "skill", skill, path)
    ckpt.expect(config, "normalisation", E.NORMALISATION, path)
    ckpt.expect(config, "prediction", "v", path)
    ckpt.expect(config, "moves", list(PRIMITIVES[skill].moves), path)
    arch = _dataclass_from(ScoreNetConfig, config.get("architecture"), path)
    if arch.state_dim != E.STATE_DIM:
        raise CheckpointError(f"{path}.json: the network's state is {arch.rows} x {arch.features}, the encoding's {E.ROWS} x {E.F}")
    schedule = _dataclass_from(CosineSchedule, config.get("schedule"), path)
    net = ScoreNet(arch)
    ckpt.load_weights(path, net)
    net.eval()
    return SkillModel(skill, net, schedule, tuple(config["moves"]), precision)


def _load_small(skill: str, name: str, kind: str, model_cls, config_cls, root) -> torch.nn.Module:
    """A classifier or dynamics checkpoint: config checked, weights loaded, eval mode, frozen (they
    are only ever run, never trained further)."""
    path = Path(root or DEFAULT_ROOT) / skill / name
    config = ckpt.read_config(path)
    ckpt.expect(config, "kind", kind, path)
    ckpt.expect(config, "skill", skill, path)
    ckpt.expect(config, "normalisation", E.NORMALISATION, path)
    model = model_cls(_dataclass_from(config_cls, config.get("architecture"), path))
    ckpt.load_weights(path, model)
    return model.eval().requires_grad_(False)


def load_classifier(skill: str, root: str | Path | None = None) -> SuccessClassifier:
    return _load_small(skill, "q", "classifier", SuccessClassifier, ClassifierConfig, root)


def load_dynamics(skill: str, root: str | Path | None = None) -> DynamicsModel:
    return _load_small(skill, "dynamics", "dynamics", DynamicsModel, DynamicsConfig, root)


def load_critic(skill: str, root: str | Path | None = None) -> ActionClassifier:
    return _load_small(skill, "qa", "critic", ActionClassifier, ActionClassifierConfig, root)


BASELINE_PARTS = {"dynamics": load_dynamics, "qa": load_critic}  # what only the CEM baselines use, loaded on first use


@dataclass
class SkillLibrary:
    """Every skill's score model and classifier; the baselines' dynamics and Q(s, a) on first use."""

    models: dict[str, SkillModel]
    classifiers: dict[str, SuccessClassifier]
    root: Path | None
    _baseline: dict[tuple[str, str], torch.nn.Module] | None = None  # (part, skill) -> model, as loaded or given
    precision: str = "fp32"  # the score networks' (a key of PRECISIONS)

    def dynamics(self, skill: str) -> DynamicsModel:
        """The skill's learned dynamics s' = f(s, a) (for the CEM baselines)."""
        return self._baseline_part("dynamics", skill)

    def critic(self, skill: str) -> ActionClassifier:
        """The skill's Q(s, a) (for the CEM baselines)."""
        return self._baseline_part("qa", skill)

    def _baseline_part(self, part: str, skill: str) -> torch.nn.Module:
        if self._baseline is None:
            self._baseline = {}
        if (part, skill) not in self._baseline:
            if self.root is None:
                raise CheckpointError(f"this skill library was built in memory without a {part} model for {skill!r}")
            self._baseline[part, skill] = BASELINE_PARTS[part](skill, self.root)
        return self._baseline[part, skill]

    @staticmethod
    def load(root: str | Path | None = None, skills=SKILLS, precision: str | None = None) -> "SkillLibrary":
        """The skills' checkpoints under `root` (default: the shipped ones); `precision` a key of
        PRECISIONS, default `default_precision()`. Sets the process's allocator for planning
        (`keep_freed_memory`). The weights are frozen: planning differentiates through the score
        networks with respect to their inputs only, and autograd then keeps nothing for the weights."""
        keep_freed_memory()
        root, precision = Path(root or DEFAULT_ROOT), resolve_precision(precision)
        models = {s: load_skill_model(s, root, PRECISIONS[precision]) for s in skills}
        for m in models.values():
            m.net.requires_grad_(False)
        return SkillLibrary(models, {s: load_classifier(s, root) for s in skills}, root, precision=precision)
