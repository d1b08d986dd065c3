"""Policy selection on validation maps (training.select): the best actor of the last
stage is the run's policy, and it survives a resume."""

import math
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient
from test_train import small

from uavrl.config.recipes import EnvSection, RecipeError, SelectSection, load_recipe
from uavrl.evaluation.evaluate import EvaluationRequest
from uavrl.learning import selection as selection_module
from uavrl.learning.selection import VALIDATION_MAPS, VALIDATION_SEED, PolicySelection, validate
from uavrl.learning.train import train
from uavrl.records.checkpoint import load_checkpoint
from uavrl.world.scenarios import resolve_scenario

ROOT = Path(__file__).resolve().parent.parent


def _scripted(monkeypatch, results):
    """The validation run replaced by one scripted (success, M_a[, M_l]) per call."""
    calls = iter(r if len(r) == 3 else (*r, 400.0) for r in results)
    monkeypatch.setattr(selection_module, "validate", lambda *args, **kwargs: next(calls))


def _actor(value: float) -> torch.nn.Linear:
    net = torch.nn.Linear(2, 1)
    with torch.no_grad():
        net.weight.fill_(value)
        net.bias.fill_(value)
    return net


def test_the_most_successful_actor_is_kept_and_equal_success_goes_to_the_smoother(monkeypatch):
    _scripted(monkeypatch, [(0.9, 30.0), (1.0, 40.0), (0.95, 10.0), (1.0, 20.0), (1.0, 25.0)])
    sel = PolicySelection(SelectSection(every=100, episodes=2), EnvSection(), "cpu")
    assert sel.due(100, stage_start=0) and not sel.due(99, stage_start=0)
    for i, frames in enumerate((100, 200, 300, 400, 500)):
        metrics = sel.consider(_actor(float(i)), frames)
        assert metrics["select/score"] == [0.9, 1.0, 0.95, 1.0, 1.0][i]
    # 1.0 at M_a 20 (timestep 400) beats 1.0 at 40 and 25; 0.95 at M_a 10 loses to any 1.0.
    assert sel.best_frames == 400 and metrics["select/best_timestep"] == 400
    target = _actor(-7.0)
    assert sel.restore_best(target) == 400
    assert torch.equal(target.weight, torch.full_like(target.weight, 3.0))
    assert sel.next_at == 600


def test_the_mean_over_modes_is_the_score(monkeypatch):
    _scripted(monkeypatch, [(1.0, 30.0), (0.5, math.nan), (0.9, 30.0), (0.9, 30.0)])
    sel = PolicySelection(SelectSection(every=10, modes=["deterministic", "stochastic"]), EnvSection(), "cpu")
    first = sel.consider(_actor(0.0), 10)
    second = sel.consider(_actor(1.0), 20)
    assert first["select/score"] == 0.75 and second["select/score"] == pytest.approx(0.9)
    assert first["select/stochastic/success_rate"] == 0.5 and "select/stochastic/smoothness" not in first
    assert sel.best_frames == 20


class _Straight(torch.nn.Module):
    """Flies straight on: action 0."""

    def forward(self, td):
        return td.set("action", torch.zeros(*td.batch_size, 1, dtype=td["observation"].dtype))


def test_the_validation_run_is_the_same_for_every_candidate_on_test_i_like_maps():
    from uavrl.evaluation.evaluate import run_episodes
    from uavrl.world.physics import OUTCOME

    select = SelectSection(every=1, episodes=100)
    runs = [run_episodes(_Straight(), VALIDATION_MAPS, EvaluationRequest(episodes=100, mode="deterministic",
                         jitter_radius=5.0, jitter_heading_deg=10.0, env=EnvSection(), device="cpu",
                         seed=VALIDATION_SEED)) for _ in range(2)]
    assert torch.equal(runs[0].outcome, runs[1].outcome) and torch.equal(runs[0].steps, runs[1].steps)
    success = float((runs[0].outcome == OUTCOME["success"]).float().mean())
    # Test I's start and target, random circles, half of them head-on.
    test_i = resolve_scenario("test_unfamiliar")
    assert (VALIDATION_MAPS.start.position, VALIDATION_MAPS.target.position) == (
        test_i.start.position, test_i.target.position)
    assert VALIDATION_MAPS.random_obstacles.head_on == 0.5 and not VALIDATION_MAPS.obstacles
    assert validate(_Straight(), select, EnvSection(), "cpu", "deterministic", VALIDATION_SEED)[0] == success


def test_validations_solve_their_maps_once_and_fly_as_fields_solved_afresh(monkeypatch):
    """With the geodesic attraction (the shipped SAC's) the validation maps' fields are
    solved at the first validation only, once each though its shrinking batch moves onto
    smaller envs, and the numbers are those of fields solved afresh."""
    from dataclasses import replace

    import uavrl.evaluation.evaluate as evaluate_module
    import uavrl.world.geodesic as geodesic_module
    from uavrl.learning.policies import load_policy

    actor, recipe = load_policy(ROOT / "policies" / "sac.pt")
    assert recipe.env.attraction == "geodesic"
    real, solved = geodesic_module.geodesic_field, []
    monkeypatch.setattr(geodesic_module, "geodesic_field", lambda goal, *a, **k: solved.append(goal.shape[0])
                        or real(goal, *a, **k))
    made = []  # the envs each validation flies: the first and the compacted ones
    real_make = evaluate_module.make_env
    monkeypatch.setattr(evaluate_module, "make_env", lambda *a, **k: made.append(k["batch_size"]) or real_make(*a, **k))
    select = replace(recipe.training.select, episodes=16, modes=["deterministic"])
    sel = PolicySelection(select, recipe.env, "cpu")
    first = sel.consider(actor, 10)
    assert len(made) > 1, "no compaction: the test would not see the smaller envs"
    assert sum(solved) == sel.geodesic.solved >= 16  # the 16 maps (and those a circle appeared on), each once
    once = sum(solved)
    second = sel.consider(actor, 20)
    assert sum(solved) == once and first == {**second, "select/best_timestep": first["select/best_timestep"]}
    fresh = validate(actor, select, recipe.env, "cpu", "deterministic", VALIDATION_SEED)
    assert sum(solved) == 2 * once  # the fresh run's own fields
    assert fresh[0] > 0.5 and fresh == (first["select/deterministic/success_rate"],
                                        first["select/deterministic/smoothness"], first["select/deterministic/length"])


@pytest.mark.parametrize(("key", "value", "expected"), [
    ("every", "-1", "an integer >= 0"),
    ("modes", "[]", "a non-empty list of distinct modes"),
    ("modes", "[greedy]", "one of 'deterministic', 'stochastic'"),
    ("episodes", "0", "an integer >= 1"),
])
def test_bad_select_keys_are_named(tmp_path, key, value, expected):
    with pytest.raises(RecipeError, match=rf"training\.select\.{key}.*{expected}"):
        small(tmp_path, f"training.select.{key}={value}")


def test_a_run_ends_with_the_selected_actor_and_a_resume_keeps_it(tmp_path):
    recipe = small(tmp_path, "training.select.every=100", "training.select.episodes=8",
                   "training.checkpoint_every=100")
    result = train(recipe)
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = client.get_run(result.run_id)
    scores = client.get_metric_history(result.run_id, "select/score")
    # Only in the last stage (it starts at 600 timesteps), every 100 timesteps.
    # Only in the last stage (it starts at 600 timesteps), every 100 timesteps, and its last actor.
    assert [m.step for m in scores] == [704, 808, 904]
    selected = int(run.data.tags["uavrl.selected_timestep"])
    best = client.get_metric_history(result.run_id, "select/best_timestep")[-1].value
    assert selected == best and selected in {m.step for m in scores}
    assert "time/select" in run.data.metrics
    ckpt = load_checkpoint(result.output_dir / "checkpoint.pt")
    model = load_checkpoint(result.output_dir / "model.pt")
    again = PolicySelection(recipe.training.select, recipe.env, "cpu")
    again.load_state_dict(ckpt["selection"])
    kept = again.best.actor
    assert again.best_frames == selected
    assert all(torch.equal(model["actor"][k], kept[k]) for k in kept)
    # The selection state goes through a checkpoint whole.
    assert [vars(c) for c in again.candidates] == ckpt["selection"]["candidates"]


def test_without_select_the_run_keeps_its_last_actor(tmp_path):
    recipe = small(tmp_path)
    assert not recipe.training.select.enabled
    result = train(recipe)
    run = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}").get_run(result.run_id)
    assert "uavrl.selected_timestep" not in run.data.tags and "time/select" not in run.data.metrics
    assert load_checkpoint(result.output_dir / "checkpoint.pt")["selection"] is None


def test_the_recipe_section_reads_from_yaml(tmp_path):
    path = tmp_path / "r.yaml"
    quick = Path(__file__).resolve().parent.parent / "recipes" / "quick.yaml"
    path.write_text(f"extends: {quick}\ntraining:\n  select: {{every: 3000, modes: [deterministic, stochastic]}}\n")
    r = load_recipe(path)
    assert r.training.select == SelectSection(every=3000, modes=["deterministic", "stochastic"])


def test_the_run_ends_with_an_earlier_actor_when_it_validated_best(tmp_path, monkeypatch):
    seen = []

    def scripted(actor, select, env, device, mode, seed, geodesic=None):
        seen.append({k: v.detach().clone() for k, v in actor.state_dict().items()})
        return (1.0, 20.0, 400.0) if len(seen) == 1 else (0.5, 10.0, 400.0)

    monkeypatch.setattr(selection_module, "validate", scripted)
    result = train(small(tmp_path, "training.select.every=100"))
    assert len(seen) == 3  # 704, 808 and the last actor, 904
    model = load_checkpoint(result.output_dir / "model.pt")["actor"]
    assert all(torch.equal(model[k], seen[0][k]) for k in model)
    assert not all(torch.equal(model[k], seen[-1][k]) for k in model)


def test_the_best_success_wins_and_between_equals_the_smoother(monkeypatch):
    # (success, M_a) at timesteps 1..5: 0.98 first; 0.97 turns less but succeeds less;
    # 1.0 wins; a later 1.0 that turns less wins in its turn; a less smooth 1.0 does not.
    _scripted(monkeypatch, [(0.98, 20.0), (0.97, 10.0), (1.0, 30.0), (1.0, 25.0), (1.0, 28.0)])
    sel = PolicySelection(SelectSection(every=1), EnvSection(), "cpu")
    picks = [sel.consider(_actor(float(i)), i + 1)["select/best_timestep"] for i in range(5)]
    assert picks == [1, 1, 3, 4, 4]
    assert [c.frames for c in sel.candidates] == [4]  # only what the rule can still choose is kept
    target = _actor(-1.0)
    assert sel.restore_best(target) == 4 and torch.equal(target.weight, torch.full_like(target.weight, 3.0))
    again = PolicySelection(SelectSection(every=1), EnvSection(), "cpu")
    again.load_state_dict(sel.state_dict())
    assert again.best_frames == 4


def test_a_checkpoint_of_the_single_best_form_still_loads():
    actor = _actor(2.0)
    sel = PolicySelection(SelectSection(every=10), EnvSection(), "cpu")
    sel.load_state_dict({"best_score": (0.99, -17.0), "best_frames": 50, "best_actor": actor.state_dict(),
                         "next_at": 60, "last_at": 50})
    assert sel.best_frames == 50 and sel.best_score == 0.99 and sel.best.smoothness == 17.0


def test_validation_maps_with_emergent_threats_differ_only_by_them():
    from uavrl.evaluation.evaluate import run_episodes
    from uavrl.learning.selection import validation_maps
    from uavrl.world.physics import OUTCOME

    assert validation_maps(0.0) is VALIDATION_MAPS
    maps = validation_maps(0.5)
    assert maps.random_obstacles.emergent == 0.5 and maps.max_obstacles == VALIDATION_MAPS.max_obstacles + 1
    plain = run_episodes(_Straight(), VALIDATION_MAPS, EvaluationRequest(episodes=200, mode="deterministic",
                         jitter_radius=5.0, jitter_heading_deg=10.0, env=EnvSection(), device="cpu",
                         seed=VALIDATION_SEED))
    threat = run_episodes(_Straight(), maps, EvaluationRequest(episodes=200, mode="deterministic", jitter_radius=5.0,
                          jitter_heading_deg=10.0, env=EnvSection(), device="cpu", seed=VALIDATION_SEED))
    # Flying straight on, some that reached the target before now meet the emergent threat.
    success = [float((ep.outcome == OUTCOME["success"]).float().mean()) for ep in (plain, threat)]
    assert success[1] < success[0]
    # ... and the selection's validation flies the plain ones, jittered as the studies are.
    assert validate(_Straight(), SelectSection(every=1, episodes=200), EnvSection(), "cpu",
                    "deterministic", VALIDATION_SEED)[0] == pytest.approx(success[0])
