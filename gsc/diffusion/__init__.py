"""Diffusion machinery, pure torch: schedule, samplers, known values, chain composition, guidance."""

from gsc.diffusion.chain import JOINT, S_IN, S_OUT, ChainEps, ChainLayout, Link, LinkModel, compose_chain, part_mask
from gsc.diffusion.constraints import (
    ChainView,
    Constraint,
    InsideRegion,
    KeepAway,
    Pin,
    SpreadPlacements,
    compile_constraints,
)
from gsc.diffusion.guidance import LogLikelihood, free_guided, guided
from gsc.diffusion.known import Known
from gsc.diffusion.samplers import SAMPLERS, Callback, Langevin, sample_ancestral, sample_ddim, sample_dpmpp_2m
from gsc.diffusion.schedule import CosineSchedule, EpsFn, time_grid

__all__ = [
    "JOINT",
    "S_IN",
    "S_OUT",
    "SAMPLERS",
    "Callback",
    "ChainEps",
    "ChainLayout",
    "ChainView",
    "Constraint",
    "CosineSchedule",
    "EpsFn",
    "InsideRegion",
    "KeepAway",
    "Known",
    "Langevin",
    "Link",
    "LinkModel",
    "LogLikelihood",
    "Pin",
    "SpreadPlacements",
    "compile_constraints",
    "compose_chain",
    "free_guided",
    "guided",
    "part_mask",
    "sample_ancestral",
    "sample_ddim",
    "sample_dpmpp_2m",
    "time_grid",
]
