"""Shared test settings: one torch thread (these machines have two shared cores) and a quiet pybullet."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def world():
    """One PyBullet world shared by the tests that simulate (each test resets it to its own scene)."""
    from gsc.world.sim import TableWorld

    w = TableWorld()
    yield w
    w.close()


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory):
    """Checkpoints of every skill, trained for a handful of steps on a few collected episodes.

    Real files through the real pipeline (collect, train, save, load); the networks are bad, so
    tests using them check mechanics, never planning quality.
    """
    from gsc.data.collect import CollectConfig, collect
    from gsc.models.train import TrainConfig, train

    root = tmp_path_factory.mktemp("tiny")
    for skill in ("pick", "place", "pull", "push"):
        collect(CollectConfig(skill=skill, successes=1, out=str(root / "data"), seed=0, shard_size=4), progress=False)
        train(TrainConfig(skill=skill, data=str(root / "data"), out=str(root / "models"), steps=10, batch=8, warmup=2,
                          q_steps=10, q_batch=8, dynamics_steps=10, eval_every=5, threads=1), progress=False)
    return root / "models"
