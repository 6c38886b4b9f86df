"""`gsc bench planners`: the planners plan the same scenes in one run; ratios of their mean times."""

import json

import pytest

from gsc.eval.bench_planners import BenchPlannersConfig
from gsc.world.tasks import get

CEM = {"population": 32, "iterations": 2, "elites": 4}


def test_the_planners_are_timed_on_the_same_scenes_and_the_ratios_are_of_their_means(tmp_path):
    from gsc import cli

    out = tmp_path / "bench.json"
    assert cli.main(["bench", "planners", "--task", "hook_reach/1", "--planners", "gsc_paper,policy_cem,policy_shooting",
                     "--plans", "2", "--threads", "1", "--cem", json.dumps(CEM), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    planners = report["planners"]
    assert list(planners) == ["gsc_paper", "policy_cem", "policy_shooting"] and report["links"] == len(get("hook_reach/1").skeleton)
    assert all(len(p["seconds"]) == 2 and p["mean_s"] > 0 for p in planners.values())
    assert set(report["ratios"]) == {"cem_over_gsc_paper", "policy_shooting_over_gsc_paper"}
    assert report["ratios"]["cem_over_gsc_paper"] == pytest.approx(planners["policy_cem"]["mean_s"] / planners["gsc_paper"]["mean_s"])
    params = report["config"]["params"]
    assert params["policy_cem"]["population"] == 32 and params["policy_cem"]["objective"] == "q_sa"
    assert params["gsc_paper"]["refine"] == 0 and report["config"]["threads"] == 1


@pytest.mark.parametrize("fields, message", [
    ({"planners": ("gsc_fast",)}, "unknown preset 'fast'"), ({"planners": ("cem",)}, "unknown planner 'cem'"),
    ({"planners": ("gsc_full", "gsc_full")}, "distinct"), ({"planners": ()}, "distinct"),
    ({"plans": 0}, "plans must be"), ({"task": "hook_reach/9"}, "hook_reach/9"),
    ({"cem": {"population": 0}}, "bad CEM parameters: population"),
])
def test_bad_settings_are_refused_by_name(fields, message):
    with pytest.raises(ValueError, match=message):
        BenchPlannersConfig(**fields)
