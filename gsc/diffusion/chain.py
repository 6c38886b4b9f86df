"""Chain composition (the paper's Algorithm 1): per-link scores summed into one EpsFn over a chain.

A chain of K links is a flat vector of nodes [s0, a1, s1, a2, s2, ..., aK, sK] (state dim S,
action dim A; D = (K + 1) S + K A). Link k sees the window (s_{k-1}, a_k, s_k), laid out
[s_in, a, s_out] (width W = 2S + A), which is contiguous in the chain.

A link model is any object with

    eps(x (M, W), t (M,), parts (M,) long) -> (M, W)

where parts asks for 0 = JOINT eps over (s_in, a, s_out), 1 = S_IN marginal eps of s_in alone,
2 = S_OUT marginal eps of s_out alone. For 1 and 2 only the present part's columns are read; the
model must ignore (mask) the other input columns itself, the composer passes them as they are.

A chain may carry `Known` values (the start state, static features, untouched objects). The
composer then hands each model the known dims clean, with a bool mask `known (M, W)` saying which
they are (`eps(x, t, parts, known=...)`), so a model trained to condition on given values does so
exactly instead of relying on replacement alone; models without the argument get the noisy x as
before. Either way, wrap the chain with the same `Known` so the known dims come out exact.

The composed eps is

    sum_k eps_k(s_{k-1}, a_k, s_k)
      - sum_{k=1}^{K-1} [gamma_k eps_k^{s_out}(s_k) + (1 - gamma_k) eps_{k+1}^{s_in}(s_k)],

i.e. the chain density prod_k q_k / prod_k q_k(s_k)^gamma_k q_{k+1}(s_k)^(1 - gamma_k). gamma_k = 0
is the forward factorisation q_k(s_{k-1}, a_k, s_k) q_{k+1}(a_{k+1}, s_{k+1} | s_k): s_k is where
link k takes it (a rollout); gamma_k = 1 is the backward one: s_k is where link k + 1 can start.
Each call makes one `eps` call per distinct model, over every row that model serves.

Under autograd (constraint guidance differentiates through the chain) the rows whose output the
differentiated quantity does not read need no backward pass, and a constraint on a few nodes reads
few of them. So a differentiated call makes up to two calls per model: the rows whose output the
last backward pass read, recorded for autograd, and the others without a graph. The backward pass
checks what it meets: a row without a graph that it does reach after all is run again with one
and differentiated then, so the gradient is always the whole chain's; which rows it reached is
what the next call records.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from gsc.diffusion.known import Known

JOINT, S_IN, S_OUT = 0, 1, 2


class LinkModel(Protocol):
    def eps(self, x: Tensor, t: Tensor, parts: Tensor, known: Tensor | None = None) -> Tensor: ...


def part_mask(parts: Tensor, state_dim: int, action_dim: int) -> Tensor:
    """Which columns of [s_in, a, s_out] each row's part covers: bool (M, 2S + A)."""
    S, A = state_dim, action_dim
    col = torch.arange(2 * S + A, device=parts.device)  # (W,)
    p = parts[:, None]  # (M, 1)
    return (p == JOINT) | ((p == S_IN) & (col < S)) | ((p == S_OUT) & (col >= S + A))


@dataclass(frozen=True)
class Link:
    """One link of a chain: which model, the state-dim order it sees, its gamma at its s_out."""

    model_key: str
    perm: Tensor | None = None  # (S,) long: skill_state = canonical_state[..., perm]; None = identity
    gamma: float = 0.5


@dataclass(frozen=True)
class ChainLayout:
    """Where each node of a chain [s0, a1, s1, ..., aK, sK] lives in the flat vector."""

    state_dim: int
    action_dim: int
    num_links: int

    @property
    def dim(self) -> int:
        return (self.num_links + 1) * self.state_dim + self.num_links * self.action_dim

    @property
    def num_states(self) -> int:
        return self.num_links + 1

    def _state_index(self, k: int) -> int:
        if not -self.num_states <= k < self.num_states:
            raise IndexError(f"state node {k} out of range for a chain of {self.num_links} links")
        return k % self.num_states

    def _action_index(self, k: int) -> int:
        if not (1 <= k <= self.num_links or -self.num_links <= k <= -1):
            raise IndexError(f"action {k} out of range: actions are a1..a{self.num_links} (or -1 for the last)")
        return k if k > 0 else self.num_links + 1 + k

    def state_slice(self, k: int) -> slice:
        start = self._state_index(k) * (self.state_dim + self.action_dim)
        return slice(start, start + self.state_dim)

    def action_slice(self, k: int) -> slice:
        """Action a_k (k = 1..K, negative from the end) of link k."""
        start = (self._action_index(k) - 1) * (self.state_dim + self.action_dim) + self.state_dim
        return slice(start, start + self.action_dim)

    def link_slice(self, k: int) -> slice:
        """The window (s_{k-1}, a_k, s_k) of link k (k = 1..K)."""
        start = (self._action_index(k) - 1) * (self.state_dim + self.action_dim)
        return slice(start, start + 2 * self.state_dim + self.action_dim)

    def state(self, x: Tensor, k: int) -> Tensor:
        return x[..., self.state_slice(k)]  # (N, S)

    def action(self, x: Tensor, k: int) -> Tensor:
        return x[..., self.action_slice(k)]  # (N, A)

    def _blocks(self, x: Tensor) -> Tensor:
        """The chain's first K blocks [s_{k-1}, a_k] (..., K, S + A); the last state follows them."""
        K, S, A = self.num_links, self.state_dim, self.action_dim
        return x[..., : K * (S + A)].unflatten(-1, (K, S + A))

    def states(self, x: Tensor) -> Tensor:
        end = self.num_links * (self.state_dim + self.action_dim)
        return torch.cat([self._blocks(x)[..., : self.state_dim], x[..., None, end:]], dim=-2)  # (N, K + 1, S)

    def actions(self, x: Tensor) -> Tensor:
        return self._blocks(x)[..., self.state_dim :].contiguous()  # (N, K, A)

    def join(self, states: Tensor, actions: Tensor) -> Tensor:
        """Inverse of (states, actions): (N, K + 1, S), (N, K, A) -> (N, D)."""
        blocks = torch.cat([states[..., : self.num_links, :], actions], dim=-1).flatten(-2)
        return torch.cat([blocks, states[..., self.num_links, :]], dim=-1)

    def known_state(self, k: int, values: Tensor, dims: Sequence[int] | None = None) -> Known:
        """Hold state node k fixed to values (N or 1, S), in all its dims or only in `dims`."""
        sl = self.state_slice(k)
        full = torch.zeros(values.shape[:-1] + (self.dim,), dtype=values.dtype, device=values.device)
        full[..., sl] = values
        mask = torch.zeros(self.dim, dtype=torch.bool, device=values.device)
        chosen = torch.arange(sl.start, sl.stop) if dims is None else sl.start + torch.as_tensor(dims)
        mask[chosen] = True
        return Known(full, mask)


@dataclass(frozen=True)
class _ModelRows:
    """Every row one model serves in a chain: gather index, part and signed weight per column."""

    key: str
    index: Tensor  # (R, W) long: chain dim read (and written) by each model column
    parts: Tensor  # (R,) long
    coef: Tensor  # (R, W): +1 on a joint row, -weight on a marginal's present columns, 0 elsewhere


def _window_index(layout: ChainLayout, k: int, perm: Tensor | None) -> Tensor:
    """Chain dims feeding the model's [s_in, a, s_out] columns of link k, in the model's order, (W,)."""
    S, A = layout.state_dim, layout.action_dim
    p = torch.arange(S) if perm is None else perm.long()
    if sorted(p.tolist()) != list(range(S)):
        raise ValueError(f"link {k}: perm must be a permutation of range({S}), got {p.tolist()}")
    return layout.link_slice(k).start + torch.cat([p, S + torch.arange(A), S + A + p])


def _plan_rows(layout: ChainLayout, links: Sequence[Link]) -> list[_ModelRows]:
    S, A = layout.state_dim, layout.action_dim
    W = 2 * S + A
    rows: dict[str, list[tuple[Tensor, int, Tensor]]] = {}
    windows = [_window_index(layout, k + 1, link.perm) for k, link in enumerate(links)]
    for k, link in enumerate(links):
        if not 0.0 <= link.gamma <= 1.0:
            raise ValueError(f"link {k + 1}: gamma must be in [0, 1], got {link.gamma}")
        rows.setdefault(link.model_key, []).append((windows[k], JOINT, torch.ones(W)))
        if k + 1 == len(links):
            break  # the last link's s_out is the goal state: no neighbour to share it with
        shared = [(link, windows[k], S_OUT, link.gamma), (links[k + 1], windows[k + 1], S_IN, 1.0 - link.gamma)]
        for owner, window, part, weight in shared:
            if weight > 0.0:
                coef = -weight * part_mask(torch.tensor([part]), S, A)[0].float()
                rows.setdefault(owner.model_key, []).append((window, part, coef))
    return [
        _ModelRows(key, torch.stack([w for w, _, _ in r]), torch.tensor([p for _, p, _ in r]), torch.stack([c for _, _, c in r]))
        for key, r in rows.items()
    ]


class ChainEps:
    """The composed EpsFn over a whole chain (N, D); see the module docstring."""

    def __init__(
        self, models: Mapping[str, LinkModel], links: Sequence[Link], state_dim: int, action_dim: int, known: Known | None = None
    ):
        if not links:
            raise ValueError("a chain needs at least one link")
        missing = sorted({link.model_key for link in links} - set(models))
        if missing:
            raise ValueError(f"no link model for {missing}")
        self.layout = ChainLayout(state_dim, action_dim, len(links))
        self.models = models
        self.links = tuple(links)
        self._rows = _plan_rows(self.layout, self.links)
        self.known = known
        self._takes_known = {k: _accepts_known(m) for k, m in models.items()}
        self._read = {rows.key: torch.ones(len(rows.parts), dtype=torch.bool) for rows in self._rows}  # by the last backward

    def __call__(self, x: Tensor, t: Tensor) -> Tensor:
        out = torch.zeros_like(x)  # (N, D)
        differentiated = torch.is_grad_enabled() and x.requires_grad
        for rows in self._rows:
            every = torch.arange(len(rows.parts))
            if not differentiated:
                out = self._add(out, rows, every, self._rows_eps(rows, x, every, t))
                continue
            read = self._read[rows.key]
            recorded, unrecorded = every[read], every[~read]
            if recorded.numel():
                e = self._rows_eps(rows, x, recorded, t)
                e.register_hook(_marks_reached(read, recorded))
                out = self._add(out, rows, recorded, e)
            if unrecorded.numel():
                rows_eps = functools.partial(self._rows_eps, rows, t=t)
                e = _Unrecorded.apply(x, rows_eps, unrecorded, read)
                out = self._add(out, rows, unrecorded, e)
        return out

    def _rows_eps(self, rows: _ModelRows, x: Tensor, sel: Tensor, t: Tensor) -> Tensor:
        """The model's eps (R', N, W) on its rows `sel` (R',) of the chain x (N, D)."""
        N = x.shape[0]
        index = rows.index[sel].to(x.device)
        R, W = index.shape
        parts = rows.parts[sel].to(x.device).repeat_interleave(N)  # (R N,)
        model = self.models[rows.key]
        if self.known is not None and self._takes_known[rows.key]:
            given = self.known.apply(x)  # known dims clean
            mask = self.known.mask.to(x.device).expand(N, -1)  # (N, D)
            xr = given[:, index].transpose(0, 1).reshape(R * N, W)  # (R N, W), row r * N + n
            kr = mask[:, index].transpose(0, 1).reshape(R * N, W)
            e = model.eps(xr, t.repeat(R), parts, known=kr).reshape(R, N, W)
        else:
            xr = x[:, index].transpose(0, 1).reshape(R * N, W)
            e = model.eps(xr, t.repeat(R), parts).reshape(R, N, W)
        return e

    @staticmethod
    def _add(out: Tensor, rows: _ModelRows, sel: Tensor, e: Tensor) -> Tensor:
        """out (N, D) plus the rows' eps e (R', N, W), weighted, at the chain dims they write."""
        N, (R, _, W) = out.shape[0], e.shape
        coef = rows.coef[sel].to(device=out.device, dtype=out.dtype)[:, None, :]  # (R', 1, W)
        e = torch.where(coef != 0, e * coef, 0.0)
        return out.index_add(1, rows.index[sel].to(out.device).reshape(-1), e.transpose(0, 1).reshape(N, R * W))


def _reached(cot: Tensor) -> Tensor:
    """Which rows of a cotangent (R', N, W) are not all zero: (R',) bool."""
    return cot.flatten(1).ne(0).any(1)


def _marks_reached(read: Tensor, sel: Tensor):
    """A gradient hook on recorded rows `sel`: `read` says which of them the backward pass reached."""

    def hook(cot: Tensor) -> None:
        read[sel] = _reached(cot)

    return hook


class _Unrecorded(torch.autograd.Function):
    """Rows of a chain's eps computed without a graph; a backward pass that reaches some of them
    runs those again with one and differentiates them, and marks them read."""

    @staticmethod
    def forward(ctx, x: Tensor, rows_eps, sel: Tensor, read: Tensor) -> Tensor:
        ctx.rows_eps, ctx.sel, ctx.read = rows_eps, sel, read
        ctx.save_for_backward(x)
        return rows_eps(x, sel)

    @staticmethod
    def backward(ctx, cot: Tensor):
        hit = _reached(cot)
        if not hit.any():
            return None, None, None, None  # nothing downstream reads these rows: their gradient is zero
        (x,) = ctx.saved_tensors
        ctx.read.index_fill_(0, ctx.sel[hit], True)
        with torch.enable_grad():
            leaf = x.detach().requires_grad_(True)
            (grad,) = torch.autograd.grad(ctx.rows_eps(leaf, ctx.sel[hit]), leaf, cot[hit])
        return grad, None, None, None


def _accepts_known(model) -> bool:
    try:
        return "known" in inspect.signature(model.eps).parameters
    except (TypeError, ValueError):
        return False


def compose_chain(
    models: Mapping[str, LinkModel], links: Sequence[Link], state_dim: int, action_dim: int, known: Known | None = None
) -> ChainEps:
    """The chain's EpsFn: usable by every sampler, by `Known.wrap` and by `guided`."""
    return ChainEps(models, links, state_dim, action_dim, known)
