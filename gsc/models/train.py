"""`gsc train --skill S`: the skill's score network (on its successes), Q(s, s'), and for the CEM
baselines Q(s, a) and the dynamics model (on everything).

Outputs in `OUT/SKILL/`: `score.safetensors` + `score.json` (EMA weights), `q.*`, `qa.*`,
`dynamics.*`, `loss.png`, `train_log.json` and `card.md` (data counts, training time, final losses,
held-out metrics); `--parts` retrains some of q, qa, dynamics (a Q(s, a) rewrites its line of the
card). Held-out data: every transition whose episode number falls in the last tenth modulo 10, so
the split does not depend on the order shards were written in.

With `init` (a checkpoint root), the score network starts from that root's weights for the skill
instead of from scratch (fine-tuning: a fresh warm-up and cosine schedule over `steps`); its
checkpoint and card record where it started and the steps it had before.
"""

from __future__ import annotations

import copy
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from gsc.data.dataset import TransitionDataset
from gsc.diffusion.schedule import CosineSchedule
from gsc.models import checkpoint as ckpt
from gsc.models.checkpoint import CheckpointError
from gsc.models.classifier import ActionClassifier, ActionClassifierConfig, ClassifierConfig, SuccessClassifier, auroc
from gsc.models.dit import ScoreNet, ScoreNetConfig
from gsc.models.dynamics import DynamicsConfig, DynamicsModel
from gsc.models.library import load_skill_model
from gsc.models.skill import loss_weights, training_masks
from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES

HELD_OUT = 0.1
Q_METRICS = ("held_out_accuracy", "held_out_auroc", "held_out_transitions", "held_out_success_fraction")
PARTS = ("q", "qa", "dynamics", "score")  # "score" only with all the rest


@dataclass(frozen=True)
class TrainConfig:
    skill: str
    data: str = "data"
    out: str = "assets/models"
    steps: int = 10000
    batch: int = 256
    lr: float = 5e-4
    warmup: int = 500
    ema: float = 0.999
    q_steps: int = 4000
    q_batch: int = 512
    q_lr: float = 1e-3
    dynamics_steps: int = 3000
    seed: int = 0
    threads: int = 2
    successes: int | None = None  # use the dataset prefix with this many successes (None: all shards)
    parts: tuple[str, ...] = PARTS  # which of the skill's models to train
    eval_every: int = 500
    init: str | None = None  # checkpoint root: fine-tune the skill's score network from it
    min_hand_room: float | None = None  # place only: the score network learns from successes whose hand kept this far (m)

    @property
    def directory(self) -> Path:
        return Path(self.out) / self.skill


def _tensor(a: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)


def split(data: TransitionDataset) -> tuple[np.ndarray, np.ndarray]:
    held = (data.data["episode"] % 10) >= int(10 * (1 - HELD_OUT))
    return ~held, held


def score_examples(cfg: TrainConfig, data: TransitionDataset) -> np.ndarray:
    """Which transitions the score network learns from: the successes, and with `min_hand_room`
    (place only) those whose hand letting go kept at least that far from anything reaching up to it
    (`Place.hand_room`), so that its samples do not imitate the lucky ones that brushed a neighbour."""
    ok = data.data["success"].astype(bool)
    if cfg.min_hand_room is None:
        return ok
    if cfg.skill != "place":
        raise ValueError(f"min_hand_room filters place data, not {cfg.skill!r}")
    return ok & (data.hand_rooms() >= cfg.min_hand_room)


def lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    progress = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * progress)))


def _batch_loss(net, schedule, s, a, s2, moves, gen, cfg_net: ScoreNetConfig):
    """v-prediction loss of one batch with masks drawn as planning uses them."""
    M = s.shape[0]
    parts, known = training_masks(s, s2, moves, gen)
    x0 = torch.cat([s.reshape(M, -1), a, s2.reshape(M, -1)], dim=-1)  # (M, W)
    t = torch.rand(M, generator=gen)
    eps = torch.randn(x0.shape, generator=gen)
    x_t = torch.where(known, x0, schedule.noise(x0, t, eps))  # known dims are given clean
    alpha, sigma = schedule.alpha_sigma(t)
    v_target = alpha[:, None] * eps - sigma[:, None] * x0
    w = loss_weights(parts, known, cfg_net.state_dim, cfg_net.action_dim)
    v = net(x_t, t, parts, known)
    return ((v - v_target) ** 2 * w).sum(-1).mean()


def fit(model: torch.nn.Module, opt: torch.optim.Optimizer, loss_of, held_out, *, examples: torch.Tensor, batch: int,
        steps: int, lr, gen: torch.Generator, every: int, desc: str, progress: bool, clip: float | None = None,
        average: torch.nn.Module | None = None, decay: float = 0.0, snapshot=None) -> dict:
    """The one training loop: `steps` optimiser steps on `loss_of(indices)` of batches drawn from
    `examples` with `gen`, at learning rate `lr(step)`, the gradient's norm clipped to `clip` where
    given, the weights averaged into `average` (EMA, `decay` at most) where given; every `every`
    steps and at the last the mean training loss since and `held_out()` are logged (the history
    returned) and `snapshot(step, history)` called."""
    history = {"step": [], "train": [], "held_out": []}
    running = []
    bar = tqdm(range(steps), desc=desc, file=sys.stderr, disable=not progress)
    for step in bar:
        idx = examples[torch.randint(len(examples), (batch,), generator=gen)]
        for group in opt.param_groups:
            group["lr"] = lr(step)
        model.train()
        loss = loss_of(idx)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if clip is not None:
            torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        opt.step()
        if average is not None:
            with torch.no_grad():
                d = min(decay, (1 + step) / (10 + step))
                for pe, p in zip(average.parameters(), model.parameters()):
                    pe.mul_(d).add_(p.detach(), alpha=1 - d)
        running.append(loss.item())
        if (step + 1) % every == 0 or step + 1 == steps:
            held = held_out()
            history["step"].append(step + 1)
            history["train"].append(float(np.mean(running)))
            history["held_out"].append(held)
            running = []
            bar.set_postfix(loss=f"{history['train'][-1]:.4f}", held_out=f"{held:.4f}")
            if snapshot is not None:
                snapshot(step + 1, history)
    return history


def cosine(lr: float, steps: int):
    """Learning rate at each step: cosine from `lr` to 0 over `steps`."""
    return lambda step: lr * 0.5 * (1 + math.cos(math.pi * step / steps))


def train_score(cfg: TrainConfig, data: TransitionDataset, progress: bool = True, snapshot=None,
                net: ScoreNet | None = None) -> tuple[ScoreNet, dict]:
    """Train `net` (default: `starting_net(cfg)`) on `score_examples`; `snapshot(ema, step, history)`
    is called at every evaluation point."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    train_idx, held_idx = split(data)
    ok = score_examples(cfg, data)
    s_all, s2_all = (torch.as_tensor(v) for v in data.skill_states())
    a_all = _tensor(data.data["action"])
    tr = torch.as_tensor(np.flatnonzero(train_idx & ok))
    va = torch.as_tensor(np.flatnonzero(held_idx & ok))
    moves = PRIMITIVES[cfg.skill].moves
    net = starting_net(cfg) if net is None else net
    net_cfg = net.cfg
    ema = copy.deepcopy(net).eval()
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=0.0)
    schedule = CosineSchedule()
    history = fit(
        net, opt, lambda idx: _batch_loss(net, schedule, s_all[idx], a_all[idx], s2_all[idx], moves, gen, net_cfg),
        lambda: held_out_loss(ema, schedule, s_all[va], a_all[va], s2_all[va], moves, net_cfg, cfg.seed),
        examples=tr, batch=cfg.batch, steps=cfg.steps, lr=lambda step: lr_at(step, cfg), gen=gen, every=cfg.eval_every,
        desc=f"train {cfg.skill} score net", progress=progress, clip=1.0, average=ema, decay=cfg.ema,
        snapshot=None if snapshot is None else lambda step, hist: snapshot(ema, step, hist),
    )
    return ema, {"examples": int(ok.sum()), **history}


def starting_net(cfg: TrainConfig) -> ScoreNet:
    """A fresh network, or with `cfg.init` the skill's checkpointed one (checked as any load is)."""
    if cfg.init is None:
        return ScoreNet(ScoreNetConfig())
    net = load_skill_model(cfg.skill, cfg.init).net
    if net.cfg != ScoreNetConfig():
        raise CheckpointError(f"{Path(cfg.init) / cfg.skill / 'score'}.json: architecture {net.cfg.to_json()} "
                              f"is not the one this code trains ({ScoreNetConfig().to_json()})")
    return net.float()


def init_record(cfg: TrainConfig) -> dict:
    """What a fine-tuned score network started from (empty for one trained from scratch)."""
    if cfg.init is None:
        return {}
    config = ckpt.read_config(Path(cfg.init) / cfg.skill / "score")
    metrics = config.get("metrics", {})
    return {"init": {"root": cfg.init, "steps": metrics.get("total_steps", metrics.get("steps")),
                     "data_hash": config.get("data", {}).get("hash")}}


@torch.no_grad()
def held_out_loss(net, schedule, s, a, s2, moves, net_cfg, seed: int, repeats: int = 4) -> float:
    gen = torch.Generator().manual_seed(seed + 1)  # the same noise every evaluation: comparable points
    net.eval()
    if len(s) == 0:
        return float("nan")
    losses = []
    for _ in range(repeats):
        for i in range(0, len(s), 1024):
            losses.append(float(_batch_loss(net, schedule, s[i : i + 1024], a[i : i + 1024], s2[i : i + 1024], moves, gen, net_cfg)))
    return float(np.mean(losses))


def train_classifier(cfg: TrainConfig, data: TransitionDataset, progress: bool = True,
                     critic: bool = False) -> tuple[SuccessClassifier | ActionClassifier, dict]:
    """Q(s, s'), or with `critic` Q(s, a), by class-balanced BCE; its held-out accuracy and AUROC."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed + 7)
    train_idx, held_idx = split(data)
    s_all, s2_all = (torch.as_tensor(v).reshape(len(data), -1) for v in data.skill_states())
    if critic:
        s2_all = _tensor(data.data["action"])  # the second input: the action instead of the next state
    y_all = torch.as_tensor(data.data["success"]).float()
    tr, va = torch.as_tensor(np.flatnonzero(train_idx)), torch.as_tensor(np.flatnonzero(held_idx))
    pos = float(y_all[tr].mean())
    pos_weight = torch.tensor((1 - pos) / max(pos, 1e-6))  # balance successes and failures
    model = (ActionClassifier(ActionClassifierConfig(state_dim=s_all.shape[1], action_dim=s2_all.shape[1])) if critic
             else SuccessClassifier(ClassifierConfig(state_dim=s_all.shape[1])))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.q_lr, weight_decay=1e-4)

    def bce(idx: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.binary_cross_entropy_with_logits(model.logits(s_all[idx], s2_all[idx]), y_all[idx],
                                                                    pos_weight=pos_weight)

    @torch.no_grad()
    def held_out() -> float:
        model.eval()
        return float(bce(va)) if len(va) else float("nan")

    history = fit(model, opt, bce, held_out, examples=tr, batch=cfg.q_batch, steps=cfg.q_steps, lr=cosine(cfg.q_lr, cfg.q_steps),
                  gen=gen, every=cfg.eval_every, desc=f"train {cfg.skill} {'Q(s, a)' if critic else 'Q'}", progress=progress)
    model.eval()
    with torch.no_grad():
        q = model(s_all[va], s2_all[va])
    y = y_all[va].bool()
    metrics = {"held_out_accuracy": float(((q > 0.5) == y).float().mean()), "held_out_auroc": auroc(q, y),
               "held_out_transitions": int(len(va)), "held_out_success_fraction": float(y.float().mean())}
    return model, {**history, **metrics}


def train_dynamics(cfg: TrainConfig, data: TransitionDataset, progress: bool = True) -> tuple[DynamicsModel, dict]:
    """s' = f(s, a) on every transition (the CEM baselines' model), MSE on the normalised state."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed + 11)
    train_idx, held_idx = split(data)
    s_all, s2_all = (torch.as_tensor(v).reshape(len(data), -1) for v in data.skill_states())
    a_all = _tensor(data.data["action"])
    tr, va = torch.as_tensor(np.flatnonzero(train_idx)), torch.as_tensor(np.flatnonzero(held_idx))
    model = DynamicsModel(DynamicsConfig(state_dim=s_all.shape[1]))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.q_lr)

    def mse(idx: torch.Tensor) -> torch.Tensor:
        return ((model(s_all[idx], a_all[idx]) - s2_all[idx]) ** 2).mean()

    @torch.no_grad()
    def held_out() -> float:
        return float(mse(va))

    history = fit(model, opt, mse, held_out, examples=tr, batch=cfg.q_batch,
                  steps=cfg.dynamics_steps, lr=cosine(cfg.q_lr, cfg.dynamics_steps), gen=gen, every=cfg.eval_every,
                  desc=f"train {cfg.skill} dynamics", progress=progress)
    model.eval()
    return model, history


def plot_losses(path: Path, skill: str, score_hist: dict, q_hist: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, hist, title in ((axes[0], score_hist, "score network (weighted v-MSE)"), (axes[1], q_hist, "Q(s, s') (weighted BCE)")):
        ax.plot(hist["step"], hist["train"], label="train")
        ax.plot(hist["step"], hist["held_out"], label="held out")
        ax.set_title(f"{skill}: {title}")
        ax.set_xlabel("step")
        if all(v > 0 for v in hist["train"] + hist["held_out"]):
            ax.set_yscale("log")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def train(cfg: TrainConfig, progress: bool = True) -> dict:
    torch.set_num_threads(cfg.threads)
    data = TransitionDataset.load(cfg.data, cfg.skill, cfg.successes)
    out = cfg.directory
    out.mkdir(parents=True, exist_ok=True)
    summary = data.summary()
    common = {"skill": cfg.skill, "normalisation": E.NORMALISATION, "data": {"hash": data.digest(), **summary},
              "train_config": asdict(cfg)}
    unknown = sorted(set(cfg.parts) - set(PARTS))
    if unknown:
        raise ValueError(f"unknown model parts {unknown} (known: {', '.join(PARTS)})")
    if set(cfg.parts) != set(PARTS):
        if cfg.init is not None:
            raise ValueError(f"init fine-tunes the score network, which parts {list(cfg.parts)} leave out")
        if "score" in cfg.parts:  # refused before anything is trained or written
            raise ValueError("the score network is trained together with the rest (leave --parts out)")
        return _train_parts(cfg, data, common, progress)
    # loaded and checked before anything is written: `out` may be the root it starts from
    started, first = init_record(cfg), starting_net(cfg)
    before = (started.get("init") or {}).get("steps") or 0
    q_hist, q_seconds = _train_and_save_q(cfg, data, common, progress)
    q_metrics = {k: q_hist[k] for k in Q_METRICS}
    qa_hist, qa_seconds = _train_and_save_q(cfg, data, common, progress, critic=True)
    dyn_hist = _train_and_save_dynamics(cfg, data, common, progress)

    def save_score(net: ScoreNet, step: int, hist: dict, seconds: float) -> None:
        ckpt.save(out / "score", net, {
            **common, **started, "kind": "score_net", "architecture": ScoreNetConfig().to_json(), "schedule": asdict(CosineSchedule()),
            "prediction": "v", "moves": list(PRIMITIVES[cfg.skill].moves),
            "metrics": {"steps": step, "total_steps": before + step, "final_train_loss": hist["train"][-1],
                        "final_held_out_loss": hist["held_out"][-1], "training_seconds": seconds},
        })

    score_start = time.perf_counter()
    score_net, score_hist = train_score(
        cfg, data, progress, snapshot=lambda net, step, hist: save_score(net, step, hist, time.perf_counter() - score_start),
        net=first,
    )
    score_seconds = time.perf_counter() - score_start
    save_score(score_net, cfg.steps, score_hist, score_seconds)
    plot_losses(out / "loss.png", cfg.skill, score_hist, q_hist)
    (out / "train_log.json").write_text(json.dumps({"score": score_hist, "q": q_hist, "qa": qa_hist, "dynamics": dyn_hist},
                                                   indent=1) + "\n")
    report = {"skill": cfg.skill, "data": summary, "data_hash": data.digest(), "score_seconds": score_seconds,
              "score_examples": score_hist["examples"],
              "q_seconds": q_seconds, "score_final_train": score_hist["train"][-1], "score_final_held_out": score_hist["held_out"][-1],
              "dynamics_held_out_mse": dyn_hist["held_out"][-1], **q_metrics, **started,
              "qa": {**{k: qa_hist[k] for k in Q_METRICS}, "seconds": qa_seconds}}
    write_card(out / "card.md", cfg, report)
    return report


def _train_and_save_q(cfg: TrainConfig, data: TransitionDataset, common: dict, progress: bool,
                      critic: bool = False) -> tuple[dict, float]:
    """Train Q(s, s') (or with `critic` Q(s, a)) and save it in `cfg.directory` (as `q`, or `qa`) with
    `common` and its metrics: its history and seconds."""
    start = time.perf_counter()
    net, hist = train_classifier(cfg, data, progress, critic)
    seconds = time.perf_counter() - start
    ckpt.save(cfg.directory / ("qa" if critic else "q"), net, {
        **common, "kind": "critic" if critic else "classifier", "architecture": net.cfg.to_json(),
        "metrics": {**{k: hist[k] for k in Q_METRICS}, "final_train_loss": hist["train"][-1],
                    "final_held_out_loss": hist["held_out"][-1], "training_seconds": seconds},
    })
    return hist, seconds


def _train_and_save_dynamics(cfg: TrainConfig, data: TransitionDataset, common: dict, progress: bool) -> dict:
    """Train the dynamics model and save it in `cfg.directory` with `common` and its metrics: its history."""
    start = time.perf_counter()
    net, hist = train_dynamics(cfg, data, progress)
    ckpt.save(cfg.directory / "dynamics", net, {
        **common, "kind": "dynamics", "architecture": net.cfg.to_json(),
        "metrics": {"final_train_mse": hist["train"][-1], "final_held_out_mse": hist["held_out"][-1],
                    "training_seconds": time.perf_counter() - start},
    })
    return hist


def _train_parts(cfg: TrainConfig, data: TransitionDataset, common: dict, progress: bool) -> dict:
    """Retrain only some of a skill's models (the others, and the card, stay as they are)."""
    report = {"skill": cfg.skill, "parts": list(cfg.parts)}
    if "q" in cfg.parts:
        hist, _ = _train_and_save_q(cfg, data, common, progress)
        report.update({k: hist[k] for k in Q_METRICS})
    if "qa" in cfg.parts:
        hist, seconds = _train_and_save_q(cfg, data, common, progress, critic=True)
        report["qa"] = {**{k: hist[k] for k in Q_METRICS}, "seconds": seconds}
        card, d = cfg.directory / "card.md", common["data"]
        if card.exists():  # the card of the rest stays; its Q(s, a) line says what this one learned from
            data_named = f"{d['transitions']} transitions ({d['successes']} successes), hash `{d['hash']}`"
            set_card_line(card, "- Q(s, a)", qa_line(cfg, report["qa"], data_named))
    if "dynamics" in cfg.parts:
        report["dynamics_held_out_mse"] = _train_and_save_dynamics(cfg, data, common, progress)["held_out"][-1]
    return report


def qa_line(cfg: TrainConfig, qa: dict, data: str | None = None) -> str:
    """The card's line for Q(s, a); `data` names its data where it is not the card's."""
    source = f" on {data} (`gsc train --skill {cfg.skill} --data {cfg.data} --parts qa`)" if data else ""
    return (f"- Q(s, a) for the CEM baselines (MLP over s, a){source}: {cfg.q_steps} steps of batch {cfg.q_batch} in "
            f"{qa['seconds'] / 60:.1f} min. Held-out accuracy {qa['held_out_accuracy']:.3f}, AUROC {qa['held_out_auroc']:.3f} "
            f"(successes are {qa['held_out_success_fraction']:.2f} of the {qa['held_out_transitions']} held-out transitions).")


def set_card_line(path: Path, prefix: str, line: str) -> None:
    """Replace the card's line starting with `prefix`, or add it before the failures list."""
    lines = path.read_text().split("\n")
    at = next((i for i, old in enumerate(lines) if old.startswith(prefix)), None)
    if at is not None:
        lines[at] = line
    else:
        at = next((i for i, old in enumerate(lines) if old.startswith("- Most common failures")), len(lines))
        lines.insert(at, line)
    path.write_text("\n".join(lines))


def write_card(path: Path, cfg: TrainConfig, r: dict) -> None:
    d = r["data"]
    failures = "\n".join(f"  - {k}: {v}" for k, v in d["top_failures"].items()) or "  - none"
    variants = ", ".join(f"{k}: {v}" for k, v in d["variants"].items())
    init = r.get("init")
    start = f" fine-tuned from `{init['root']}` (a network of {init['steps']} steps)," if init else ""
    options = {"--lr": cfg.lr if cfg.lr != TrainConfig.lr else None, "--successes": cfg.successes, "--init": init and init["root"],
               "--min-hand-room": cfg.min_hand_room}
    examples = (f" on the {r['score_examples']} successes whose hand kept {cfg.min_hand_room} m from anything reaching up to it,"
                if cfg.min_hand_room is not None else "")
    made_by = "".join(f" {k} {v}" for k, v in options.items() if v is not None)
    path.write_text(f"""# {cfg.skill} skill model

- Data: {d['transitions']} transitions ({d['successes']} successes, {d['transitions'] - d['successes']} failures) in {d['shards']} shards, hash `{r['data_hash']}`; variants {variants}.
- Held out: episodes with number % 10 == 9 ({r['held_out_transitions']} transitions).
- Score network (DiT, hidden 128, 4 blocks, 4 heads, MLP ratio 4, dropout 0.1; v-prediction, cosine VP schedule, EMA {cfg.ema}):{start}{examples} {cfg.steps} steps of batch {cfg.batch}, lr {cfg.lr}, in {r['score_seconds'] / 60:.1f} min on {cfg.threads} CPU threads. Final weighted v-MSE: train {r['score_final_train']:.4f}, held out {r['score_final_held_out']:.4f}.
- Dynamics s' = f(s, a) for the CEM baselines (MLP, all transitions): {cfg.dynamics_steps} steps, held-out MSE {r['dynamics_held_out_mse']:.5f}.
- Q(s, s') (MLP over s, s', s' - s): {cfg.q_steps} steps of batch {cfg.q_batch} in {r['q_seconds'] / 60:.1f} min. Held-out accuracy {r['held_out_accuracy']:.3f}, AUROC {r['held_out_auroc']:.3f} (successes are {r['held_out_success_fraction']:.2f} of the held-out set).
{qa_line(cfg, r['qa'])}
- Most common failures in the data:
{failures}
- Made by: `gsc train --skill {cfg.skill} --steps {cfg.steps} --data {cfg.data}{made_by}`
""")
