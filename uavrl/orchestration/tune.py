"""Hyperparameter search over recipe keys with Optuna: ``uavrl tune TUNE.yaml``.

A tune file names a base training recipe and the keys to search::

    name: quick-sac
    recipe: quick.yaml                # the base training recipe (relative to this file)
    overrides: []                     # KEY=VALUE applied to every trial
    trials: 20                        # trials in all, over every worker
    seeds: [0]                        # each trial trains these seeds; its value is their mean
    space:                            # recipe key path: distribution
      algorithm.lr: {log_uniform: [1.0e-4, 3.0e-3]}
      algorithm.tau: {uniform: [0.001, 0.02]}
      algorithm.batch_size: {int: [64, 512]}
      network.actor: {choice: [[64, 64], [256, 256]]}
    start:                            # points tried first (each key of the space), then the sampler's
      - {algorithm.lr: 3.0e-4, algorithm.tau: 0.005, algorithm.batch_size: 256, network.actor: [256, 256]}
    allow_test_objective: false       # true: the objective may fly a test map (best.yaml then says so)
    objective:
      scenarios: [validation, validation_emergent]   # the validation family: never a test map
      episodes: 200                   # per scenario, each evaluation
      mode: deterministic
      jitter: {radius: 5, heading_deg: 10}
      metrics: {success_rate: 1.0, return: 0.001}   # the value: sum of weight x metric
      direction: maximize
      every: 5000                     # timesteps between evaluations reported to the pruner
    sampler: {name: tpe, seed: 0}     # tpe | random
    pruner: {name: median, startup_trials: 2, warmup_steps: 0}  # median | halving | hyperband | none
    output: best.yaml                 # the best recipe (default outputs/tune/NAME/best.yaml)
    tracking: {experiment: uavrl-tune}

Each trial is an MLflow run nested under the tune's parent run (params: the sampled
overrides; tags: the trial number), with each seed's training run nested under it.
The first seed's evaluations every ``objective.every`` timesteps go to Optuna's pruner,
which stops the trials that lag. When the tune ends, the best trial's recipe is written
out, complete (scenario files inlined), for ``uavrl train`` to take as it is.

Trials are claimed through the same work store as a study's cells
(:mod:`uavrl.orchestration.workers`): any number of workers share one tune.
"""

from __future__ import annotations

import json
import math
import os
import sys
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import optuna
import yaml
from mlflow.tracking import MlflowClient

from uavrl.config.recipes import (
    RecipeError,
    TrackingSection,
    _build,
    _read_yaml,
    load_recipe,
    recipe_to_dict,
    self_contained,
)
from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_policy
from uavrl.learning.policies import load_policy
from uavrl.learning.train import StopTraining, train
from uavrl.orchestration.study import (
    CellLost,
    JitterSection,
    check_objective,
    child_recipe,
    stop_if_lost,
    train_child,
)
from uavrl.orchestration.workers import (
    DEFAULT_HEARTBEAT,
    default_storage,
    open_queue,
    open_storage,
    work_through,
)
from uavrl.records.run_checkpoints import model_source
from uavrl.records.tracking import Tracker, check_tracking_server, default_tracking_uri, git_commit
from uavrl.records.urls import masked

__all__ = ["TuneRecipe", "load_tune", "run_tune", "TUNE_TAG", "DISTRIBUTIONS"]

TUNE_TAG = "uavrl.tune"
#: The distributions a ``space`` entry may name, with what each takes.
DISTRIBUTIONS = {
    "uniform": "[low, high] (floats)",
    "log_uniform": "[low, high] (floats > 0)",
    "int": "[low, high] (integers)",
    "choice": "a non-empty list of values",
}


@dataclass(frozen=True)
class Objective:
    scenarios: list[Any] = field(default_factory=lambda: ["validation", "validation_emergent"])
    episodes: int = 200
    mode: Literal["deterministic", "stochastic"] = "deterministic"
    jitter: JitterSection = field(default_factory=JitterSection)
    metrics: dict = field(default_factory=lambda: {"success_rate": 1.0})
    direction: Literal["maximize", "minimize"] = "maximize"
    every: int = 5000

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes: expected an integer >= 1, got {self.episodes!r}")
        if self.every < 1:
            raise ValueError(f"every: expected a number of timesteps >= 1, got {self.every!r}")
        if not self.scenarios:
            raise ValueError("scenarios: expected at least one scenario")
        if not self.metrics or not all(isinstance(k, str) and isinstance(v, (int, float)) and not isinstance(v, bool)
                                       for k, v in self.metrics.items()):
            raise ValueError(f"metrics: expected metric: weight pairs, got {self.metrics!r}")


@dataclass(frozen=True)
class SamplerSection:
    name: Literal["tpe", "random"] = "tpe"
    seed: int | None = None
    startup_trials: int = 5  # TPE's random trials before it models the space


@dataclass(frozen=True)
class PrunerSection:
    name: Literal["median", "halving", "hyperband", "none"] = "median"
    startup_trials: int = 2  # median: trials that finish before any is pruned
    warmup_steps: int = 0  # median: timesteps before a trial may be pruned


@dataclass(frozen=True)
class TuneRecipe:
    name: str = "tune"
    recipe: str = ""
    overrides: list[str] = field(default_factory=list)
    trials: int = 20
    seeds: list[int] = field(default_factory=lambda: [0])
    space: dict = field(default_factory=dict)
    start: list[dict] = field(default_factory=list)  # points tried first (known-good recipes), then the sampler's
    objective: Objective = field(default_factory=Objective)
    allow_test_objective: bool = False  # a test map in the objective: refused unless true (then marked)
    sampler: SamplerSection = field(default_factory=SamplerSection)
    pruner: PrunerSection = field(default_factory=PrunerSection)
    output: str | None = None
    output_dir: str = "outputs/tune"
    tracking: TrackingSection = field(default_factory=lambda: TrackingSection(experiment="uavrl-tune"))

    def __post_init__(self) -> None:
        if not self.recipe:
            raise ValueError("recipe: expected the base training recipe file")
        if self.trials < 1:
            raise ValueError(f"trials: expected an integer >= 1, got {self.trials!r}")
        if not self.seeds:
            raise ValueError("seeds: expected a non-empty list of integers")
        if not self.space:
            raise ValueError("space: expected at least one key: {distribution: ...}")


@dataclass(frozen=True)
class Dimension:
    """One searched recipe key."""

    key: str
    kind: str
    args: list[Any]

    def suggest(self, trial) -> Any:
        if self.kind == "uniform":
            return trial.suggest_float(self.key, self.args[0], self.args[1])
        if self.kind == "log_uniform":
            return trial.suggest_float(self.key, self.args[0], self.args[1], log=True)
        if self.kind == "int":
            return trial.suggest_int(self.key, self.args[0], self.args[1])
        # Optuna's choices are scalars; a list (network sizes) is searched as its JSON text.
        choices = [json.dumps(c) for c in self.args] if self._structured() else list(self.args)
        value = trial.suggest_categorical(self.key, choices)
        return json.loads(value) if self._structured() else value

    def contains(self, value: Any) -> bool:
        if self.kind == "choice":
            return any(json.dumps(value) == json.dumps(c) for c in self.args)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (self.kind == "int" and not isinstance(value, int)):
            return False
        return self.args[0] <= value <= self.args[1]

    def encode(self, value: Any) -> Any:
        """``value`` as Optuna stores it (a start point's)."""
        return json.dumps(value) if self.kind == "choice" and self._structured() else value

    def _structured(self) -> bool:
        return any(not isinstance(c, (str, int, float, bool, type(None))) for c in self.args)


def _dimensions(tune: TuneRecipe, path: Path) -> list[Dimension]:
    dims = []
    for key, spec in tune.space.items():
        where = f"{path}:space.{key}"
        if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
            raise RecipeError(f"{where}: expected one of " + ", ".join(f"{{{k}: {v}}}" for k, v in DISTRIBUTIONS.items())
                              + f"; got {spec!r}")
        kind, args = next(iter(spec.items()))
        if kind == "choice":
            ok = isinstance(args, list) and len(args) > 0
        else:
            num = (int,) if kind == "int" else (int, float)
            ok = (isinstance(args, list) and len(args) == 2 and all(isinstance(a, num) and not isinstance(a, bool)
                                                                  for a in args) and args[0] < args[1])
            ok = ok and (kind != "log_uniform" or args[0] > 0)
        if not ok:
            raise RecipeError(f"{where}.{kind}: expected {DISTRIBUTIONS[kind]}, low < high; got {args!r}")
        dims.append(Dimension(str(key), kind, list(args)))
    names = {d.key for d in dims}
    known = ("success_rate", "crash_rate", "range_exceeded_rate", "return", "smoothness", "smoothness_deg", "length")
    for name in tune.objective.metrics:
        if name not in known:
            raise RecipeError(f"{path}:objective.metrics.{name}: not an evaluation metric; expected one of "
                              + ", ".join(known))
    for i, point in enumerate(tune.start):
        if not isinstance(point, dict) or set(point) != names:
            raise RecipeError(f"{path}:start.{i}: expected a value for each key of the space ({', '.join(sorted(names))}), "
                              f"got {point!r}")
        for d in dims:
            if not d.contains(point[d.key]):
                raise RecipeError(f"{path}:start.{i}.{d.key}: {point[d.key]!r} is not in the space's "
                                  f"{d.kind} {d.args}")
    return dims


def _override(key: str, value: Any) -> str:
    return f"{key}={json.dumps(value)}"


def load_tune(path: str | Path, overrides: list[str] | None = None) -> tuple[TuneRecipe, list[Dimension], Path]:
    """Load and check a tune file: its keys, the base recipe, and each searched key
    (a recipe built at both ends of every range, and with every choice)."""
    path = Path(path)
    tune = _build(TuneRecipe, _read_yaml(path), "", {"": str(path)})
    dims = _dimensions(tune, path)
    check_objective(tune.objective.scenarios, tune.allow_test_objective, f"{path}:objective.scenarios")
    base = Path(tune.recipe) if Path(tune.recipe).is_absolute() else path.parent / tune.recipe
    if not base.is_file():
        raise RecipeError(f"{path}:recipe: no such recipe file {base}")
    fixed = [*tune.overrides, *(overrides or [])]
    load_recipe(base, fixed)
    for d in dims:
        for value in (d.args if d.kind == "choice" else d.args[:2]):
            try:
                load_recipe(base, [*fixed, _override(d.key, value)])
            except RecipeError as exc:
                raise RecipeError(f"{path}:space.{d.key}: {value!r} does not make a valid recipe of {base}: "
                                  f"{exc}") from None
    for i, point in enumerate(tune.start):
        try:
            load_recipe(base, [*fixed, *(_override(k, v) for k, v in point.items())])
        except RecipeError as exc:
            raise RecipeError(f"{path}:start.{i}: does not make a valid recipe of {base}: {exc}") from None
    return tune, dims, base


def run_tune(path: str | Path, overrides: list[str] | None = None, storage: str | None = None,
             heartbeat: int | None = None) -> str:
    """Run (or join, or resume) a tune as one worker; returns the parent MLflow run id."""

    path = Path(path)
    tune, dims, base = load_tune(path, overrides)
    fixed = [*tune.overrides, *(overrides or [])]
    uri = default_tracking_uri(tune.tracking.tracking_uri)
    check_tracking_server(uri)  # both stores answer before anything is created
    out_dir = Path(tune.output_dir) / tune.name
    store = open_storage(storage or default_storage(uri, out_dir), heartbeat or DEFAULT_HEARTBEAT)
    client = MlflowClient(uri)
    out_dir.mkdir(parents=True, exist_ok=True)

    def setup() -> dict[str, Any]:
        parent = Tracker(tune.tracking.experiment, run_name=tune.name, tracking_uri=uri)
        parent.set_tags({TUNE_TAG: tune.name, "kind": "tune", "git_commit": git_commit(), "recipe": str(base),
                         "uavrl.objective_on_test_maps": "1" if _on_test(tune) else "0"}, now=True)
        parent.log_params({"trials": tune.trials, "seeds": ",".join(map(str, tune.seeds)),
                           **{f"space.{d.key}": f"{d.kind} {d.args}" for d in dims}})
        parent.finish(None)
        return {"parent_run_id": parent.run_id, "tracking_uri": uri}

    start = [{d.key: d.encode(point[d.key]) for d in dims} for point in tune.start]
    space = {d.key: [d.kind, d.args] for d in dims}
    queue = open_queue(store, f"uavrl-tune:{tune.name}", start,
                       lambda: {**setup(), "space": space, "start": start},
                       tune.objective.direction, None, _pruner(tune.pruner))
    if queue.user_attrs.get("space") != space or queue.user_attrs.get("start") != start:
        raise RecipeError(f"{path}: the work store already holds tune {tune.name!r} with another space or start "
                          "points: give the tune another name, or delete it from the store")
    parent_id = queue.user_attrs["parent_run_id"]
    try:
        exp_id = client.get_run(parent_id).info.experiment_id
    except Exception:
        raise RecipeError(f"{path}: the work store's tune {tune.name!r} belongs to MLflow run {parent_id}, "
                          f"which {masked(uri)} does not have") from None
    # Each worker, and each rerun, draws from a stream of its own: two that start
    # together (or a resumed tune) do not propose the same points again.
    worker = int(os.environ.get("UAVRL_WORKER", "0"))
    queue.sampler = _sampler(tune.sampler, worker + 1009 * len(queue.get_trials(deepcopy=False)))
    parent = Tracker(tune.tracking.experiment, tracking_uri=uri, run_id=parent_id)
    T = optuna.trial.TrialState

    def new_trial() -> int | None:
        failed = [t for t in queue.get_trials(deepcopy=False, states=(T.FAIL,)) if t.user_attrs.get("uavrl.failed")]
        if len(failed) >= tune.trials:
            print(f"tune {tune.name}: as many trials failed as the tune has ({tune.trials}); no more are drawn",
                  file=sys.stderr)
            return None
        # Up to workers - 1 more than ``trials`` when workers ask at the same moment.
        if len(queue.get_trials(deepcopy=False, states=(T.COMPLETE, T.PRUNED, T.RUNNING, T.WAITING))) >= tune.trials:
            return None
        with warnings.catch_warnings():  # Optuna: heartbeats are "meant for Study.optimize"
            warnings.simplefilter("ignore", UserWarning)
            return queue.ask()._trial_id

    def finish(status: str | None) -> None:
        if status == "FINISHED":
            best = _write_best(tune, base, fixed, queue, path)
            if best is not None:
                parent.log_artifact(best, "best")
        parent.finish(status)

    work_through(queue, lambda claim: _run_trial(tune, dims, base, fixed, queue, claim, parent_id, client, exp_id, uri),
                 finish, "tune", parent_id, new_trial, on_claim=lambda: client.update_run(parent_id, status="RUNNING"))
    return parent_id


def _sampler(s: SamplerSection, stream: int):
    seed = None if s.seed is None else s.seed + stream
    if s.name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=s.startup_trials)


def _pruner(p: PrunerSection):
    if p.name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=p.startup_trials, n_warmup_steps=p.warmup_steps)
    if p.name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if p.name == "hyperband":
        return optuna.pruners.HyperbandPruner()
    return optuna.pruners.NopPruner()


def objective_value(actor, recipe, objective: Objective, seed: int) -> float:
    """The weighted sum of the objective's metrics, averaged over its scenarios."""

    total = 0.0
    for i, scenario in enumerate(objective.scenarios):
        r = evaluate_policy(actor, scenario, EvaluationRequest(episodes=objective.episodes, mode=objective.mode,
                            jitter_radius=objective.jitter.radius, jitter_heading_deg=objective.jitter.heading_deg,
                            env=recipe.env, device=recipe.training.device, seed=seed + i))
        for name, weight in objective.metrics.items():
            v = r[name]
            total += weight * (_worst(name, recipe) if math.isnan(v) else v)
    return total / len(objective.scenarios)


def _worst(metric: str, recipe) -> float:
    """A metric of successful episodes when none succeeded: its worst possible value
    (every step a full turn; the whole range flown), so no success never looks smooth
    or short."""
    w = recipe.env.world
    return {"smoothness": float(w.max_steps), "smoothness_deg": w.max_steps * w.turn_limit_deg,
            "length": w.max_steps * w.step_length}.get(metric, 0.0)


class _Pruned(StopTraining):
    """Optuna's pruner stopped the trial: its training run ends KILLED, tagged why."""


def _run_trial(tune: TuneRecipe, dims, base: Path, fixed, queue, claim, parent_id, client, exp_id, uri) -> None:
    trial = optuna.trial.Trial(queue, claim.trial_id)
    chosen = {d.key: d.suggest(trial) for d in dims}
    sampled = [_override(k, v) for k, v in chosen.items()]
    trial.set_user_attr("overrides", sampled)
    # The trial's MLflow run: a retried trial (its worker died) carries on its own.
    run_id = claim.frozen.user_attrs.get("mlflow_run_id")
    if run_id is None:
        tracker = Tracker(tune.tracking.experiment, run_name=f"trial-{trial.number}", tracking_uri=uri,
                          parent_run_id=parent_id)
        tracker.set_tags({"optuna.trial": trial.number, TUNE_TAG: tune.name}, now=True)
        tracker.log_params({k: json.dumps(v) for k, v in chosen.items()})
        trial.set_user_attr("mlflow_run_id", tracker.run_id)
    else:
        tracker = Tracker(tune.tracking.experiment, tracking_uri=uri, run_id=run_id)
        tracker.set_tags({"optuna.retried_as": trial.number}, now=True)
    tracker.skip_logged_points()
    o = tune.objective
    values = []
    lost = stop_if_lost(claim)
    data = recipe_to_dict(load_recipe(base, [*fixed, *sampled]))
    try:
        for i, seed in enumerate(tune.seeds):
            recipe = child_recipe(data, seed, replace(tune.tracking, tracking_uri=uri), f"trial-{trial.number}-seed{seed}",
                                  Path(tune.output_dir) / tune.name / "runs", f"tune {tune.name}: trial {trial.number}")
            next_eval = [o.every]

            def report(step: int, metrics: dict, algo, recipe=recipe, seed=seed, next_eval=next_eval) -> None:
                lost(step, metrics, algo)
                if step < next_eval[0]:
                    return
                next_eval[0] = (step // o.every + 1) * o.every
                value = objective_value(algo.actor, recipe, o, 10_000 + seed)
                tracker.log_metrics({"tune/objective": value}, step=step)
                tracker.flush()
                try:
                    trial.report(value, step)
                except optuna.exceptions.UpdateFinishedTrialError:  # taken over before the heartbeat noticed
                    claim.lost.set()
                    lost(step, metrics, algo)
                if trial.should_prune():
                    raise _Pruned(f"pruned by Optuna at {step} timesteps (objective {value:.4g})")

            found = client.search_runs([exp_id], filter_string=(
                f"tags.`mlflow.parentRunId` = '{tracker.run_id}' and tags.seed = '{seed}'"))
            child = train_child(recipe, found[0] if found else None, tracker.run_id, {"tune_trial": str(trial.number)},
                                client, train, progress=report if i == 0 else lost)
            actor, trained = load_policy(model_source(recipe.training.output_dir, child), uri)
            values.append(objective_value(actor, trained, o, 20_000 + seed))
    except _Pruned as exc:
        tracker.set_tags({"tune.state": "PRUNED", "tune.reason": str(exc)})
        tracker.finish("KILLED")
        claim.prune()
        print(f"tune {tune.name}: trial {trial.number} {exc}", file=sys.stderr)
        return
    except CellLost as exc:  # the other worker carries it on; its MLflow run is that worker's now
        tracker.finish(None)
        print(f"tune {tune.name}: {exc}", file=sys.stderr)
        return
    except Exception as exc:
        if claim.lost.is_set() or isinstance(exc, optuna.exceptions.UpdateFinishedTrialError):
            tracker.finish(None)  # taken over: its runs are the other worker's now
            print(f"tune {tune.name}: trial {trial.number} was taken over by another worker", file=sys.stderr)
            return
        # As Optuna's optimize does: the trial fails (a NaN loss at a large learning rate
        # is an answer about that point, not a reason to stop the tune) and is not retried.
        tracker.set_tags({"tune.state": "FAIL", "tune.reason": f"{type(exc).__name__}: {exc}"[:5000]})
        tracker.finish("FAILED")
        claim.fail()
        print(f"tune {tune.name}: trial {trial.number} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return
    except BaseException:  # interrupted: the trial goes back to the queue, its runs resume
        tracker.finish(None)
        raise
    value = sum(values) / len(values)
    tracker.log_metrics({"tune/value": value}, step=0)
    tracker.set_tags({"tune.state": "COMPLETE"})
    tracker.finish("FINISHED")
    claim.complete(value)
    print(f"tune {tune.name}: trial {trial.number} {value:.4g} ({', '.join(sampled)})", file=sys.stderr)


def _on_test(tune: TuneRecipe) -> bool:
    """The tune's objective flies a test map (allowed by ``allow_test_objective``)."""
    return check_objective(tune.objective.scenarios, True, "objective.scenarios")


def _write_best(tune: TuneRecipe, base: Path, fixed, queue, path: Path) -> Path | None:
    """The best trial's recipe as a YAML file that ``uavrl train`` takes as it is."""

    done = queue.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not done:
        return None
    best = queue.best_trial
    data = self_contained(recipe_to_dict(load_recipe(base, [*fixed, *best.user_attrs["overrides"]])))
    data["name"] = f"{tune.name}-best"
    if tune.output:
        out = Path(tune.output) if Path(tune.output).is_absolute() else path.parent / tune.output
    else:
        out = Path(tune.output_dir) / tune.name / "best.yaml"
    out.parent.mkdir(parents=True, exist_ok=True)
    header = (f"# uavrl tune {tune.name}: the best of {len(done)} finished trials, trial {best.number} "
              f"(objective {best.value:.6g})\n# base recipe {base}; searched: "
              + " ".join(best.user_attrs["overrides"]) + "\n"
              + f"# objective maps: {', '.join(map(str, tune.objective.scenarios))}"
              + (" (TUNED ON THE TEST MAPS: allow_test_objective)" if _on_test(tune) else "") + "\n")
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    tmp.write_text(header + yaml.safe_dump(data, sort_keys=False))
    tmp.replace(out)  # whole or not at all
    print(f"tune {tune.name}: best recipe written to {out}", file=sys.stderr)
    return out
