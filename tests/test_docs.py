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


def _script(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, DOCS.parent / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _studies_in(doc: str) -> set[str]:
    return set(re.findall(r"<!-- BEGIN (\w+)-(?:paper|seeds|generalisation|selection|cost) -->", doc))


def test_the_generated_blocks_of_results_md_are_what_their_command_writes():
    """Every table between markers in docs/results.md is the one scripts/results_tables.py
    copies from docs/results/<study>/tables.md (the report of the saved store), byte for byte."""
    tables = _script("results_tables")
    doc = (DOCS / "results.md").read_text()
    studies = _studies_in(doc)
    assert studies == {"best", "smoothness", "paper"}  # every study of the page, none dropped
    for study in studies:
        source = DOCS / "results" / study / "tables.md"
        filled, keys = tables.fill(doc, source.read_text(), study, source)
        assert filled == doc, f"docs/results.md's {study} blocks differ from {source}: rerun results_tables.py"
        assert "paper" in keys and (study != "best" or set(keys) == set(tables.SECTIONS)), keys


@pytest.mark.long
def test_the_saved_stores_report_is_the_one_in_docs(tmp_path, monkeypatch):
    """`uavrl report` on the saved store (studies/store) writes docs/results/<study>/tables.md
    as committed: the tables in the docs are the store's."""
    from uavrl.reporting.report import build_report

    store = _script("study_store")
    live = tmp_path / "store"
    store.restore(live, DOCS.parent / "studies" / "store")
    monkeypatch.chdir(tmp_path)
    for study in sorted(_studies_in((DOCS / "results.md").read_text())):
        out = tmp_path / study
        build_report(study, out, tracking_uri=f"sqlite:///{live / 'mlflow.db'}", log=False)
        assert (out / "tables.md").read_text() == (DOCS / "results" / study / "tables.md").read_text(), study
