"""A small study end to end: 3 algorithms x 2 seeds, nested MLflow runs, resume, and the
report rebuilt from MLflow alone in a fresh process."""

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from uavrl.config.recipes import RecipeError
from uavrl.orchestration.study import run_study

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "network.actor=[16, 16]", "network.critic=[16, 16]", "training.progress=false",
    "curriculum.0.timesteps=240", "curriculum.1.timesteps=160", "algorithm.learning_starts=100",
    "algorithm.ppo.frames_per_batch=160", "algorithm.ppo.epochs=1", "env.world.max_steps=60",
]


@pytest.mark.long
def test_small_study_end_to_end(tmp_path, monkeypatch):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    study = tmp_path / "study.yaml"
    study.write_text(
        f"name: tiny\nalgorithms: {{SAC: {ROOT}/recipes/quick.yaml, PPO: {ROOT}/recipes/quick-ppo.yaml, "
        f"TD3: {ROOT}/recipes/quick-td3.yaml}}\nseeds: [0, 1]\n"
        "selection: {episodes: 6}\n"
        "evaluation: {scenarios: [test_unfamiliar, test_sudden_threat], episodes: 12, modes: [deterministic, stochastic], "
        "jitter: {radius: 5, heading_deg: 10}, planning_trajectories: 1, compile_planner: false, "
        "generalisation: {maps: 3, episodes: 4}}\n"
    )
    parent = run_study(study, TINY)
    client = MlflowClient(uri)
    p = client.get_run(parent)
    assert p.info.status == "FINISHED"
    kids = client.search_runs([p.info.experiment_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent}'")
    assert sorted((k.data.tags["study_label"], k.data.tags["seed"]) for k in kids) == [
        ("PPO", "0"), ("PPO", "1"), ("SAC", "0"), ("SAC", "1"), ("TD3", "0"), ("TD3", "1")]
    assert all(k.info.status == "FINISHED" for k in kids)
    assert "eval/test_sudden_threat/jitter/success_rate" in kids[0].data.metrics
    assert "eval/test_sudden_threat/stochastic-jitter/success_rate" in kids[0].data.metrics
    assert kids[0].data.metrics["gen/maps"] == 3 and "gen/success_rate" in kids[0].data.metrics
    assert p.data.metrics["yardstick/apf/gen/maps"] == 3
    assert p.data.metrics["yardstick/shortest-route/gen/maps"] == 3
    assert p.data.tags["uavrl.selection"] == "validation, validation_emergent"
    assert p.data.tags["uavrl.selection_on_test_maps"] == "0"
    from uavrl.reporting.report import download_json as _dj

    val = _dj(client, kids[0].info.run_id, "validation.json")  # where the median seed is chosen
    assert {(r["scenario"], r["row"], r["episodes"]) for r in val} == {
        (m, mode, 6) for m in ("validation", "validation_emergent") for mode in ("deterministic", "stochastic")}
    assert {r["input_class"] for r in val} == {"local"}
    yard = _dj(client, parent, "yardsticks.json")  # the planners on every seed's own episodes
    assert {(r["policy"], r["input_class"]) for r in yard} == {
        ("APF planner (paper's field)", "local"), ("field pursuit 24 (geodesic field)", "map-wide"),
        ("shortest-route pilot", "map-wide")}
    for k in kids[:2]:
        seed = int(k.data.tags["seed"])
        ev = _dj(client, k.info.run_id, "evaluation.json")
        for r in (r for r in ev if r["mode"] == "deterministic"):
            same = [y for y in yard if y["study_seed"] == seed and y["scenario"] == r["scenario"] and y["row"] == r["row"]]
            assert len(same) == 3 and {y["seed"] for y in same} == {r["seed"]} and {y["episodes"] for y in same} == {12}
    # Running it again resumes: nothing is retrained.
    before = {k.info.run_id for k in kids}
    assert run_study(study, TINY) == parent
    again = client.search_runs([p.info.experiment_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent}'")
    assert {k.info.run_id for k in again} == before
    # Every child has its training minutes; one, as a run from before that tag, has not.
    old = next(k for k in kids if k.data.tags["study_label"] == "TD3" and k.data.tags["seed"] == "1")
    assert all(float(k.data.tags["uavrl.train_seconds"]) > 0 for k in kids)
    client.delete_tag(old.info.run_id, "uavrl.train_seconds")
    # The report, from MLflow alone, in a fresh process.
    out = tmp_path / "report"
    r = subprocess.run([sys.executable, "-m", "uavrl.cli", "report", "tiny", "--out", str(out), "--ship", str(tmp_path / "ship")],
                       capture_output=True,
                       text=True, env=dict(os.environ, MLFLOW_TRACKING_URI=uri), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    md = (out / "tables.md").read_text()
    for label in ("SAC", "PPO", "TD3", "APF planner (paper's field) | local", "shortest-route pilot | map-wide",
                  "field pursuit 24 (geodesic field) | map-wide"):
        assert f"| {label}" in md
    assert "M_r in every table: the paper's reward" in md and "chosen on the selection family" in md
    assert "### The selection family" in md
    assert "### test_sudden_threat: deterministic, start jitter 5 / ±10°, N = 12" in md
    assert "### Generalisation: 3 unseen random maps" in md
    assert "| test_unfamiliar | the paper's SAC | local | 1 | 100.0% |" in md
    assert "| test_unfamiliar | shortest-route pilot | map-wide | 2 |" in md  # beside the paper, on both seeds  # the paper's numbers beside ours
    assert "| SAC | local | 1 |" in md and "M_s stochastic-jitter" in md  # every seed on its own line, every row
    from uavrl.reporting.report import download_json

    seed_rows = {(line.split(" | ")[0], line.split(" | ")[2]): line for line in md.splitlines()
                 if line.startswith("| ") and line.split(" | ")[2:3] in (["0"], ["1"])}
    for k in kids:
        line = seed_rows[(f"| {k.data.tags['study_label']}", k.data.tags["seed"])]
        if k.info.run_id == old.info.run_id:  # the sum of its time/* sections, marked as a lower bound
            spent = sum(m.value for name in ("collect", "buffer", "update", "select", "log", "checkpoint")
                        for m in client.get_metric_history(k.info.run_id, f"time/{name}"))
            assert f"| ≥ {spent / 60:.1f} |" in line and "≥ marks a run trained before that tag" in md
            assert spent / 60 <= float(old.data.tags["uavrl.train_seconds"]) / 60 + 0.05  # a lower bound indeed
        else:
            assert f"| {float(k.data.tags['uavrl.train_seconds']) / 60:.1f} |" in line, line
        assert line.endswith(f"| `{k.data.tags['git_commit'][:7]}` |"), line  # the code of the worker that started it
        # M_a from the fixed start, then from jittered starts, each map in the report's order.
        ev = download_json(client, k.info.run_id, "evaluation.json")
        m_a = {(r["scenario"], r["row"]): r["smoothness"] for r in ev}
        maps = list(dict.fromkeys(r["scenario"] for r in ev))
        shown = " | ".join(" / ".join("–" if math.isnan(m_a[sc, row]) else f"{m_a[sc, row]:.1f}" for sc in maps)
                           for row in ("deterministic", "jitter"))
        assert shown in line, (shown, line)
    # The cost table: training minutes of every seed, M_t on each map, nothing solved on the paper's field.
    cost = md[md.index("### Cost"):].split("\n\n###")[0]
    sac = [float(k.data.tags["uavrl.train_seconds"]) / 60 for k in kids if k.data.tags["study_label"] == "SAC"]
    line = next(li for li in cost.splitlines() if li.startswith("| SAC |"))
    assert line.startswith(f"| SAC | local | 2 | {sum(sac) / 2:.1f} ({max(sac):.1f}) | ") and "| none |" in line, line
    assert next(li for li in cost.splitlines() if li.startswith("| TD3 |")).split(" | ")[3].startswith("≥ ")
    assert "| shortest-route pilot | map-wide | 2 | – | – | – |" in cost
    gen = {r["algorithm"]: r for r in csv.DictReader((out / "generalisation.csv").open())}
    assert set(gen) == {"SAC", "PPO", "TD3", "APF planner (paper's field)", "field pursuit 24 (geodesic field)",
                        "shortest-route pilot"} and gen["SAC"]["seeds"] == "2" and gen["shortest-route pilot"]["seeds"] == "2"
    assert (out / "generalisation_failures.png").stat().st_size > 10_000  # tiny policies fail somewhere
    rows = list(csv.DictReader((out / "tables.csv").open()))
    assert {r["algorithm"] for r in rows} >= {"SAC", "PPO", "TD3"} and all(r["seeds"] in ("1", "2") for r in rows)
    assert (out / "training_curves.png").stat().st_size > 10_000
    assert (out / "routes_test_sudden_threat.png").stat().st_size > 10_000
    assert {a.path for a in client.list_artifacts(parent, "report")} >= {"report/tables.md", "report/tables.csv"}

    # The shipped policies: the median seed of each algorithm, loadable as files.
    from uavrl.cli import main
    from uavrl.reporting.report import collect_study, median_child

    readme = (tmp_path / "ship" / "README.md").read_text()
    data = collect_study(client, p)
    for label in ("SAC", "PPO", "TD3"):
        med = median_child([c for c in data["children"] if c["label"] == label])
        assert f"## `{label.lower()}.pt`: {label}" in readme and med["run_id"] in readme
        assert main(["evaluate", str(tmp_path / "ship" / f"{label.lower()}.pt"), "--episodes", "3", "--scenario",
                     "test_unfamiliar", "--planning-trajectories", "0"]) == 0
        shipped = torch.load(tmp_path / "ship" / f"{label.lower()}.pt", weights_only=False)
        assert shipped["provenance"]["input_class"] == "local"  # the file says what it knows
    assert readme.count("- input class **local**") == 3 and "median chosen on the selection family" in readme
    assert "| shortest-route pilot | map-wide |" in readme  # the planners beside each shipped policy
    assert "--jitter-radius 5 --jitter-heading 10 --seed" in readme and "--planners" in readme

    # `uavrl evaluate` on a child run id, and on the APF planner.

    child = next(k for k in kids if k.data.tags["study_label"] == "SAC")
    out_json = tmp_path / "eval.json"
    assert main(["evaluate", child.info.run_id, "--episodes", "6", "--scenario", "test_unfamiliar", "--mode", "deterministic",
                 "--mode", "stochastic", "--planning-trajectories", "1", "--eager-planner", "--out", str(out_json)]) == 0
    import json

    rows = json.loads(out_json.read_text())
    assert [(r["scenario"], r["mode"], r["episodes"]) for r in rows] == [("test_unfamiliar", "deterministic", 6), ("test_unfamiliar", "stochastic", 6)]
    assert {r["input_class"] for r in rows} == {"local"}
    # --planners: the planners beside the policy, on the policy's own episodes (the same seed per map).
    assert main(["evaluate", child.info.run_id, "--episodes", "5", "--scenario", "test_unfamiliar", "--planners",
                 "--planning-trajectories", "0", "--jitter-radius", "5", "--jitter-heading", "10",
                 "--out", str(out_json)]) == 0
    rows = json.loads(out_json.read_text())
    assert [(r["policy"], r["input_class"], r["seed"], r["episodes"]) for r in rows] == [
        ("sac_v2", "local", 0, 5), ("APF planner (paper's field)", "local", 0, 5),
        ("field pursuit 24 (geodesic field)", "map-wide", 0, 5), ("shortest-route pilot", "map-wide", 0, 5)]

    # Evaluated again on today's code: a new point, the same trained policy, the planners too.
    from uavrl.orchestration.study import reevaluate_cells

    sac = sorted(client.search_runs([p.info.experiment_id], "tags.study_label = 'SAC'"), key=lambda k: k.info.run_name)
    assert all(k.data.tags["uavrl.evaluation_version"] == "2" for k in sac)
    client.delete_tag(sac[0].info.run_id, "uavrl.evaluation_version")  # as a cell evaluated by older code
    client.delete_tag(parent, "uavrl.evaluation_version")
    assert main(["study", str(study), "--reevaluate", "SAC", "--reevaluate", "yardsticks"]) == 0
    old_cell, current = (client.get_run(k.info.run_id) for k in sac)
    assert old_cell.data.tags["uavrl.evaluations"] == "2" and old_cell.data.tags.get("uavrl.reevaluated")
    assert "uavrl.reevaluated" not in current.data.tags  # already today's: skipped
    hist = client.get_metric_history(old_cell.info.run_id, "eval/test_unfamiliar/jitter/crash_rate")
    assert sorted(m.step for m in hist) == [0, 1] and len({m.value for m in hist}) == 1  # the same policy, episodes
    assert client.get_run(parent).data.tags["uavrl.evaluation_version"] == "2"  # the planners flown again
    # Asked for by name, the planners fly for a study whose recipe had none.
    client.delete_tag(parent, "uavrl.evaluation_version")
    none = tmp_path / "no-planners.yaml"
    none.write_text(study.read_text() + "yardsticks: false\n")
    assert parent in reevaluate_cells(none, ["yardsticks"])
    assert client.get_run(parent).data.tags["uavrl.evaluation_version"] == "2"
    with pytest.raises(RecipeError, match="--reevaluate: expected labels"):
        reevaluate_cells(study, ["DQN"])
    assert main(["evaluate", "--planner", "apf", "--episodes", "3", "--scenario", "test_unfamiliar"]) == 0
    assert main(["evaluate", "--planner", "apf-geodesic", "--episodes", "3", "--scenario", "test_unfamiliar"]) == 0
    assert main(["evaluate", "no-such-run", "--episodes", "3"]) == 2
    assert main(["evaluate", "--planner", "apf", "--scenario", "atlantis"]) == 2


def test_a_test_map_as_the_selection_objective_is_refused_unless_allowed(tmp_path, monkeypatch):
    from uavrl.cli import main
    from uavrl.orchestration.study import load_study, selection_tags

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    study = tmp_path / "study.yaml"
    body = (f"name: peek\nalgorithms: {{SAC: {ROOT}/recipes/quick.yaml}}\nseeds: [0]\n"
            f"output_dir: {tmp_path / 'studies'}\nselection: {{scenarios: [validation, test_sudden_threat]}}\n")
    study.write_text(body)
    with pytest.raises(RecipeError, match=r"study.yaml:selection.scenarios\[1\]: test_sudden_threat is a test map"):
        load_study(study)
    assert main(["study", str(study)]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.yaml"]  # nothing created: no store, no run
    jittered = tmp_path / "jittered.yaml"  # the test map under another name is the test map still
    jittered.write_text("name: mine\ntarget: {position: [280, 280]}\nobstacles: [{center: [80, 80], radius: 30}, "
                        "{center: [220, 220], radius: 30}, {center: [115, 175], radius: 30}, "
                        "{center: [175, 115], radius: 30}]\nstart: {jitter: {radius: 3}}\n")
    study.write_text(body.replace("test_sudden_threat", str(jittered)))
    with pytest.raises(RecipeError, match="mine is a test map"):
        load_study(study)
    study.write_text(body + "allow_test_objective: true\n")
    spec, _ = load_study(study)
    assert selection_tags(spec) == {"uavrl.selection": "validation, test_sudden_threat",
                                    "uavrl.selection_on_test_maps": "1"}
    from types import SimpleNamespace

    from uavrl.reporting.report import _header

    kid = {"label": "SAC", "seed": 0, "input_class": "local", "validation": [{"row": "deterministic"}]}
    data = {"name": "peek", "children": [kid], "selection": "validation, test_sudden_threat"}
    parent = SimpleNamespace(info=SimpleNamespace(run_id="r"))
    assert "**Chosen on the test maps:**" in _header({**data, "selection_on_test_maps": True}, parent)
    assert "**Chosen on the test maps:**" not in _header({**data, "selection_on_test_maps": False}, parent)
    assert "**Chosen on the test maps:**" in _header({**data, "children": [{**kid, "validation": None}]}, parent)


def _one_cell_study(tmp_path, timesteps=(240, 160)) -> Path:
    study = tmp_path / "study.yaml"
    study.write_text(
        f"name: one\nalgorithms: {{SAC: {ROOT}/recipes/quick.yaml}}\nseeds: [0]\nyardsticks: false\n"
        f"output_dir: {tmp_path / 'studies'}\n"
        "selection: {episodes: 4, modes: [deterministic]}\n"
        "evaluation: {scenarios: [test_unfamiliar], episodes: 4, modes: [deterministic], jitter: null, "
        "planning_trajectories: 1, compile_planner: false}\n"
    )
    return study


def _children(client, parent):
    exp = client.get_run(parent).info.experiment_id
    return client.search_runs([exp], filter_string=f"tags.`mlflow.parentRunId` = '{parent}'")


def test_child_stopped_before_its_first_checkpoint_trains_again_in_the_same_run(tmp_path, monkeypatch, capsys):
    import pytest

    import uavrl.learning.train as tr

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    study = _one_cell_study(tmp_path)
    real = tr._Run.checkpoint

    def dies_before_writing(self, complete=False):
        raise RuntimeError("the machine went down")

    monkeypatch.setattr(tr._Run, "checkpoint", dies_before_writing)
    with pytest.raises(RuntimeError, match="went down"):
        run_study(study, [*TINY, "training.log_every=40"])
    client = MlflowClient(uri)
    (child,) = client.search_runs([client.get_experiment_by_name("uavrl-studies").experiment_id],
                                  filter_string="tags.study_label = 'SAC'")
    assert not Path(child.data.tags["uavrl.checkpoint"]).exists()
    assert client.get_metric_history(child.info.run_id, "train/stage")  # partial points were logged

    monkeypatch.setattr(tr._Run, "checkpoint", real)
    parent = run_study(study, [*TINY, "training.log_every=40"])
    assert "has no checkpoint; training it again from the start in the same run" in capsys.readouterr().err
    (again,) = _children(client, parent)
    assert again.info.run_id == child.info.run_id and again.info.status == "FINISHED"
    assert again.data.tags["uavrl.evaluated"] == "1"
    for key in again.data.metrics:
        steps = [m.step for m in client.get_metric_history(again.info.run_id, key)]
        assert len(steps) == len(set(steps)), key


@pytest.mark.long
def test_sigterm_marks_the_study_killed_and_a_rerun_resumes_it(tmp_path):
    import signal
    import time

    from uavrl.records.checkpoint import load_checkpoint

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    env = dict(os.environ, MLFLOW_TRACKING_URI=uri, MLFLOW_DISABLE_TELEMETRY="true", PYTHONUNBUFFERED="1")
    study = _one_cell_study(tmp_path)
    args = [sys.executable, "-m", "uavrl.cli", "study", str(study), *TINY, "curriculum.0.timesteps=1000",
            "training.checkpoint_every=200"]
    proc = subprocess.Popen(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    t0 = time.monotonic()
    while not list((tmp_path / "studies").glob("one/runs/*/checkpoint.pt")):
        assert proc.poll() is None, proc.stdout.read()[-3000:]
        assert time.monotonic() - t0 < 600, "no checkpoint within the cap"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 130, out[-3000:]
    client = MlflowClient(uri)
    (parent,) = client.search_runs([client.get_experiment_by_name("uavrl-studies").experiment_id],
                                   filter_string="tags.`uavrl.study` = 'one'")
    assert parent.info.status == "KILLED"
    (child,) = _children(client, parent.info.run_id)
    assert child.info.status == "KILLED"
    stopped_at = load_checkpoint(child.data.tags["uavrl.checkpoint"])["state"]["total_frames"]
    assert 0 < stopped_at < 1160

    r = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert client.get_run(parent.info.run_id).info.status == "FINISHED"
    (done,) = _children(client, parent.info.run_id)
    assert done.info.run_id == child.info.run_id and done.info.status == "FINISHED"
    assert max(m.step for m in client.get_metric_history(done.info.run_id, "train/stage")) == 1160


def test_redo_trains_one_algorithm_again_and_leaves_the_others(tmp_path, monkeypatch, capsys):
    """`uavrl study --redo TD3`: TD3's child is deleted in MLflow (tagged) and trained
    anew in the same study; SAC's stays; refused while a worker holds a TD3 cell."""
    import optuna
    import pytest

    from uavrl.cli import main
    from uavrl.config.recipes import RecipeError
    from uavrl.orchestration.study import redo_cells
    from uavrl.orchestration.workers import _give_back, open_storage

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    study = tmp_path / "study.yaml"
    study.write_text(
        f"name: two\nalgorithms: {{SAC: {ROOT}/recipes/quick.yaml, TD3: {ROOT}/recipes/quick-td3.yaml}}\n"
        "seeds: [0]\nyardsticks: false\n"
        "selection: {episodes: 4, modes: [deterministic]}\n"
        "evaluation: {scenarios: [test_unfamiliar], episodes: 4, modes: [deterministic], jitter: null, "
        "planning_trajectories: 1, compile_planner: false}\n")
    parent = run_study(study, TINY)
    client = MlflowClient(uri)
    before = {k.data.tags["study_label"]: k.info.run_id for k in _children(client, parent)}

    with pytest.raises(RecipeError, match="expected labels of the study's `algorithms` \\(SAC, TD3\\), got 'PPO'"):
        redo_cells(study, ["PPO"], TINY)
    assert main(["study", str(study), *TINY, "--redo", "PPO"]) == 2
    assert {k.info.run_id for k in _children(client, parent)} == set(before.values())  # nothing changed

    # A worker holding the re-queued TD3 cell: a second --redo is refused.
    assert redo_cells(study, ["TD3"], TINY) == [before["TD3"]]
    queue = optuna.load_study(study_name="uavrl-study:two", storage=open_storage(f"sqlite:///{tmp_path / 'optuna.db'}"))
    held = queue._pop_waiting_trial_id()
    with pytest.raises(RecipeError, match="a worker is training a cell of TD3 now"):
        redo_cells(study, ["TD3"], TINY)
    # Nor a redo of SAC while that worker lives: its process would train SAC's requeued
    # cell with the SAC recipe it loaded at its start.
    with pytest.raises(RecipeError, match="a worker is training TD3 seed 0 now; its process holds the recipes"):
        redo_cells(study, ["SAC"], TINY)
    assert client.get_run(before["SAC"]).info.lifecycle_stage == "active"  # nothing changed
    _give_back(queue, held)  # the worker gave it back (as a dying claim does)

    assert main(["study", str(study), *TINY, "--redo", "TD3"]) == 0  # queued once, not twice
    after = {k.data.tags["study_label"]: k for k in _children(client, parent)}
    assert after["SAC"].info.run_id == before["SAC"]  # not retrained
    assert after["TD3"].info.run_id != before["TD3"] and after["TD3"].info.status == "FINISHED"
    assert after["TD3"].data.tags["uavrl.evaluated"] == "1"
    old = client.get_run(before["TD3"])
    assert old.info.lifecycle_stage == "deleted" and old.data.tags["uavrl.redone"] == "1"
    assert client.get_run(parent).info.status == "FINISHED"
    assert len(_children(client, parent)) == 2

    # --restore TD3 (the recipe change lost): the earlier child is back, the redone one deleted.
    from uavrl.orchestration.study import restore_cells

    with pytest.raises(RecipeError, match="SAC seed 0 has no earlier run to bring back"):
        restore_cells(study, ["SAC"], TINY)
    assert main(["study", str(study), *TINY, "--restore", "TD3", "--redo", "TD3"]) == 2
    assert main(["study", str(study), *TINY, "--restore", "TD3"]) == 0
    back = {k.data.tags["study_label"]: k for k in _children(client, parent)}
    assert back["TD3"].info.run_id == before["TD3"] and "uavrl.redone" not in back["TD3"].data.tags
    assert back["SAC"].info.run_id == before["SAC"] and len(back) == 2
    later = client.get_run(after["TD3"].info.run_id)
    assert later.info.lifecycle_stage == "deleted" and later.data.tags["uavrl.redone"] == "1"
    assert "restored" in capsys.readouterr().err

    # A redo stopped before its cells were trained (its workers stopped once its first
    # seeds said enough): --restore drops the queued cells and brings the earlier run back.
    assert redo_cells(study, ["TD3"], TINY) == [before["TD3"]]
    held = queue._pop_waiting_trial_id()
    with pytest.raises(RecipeError, match="a worker is training a cell of TD3 now: stop the study's workers"):
        restore_cells(study, ["TD3"], TINY)
    _give_back(queue, held)  # stopped: the cell is queued again, as SIGTERM leaves it
    assert restore_cells(study, ["TD3"], TINY) == [(before["TD3"], None)]
    assert client.get_run(before["TD3"]).info.lifecycle_stage == "active"
    waiting = queue.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,))
    assert waiting == []
    assert run_study(study, TINY) == parent  # nothing left to train
    again = {k.data.tags["study_label"]: k.info.run_id for k in _children(client, parent)}
    assert again == before and client.get_run(parent).info.status == "FINISHED"


def test_retime_planning_rewrites_only_the_planning_numbers_of_finished_cells(tmp_path, monkeypatch):
    """scripts/retime_planning.py: each finished cell's M_t timed again for every map
    and row (each row's own start jitter, the cell's seed), written as a new metric point
    and into evaluation.json (which the report reads), every other number of a row
    unchanged; a map given as a YAML file is named as the evaluation named it; an
    unfinished cell is left alone; a dry run writes nothing."""
    import math

    import uavrl.orchestration.study as study_module
    from uavrl.orchestration.study import PLANNING_KEYS, retime_planning
    from uavrl.records.tracking import git_commit
    from uavrl.reporting.report import download_json

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    corner = tmp_path / "corner.yaml"
    corner.write_text("name: corner\ntarget: {position: [250, 260]}\nobstacles: [{center: [130, 140], radius: 25}]\n")
    study = tmp_path / "study.yaml"
    study.write_text(
        f"name: one\nalgorithms: {{SAC: {ROOT}/recipes/quick.yaml}}\nseeds: [0]\nyardsticks: false\n"
        f"output_dir: {tmp_path / 'studies'}\n"
        "selection: {episodes: 4, modes: [deterministic]}\n"
        f"evaluation: {{scenarios: [test_unfamiliar, {corner}], episodes: 4, modes: [deterministic], "
        "jitter: {radius: 5, heading_deg: 10}, planning_trajectories: 1, compile_planner: false}\n")
    parent = run_study(study, TINY)
    client = MlflowClient(uri)
    (kid,) = _children(client, parent)
    # An unfinished cell beside it (no model): retiming must leave it alone.
    exp = client.get_run(parent).info.experiment_id
    client.create_run(exp, run_name="SAC-seed1",
                      tags={"mlflow.parentRunId": parent, "study_label": "SAC", "seed": "1"})
    before = download_json(client, kid.info.run_id, "evaluation.json")
    assert sorted((r["scenario"], r["row"]) for r in before) == [
        ("corner", "deterministic"), ("corner", "jitter"), ("test_unfamiliar", "deterministic"),
        ("test_unfamiliar", "jitter")]

    calls = []

    def fake_planning_time(actor, scenario, request, compile):
        calls.append((scenario.name, request.jitter_radius, request.jitter_heading_deg, request.episodes, request.seed,
                      compile))
        n = len(calls)
        return {"planning_seconds": 100.0 + n, "planning_seconds_per_step": 0.5 + n, "planning_trajectories": 1,
                "planning_successes": 1, "planning_compile_seconds": 0.0, "planning_compiled": 0.0,
                "planning_field_seconds": 0.0}

    monkeypatch.setattr(study_module, "planning_time", fake_planning_time)
    key = "eval/corner/jitter/planning_seconds"
    dry = retime_planning(study, dry_run=True)
    assert {(c["cell"], c["scenario"], c["row"]) for c in dry} == {("SAC-seed0", r["scenario"], r["row"]) for r in before}
    assert download_json(client, kid.info.run_id, "evaluation.json") == before  # nothing written
    assert len(client.get_metric_history(kid.info.run_id, key)) == (0 if math.isnan(before[0]["planning_seconds"]) else 1)
    assert "uavrl.planning_retimed" not in client.get_run(kid.info.run_id).data.tags

    calls.clear()
    changes = retime_planning(study, labels=["SAC"])
    # Each row with its own jitter, the cell's seed (0 * 101), the study's trajectories and compilation.
    assert sorted(calls) == sorted((sc, jr, jh, 1, 0, False) for sc in ("test_unfamiliar", "corner")
                                   for jr, jh in ((0.0, 0.0), (5.0, 10.0)))
    assert retime_planning(study, labels=["TD3"], dry_run=True) == []  # no such cell: nothing
    assert {c["row"] for c in retime_planning(study, dry_run=True, rows=["deterministic"])} == {"deterministic"}
    after = download_json(client, kid.info.run_id, "evaluation.json")
    new = {(c["scenario"], c["row"]): c["new"] for c in changes}
    for b, r in zip(before, after, strict=True):
        assert r["planning_seconds"] == new[(r["scenario"], r["row"])]
        assert {k: v for k, v in r.items() if k not in PLANNING_KEYS} == {k: v for k, v in b.items() if k not in PLANNING_KEYS}
    run = client.get_run(kid.info.run_id)
    assert run.data.metrics[key] == new[("corner", "jitter")]
    assert run.data.metrics["eval/test_unfamiliar/deterministic/planning_seconds_per_step"] == next(
        r["planning_seconds_per_step"] for r in after if (r["scenario"], r["row"]) == ("test_unfamiliar", "deterministic"))
    assert run.data.tags["uavrl.planning_retimed"] == git_commit()


def test_the_commit_is_read_once_so_a_worker_keeps_the_one_it_started_with(monkeypatch):
    """A study worker runs the code it started with for hours; its cells are tagged with
    that commit, not with wherever the checkout has moved since (``run_study`` reads
    it at its start)."""
    import uavrl.records.tracking as tracking

    heads = iter(["a" * 40, "b" * 40])
    monkeypatch.setattr(tracking.subprocess, "run",
                        lambda *a, **k: subprocess.CompletedProcess(a, 0, next(heads) + "\n", ""))
    tracking.git_commit.cache_clear()
    try:
        assert tracking.git_commit() == "a" * 40
        assert tracking.git_commit() == "a" * 40  # HEAD moved on to b...: this process's code did not
    finally:
        tracking.git_commit.cache_clear()
