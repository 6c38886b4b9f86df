"""The planner's mechanics, with untrained networks: what is known, shapes, determinism, trace, guidance."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from gsc.diffusion.chain import Link, compose_chain
from gsc.diffusion.known import Known
from gsc.models.skill import static_known
from gsc.models.untrained import untrained_library
from gsc.planning.planner import PlanningError, PlanParams, plan
from gsc.planning.problem import TableChainView, build, row_dims
from gsc.planning.feasibility import (HAND_CLEARANCE, clear_picks, clear_places, clear_strokes, effects_hold, grasps_fit, physically_possible, place_room,
                                      reachable_places, strokes_in_reach)
from gsc.planning.rollout import rollout
from gsc.planning.search import search_steps
from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import resting_pose
from gsc.world.skeleton import parse
from gsc.world.tasks import TASKS, sample_scene


@pytest.fixture(scope="module")
def library():
    return untrained_library()


def test_known_parts_follow_the_skills_semantics():
    task = TASKS["hook_reach/1"]
    scene = sample_scene(task, 0)
    problem = build(scene, task.skeleton, [0.5] * 4)
    lay = problem.layout
    mask = problem.known.mask
    hook, box, table = problem.row_of("hook"), problem.row_of("yellow_box"), problem.row_of("table")
    assert mask[lay.state_slice(0)].all()  # the start state is given
    s1 = mask[lay.state_slice(1)].reshape(E.ROWS, E.F)  # after pick(hook)
    assert not s1[0, :7].any() and not s1[hook, :7].any()  # end effector and hook move
    assert s1[box].all() and s1[table].all()  # the box and table do not, yet
    assert s1[hook, list(E.STATIC_FEATURES)].all()  # sizes and kinds never change
    s2 = mask[lay.state_slice(2)].reshape(E.ROWS, E.F)  # after pull(box, hook): the box moved
    assert not s2[box, :7].any()
    assert not mask[lay.action_slice(1)].any()
    values = problem.known.values[lay.state_slice(3)].reshape(E.ROWS, E.F)
    assert torch.allclose(values[table], torch.as_tensor(problem.start[table]))


def test_objects_a_step_leaves_alone_keep_their_pose_across_it(library):
    task = TASKS["constrained_packing/2"]
    scene = sample_scene(task, 0)
    problem = build(scene, task.skeleton, [0.5] * len(task.skeleton))
    lay, ties = problem.layout, problem.known.ties
    first = problem.row_of(task.steps[1].args[0])  # placed at link 2, left alone by pick at link 3

    def row(k, r):
        return ties[lay.state_slice(k)].reshape(E.ROWS, E.F)[r]

    assert torch.equal(row(2, first), row(3, first)) and torch.equal(row(3, first), row(len(task.skeleton), first))
    assert not torch.equal(row(1, first), row(2, first))  # the place moves it
    assert not torch.equal(row(2, 0), row(3, 0))  # the end effector moves at every step
    p = plan(scene, task.skeleton, PlanParams(rounds=1, refine=0, candidates=3, steps=2), torch.Generator().manual_seed(0), library)
    pose = slice(0, 7)
    assert np.array_equal(p.candidate_states[:, 2, first, pose], p.candidate_states[:, -1, first, pose])


def test_links_see_their_skill_order():
    scene = sample_scene("hook_reach/2", 0)
    problem = build(scene, ["pick(hook)", "pull(yellow_box, hook)"], [0.5, 0.5])
    perm = problem.perms[1]
    assert [E.canonical_order(scene)[r - 1] for r in perm[1:3]] == ["yellow_box", "hook"]
    assert torch.equal(problem.links[1].perm, torch.as_tensor(row_dims(perm)))


def test_plan_shapes_determinism_and_known_dims(library):
    task = TASKS["constrained_packing/2"]
    scene = sample_scene(task, 0)
    params = PlanParams(rounds=1, refine=0, candidates=5, steps=4, trace=True)
    a = plan(scene, task.skeleton, params, torch.Generator().manual_seed(1), library)
    b = plan(scene, task.skeleton, params, torch.Generator().manual_seed(1), library)
    K = len(task.skeleton)
    assert a.candidate_actions.shape == (5, K, 4) and a.candidate_states.shape == (5, K + 1, E.ROWS, E.F)
    assert a.trace.shape == (4, 5, build(scene, task.skeleton, [0.5] * K).layout.dim)
    assert np.array_equal(a.candidate_actions, b.candidate_actions)
    assert np.allclose(a.states[0], E.normalize(E.encode(scene)), atol=1e-6)  # the start state is exact
    assert sorted(a.ranking.tolist()) == list(range(5))
    rollout_s, rollout_q = rollout(build(scene, task.skeleton, [0.5] * K), library, torch.as_tensor(a.candidate_actions))
    steps = parse(task.skeleton)

    def checks_passed(p, *more):  # more: the rollout's states: where strokes leave things, whether steps have their effects
        moved = more[0] if more else p.candidate_states
        acts = p.candidate_actions
        checks = grasps_fit(steps, scene, acts) + clear_places(steps, scene, acts, moved) + clear_strokes(steps, scene, acts, moved)
        checks = checks + clear_picks(steps, scene, acts, moved) + strokes_in_reach(steps, scene, acts, moved)
        checks = checks + reachable_places(steps, scene, acts, moved) + (effects_hold(steps, scene, more[0]) if more else 0.0)
        return checks + physically_possible(p.candidate_states) + sum(physically_possible(m) for m in more)

    def ranked(ranking, passed, q):  # most checks passed first, then by Q
        return all(passed[i] > passed[j] or (passed[i] == passed[j] and q[i] >= q[j] - 1e-9) for i, j in zip(ranking, ranking[1:]))

    q = np.prod(a.candidate_scores, axis=1) * np.prod(rollout_q.numpy(), axis=1)  # Q on the chain times Q along the rollout
    assert ranked(a.ranking, checks_passed(a, rollout_s.numpy().reshape(a.candidate_states.shape)), q)
    assert np.allclose(sum(a.checks.values()), checks_passed(a, rollout_s.numpy().reshape(a.candidate_states.shape)))
    c = plan(scene, task.skeleton, replace(params, rollout_check=False), torch.Generator().manual_seed(1), library)
    assert ranked(c.ranking, checks_passed(c), np.prod(c.candidate_scores, axis=1))  # ... or Q on the chain alone
    assert a.predicted_scene(K).names == scene.names


def test_guidance_runs_through_the_networks(library):
    task = TASKS["constrained_packing/2"]
    scene = sample_scene(task, 0)
    spec = {"kind": "spread_placements", "weight": 1.0}
    p = plan(scene, task.skeleton, PlanParams(rounds=1, refine=0, candidates=3, steps=3, constraints=(spec,), alpha=2.0), torch.Generator().manual_seed(0), library)
    assert np.isfinite(p.candidate_actions).all()
    with pytest.raises(ValueError, match="field 'weight'"):
        PlanParams(constraints=({"kind": "spread_placements", "weight": -1.0},))


def test_refinement_makes_room_for_the_hand_and_moves_the_placed_boxes_with_it(library):
    task = TASKS["constrained_packing/2"]
    scene = sample_scene(task, 0)
    clear = ({"kind": "clear_places"},)
    drawn = plan(scene, task.skeleton, PlanParams(rounds=1, refine=0, candidates=6, steps=2, alpha=0.0, constraints=clear), torch.Generator().manual_seed(0), library)
    refined = plan(scene, task.skeleton, PlanParams(rounds=1, candidates=6, steps=2, alpha=0.0, constraints=clear, refine=150),
                   torch.Generator().manual_seed(0), library)
    before = place_room(drawn.skeleton, scene, drawn.candidate_actions, drawn.candidate_states)
    after = place_room(refined.skeleton, scene, refined.candidate_actions, refined.candidate_states)
    assert (after >= HAND_CLEARANCE).sum() >= (before >= HAND_CLEARANCE).sum() + 2  # of 12 places onto a rack (the first is always clear)
    assert np.abs(refined.candidate_actions).max() <= 1.0
    picks = [k for k, step in enumerate(refined.skeleton) if step.primitive == "pick"]
    np.testing.assert_array_equal(refined.candidate_actions[:, picks], drawn.candidate_actions[:, picks])  # picks stay as drawn
    place = PRIMITIVES["place"]
    for k, step in enumerate(refined.skeleton):
        if step.primitive == "place":
            obj, target = step.args
            for n in range(6):  # the state after the place has the box where the place's action puts it, up to its next move
                where = place.object_pose(scene, obj, target, place.scale(refined.candidate_actions[n, k])).position
                for node in range(k + 1, len(refined.skeleton) + 1):
                    got = E.decode(refined.candidate_states[n, node], scene).get(obj).pose.position
                    np.testing.assert_allclose(got[:2], where[:2], atol=2e-3)
    with pytest.raises(PlanningError, match="refine"):
        PlanParams(refine=-1)


def test_refinement_leaves_a_place_that_a_later_push_relies_on(library):
    task = TASKS["rearrangement_push/1"]  # place(yellow_box, table), pick(hook), push(yellow_box, hook, rack)
    scene = sample_scene(task, 0)
    params = PlanParams(rounds=1, refine=0, candidates=4, steps=2, alpha=0.0, constraints=({"kind": "clear_places"},))
    drawn = plan(scene, task.skeleton, params, torch.Generator().manual_seed(0), library)
    refined = plan(scene, task.skeleton, replace(params, refine=30), torch.Generator().manual_seed(0), library)
    np.testing.assert_array_equal(refined.candidate_actions, drawn.candidate_actions)


def test_refinement_of_a_chain_without_places_leaves_it_as_drawn(library):
    scene = sample_scene(TASKS["hook_reach/1"], 0)  # what a re-plan of hook_reach/1's last step plans: one pick
    scene = scene.with_pose("yellow_box", resting_pose("box", scene.get("yellow_box").size, 0.5, 0.1, 0.3))
    params = PlanParams(rounds=1, refine=0, candidates=3, steps=2, alpha=0.0, constraints=({"kind": "clear_places"},))
    drawn = plan(scene, ("pick(yellow_box)",), params, torch.Generator().manual_seed(0), library)
    refined = plan(scene, ("pick(yellow_box)",), replace(params, refine=20), torch.Generator().manual_seed(0), library)
    np.testing.assert_array_equal(refined.candidate_actions, drawn.candidate_actions)


def test_refinement_stops_at_once_where_every_place_is_kept_as_drawn(library, monkeypatch):
    """rearrangement_push/1's one place is the box's that the push then strokes: nothing may move, so
    no Adam step is taken and the actions stay as drawn."""
    task = TASKS["rearrangement_push/1"]
    scene = sample_scene(task, 0)
    params = PlanParams(rounds=1, refine=0, candidates=3, steps=2)
    steps = []
    monkeypatch.setattr(torch.optim.Adam, "step", lambda self, *a, **k: steps.append(1))
    drawn = plan(scene, task.skeleton, params, torch.Generator().manual_seed(0), library)
    refined = plan(scene, task.skeleton, replace(params, refine=50), torch.Generator().manual_seed(0), library)
    np.testing.assert_array_equal(refined.candidate_actions, drawn.candidate_actions)
    assert steps == []
    other = TASKS["constrained_packing/2"]  # places that may move: every step is taken
    plan(sample_scene(other, 0), other.skeleton, replace(params, refine=5), torch.Generator().manual_seed(0), library)
    assert len(steps) == 5


def test_places_from_states_set_the_hook_down_where_the_chain_has_it_for_its_next_pick(library):
    task = TASKS["rearrangement_push/2"]  # the hook set aside and picked again, the cyan box set aside for good, a push
    scene = sample_scene(task, 0)
    params = PlanParams(rounds=1, refine=0, candidates=6, steps=2, places_from_states=False)
    drawn = plan(scene, task.skeleton, params, torch.Generator().manual_seed(0), library)
    p = plan(scene, task.skeleton, replace(params, places_from_states=True), torch.Generator().manual_seed(0), library)
    place, checked = PRIMITIVES["place"], 0
    assert [str(s) for s in p.skeleton][1] == "place(hook, table)" and [str(s) for s in p.skeleton][3] == "place(cyan_box, table)"
    np.testing.assert_array_equal(p.candidate_actions[:, 3], drawn.candidate_actions[:, 3])  # never touched again: as drawn
    for n in range(6):
        a = p.candidate_actions[n, 1]
        if np.abs(a[:2]).max() >= 1.0:  # the chain put it beyond the place's range: clipped
            continue
        where = place.object_pose(scene, "hook", "table", place.scale(a))
        predicted = E.decode(p.candidate_states[n, 2], scene).get("hook").pose
        np.testing.assert_allclose(where.position[:2], predicted.position[:2], atol=2e-3)
        checked += 1
    assert checked >= 2


def test_start_guidance_contrasts_the_chain_with_the_same_chain_given_only_the_statics(monkeypatch):
    from gsc.models.library import SkillLibrary
    from gsc.planning import planner as P

    library = SkillLibrary.load(precision="fp32")  # the shipped networks: untrained ones ignore what they are given

    task = TASKS["hook_reach/1"]
    scene = sample_scene(task, 0)
    K = len(task.skeleton)
    problem = build(scene, task.skeleton, [0.5] * K)
    bare = problem.bare_known()
    occupied = torch.as_tensor(E.occupied(scene))
    statics = torch.zeros(E.ROWS, E.F, dtype=torch.bool)
    statics[:, list(E.STATIC_FEATURES)] = True
    statics[~occupied] = True
    assert torch.equal(static_known(torch.as_tensor(problem.start)), statics)  # the models read the same off the kind flags
    for k in range(K + 1):  # every state: the static features of occupied rows and the empty rows, nothing else
        assert torch.equal(problem.layout.state(bare.mask, k), statics.reshape(-1))
    for k in range(1, K + 1):
        assert not problem.layout.action(bare.mask, k).any()
    assert not (bare.mask & ~problem.known.mask).any() and torch.equal(bare.values, problem.known.values)

    knowns = []
    composer = P.compose_chain
    monkeypatch.setattr(P, "compose_chain", lambda *a, known: knowns.append(known.mask) or composer(*a, known=known))
    params = PlanParams(rounds=1, refine=0, candidates=3, steps=3)
    plain = plan(scene, task.skeleton, params, torch.Generator().manual_seed(0), library)
    assert len(knowns) == 1 and torch.equal(knowns[0], problem.known.mask)
    sharp = plan(scene, task.skeleton, replace(params, start_guidance=2.0), torch.Generator().manual_seed(0), library)
    assert len(knowns) == 3 and torch.equal(knowns[1], problem.known.mask) and torch.equal(knowns[2], bare.mask)
    assert np.isfinite(sharp.candidate_actions).all() and not np.allclose(sharp.candidate_actions, plain.candidate_actions)
    assert np.allclose(sharp.states[0], E.normalize(E.encode(scene)), atol=1e-6)  # the start state is still exact
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(PlanningError, match="start_guidance"):
            PlanParams(start_guidance=bad)


def test_bad_parameters_and_skeletons(library):
    scene = sample_scene("hook_reach/1", 0)
    with pytest.raises(PlanningError, match="gamma"):
        PlanParams(gamma=1.5)
    with pytest.raises(PlanningError, match="sampler"):
        PlanParams(sampler="magic")
    with pytest.raises(ValueError, match="step 1"):
        plan(scene, ["pick(yellow_box)"], PlanParams(rounds=1, refine=0, candidates=2, steps=2), None, library)


def test_table_view_reads_physical_positions():
    scene = sample_scene("constrained_packing/2", 0)
    problem = build(scene, TASKS["constrained_packing/2"].skeleton, [0.5] * 6)
    x = problem.known.values[None].clone()
    view = TableChainView(problem, x)
    assert torch.allclose(view.position(0, "red_box"), torch.tensor([scene.get("red_box").pose.position], dtype=torch.float32), atol=1e-5)
    assert view.place_steps() == [2, 4, 6]


def test_chain_hands_known_values_clean_to_models_that_take_them():
    seen = {}

    class Recorder:
        def eps(self, x, t, parts, known=None):
            seen["x"], seen["known"] = x.clone(), known
            return torch.zeros_like(x)

    S, A = 2, 1
    values = torch.tensor([1.0, 2.0, 0.0, 0.0, 0.0])
    mask = torch.tensor([True, True, False, False, False])
    chain = compose_chain({"m": Recorder()}, [Link("m")], S, A, known=Known(values, mask))
    chain(torch.full((3, 5), 9.0), torch.full((3,), 0.5))
    assert torch.equal(seen["x"][:, :2], torch.tensor([[1.0, 2.0]] * 3)) and (seen["x"][:, 2:] == 9.0).all()
    assert seen["known"].shape == (3, 5) and seen["known"][:, :2].all() and not seen["known"][:, 2:].any()


def test_the_chains_own_states_are_checked_up_to_the_first_stroke():
    from gsc.planning.feasibility import nodes_before_stroke

    assert nodes_before_stroke(parse(TASKS["hook_reach/2"].skeleton)) == 2  # s0 and the state the pull starts from
    assert nodes_before_stroke(parse(TASKS["rearrangement_push/1"].skeleton)) == 4
    assert nodes_before_stroke(parse(TASKS["constrained_packing/2"].skeleton)) == 7  # no stroke: every node


def test_more_rounds_are_drawn_only_while_no_candidate_passes_every_check(library):
    from gsc.planning.feasibility import all_passed

    task = TASKS["rearrangement_push/1"]
    scene = sample_scene(task, 0)
    params = PlanParams(refine=0, candidates=4, steps=3, rounds=3, trace=True)
    p = plan(scene, task.skeleton, params, torch.Generator().manual_seed(2), library)
    n = len(p.ranking)
    assert n in (4, 8, 12) and p.timings["rounds"] == n // 4
    assert p.candidate_actions.shape[0] == p.candidate_scores.shape[0] == n and p.trace.shape[:2] == (3, n)
    assert all(v.shape == (n,) for v in p.checks.values())
    passed = all_passed(p.checks)
    for r in range(n // 4 - 1):
        assert not passed[4 * r : 4 * r + 4].any()  # a round came after it: nothing in it passed everything
    assert n == 12 or passed[-4:].any()  # it stopped early only on a round that had one
    first = plan(scene, task.skeleton, replace(params, rounds=1), torch.Generator().manual_seed(2), library)
    assert np.array_equal(first.candidate_actions, p.candidate_actions[:4])  # the first round is the one-round plan
    with pytest.raises(PlanningError, match="rounds"):
        PlanParams(rounds=0)


def test_hook_grasps_are_put_on_the_handle_and_box_grasps_left_as_drawn(library):
    from gsc.world import objects as O

    task = TASKS["rearrangement_push/2"]  # picks: the hook twice, the cyan box once
    scene = sample_scene(task, 0)
    params = PlanParams(rounds=1, refine=0, candidates=6, steps=2, grasps_on_handle=False)
    drawn = plan(scene, task.skeleton, params, torch.Generator().manual_seed(0), library)
    p = plan(scene, task.skeleton, replace(params, grasps_on_handle=True), torch.Generator().manual_seed(0), library)
    pick = PRIMITIVES["pick"]
    hook_picks = [k for k, s in enumerate(p.skeleton) if s.primitive == "pick" and s.args[0] == "hook"]
    assert hook_picks == [0, 4]
    np.testing.assert_array_equal(p.candidate_actions[:, 2], drawn.candidate_actions[:, 2])  # the cyan box's
    for n in range(6):
        for k in hook_picks:
            before, after = pick.scale(drawn.candidate_actions[n, k]), pick.scale(p.candidate_actions[n, k])
            if abs(np.cos(before[3])) >= 0.5 and np.abs(p.candidate_actions[n, k]).max() < 1.0:
                assert abs(after[1] - O.HOOK_HANDLE_Y) < 1e-5
            np.testing.assert_allclose(after[2:], before[2:], atol=1e-6)


def test_refined_plans_are_those_of_the_distances_differentiated_at_every_point(library, monkeypatch):
    """`clearance.Pairs` differentiates only each pair's nearest points, found by a rougher pass: the
    plans are those of differentiating every point (up to float rounding)."""
    import gsc.planning.clearance as C

    def every_point(self, posed):
        d = posed.distance_to(posed.points(self.point), self.rect[self.segment])  # (N, Q)
        least = torch.stack([d[:, self.segment == g].min(1).values for g in range(len(self.rect))], 1)
        return torch.minimum(least[:, 0::2], least[:, 1::2])

    params = PlanParams(rounds=1, candidates=4, steps=2, refine=20)
    for name in ("constrained_packing/2", "hook_reach/2"):
        task = TASKS[name]
        scene = sample_scene(task, 1)
        fast = plan(scene, task.skeleton, params, torch.Generator().manual_seed(1), library)
        with monkeypatch.context() as m:
            m.setattr(C.Pairs, "__call__", every_point)
            slow = plan(scene, task.skeleton, params, torch.Generator().manual_seed(1), library)
        np.testing.assert_allclose(fast.candidate_actions, slow.candidate_actions, rtol=0.0, atol=1e-5)
        np.testing.assert_allclose(fast.candidate_states, slow.candidate_states, rtol=0.0, atol=1e-5)
        assert not np.array_equal(fast.candidate_actions, plan(scene, task.skeleton, replace(params, refine=0),
                                                               torch.Generator().manual_seed(1), library).candidate_actions)
        np.testing.assert_array_equal(fast.ranking, slow.ranking)


def test_refinement_runs_on_one_thread_with_the_same_result_and_gives_the_threads_back(library, monkeypatch):
    import gsc.planning.repairs as R

    task = TASKS["constrained_packing/2"]
    scene = sample_scene(task, 2)
    params = PlanParams(rounds=1, candidates=4, steps=2, refine=20)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        one = plan(scene, task.skeleton, params, torch.Generator().manual_seed(2), library)
        assert torch.get_num_threads() == 2
        monkeypatch.setattr(R, "REFINE_THREADS", 2)
        two = plan(scene, task.skeleton, params, torch.Generator().manual_seed(2), library)
    finally:
        torch.set_num_threads(before)
    np.testing.assert_array_equal(one.candidate_actions, two.candidate_actions)
    np.testing.assert_array_equal(one.ranking, two.ranking)


def test_the_search_preset_resamples_its_first_population_and_keeps_the_lineage(library):
    task = TASKS["rearrangement_push/1"]
    scene = sample_scene(task, 0)
    params = PlanParams.preset("search", refine=0, candidates=6, steps=6, rounds=2, trace=True)
    p = plan(scene, task.skeleton, params, torch.Generator().manual_seed(2), library)
    again = plan(scene, task.skeleton, params, torch.Generator().manual_seed(2), library)
    n = len(p.ranking)
    assert np.array_equal(p.candidate_actions, again.candidate_actions) and np.array_equal(p.lineage, again.lineage)
    assert p.lineage.shape == (6, n) and p.trace.shape[:2] == (6, n) and p.timings["search_s"] > 0
    steps = search_steps(6, params.search)
    for r in range(n // 6):  # each round's candidates descend from its own
        block = p.lineage[:, 6 * r : 6 * r + 6]
        assert ((block >= 6 * r) & (block < 6 * r + 6)).all()
        untouched = [i for i in range(6) if i not in steps]
        assert (block[untouched] == np.arange(6 * r, 6 * r + 6)).all()  # only search steps resample
    assert n == 12  # nothing in the first batch passes every check: a second is drawn, plain
    assert (p.lineage[:, 6:] == np.arange(6, 12)).all() and p.timings["rounds"] == 2
    resampled = [i for i in steps if len(set(p.lineage[i, :6])) < 6]
    assert resampled  # an untrained chain's weights are far from even
    assert all(np.bincount(p.lineage[i, :6] % 6).max() <= 2 for i in resampled)  # a quarter of 6, rounded up
    assert plan(scene, task.skeleton, replace(params, search=0), torch.Generator().manual_seed(2), library).lineage is None
    with pytest.raises(PlanningError, match="search must be"):
        PlanParams(search=11)
    with pytest.raises(PlanningError, match="search_moves"):
        PlanParams(search_moves=-1)
