"""The symbolic state a skeleton is checked against, step by step, before anything is sampled."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.scene import Scene


@dataclass(frozen=True)
class SymbolicState:
    kinds: dict[str, str]  # object name -> kind (the table included)
    held: str | None = None
    beyond: frozenset[str] = frozenset()  # outside the workspace: cannot be picked
    near: frozenset[str] = frozenset()  # ... of which these are too close to the base, not too far
    under: frozenset[str] = frozenset()  # under a rack: cannot be picked
    support: dict[str, str] = field(default_factory=dict)  # object -> what it rests on

    @staticmethod
    def of(scene: Scene) -> "SymbolicState":
        kinds = {"table": "table", **{o.name: o.kind for o in scene.objects}}
        racks = [o.name for o in scene.of_kind("rack")]
        support = {}
        for o in scene.objects:
            for r in racks:
                if P.on(scene, o.name, r):
                    support[o.name] = r
        return SymbolicState(
            kinds=kinds,
            held=scene.held,
            beyond=frozenset(o.name for o in scene.objects if not P.inworkspace(scene, o.name)),
            near=frozenset(o.name for o in scene.objects if o.pose.position[0] < O.WORKSPACE_X_MIN and not P.beyondworkspace(scene, o.name)),
            under=frozenset(o.name for o in scene.objects for r in racks if P.under(scene, o.name, r)),
            support=support,
        )

    def kind(self, name: str) -> str:
        return self.kinds[name]

    def holding(self, name: str | None) -> "SymbolicState":
        return replace(self, held=name)

    def moved(self, name: str, *, beyond: bool | None = None, under: bool | None = None, support: str | None = None):
        def toggle(s: frozenset[str], flag: bool | None) -> frozenset[str]:
            return s if flag is None else (s | {name}) if flag else (s - {name})

        sup = {k: v for k, v in self.support.items() if k != name}
        if support is not None:
            sup[name] = support
        near = self.near if beyond is None else self.near - {name}
        return replace(self, beyond=toggle(self.beyond, beyond), near=near, under=toggle(self.under, under), support=sup)
