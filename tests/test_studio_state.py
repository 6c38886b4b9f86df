"""The studio's plain functions, without a server: skeleton and goal editing, parameters and presets,
constraints, sessions and task files, chain decoding for the player, placements through the world, meshes."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.planning.planner import PRESETS, PlanningError, PlanParams
from gsc.planning.problem import build
from gsc.world import encoding as E
from gsc.world.poses import to_matrix
from gsc.world.primitives import PRIMITIVES
from gsc.world.tasks import TASKS, TaskError, dumps, load_task, read_task, sample_scene
from studio import geometry as G
from studio import sessions as sessions_io
from studio import state as S
from studio import task_files
from studio.chain import ChainSpec, chain_frame, object_poses, parse_ranks
from studio.placement import PlacementError, place, settled


@pytest.fixture
def state():
    return S.new_state(TASKS["hook_reach/1"], 0, sample_scene("hook_reach/1", 0), PlanParams(constraints=()))


# Every PlanParams field away from its default (the test below fails for a new field until it is added here).
ODD = PlanParams(gamma=0.3, gammas=(0.1, 0.2, 0.3, 0.4), alpha=2.5, constraints=({"kind": "clear_places", "min_distance": 0.05},),
                 sampler="ancestral", steps=17, corrector=2, search=4, search_moves=2, start_guidance=1.5, candidates=5, rounds=2,
                 rank_checks=False, rollout_check=False, refine=7, places_from_states=False, grasps_on_handle=False, trace=True)


def test_skeleton_edits_are_validated_live(state):
    ok, message, bad = S.skeleton_status(state)
    assert ok and bad is None and "4 steps" in message
    S.move_step(state, 0, 1)  # pull before the hook is in hand
    ok, message, bad = S.skeleton_status(state)
    assert not ok and bad == 0 and message.startswith("step 1: pull(yellow_box, hook)") and "hook in the hand" in message
    assert state.custom
    S.move_step(state, 1, -1)
    assert S.skeleton_status(state)[0]
    S.remove_step(state, 3)
    S.add_step(state, "pick")
    assert [s.primitive for s in state.skeleton] == ["pick", "pull", "place", "pick"]
    S.set_step(state, 3, "place", ("hook", "table"))  # the hook was already put down
    ok, message, bad = S.skeleton_status(state)
    assert not ok and bad == 3 and "not in the hand" in message
    S.reset_skeleton(state)
    assert not state.custom and S.skeleton_status(state)[0]
    S.remove_step(state, 0), S.remove_step(state, 0), S.remove_step(state, 0), S.remove_step(state, 0)
    assert S.skeleton_status(state) == (False, "the skeleton is empty", None)


def test_argument_dropdowns_offer_the_kinds_a_primitive_takes(state):
    assert S.arg_options(state.scene, "pick") == [["hook", "yellow_box"]]
    assert S.arg_options(state.scene, "place") == [["hook", "yellow_box"], ["table"]]
    assert S.arg_options(state.scene, "pull") == [["yellow_box"], ["hook"]]
    assert S.arg_options(state.scene, "push") == [["yellow_box"], ["hook"], []]  # no rack in this scene
    step = S.make_step(state.scene, "place", ("yellow_box",))
    assert step.args == ("yellow_box", "table")
    assert S.make_step(state.scene, "pick", ("table",)).args == ("hook",)  # a table cannot be picked
    with pytest.raises(KeyError, match="unknown primitive"):
        S.make_step(state.scene, "throw")


def test_gammas_follow_the_skeleton_and_build_plan_params(state):
    assert state.params.gammas is None
    S.set_per_link(state, True)
    assert state.params.gammas == (0.5,) * 4
    for k, g in enumerate((0.1, 0.2, 0.3, 0.4)):
        S.set_link_gamma(state, k, g)
    S.add_step(state)
    assert state.params.gammas == (0.1, 0.2, 0.3, 0.4, 0.5)
    S.remove_step(state, 4)
    params = S.plan_params(state)
    assert params.gammas == (0.1, 0.2, 0.3, 0.4) and params.trace
    S.set_per_link(state, False)
    assert S.plan_params(state).gammas is None
    S.set_params(state, sampler="ancestral")
    assert state.params.steps is None and S.plan_params(state).num_steps == 128  # the sampler's own default
    S.set_params(state, steps=40)
    assert state.params.steps == 40
    S.set_params(state, sampler="fast")
    assert state.params.num_steps == 10
    S.set_params(state, steps=10)  # the default count is the default
    assert state.params.steps is None
    before = state.params
    for bad, message in (({"gamma": 1.5}, "gamma"), ({"candidates": 0}, "candidates"), ({"gama": 0.3}, "unknown plan parameter")):
        with pytest.raises(PlanningError, match=message):
            S.set_params(state, **bad)
        assert state.params == before  # a refused value changes nothing
    with pytest.raises(PlanningError, match="sampler seed"):
        S.set_sampler_seed(state, -1)


def test_constraints_are_checked_against_the_library_scene_and_chain(state):
    entry = S.add_constraint(state, "inside_region")
    assert entry.error is None and entry.spec["obj"] == "yellow_box"
    S.set_constraint_field(state, 0, "low", "0.5, 0.1")
    assert entry.spec["low"] == [0.5, 0.1] and entry.error is None
    S.set_constraint_field(state, 0, "high", "0.4, 0.3")  # below low in x
    assert "field 'high'" in entry.error and "above low" in entry.error
    with pytest.raises(PlanningError, match="constraint 1: .*high"):
        S.plan_params(state)
    S.set_constraint_field(state, 0, "high", "0.7, 0.3")
    S.set_constraint_field(state, 0, "node", "9")
    assert "'node'" in entry.error and "4-step chain" in entry.error
    S.set_constraint_field(state, 0, "node", "two")
    assert "whole number" in entry.error
    S.set_constraint_field(state, 0, "node", "-1")
    S.set_constraint_field(state, 0, "obj", "lamp")
    assert "no object named 'lamp'" in entry.error
    S.set_constraint_field(state, 0, "obj", "hook")
    assert entry.error is None
    spread = S.add_constraint(state, "spread_placements")
    assert "place steps" in spread.error  # hook_reach/1 has one place step: nothing to spread
    S.remove_constraint(state, 1)
    away = S.add_constraint(state, "keep_away")
    assert away.spec["other"] == "hook" and away.error is None
    S.set_constraint_field(state, 1, "low", "0.4, -0.1")  # a region as well as another object
    assert "exactly one" in away.error
    S.set_constraint_field(state, 1, "low", "")
    assert "low" not in away.spec and away.error is None
    pin = S.add_constraint(state, "pin")
    assert pin.error is None and len(pin.spec["value"]) == 2
    assert len(S.plan_params(state).constraints) == 3


def test_every_constraint_kind_starts_from_a_usable_spec_and_refinement_reaches_the_planner(state):
    for kind in S.CONSTRAINT_KINDS:
        spec = S.default_constraint(kind, state.scene, state.skeleton)
        assert spec["kind"] == kind
    clear = S.add_constraint(state, "clear_places")
    assert clear.error is None  # hook_reach/1 sets the hook down once
    S.set_params(state, refine=150, rounds=3, start_guidance=2.0)
    params = S.plan_params(state)
    assert params.refine == 150 and params.rounds == 3 and params.constraints[0]["kind"] == "clear_places"
    assert params.start_guidance == 2.0
    S.set_params(state, refine=0, places_from_states=False, start_guidance=0.0)
    assert not S.plan_params(state).places_from_states
    S.apply_params(state, params)
    assert state.params.refine == 150 and state.params.rounds == 3 and state.params.places_from_states
    assert state.params.start_guidance == 2.0 and [c.spec for c in state.constraints] == [dict(params.constraints[0])]
    with pytest.raises(PlanningError, match="start_guidance"):
        S.set_params(state, start_guidance=float("nan"))


def test_presets_set_every_field_and_an_edit_makes_them_custom(state):
    assert S.preset_name(state) == "custom"  # the fixture's: the full preset without its constraint
    for name in PRESETS:
        S.apply_preset(state, name)
        assert S.preset_name(state) == name and S.plan_params(state) == PlanParams.preset(name, trace=True)
        assert [c.spec for c in state.constraints] == [dict(c) for c in PlanParams.preset(name).constraints]
    S.apply_preset(state, "full")
    S.set_params(state, rounds=1)
    assert S.preset_name(state) == "custom"
    S.set_params(state, rounds=3)
    assert S.preset_name(state) == "full"
    S.set_constraint_field(state, 0, "min_distance", "0.05")  # the preset's clear_places, edited
    assert S.preset_name(state) == "custom" and state.params.constraints[0]["min_distance"] == 0.05
    S.set_constraint_field(state, 0, "min_distance", "-1")  # does not parse: the params keep the last good one
    assert S.preset_name(state) == "custom" and state.params.constraints[0]["min_distance"] == 0.05
    with pytest.raises(PlanningError, match="constraint 1: .*min_distance"):
        S.plan_params(state)
    S.remove_constraint(state, 0)
    assert state.params.constraints == () and S.preset_name(state) == "custom"
    S.apply_preset(state, "paper")
    S.set_per_link(state, True)
    assert S.preset_name(state) == "custom"
    with pytest.raises(PlanningError, match="unknown preset"):
        S.apply_preset(state, "fastest")


def test_every_plan_parameter_survives_a_session(state, tmp_path):
    default = PlanParams()
    assert all(getattr(ODD, name) != getattr(default, name) for name in S.PARAM_FIELDS)
    S.apply_params(state, ODD)
    assert S.plan_params(state) == ODD
    path = sessions_io.save(state, "odd", tmp_path)
    assert json.loads((path / "session.json").read_text())["params"] == ODD.to_json()
    other = S.new_state(TASKS["hook_reach/1"], 3, sample_scene("hook_reach/1", 3))
    sessions_io.apply(other, sessions_io.read(path))
    assert S.plan_params(other) == ODD and other.goal == list(TASKS["hook_reach/1"].goal)


def test_field_text_round_trip():
    for text, hint, value in (("0.4, -0.2", tuple[float, ...], [0.4, -0.2]), ("", float | None, None), ("3", int, 3),
                              ("2, 4", tuple[int, ...] | None, [2, 4]), ("hook", str, "hook")):
        assert S.parse_field_text(hint, text) == value
        if value is not None:
            assert S.parse_field_text(hint, S.field_text(tuple(value) if isinstance(value, list) else value)) == value
    with pytest.raises(ValueError):
        S.parse_field_text(float, "nan")


def test_parse_ranks():
    assert parse_ranks("1-4", 8) == [0, 1, 2, 3]
    assert parse_ranks("2, 5-6, 2", 8) == [1, 4, 5]
    for bad, message in (("0", "start at 1"), ("3-9", "only 8"), ("a", "not a rank"), ("", "at least one"), ("4-2", "upwards")):
        with pytest.raises(ValueError, match=message):
            parse_ranks(bad, 8)


_states = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=E.ROWS * E.F, max_size=E.ROWS * E.F)


@settings(max_examples=40, deadline=None)
@given(_states, st.sampled_from(["hook_reach/3", "rearrangement_push/3"]))
def test_vectorised_decoding_matches_the_encoding(values, task):
    scene = sample_scene(task, 0)
    state = np.array(values).reshape(E.ROWS, E.F)
    spec = ChainSpec.of(scene, TASKS[task].skeleton)
    position, wxyz = object_poses(state[None], spec.symmetry)
    decoded = E.decode(state, scene)
    for j, o in enumerate(decoded.objects):
        assert np.allclose(position[0, j], o.pose.position, atol=1e-9)
        assert np.allclose(to_matrix(wxyz[0, j]), to_matrix(o.pose.orientation), atol=1e-9)


def test_chain_frame_draws_moved_objects_and_every_action():
    task = TASKS["rearrangement_push/1"]  # place, pick, push: every marker kind
    scene = sample_scene(task, 0)
    spec = ChainSpec.of(scene, task.skeleton)
    rng = np.random.default_rng(0)
    known = build(scene, task.skeleton, [0.5] * len(task.skeleton)).known  # as in a trace: s0 and the static parts exact
    x = known.apply(torch.as_tensor(rng.uniform(-1, 1, (3, spec.layout.dim)), dtype=torch.float32)).numpy()
    frame = chain_frame(spec, x)
    K = spec.num_links
    assert set(frame.ghosts) == {"yellow_box", "hook"}  # the rack never moves
    box_pos = frame.ghosts["yellow_box"][0]
    assert box_pos.shape == (3 * K, 3)  # the box moves in the first step and stays "moved"
    assert frame.ghosts["hook"][0].shape == (3 * (K - 2), 3)  # the hook from the third step on
    assert len(frame.markers.grasp_pos) == 2 * 3 and len(frame.markers.place_pos) == 3 and len(frame.markers.strokes) == 3
    assert frame.link_colors.shape == (K, 3) and len({tuple(c) for c in frame.link_colors}) == K
    # paths run object by object (in the scene's order), candidate by candidate: the box's first segment
    # leaves from its start pose
    assert list(frame.ghosts) == ["hook", "yellow_box"]
    first_box = len(frame.ghosts["hook"][0])
    assert np.allclose(frame.paths[first_box, 0], scene.get("yellow_box").pose.position, atol=1e-3)
    # a place marker is where the place action puts the object, seen from the previous node (node 1)
    states, actions = spec.states(x), spec.actions(x)
    before = E.decode(states[0, 1], scene)
    expected = PRIMITIVES["place"].object_pose(before, "yellow_box", "table", PRIMITIVES["place"].scale(actions[0, 1]))
    assert np.allclose(frame.markers.place_pos[0], expected.position, atol=1e-6)
    assert np.allclose(spec.flat(states, actions), np.clip(x, -1, 1), atol=1e-6)


def test_placement_checks_and_settles(world):
    scene = settled(world, sample_scene("hook_reach/2", 0))
    box = scene.get("blue_box")
    x, y = 0.55, -0.3
    if any(math.dist((x, y), o.pose.position[:2]) < 0.15 for o in scene.objects if o.name != "blue_box"):
        x, y = 0.45, 0.35
    moved = place(world, scene, "blue_box", x, y, 0.3)
    p = moved.get("blue_box").pose
    assert math.dist(p.position[:2], (x, y)) < 0.01 and abs(p.yaw - 0.3) < 0.02
    assert abs(p.position[2] - box.size[2] / 2) < 0.005  # standing on the table
    assert world.read().get("blue_box").pose.distance(p)[0] < 1e-6  # the world holds what the studio shows
    handle = tuple(moved.get("hook").pose.transform((0.0, -0.09, 0.0))[:2])  # on the hook's handle bar
    for where, message in (((1.2, 0.0), "off the table"), ((0.05, 0.02), "robot's base"), (handle, "interpenetrate hook")):
        with pytest.raises(PlacementError, match=message):
            place(world, moved, "blue_box", *where, 0.0)
        assert world.read().get("blue_box").pose.distance(p)[0] < 1e-4  # reverted
    rack = moved.get("rack")
    on_rack = place(world, moved, "blue_box", rack.pose.position[0], rack.pose.position[1], 0.0)
    from gsc.world import predicates as P

    assert P.on(on_rack, "blue_box", "rack")  # dropped onto the rack, it rests on its top
    carried = place(world, on_rack, "rack", rack.pose.position[0] - 0.03, rack.pose.position[1], rack.pose.yaw)
    assert P.on(carried, "blue_box", "rack")  # what rests on the rack travels with it
    assert abs(carried.get("blue_box").pose.position[0] - on_rack.get("blue_box").pose.position[0] + 0.03) < 0.01


def test_meshes_face_outwards():
    for v, f in (G.box((0.1, 0.2, 0.3)), G.cylinder(0.02, 0.4), G.object_mesh("rack", (0.22, 0.32, 0.16))):
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        normal = np.cross(b - a, c - a)
        if len(v) == 8 or len(f) == 64:  # convex solids: every face points away from the centre
            assert (np.einsum("ij,ij->i", normal, (a + b + c) / 3 - v.mean(0)) > 0).all()
        assert f.max() < len(v)
    v, _ = G.object_mesh("hook", (0.40, 0.22, 0.04))
    assert np.allclose(v.min(0), (-0.2, -0.11, -0.02), atol=1e-6) and np.allclose(v.max(0), (0.2, 0.11, 0.02), atol=1e-6)
    colors = G.chain_colors(5)
    assert colors.shape == (5, 3) and tuple(colors[0]) == (59, 76, 192) and tuple(colors[-1]) == (214, 48, 39)


def test_shown_ranks_map_through_the_ranking_and_fit_the_plan(state):
    spec = ChainSpec.of(state.scene, state.skeleton)
    frames = [np.zeros((3, spec.layout.dim), dtype=np.float32)]
    state.trace = S.Trace(spec, frames, ranking=np.array([2, 0, 1]), live=False)
    state.shown = "1-2"
    assert S.shown_candidates(state) == [2, 0]
    state.shown = "1-8"  # chosen for a bigger plan: this one has three candidates
    assert S.shown_candidates(state) == [2, 0, 1]
    state.shown = "5-6"
    assert S.shown_candidates(state) == [2]
    state.trace = S.Trace(spec, frames)  # while sampling: no ranking yet, the first candidates
    state.shown = "2-3"
    assert S.shown_candidates(state) == [1, 2]
    assert S.Trace(spec, []).serial != state.trace.serial


def test_goal_predicates_are_edited_and_checked_live(state):
    assert state.goal == ["inhand(yellow_box)"] and S.goal_status(state) == (True, "1 predicate, 0 holding now")
    assert S.goal_options(state.scene, "on") == [["hook", "yellow_box"], ["hook", "yellow_box", "table"]]
    S.add_goal(state, "on")
    assert state.goal[1] == "on(hook, yellow_box)"  # the first objects that fit, none named twice
    S.set_goal(state, 1, "on", ("hook", "table"))
    S.set_goal(state, 0, "free", ("hook",), negated=True)
    assert state.goal == ["not free(hook)", "on(hook, table)"]
    assert S.atom_status(state.scene, "on(hook, table)") == (None, True) and S.atom_status(state.scene, "not free(hook)") == (None, False)
    state.goal.append("on(hook, hook)")
    assert S.goal_status(state) == (False, "goal 3: 'on(hook, hook)' names 'hook' twice")
    state.goal[2] = "on(lamp, hook)"
    assert "no object named 'lamp'" in S.goal_status(state)[1]
    S.remove_goal(state, 2)
    assert S.make_goal(state.scene, "on", ("lamp", "table")) == "on(hook, table)"  # an object that is gone is replaced
    with pytest.raises(KeyError, match="unknown predicate"):
        S.add_goal(state, "near")
    S.reset_goal(state)
    assert state.goal == ["inhand(yellow_box)"]
    state.goal.clear()
    assert not S.goal_status(state)[0]


def test_predicates_of_interest_say_what_holds_now(state):
    rows = S.predicates_of_interest(state)
    task = TASKS["hook_reach/1"]
    assert [a for g, a, _ in rows if g == "initial"] == list(task.initial)
    assert all(holds for g, _, holds in rows if g == "initial")  # a drawn scene meets them
    assert [(a, holds) for g, a, holds in rows if g == "goal"] == [("inhand(yellow_box)", False)]
    packing = S.new_state(TASKS["constrained_packing/1"], 0, sample_scene("constrained_packing/1", 0))
    assert ("now", "on(blue_box, rack)", True) in S.predicates_of_interest(packing)


def test_a_task_with_a_goal_is_saved_as_a_task_file_and_read_back(state, tmp_path):
    S.set_goal(state, 0, "on", ("yellow_box", "table"))
    S.add_step(state, "place")  # the skeleton ends with the box set down
    S.set_step(state, 4, "place", ("yellow_box", "table"))
    path = task_files.save(state, "custom/hook_down", tmp_path, "Pull the box in and set it down.")
    assert path == tmp_path / "custom_hook_down.json" and path.read_text() == dumps(read_task(path))
    task = load_task(path)  # what --task-file takes
    assert task.name == "custom/hook_down" and task.goal == ("on(yellow_box, table)",)
    assert task.objects == TASKS["hook_reach/1"].objects and task.initial == TASKS["hook_reach/1"].initial
    assert task.skeleton[-1] == "place(yellow_box, table)" and len(task.skeleton) == 5
    back, scene = task_files.read(path, state.seed)
    assert back == task and scene == sample_scene(task, state.seed)
    S.select_task(state, back, state.seed, scene)
    assert state.task == "custom/hook_down" and state.known["custom/hook_down"] is back and state.goal == ["on(yellow_box, table)"]
    assert task_files.list_files(tmp_path) == ["custom_hook_down.json"]


def test_a_custom_scene_is_saved_from_the_workspace(state, tmp_path):
    state.source = None  # e.g. a session of a task the studio does not know
    task = task_files.to_task(state, "mine")
    assert {r for _, r in task.objects} == {"workspace"}
    assert set(task.initial) <= {f"{p}({o})" for o in state.scene.names for p in ("inworkspace", "free")}
    assert task_files.default_name(state) == "custom/task"


def test_task_files_refuse_what_the_library_would(state, tmp_path):
    for name, edit, message in (
        ("Bad Name", None, "not a task name"),
        ("ok", lambda s: s.goal.clear(), "no goal predicates"),
        ("ok", lambda s: S.move_step(s, 0, 1), "skeleton is not valid"),
    ):
        if edit:
            edit(state)
        with pytest.raises(TaskError, match=message):
            task_files.save(state, name, tmp_path)
    assert not list(tmp_path.iterdir())  # nothing written
    with pytest.raises(TaskError, match="not written from the studio"):
        task_files.save(state, "ok", task_files.ASSETS / "tasks")
    bad = tmp_path / "bad.json"
    doc = TASKS["hook_reach/1"].to_json()
    for change, message in ((lambda d: d["goal"].append("near(hook)"), r"bad.json.goal\[1\]: .*unknown predicate"),
                            (lambda d: d["objects"][0].__setitem__("region", "moon"), "unknown region 'moon'"),
                            (lambda d: d["skeleton"].reverse(), r"bad.json.skeleton\[0\]")):
        edited = json.loads(json.dumps(doc))
        change(edited)
        bad.write_text(json.dumps(edited))
        with pytest.raises(TaskError, match=message):
            task_files.read(bad, 0)
    assert dataclasses.replace(TASKS["hook_reach/1"]) == TASKS["hook_reach/1"]


def test_the_player_draws_one_step_alone_and_the_best_candidate_solid():
    task = TASKS["rearrangement_push/1"]
    scene = sample_scene(task, 0)
    spec = ChainSpec.of(scene, task.skeleton)
    known = build(scene, task.skeleton, [0.5] * len(task.skeleton)).known
    x = known.apply(torch.as_tensor(np.random.default_rng(1).uniform(-1, 1, (3, spec.layout.dim)), dtype=torch.float32)).numpy()
    whole = chain_frame(spec, x)
    last = len(task.skeleton) - 1  # the push
    one = chain_frame(spec, x, link=last)
    assert {k: len(v[0]) for k, v in one.ghosts.items()} == {"yellow_box": 3, "hook": 3}  # node K only, per candidate
    assert np.allclose(one.ghosts["hook"][0], whole.ghosts["hook"][0].reshape(3, -1, 3)[:, -1])
    assert len(one.markers.strokes) == 3 and not one.markers.grasp_pos and not one.markers.place_pos
    assert one.link_colors.shape == whole.link_colors.shape  # the step keeps its colour
    alpha = whole.ghosts["yellow_box"][3].reshape(3, -1)
    assert np.all(alpha[0] == 1.0) and np.all(alpha[1:] < 0.5)  # the first shown is solid, the others faint
    assert one.markers.hook_alpha == [1.0, pytest.approx(0.2), pytest.approx(0.2)]


class _Planned:
    """What failure_of reads of a plan: its start and its predicted states."""

    def __init__(self, scene, skeleton):
        self.scene, self.skeleton = scene, skeleton

    def predicted_scene(self, k):
        return self.scene


def test_a_failed_step_names_what_it_hit_and_what_it_moved():
    from gsc.execution.base import StepReport
    from gsc.world.scene import Scene
    from studio.failures import failure_of, named_objects, outline

    task = TASKS["hook_reach/2"]
    start = sample_scene(task, 0)
    steps = task.steps
    rack, blue = start.get("rack"), start.get("blue_box")
    shoved = dataclasses.replace(rack, pose=dataclasses.replace(rack.pose, position=tuple(np.add(rack.pose.position, (0.08, 0.0, 0.0)))))
    after = Scene(tuple(shoved if o.name == "rack" else o for o in start.objects), start.tool, start.joints, start.gripper, start.grasp)
    contact = (0.5, 0.1, 0.16)
    reports = [StepReport(0, steps[0], "succeeded", "", start),
               StepReport(1, steps[1], "failed", "collided with rack during the approach", after, contact)]
    f = failure_of(_Planned(start, steps), reports)
    assert f.index == 1 and f.label == f"2. {steps[1]}" and f.named == ("rack",) and f.contact == contact
    assert [m.name for m in f.moved] == ["rack"] and f.moved[0].distance == pytest.approx(0.08)
    assert np.allclose(f.focus, contact) and "rack` moved 8.0 cm" in f.summary() and "collision at" in f.summary()
    assert f.outlined == ("rack",) and f.before is start and f.after is after
    assert sorted(named_objects("the hook came down on blue_box, rack during the approach", start)) == ["blue_box", "rack"]
    assert named_objects("blue_box was disturbed (moved 6.0 cm, turned 2.0 deg)", start) == ("blue_box",)
    quiet = [StepReport(0, steps[0], "failed", "grasp failed: the fingers closed on nothing", start)]
    f = failure_of(_Planned(start, steps), quiet)
    assert f.named == () and f.moved == () and f.outlined == ("hook",)  # nothing named: the step's own object
    assert np.allclose(f.focus, start.get("hook").pose.position)
    assert failure_of(_Planned(start, steps), reports[:1]) is None
    edges = outline(blue, margin=0.0)
    assert edges.shape == (12, 2, 3)
    local = (edges.reshape(-1, 3) - blue.pose.p) @ blue.pose.matrix()[:3, :3]  # in the box's frame
    assert np.allclose(local.min(0), np.divide(blue.size, -2), atol=1e-5) and np.allclose(local.max(0), np.divide(blue.size, 2), atol=1e-5)


def test_the_camera_frames_the_work_left_of_the_panel():
    from studio import camera as C

    scene = sample_scene("hook_reach/2", 0)
    points = C.work_points(scene)
    for view in C.VIEWS:
        for aspect, panel in ((1.6, 0.3), (1.36, 0.5), (2.0, 0.0)):
            f = C.framing(points, view, aspect, panel)
            forward, right, up = C._basis(np.subtract(f.position, f.look_at))
            rel = points - np.asarray(f.position)
            depth = rel @ forward
            u, v = (rel @ right) / depth / math.tan(f.fov / 2) / aspect, (rel @ up) / depth / math.tan(f.fov / 2)
            assert np.all(depth > 0) and np.all(np.abs(v) <= 1.0)  # in front of the camera, inside the height
            assert np.all(u >= -1.0) and np.all(u <= 1.0 - 2 * panel + 1e-9)  # inside the canvas, left of the panel
            assert max(np.abs(v).max(), (u.max() - u.min()) / (2 - 2 * panel)) > 0.85  # and filling it
    top = C.framing(points, "Top")
    assert top.position[2] > 1.0 and top.position[0] < top.look_at[0]  # from above, the robot at the bottom
    with pytest.raises(KeyError, match="unknown view"):
        C.framing(points, "Side")


def test_an_evaluation_is_the_studio_task_and_planner_as_gsc_eval_takes_them(state, tmp_path):
    from gsc.eval.evaluate import EvalError
    from gsc.models.untrained import untrained_library
    from studio import evaluate_panel as EP

    assert EP.planner_settings(PlanParams()) == ("full", {})
    S.apply_preset(state, "paper")
    S.set_params(state, candidates=8)
    assert EP.planner_settings(S.plan_params(state)) == ("paper", {"candidates": 8})
    library = untrained_library()
    config = EP.eval_config(state, 3, 7, tmp_path, library)
    assert config.task == "hook_reach/1" and config.task_file is None and config.seed == 7 and config.trials == 3
    assert dataclasses.replace(config.params(), trace=True) == S.plan_params(state)
    assert config.best_of == 1 and config.models is None and config.precision == library.precision
    S.add_goal(state, "on")  # an edited task is evaluated from a task file
    config = EP.eval_config(state, 3, 7, tmp_path, library)
    assert config.task_file and read_task(config.task_file).goal == tuple(state.goal)
    assert config.task == task_files.default_name(state)
    with pytest.raises(EvalError, match="1 worker"):
        EP.eval_config(state, 3, 7, tmp_path, library, workers=2)
    with pytest.raises(EvalError, match="trials"):
        EP.eval_config(state, 0, 7, tmp_path, library)
    ev = EP.Evaluation(config)
    assert "no trial finished yet" in EP.progress_text(ev) and EP.failure_counts(ev) == {}
    ev.records = {0: {"trial": 0, "seed": 11, "success": True, "failed_step": None, "failed_primitive": None, "reason": "",
                      "planning_s": 1.0, "best_of_k_success": True, "prediction_error_cm": [], "predicted_goal": True},
                  1: {"trial": 1, "seed": 12, "success": False, "failed_step": 2, "failed_primitive": "pull",
                      "reason": "rack was moved (3.2 cm)", "planning_s": 2.0, "best_of_k_success": False,
                      "prediction_error_cm": [1.0], "predicted_goal": False}}
    assert "**1 / 2** succeeded: **50 %**" in EP.progress_text(ev) and "running: 2 of 3" in EP.progress_text(ev)
    assert EP.failure_counts(ev) == {"step 2 pull: rack was moved (# cm)": 1}
    assert EP.trial_label(0, ev.records[0]) == "#1 ✓ (seed 11)"
    assert EP.trial_label(1, ev.records[1]) == "#2 ✗ step 2 pull: rack was moved (3.2 cm)"
    image = EP.failure_chart(EP.failure_counts(ev), 2)
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8 and (image < 200).any()


def test_a_session_brings_back_a_task_from_a_file_and_its_edited_goal(state, tmp_path):
    path = task_files.save(state, "custom/reach", tmp_path, "The box pulled in.")
    task, scene = task_files.read(path, state.seed)
    S.select_task(state, task, state.seed, scene)
    S.set_goal(state, 0, "inworkspace", ("yellow_box",))
    saved = sessions_io.save(state, "from_file", tmp_path)
    fresh = S.new_state(TASKS["hook_reach/2"], 1, sample_scene("hook_reach/2", 1))  # a studio that never saw the file
    sessions_io.apply(fresh, sessions_io.read(saved))
    assert fresh.task == "custom/reach" and fresh.source == task and fresh.known["custom/reach"] == task
    assert fresh.goal == ["inworkspace(yellow_box)"] and fresh.scene == state.scene


@given(n=st.integers(1, 12), steps=st.integers(1, 10), seed=st.integers(0, 2**16))
@settings(max_examples=50, deadline=None)
def test_a_candidates_ancestry_follows_the_lineage_back_to_the_first_step(n, steps, seed):
    from studio.lineage import ancestry, resampled_steps

    rng = np.random.default_rng(seed)
    lineage = np.tile(np.arange(n), (steps, 1))
    for i in rng.choice(steps, size=min(steps, 2), replace=False):
        lineage[i] = np.sort(rng.integers(0, n, n))
    for c in range(n):
        path = ancestry(lineage, c, steps - 1)
        assert len(path) == steps and path[-1] == c
        assert all(path[i - 1] == lineage[i, path[i]] for i in range(1, steps))
    assert set(resampled_steps(lineage)) == {i for i in range(steps) if not np.array_equal(lineage[i], np.arange(n))}
