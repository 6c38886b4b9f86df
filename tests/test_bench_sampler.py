"""The sampler bench's FLOP count agrees with PyTorch's own counter, forward and guidance's backward."""

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from gsc.eval.bench_sampler import CountingModel, matmul_flops
from gsc.models.dit import JOINT, S_IN, S_OUT, ScoreNet, ScoreNetConfig


@pytest.mark.parametrize("part, tokens", [(JOINT, 17), (S_IN, 8), (S_OUT, 8)])
def test_flops_per_row_match_pytorchs_count(part, tokens):
    cfg = ScoreNetConfig()
    net = ScoreNet(cfg).eval().requires_grad_(False)
    x, t, parts = torch.randn(4, cfg.width, requires_grad=True), torch.rand(4), torch.full((4,), part)
    with FlopCounterMode(display=False) as forward:
        e = net(x, t, parts)
    with FlopCounterMode(display=False) as backward:
        torch.autograd.grad(e.square().sum(), x)
    assert matmul_flops(cfg, tokens) == pytest.approx(forward.get_total_flops() / 4, rel=0.03)
    assert matmul_flops(cfg, tokens, vjp=True) == pytest.approx(backward.get_total_flops() / 4, rel=0.03)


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

    from gsc.eval.bench_sampler import cpu_model

    name = cpu_model()
    assert name and "\n" not in name
    info = Path("/proc/cpuinfo")
    if info.exists() and "model name" in info.read_text():
        assert f": {name}" in info.read_text()
