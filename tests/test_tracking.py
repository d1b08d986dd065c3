"""A tracking server that is down or goes away, with a real ``mlflow server`` on 127.0.0.1:
absent at the start (one line, exit 2, nothing created), killed and restarted in the
middle of a run (training goes on, no point lost or doubled), and still away at the
end (points and model kept on disk, delivered by ``uavrl train --resume``)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from mlflow_server import MlflowServer, free_port

from uavrl.records.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parent.parent
CAP = 600  # seconds: a generous cap on waiting for an event, not a timing assertion
TINY = [
    "network.actor=[16, 16]", "network.critic=[16, 16]", "training.progress=false", "env.world.max_steps=100",
    "algorithm.learning_starts=200", "evaluation.episodes=4", "evaluation.scenarios=[test_unfamiliar]",
    "training.log_every=100", "training.checkpoint_every=200",
]


def _env(uri: str) -> dict[str, str]:
    # Short MLflow HTTP retries, so the test sees the server come back within seconds;
    # uavrl's own sender keeps retrying after MLflow's retries give up.
    return dict(os.environ, MLFLOW_TRACKING_URI=uri, MLFLOW_DISABLE_TELEMETRY="true", PYTHONUNBUFFERED="1",
                MLFLOW_HTTP_REQUEST_MAX_RETRIES="1", MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR="1")


def _spawn(tmp: Path, uri: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "uavrl.cli", "train", *args], cwd=tmp, env=_env(uri),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _wait(cond, proc: subprocess.Popen | None = None, what: str = "event"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < CAP:
        value = cond()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"training exited before {what}: {proc.stdout.read()[-3000:]}")
        time.sleep(0.2)
    raise TimeoutError(what)


def _checkpoint_frames(tmp: Path) -> int:
    found = list((tmp / "outputs").glob("*/checkpoint.pt"))
    return load_checkpoint(found[0])["state"]["total_frames"] if found else -1


def _log_steps(client: MlflowClient, run_id: str, key: str = "train/stage") -> list[int]:
    return sorted(m.step for m in client.get_metric_history(run_id, key))


def _expected_log_steps(timesteps: int, every: int = 100, batch: int = 8) -> list[int]:
    """The timesteps of the logged points: each batch of ``batch`` UAV steps, a point once
    ``every`` have passed since the last one, and one at the end."""
    steps, last, frames = [], 0, 0
    while frames < timesteps:
        frames += batch
        if frames - last >= every:
            steps.append(frames)
            last = frames
    return steps if steps[-1] == frames else [*steps, frames]


def _run_id(client: MlflowClient) -> str | None:
    exp = client.get_experiment_by_name("uavrl")
    runs = client.search_runs([exp.experiment_id]) if exp else []
    return runs[0].info.run_id if runs else None


def _no_step_twice(client: MlflowClient, run_id: str) -> None:
    for key in client.get_run(run_id).data.metrics:
        steps = Counter(m.step for m in client.get_metric_history(run_id, key))
        assert max(steps.values()) == 1, key


@pytest.mark.parametrize("user", ["", "bob:s3cretpw@"], ids=["plain", "with-password"])
def test_absent_server_fails_at_once_with_one_line_and_creates_nothing(tmp_path, user):
    port = free_port()
    uri = f"http://{user}127.0.0.1:{port}"  # nothing listens there
    r = subprocess.run([sys.executable, "-m", "uavrl.cli", "train", str(ROOT / "recipes" / "quick.yaml"),
                        f"training.output_dir={tmp_path / 'outputs'}"],
                       cwd=tmp_path, env=_env(uri), capture_output=True, text=True,
                       timeout=120)  # a cap: MLflow's own retries would take about 4 minutes
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    shown = f"http://{'bob:***@' if user else ''}127.0.0.1:{port}"
    assert len(lines) == 1 and shown in lines[0] and "does not answer" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and "s3cretpw" not in r.stderr + r.stdout
    assert "refused" in lines[0], lines[0]  # the port refused: the host was read as the host
    assert not list(tmp_path.iterdir())  # no outputs, no store


@pytest.mark.parametrize("command", [
    ["train", "--resume", "0123456789abcdef0123456789abcdef"],
    ["study", str(ROOT / "recipes" / "study-quick.yaml")],
    ["study", str(ROOT / "recipes" / "study-quick.yaml"), "--workers", "2"],
    ["tune", str(ROOT / "recipes" / "tune" / "best-sac.yaml")],
], ids=["resume", "study", "study-workers", "tune"])
def test_absent_server_stops_resume_and_study_the_same_way(tmp_path, monkeypatch, capsys, command):
    from uavrl.cli import main

    uri = f"http://127.0.0.1:{free_port()}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    assert main(command) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and uri in lines[0] and "does not answer" in lines[0]
    assert not list(tmp_path.iterdir())


def _start_run_then_kill_server(tmp_path: Path, timesteps: int, *extra: str):
    """A server, a run against it, and the server SIGKILLed once the run's first point is in."""
    server = MlflowServer(tmp_path / "server").start()
    proc = _spawn(tmp_path, server.url, str(ROOT / "recipes" / "quick.yaml"), *TINY,
                  f"curriculum=[{{scenario: train_open, timesteps: {timesteps}}}]",
                  f"training.output_dir={tmp_path / 'outputs'}", *extra)
    client = MlflowClient(server.url)
    try:
        run_id = _wait(lambda: _run_id(client), proc, "the run")
        _wait(lambda: _log_steps(client, run_id), proc, "a first point")
    except BaseException:
        proc.kill()
        server.stop()
        raise
    server.kill()
    return server, proc, client, run_id


def _complete(client: MlflowClient, run_id: str, timesteps: int) -> None:
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["algorithm.name"] == "sac_v2" and run.data.tags["algorithm"] == "sac_v2"
    assert _log_steps(client, run_id) == _expected_log_steps(timesteps)
    _no_step_twice(client, run_id)
    assert "eval/test_unfamiliar/success_rate" in run.data.metrics
    assert {a.path for a in client.list_artifacts(run_id)} >= {"recipe.yaml", "model"}


@pytest.mark.long
def test_server_killed_and_restarted_mid_run_costs_no_point(tmp_path):
    timesteps = 1600
    server, proc, client, run_id = _start_run_then_kill_server(tmp_path, timesteps)
    try:
        down_at = _checkpoint_frames(tmp_path)
        # Training goes on while the server is away: checkpoints keep coming.
        _wait(lambda: _checkpoint_frames(tmp_path) >= down_at + 400, proc, "training progress with the server down")
        server.start()  # the same port and store
        out, _ = proc.communicate(timeout=CAP)
        assert proc.returncode == 0, out[-3000:]
        assert "unreachable" in out and "is back" in out
        _complete(client, run_id, timesteps)
        assert f"{server.url}/#/experiments/" in out and run_id in out  # the run's URL, not an `mlflow ui` hint
    finally:
        if proc.poll() is None:
            proc.kill()
        server.stop()


@pytest.mark.long
def test_server_still_away_at_the_end_keeps_everything_for_resume(tmp_path):
    timesteps = 800
    server, proc, client, run_id = _start_run_then_kill_server(tmp_path, timesteps, "tracking.drain_timeout=3")
    try:
        out, _ = proc.communicate(timeout=CAP)
        assert proc.returncode == 0, out[-3000:]
        assert "did not answer" in out and "tracking-pending.json" in out
        (folder,) = (tmp_path / "outputs").iterdir()
        assert (folder / "tracking-pending.json").is_file() and (folder / "model.pt").is_file()
        (folder / "training_curves.png").unlink()  # a file gone meanwhile: that artifact alone is dropped
        server.start()
        r = subprocess.run([sys.executable, "-m", "uavrl.cli", "train", "--resume", str(folder)], cwd=tmp_path,
                           env=_env(server.url), capture_output=True, text=True, timeout=CAP)
        assert r.returncode == 0, r.stderr[-3000:]
        assert "artifact dropped" in r.stderr
        assert not (folder / "tracking-pending.json").exists()
        _complete(client, run_id, timesteps)
        assert not client.list_artifacts(run_id, "plots")
    finally:
        if proc.poll() is None:
            proc.kill()
        server.stop()


def test_local_stores_are_not_probed_and_servers_are(monkeypatch):
    """A local store is never asked (there is no server); a server is asked for /health,
    its user info sent as basic auth, not as part of the host."""
    import urllib.request

    from uavrl.records.tracking import TrackingUnavailable, check_tracking_server

    asked = []

    class Answer:
        status = 200

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

    def urlopen(request, timeout):
        asked.append((request.full_url, request.get_header("Authorization")))
        if "down" in request.full_url:
            raise urllib.error.URLError("refused")
        return Answer()

    monkeypatch.setattr(urllib.request, "urlopen", urlopen)
    for uri in ("sqlite:///x.db", "file:///tmp/mlruns", "mlruns"):
        check_tracking_server(uri)
    assert asked == []
    check_tracking_server("http://bob:pw@127.0.0.1:5000/")
    assert asked == [("http://127.0.0.1:5000/health", "Basic Ym9iOnB3")]  # base64 of bob:pw
    with pytest.raises(TrackingUnavailable, match=r"tracking server https://down\.example does not answer \(refused\)"):
        check_tracking_server("https://down.example")


def test_a_new_sqlite_store_gets_its_tables_before_workers_start(tmp_path):
    """``--workers`` makes an SQLite MLflow store's tables in the parent: N workers
    migrating one new file at once crash (alembic's batch copy of a table)."""
    import sqlite3

    from uavrl.records.tracking import prepare_tracking_store

    db = tmp_path / "mlflow.db"
    prepare_tracking_store(f"sqlite:///{db}")
    with sqlite3.connect(db) as con:
        tables = {r[0] for r in con.execute("select name from sqlite_master where type = 'table'")}
    assert {"experiments", "runs", "metrics", "alembic_version"} <= tables
    prepare_tracking_store(f"http://127.0.0.1:{free_port()}")  # a server makes its own: nothing asked


@pytest.mark.long
def test_run_killed_during_an_outage_loses_no_point(tmp_path):
    """The checkpoints written while the server is away carry the undelivered points;
    a resume once it is back sends them, and the run ends with every point once."""
    timesteps = 1200
    server, proc, client, run_id = _start_run_then_kill_server(tmp_path, timesteps)
    try:
        down_at = _checkpoint_frames(tmp_path)
        _wait(lambda: _checkpoint_frames(tmp_path) >= down_at + 400, proc, "checkpoints during the outage")
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        (ckpt,) = (tmp_path / "outputs").glob("*/checkpoint.pt")
        held = load_checkpoint(ckpt)["tracking"]
        assert any(kind == "metrics" for kind, _ in held)  # undelivered points went into the checkpoint
        server.start()
        r = subprocess.run([sys.executable, "-m", "uavrl.cli", "train", "--resume", run_id], cwd=tmp_path,
                           env=_env(server.url), capture_output=True, text=True, timeout=CAP)
        assert r.returncode == 0, r.stderr[-3000:]
        _complete(client, run_id, timesteps)
    finally:
        if proc.poll() is None:
            proc.kill()
        server.stop()


def test_a_tracking_uri_with_a_password_is_never_stored_or_shown(tmp_path):
    """A run on a server reached as ``http://user:password@host``: it trains and logs, and
    the password is in no param, tag, the recipe artifact or the output."""
    import json

    import yaml

    server = MlflowServer(tmp_path / "server").start()
    try:
        uri = server.url.replace("http://", "http://bob:s3cretpw@")
        r = subprocess.run([sys.executable, "-m", "uavrl.cli", "train", str(ROOT / "recipes" / "quick.yaml"), *TINY,
                            "curriculum.0.timesteps=200", "curriculum.1.timesteps=200", f"tracking.tracking_uri={uri}"],
                           cwd=tmp_path, env=_env("sqlite:///unused.db"), capture_output=True, text=True, timeout=CAP)
        assert r.returncode == 0, r.stderr[-3000:]
        assert "s3cretpw" not in r.stdout + r.stderr
        client = MlflowClient(server.url)
        run = client.get_run(_run_id(client))
        assert run.data.params["tracking.tracking_uri"] == server.url.replace("http://", "http://bob:***@")
        assert not [k for k, v in {**run.data.params, **run.data.tags}.items() if "s3cretpw" in v]
        recipe = yaml.safe_load(Path(client.download_artifacts(run.info.run_id, "recipe.yaml", str(tmp_path))).read_text())
        assert "s3cretpw" not in json.dumps(recipe)
    finally:
        server.stop()
