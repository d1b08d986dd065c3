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


def test_docs_training_md_names_every_recipe_key_and_no_other():
    """docs/training.md's key table against the recipe's dataclasses: every leaf key of a
    default recipe is named there (as itself, a sibling after a full key in one cell, or
    a leaf of a `family.*` row), and every key it names is one."""
    from uavrl.config.recipes import Recipe, flatten, recipe_to_dict

    leaves = {re.sub(r"^curriculum\.\d+\.", "curriculum.", k) for k in flatten(recipe_to_dict(Recipe()))}
    families = {k.rsplit(".", 1)[0] for k in leaves if "." in k}
    text = (DOCS / "training.md").read_text()
    table = text[text.index("### Keys"):].split("\n\n")[1]
    named: set[str] = set()
    for row in table.splitlines()[2:]:
        key_cell, _default, meaning = row.strip("|").split("|", 2)
        keys = re.findall(r"`([^`]+)`", key_cell)
        parent = keys[0].rsplit(".", 1)[0] if "." in keys[0] else ""
        for k in keys:
            full = k if ("." in k or not parent) else f"{parent}.{k}"
            if full.endswith(".*"):  # a family: its leaves are the plain names its meaning lists
                base = full[:-2]
                named |= {f"{base}.{n}" for n in re.findall(r"`([a-z_0-9]+)`", meaning) if f"{base}.{n}" in leaves}
                named.add(full)
            else:
                named.add(full)
                base = full.rsplit(".", 1)[0] if "." in full else ""  # its siblings named in the meaning
                named |= {f"{base}.{n}" for n in re.findall(r"`([a-z_0-9]+)`", meaning) if f"{base}.{n}" in leaves}
        if keys == ["curriculum"]:  # a list of stages: its fields are named in the meaning
            named |= {f"curriculum.{n}" for n in re.findall(r"`\{([^`]+)\}`", meaning)[0].replace(" ", "").split(",")}
        named |= {k for k in re.findall(r"`((?:env|algorithm|training|evaluation|tracking|network)\.[a-z_.]+)`", meaning)
                  if k in leaves}
    missing = sorted(leaves - named)
    unknown = sorted(k for k in named if k not in leaves and not (k.endswith(".*") and k[:-2] in families)
                     and k not in ("curriculum",))
    assert not missing, f"docs/training.md's key table lacks {missing}"
    assert not unknown, f"docs/training.md's key table names keys the recipe has not: {unknown}"
