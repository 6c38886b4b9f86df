"""The layers of DESIGN.md: the models and the planner load without the simulator, the diffusion
layer without the table world, and no module of gsc or studio imports itself through others."""

import ast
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


def _imports(path: Path, module: str, modules: set[str]) -> set[str]:
    """The modules of `modules` that `module` (the file `path`) imports anywhere in it but under
    `if TYPE_CHECKING:`."""
    tree = ast.parse(path.read_text())
    skipped = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If) and "TYPE_CHECKING" in ast.unparse(block.test)
               for n in ast.walk(block)}
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            found |= {base} | {f"{base}.{a.name}" for a in node.names}
    return (found & modules) - {module}


def test_no_import_cycle_among_the_modules_of_gsc_and_studio():
    files = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p
             for top in ("gsc", "studio") for p in (ROOT / top).rglob("*.py")}
    graph = {m: _imports(p, m, set(files)) for m, p in files.items()}
    state: dict[str, str] = {}  # module -> "open" while its imports are followed, then "done"

    def cycle_from(m: str, path: list[str]) -> list[str] | None:
        """A cycle through the imports of `m`, reached along `path` (depth first), or None."""
        state[m] = "open"
        for n in sorted(graph[m]):
            if state.get(n) == "open":  # on the path: back to it
                return path[path.index(n):] + [n]
            found = cycle_from(n, path + [n]) if n not in state else None
            if found:
                return found
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state:
            found = cycle_from(m, [m])
            assert found is None, f"import cycle: {' -> '.join(found)}"
