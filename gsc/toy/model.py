"""A tiny link model for the toy: one MLP eps-network per skill over [s, a, s'].

Trained with masked denoising on `parts` (gsc.diffusion.chain): each row is a joint row (all of
[s, a, s'] noised and predicted) or a marginal row (only s, or only s', is seen and predicted;
the other columns are zeroed at the input and left out of the loss), so one network gives the
joint eps and both state marginals the chain composer asks for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gsc.diffusion.chain import part_mask
from gsc.diffusion.schedule import CosineSchedule


@dataclass(frozen=True)
class LinkNetConfig:
    hidden: int = 64
    depth: int = 3  # hidden layers
    frequencies: int = 8  # sin/cos features of the noise level
    input_octaves: int = 8  # sin/cos features of every input at frequencies pi * 2^k, k < octaves


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 3000
    batch: int = 512
    lr: float = 4e-3
    part_probs: tuple[float, float, float] = (0.5, 0.25, 0.25)  # joint, s_in, s_out rows


class LinkEpsNet(nn.Module):
    """eps(x (M, 2S + A), t (M,), parts (M,)) -> (M, 2S + A); zero outside each row's part.

    The MLP predicts v = (eps - sigma_t x_t) / alpha_t (Salimans & Ho 2022), returned as
    eps = sigma_t x_t + alpha_t v: near t = 1, where eps ~ x_t, the network has nothing to learn
    and its errors are damped by alpha_t, which keeps x0_hat and its gradient (guidance) tame.
    """

    def __init__(
        self, state_dim: int, action_dim: int, schedule: CosineSchedule, config: LinkNetConfig, generator: torch.Generator
    ):
        super().__init__()
        self.state_dim, self.action_dim, self.schedule = state_dim, action_dim, schedule
        width = 2 * state_dim + action_dim
        self.register_buffer("freqs", math.pi * torch.arange(1, config.frequencies + 1, dtype=torch.float32))
        self.register_buffer("octaves", math.pi * 2.0 ** torch.arange(config.input_octaves, dtype=torch.float32))
        dims = [width * (1 + 2 * config.input_octaves) + 1 + 2 * config.frequencies + 3] + [config.hidden] * config.depth
        self.hidden = nn.ModuleList(nn.Linear(i, o) for i, o in zip(dims[:-1], dims[1:]))
        self.out = nn.Linear(config.hidden, width)
        self.initialize_weights(generator)

    @torch.no_grad()
    def initialize_weights(self, generator: torch.Generator) -> None:
        for layer in self.hidden:
            bound = 1.0 / math.sqrt(layer.in_features)
            layer.weight.uniform_(-bound, bound, generator=generator)
            layer.bias.zero_()
        self.out.weight.zero_()  # eps = 0 at the start of training
        self.out.bias.zero_()

    def forward(self, x: Tensor, t: Tensor, parts: Tensor) -> Tensor:
        mask = part_mask(parts, self.state_dim, self.action_dim)  # (M, W)
        alpha, sigma = self.schedule.alpha_sigma(t)  # (M,)
        u = torch.log(alpha / sigma)[:, None] / 8.0  # log-SNR, scaled to about [-0.6, 0.7]
        ft = u * self.freqs  # (M, F)
        xm = x * mask  # (M, W): the columns outside the part are zeroed, so they carry nothing
        fx = (xm[:, :, None] * self.octaves).flatten(1)  # (M, W * octaves): sharp edges need high frequencies
        h = torch.cat([xm, fx.sin(), fx.cos(), u, ft.sin(), ft.cos(), F.one_hot(parts, 3).to(x.dtype)], -1)
        for layer in self.hidden:
            h = F.silu(layer(h))  # (M, hidden)
        return (sigma[:, None] * x + alpha[:, None] * self.out(h)) * mask  # (M, W)

    def eps(self, x: Tensor, t: Tensor, parts: Tensor) -> Tensor:
        return self(x, t, parts)


def masked_denoising_loss(net: LinkEpsNet, x0: Tensor, generator: torch.Generator, part_probs: Tensor) -> Tensor:
    """v-prediction MSE over each row's part, with the part drawn per row. x0 (B, W).

    |v_hat - v|^2 = |eps_hat - eps|^2 / alpha_t^2: the eps loss reweighted so that the high-noise
    levels, where the chain picks its mode, are trained as well as the low ones.
    """
    B = x0.shape[0]
    t = torch.rand(B, generator=generator) ** 2  # denser near t = 0, where the regions' edges form
    eps = torch.randn(x0.shape, generator=generator)
    parts = torch.multinomial(part_probs, B, replacement=True, generator=generator)  # (B,)
    mask = part_mask(parts, net.state_dim, net.action_dim).to(x0.dtype)
    alpha, _ = net.schedule.alpha_sigma(t)
    err = ((net(net.schedule.noise(x0, t, eps), t, parts) - eps) / alpha[:, None]) ** 2 * mask
    return err.sum() / mask.sum()


def train_link_model(
    data: Tensor,
    state_dim: int,
    action_dim: int,
    schedule: CosineSchedule,
    generator: torch.Generator,
    net_config: LinkNetConfig = LinkNetConfig(),
    train_config: TrainConfig = TrainConfig(),
) -> LinkEpsNet:
    """Train one skill's link model on its transitions data (n, 2S + A); returns it in eval mode."""
    net = LinkEpsNet(state_dim, action_dim, schedule, net_config, generator)
    opt = torch.optim.Adam(net.parameters(), lr=train_config.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, train_config.steps)
    part_probs = torch.tensor(train_config.part_probs)
    for _ in range(train_config.steps):
        batch = data[torch.randint(len(data), (train_config.batch,), generator=generator)]
        loss = masked_denoising_loss(net, batch, generator, part_probs)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    return net.eval().requires_grad_(False)
