"""benchmarks/study_store.py: a study's store saved into the repository and laid out
again on a clone elsewhere, its artifacts found there, its checkpoints left out."""

import importlib.util
import json
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parent.parent


def _module():
    spec = importlib.util.spec_from_file_location("study_store", ROOT / "benchmarks" / "study_store.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_saved_store_restores_elsewhere_with_its_artifacts_and_without_checkpoints(tmp_path, monkeypatch):
    store = _module()
    live = tmp_path / "machine-a" / "runs" / "study-store"
    live.mkdir(parents=True)
    monkeypatch.chdir(live)  # MLflow's default artifact root (./mlruns) is made absolute here
    client = MlflowClient(f"sqlite:///{live / 'mlflow.db'}")
    exp = client.create_experiment("uavrl-studies")
    run = client.create_run(exp, run_name="SAC-seed0").info.run_id
    client.log_metric(run, "eval/success_rate", 1.0)
    client.log_dict(run, {"a": 1}, "evaluation.json")
    ckpt = tmp_path / "checkpoint.pt"
    ckpt.write_bytes(b"x" * 1000)
    client.log_artifact(run, str(ckpt), "checkpoint")
    state = live / "outputs" / "studies" / "best" / "study.json"
    state.parent.mkdir(parents=True)
    state.write_text('{"parent_run_id": "p"}')
    (live / "optuna.db").write_bytes((live / "mlflow.db").read_bytes())  # any SQLite file will do

    snapshot = tmp_path / "repo" / "studies" / "store"
    store.save(live, snapshot)
    assert {p.name for p in snapshot.iterdir()} >= {"mlflow.db", "optuna.db", "mlruns", "outputs"}
    assert not list(snapshot.rglob("checkpoint.pt"))

    elsewhere = tmp_path / "machine-b" / "runs" / "study-store"
    store.restore(elsewhere, snapshot)
    moved = MlflowClient(f"sqlite:///{elsewhere / 'mlflow.db'}")
    assert moved.get_experiment(exp).artifact_location.startswith(str(elsewhere))
    assert moved.get_run(run).data.metrics["eval/success_rate"] == 1.0
    assert {a.path for a in moved.list_artifacts(run)} == {"evaluation.json"}  # the checkpoint stayed behind
    assert json.loads(Path(moved.download_artifacts(run, "evaluation.json", str(tmp_path))).read_text()) == {"a": 1}
    assert (elsewhere / "outputs" / "studies" / "best" / "study.json").read_text() == '{"parent_run_id": "p"}'
    with pytest.raises(SystemExit, match="already holds a store"):
        store.restore(elsewhere, snapshot)
