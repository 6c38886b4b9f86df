"""Skill models: a tiny training run learns, checkpoints round-trip exactly, bad ones are refused."""

import dataclasses
import json
import shutil

import pytest
import torch

from gsc.data.collect import CollectConfig, collect
from gsc.models import checkpoint as ckpt
from gsc.models.checkpoint import CheckpointError
from gsc.models.classifier import auroc
from gsc.models.dit import JOINT, S_IN, S_OUT, ScoreNet, ScoreNetConfig
from gsc.models.library import load_classifier, load_critic, load_skill_model
from gsc.models.skill import loss_weights, static_known, training_masks, untouched_rows
from gsc.models.train import TrainConfig, starting_net, train
from gsc.world import encoding as E


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    collect(CollectConfig(skill="pick", successes=30, out=str(root / "data"), seed=0, shard_size=10), progress=False)
    cfg = TrainConfig(skill="pick", data=str(root / "data"), out=str(root / "models"), steps=300, batch=64, warmup=50,
                      q_steps=300, q_batch=64, eval_every=100, threads=1)
    return cfg, train(cfg, progress=False)


def test_tiny_training_run_learns(trained):
    cfg, report = trained
    log = json.loads((cfg.directory / "train_log.json").read_text())
    score = log["score"]["train"]
    assert score[-1] < 0.8 * score[0], score
    for name in ("score.safetensors", "score.json", "q.safetensors", "q.json", "qa.safetensors", "qa.json", "loss.png", "card.md"):
        assert (cfg.directory / name).exists(), name
    assert "held-out accuracy" in (cfg.directory / "card.md").read_text().lower()
    assert 0.0 <= report["held_out_accuracy"] <= 1.0
    assert set(log["qa"]) >= {"train", "held_out"} and log["qa"]["train"][-1] < log["qa"]["train"][0]


def test_q_of_the_action_loads_scores_and_is_retrained_alone_with_its_card_line(trained, tmp_path):
    cfg, report = trained
    critic = load_critic("pick", cfg.out)
    s, a = torch.zeros(3, E.STATE_DIM), torch.rand(3, 4) * 2 - 1
    q = critic(s, a)
    assert q.shape == (3,) and bool(((q > 0) & (q < 1)).all())
    assert torch.allclose(torch.sigmoid(critic.logits(s, a)), q)
    card = (cfg.directory / "card.md").read_text()
    assert f"AUROC {report['qa']['held_out_auroc']:.3f}" in card and "- Q(s, a) for the CEM baselines" in card
    out = tmp_path / "models"
    shutil.copytree(cfg.directory, out / "pick")
    again = train(dataclasses.replace(cfg, out=str(out), parts=("qa",), q_steps=50), progress=False)
    lines = (out / "pick" / "card.md").read_text().split("\n")
    qa_lines = [line for line in lines if line.startswith("- Q(s, a)")]
    assert len(qa_lines) == 1 and "--parts qa" in qa_lines[0] and f"AUROC {again['qa']['held_out_auroc']:.3f}" in qa_lines[0]
    assert (out / "pick" / "score.safetensors").read_bytes() == (cfg.directory / "score.safetensors").read_bytes()
    assert (out / "pick" / "q.safetensors").read_bytes() == (cfg.directory / "q.safetensors").read_bytes()
    assert (out / "pick" / "qa.safetensors").read_bytes() != (cfg.directory / "qa.safetensors").read_bytes()
    with pytest.raises(CheckpointError, match="kind"):  # a Q(s, s') checkpoint is not taken for a Q(s, a)
        (out / "pick" / "qa.json").write_text((cfg.directory / "q.json").read_text())
        load_critic("pick", out)


def test_checkpoint_round_trip_is_exact(trained):
    cfg, _ = trained
    model = load_skill_model("pick", cfg.out)
    again = load_skill_model("pick", cfg.out)
    x, t = torch.randn(5, model.net.cfg.width), torch.rand(5)
    parts = torch.tensor([JOINT, S_IN, S_OUT, JOINT, JOINT])
    assert torch.equal(model.eps(x, t, parts), again.eps(x, t, parts))
    q = load_classifier("pick", cfg.out)
    s = torch.randn(3, E.STATE_DIM)
    assert torch.equal(q(s, s), load_classifier("pick", cfg.out)(s, s))


def test_bad_checkpoints_are_refused(trained, tmp_path):
    cfg, _ = trained
    src = cfg.directory
    bad = tmp_path / "pick"
    bad.mkdir()
    for name in ("score.safetensors", "score.json"):
        (bad / name).write_bytes((src / name).read_bytes())
    (bad / "score.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_skill_model("pick", tmp_path)
    (bad / "score.safetensors").write_bytes((src / "score.safetensors").read_bytes())
    config = json.loads((src / "score.json").read_text())
    for key, value, match in (("kind", "classifier", "kind"), ("normalisation", {"low": [0]}, "normalisation"),
                              ("format", 99, "format"), ("skill", "push", "skill")):
        (bad / "score.json").write_text(json.dumps({**config, key: value}))
        with pytest.raises(CheckpointError, match=match):
            load_skill_model("pick", tmp_path)
    (bad / "score.json").write_text(json.dumps({**config, "architecture": {**config["architecture"], "hidden": 64}}))
    with pytest.raises(CheckpointError, match="shape"):
        load_skill_model("pick", tmp_path)
    (bad / "score.json").write_text("{ nope")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_skill_model("pick", tmp_path)
    with pytest.raises(CheckpointError, match="no checkpoint config"):
        load_skill_model("place", tmp_path)


def test_fine_tuning_starts_from_the_checkpoint_and_says_so(trained, tmp_path):
    cfg, _ = trained
    fine = dataclasses.replace(cfg, out=str(tmp_path), init=cfg.out, steps=40, warmup=5, eval_every=20, q_steps=20, dynamics_steps=20)
    start = starting_net(fine)
    assert all(torch.equal(a, b) for a, b in zip(start.state_dict().values(), load_skill_model("pick", cfg.out).net.state_dict().values()))
    train(fine, progress=False)
    fresh = json.loads((cfg.directory / "train_log.json").read_text())["score"]["train"]
    tuned = json.loads((fine.directory / "train_log.json").read_text())["score"]["train"]
    assert tuned[0] < 0.8 * fresh[0], (tuned, fresh)  # it began where the checkpoint left off, not from scratch
    config = json.loads((fine.directory / "score.json").read_text())
    assert config["init"]["root"] == cfg.out and config["init"]["steps"] == cfg.steps
    assert config["metrics"]["total_steps"] == cfg.steps + 40
    card = (fine.directory / "card.md").read_text()
    assert f"fine-tuned from `{cfg.out}` (a network of {cfg.steps} steps)" in card and f"--init {cfg.out}" in card


def test_fine_tuning_from_a_bad_start_writes_nothing(trained, tmp_path):
    cfg, _ = trained
    with pytest.raises(CheckpointError, match="no checkpoint config"):
        train(dataclasses.replace(cfg, out=str(tmp_path / "out"), init=str(tmp_path / "nowhere")), progress=False)
    assert not list((tmp_path / "out").rglob("*.safetensors"))
    config = json.loads((cfg.directory / "score.json").read_text())  # a checkpoint of another architecture is refused as early
    deeper = ScoreNet(ScoreNetConfig(depth=2))
    ckpt.save(tmp_path / "other" / "pick" / "score", deeper, {**config, "architecture": deeper.cfg.to_json()})
    with pytest.raises(CheckpointError, match="is not the one this code trains"):
        train(dataclasses.replace(cfg, out=str(tmp_path / "out"), init=str(tmp_path / "other")), progress=False)
    assert not list((tmp_path / "out").rglob("*.safetensors"))
    with pytest.raises(ValueError, match="init fine-tunes the score network"):
        train(dataclasses.replace(cfg, out=str(tmp_path / "out"), init=cfg.out, parts=("q",)), progress=False)
    assert not list((tmp_path / "out").rglob("*.safetensors"))


def test_weights_file_holds_no_pickle(trained):
    cfg, _ = trained
    blob = (cfg.directory / "score.safetensors").read_bytes()
    header_len = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + header_len])  # safetensors: a JSON header, then raw tensor bytes
    assert all("dtype" in v for k, v in header.items() if k != "__metadata__")


def test_known_masks_follow_the_skill():
    data_like = torch.zeros(4, E.ROWS, E.F)
    data_like[:, 0, E.KIND_FEATURE["end_effector"]] = 1
    data_like[:, 1, E.KIND_FEATURE["box"]] = 1
    data_like[:, 2, E.KIND_FEATURE["table"]] = 1
    known = static_known(data_like)
    assert known[:, 0, list(E.STATIC_FEATURES)].all() and not known[:, 0, :7].any()  # static known, pose not
    assert known[:, 5].all()  # an empty row is entirely known
    rows = untouched_rows(data_like, moves=(0,))
    assert rows[0].tolist() == [False, False, True, False, False, False, False, False]
    parts, mask = training_masks(data_like, data_like, (0,), torch.Generator().manual_seed(0))
    assert mask.shape == (4, 2 * E.STATE_DIM + 4) and not mask[:, E.STATE_DIM : E.STATE_DIM + 4].any()


def test_loss_weights_give_the_action_a_third():
    S, A = E.STATE_DIM, 4
    parts = torch.tensor([JOINT, S_IN])
    known = torch.zeros(2, 2 * S + A, dtype=torch.bool)
    w = loss_weights(parts, known, S, A)
    assert torch.allclose(w.sum(-1), torch.ones(2))
    assert torch.isclose(w[0, S : S + A].sum(), torch.tensor(1 / 3)) and w[1, S:].sum() == 0


def test_marginals_see_only_their_tokens():
    net = ScoreNet(ScoreNetConfig(depth=1)).eval()
    for p in net.parameters():  # leave adaLN-Zero's identity start so outputs depend on the inputs
        torch.nn.init.normal_(p, std=0.1)
    x = torch.randn(1, net.cfg.width)
    y = x.clone()
    y[:, E.STATE_DIM:] += 1.0  # change a and s'
    t, part = torch.tensor([0.5]), torch.tensor([S_IN])
    assert torch.allclose(net(x, t, part)[:, : E.STATE_DIM], net(y, t, part)[:, : E.STATE_DIM], atol=1e-6)
    assert (net(x, t, part)[:, E.STATE_DIM :] == 0).all()  # a marginal of s says nothing about a or s'
    joint = torch.tensor([JOINT])
    assert not torch.allclose(net(x, t, joint)[:, : E.STATE_DIM], net(y, t, joint)[:, : E.STATE_DIM])
    mixed = net(torch.cat([x, x, x]), t.repeat(3), torch.tensor([JOINT, S_IN, S_OUT]))  # one call, three parts
    assert torch.allclose(mixed[1, : E.STATE_DIM], net(x, t, part)[0, : E.STATE_DIM], atol=1e-5)  # (batched with other rows: float rounding)
    s_out = net(x, t, torch.tensor([S_OUT]))[0, -E.STATE_DIM :]
    assert torch.allclose(mixed[2, -E.STATE_DIM :], s_out, atol=1e-5) and not torch.allclose(mixed[1, : E.STATE_DIM], s_out)


def test_tokens_given_whole_are_left_out_and_change_nothing_else(monkeypatch):
    """A token whose every value is given clean comes out zero (the loss never reads it, the chain
    overwrites it); the others come out as when the last block computes every token."""
    net = ScoreNet(ScoreNetConfig(depth=2)).eval()
    for p in net.parameters():
        torch.nn.init.normal_(p, std=0.1)
    cfg = net.cfg
    A, F, R = cfg.action_dim, cfg.features, cfg.rows

    def values_of(tokens):  # (M, 2R + 1) tokens -> (M, W) their values
        return torch.cat([tokens[:, :R].repeat_interleave(F, 1), tokens[:, R : R + 1].repeat_interleave(A, 1),
                          tokens[:, R + 1 :].repeat_interleave(F, 1)], dim=1)

    g = torch.Generator().manual_seed(0)
    M = 12
    x, t = torch.randn(M, cfg.width, generator=g), torch.rand(M, generator=g)
    parts = torch.tensor([JOINT, S_IN, S_OUT] * 4)
    whole = torch.rand(M, 2 * R + 1, generator=g) < 0.4  # tokens given whole
    known = values_of(whole) | (torch.rand(M, cfg.width, generator=g) < 0.2)  # and values given here and there
    tokens = net.given(known, M)  # (M, 2R + 1)
    assert (tokens >= whole).all()
    with torch.no_grad():
        v = net(x, t, parts, known)
        monkeypatch.setattr(ScoreNet, "given", lambda self, known, M: torch.zeros(M, 2 * R + 1, dtype=torch.bool))
        every = net(x, t, parts, known)
    given = values_of(tokens)
    assert given.any() and (v[given] == 0).all() and not (every[given] == 0).all()
    assert torch.allclose(v[~given], every[~given], atol=1e-6)


def test_a_block_asked_for_some_tokens_gives_what_it_gives_them_in_full():
    block = ScoreNet(ScoreNetConfig(depth=1)).blocks[0].eval()
    for p in block.parameters():
        torch.nn.init.normal_(p, std=0.1)
    x, c = torch.randn(5, 17, 128), torch.randn(5, 128)
    keep = torch.tensor([0, 3, 16, 20, 50, 84])
    with torch.no_grad():
        assert torch.allclose(block(x, c, keep), block(x, c).flatten(0, 1)[keep], atol=1e-6)


def test_auroc():
    assert auroc(torch.tensor([0.9, 0.8, 0.2, 0.1]), torch.tensor([1, 1, 0, 0])) == 1.0
    assert auroc(torch.tensor([0.1, 0.2, 0.8, 0.9]), torch.tensor([1, 1, 0, 0])) == 0.0
    assert auroc(torch.tensor([0.5, 0.5]), torch.tensor([1, 0])) == 0.5


def test_attention_is_softmax_attention():
    """The written-out attention gives what PyTorch's reference kernel gives, forward and backward."""
    from gsc.models.dit import Block

    block = Block(ScoreNetConfig())
    x = torch.randn(6, 17, 128, requires_grad=True)
    out = block.attention(x)
    (grad,) = torch.autograd.grad(out.square().sum(), x)
    M, T, H = x.shape
    q, k, v = block.qkv(x).reshape(M, T, 3, block.heads, H // block.heads).permute(2, 0, 3, 1, 4)
    ref = torch.nn.functional.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(M, T, H)
    (ref_grad,) = torch.autograd.grad(ref.square().sum(), x)
    assert torch.allclose(out, ref, atol=1e-5) and torch.allclose(grad, ref_grad, atol=1e-4)


def test_a_bf16_model_agrees_with_fp32():
    """bf16 runs the network only: eps (and the gradient guidance takes through it) stay close to fp32's."""
    fp32, bf16 = load_skill_model("place"), load_skill_model("place", precision=torch.bfloat16)
    assert next(bf16.net.parameters()).dtype == torch.bfloat16
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(64, fp32.net.cfg.width, generator=gen).clamp(-1, 1)
    t, parts = torch.rand(64, generator=gen), torch.tensor([JOINT, S_IN, S_OUT, JOINT]).repeat(16)
    outs, grads = [], []
    for model in (fp32, bf16):
        xx = x.clone().requires_grad_(True)
        e = model.eps(xx, t, parts)
        outs.append(e.detach())
        grads.append(torch.autograd.grad(e[:, :10].sum(), xx)[0])
    assert outs[1].dtype == torch.float32
    rel = lambda a, b: float((a - b).norm() / b.norm())  # noqa: E731
    assert rel(outs[1], outs[0]) < 0.02 and rel(grads[1], grads[0]) < 0.02, (rel(outs[1], outs[0]), rel(grads[1], grads[0]))
