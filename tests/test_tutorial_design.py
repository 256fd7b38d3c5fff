"""docs/tutorial_design.md: every Python block runs, in order, in one namespace (the blocks assert their claims)."""
import re
from pathlib import Path

import pytest

pytest.importorskip("scipy")
TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial_design.md"


@pytest.mark.long
def test_tutorial_blocks_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", TUTORIAL.read_text(), re.S)
    assert len(blocks) >= 7
    namespace = {}
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, f"{TUTORIAL.name}[block {i}]", "exec"), namespace)
        except Exception as exc:  # pragma: no cover - the failure message names the block
            raise AssertionError(f"block {i} of {TUTORIAL.name} failed: {exc!r}\n{code}") from exc
