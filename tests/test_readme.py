"""The README's quick start runs as written (with the shipped models), so it cannot rot."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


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
