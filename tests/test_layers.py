"""The layers of DESIGN.md: the models and the planner load without the simulator."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WITHOUT_PYBULLET = ("gsc.models.library", "gsc.diffusion", "gsc.planning.problem", "gsc.planning.planner", "gsc.world.primitives")


def test_loading_the_models_and_the_planner_leaves_pybullet_unimported():
    # one fresh interpreter imports each in turn and names the first after which pybullet is loaded
    code = ("import importlib, sys\n"
            f"for m in {WITHOUT_PYBULLET!r}:\n"
            "    importlib.import_module(m)\n"
            "    if 'pybullet' in sys.modules:\n"
            "        print(m)\n"
            "        break\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"importing {out.stdout.strip()} imports pybullet"


def test_the_diffusion_layer_knows_nothing_of_the_table_world():
    code = "import sys, gsc.diffusion; print(' '.join(m for m in sys.modules if m.startswith(('gsc.world', 'gsc.planning'))))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
