"""scripts/study_store.py: a study's store saved into the repository and laid out
again on a clone elsewhere, its artifacts found there, its checkpoints left out."""

import importlib.util
import json
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parent.parent


def _module():
    spec = importlib.util.spec_from_file_location("study_store", ROOT / "scripts" / "study_store.py")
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
    assert {p.name for p in snapshot.iterdir()} >= {"mlflow", "optuna.db", "mlruns", "outputs"}
    assert not (snapshot / "mlflow.db").exists()  # the MLflow store as text, one file per run
    assert {p.name for p in (snapshot / "mlflow" / "runs").iterdir()} == {f"{run}.json"}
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


def test_the_text_form_gives_back_the_same_database_and_a_save_rewrites_only_what_changed(tmp_path):
    """Every row of every table comes back; a second save after one run changed rewrites
    that run's file and no other (what git stores anew)."""
    import sqlite3

    store = _module()
    db = tmp_path / "mlflow.db"
    client = MlflowClient(f"sqlite:///{db}")
    exp = client.create_experiment("uavrl-studies")
    runs = [client.create_run(exp, run_name=f"r{i}").info.run_id for i in range(3)]
    for i, run in enumerate(runs):
        client.log_param(run, "seed", i)
        client.set_tag(run, "note", "ünïcode, 'quotes' and \\n")
        for step in range(50):
            client.log_metric(run, "train/return", -100.0 + step / 3, step=step)
    client.log_metric(runs[0], "eval/nan", float("nan"))
    dump = tmp_path / "dump"
    counts = store.dump_database(db, dump)
    assert counts["runs"] == 3 and counts["metrics"] == 151
    back = tmp_path / "back.db"
    store.load_database(dump, back)

    def content(path):
        con = sqlite3.connect(path)
        out = {t: sorted(map(repr, con.execute(f"SELECT * FROM '{t}'")))
               for (t,) in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        out["schema"] = sorted(map(repr, con.execute("SELECT type, name, sql FROM sqlite_master")))
        con.close()
        return out

    assert content(back) == content(db)
    assert MlflowClient(f"sqlite:///{back}").get_run(runs[2]).data.metrics["train/return"] == -100.0 + 49 / 3
    before = {p: p.stat().st_mtime_ns for p in dump.rglob("*.json")}
    client.log_metric(runs[1], "train/return", 7.0, step=50)
    store.dump_database(db, dump)
    changed = {p for p in dump.rglob("*.json") if p.stat().st_mtime_ns != before.get(p)}
    assert changed == {dump / "runs" / f"{runs[1]}.json"}


def test_git_keeps_every_kind_of_file_a_save_writes():
    """The store's paths are not caught by the ignore rules meant for live stores
    (``runs/``, ``mlruns/``, ``*.png``): a clean clone must have the whole snapshot."""
    import shutil
    import subprocess

    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    paths = ["studies/store/mlflow/schema.json", "studies/store/mlflow/run_columns.json",
             "studies/store/mlflow/runs/0123abcd.json", "studies/store/mlflow/tables/experiments.json",
             "studies/store/optuna.db", "studies/store/live_root.txt",
             "studies/store/mlruns/1/abc/artifacts/evaluation.json", "studies/store/mlruns/1/abc/artifacts/plots/x.png",
             "studies/store/outputs/studies/best/study.json"]
    r = subprocess.run(["git", "check-ignore", "--no-index", *paths], cwd=ROOT, capture_output=True, text=True)
    assert r.stdout.split() == [], f"ignored by git: {r.stdout.split()}"
