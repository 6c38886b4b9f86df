"""`gsc bench sampler`: planner speed, measured side by side in one run on this machine.

On one 8-link skeleton (constrained_packing/3: pick/place x 4) with 32 candidates:

- `time_fast_s`, `time_ancestral_s`: wall time of a whole plan (marginals, known values and a
  spread-placements constraint with its autograd guidance included) with the default fast
  sampler and with the paper's 128-step ancestral sampler;
- `speedup_vs_official_structure`: the official code's sampler structure, timed on the same
  machine: a 24-block, 16-head, hidden-128 network, 256 steps, one network call per link per step
  on 32 candidates (a few of its steps are timed and extrapolated to 256), divided by `time_fast_s`;
- `matmul_fraction`: the fast plan's useful FLOP/s (the network's matrix-multiply FLOPs over the
  rows it served, each at its own token count: 17 for a joint row, 8 for a marginal, less what the
  last block skips for tokens given whole; plus those of the vector-Jacobian products constraint
  guidance takes through the network; over the plan's wall time) divided by this machine's matmul
  FLOP/s measured now, at the same precision, on matrices of the network's own shapes;
- `fast_over_ancestral_cost`, `cost_k16_over_k8` (the fast plan on 16 links over 8).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from gsc.eval.machine import cpu_model
from gsc.models.dit import JOINT, S_IN, S_OUT, ScoreNet, ScoreNetConfig
from gsc.models.library import PRECISIONS, SkillLibrary, native_bf16
from gsc.planning.planner import PlanParams, plan
from gsc.world.tasks import TASKS, sample_scene

OFFICIAL = ScoreNetConfig(hidden=128, depth=24, heads=16)


@dataclass(frozen=True)
class BenchConfig:
    candidates: int = 32
    official_steps_timed: int = 8
    repeats: int = 2
    models: str | None = None
    precision: str | None = None  # "fp32" or "bf16": the network's compute precision (default: the library's)


def matmul_flops(cfg: ScoreNetConfig, tokens: int, vjp: bool = False, given: float = 0.0) -> float:
    """Multiply-add FLOPs of one transition of `tokens` tokens (17 for a joint row, 8 for a marginal)
    through the network, attention included; with `vjp`, those of its vector-Jacobian product with
    respect to the input instead (what guidance adds: every linear layer's input gradient, four
    attention matmuls where the forward has two, nothing through adaLN, which sees only t). `given`
    of the tokens (a mean over rows may be fractional) have every value given clean: the last block
    skips their output projection and MLP and the final layer skips them (`ScoreNet._values`)."""
    h, T = cfg.hidden, tokens
    mlp = int(h * cfg.mlp_ratio)
    per_token = 2 * (h * 3 * h + h * h + h * mlp + mlp * h)  # qkv, proj, MLP
    attention = (4 if vjp else 2) * 2 * T * h  # scores and weighted sum (their gradients), per token
    adaln = 0.0 if vjp else 2 * h * 6 * h / T  # one per row, spread over its tokens
    blocks = cfg.depth * T * (per_token + attention + adaln)
    skipped = given * 2 * (h * h + h * mlp + mlp * h)  # in the last block
    embed_out = 2 * T * 2 * cfg.features * h + 2 * (T - given) * h * cfg.features
    return float(blocks - skipped + embed_out)


class CountingModel:
    """Wraps a link model and counts the network FLOPs it spends (forwards, and the vector-Jacobian
    products guidance takes through them)."""

    def __init__(self, model):
        self.model, self.flops, self.skill = model, 0.0, model.skill
        self.schedule, self.net = model.schedule, model.net

    def eps(self, x, t, parts, known=None):
        cfg, R = self.net.cfg, self.net.cfg.rows
        given = self.net.given(known, x.shape[0])  # (M, 2R + 1)
        differentiated = torch.is_grad_enabled() and x.requires_grad
        for part, tokens in ((JOINT, slice(None)), (S_IN, slice(0, R)), (S_OUT, slice(R + 1, None))):
            mine = given[parts.cpu() == part, tokens]  # (rows, T)
            n, T = mine.shape
            if n:
                mean_given = float(mine.sum()) / n
                self.flops += n * matmul_flops(cfg, T, given=mean_given)
                if differentiated:
                    self.flops += n * matmul_flops(cfg, T, vjp=True, given=mean_given)
        return self.model.eps(x, t, parts, known)


def machine_matmul_flops(cfg: ScoreNetConfig, rows: int, dtype: torch.dtype, seconds: float = 1.0) -> float:
    """FLOP/s of the network's own matrix shapes (tokens x hidden @ hidden x 4 hidden, ...) at `dtype`."""
    T = rows * (2 * cfg.rows + 1)
    h, m = cfg.hidden, int(cfg.hidden * cfg.mlp_ratio)
    shapes = [(T, h, 3 * h), (T, h, h), (T, h, m), (T, m, h)]
    mats = [(torch.randn(a, b, dtype=dtype), torch.randn(b, c, dtype=dtype)) for a, b, c in shapes]
    flops = sum(2 * a * b * c for a, b, c in shapes)
    for x, w in mats:
        x @ w
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for x, w in mats:
            x @ w
        n += 1
    return n * flops / (time.perf_counter() - start)


def time_official_structure(cfg: BenchConfig, links: int) -> float:
    """Seconds for a 256-step, one-call-per-link-per-step plan with the official 24-block network."""
    net = ScoreNet(OFFICIAL).eval()
    x = torch.randn(cfg.candidates, OFFICIAL.width)
    parts = torch.full((cfg.candidates,), JOINT, dtype=torch.long)
    t = torch.full((cfg.candidates,), 0.5)
    with torch.inference_mode():
        net(x, t, parts)  # warm up
        start = time.perf_counter()
        for _ in range(cfg.official_steps_timed):
            for _ in range(links):  # one network call per link, one after the other
                net(x, t, parts)
        per_step = (time.perf_counter() - start) / cfg.official_steps_timed
    return per_step * 256


def run_bench(cfg: BenchConfig = BenchConfig()) -> dict:
    library = SkillLibrary.load(cfg.models, ("pick", "place"), cfg.precision)
    precision = PRECISIONS[library.precision]
    counting = {k: CountingModel(m) for k, m in library.models.items()}
    counted = SkillLibrary(counting, library.classifiers, library.root, precision=library.precision)
    task = TASKS["constrained_packing/3"]
    scene = sample_scene(task, 0)
    constraint = ({"kind": "spread_placements", "weight": 1.0},)

    def timed(skeleton, sampler: str) -> tuple[float, float]:
        best, flops = float("inf"), 0.0
        for r in range(cfg.repeats):
            for m in counting.values():
                m.flops = 0.0
            params = PlanParams(sampler=sampler, candidates=cfg.candidates, constraints=constraint, alpha=1.0, refine=0, rounds=1)
            start = time.perf_counter()
            plan(scene, skeleton, params, torch.Generator().manual_seed(r), counted)
            best = min(best, time.perf_counter() - start)
            flops = sum(m.flops for m in counting.values())
        return best, flops

    eight = task.skeleton
    sixteen = tuple(eight) + tuple(eight)
    fast, fast_flops = timed(eight, "fast")
    ancestral, _ = timed(eight, "ancestral")
    fast16, _ = timed(sixteen, "fast")
    official = time_official_structure(cfg, len(eight))
    net_cfg = next(iter(library.models.values())).net.cfg
    useful = fast_flops / fast
    machine = machine_matmul_flops(net_cfg, rows=cfg.candidates * 22, dtype=precision)
    return {
        "time_fast_s": fast,
        "time_ancestral_s": ancestral,
        "official_structure_s": official,
        "speedup_vs_official_structure": official / fast,
        "matmul_fraction": useful / machine,
        "useful_gflops": useful / 1e9,
        "machine_matmul_gflops": machine / 1e9,
        "fast_over_ancestral_cost": fast / ancestral,
        "cost_k16_over_k8": fast16 / fast,
        "config": {"candidates": cfg.candidates, "links": len(eight), "precision": library.precision,
                   "fast_steps": PlanParams().num_steps, "ancestral_steps": PlanParams(sampler="ancestral").num_steps,
                   "threads": torch.get_num_threads(), "cpu": cpu_model(), "native_bf16": native_bf16()},
    }
