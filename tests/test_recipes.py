"""Recipes: loading, inheritance, overrides, and every bad-input case with its file:key."""

import subprocess
import sys
from pathlib import Path

import pytest

from uavrl.cli import main
from uavrl.recipes import RecipeError, flatten, load_recipe, recipe_to_dict

ROOT = Path(__file__).resolve().parent.parent
RECIPES = ROOT / "recipes"


@pytest.mark.parametrize("name", ["sac", "sac-v2", "td3", "ppo", "quick"])
def test_shipped_recipes_load(name):
    r = load_recipe(RECIPES / f"{name}.yaml")
    assert r.name == name
    assert len(r.curriculum) >= 2


def test_table_1_values():
    sac, td3, ppo = (load_recipe(RECIPES / f"{n}.yaml") for n in ("sac", "td3", "ppo"))
    assert (sac.algorithm.name, sac.algorithm.lr, sac.algorithm.batch_size, sac.algorithm.buffer_size) == ("sac", 3e-4, 256, 1_000_000)
    assert (td3.algorithm.lr, td3.algorithm.batch_size) == (1e-3, 100)
    assert (ppo.algorithm.lr, ppo.algorithm.batch_size) == (3e-4, 64)
    for r in (sac, td3, ppo):
        assert r.algorithm.gamma == 0.99 and r.env.world.max_steps == 800
        assert r.network.actor == [512, 512, 512] and r.network.critic == [512, 512, 512]
        assert [(s.scenario, s.timesteps) for s in r.curriculum] == [("train_open", 100_000), ("train_obstacles", 100_000)]
    assert load_recipe(RECIPES / "sac-v2.yaml").algorithm.name == "sac_v2"


def test_extends_and_overrides(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("algorithm: {name: sac, lr: 0.001}\nnetwork: {actor: [32, 32]}\n")
    child = tmp_path / "child.yaml"
    child.write_text("extends: base.yaml\nalgorithm: {batch_size: 64}\n")
    r = load_recipe(child, ["algorithm.lr=5e-4", "training.seed=3", "curriculum.0.timesteps=123"])
    assert r.algorithm.lr == 5e-4 and r.algorithm.batch_size == 64 and r.network.actor == [32, 32]
    assert r.training.seed == 3 and r.curriculum[0].timesteps == 123
    flat = flatten(recipe_to_dict(r))
    assert flat["algorithm.lr"] == 5e-4 and flat["curriculum.0.timesteps"] == 123


def test_scenario_file_relative_to_recipe(tmp_path):
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "m.yaml").write_text("target: {position: [200, 200]}\n")
    rec = tmp_path / "r.yaml"
    rec.write_text("curriculum:\n  - {scenario: maps/m.yaml, timesteps: 10}\n")
    assert load_recipe(rec).curriculum[0].scenario.endswith("maps/m.yaml")


BAD = [
    (["algorithm.lrr=1"], "algorithm.lrr: unknown key"),
    (["algorithm.lr=fast"], "algorithm.lr: expected a number, got 'fast'"),
    (["algorithm.lr=-1"], "algorithm.lr: expected a number > 0"),
    (["algorithm.gamma=1.5"], "algorithm.gamma: expected a number in [0, 1]"),
    (["algorithm.name=dqn"], "algorithm.name: expected one of"),
    (["network.actor=[0, 3]"], "network.actor: expected a non-empty list"),
    (["env.num_envs=two"], "env.num_envs: expected an integer"),
    (["curriculum.0.scenario=atlantis"], "curriculum.0.scenario: scenario: unknown name 'atlantis'"),
    (["env.apf.attractive=cubic"], "env.apf.attractive: expected one of"),
    (["training.device=toaster"], "training.device: expected a torch device"),
    (["curriculum.5.timesteps=1"], "curriculum.5: expected an index below 2"),
]


@pytest.mark.parametrize("overrides, message", BAD)
def test_bad_overrides_name_the_key(overrides, message):
    with pytest.raises(RecipeError) as err:
        load_recipe(RECIPES / "quick.yaml", overrides)
    assert message in str(err.value)


def test_bad_file_contents_name_file_and_key(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("algorithm:\n  batch_size: 7\n  name: sac\n")
    with pytest.raises(RecipeError, match=rf"{f}:algorithm.batch_size: expected an even integer"):
        load_recipe(f)
    f.write_text("curriculum:\n  - {scenario: {obstacles: [{center: [80, 80], radius: -3}]}, timesteps: 5}\n")
    with pytest.raises(RecipeError, match=r"curriculum.0.scenario: obstacles\[0\].radius: expected a number > 0"):
        load_recipe(f)
    f.write_text("extends: missing.yaml\n")
    with pytest.raises(RecipeError, match="extends: no such recipe file"):
        load_recipe(f)
    with pytest.raises(RecipeError, match="no such recipe file"):
        load_recipe(tmp_path / "nope.yaml")


def test_cli_bad_input_exit_2_and_no_mlflow_run(tmp_path, monkeypatch, capsys):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    for overrides, message in BAD[:4]:
        assert main(["train", str(RECIPES / "quick.yaml"), *overrides]) == 2
        assert message in capsys.readouterr().err
    assert main(["train", str(tmp_path / "missing.yaml")]) == 2
    assert "no such recipe file" in capsys.readouterr().err
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "mlruns").exists()


def test_cli_exit_status_in_a_real_process(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "uavrl.cli", "train", str(RECIPES / "quick.yaml"), "algorithm.tau=7"],
        capture_output=True, text=True, cwd=tmp_path,
    )
    assert r.returncode == 2
    assert "algorithm.tau: expected a number in (0, 1]" in r.stderr
    assert list(tmp_path.iterdir()) == []
