"""The tune file: its checks (file and key named, exit 2) and the search space's
round trip through Optuna. Tunes that train run in tests/test_scale.py."""

from pathlib import Path

import optuna
import pytest

from uavrl.cli import main
from uavrl.config.recipes import RecipeError
from uavrl.orchestration.tune import load_tune

ROOT = Path(__file__).resolve().parent.parent


def _tune(tmp_path: Path, space: str, extra: str = "") -> Path:
    f = tmp_path / "t.yaml"
    f.write_text(f"name: t\nrecipe: {ROOT}/recipes/quick.yaml\ntrials: 2\nspace:\n{space}{extra}")
    return f


@pytest.mark.parametrize(("space", "extra", "message"), [
    ("  algorithm.lr: {normal: [0, 1]}\n", "", "space.algorithm.lr: expected one of {uniform"),
    ("  algorithm.lr: {log_uniform: [0.0, 1.0e-3]}\n", "", "space.algorithm.lr.log_uniform: expected [low, high] (floats > 0)"),
    ("  algorithm.lr: {uniform: [1.0e-3, 1.0e-4]}\n", "", "space.algorithm.lr.uniform: expected [low, high] (floats), low < high"),
    ("  algorithm.batch_size: {int: [1.5, 8]}\n", "", "space.algorithm.batch_size.int: expected [low, high] (integers)"),
    ("  algorithm.lrr: {uniform: [1.0e-4, 1.0e-3]}\n", "", "space.algorithm.lrr: 0.0001 does not make a valid recipe"),
    ("  network.actor: {choice: [[64, 64], 7]}\n", "", "space.network.actor: 7 does not make a valid recipe"),
    ("  algorithm.lr: {uniform: [1.0e-4, 1.0e-3]}\n", "start: [{algorithm.tau: 0.01}]\n", "start.0: expected a value for each key of the space (algorithm.lr)"),
    ("  network.actor: {choice: [[16, 16], [32, 32]]}\n", "start: [{network.actor: [64, 64]}]\n", "start.0.network.actor: [64, 64] is not in the space's choice"),
    ("  algorithm.lr: {uniform: [1.0e-4, 1.0e-3]}\n", "start: [{algorithm.lr: 0.5}]\n", "start.0.algorithm.lr: 0.5 is not in the space's uniform"),
    ("  algorithm.lr: {uniform: [1.0e-4, 1.0e-3]}\n", "objective: {metrics: {sucess_rate: 1}}\n", "objective.metrics.sucess_rate: not an evaluation metric"),
    ("  algorithm.lr: {uniform: [1.0e-4, 1.0e-3]}\n", "pruner: {name: patient}\n", "pruner.name: expected one of"),
    ("  algorithm.lr: {uniform: [1.0e-4, 1.0e-3]}\n", "objective: {scenarios: [validation, test_unfamiliar]}\n",
     "objective.scenarios[1]: test_unfamiliar is a test map; the test maps are for the final table only"),
])
def test_a_bad_tune_file_names_its_file_and_key(tmp_path, capsys, space, extra, message):
    f = _tune(tmp_path, space, extra)
    with pytest.raises(RecipeError, match=None) as err:
        load_tune(f)
    assert str(err.value).startswith(f"{f}:") and message in str(err.value), str(err.value)
    assert main(["tune", str(f)]) == 2  # one line, exit 2, nothing written
    assert message in capsys.readouterr().err
    assert not (tmp_path / "outputs").exists()


def test_a_missing_base_recipe_is_named(tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text("name: t\nrecipe: nowhere.yaml\nspace: {algorithm.lr: {uniform: [0.1, 0.2]}}\n")
    with pytest.raises(RecipeError, match=r"t.yaml:recipe: no such recipe file .*nowhere.yaml"):
        load_tune(f)


def test_the_space_round_trips_through_optuna_lists_included(tmp_path):
    f = _tune(tmp_path, "  algorithm.lr: {log_uniform: [1.0e-4, 1.0e-3]}\n  network.actor: {choice: [[16, 16], [32, 32]]}\n"
                        "  algorithm.batch_size: {int: [32, 64]}\n",
              "start: [{algorithm.lr: 3.0e-4, network.actor: [32, 32], algorithm.batch_size: 48}]\n")
    tune, dims, _ = load_tune(f)
    study = optuna.create_study()
    study.enqueue_trial({d.key: d.encode(tune.start[0][d.key]) for d in dims})
    first = study.ask()
    fixed = {d.key: d.suggest(first) for d in dims}
    assert fixed == {"algorithm.lr": 3.0e-4, "network.actor": [32, 32], "algorithm.batch_size": 48}
    for _ in range(20):
        t = study.ask()
        v = {d.key: d.suggest(t) for d in dims}
        assert 1e-4 <= v["algorithm.lr"] <= 1e-3 and v["network.actor"] in ([16, 16], [32, 32])
        assert isinstance(v["algorithm.batch_size"], int) and 32 <= v["algorithm.batch_size"] <= 64


def test_a_test_map_objective_is_taken_when_allowed_and_marked(tmp_path):
    from uavrl.orchestration.tune import _on_test

    f = _tune(tmp_path, "  algorithm.lr: {uniform: [1.0e-4, 1.0e-3]}\n",
              "objective: {scenarios: [test_unfamiliar]}\nallow_test_objective: true\n")
    tune, _, _ = load_tune(f)
    assert _on_test(tune)
    default, _, _ = load_tune(_tune(tmp_path, "  algorithm.lr: {uniform: [1.0e-4, 1.0e-3]}\n"))
    assert default.objective.scenarios == ["validation", "validation_emergent"] and not _on_test(default)


def test_the_shipped_tune_file_loads():
    tune, dims, base = load_tune(ROOT / "recipes/tune/best-sac.yaml")
    assert base.resolve() == (ROOT / "recipes/best-sac.yaml").resolve() and len(dims) == 6
