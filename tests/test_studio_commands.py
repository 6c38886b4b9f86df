"""The studio's commands: `gsc-studio` serving real checkpoints, the benchmark, the example sessions."""

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request

import pytest

from gsc.world.tasks import TASK_ROOT
from studio import bench, make_examples
from studio import sessions as sessions_io
from studio.app import main


def test_gsc_studio_loads_models_serves_and_prints_its_address(tiny_models):
    command = [shutil.which("gsc-studio")] if shutil.which("gsc-studio") else [sys.executable, "-m", "studio.app"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    task_file = str(TASK_ROOT / "hook_reach_2.json")
    proc = subprocess.Popen([*command, "--port", "0", "--models", str(tiny_models), "--task-file", task_file, "--preset", "paper"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        deadline, line = time.monotonic() + 120, ""
        while time.monotonic() < deadline and "http://" not in line:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "gsc-studio exited early"
        assert "GSC Studio on http://127.0.0.1:" in line and "task hook_reach/2" in line and "preset paper" in line
        url = line.split()[3]
        page = urllib.request.urlopen(url, timeout=30).read().decode()
        assert page.lstrip().lower().startswith("<!doctype html>")
    finally:
        proc.terminate()
        proc.wait(30)


def test_command_line_reports_missing_models(tmp_path, capsys):
    assert main(["--models", str(tmp_path), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: cannot load the skill models") and "no checkpoint config" in err and "--untrained" in err


def test_benchmark_measures_the_player_and_drags(tmp_path):
    out = tmp_path / "bench.json"
    code = bench.main(["--passes", "1", "--drags", "4", "--json", str(out)])
    figures = json.loads(out.read_text())
    p, d = figures["player"], figures["drag"]
    assert p["links"] == 8 and p["candidates_shown"] == 8 and p["frames"] == 21
    assert p["frames_per_s_computed"] > 0 and p["frames_per_s_cached"] > 0
    assert d["drags"] == 4 and d["refused"] == 0 and 0 < d["median_ms"] <= d["max_ms"]
    assert code in (0, 1)


def test_example_sessions_need_the_shipped_models(tmp_path):
    with pytest.raises(SystemExit, match="shipped models only"):
        make_examples.make(tmp_path / "sessions", tmp_path / "no-models")


def test_example_sessions_are_made_and_load(tmp_path, tiny_models):
    paths = make_examples.make(tmp_path, tiny_models, candidates=2)
    assert [p.name for p in paths] == ["hook_reach-1_seed0", "constrained_packing-2_seed0", "rearrangement_push-1_seed1"]
    for p in paths:
        loaded = sessions_io.read(p)
        assert loaded.plan is not None and loaded.plan.trace is not None and loaded.session.task in p.name.replace("-", "/")
