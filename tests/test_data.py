"""Data collection: deterministic shards, resumable, prefix datasets, nothing pickled, clear errors; the scenes and
the hand's room read back from stored place transitions."""

import json

import numpy as np
import pytest

from gsc.data.collect import CollectConfig, collect, collect_shard
from gsc.data.dataset import DatasetError, TransitionDataset, shard_path
from gsc.models.train import TrainConfig, score_examples, train
from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("data")
    config = CollectConfig(skill="pick", successes=6, workers=1, out=str(out), seed=3, shard_size=4)
    summary = collect(config, progress=False)
    return config, summary


def test_collect_writes_every_transition(tiny):
    config, summary = tiny
    assert summary["successes"] >= 6 and summary["transitions"] == 4 * summary["shards"]
    data = TransitionDataset.load(config.out, "pick")
    assert len(data) >= summary["transitions"]
    assert data.data["state"].shape[1:] == (8, 17) and data.data["action"].shape[1:] == (4,)
    assert np.all(np.abs(data.data["action"]) <= 1.0)
    assert set(np.unique(data.data["variant"])) <= {"pick_box", "pick_hook"}
    failed = ~data.data["success"]
    assert all(r for r in data.data["reason"][failed]) and not any(data.data["reason"][~failed])
    s, s2 = data.skill_states()
    assert s.min() >= -1 and s.max() <= 1 and s2.min() >= -1 and s2.max() <= 1


def test_same_seed_same_shard_and_resume(tiny, tmp_path):
    config, _ = tiny
    first = np.load(shard_path(config.directory, 0), allow_pickle=False)
    again = CollectConfig(skill="pick", successes=1, out=str(tmp_path), seed=3, shard_size=4)
    again.directory.mkdir(parents=True)
    collect_shard((again, 0))
    second = np.load(shard_path(again.directory, 0), allow_pickle=False)
    for key in ("state", "next_state", "action", "success", "perm"):
        assert np.array_equal(np.nan_to_num(first[key], nan=9.0), np.nan_to_num(second[key], nan=9.0)), key
    # resuming: an existing shard is read back, not redone
    mtime = shard_path(again.directory, 0).stat().st_mtime_ns
    collect_shard((again, 0))
    assert shard_path(again.directory, 0).stat().st_mtime_ns == mtime


def test_dataset_is_the_prefix_with_enough_successes(tiny):
    config, summary = tiny
    one = TransitionDataset.load(config.out, "pick", successes=1)
    assert one.shards == 1 and one.successes >= 1
    with pytest.raises(DatasetError, match="fewer than"):
        TransitionDataset.load(config.out, "pick", successes=10_000)
    assert TransitionDataset.load(config.out, "pick").digest() == TransitionDataset.load(config.out, "pick").digest()


def test_bad_data_gives_clear_errors(tmp_path):
    with pytest.raises(DatasetError, match="run `gsc collect"):
        TransitionDataset.load(tmp_path, "pull")
    (tmp_path / "pull").mkdir()
    shard_path(tmp_path / "pull", 0).write_bytes(b"not a zip file at all")
    with pytest.raises(DatasetError, match="unreadable shard"):
        TransitionDataset.load(tmp_path, "pull")
    np.savez(shard_path(tmp_path / "pull", 0), state=np.zeros(3))
    with pytest.raises(DatasetError, match="missing"):
        TransitionDataset.load(tmp_path, "pull")
    with pytest.raises(ValueError, match="unknown skill"):
        CollectConfig(skill="juggle")


def test_a_shard_names_its_skill_and_is_refused_in_another_skills_data(tiny, tmp_path):
    config, _ = tiny
    shard = shard_path(config.directory, 0)
    assert str(np.load(shard, allow_pickle=False)["skill"]) == "pick"
    (tmp_path / "push").mkdir()
    shard_path(tmp_path / "push", 0).write_bytes(shard.read_bytes())
    with pytest.raises(DatasetError, match="a pick shard in the push data"):
        TransitionDataset.load(tmp_path, "push")


def test_the_dataset_is_the_recorded_prefix_whatever_ran_in_flight(tiny):
    config, summary = tiny
    data = TransitionDataset.load(config.out, "pick")
    assert data.shards == summary["shards"] and len(data) == summary["transitions"]
    extra = shard_path(config.directory, summary["shards"])  # a shard written past the prefix by a busy worker
    extra.write_bytes(shard_path(config.directory, 0).read_bytes())
    try:
        assert TransitionDataset.load(config.out, "pick").digest() == data.digest()
    finally:
        extra.unlink()


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    out = tmp_path_factory.mktemp("place_data")
    collect(CollectConfig(skill="place", successes=6, workers=1, out=str(out), seed=1, shard_size=5), progress=False)
    return out, TransitionDataset.load(out, "place")


def test_a_stored_transition_gives_back_its_scene_and_its_hand_room(places):
    _, places = places
    place = PRIMITIVES["place"]
    rooms = places.hand_rooms()
    assert rooms.shape == (len(places),) and np.all(rooms >= 0.0)
    for i in range(len(places)):
        scene = places.scene(i)
        obj, target = places.args(i)
        assert scene.held == obj and (target == "table" or target in scene.names)
        assert np.allclose(E.encode(scene), places.data["state"][i], atol=1e-5, equal_nan=True)
        assert rooms[i] == place.hand_room(scene, obj, target, places.data["action"][i])


def test_the_score_network_learns_from_the_successes_with_room_for_the_hand(places, tiny, tmp_path):
    root, places = places
    rooms, ok = places.hand_rooms(), places.data["success"]
    assert np.array_equal(score_examples(TrainConfig(skill="place"), places), ok)
    least = float(np.median(rooms[ok]))
    assert np.array_equal(score_examples(TrainConfig(skill="place", min_hand_room=least), places), ok & (rooms >= least))
    cfg = TrainConfig(skill="place", data=str(root), out=str(tmp_path), steps=20, batch=8, warmup=5, q_steps=20, q_batch=8,
                      dynamics_steps=20, eval_every=10, threads=1, min_hand_room=least)
    train(cfg, progress=False)
    assert json.loads((cfg.directory / "train_log.json").read_text())["score"]["examples"] == int((ok & (rooms >= least)).sum())
    card = (cfg.directory / "card.md").read_text()
    assert f"on the {int((ok & (rooms >= least)).sum())} successes whose hand kept {least} m" in card and "--min-hand-room" in card
    pick = TransitionDataset.load(tiny[0].out, "pick")
    with pytest.raises(ValueError, match="place"):
        score_examples(TrainConfig(skill="pick", min_hand_room=0.01), pick)
    with pytest.raises(DatasetError, match="place"):
        pick.hand_rooms()


def test_the_summary_groups_failures_by_their_whole_cause_without_its_numbers():
    reasons = ["the hook came down on red_box during the approach", "cyan_box moved 0.3 cm out (needs 1 cm)",
               "cyan_box moved -0.0 cm out (needs 1 cm)", ""]
    data = TransitionDataset("push", {"reason": np.array(reasons), "success": np.array([False, False, False, True]),
                                      "variant": np.array(["push"] * 4)}, 1)
    assert data.summary()["top_failures"] == {"cyan_box moved # cm out (needs # cm)": 2,
                                              "the hook came down on red_box during the approach": 1}
