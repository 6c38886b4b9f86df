"""glTF export through trimesh: a scene and a plan's chain written, loaded back with trimesh, the poses
and meshes compared; `gsc export` on a shipped session, and its errors."""

import io
from pathlib import Path

import numpy as np
import trimesh

from gsc.cli import main
from gsc.export import ROOT, chain_glb, chain_scenes, read_poses, scene_glb
from gsc.session import load
from gsc.world import meshes
from gsc.world import objects as O
from gsc.world.poses import Pose
from gsc.world.tasks import get, sample_scene

SESSION = Path(__file__).resolve().parents[1] / "sessions" / "hook_reach-1_seed0"


def close(a, b) -> bool:
    d, angle = a.distance(b)
    return d < 1e-5 and angle < 1e-4


def test_a_scene_comes_back_with_its_poses_meshes_and_colours():
    scene = sample_scene(get("hook_reach/2"), 3)
    data = scene_glb(scene)
    poses = read_poses(data)
    assert set(poses) == {"table", "scene", *(f"scene/{n}" for n in scene.names)}
    assert all(close(poses[f"scene/{o.name}"], o.pose) for o in scene.objects)
    assert np.allclose(poses["table"].position, O.TABLE_CENTER)
    loaded = trimesh.load(io.BytesIO(data), file_type="glb", force="scene")
    up = loaded.graph.get(frame_to=ROOT)[0][:3, :3] @ np.array([0.0, 0.0, 1.0])
    assert np.allclose(up, (0.0, 1.0, 0.0))  # the world's z is glTF's y
    for o in scene.objects:
        mesh = loaded.geometry[o.name]
        assert np.allclose(mesh.bounds, meshes.object_mesh(o.kind, o.size).bounds, atol=1e-6)  # the studio's mesh
        assert tuple(mesh.visual.material.baseColorFactor[:3]) == tuple(round(255 * c) for c in o.color[:3])


def test_a_plan_is_one_node_per_state_of_its_chosen_chain():
    session = load(SESSION)
    states = session.plan["candidate_states"][int(session.plan["ranking"][0])]
    scenes = chain_scenes(session.scene, states)
    assert len(scenes) == len(session.skeleton) + 1 and scenes[0] is session.scene
    poses = read_poses(chain_glb(scenes))
    for k, scene in enumerate(scenes):
        assert close(poses[f"state_{k}"], Pose())  # each state sits at the world's origin
        for o in scene.objects:
            assert close(poses[f"state_{k}/{o.name}"], o.pose), (k, o.name)
    moved = [k for k in range(1, len(scenes)) if not close(poses[f"state_{k}/hook"], poses["state_0/hook"])]
    assert moved  # the hook is picked: the states differ


def test_gsc_export_writes_the_plan_or_the_scene_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "deep" / "plan.glb"
    assert main(["export", "--session", str(SESSION), "--glb", str(out)]) == 0
    session = load(SESSION)
    assert {f"state_{k}" for k in range(len(session.skeleton) + 1)} <= set(read_poses(out))
    assert main(["export", "--session", str(SESSION), "--glb", str(tmp_path / "scene.glb"), "--what", "scene"]) == 0
    assert all(close(read_poses(tmp_path / "scene.glb")[f"scene/{o.name}"], o.pose) for o in session.scene.objects)
    capsys.readouterr()
    for argv, says in (
        (["--session", str(tmp_path / "none"), "--glb", str(tmp_path / "x.glb")], "no such session"),
        (["--session", str(SESSION), "--glb", str(tmp_path / "x.gltf")], "must end in .glb"),
        (["--session", str(SESSION), "--glb", str(out / "x.glb")], "cannot write it"),  # under a file
    ):
        assert main(["export", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and says in err[0], err
