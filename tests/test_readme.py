"""The README's quick start runs as written (with the shipped models), and its results are the test
split's summary as `gsc report` renders it, so neither can rot."""

import json
import re
from pathlib import Path

from gsc.eval.report import headline

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_the_results_table_is_the_test_splits_summary():
    summary = json.loads((ROOT / "docs" / "results" / "summary.json").read_text())
    assert summary["split"] == "test" and summary["tasks"]
    assert headline(summary) in README.read_text()


def quick_start() -> str:
    text = README.read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the quick start holds one Python block"
    return blocks[0]


def test_the_quick_start_plans_and_simulates_a_task(capsys):
    code = quick_start()
    assert len(code.strip().splitlines()) <= 14
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)
    result = namespace["result"]
    assert len(result.reports) >= 1 and all(r.status in ("succeeded", "failed") for r in result.reports)
    assert capsys.readouterr().out.strip()  # it says what happened
