"""What the denoising player draws: a chain of predicted states and actions, turned into poses.

A denoised chain x (N, D) holds, for every candidate, the states s0..sK (canonical rows, normalised)
and the actions a1..aK (gsc.planning.problem). `ChainSpec` is what stays fixed for a plan (start
scene, skeleton, layout, which rows each step has moved); `chain_frame` turns the chains of the
shown candidates at one sampler step into plain arrays: ghost poses of every moved object at every
node, the lines joining each object's positions along the chain, and the action markers (grasp
poses, placements, hook placements and strokes) from the primitives' own geometry.

Decoding is vectorised (`object_poses`): it is the player's inner loop and must match
`gsc.world.encoding.decode` (a test checks it does).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gsc.diffusion.chain import ChainLayout
from gsc.planning.problem import build
from gsc.world import encoding as E
from gsc.world import objects as O
from gsc.world.poses import Pose
from gsc.world.primitives import PRIMITIVES
from gsc.world.primitives.hook import HEAD_CENTRE_Y
from gsc.world.scene import Scene, SceneObject
from gsc.world.skeleton import Skeleton

from studio.geometry import chain_colors

HEAD_CENTRE = (O.HOOK_HEAD_X, HEAD_CENTRE_Y, 0.0)  # the middle of the hook's head, in the hook frame


@dataclass(frozen=True)
class ChainSpec:
    """The fixed part of a plan's chain."""

    scene: Scene
    skeleton: Skeleton
    layout: ChainLayout
    moved: tuple[frozenset[int], ...]  # canonical rows moved by some step up to node k, k = 0..K

    @staticmethod
    def of(scene: Scene, skeleton) -> "ChainSpec":
        problem = build(scene, skeleton, [0.5] * len(tuple(skeleton)))
        return ChainSpec(scene, problem.skeleton, problem.layout, tuple(frozenset(m) for m in problem.moved))

    @property
    def num_links(self) -> int:
        return len(self.skeleton)

    @property
    def symmetry(self) -> np.ndarray:
        return np.array([O.symmetry(o.kind) for o in self.scene.objects], dtype=float)

    def states(self, x: np.ndarray) -> np.ndarray:
        """(C, D) chains -> (C, K + 1, R, F) normalised states, clipped into [-1, 1]."""
        C = x.shape[0]
        lay = self.layout
        out = np.stack([x[:, lay.state_slice(k)] for k in range(lay.num_states)], axis=1)
        return np.clip(out.reshape(C, lay.num_states, E.ROWS, E.F), -1.0, 1.0)

    def actions(self, x: np.ndarray) -> np.ndarray:
        """(C, D) -> (C, K, 4) normalised actions, clipped into [-1, 1]."""
        return np.clip(np.stack([x[:, self.layout.action_slice(k)] for k in range(1, self.num_links + 1)], axis=1), -1.0, 1.0)

    def flat(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The inverse of states/actions: (C, K + 1, R, F) and (C, K, 4) -> (C, D)."""
        C = states.shape[0]
        x = np.zeros((C, self.layout.dim), dtype=np.float32)
        for k in range(self.layout.num_states):
            x[:, self.layout.state_slice(k)] = states[:, k].reshape(C, -1)
        for k in range(1, self.num_links + 1):
            x[:, self.layout.action_slice(k)] = actions[:, k - 1]
        return x


def _hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def object_poses(states: np.ndarray, symmetry: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised states (..., R, F) -> positions (..., n, 3) and wxyz (..., n, 4) of the n objects
    (rows 2..2+n), exactly as `encoding.decode` reads them: yaw from (cos, sin) of k yaw, the tilt
    from the up vector's x and y."""
    n = len(symmetry)
    phys = E.denormalize(states[..., 2 : 2 + n, :])
    position = phys[..., E.POSITION]
    yaw = E.yaws(phys, symmetry)
    ux, uy = phys[..., E.UP_X], phys[..., E.UP_Y]
    n2 = ux * ux + uy * uy
    shrink = np.where(n2 > 1.0, 1.0 / np.sqrt(np.maximum(n2, 1e-12)), 1.0)
    ux, uy, n2 = ux * shrink, uy * shrink, np.minimum(n2, 1.0)
    uz = np.sqrt(1.0 - n2)
    s = np.sqrt(n2)  # |z x up|
    half = 0.5 * np.arctan2(s, uz)
    safe = np.where(s > 1e-12, s, 1.0)
    tilt = np.stack([np.cos(half), -uy / safe * np.sin(half), ux / safe * np.sin(half), np.zeros_like(half)], axis=-1)
    turn = np.stack([np.cos(0.5 * yaw), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(0.5 * yaw)], axis=-1)
    q = _hamilton(tilt, turn)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return position, q


def node_scene(template: Scene, position: np.ndarray, wxyz: np.ndarray, names=None) -> Scene:
    """A Scene of the template's objects (only `names`, when given) at the given poses (n, 3), (n, 4):
    what the primitives' geometry reads."""
    objs = tuple(
        SceneObject(o.name, o.kind, o.size, Pose(tuple(map(float, p)), tuple(map(float, q))), o.color)  # type: ignore[arg-type]
        for o, p, q in zip(template.objects, position, wxyz)
        if names is None or o.name in names
    )
    return Scene(objs, template.tool, None, template.gripper, None)


@dataclass
class Markers:
    """Action markers of one frame; every array has one entry per marker, colour = its link's."""

    grasp_pos: list = field(default_factory=list)
    grasp_wxyz: list = field(default_factory=list)
    grasp_link: list = field(default_factory=list)
    grasp_alpha: list = field(default_factory=list)  # the candidate's opacity (candidate_opacities)
    place_pos: list = field(default_factory=list)
    place_wxyz: list = field(default_factory=list)
    place_size: list = field(default_factory=list)
    place_link: list = field(default_factory=list)
    place_alpha: list = field(default_factory=list)
    hook_pos: list = field(default_factory=list)
    hook_wxyz: list = field(default_factory=list)
    hook_link: list = field(default_factory=list)
    hook_alpha: list = field(default_factory=list)
    strokes: list = field(default_factory=list)  # (2, 3) head-centre start -> end
    stroke_link: list = field(default_factory=list)


@dataclass
class ChainFrame:
    """Everything the player draws at one sampler step, as arrays (the colours by position in the chain)."""

    ghosts: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]  # obj -> positions, wxyz, colours, opacities
    paths: np.ndarray  # (P, 2, 3) segments joining an object's positions at nodes k-1 and k
    path_colors: np.ndarray  # (P, 2, 3) uint8
    markers: Markers
    link_colors: np.ndarray  # (K, 3) uint8

    def counts(self) -> tuple:
        """What the scene nodes' sizes depend on: equal counts -> the same nodes can be updated in place."""
        m = self.markers
        return (
            tuple((k, len(v[0])) for k, v in self.ghosts.items()),
            len(self.paths), len(m.grasp_pos), len(m.place_pos), len(m.hook_pos), len(m.strokes),
        )


OTHER_OPACITY = 0.2  # the ghosts of every shown candidate but the first


def candidate_opacities(count: int) -> np.ndarray:
    """Per-candidate opacities: the first shown (the best ranked) solid, the others faint, so its chain reads at once."""
    return np.array([1.0] + [OTHER_OPACITY] * (count - 1)) if count else np.ones(0)


def chain_frame(spec: ChainSpec, x: np.ndarray, markers: bool = True, link: int | None = None) -> ChainFrame:
    """The drawable chain of the shown candidates' denoised chains x (C, D), in the order given; with
    `link` (a 0-based step) only that step: where it leaves what it moves, its paths and its action's marker."""
    C, K = x.shape[0], spec.num_links
    states = spec.states(x)
    pos, wxyz = object_poses(states, spec.symmetry)  # (C, K + 1, n, 3), (C, K + 1, n, 4)
    link_colors = chain_colors(K)
    alpha = candidate_opacities(C)
    ghosts = {}
    segments, seg_colors = [], []
    for j, o in enumerate(spec.scene.objects):
        row = 2 + j
        if link is None:
            nodes = [k for k in range(1, K + 1) if row in spec.moved[k]]
        else:  # the step alone: only what it moves, where it leaves it
            step = spec.skeleton[link]
            nodes = [link + 1] if o.name in {step.args[i] for i in PRIMITIVES[step.primitive].moves} else []
        if not nodes:
            continue
        idx = np.array(nodes)
        ghosts[o.name] = (
            pos[:, idx, j].reshape(-1, 3),
            wxyz[:, idx, j].reshape(-1, 4),
            np.tile(link_colors[idx - 1], (C, 1)),
            np.repeat(alpha, len(nodes)),
        )
        seg = np.stack([pos[:, idx - 1, j], pos[:, idx, j]], axis=2)  # (C, nodes, 2, 3)
        segments.append(seg.reshape(-1, 2, 3))
        seg_colors.append(np.repeat(np.tile(link_colors[idx - 1], (C, 1))[:, None, :], 2, axis=1))
    paths = np.concatenate(segments) if segments else np.zeros((0, 2, 3))
    path_colors = np.concatenate(seg_colors) if seg_colors else np.zeros((0, 2, 3), dtype=np.uint8)
    m = Markers()
    if markers:
        _add_markers(m, spec, pos, wxyz, spec.actions(x), link, alpha)
    return ChainFrame(ghosts, paths.astype(np.float32), path_colors.astype(np.uint8), m, link_colors)


def _add_markers(m: Markers, spec: ChainSpec, pos: np.ndarray, wxyz: np.ndarray, actions: np.ndarray, link: int | None,
                 alpha: np.ndarray) -> None:
    for c in range(pos.shape[0]):
        for k, step in enumerate(spec.skeleton, start=1):
            if link is not None and k != link + 1:
                continue
            prim = PRIMITIVES[step.primitive]
            scene = node_scene(spec.scene, pos[c, k - 1], wxyz[c, k - 1], step.args)
            physical = prim.scale(actions[c, k - 1])
            if step.primitive == "pick":
                g = prim.grasp_pose(scene, step.args[0], physical)
                m.grasp_pos.append(g.position), m.grasp_wxyz.append(g.orientation), m.grasp_link.append(k - 1), m.grasp_alpha.append(alpha[c])
            elif step.primitive == "place":
                p = prim.object_pose(scene, step.args[0], step.args[1], physical)
                m.place_pos.append(p.position), m.place_wxyz.append(p.orientation), m.place_link.append(k - 1)
                m.place_size.append(scene.get(step.args[0]).size), m.place_alpha.append(alpha[c])
            else:
                start, end = prim.hook_poses(scene, step.args[0], physical)
                m.hook_pos.append(start.position), m.hook_wxyz.append(start.orientation), m.hook_link.append(k - 1), m.hook_alpha.append(alpha[c])
                m.strokes.append((start.transform(HEAD_CENTRE), end.transform(HEAD_CENTRE)))
                m.stroke_link.append(k - 1)


def parse_ranks(text: str, available: int) -> list[int]:
    """'1-4' or '1, 3, 5-6' (1-based ranks) -> 0-based ranks; ValueError saying what is wrong."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, _, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi) if hi else int(lo)
        except ValueError:
            raise ValueError(f"{part!r} is not a rank or a range like 1-4") from None
        if not 1 <= a <= b:
            raise ValueError(f"{part!r}: ranks start at 1 and a range goes upwards")
        if b > available:
            raise ValueError(f"{part!r}: there are only {available} candidates")
        out += [r - 1 for r in range(a, b + 1) if r - 1 not in out]
    if not out:
        raise ValueError("name at least one candidate rank, e.g. 1-4")
    return out
