"""Drawing a `ChainFrame` into a viser scene, under `/chain`.

Ghosts are batched meshes, one node per moved object (an instance per candidate and node), so a
player frame only reassigns pose arrays; the nodes are rebuilt only when what is shown changes
(another plan, other candidates). Markers: a hand glyph at every grasp pose, a wireframe box at
every placement, a wireframe hook where a stroke starts with an arrow along the stroke, and line
segments joining each object's positions along the chain; all coloured by the link they belong to,
the first candidate shown (the best ranked) solid and the others faint (`chain.candidate_opacities`).
"""

from __future__ import annotations

import numpy as np
import viser

from gsc.world import objects as O
from gsc.world.scene import Scene

from studio import geometry as G
from studio.chain import ChainFrame

ROOT = "/chain"
PATH_THICKNESS = 0.004


def _colors(links, link_colors: np.ndarray) -> np.ndarray:
    return link_colors[np.asarray(links, dtype=int)] if len(links) else np.zeros((0, 3), dtype=np.uint8)


def _alpha(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float32)


class ChainView:
    def __init__(self, api: viser.SceneApi):
        self.api = api
        self._counts: tuple | None = None
        self._token: object = None
        self._nodes: dict[str, object] = {}
        self._root = None
        self.visible = True

    def clear(self) -> None:
        if self._root is not None:
            self._root.remove()
        self._root, self._nodes, self._counts, self._token = None, {}, None, None

    def set_visible(self, on: bool) -> None:
        self.visible = on
        if self._root is not None:
            self._root.visible = on

    def draw(self, frame: ChainFrame, template: Scene, token: object) -> None:
        """Show `frame` (of a chain over `template`'s objects); `token` names what is shown (plan and
        candidates): a new token, or other counts, rebuilds the nodes."""
        if token != self._token or frame.counts() != self._counts:
            self.clear()
            self._build(frame, template)
            self._token, self._counts = token, frame.counts()
        else:
            self._update(frame)

    def _batched(self, name: str, mesh, pos, wxyz, colors, opacities=None, scales=None, wireframe=False, opacity=1.0):
        if len(pos) == 0:
            return
        self._nodes[name] = self.api.add_batched_meshes_simple(
            f"{ROOT}/{name}", *mesh, np.asarray(wxyz, dtype=np.float32), np.asarray(pos, dtype=np.float32),
            batched_scales=None if scales is None else np.asarray(scales, dtype=np.float32),
            batched_colors=colors, batched_opacities=opacities, opacity=opacity, wireframe=wireframe,
            lod="off", cast_shadow=False, receive_shadow=False,
        )

    def _build(self, frame: ChainFrame, template: Scene) -> None:
        self._root = self.api.add_frame(ROOT, show_axes=False, visible=self.visible)
        for name, (pos, wxyz, colors, alpha) in frame.ghosts.items():
            o = template.get(name)
            self._batched(f"ghosts/{name}", G.object_mesh(o.kind, o.size), pos, wxyz, colors, alpha.astype(np.float32))
        if len(frame.paths):
            self._nodes["paths"] = self.api.add_line_segments(
                f"{ROOT}/paths", frame.paths, frame.path_colors, thickness=PATH_THICKNESS,
            )
        m, lc = frame.markers, frame.link_colors
        self._batched("grasps", G.gripper_marker(), m.grasp_pos, m.grasp_wxyz, _colors(m.grasp_link, lc), _alpha(m.grasp_alpha))
        self._batched("places", G.unit_cube(), m.place_pos, m.place_wxyz, _colors(m.place_link, lc), _alpha(m.place_alpha),
                      scales=m.place_size, wireframe=True)
        self._batched("hooks", G.object_mesh("hook", O.HOOK_SIZE), m.hook_pos, m.hook_wxyz, _colors(m.hook_link, lc),
                      _alpha(m.hook_alpha), wireframe=True)
        if m.strokes:
            self._nodes["strokes"] = self.api.add_arrows(
                f"{ROOT}/strokes", np.asarray(m.strokes, dtype=np.float32),
                _colors(m.stroke_link, lc),
                shaft_radius=0.005, head_radius=0.012, head_length=0.025,
            )

    def _update(self, frame: ChainFrame) -> None:
        n = self._nodes
        for name, (pos, wxyz, _, _) in frame.ghosts.items():
            node = n.get(f"ghosts/{name}")
            if node is not None:
                node.batched_positions = pos.astype(np.float32)
                node.batched_wxyzs = wxyz.astype(np.float32)
        if "paths" in n:
            n["paths"].points = frame.paths
        m = frame.markers
        for key, pos, wxyz in (("grasps", m.grasp_pos, m.grasp_wxyz), ("places", m.place_pos, m.place_wxyz), ("hooks", m.hook_pos, m.hook_wxyz)):
            if key in n:
                n[key].batched_positions = np.asarray(pos, dtype=np.float32)
                n[key].batched_wxyzs = np.asarray(wxyz, dtype=np.float32)
        if "strokes" in n:
            n["strokes"].points = np.asarray(m.strokes, dtype=np.float32)
