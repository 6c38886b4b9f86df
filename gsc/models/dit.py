"""The score network: a DiT-style transformer over one skill's (s, a, s') transition.

Tokens (17): the 8 rows of s, one action token, the 8 rows of s'. Each token's input is its values
and a known flag per value (1 where the value is given clean: the start state, static features,
objects the skill does not move), so one network serves joint, conditional and inpainting use.
Object identity enters as an embedding of the row's place in the skill's object order; time and
the asked-for part (joint, marginal of s, marginal of s') condition every block through adaLN-Zero.
A marginal runs on its own tokens only. The network predicts v = alpha eps - sigma x0.

Nothing is predicted for a value given clean: the loss never reads it (its weight is zero) and the
chain overwrites it. So a token whose values are all given (an empty row, the start state, an object
no step has moved yet: 58 % of the tokens of an 8-link packing chain) is left out of the last
block's residual branch after attention and out of the final layer: it still serves as a key and a
value, and its output is zero.

Sizes follow the paper's table: hidden 128, 4 blocks, 4 heads, MLP ratio 4, dropout 0.1.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

JOINT, S_IN, S_OUT = 0, 1, 2


@dataclass(frozen=True)
class ScoreNetConfig:
    rows: int = 8  # state rows (end effector + objects)
    features: int = 17  # features per row (gsc.world.encoding.F)
    action_dim: int = 4
    hidden: int = 128
    depth: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0
    dropout: float = 0.1

    @property
    def state_dim(self) -> int:
        return self.rows * self.features

    @property
    def width(self) -> int:
        return 2 * self.state_dim + self.action_dim

    def to_json(self) -> dict:
        return asdict(self)


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    return torch.addcmul(shift, x, 1 + scale)  # x (1 + scale) + shift in one pass (shift, scale broadcast to x)


class TimestepEmbedder(nn.Module):
    """t in [0, 1] -> sinusoidal features -> MLP."""

    def __init__(self, hidden: int, frequencies: int = 128):
        super().__init__()
        self.frequencies = frequencies
        self.mlp = nn.Sequential(nn.Linear(frequencies, hidden), nn.SiLU(), nn.Linear(hidden, hidden))

    def forward(self, t: Tensor) -> Tensor:
        half = self.frequencies // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
        args = (1000.0 * t.float())[:, None] * freqs[None]  # (M, half), in fp32 whatever the network's precision
        features = torch.cat([torch.cos(args), torch.sin(args)], dim=-1).to(self.mlp[0].weight.dtype)
        return self.mlp(features)  # (M, hidden)


class Block(nn.Module):
    """Transformer block with adaLN-Zero conditioning."""

    def __init__(self, cfg: ScoreNetConfig):
        super().__init__()
        h = cfg.hidden
        self.heads = cfg.heads
        self.norm1 = nn.LayerNorm(h, elementwise_affine=False, eps=1e-6)
        self.qkv = nn.Linear(h, 3 * h)
        self.proj = nn.Linear(h, h)
        self.norm2 = nn.LayerNorm(h, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(nn.Linear(h, int(h * cfg.mlp_ratio)), nn.GELU(), nn.Linear(int(h * cfg.mlp_ratio), h))
        self.drop = nn.Dropout(cfg.dropout)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(h, 6 * h))

    def attention(self, x: Tensor) -> Tensor:
        """The heads' weighted values (M, T, h), before the output projection. Softmax attention
        written out: over 17 tokens two batched matmuls are all it takes, and its backward
        (constraint guidance differentiates through the network) stays fast in bf16, where
        PyTorch's fused CPU kernel is several times slower than the forward. q, k and v are made
        contiguous in one copy (batched matmuls on strided heads run a few times slower) and the
        softmax runs in fp32 whatever the network's precision (on CPU, bf16's softmax and its
        backward are the slower ones)."""
        M, T, H = x.shape
        q, k, v = self.qkv(x).reshape(M, T, 3, self.heads, H // self.heads).permute(2, 0, 3, 1, 4).contiguous()  # (M, heads, T, d)
        scores = (q @ k.transpose(-1, -2)).float() * q.shape[-1] ** -0.5  # (M, heads, T, T)
        weights = torch.softmax(scores, dim=-1).to(v.dtype)
        return (weights @ v).transpose(1, 2).reshape(M, T, H)

    def forward(self, x: Tensor, c: Tensor, keep: Tensor | None = None) -> Tensor:
        """Tokens x (M, T, h) conditioned on c (M, h) -> (M, T, h); with `keep` (flat indices into the
        M T tokens) only those tokens come out, (len(keep), h), though all of them are attended to."""
        shift1, scale1, gate1, shift2, scale2, gate2 = self.adaLN_modulation(c).chunk(6, dim=-1)
        mixed = self.attention(modulate(self.norm1(x), shift1[:, None], scale1[:, None]))
        if keep is None:
            gate1, shift2, scale2, gate2 = (m[:, None] for m in (gate1, shift2, scale2, gate2))  # over the tokens
        else:
            row = keep // x.shape[1]  # each kept token's row
            x, mixed = x.flatten(0, 1)[keep], mixed.flatten(0, 1)[keep]  # (K, h)
            gate1, shift2, scale2, gate2 = (m[row] for m in (gate1, shift2, scale2, gate2))
        x = torch.addcmul(x, gate1, self.drop(self.proj(mixed)))
        return torch.addcmul(x, gate2, self.drop(self.mlp(modulate(self.norm2(x), shift2, scale2))))


class FinalLayer(nn.Module):
    def __init__(self, hidden: int, out_state: int, out_action: int):
        super().__init__()
        self.norm = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 2 * hidden))
        self.state = nn.Linear(hidden, out_state)
        self.action = nn.Linear(hidden, out_action)

    def modulated(self, x: Tensor, c: Tensor, row: Tensor) -> Tensor:
        """Flat tokens x (K, h), each conditioned on c (M, h) at its `row` (K,)."""
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=-1)
        return modulate(self.norm(x), shift[row], scale[row])


class ScoreNet(nn.Module):
    """v-prediction over flat transitions x = [s_in (R F), a (A), s_out (R F)]."""

    def __init__(self, cfg: ScoreNetConfig = ScoreNetConfig()):
        super().__init__()
        self.cfg = cfg
        h, F, A, R = cfg.hidden, cfg.features, cfg.action_dim, cfg.rows
        self.state_embedder = nn.Linear(2 * F, h)  # values and their known flags
        self.action_embedder = nn.Linear(2 * A, h)
        self.object_embedder = nn.Embedding(R, h)  # place in the skill's object order (0 = end effector)
        self.token_type = nn.Embedding(3, h)  # s, a, s'
        self.t_embedder = TimestepEmbedder(h)
        self.part_embedder = nn.Embedding(3, h)  # joint, marginal of s, marginal of s'
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.depth))
        self.final_layer = FinalLayer(h, F, A)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        def basic(m: nn.Module) -> None:
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

        self.apply(basic)
        for emb in (self.object_embedder, self.token_type, self.part_embedder):
            nn.init.normal_(emb.weight, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[2].weight, std=0.02)
        for block in self.blocks:  # adaLN-Zero: every block starts as the identity
            nn.init.zeros_(block.adaLN_modulation[-1].weight)
            nn.init.zeros_(block.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final_layer.adaLN_modulation[-1].weight)
        nn.init.zeros_(self.final_layer.adaLN_modulation[-1].bias)
        for lin in (self.final_layer.state, self.final_layer.action):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    def split(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        R, F, A = self.cfg.rows, self.cfg.features, self.cfg.action_dim
        S = R * F
        return x[:, :S].reshape(-1, R, F), x[:, S : S + A], x[:, S + A :].reshape(-1, R, F)

    def embed(self, x: Tensor, known: Tensor | None) -> Tensor:
        """Tokens (M, 2R + 1, h) of the flat inputs and their known flags."""
        k = torch.zeros_like(x) if known is None else known.to(x.dtype)
        (s, a, s2), (ks, ka, ks2) = self.split(x), self.split(k)
        obj = self.object_embedder.weight  # (R, h)
        types = self.token_type.weight  # (3, h)
        return torch.cat(
            [
                self.state_embedder(torch.cat([s, ks], -1)) + obj + types[0],  # (M, R, h)
                (self.action_embedder(torch.cat([a, ka], -1)) + types[1])[:, None],  # (M, 1, h)
                self.state_embedder(torch.cat([s2, ks2], -1)) + obj + types[2],  # (M, R, h)
            ],
            dim=1,
        )

    def given(self, known: Tensor | None, M: int) -> Tensor:
        """Which of the 2R + 1 tokens of each row have every value given clean: (M, 2R + 1) bool."""
        if known is None:
            return torch.zeros(M, 2 * self.cfg.rows + 1, dtype=torch.bool)
        s, a, s2 = self.split(known)
        return torch.cat([s.all(-1), a.all(-1, keepdim=True), s2.all(-1)], dim=1)

    def forward(self, x: Tensor, t: Tensor, parts: Tensor, known: Tensor | None = None) -> Tensor:
        """x (M, W), t (M,), parts (M,) long, known (M, W) bool or None -> v (M, W), zero where known
        gives a whole token.

        Joint rows run on all 17 tokens; marginal rows, of s and of s' together, on their own 8 only
        (the same result as masking the others out of attention, at half the cost).
        """
        M, R, A = x.shape[0], self.cfg.rows, self.cfg.action_dim
        S = self.cfg.state_dim
        tokens = self.embed(x, known)  # (M, 2R + 1, h)
        given = self.given(known, M).to(x.device)  # (M, 2R + 1)
        c = self.t_embedder(t) + self.part_embedder(parts)  # (M, h)
        out = x.new_zeros(M, 2 * S + A)
        joint, s_in, s_out = ((parts == part).nonzero().squeeze(-1) for part in (JOINT, S_IN, S_OUT))
        if joint.numel():
            v = self._values(tokens[joint], c[joint], given[joint], action_token=R).to(out.dtype)  # (J, 2R + 1, F)
            out[joint] = torch.cat([v[:, :R].reshape(-1, S), v[:, R, :A], v[:, R + 1 :].reshape(-1, S)], dim=-1)
        if s_in.numel() or s_out.numel():
            v = self._values(torch.cat([tokens[s_in, :R], tokens[s_out, R + 1 :]]), c[torch.cat([s_in, s_out])],
                             torch.cat([given[s_in, :R], given[s_out, R + 1 :]])).reshape(-1, S).to(out.dtype)  # (I + O, S)
            out[s_in, :S] = v[: s_in.numel()]
            out[s_out, S + A :] = v[s_in.numel() :]
        return out

    def _values(self, h: Tensor, c: Tensor, given: Tensor, action_token: int | None = None) -> Tensor:
        """Tokens h (M, T, h) through the blocks, conditioned on c (M, h), to values (M, T, F): the
        final layer's state head, its action head at `action_token` (its first A of F), zero at the
        `given` (M, T) tokens, which the last block leaves out but for attending to them."""
        M, T = given.shape
        keep = (~given).flatten().nonzero().squeeze(-1)  # (K,) flat token indices
        *first, last = self.blocks
        for block in first:
            h = block(h, c)
        h = last(h, c, keep) if keep.numel() < M * T else last(h, c).flatten(0, 1)  # (K, h)
        h = self.final_layer.modulated(h, c, keep // T)
        values = h.new_zeros(M * T, self.cfg.features)
        action = keep % T == action_token if action_token is not None else torch.zeros_like(keep, dtype=torch.bool)
        values[keep[~action]] = self.final_layer.state(h[~action])
        values[keep[action], : self.cfg.action_dim] = self.final_layer.action(h[action])
        return values.reshape(M, T, -1)
