"""The sampler bench's FLOP count agrees with PyTorch's own counter, forward and guidance's backward."""

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from gsc.eval.bench_sampler import CountingModel, matmul_flops
from gsc.models.dit import JOINT, S_IN, S_OUT, ScoreNet, ScoreNetConfig


@pytest.mark.parametrize("whole", [0, 3])
@pytest.mark.parametrize("part, tokens", [(JOINT, 17), (S_IN, 8), (S_OUT, 8)])
def test_flops_per_row_match_pytorchs_count(part, tokens, whole):
    """`whole` rows of s and of s' given clean in every value: the network leaves those tokens out
    of its last block's output projection and MLP, and the count must say so."""
    cfg = ScoreNetConfig()
    net = ScoreNet(cfg).eval().requires_grad_(False)
    x, t, parts = torch.randn(4, cfg.width, requires_grad=True), torch.rand(4), torch.full((4,), part)
    known = torch.zeros(4, cfg.width, dtype=torch.bool)
    S, A, F = cfg.state_dim, cfg.action_dim, cfg.features
    known[:, : whole * F] = known[:, S + A : S + A + whole * F] = True
    given = whole * (2 if part == JOINT else 1)
    with FlopCounterMode(display=False) as forward:
        e = net(x, t, parts, known)
    with FlopCounterMode(display=False) as backward:
        torch.autograd.grad(e.square().sum(), x)
    assert matmul_flops(cfg, tokens, given=given) == pytest.approx(forward.get_total_flops() / 4, rel=0.03)
    assert matmul_flops(cfg, tokens, vjp=True, given=given) == pytest.approx(backward.get_total_flops() / 4, rel=0.03)
    if whole:  # the skipped work is a real part of the count, not inside its tolerance
        assert matmul_flops(cfg, tokens, given=given) < 0.95 * matmul_flops(cfg, tokens)


def test_counting_model_adds_the_backward_only_when_differentiated():
    from gsc.models.untrained import untrained_library

    model = CountingModel(untrained_library().models["pick"])
    cfg = model.net.cfg
    x, t, parts = torch.randn(3, cfg.width), torch.rand(3), torch.tensor([JOINT, S_IN, S_OUT])
    with torch.no_grad():
        model.eps(x, t, parts)
    plain = matmul_flops(cfg, 17) + 2 * matmul_flops(cfg, 8)
    assert model.flops == pytest.approx(plain)
    model.eps(x.requires_grad_(True), t, parts)
    assert model.flops == pytest.approx(2 * plain + matmul_flops(cfg, 17, vjp=True) + 2 * matmul_flops(cfg, 8, vjp=True))


def test_the_bench_names_the_cpu_it_ran_on():
    from pathlib import Path

    from gsc.eval.machine import cpu_model

    name = cpu_model()
    assert name and "\n" not in name
    info = Path("/proc/cpuinfo")
    if info.exists() and "model name" in info.read_text():
        assert f": {name}" in info.read_text()


def test_the_plan_bench_times_every_part_of_each_tasks_plans(tiny_models):
    from gsc.eval.bench_plan import PARTS, BenchPlanConfig, run_bench_plan

    report = run_bench_plan(BenchPlanConfig(tasks=("hook_reach/1",), plans=2, threads=1, preset="full", models=str(tiny_models)),
                            progress=False)
    row = report["tasks"]["hook_reach/1"]
    assert row["median_s"] > 0 and row["max_s"] >= row["median_s"] and len(row["rounds"]) == 2
    assert set(row["parts_median_s"]) == set(PARTS) and row["parts_median_s"]["sampling_s"] > 0
    assert row["parts_median_s"]["refine_s"] > 0 and row["parts_median_s"]["checks_s"] > 0  # the full preset refines and checks
    assert sum(row["parts_median_s"].values()) <= row["max_s"] * 1.01
    assert report["config"]["preset"] == "full" and report["config"]["cpu"] and report["slowest_task"] == "hook_reach/1"
