"""The command line on a user's mistakes: one `error:` line naming what is wrong, exit code 2, no
traceback, nothing started or written."""

import json
import shutil
from pathlib import Path

import pytest

from gsc.cli import main

SESSIONS = Path(__file__).resolve().parents[1] / "sessions"


def error_of(capsys, argv) -> str:
    code = main(argv)
    captured = capsys.readouterr()
    assert code == 2, captured
    said = captured.err + captured.out  # gsc execute reports on stdout, with its progress
    lines = [line for line in said.strip().splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in said, said
    return lines[0]


@pytest.mark.parametrize("argv, says", [
    (["eval", "--task", "nope"], "unknown task 'nope'"),
    (["eval"], "give --task NAME or --task-file FILE"),
    (["eval", "--task", "hook_reach/1", "--plan", '{"gama": 0.3}'], "unknown plan parameter(s) 'gama'"),
    (["eval", "--task", "hook_reach/1", "--plan", '{"gamma": 3}'], "gamma must lie in [0, 1], got 3"),
    (["eval", "--task", "hook_reach/1", "--plan", '{"gamma": '], "--plan: not valid JSON"),
    (["eval", "--task", "hook_reach/1", "--plan", "[1, 2]"], "--plan: expected a JSON object"),
    (["eval", "--task", "hook_reach/1", "--plan", '{"constraints": [{"kind": "clear_places", "weight": -1}]}'], "constraints[0]"),
    (["eval", "--task", "hook_reach/1", "--planner", "policy_cem", "--cem", '{"populaton": 5}'], "bad CEM parameters"),
    (["eval", "--task", "hook_reach/1", "--split", "test", "--seed", "4"], "give a split or a seed, not both"),
    (["eval", "--task", "hook_reach/1", "--trials", "0"], "trials must be a whole number >= 1"),
    (["study", "main", "--presets", "full,best"], "unknown preset 'best'"),
    (["study", "main", "--tasks", "hook_reach/7"], "unknown task 'hook_reach/7'"),
    (["study", "main", "--plan", '{"candidates": 0}'], "candidates must be at least 1"),
    (["world", "check", "--tasks", "nope"], "unknown task 'nope'"),
])
def test_a_bad_value_is_one_error_line(capsys, argv, says):
    assert says in error_of(capsys, argv)


def test_a_bad_task_file_is_named_and_nothing_is_written(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "mine", "objects": [{"name": "hook", "region": "moon"}], "initial": [], "skeleton": ["pick(hook)"],
                               "goal": []}))
    out = tmp_path / "out.json"
    for argv in (["eval", "--task-file", str(bad), "--out", str(out)], ["world", "check", "--task-file", str(bad)]):
        assert f"{bad}.objects[0].region: unknown region 'moon'" in error_of(capsys, argv)
    assert not out.exists() and not Path(str(out) + ".partial.jsonl").exists()


def test_a_damaged_session_trace_is_named(capsys, tmp_path):
    source = next(p.parent for p in sorted(SESSIONS.glob("*/trace.npz")))
    copy = tmp_path / source.name
    shutil.copytree(source, copy)
    (copy / "trace.npz").write_bytes(b"PK\x03\x04 not a zip file at all")
    assert f"{copy / 'trace.npz'}: unreadable" in error_of(capsys, ["execute", "--session", str(copy), "--backend", "sim"])
