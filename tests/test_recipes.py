"""Recipes: loading, inheritance, overrides, and every bad-input case with its file:key."""

import subprocess
import sys
from pathlib import Path

import pytest

from uavrl.cli import main
from uavrl.config.recipes import RecipeError, flatten, load_recipe, recipe_to_dict

ROOT = Path(__file__).resolve().parent.parent
RECIPES = ROOT / "recipes"


@pytest.mark.parametrize("name", ["sac", "sac-v2", "td3", "ppo", "quick", "best-sac", "best-td3", "best-ppo"])
def test_shipped_recipes_load(name):
    r = load_recipe(RECIPES / f"{name}.yaml")
    assert r.name == name
    assert len(r.curriculum) >= 2


def test_best_recipes_share_the_field_and_the_random_maps():
    from uavrl.orchestration.study import load_study

    study, recipes = load_study(RECIPES / "study-best.yaml")
    assert len(study.seeds) >= 5 and study.evaluation.episodes == 10_000 and study.evaluation.generalisation.maps == 100
    assert {r.algorithm.name for r in recipes.values()} == {"sac_v2", "td3", "ppo"}
    for r in recipes.values():
        assert r.env.attraction == "geodesic" and r.env.observe_previous_action
        # the rate penalty for SAC and TD3; PPO flies shorter without it, and its policy
        # selection keeps the seed that chattered without both (docs/results.md) smooth
        assert (r.env.action_rate_penalty > 0) == (r.algorithm.name != "ppo") and r.training.select.every > 0
        # CAPS for the off-policy two; with it PPO flew into test I's second circle (docs/results.md)
        assert r.algorithm.smoothness.enabled == (r.algorithm.name != "ppo")
        assert r.algorithm.n_steps == (3 if r.algorithm.name == "sac_v2" else 1)  # TD3: lost with 3 (docs/results.md)
        assert r.curriculum[-1].scenario.endswith("maps/random-four.yaml")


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
    (["algorithm.n_steps=0"], "algorithm.n_steps: expected an integer >= 1, got 0"),
    (["algorithm.name=ppo", "algorithm.n_steps=3"], "algorithm.n_steps: expected 1 for ppo"),
    (["algorithm.name=dqn"], "algorithm.name: expected one of"),
    (["network.actor=[0, 3]"], "network.actor: expected a non-empty list"),
    (["env.num_envs=two"], "env.num_envs: expected an integer"),
    (["curriculum.0.scenario=atlantis"], "curriculum.0.scenario: scenario: unknown name 'atlantis'"),
    (["env.apf.attractive=cubic"], "env.apf.attractive: expected one of"),
    (["env.shaping=ng"], "env.shaping: expected one of 'paper', 'potential', 'geodesic', got 'ng'"),
    (["env.attraction=road"], "env.attraction: expected one of 'paper', 'geodesic', got 'road'"),
    (["env.action_rate_penalty=-1"], "env.action_rate_penalty: expected a number >= 0"),
    (["env.probe_spacing=3"], "env.probe_spacing: unknown key (removed: every run uses None)"),
    (["curriculum.1.demonstrations=100"], "curriculum.1.demonstrations: unknown key (removed: every run uses 0)"),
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


@pytest.mark.parametrize("name", ["sac", "sac-v2", "td3", "ppo"])
def test_paper_recipes_carry_parameters_not_the_buffer(name):
    # The paper migrates the model parameters between curriculum stages, not stage I's transitions.
    assert load_recipe(RECIPES / f"{name}.yaml").training.carry_buffer is False


@pytest.mark.parametrize("name", ["quick", "quick-td3", "quick-ppo"])
def test_quick_recipes_keep_the_default_carry_buffer(name):
    assert load_recipe(RECIPES / f"{name}.yaml").training.carry_buffer is True


def test_sac_alpha_auto_or_a_number():
    def sac(*overrides):
        return load_recipe(RECIPES / "sac.yaml", list(overrides)).algorithm.sac

    default = sac()
    assert default.alpha == "auto" and default.learns_alpha and default.initial_alpha == 1.0
    fixed = sac("algorithm.sac.alpha=0.2")
    assert fixed.alpha == 0.2 and not fixed.learns_alpha and fixed.initial_alpha == 0.2
    assert sac("algorithm.sac.alpha=1e-2").initial_alpha == 0.01  # YAML 1.1 reads 1e-2 as a string


def test_sac_alpha_round_trips_and_old_saved_recipes_load():
    """A recipe saved by an earlier release (SAC's temperature in three keys, keys since
    removed) loads in today's form; a removed key saved with another value than the one
    every run used is refused, naming it."""
    from uavrl.config.recipes import REMOVED_KEYS, recipe_from_mapping

    r = load_recipe(RECIPES / "sac.yaml", ["algorithm.sac.alpha=0.2"])
    assert recipe_from_mapping(recipe_to_dict(r)) == r
    old = recipe_to_dict(load_recipe(RECIPES / "sac.yaml"))
    old["algorithm"].update(loss_function="l2")
    old["algorithm"]["ppo"].update(critic_coef=0.5, max_grad_norm=0.5)
    old["env"]["apf"]["classic_min_distance"] = 1e-3
    old["training"]["checkpoint_artifacts"] = True
    old["algorithm"]["sac"] = {"alpha": None, "alpha_init": 0.4, "fixed_alpha": False, "target_entropy": None,
                               "alpha_lr": None}
    s = recipe_from_mapping(old, "model.pt", saved=True).algorithm.sac
    assert s.alpha == "auto"  # a learned temperature: where it is now is in the checkpoint's state
    old["algorithm"]["sac"]["fixed_alpha"] = True
    s = recipe_from_mapping(old, "model.pt", saved=True).algorithm.sac
    assert not s.learns_alpha and s.initial_alpha == 0.4
    assert recipe_from_mapping(old, "model.pt", saved=True).algorithm.lr == r.algorithm.lr
    for key, value in REMOVED_KEYS.items():
        key = key.replace("*", "1")
        with pytest.raises(RecipeError, match=rf"^command line \(.*\):{key}: unknown key \(removed"):
            load_recipe(RECIPES / "sac.yaml", [f"{key}={'null' if value is None else value}"])
        # a saved recipe holding it at the value every run used loads as today's
        node = saved = recipe_to_dict(load_recipe(RECIPES / "sac.yaml"))
        *path, last = key.split(".")
        for part in path:
            node = node[int(part)] if part.isdigit() else node.setdefault(part, {})
        node[last] = value
        assert recipe_from_mapping(saved, "model.pt", saved=True) == load_recipe(RECIPES / "sac.yaml"), key
    old["algorithm"]["loss_function"] = "smooth_l1"
    with pytest.raises(RecipeError, match=r"^model.pt:algorithm.loss_function: this key is gone"):
        recipe_from_mapping(old, "model.pt", saved=True)


BAD_ALPHA = [
    (["algorithm.sac.alpha=-1"], "algorithm.sac.alpha: expected 'auto' or a number > 0, got -1.0"),
    (["algorithm.sac.alpha=0"], "algorithm.sac.alpha: expected 'auto' or a number > 0, got 0.0"),
    (["algorithm.sac.alpha=foo"], "algorithm.sac.alpha: expected a number or one of 'auto', got 'foo'"),
    (["algorithm.sac.alpha=true"], "algorithm.sac.alpha: expected a number or one of 'auto', got True"),
    (["algorithm.sac.alpha_init=0.5"], "algorithm.sac.alpha_init: unknown key; expected one of alpha, target_entropy"),
]


@pytest.mark.parametrize("overrides, message", BAD_ALPHA)
def test_bad_sac_alpha_names_the_key(overrides, message):
    with pytest.raises(RecipeError) as err:
        load_recipe(RECIPES / "sac.yaml", overrides)
    assert message in str(err.value)
    assert str(err.value).startswith("command line (")


def test_bad_sac_alpha_in_a_file_names_the_file(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text(f"extends: {RECIPES / 'sac.yaml'}\nalgorithm:\n  sac: {{alpha: automatic}}\n")
    with pytest.raises(RecipeError, match=rf"^{f}:algorithm.sac.alpha: expected a number or one of 'auto'"):
        load_recipe(f)
    f.write_text(f"defaults: {RECIPES / 'sac.yaml'}\n")
    with pytest.raises(RecipeError, match=rf"^{f}:defaults: unknown key; the parent recipe is named by `extends:`"):
        load_recipe(f)


def test_smoothness_study_removes_one_part_at_a_time():
    from uavrl.orchestration.study import load_study

    _, recipes = load_study(RECIPES / "study-smoothness.yaml")
    best = recipes["best-sac"]
    assert recipes["no-smoothing"].env.action_rate_penalty == 0 and not recipes["no-smoothing"].algorithm.smoothness.enabled
    assert recipes["caps-only"].env.action_rate_penalty == 0 and recipes["caps-only"].algorithm.smoothness == best.algorithm.smoothness
    assert recipes["rate-penalty-only"].env.action_rate_penalty == best.env.action_rate_penalty
    assert best.env.observe_previous_action and not recipes["rate-penalty-unobserved"].env.observe_previous_action
    assert recipes["potential-shaping"].env.shaping == "potential"
    assert recipes["fixed-map"].curriculum[-1].scenario == "train_obstacles"
    assert {r.algorithm.gamma for r in recipes.values()} == {0.99}  # the recipe the study began on
    # what best-sac.yaml gained after the study's cells ran is undone for every variant
    assert all(r.algorithm.guidance.weight == 0 and r.algorithm.n_steps == 1 for r in recipes.values())
    assert all(r.env.attraction == "paper" and r.training.select.every == 0 and r.env.route_preview == 0
               for r in recipes.values())


def test_every_training_recipe_says_its_input_class_in_its_header():
    """The header's class is the one the recipe's observation has (uavrl.config.provenance)."""
    import re

    from uavrl.config.provenance import input_class, observation_size_of

    checked = 0
    for f in sorted((ROOT / "recipes").rglob("*.yaml")):
        try:
            recipe = load_recipe(f)
        except RecipeError:
            continue  # a study, a tune or a map
        said = re.search(r"^# Input class: (\S+) \((\d+) inputs\)", f.read_text(), re.M)
        assert said, f"{f}: no '# Input class:' line in its header"
        assert said.groups() == (input_class(recipe.env), str(observation_size_of(recipe.env))), f
        checked += 1
    assert checked >= 16


def test_the_faithful_study_runs_table_1_as_the_paper_ran_it():
    """One UAV per env step, one update per timestep (SAC, TD3), Table 1's values, the
    2018 SAC, train I then train II at 100,000 timesteps each, local inputs only."""
    from uavrl.config.provenance import input_class
    from uavrl.orchestration.study import load_study

    study, recipes = load_study(RECIPES / "study-paper-faithful.yaml")
    assert set(recipes) == {"SAC", "TD3", "PPO"} and len(study.seeds) >= 3
    table_1 = {"sac": (3e-4, 256, 1_000_000), "td3": (1e-3, 100, 1_000_000), "ppo": (3e-4, 64, None)}
    for r in recipes.values():
        a = r.algorithm
        assert r.env.num_envs == 1 and input_class(r.env) == "local" and r.env.attraction == "paper"
        assert (a.lr, a.batch_size) == table_1[a.name][:2] and a.gamma == 0.99 and r.env.world.max_steps == 800
        if a.name != "ppo":
            assert a.updates_per_step == 1.0 and a.buffer_size == table_1[a.name][2]
        assert r.network.actor == [512, 512, 512] and r.network.critic == [512, 512, 512]
        assert [(s.scenario, s.timesteps) for s in r.curriculum] == [("train_open", 100_000), ("train_obstacles", 100_000)]
        assert a.guidance.weight == 0 and not a.smoothness.enabled and r.training.select.every == 0
    assert recipes["SAC"].algorithm.name == "sac"  # the paper's form, with its V network
    assert study.evaluation.episodes == 10_000 and study.yardsticks


def test_the_recipe_offers_the_shapings_and_attractions_the_env_has():
    """The recipe's choices are Literal types (it imports nothing of the env to check
    them); they are the env's own, so a new one cannot be offered by one and not the other."""
    import typing

    from uavrl.config.recipes import EnvSection
    from uavrl.world.stack import ATTRACTIONS, SHAPINGS

    hints = typing.get_type_hints(EnvSection)
    assert typing.get_args(hints["shaping"]) == SHAPINGS
    assert typing.get_args(hints["attraction"]) == ATTRACTIONS
    with pytest.raises(ValueError, match=r"shaping: expected one of \['paper', 'potential', 'geodesic'\], got 'x'"):
        EnvSection(shaping="x")
