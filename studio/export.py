"""The denoising animation as one self-contained HTML page (viser's embedded player).

A private viser server on a free loopback port draws the scene and then every sampler step's
chain, with a pause between frames, while its scene serializer records; `as_html()` gives a
page that replays it offline (3D scene only, no panels).
"""

from __future__ import annotations

import contextlib
import io

import viser

from studio import camera
from studio import state as S
from studio.chain import chain_frame
from studio.chain_view import ChainView
from studio.scene_view import SceneView


def animation_html(trace: S.Trace, shown: list[int], fps: float = 12.0, hold_s: float = 1.5) -> str:
    """The trace's frames for the `shown` candidate indices, noise to clean, then the clean chain held."""
    if not trace.frames:
        raise ValueError("there is no denoising trace to export: plan first")
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints its address banner; this server is private
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        camera.apply(server.initial_camera, camera.framing(camera.work_points(trace.spec.scene), panel=0.0))  # no panel there
        SceneView(server).draw(trace.spec.scene)
        chain = ChainView(server.scene)
        recorder = server.get_scene_serializer()
        for i, x in enumerate(trace.frames):
            chain.draw(chain_frame(trace.spec, x[list(shown)]), trace.spec.scene, "export")
            recorder.insert_sleep(hold_s if i == len(trace.frames) - 1 else 1.0 / fps)
        return recorder.as_html()
    finally:
        server.stop()
