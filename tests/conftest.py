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
