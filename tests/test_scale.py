"""Studies and tunes on several "machines": worker processes in separate folders (no
shared disk) that share one real PostgreSQL server (the work store, and MLflow's
backend) and one real ``mlflow server`` on 127.0.0.1 (runs and artifacts)."""

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from mlflow_server import MlflowServer
from postgres_server import PostgresServer, binaries

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "network.actor=[16, 16]", "network.critic=[16, 16]", "training.progress=false",
    "curriculum.0.timesteps=160", "curriculum.1.timesteps=80", "algorithm.learning_starts=100",
    "env.world.max_steps=60", "training.log_every=40",
]
EVAL = ("selection: {episodes: 4, modes: [deterministic]}\n"
        "evaluation: {scenarios: [test_unfamiliar, test_sudden_threat], episodes: 6, modes: [deterministic], "
        "jitter: null, planning_trajectories: 0, compile_planner: false}\n")

pytestmark = pytest.mark.skipif(binaries() is None, reason="PostgreSQL's initdb/pg_ctl are not installed "
                                "(apt-get install postgresql; .ci/run installs it)")


@pytest.fixture(scope="session")  # not module: xdist hands this file's tests to a worker apart,
def servers(tmp_path_factory):     # with other files' between them, and each would start both again
    """(PostgreSQL, the MLflow server on it), once per test process."""
    pg = PostgresServer().start()
    mlflow = None
    try:
        backend = pg.create_database("mlflow")
        mlflow = MlflowServer(tmp_path_factory.mktemp("mlflow"), backend=backend).start()
        yield pg, mlflow
    finally:
        if mlflow is not None:
            mlflow.stop()
        pg.stop()


def _env(server: MlflowServer) -> dict[str, str]:
    # One thread a worker: the same arithmetic in every process, so runs compare exactly.
    return dict(os.environ, MLFLOW_TRACKING_URI=server.url, MLFLOW_DISABLE_TELEMETRY="true", PYTHONUNBUFFERED="1",
                OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))


def _machine(tmp_path: Path, name: str) -> Path:
    folder = tmp_path / name
    folder.mkdir()
    return folder


def _worker(folder: Path, server: MlflowServer, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "uavrl.cli", *args], cwd=folder, env=_env(server),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _study_file(tmp_path: Path, name: str, algorithms: str, seeds: str) -> Path:
    f = tmp_path / f"{name}.yaml"
    f.write_text(f"name: {name}\nalgorithms: {{{algorithms}}}\nseeds: {seeds}\n" + EVAL)
    return f


def _children(client: MlflowClient, parent: str):
    exp = client.get_run(parent).info.experiment_id
    return client.search_runs([exp], filter_string=f"tags.`mlflow.parentRunId` = '{parent}'")


def _parents(client: MlflowClient, name: str):
    exp = client.get_experiment_by_name("uavrl-studies")
    if exp is None:  # not made yet
        return []
    return client.search_runs([exp.experiment_id], filter_string=f"tags.`uavrl.study` = '{name}'")


def _report_rows(folder: Path, server: MlflowServer, name: str) -> list[dict[str, str]]:
    r = subprocess.run([sys.executable, "-m", "uavrl.cli", "report", name, "--out", "report"], cwd=folder,
                       env=_env(server), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = list(csv.DictReader((folder / "report" / "tables.csv").open()))
    timing = ("planning", "seconds", "time")
    return [{k: v for k, v in row.items() if not any(t in k for t in timing)} for row in rows]


@pytest.mark.long
def test_two_machines_share_a_study_and_its_report_equals_one_workers(servers, tmp_path):
    pg, server = servers
    storage = pg.create_database("optuna_two")
    algos = f"SAC: {ROOT}/recipes/quick.yaml, TD3: {ROOT}/recipes/quick-td3.yaml"
    study = _study_file(tmp_path, "two", algos, "[0, 1]")
    a, b = _machine(tmp_path, "a"), _machine(tmp_path, "b")
    procs = [_worker(m, server, "study", str(study), *TINY, "--storage", storage, "--heartbeat", "2") for m in (a, b)]
    outs = [p.communicate(timeout=900)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[-3000:] for o in outs]

    client = MlflowClient(server.url)
    (parent,) = _parents(client, "two")  # one parent run, joined by both workers
    assert parent.info.status == "FINISHED"
    kids = _children(client, parent.info.run_id)
    cells = sorted((k.data.tags["study_label"], k.data.tags["seed"]) for k in kids)
    assert cells == [("SAC", "0"), ("SAC", "1"), ("TD3", "0"), ("TD3", "1")]  # each trained exactly once
    assert all(k.info.status == "FINISHED" and k.data.tags["uavrl.evaluated"] == "1" for k in kids)
    # Both machines trained, each on its own disk.
    trained_on = {m.name for m in (a, b) for k in kids if (m / "outputs/studies/two/runs" / k.info.run_id).is_dir()}
    assert trained_on == {"a", "b"}
    assert "yardstick/apf/test_unfamiliar/deterministic/success_rate" in parent.data.metrics

    # The same study by one worker: the same numbers.
    one = _study_file(tmp_path, "one", algos, "[0, 1]")
    c = _machine(tmp_path, "c")
    p = _worker(c, server, "study", str(one), *TINY, "--storage", pg.create_database("optuna_one"))
    out = p.communicate(timeout=900)[0]
    assert p.returncode == 0, out[-3000:]
    assert _report_rows(a, server, "two") == _report_rows(c, server, "one")


@pytest.mark.long
def test_a_killed_machines_cell_is_finished_by_the_other_from_its_checkpoint_artifact(servers, tmp_path):
    pg, server = servers
    storage = pg.create_database("optuna_kill")
    study = _study_file(tmp_path, "kill", f"SAC: {ROOT}/recipes/quick.yaml", "[0, 1]")
    long = [*TINY, "curriculum.0.timesteps=1000", "training.checkpoint_every=200"]
    a, b = _machine(tmp_path, "a"), _machine(tmp_path, "b")
    args = ["study", str(study), *long, "--storage", storage, "--heartbeat", "2"]
    doomed = _worker(a, server, *args)
    client = MlflowClient(server.url)

    t0 = time.monotonic()
    victim = None
    while victim is None:  # a's cell, once its first checkpoint is among its artifacts
        assert doomed.poll() is None, doomed.stdout.read()[-3000:]
        assert time.monotonic() - t0 < 600, "no checkpoint artifact within the cap"
        for parent in _parents(client, "kill"):
            for kid in _children(client, parent.info.run_id):
                if client.list_artifacts(kid.info.run_id, "checkpoint"):
                    victim = kid
        time.sleep(0.5)
    survivor = _worker(b, server, *args)
    time.sleep(3)
    os.killpg(doomed.pid, signal.SIGKILL)  # mid-cell: no handler runs, no status is written
    doomed.communicate()
    shutil.rmtree(a)  # and its disk is gone with it: the checkpoint lives on only as an artifact
    out = survivor.communicate(timeout=900)[0]
    assert survivor.returncode == 0, out[-3000:]

    assert f"checkpoint fetched from run {victim.info.run_id}'s artifacts" in out  # resumed, not retrained
    (parent,) = _parents(client, "kill")
    assert parent.info.status == "FINISHED"
    kids = {(k.data.tags["seed"]): k for k in _children(client, parent.info.run_id)}
    assert sorted(kids) == ["0", "1"]
    done = client.get_run(victim.info.run_id)
    assert done.info.status == "FINISHED" and done.data.tags["uavrl.evaluated"] == "1"
    steps = [m.step for m in client.get_metric_history(done.info.run_id, "train/stage")]
    assert max(steps) == 1080 and len(steps) == len(set(steps))  # to the end, each point once


@pytest.mark.long
def test_a_tune_with_two_workers_prunes_and_writes_a_recipe_that_trains(servers, tmp_path):
    pg, server = servers
    near = tmp_path / "near.yaml"  # a target three steps ahead: any policy reaches it, in time
    near.write_text("name: near\nsize: [100, 100]\nstart: {position: [10, 50], heading_deg: 0}\n"
                    "target: {position: [25, 50], radius: 5}\n")
    tune = tmp_path / "tune.yaml"
    tune.write_text(
        f"name: tiny\nrecipe: {ROOT}/recipes/quick.yaml\ntrials: 4\n"
        f"overrides: [{', '.join(repr(o) for o in TINY)}]\n"
        "space:\n  algorithm.lr: {log_uniform: [1.0e-4, 1.0e-3]}\n  env.world.max_steps: {choice: [60, 1]}\n"
        # Two that reach the target, then one whose range (1 step) cannot: the pruner stops it.
        # The fourth trial is the sampler's.
        "start:\n  - {algorithm.lr: 3.0e-4, env.world.max_steps: 60}\n  - {algorithm.lr: 5.0e-4, env.world.max_steps: 60}\n"
        "  - {algorithm.lr: 3.0e-4, env.world.max_steps: 1}\n"
        f"objective: {{scenarios: [{near}], episodes: 4, every: 40}}\n"
        "sampler: {name: random, seed: 0}\npruner: {name: median, startup_trials: 1}\n"
        "output: best.yaml\n"
    )
    p = _worker(tmp_path, server, "tune", str(tune), "--workers", "2", "--storage", pg.create_database("optuna_tune"),
                "--heartbeat", "2")
    out = p.communicate(timeout=900)[0]
    assert p.returncode == 0, out[-3000:]

    import optuna

    (study,) = [s for s in optuna.get_all_study_summaries(pg.url("optuna_tune")) if s.study_name == "uavrl-tune:tiny"]
    states = [t.state.name for t in optuna.load_study(study_name=study.study_name, storage=pg.url("optuna_tune")).trials]
    # 4 trials (one more if both workers asked for the last at the same moment)
    assert len(states) in (4, 5) and "PRUNED" in states and states.count("COMPLETE") >= 2, states
    client = MlflowClient(server.url)
    exp = client.get_experiment_by_name("uavrl-tune")
    (parent,) = client.search_runs([exp.experiment_id], filter_string="tags.`uavrl.tune` = 'tiny' and tags.kind = 'tune'")
    trials = _children(client, parent.info.run_id)
    assert sorted(int(t.data.tags["optuna.trial"]) for t in trials) == list(range(len(states)))
    sampled = [t for t in trials if t.data.tags["optuna.trial"] == "3"]
    assert 1e-4 <= float(sampled[0].data.params["algorithm.lr"]) <= 1e-3  # drawn by the sampler, in the space
    assert all("algorithm.lr" in t.data.params for t in trials)
    pruned = [t for t in trials if t.data.tags.get("tune.state") == "PRUNED"]
    assert pruned and all(t.data.params["env.world.max_steps"] == "1" for t in pruned)

    best = tmp_path / "best.yaml"
    assert "env.world.max_steps=60" in best.read_text().splitlines()[1]
    assert best.read_text().splitlines()[2].startswith("# objective maps: ") and "TUNED ON THE TEST" not in best.read_text()
    assert parent.data.tags["uavrl.objective_on_test_maps"] == "0"
    r = subprocess.run([sys.executable, "-m", "uavrl.cli", "train", str(best), "curriculum.0.timesteps=120",
                        "curriculum.1.timesteps=40", "evaluation.episodes=2"], cwd=tmp_path, env=_env(server),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
