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


def test_docs_training_md_key_table_is_the_one_the_dataclasses_write():
    """docs/training.md's key table is what scripts/key_table.py writes from the recipe's
    dataclasses and uavrl/config/key_docs.py, and every leaf key of the recipe has a row."""
    from uavrl.config.key_docs import key_table, undocumented_keys

    assert undocumented_keys() == []
    text = (DOCS / "training.md").read_text()
    block = text.split("<!-- BEGIN recipe-keys -->\n", 1)[1].split("<!-- END recipe-keys -->", 1)[0]
    assert block == key_table(), "docs/training.md's key table is not today's: run python scripts/key_table.py"


def test_the_key_table_follows_a_new_key_and_its_default(monkeypatch):
    """A key without a row is named; a changed default changes the table."""
    import dataclasses

    from uavrl.config import key_docs
    from uavrl.config.recipes import Recipe, TrainingSection

    monkeypatch.setattr(key_docs, "KEY_DOCS", tuple(d for d in key_docs.KEY_DOCS if d.keys != ("training.log_every",)))
    assert key_docs.undocumented_keys() == ["training.log_every"]
    monkeypatch.undo()
    before = key_docs.key_table()
    monkeypatch.setattr(key_docs, "Recipe", lambda: dataclasses.replace(
        Recipe(), training=dataclasses.replace(TrainingSection(), log_every=1234)))
    after = key_docs.key_table()
    assert "| `training.log_every` | 1000 |" in before and "| `training.log_every` | 1234 |" in after


def _keys_set_by(path: Path) -> set[str]:
    """The leaf keys a recipe, study or tune file under recipes/ sets (``curriculum.N.x``
    as ``curriculum.x``): its own mapping, a study's ``overrides``, a tune's space and start."""
    import yaml

    from uavrl.config.recipes import flatten

    raw = yaml.safe_load(path.read_text()) or {}
    if not isinstance(raw, dict):
        return set()
    keys: set[str] = set()
    if "algorithms" in raw or "recipe" in raw:  # a study or a tune: the recipe keys it sets
        keys |= {o.split("=", 1)[0] for o in raw.get("overrides") or []}
        keys |= set(raw.get("space") or {}) | {k for s in raw.get("start") or [] for k in s}
    else:
        for k, v in flatten({k: v for k, v in raw.items() if k not in ("extends", "defaults")}).items():
            keys.add(k)
            if isinstance(v, list) and k == "curriculum":
                keys |= {f"curriculum.{f}" for stage in v if isinstance(stage, dict) for f in stage}
    return {re.sub(r"^curriculum\.\d+\.", "curriculum.", k) for k in keys}


def test_every_key_of_what_is_learned_or_judged_is_set_by_a_recipe():
    """Each recipe key is set by a shipped, study, tune or ablation recipe, but those of
    how a run is carried out (key_docs.OPERATIONAL: outputs, tracking, progress, compile)."""
    from uavrl.config.key_docs import is_operational, recipe_leaves

    recipes = DOCS.parent / "recipes"
    files = [p for p in recipes.rglob("*.yaml") if "maps" not in p.parts]
    named = set().union(*(_keys_set_by(p) for p in files))
    leaves = [k for k in recipe_leaves() if not is_operational(k)]
    unset = sorted(k for k in leaves if not any(n == k or k.startswith(n + ".") for n in named))
    assert not unset, f"keys no file under recipes/ sets: {unset}"
