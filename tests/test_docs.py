"""The examples in docs/ run as written."""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"


def python_blocks(name: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (DOCS / name).read_text(), re.S)


@pytest.mark.parametrize("index", range(2))
def test_transforms_doc_examples_run(index):
    blocks = python_blocks("transforms.md")
    assert len(blocks) == 2
    exec(compile(blocks[index], f"docs/transforms.md[{index}]", "exec"), {})
