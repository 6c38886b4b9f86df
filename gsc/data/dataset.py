"""Transition datasets: shards of (s, a, s', success) written by `collect`, read back without pickle.

A shard holds, per transition: `state` and `next_state` (8 x F physical features in canonical row
order, NaN for empty rows, see `gsc.world.encoding`), `action` (4 normalised parameters),
`success`, `perm` (the skill's row order), `args`, `variant`, `reason` (why it failed) and
`episode`. `skill_state` turns a state into what a skill model sees: rows in the skill's order,
normalised into [-1, 1]. Object names other than the arguments are not stored: `scene` rebuilds a
transition's start from its state, naming bystanders by kind and row.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES, failure_cause
from gsc.world.scene import Scene

MAX_ARGS = 3
SHARD_GLOB = "shard_*.npz"
FIELDS = ("state", "next_state", "action", "success", "perm", "args", "variant", "reason", "episode")


class DatasetError(ValueError):
    pass


def shard_path(directory: Path, k: int) -> Path:
    return Path(directory) / f"shard_{k:05d}.npz"


def _open(path: Path, skill: str) -> dict[str, np.ndarray]:
    """A shard's FIELDS, refused when the shard names a skill other than `skill` (shards written
    before they named their skill are taken on their folder's word)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [f for f in FIELDS if f not in z.files]
            if missing:
                raise DatasetError(f"{path}: not a transition shard (missing {missing})")
            if "skill" in z.files and str(z["skill"]) != skill:
                raise DatasetError(f"{path}: a {z['skill']} shard in the {skill} data")
            return {f: z[f] for f in FIELDS}
    except (OSError, ValueError) as e:
        if isinstance(e, DatasetError):
            raise
        raise DatasetError(f"{path}: unreadable shard ({e})") from None


def read_shard_successes(path: Path, skill: str) -> tuple[int, int]:
    data = _open(path, skill)
    return len(data["success"]), int(data["success"].sum())


def skill_state(states: np.ndarray, perms: np.ndarray) -> np.ndarray:
    """(n, 8, F) canonical physical -> (n, 8, F) skill-ordered, normalised."""
    ordered = np.take_along_axis(states, perms.astype(np.int64)[:, :, None], axis=1)
    return E.normalize(ordered).astype(np.float32)


@dataclass
class TransitionDataset:
    skill: str
    data: dict[str, np.ndarray]
    shards: int

    def __len__(self) -> int:
        return len(self.data["success"])

    @property
    def successes(self) -> int:
        return int(self.data["success"].sum())

    def skill_states(self) -> tuple[np.ndarray, np.ndarray]:
        """(s, s') as the skill model sees them."""
        return skill_state(self.data["state"], self.data["perm"]), skill_state(self.data["next_state"], self.data["perm"])

    def digest(self) -> str:
        h = hashlib.sha256()
        for f in ("state", "next_state", "action", "success", "perm"):
            h.update(np.ascontiguousarray(self.data[f]).tobytes())
        return h.hexdigest()[:16]

    def args(self, i: int) -> list[str]:
        return [str(a) for a in self.data["args"][i] if a]

    def scene(self, i: int) -> Scene:
        """The scene transition i started from (`encoding.scene_of`, its arguments named)."""
        perm = self.data["perm"][i]
        return E.scene_of(self.data["state"][i], {int(perm[1 + j]): a for j, a in enumerate(self.args(i))})

    def hand_rooms(self) -> np.ndarray:
        """(n,) for place data: each place's room for the hand letting go (`Place.hand_room`, m)."""
        if self.skill != "place":
            raise DatasetError(f"hand room is measured for place data, not {self.skill!r}")
        place = PRIMITIVES["place"]
        return np.array([place.hand_room(self.scene(i), *self.args(i), self.data["action"][i]) for i in range(len(self))])

    def select(self, mask: np.ndarray) -> "TransitionDataset":
        return TransitionDataset(self.skill, {k: v[mask] for k, v in self.data.items()}, self.shards)

    @staticmethod
    def load(root: str | Path, skill: str, successes: int | None = None) -> "TransitionDataset":
        """Shards 0, 1, ... of `root/skill` in order, up to the first prefix with `successes` successes.

        Without `successes`: the prefix `gsc collect` recorded in summary.json (shards that were still
        in flight when it stopped are kept on disk but are not part of the dataset, so the dataset does
        not depend on the number of workers), or every contiguous shard when there is no summary.
        """
        directory = Path(root) / skill
        if not directory.is_dir():
            raise DatasetError(f"no data for {skill!r} in {root} (run `gsc collect --skill {skill}` first)")
        limit = None
        summary = directory / "summary.json"
        if successes is None and summary.exists():
            try:
                limit = int(json.loads(summary.read_text())["shards"])
            except (ValueError, KeyError, TypeError) as e:
                raise DatasetError(f"{summary}: unreadable collection summary ({e})") from None
        parts, total, k = [], 0, 0
        while shard_path(directory, k).exists() and (successes is None or total < successes) and (limit is None or k < limit):
            shard = _open(shard_path(directory, k), skill)
            parts.append(shard)
            total += int(shard["success"].sum())
            k += 1
        if not parts:
            raise DatasetError(f"{directory} holds no shards")
        if limit is not None and k < limit:
            raise DatasetError(f"{directory}: summary.json lists {limit} shards, only {k} are contiguous on disk")
        if successes is not None and total < successes:
            raise DatasetError(f"{directory} holds {total} successes in {k} contiguous shards, fewer than {successes}")
        data = {f: np.concatenate([p[f] for p in parts]) for f in FIELDS}
        return TransitionDataset(skill, data, k)

    def summary(self) -> dict:
        reasons: dict[str, int] = {}
        for r, ok in zip(self.data["reason"], self.data["success"]):
            if not ok:
                key = failure_cause(str(r))
                reasons[key] = reasons.get(key, 0) + 1
        return {"skill": self.skill, "transitions": len(self), "successes": self.successes, "shards": self.shards,
                "variants": {str(v): int((self.data["variant"] == v).sum()) for v in np.unique(self.data["variant"])},
                "top_failures": dict(sorted(reasons.items(), key=lambda kv: -kv[1])[:8])}


def describe(root: str | Path, skill: str) -> str:
    return json.dumps(TransitionDataset.load(root, skill).summary(), indent=1)
