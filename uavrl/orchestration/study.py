"""The comparison study: train each (algorithm, seed) through its curriculum, evaluate it
on each test map in each mode, and log it all to MLflow as one parent run with a
nested child run per (algorithm, seed), so the MLflow UI compares them directly.

A study recipe::

    name: paper
    algorithms: {SAC: sac.yaml, PPO: ppo.yaml, TD3: td3.yaml}   # label: training recipe
    seeds: [0, 1, 2]
    overrides: []                 # KEY=VALUE applied to every training recipe
    evaluation:
      scenarios: [test_unfamiliar, test_sudden_threat]
      episodes: 10000
      modes: [deterministic, stochastic]
      jitter: {radius: 5, heading_deg: 10}   # one more row: deterministic with start jitter
      planning_trajectories: 5
      generalisation: {maps: 100, episodes: 20}   # unseen random maps, deterministic, with the jitter
    selection:                    # where the median seed is chosen (uavrl report --ship): never a test map
      scenarios: [validation, validation_emergent]
      episodes: 500
      modes: [deterministic, stochastic]
    allow_test_objective: false   # true: a test map may be in selection (the report then says so)
    yardsticks: true              # the planners beside the learners (uavrl.pilots.yardsticks)
    tracking: {experiment: uavrl-studies}

The test maps (``evaluation``) are for the final table only: every choice the study
makes (the median seed it ships) is made on ``selection``'s validation family, and a
test map there is refused unless ``allow_test_objective: true``.

Running the same study again resumes it: finished children are not rerun, a
stopped child continues from its checkpoint.
"""

from __future__ import annotations

import copy
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import optuna
from mlflow.entities import Metric, ViewType
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState
from tqdm.auto import tqdm

from uavrl.config.provenance import INPUT_CLASS_TAG, input_class
from uavrl.config.recipes import (
    RecipeError,
    TrackingSection,
    _build,
    _read_yaml,
    load_recipe,
    recipe_from_mapping,
    recipe_to_dict,
)
from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_scenarios, planning_time
from uavrl.evaluation.generalisation import (
    evaluate_generalisation,
    generalisation_maps,
    generalisation_summary,
)
from uavrl.learning.policies import load_policy
from uavrl.learning.train import StopTraining, train
from uavrl.orchestration.workers import (
    DEFAULT_HEARTBEAT,
    default_storage,
    open_queue,
    open_storage,
    trial_cell,
    work_through,
)
from uavrl.pilots.yardsticks import planner_env, yardsticks_for
from uavrl.records.run_checkpoints import CHECKPOINT_ARTIFACT, CHECKPOINT_TAG, model_source
from uavrl.records.tracking import (
    Tracker,
    check_tracking_server,
    default_tracking_uri,
    git_commit,
    read_spool,
)
from uavrl.records.urls import masked
from uavrl.reporting.report import download_json, find_study
from uavrl.world.scenarios import ScenarioError, is_test_scenario, resolve_scenario

__all__ = ["StudyRecipe", "load_study", "run_study", "reevaluate_cells", "check_objective", "STUDY_TAG"]

STUDY_TAG = "uavrl.study"


@dataclass(frozen=True)
class JitterSection:
    radius: float = 5.0
    heading_deg: float = 10.0


@dataclass(frozen=True)
class GeneralisationSection:
    """The generalisation set (:mod:`uavrl.evaluation.generalisation`): ``maps`` unseen maps, ``episodes`` each."""

    maps: int = 100
    episodes: int = 20

    def __post_init__(self) -> None:
        if self.maps < 1:
            raise ValueError(f"maps: expected an integer >= 1, got {self.maps!r}")
        if self.episodes < 1:
            raise ValueError(f"episodes: expected an integer >= 1, got {self.episodes!r}")


@dataclass(frozen=True)
class StudyEvaluation:
    scenarios: list[Any] = field(default_factory=lambda: ["test_unfamiliar", "test_sudden_threat"])
    episodes: int = 10_000
    modes: list[Literal["deterministic", "stochastic"]] = field(default_factory=lambda: ["deterministic", "stochastic"])
    jitter: JitterSection | None = field(default_factory=JitterSection)
    planning_trajectories: int = 5
    compile_planner: bool = True
    routes: int = 1
    generalisation: GeneralisationSection | None = None

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes: expected an integer >= 1, got {self.episodes!r}")


@dataclass(frozen=True)
class SelectionSection:
    """The maps the median seed is chosen on: the validation family by default
    (:data:`uavrl.world.scenarios.VALIDATION_SCENARIOS`), deterministic and sampled, with the
    study's start jitter; ``episodes`` per map and mode."""

    scenarios: list[Any] = field(default_factory=lambda: ["validation", "validation_emergent"])
    episodes: int = 500
    modes: list[Literal["deterministic", "stochastic"]] = field(default_factory=lambda: ["deterministic", "stochastic"])

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes: expected an integer >= 1, got {self.episodes!r}")
        if not self.scenarios:
            raise ValueError("scenarios: expected at least one scenario")


#: The seed of a study's validation episodes (apart from training's selection, the test
#: maps' and the generalisation set's).
SELECTION_SEED = 9_000_000


@dataclass(frozen=True)
class StudyRecipe:
    name: str = "study"
    algorithms: dict = field(default_factory=dict)
    seeds: list[int] = field(default_factory=lambda: [0])
    overrides: list[str] = field(default_factory=list)
    evaluation: StudyEvaluation = field(default_factory=StudyEvaluation)
    selection: SelectionSection = field(default_factory=SelectionSection)
    allow_test_objective: bool = False
    yardsticks: bool = True
    output_dir: str = "outputs/studies"
    tracking: TrackingSection = field(default_factory=lambda: TrackingSection(experiment="uavrl-studies"))

    def __post_init__(self) -> None:
        if not self.algorithms:
            raise ValueError("algorithms: expected a mapping of label: training recipe file, got nothing")
        if not self.seeds:
            raise ValueError("seeds: expected a non-empty list of integers")


def load_study(path: str | Path, overrides: list[str] | None = None) -> tuple[StudyRecipe, dict[str, Any]]:
    """Load a study recipe; its training recipes are loaded (and so validated) too."""
    path = Path(path)
    data = _read_yaml(path)
    src = {"": str(path)}
    study = _build(StudyRecipe, data, "", src)
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in study.algorithms.items()):
        raise RecipeError(f"{path}:algorithms: expected label: recipe-file pairs, got {study.algorithms!r}")
    check_objective(study.selection.scenarios, study.allow_test_objective, f"{path}:selection.scenarios")
    recipes = {}
    for label, file in study.algorithms.items():
        rp = Path(file) if Path(file).is_absolute() else path.parent / file
        if not rp.is_file():
            raise RecipeError(f"{path}:algorithms.{label}: no such recipe file {rp}")
        recipes[label] = load_recipe(rp, [*study.overrides, *(overrides or [])])
    return study, recipes


def check_objective(scenarios: list[Any], allow_test: bool, where: str) -> bool:
    """Refuse a test map among the scenarios a choice is made on (a study's selection, a
    tune's objective) unless ``allow_test``; True where one is there (and allowed)."""

    on_test = False
    for i, sc in enumerate(scenarios):
        try:
            resolved = resolve_scenario(sc, f"{where}[{i}]")
        except ScenarioError as exc:
            raise RecipeError(str(exc)) from None
        if is_test_scenario(resolved):
            if not allow_test:
                raise RecipeError(f"{where}[{i}]: {resolved.name} is a test map; the test maps are for the final "
                                  "table only: expected validation maps (validation, validation_emergent, or maps of "
                                  "your own), or allow_test_objective: true to choose on the test maps and have "
                                  "the report say so")
            on_test = True
    return on_test


def _flat_metrics(prefix: str, row: dict[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in row.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and not (isinstance(v, float) and math.isnan(v)):
            out[f"{prefix}/{k}"] = float(v)
    return out


def mode_rows(study: StudyRecipe) -> list[tuple[str, str, float, float]]:
    """(row label, policy mode, jitter radius, jitter heading): each mode from the fixed
    start (the paper's setup), then, with a jitter section, each mode again with the
    start jittered: ``jitter`` (deterministic) and ``stochastic-jitter``."""
    rows = [(m, m, 0.0, 0.0) for m in study.evaluation.modes]
    j = study.evaluation.jitter
    if j is not None:
        rows += [("jitter" if m == "deterministic" else f"{m}-jitter", m, j.radius, j.heading_deg)
                 for m in study.evaluation.modes]
    return rows


YARDSTICKS = "__yardsticks__"  # the cell that evaluates the APF planner on the study's maps


def study_cells(study: StudyRecipe) -> list[dict[str, Any]]:
    """The study's work, in order: seed by seed, each algorithm, then the yardsticks (a
    study stopped part way holds the same seeds of every algorithm)."""
    cells: list[dict[str, Any]] = [{"label": label, "seed": seed} for seed in study.seeds for label in study.algorithms]
    return cells + ([{"label": YARDSTICKS, "seed": -1}] if study.yardsticks else [])


def run_study(path: str | Path, overrides: list[str] | None = None, storage: str | None = None,
              heartbeat: int | None = None) -> str:
    """Run (or resume) a study as one worker; returns the parent MLflow run id.

    Its cells are claimed through the work store ``storage`` (:mod:`uavrl.orchestration.workers`;
    default an SQLite ``optuna.db`` beside an SQLite ``mlflow.db``, else in the
    study's output folder), so any number of workers, on this machine or others
    with the same ``storage`` and tracking server, share the study: each cell is
    trained by one of them, and a dead worker's cell is resumed by another from its
    checkpoint. A worker returns when no cell is left, or held by another worker.
    """

    git_commit()  # this worker's code, read now: its cells are tagged with it, however long it runs
    study, recipes = load_study(path, overrides)
    uri = default_tracking_uri(study.tracking.tracking_uri)
    check_tracking_server(uri)  # both stores answer before anything is created
    out_dir = Path(study.output_dir) / study.name
    store = open_storage(storage or default_storage(uri, out_dir), heartbeat or DEFAULT_HEARTBEAT)
    client = MlflowClient(uri)
    out_dir.mkdir(parents=True, exist_ok=True)
    spool = out_dir / "tracking-pending.json"
    cells = study_cells(study)
    queue = open_queue(store, f"uavrl-study:{study.name}", cells, lambda: {
        "parent_run_id": _open_parent(study, uri, out_dir, spool), "tracking_uri": uri, "cells": cells})
    if queue.user_attrs["cells"] != cells:
        raise RecipeError(f"{path}: the work store already holds study {study.name!r} with other cells "
                          f"({_describe(queue.user_attrs['cells'])}; this recipe has {_describe(cells)}): "
                          "give the study another name, or delete it from the store")
    parent_id = queue.user_attrs["parent_run_id"]
    try:
        client.get_run(parent_id)
    except Exception:
        raise RecipeError(f"{path}: the work store's study {study.name!r} belongs to MLflow run {parent_id}, "
                          f"which {masked(uri)} does not have") from None
    parent = Tracker(study.tracking.experiment, tracking_uri=uri, run_id=parent_id, spool_path=spool)
    parent.skip_logged_points()  # each (metric, step) once, whoever logs it
    parent.set_tags(selection_tags(study))
    held = read_spool(spool)
    if held:  # what an outage held back last time
        parent.replay(held["ops"])
    exp_id = client.get_run(parent_id).info.experiment_id

    def work(claim) -> None:
        label, seed = claim.cell["label"], int(claim.cell["seed"])
        if label == YARDSTICKS:
            _yardsticks(study, parent, recipes, evaluate_scenarios)
            parent.set_tags({VERSION_TAG: EVALUATION_VERSION})
            claim.complete(0.0)
            return
        try:
            run_id, value = _run_child(study, label, recipes[label], seed, parent_id, client, exp_id, uri, train,
                                       evaluate_scenarios, stop_if_lost(claim))
        except CellLost as exc:  # the worker that took it over carries it on
            print(f"study {study.name}: {label} seed {seed}: {exc}", file=sys.stderr)
            return
        claim.set_user_attr("mlflow_run_id", run_id)
        if claim.lost.is_set():  # taken over while it was evaluated: the other worker's result stands
            print(f"study {study.name}: {label} seed {seed}: taken over by another worker", file=sys.stderr)
            return
        claim.complete(value)

    def finish(status: str | None) -> None:
        if status == "FINISHED" and not _all_complete(queue):
            status = "FAILED"
        if not parent.finish(status):
            print(f"study {study.name}: {masked(uri)} did not answer; the parent run's last points wait in {spool} "
                  "for the next run of the study", file=sys.stderr)

    work_through(queue, work, finish, "study", parent_id,
                 on_claim=lambda: client.update_run(parent_id, status="RUNNING"))
    return parent_id


def _study_queue(path: str | Path, labels: list[str], overrides: list[str] | None, storage: str | None,
                 flag: str):
    """``(study, tracking uri, work-store queue)`` for ``--redo``/``--restore`` of ``labels``:
    the labels checked against the study's, the tracking server reached, the queue opened."""


    study, _ = load_study(path, overrides)
    unknown = sorted(set(labels) - set(study.algorithms))
    if unknown:
        raise RecipeError(f"{path}: {flag}: expected labels of the study's `algorithms` "
                          f"({', '.join(study.algorithms)}), got {', '.join(map(repr, unknown))}")
    uri = default_tracking_uri(study.tracking.tracking_uri)
    check_tracking_server(uri)
    store = open_storage(storage or default_storage(uri, Path(study.output_dir) / study.name))
    try:
        return study, uri, optuna.load_study(study_name=f"uavrl-study:{study.name}", storage=store)
    except KeyError:
        raise RecipeError(f"{path}: {flag}: the work store has no study {study.name!r} yet: "
                          "there is nothing to undo or redo") from None


def redo_cells(path: str | Path, labels: list[str], overrides: list[str] | None = None,
               storage: str | None = None) -> list[str]:
    """Queue the cells of ``labels`` again (every seed), so that the next run of the
    study trains and evaluates them anew: after a fix to that algorithm's recipe.

    Their child runs are deleted in MLflow (soft: MLflow keeps them, tagged
    ``uavrl.redone``, under the run list's "Deleted" state), so the report reads
    only the new ones; each cell gets a new queued trial in the work store. Returns
    the deleted run ids. Refuses, changing nothing, while a worker holds any cell of
    the study (its process loaded the recipes at its start and would train the cells
    queued again with those).
    """


    study, uri, queue = _study_queue(path, labels, overrides, storage, "--redo")

    def cell_of(t) -> tuple[str, int]:
        c = trial_cell(t)
        return c.get("label"), int(c.get("seed", -1))

    open_ = queue.get_trials(deepcopy=False, states=(TrialState.RUNNING, TrialState.WAITING))
    if any(t.state == TrialState.RUNNING and cell_of(t)[0] in labels for t in open_):
        raise RecipeError(f"{path}: --redo: a worker is training a cell of {', '.join(labels)} now: stop the "
                          "study's workers first")
    # A live worker of any cell read the recipes when its process started: it would train
    # the cells queued again here on the recipe as it was, not as it is now.
    busy = sorted({cell_of(t) for t in open_ if t.state == TrialState.RUNNING})
    if busy:
        raise RecipeError(f"{path}: --redo: a worker is training {', '.join(f'{a} seed {s}' for a, s in busy)} now; "
                          "its process holds the recipes as they were when it started and would train the cells "
                          "queued again on those: stop the study's workers first")
    waiting = {cell_of(t) for t in open_ if t.state == TrialState.WAITING}
    client = MlflowClient(uri)
    parent_id = queue.user_attrs["parent_run_id"]
    exp_id = client.get_run(parent_id).info.experiment_id
    kids = [k for label in labels for k in client.search_runs(  # (MLflow's filters have no IN for tags)
        [exp_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}' and tags.study_label = '{label}'")]
    for kid in kids:
        _set_aside(client, kid.info.run_id)
    for cell in study_cells(study):
        if cell["label"] in labels and (cell["label"], cell["seed"]) not in waiting:
            queue.enqueue_trial(cell)
    return [k.info.run_id for k in kids]


def _set_aside(client, run_id: str) -> None:
    """Delete a child run (soft) as a redo or restore does: tagged ``uavrl.redone``, and
    when (``uavrl.redone_at``, ns), so a restore brings back the one set aside last."""
    client.set_tag(run_id, "uavrl.redone", "1")
    client.set_tag(run_id, "uavrl.redone_at", str(time.time_ns()))
    client.delete_run(run_id)


def _set_aside_when(run) -> tuple[int, int]:
    """When a run was set aside; runs set aside before the tag existed rank by their end."""
    return int(run.data.tags.get("uavrl.redone_at", 0)), run.info.end_time or 0


def restore_cells(path: str | Path, labels: list[str], overrides: list[str] | None = None,
                  storage: str | None = None) -> list[tuple[str, str | None]]:
    """Undo the last ``--redo`` of ``labels`` (after a change to the recipe that lost):
    each seed's child run that the redo deleted comes back, and the one trained since,
    if any, is deleted in its place (soft, tagged ``uavrl.redone``, as a redo does), so
    the report reads the earlier runs again. A redo stopped partway (its workers
    stopped once its first seeds said enough) is undone too: its cells still queued
    are dropped from the work store (failed, not trained), and the seeds it never
    started get their earlier runs back. Put the recipe file back as it was first.
    Returns ``(restored, deleted or None)`` run-id pairs. Refuses, changing nothing,
    while a worker trains a cell of ``labels``, or when a seed has no earlier run.
    """


    study, uri, queue = _study_queue(path, labels, overrides, storage, "--restore")
    open_ = queue.get_trials(deepcopy=False, states=(TrialState.RUNNING, TrialState.WAITING))
    if any(t.state == TrialState.RUNNING and trial_cell(t).get("label") in labels for t in open_):
        raise RecipeError(f"{path}: --restore: a worker is training a cell of {', '.join(labels)} now: "
                          "stop the study's workers first (or let the redo finish)")
    client = MlflowClient(uri)
    parent_id = queue.user_attrs["parent_run_id"]
    exp_id = client.get_run(parent_id).info.experiment_id
    pairs: list[tuple[str, str | None]] = []
    for label in labels:
        where = f"tags.`mlflow.parentRunId` = '{parent_id}' and tags.study_label = '{label}'"
        current = client.search_runs([exp_id], filter_string=where)
        earlier = client.search_runs([exp_id], filter_string=f"{where} and tags.`uavrl.redone` = '1'",
                                     run_view_type=ViewType.DELETED_ONLY)
        for seed in sorted({int(c["seed"]) for c in study_cells(study) if c["label"] == label}):
            before = [r for r in earlier if r.data.tags.get("seed") == str(seed)]
            if not before:
                raise RecipeError(f"{path}: --restore: {label} seed {seed} has no earlier run to bring back")
            restored = max(before, key=_set_aside_when).info.run_id
            since = [r.info.run_id for r in current if r.data.tags.get("seed") == str(seed)]
            pairs += [(restored, d) for d in since] or [(restored, None)]
    for restored, deleted in pairs:
        if deleted is not None:
            _set_aside(client, deleted)
        client.restore_run(restored)
        client.delete_tag(restored, "uavrl.redone")
    for t in open_:  # the redo's cells still queued: dropped, their earlier runs stand
        if t.state == TrialState.WAITING and trial_cell(t).get("label") in labels:
            queue._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
    return pairs


#: ``uavrl study --reevaluate`` label of the planners' cell.
REEVALUATE_YARDSTICKS = "yardsticks"
#: What a cell's evaluation holds, tagged on it (``uavrl.evaluation_version``): 2 scores
#: ``M_r`` with the paper's reward, keeps each row's seed and input class and flies the
#: selection family; the planners' cell (tag on the parent) flies every planner on
#: every seed's episodes. ``--reevaluate`` skips what already has this version, so a
#: re-evaluation stopped part way carries on where it stopped.
EVALUATION_VERSION = "2"
VERSION_TAG = "uavrl.evaluation_version"


def reevaluate_cells(path: str | Path, labels: list[str], overrides: list[str] | None = None,
                     tracking_uri: str | None = None) -> list[str]:
    """Evaluate the finished cells of ``labels`` again on the code of now, trained
    policies unchanged: after a change to the evaluation (its metrics, the selection
    family, the planners). ``"yardsticks"`` flies the planners again. Each cell's
    artifacts are written anew and its metrics get a new point (the history keeps the
    old ones); the run is tagged ``uavrl.reevaluated`` with the commit. Returns the runs
    evaluated again (the parent's for the planners)."""

    study, recipes = load_study(path, overrides)
    unknown = sorted(set(labels) - set(study.algorithms) - {REEVALUATE_YARDSTICKS})
    if unknown:
        raise RecipeError(f"{path}: --reevaluate: expected labels of the study's `algorithms` "
                          f"({', '.join(study.algorithms)}) or {REEVALUATE_YARDSTICKS}, got {', '.join(map(repr, unknown))}")
    uri = default_tracking_uri(tracking_uri or study.tracking.tracking_uri)
    check_tracking_server(uri)
    client = MlflowClient(uri)
    try:
        parent = find_study(study.name, client, study.tracking.experiment)
    except LookupError as exc:
        raise RecipeError(f"{path}: --reevaluate: {exc}") from None
    commit, done = git_commit(), []
    kids = [k for k in client.search_runs([parent.info.experiment_id],
                                          f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'", max_results=10_000)
            if k.data.tags.get("uavrl.evaluated") == "1" and k.data.tags.get("study_label") in labels
            and k.data.tags.get(VERSION_TAG) != EVALUATION_VERSION]
    for kid in tqdm(sorted(kids, key=lambda k: k.info.run_name or ""), desc=f"study {study.name}: evaluate again",
                    unit="cell"):
        kid = client.get_run(kid.info.run_id)  # another process may have evaluated it since
        if kid.data.tags.get(VERSION_TAG) == EVALUATION_VERSION:
            continue
        step = int(kid.data.tags.get("uavrl.evaluations", "1"))
        evaluate_child(study, kid.data.tags["study_label"], int(kid.data.tags.get("seed", 0)), kid.info.run_id, uri,
                       kid.info.run_id, evaluate_scenarios, step=step,
                       timed=download_json(client, kid.info.run_id, "evaluation.json"))
        client.set_tag(kid.info.run_id, "uavrl.evaluations", str(step + 1))
        client.set_tag(kid.info.run_id, "uavrl.reevaluated", commit)
        done.append(kid.info.run_id)
    # Asked for by name, the planners fly even where the study recipe had none (`yardsticks: false`).
    if REEVALUATE_YARDSTICKS in labels and parent.data.tags.get(VERSION_TAG) != EVALUATION_VERSION:
        tracker = Tracker(study.tracking.experiment, tracking_uri=uri, run_id=parent.info.run_id)
        _yardsticks(study, tracker, recipes, evaluate_scenarios)
        tracker.set_tags({"uavrl.yardsticks_evaluated": commit, VERSION_TAG: EVALUATION_VERSION})
        tracker.finish("FINISHED")
        done.append(parent.info.run_id)
    for k, v in selection_tags(study).items():
        client.set_tag(parent.info.run_id, k, v)
    return done


def selection_tags(study: StudyRecipe) -> dict[str, str]:
    """The parent run's record of where the study's choices are made (the report reads it)."""

    names = [resolve_scenario(s).name for s in study.selection.scenarios]
    on_test = any(is_test_scenario(resolve_scenario(s)) for s in study.selection.scenarios)
    return {"uavrl.selection": ", ".join(names), "uavrl.selection_on_test_maps": "1" if on_test else "0"}


class CellLost(StopTraining):
    """Another worker took this worker's cell (or trial) over: its heartbeats came late."""


def stop_if_lost(claim):
    """A progress hook that stops training once another worker has taken the cell over
    (a stall, an outage of the store)."""
    def hook(step: int, metrics: dict, algo) -> None:  # noqa: ARG001
        if claim.lost.is_set():
            raise CellLost(f"work store trial {claim.number} was taken over by another worker")

    return hook


def child_recipe(data: dict[str, Any], seed: int, tracking, run_name: str, output_dir: Path, source: str):
    """A study's or tune's training recipe for one seed (``data``: a recipe's mapping):
    tracked to the parent's store, trained into ``output_dir``, not evaluated by
    ``train`` (its caller evaluates)."""

    data = copy.deepcopy(data)
    data["training"]["seed"] = seed
    data["training"]["output_dir"] = str(output_dir)
    data["tracking"].update(experiment=tracking.experiment, tracking_uri=tracking.tracking_uri, run_name=run_name)
    data["evaluation"]["scenarios"] = []
    return recipe_from_mapping(data, source)


def _describe(cells: list[dict[str, Any]]) -> str:
    return ", ".join(f"{c['label']}/{c['seed']}" for c in cells if c["label"] != YARDSTICKS) or "none"


def _all_complete(queue) -> bool:
    """Every cell has a COMPLETE trial (a retried cell also has failed ones)."""

    done = {(t.system_attrs.get("fixed_params", {}).get("label"), t.system_attrs.get("fixed_params", {}).get("seed"))
            for t in queue.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))}
    return all((c["label"], c["seed"]) in done for c in queue.user_attrs["cells"])


def _open_parent(study: StudyRecipe, uri: str, out_dir: Path, spool: Path) -> str:
    """The study's MLflow parent run, created by the worker that creates the study's
    work store; a study begun before the store existed keeps its parent (study.json)."""

    state_file = out_dir / "study.json"
    if state_file.is_file():
        saved = json.loads(state_file.read_text())
        if saved.get("tracking_uri") == uri:
            return saved["parent_run_id"]
    parent = Tracker(study.tracking.experiment, run_name=study.name, tracking_uri=uri, spool_path=spool)
    parent.set_tags({STUDY_TAG: study.name, "git_commit": git_commit(), "kind": "study"}, now=True)
    parent.log_params({"algorithms": ",".join(study.algorithms), "seeds": ",".join(map(str, study.seeds)),
                       "episodes": study.evaluation.episodes, "scenarios": ",".join(map(str, study.evaluation.scenarios)),
                       "modes": ",".join(r[0] for r in mode_rows(study))})
    parent.finish(None)
    state_file.write_text(json.dumps({"parent_run_id": parent.run_id, "tracking_uri": uri}))
    return parent.run_id


def _run_child(study, label, recipe, seed, parent_id, client, exp_id, uri, train, evaluate_scenarios,
               progress=None) -> tuple[str, float]:
    found = client.search_runs(
        [exp_id],
        filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}' and tags.study_label = '{label}' and tags.seed = '{seed}'",
    )
    done = [r for r in found if r.info.status == "FINISHED" and r.data.tags.get("uavrl.evaluated") == "1"]
    if done:
        print(f"study {study.name}: {label} seed {seed} already done ({done[0].info.run_id}); skipped", file=sys.stderr)
        return done[0].info.run_id, _cell_value(done[0].data.metrics)

    child = child_recipe(recipe_to_dict(recipe), seed, replace(study.tracking, tracking_uri=uri), f"{label}-seed{seed}",
                         Path(study.output_dir) / study.name / "runs", f"study {study.name}:{label}")
    run_id = train_child(child, found[0] if found else None, parent_id, {"study_label": label}, client, train,
                         progress)
    return run_id, evaluate_child(study, label, seed, run_id, uri, model_source(child.training.output_dir, run_id),
                                  evaluate_scenarios)


def evaluate_child(study: StudyRecipe, label: str, seed: int, run_id: str, uri: str, source: Any,
                   evaluate_scenarios, step: int = 0, timed: list[dict[str, Any]] | None = None) -> float:
    """Evaluate a trained child (``source``: its model file or run id) and log it to its
    run: every row on the test maps (``evaluation.json``), the selection family
    (``validation.json``, where the median seed is chosen) and the generalisation set;
    tagged ``uavrl.evaluated``. ``step``: the metrics' step (0 at the first evaluation; a
    re-evaluation logs a new point, so the history keeps the old one). Returns the
    cell's value in the work store. ``timed``: the rows of an earlier evaluation whose
    ``M_t`` is kept (timed alone; :func:`retime_planning` times it again) instead of
    timing it now."""
    actor, trained = load_policy(source, uri)
    ev = study.evaluation
    # The child's evaluation goes through a Tracker too: queued, and each (metric, step)
    # once even when a rerun evaluates a child again (interrupted mid-evaluation).
    tracker = Tracker(study.tracking.experiment, tracking_uri=uri, run_id=run_id)
    tracker.skip_logged_points()
    rows, logged = [], {}
    for row_label, mode, jr, jh in mode_rows(study):
        for r in evaluate_scenarios(actor, ev.scenarios, EvaluationRequest(episodes=ev.episodes, mode=mode,
                                    jitter_radius=jr, jitter_heading_deg=jh, env=trained.env, device="cpu",
                                    seed=seed * 101), planning_trajectories=0 if timed else ev.planning_trajectories,
                                    record_routes=ev.routes, label=label, compile_planner=ev.compile_planner):
            r["row"] = row_label
            if timed:
                old = next(o for o in timed if o["scenario"] == r["scenario"] and o.get("row") == row_label)
                r.update({k: old[k] for k in PLANNING_KEYS if k in old})
            rows.append(r)
            logged.update(_flat_metrics(f"eval/{r['scenario']}/{row_label}", r))
            tracker.log_metrics(_flat_metrics(f"eval/{r['scenario']}/{row_label}", r), step=step)
    validation = _validation_rows(study, lambda _s: actor, trained.env, label, seed, evaluate_scenarios)
    for r in validation:
        tracker.log_metrics(_flat_metrics(f"select/{r['scenario']}/{r['row']}", r), step=step)
    if ev.generalisation is not None:
        gen = _generalisation(study, actor, trained.env, seed * 101)
        tracker.log_metrics(_flat_metrics("gen", generalisation_summary(gen)), step=step)
        tracker.log_dict(gen, "generalisation.json")
    tracker.flush()
    tracker.log_dict(rows, "evaluation.json")
    tracker.log_dict(validation, "validation.json")
    tracker.set_tags({"uavrl.evaluated": "1", INPUT_CLASS_TAG: input_class(trained.env), VERSION_TAG: EVALUATION_VERSION})
    if not tracker.finish("FINISHED"):
        print(f"study {study.name}: the evaluation of {label} seed {seed} did not reach {masked(uri)}; "
              "the next run of the study evaluates it again", file=sys.stderr)
    return _cell_value(logged)


def _validation_rows(study: StudyRecipe, policy_for, env_section, label: str, seed: int, evaluate_scenarios,
                     input_class: str | None = None, modes: list[str] | None = None) -> list[dict[str, Any]]:
    """A policy on the study's selection family, in each mode (``modes``: the selection's
    by default) with the study's start jitter; ``policy_for(scenario)`` gives the policy
    for each map (a planner is built for its map's size)."""

    sel, j = study.selection, study.evaluation.jitter
    jr, jh = (j.radius, j.heading_deg) if j is not None else (0.0, 0.0)
    rows = []
    for mode in modes or sel.modes:
        for i, sc in enumerate(sel.scenarios):
            s = resolve_scenario(sc)
            for r in evaluate_scenarios(policy_for(s), [s], EvaluationRequest(episodes=sel.episodes, mode=mode,
                                        jitter_radius=jr, jitter_heading_deg=jh, env=env_section, device="cpu",
                                        seed=SELECTION_SEED + 1000 * seed + i), planning_trajectories=0,
                                        record_routes=0, label=label, input_class=input_class):
                r["row"] = mode
                rows.append(r)
    return rows


def _cell_value(metrics: dict[str, float]) -> float:
    """A finished cell's value in the work store: its mean deterministic success."""
    vals = [v for k, v in metrics.items() if k.startswith("eval/") and k.endswith("/deterministic/success_rate")]
    return sum(vals) / len(vals) if vals else 0.0


def train_child(recipe, found, parent_id: str, tags: dict[str, str], client, train, progress=None) -> str:
    """Train ``recipe`` as a child run of ``parent_id``, or carry on ``found`` (that
    child, from an earlier worker): from its checkpoint, on this disk or among its
    artifacts (another machine's); from the start in the same run if it has none.
    Returns the child's run id (a FINISHED ``found`` is returned as it is)."""

    if found is None:
        return train(recipe, parent_run_id=parent_id, tags=tags, progress=progress).run_id
    run_id = found.info.run_id
    if found.info.status == "FINISHED":
        return run_id
    ckpt = found.data.tags.get(CHECKPOINT_TAG)
    if (ckpt and Path(ckpt).is_file()) or any(
            a.path == CHECKPOINT_ARTIFACT for a in client.list_artifacts(run_id, CHECKPOINT_ARTIFACT.split("/")[0])):
        train(recipe, resume=run_id, progress=progress)
    else:  # killed before its first checkpoint: train it again in the same run
        print(f"{found.data.tags.get('mlflow.runName', run_id)} ({run_id}) has no checkpoint; "
              "training it again from the start in the same run", file=sys.stderr)
        train(recipe, parent_run_id=parent_id, tags=tags, run_id=run_id, progress=progress)
    return run_id


def _generalisation(study: StudyRecipe, policy, env_section, seed: int) -> list[dict[str, Any]]:
    """The policy on the generalisation set: deterministic, with the study's start jitter."""

    g, j = study.evaluation.generalisation, study.evaluation.jitter
    jr, jh = (j.radius, j.heading_deg) if j is not None else (0.0, 0.0)
    return evaluate_generalisation(policy, generalisation_maps(g.maps), EvaluationRequest(
        episodes=g.episodes, mode="deterministic", jitter_radius=jr, jitter_heading_deg=jh, env=env_section, seed=seed))


def _yardsticks(study: StudyRecipe, parent, recipes, evaluate_scenarios) -> None:
    """The planners (:func:`uavrl.pilots.yardsticks.yardsticks_for` the study's recipes) on the
    learners' own episodes: for each seed, the starts, maps and N of that seed's
    evaluation, in every deterministic row; on the selection family and the
    generalisation set likewise. Artifacts of the parent run: ``yardsticks.json``,
    ``yardstick_validation.json`` and ``yardstick_generalisation.json`` (label: one list
    of map rows per seed)."""


    envs = [r.env for r in recipes.values()]
    world = envs[0].world
    env = planner_env(world)
    ev = study.evaluation
    det_rows = [r for r in mode_rows(study) if r[1] == "deterministic"]
    rows, validation, gen = [], [], {}
    sticks = yardsticks_for(envs)
    bar = tqdm(total=len(sticks) * len(study.seeds), desc=f"study {study.name}: planners", unit="seed")
    for y in sticks:
        for seed in study.seeds:
            for i, sc in enumerate(ev.scenarios):
                s = resolve_scenario(sc)
                for row_label, _, jr, jh in det_rows:
                    for r in evaluate_scenarios(y.build(s.size, world), [s], EvaluationRequest(episodes=ev.episodes,
                                                mode="deterministic", jitter_radius=jr, jitter_heading_deg=jh, env=env,
                                                device="cpu", seed=seed * 101 + i), planning_trajectories=0,
                                                record_routes=ev.routes if seed == study.seeds[0] else 0, label=y.label,
                                                input_class=y.input_class):
                        r.update(row=row_label, kind=y.kind, study_seed=seed)
                        rows.append(r)
                        parent.log_metrics(_flat_metrics(f"yardstick/{y.key}/{r['scenario']}/{row_label}", r),
                                           step=seed)
            validation += [dict(r, kind=y.kind, study_seed=seed) for r in _validation_rows(
                study, lambda s, y=y: y.build(s.size, world), env, y.label, seed, evaluate_scenarios, y.input_class,
                modes=["deterministic"])]
            if ev.generalisation is not None:
                size = generalisation_maps(ev.generalisation.maps)[0].size
                g = _generalisation(study, y.build(size, world), env, seed * 101)
                gen.setdefault(y.label, []).append(g)
                parent.log_metrics(_flat_metrics(f"yardstick/{y.key}/gen", generalisation_summary(g)), step=seed)
            bar.update()
    bar.close()
    parent.log_dict(rows, "yardsticks.json")
    parent.log_dict(validation, "yardstick_validation.json")
    if gen:
        parent.log_dict(gen, "yardstick_generalisation.json")
    parent.flush()


PLANNING_KEYS = ("planning_seconds", "planning_field_seconds", "planning_seconds_per_step", "planning_trajectories",
                 "planning_successes", "planning_compile_seconds", "planning_compiled")


def retime_planning(path: str | Path, tracking_uri: str | None = None, labels: list[str] | None = None,
                    dry_run: bool = False, rows: list[str] | None = None) -> list[dict[str, Any]]:
    """Time ``M_t`` again for a study's finished cells, on the code of now, and write it back.

    ``M_t`` is measured when a cell is evaluated, on the code of that moment; after the
    planning step changes, cells of one study carry times of different code. This times
    each finished cell again with :func:`uavrl.evaluation.evaluate.planning_time` (the study's
    trajectories, compilation, seeds and each row's start jitter, as the evaluation did)
    and writes the result into the cell's run: the ``eval/<map>/<row>/planning_*``
    metrics (a new point, so the history keeps the old one) and the rows of its
    ``evaluation.json``, which ``uavrl report`` reads; nothing else in a row changes.
    The cell is tagged ``uavrl.planning_retimed`` with the commit that timed it.
    ``rows``: only these rows (e.g. ``["deterministic"]``, the fixed start that the
    report's cost table reads); the others keep their times.
    Returns one dict per (cell, map, row): ``run_id``, ``cell`` (the run's name),
    ``scenario``, ``row``, ``old`` and ``new`` (M_t in seconds, NaN when no timed
    trajectory succeeded) and ``compiled``.
    """


    study, _ = load_study(path)
    ev = study.evaluation
    if ev.planning_trajectories <= 0:  # the study times no planning: nothing to time again
        return []
    timed_rows = [r for r in mode_rows(study) if not rows or r[0] in rows]
    uri = default_tracking_uri(tracking_uri or study.tracking.tracking_uri)
    client = MlflowClient(uri)
    parent = find_study(study.name, client, study.tracking.experiment)
    kids = client.search_runs([parent.info.experiment_id], f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'",
                              max_results=10_000)
    commit, changes = git_commit(), []
    for kid in sorted(kids, key=lambda k: k.info.run_name or ""):
        label = kid.data.tags.get("study_label", "?")
        if kid.data.tags.get("uavrl.evaluated") != "1" or (labels and label not in labels):
            continue
        seed = int(kid.data.tags.get("seed", 0))
        actor, recipe = load_policy(kid.info.run_id, uri)
        rows = download_json(client, kid.info.run_id, "evaluation.json")
        metrics = []
        for row_label, _mode, jr, jh in timed_rows:
            for sc in ev.scenarios:
                scenario = resolve_scenario(sc)  # rows and metrics are named by the map's name, as evaluated
                # The study times the deterministic planner of every row, as evaluate_scenarios does.
                t = planning_time(actor, scenario, EvaluationRequest(
                    episodes=ev.planning_trajectories, jitter_radius=jr, jitter_heading_deg=jh, env=recipe.env,
                    seed=seed * 101), ev.compile_planner)
                for r in rows:
                    if r["scenario"] == scenario.name and r.get("row") == row_label:
                        changes.append({"run_id": kid.info.run_id, "cell": kid.info.run_name,
                                        "scenario": scenario.name, "row": row_label,
                                        "old": r.get("planning_seconds"), "new": float(t["planning_seconds"]),
                                        "compiled": bool(t["planning_compiled"])})
                        r.update({k: t[k] for k in PLANNING_KEYS})
                metrics += [(k, v) for k, v in _flat_metrics(f"eval/{scenario.name}/{row_label}",
                                                               {k: t[k] for k in PLANNING_KEYS}).items()]
        if dry_run:
            continue

        now = int(1000 * time.time())
        client.log_batch(kid.info.run_id, metrics=[Metric(k, v, now, 1) for k, v in metrics])
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "evaluation.json"
            out.write_text(json.dumps(rows, indent=1))
            client.log_artifact(kid.info.run_id, str(out))
        client.set_tag(kid.info.run_id, "uavrl.planning_retimed", commit)
    return changes
