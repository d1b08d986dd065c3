"""Training for real: learning, all three algorithms, MLflow, resume after SIGKILL, Ctrl-C,
NaN guard, reproducibility, and tracking against a real mlflow server."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from uavrl.evaluate import evaluate_policy
from uavrl.recipes import load_recipe
from uavrl.train import NonFiniteLoss, train

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "recipes" / "quick.yaml"
SMALL = [
    "network.actor=[32, 32]",
    "network.critic=[32, 32]",
    "training.progress=false",
    "evaluation.episodes=20",
    "evaluation.scenarios=[test_unfamiliar]",
    "env.world.max_steps=100",  # short episodes: every UAV finishes some within a tiny run
    "training.log_every=200",
]


def small(tmp_path, *overrides, steps=(600, 300)):
    return load_recipe(
        QUICK,
        [*SMALL, f"curriculum.0.timesteps={steps[0]}", f"curriculum.1.timesteps={steps[1]}",
         "algorithm.learning_starts=200", f"training.output_dir={tmp_path / 'outputs'}",
         f"tracking.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}", *overrides],
    )


def test_sac_learns_the_open_map(tmp_path):
    recipe = load_recipe(
        QUICK,
        ["training.progress=false", "tracking.enabled=false", f"training.output_dir={tmp_path}",
         "curriculum=[{scenario: train_open, timesteps: 4000}]", "evaluation.scenarios=[]"],
    )
    torch.manual_seed(0)
    from uavrl.algos import make_algorithm
    from uavrl.stack import make_env

    untrained = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")
    before = evaluate_policy(untrained.actor, "train_open", episodes=100, seed=1)["success_rate"]
    result = train(recipe)
    from uavrl.checkpoint import load_checkpoint

    trained = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")
    trained.actor.load_state_dict(load_checkpoint(result.output_dir / "model.pt")["actor"])
    after = evaluate_policy(trained.actor, "train_open", episodes=100, seed=1)["success_rate"]
    assert before <= 0.2
    assert after >= 0.6, (before, after)


@pytest.mark.parametrize("algo", ["sac", "sac_v2", "td3", "ppo"])
def test_each_algorithm_trains_and_is_tracked(tmp_path, algo):
    recipe = small(tmp_path, f"algorithm.name={algo}", "algorithm.ppo.frames_per_batch=256", "algorithm.ppo.epochs=2")
    result = train(recipe)
    assert result.total_frames == 904 if algo != "ppo" else result.total_frames >= 900
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = client.get_run(result.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["algorithm.name"] == algo and run.data.params["network.actor"] == "[32, 32]"
    assert run.data.tags["algorithm"] == algo and run.data.tags["seed"] == "0"
    assert "git_commit" in run.data.tags and run.data.tags["stage"].startswith("1:")
    assert "train/success_rate_ma50" in run.data.metrics and "perf/steps_per_second" in run.data.metrics
    assert any(k.startswith("loss/") for k in run.data.metrics)
    assert "eval/test_unfamiliar/success_rate" in run.data.metrics
    history = client.get_metric_history(result.run_id, "perf/steps_per_second")
    assert [m.step for m in history] == sorted(m.step for m in history) and len(history) >= 1
    artifacts = {a.path for a in client.list_artifacts(result.run_id)}
    assert {"recipe.yaml", "model"} <= artifacts
    assert any(a.path.endswith(".png") for a in client.list_artifacts(result.run_id, "plots")) or algo == "ppo"


def test_same_seed_same_result_bit_for_bit(tmp_path):
    a = train(small(tmp_path / "a", "tracking.enabled=false"))
    b = train(small(tmp_path / "b", "tracking.enabled=false"))
    from uavrl.checkpoint import load_checkpoint

    ma, mb = (load_checkpoint(r.output_dir / "model.pt")["actor"] for r in (a, b))
    assert all(torch.equal(ma[k], mb[k]) for k in ma)
    def numbers(r):  # timings differ between runs; NaN (no success) equals NaN
        return {k: ("nan" if isinstance(v, float) and v != v else v) for k, v in r.items() if "seconds" not in k}

    assert numbers(a.evaluation["test_unfamiliar"]) == numbers(b.evaluation["test_unfamiliar"])


def test_nan_loss_stops_with_failed_run_and_keeps_checkpoint(tmp_path, monkeypatch):
    from uavrl.algos.sac import SAC

    real = SAC.update
    calls = {"n": 0}

    def poisoned(self, batch):
        calls["n"] += 1
        m = real(self, batch)
        if calls["n"] > 150:
            m["loss_qvalue"] = torch.tensor(float("nan"))
        return m

    monkeypatch.setattr(SAC, "update", poisoned)
    recipe = small(tmp_path, "training.checkpoint_every=200")
    with pytest.raises(NonFiniteLoss, match="loss_qvalue became nan"):
        train(recipe)
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("uavrl").experiment_id])
    assert run.info.status == "FAILED"
    from uavrl.checkpoint import load_checkpoint

    ckpt = load_checkpoint(run.data.tags["uavrl.checkpoint"])
    assert 0 < ckpt["state"]["total_frames"] < 900


def _spawn(args, tmp_path):
    env = dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true", PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "uavrl.cli", "train", *args], cwd=tmp_path, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )


def _wait_checkpoint_frames(path: Path, frames: int, proc, timeout=120):
    from uavrl.checkpoint import load_checkpoint

    t0 = time.time()
    while time.time() - t0 < timeout:
        assert proc.poll() is None, proc.stdout.read()
        if path.exists():
            try:
                if load_checkpoint(path)["state"]["total_frames"] >= frames:
                    return
            except Exception:  # noqa: BLE001 - being replaced right now
                pass
        time.sleep(0.2)
    raise TimeoutError


def _overrides(tmp_path, steps):
    return [*SMALL, f"curriculum.0.timesteps={steps[0]}", f"curriculum.1.timesteps={steps[1]}",
            "algorithm.learning_starts=200", "training.checkpoint_every=400", "evaluation.episodes=5",
            f"training.output_dir={tmp_path / 'outputs'}", f"tracking.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}"]


def test_sigkill_then_resume_same_run_same_timesteps(tmp_path):
    steps = (1200, 800)
    proc = _spawn([str(QUICK), *_overrides(tmp_path, steps)], tmp_path)
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    t0 = time.time()
    while True:
        exp = client.get_experiment_by_name("uavrl") if (tmp_path / "mlflow.db").exists() else None
        runs = client.search_runs([exp.experiment_id]) if exp else []
        if runs and "uavrl.checkpoint" in runs[0].data.tags:
            break
        assert time.time() - t0 < 60 and proc.poll() is None
        time.sleep(0.2)
    run_id = runs[0].info.run_id
    ckpt = Path(client.get_run(run_id).data.tags["uavrl.checkpoint"])
    _wait_checkpoint_frames(ckpt, 800, proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    r = subprocess.run(
        [sys.executable, "-m", "uavrl.cli", "train", "--resume", run_id],
        cwd=tmp_path, capture_output=True, text=True, env=dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true"),
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "finished 2000 timesteps" in r.stdout
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert len(client.search_runs([runs[0].info.experiment_id])) == 1
    steps_logged = [m.step for m in client.get_metric_history(run_id, "perf/steps_per_second")]
    assert max(steps_logged) == 2000 and min(steps_logged) <= 800


def test_ctrl_c_writes_checkpoint_and_marks_run_killed(tmp_path):
    proc = _spawn([str(QUICK), *_overrides(tmp_path, (4000, 800))], tmp_path)
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    ckpt = None
    t0 = time.time()
    while ckpt is None:
        exp = client.get_experiment_by_name("uavrl") if (tmp_path / "mlflow.db").exists() else None
        runs = client.search_runs([exp.experiment_id]) if exp else []
        if runs and "uavrl.checkpoint" in runs[0].data.tags:
            ckpt = Path(runs[0].data.tags["uavrl.checkpoint"])
        assert time.time() - t0 < 60
        time.sleep(0.2)
    _wait_checkpoint_frames(ckpt, 400, proc)
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out[-2000:]
    assert "resume with: uavrl train --resume" in out
    assert client.get_run(runs[0].info.run_id).info.status == "KILLED"
    from uavrl.checkpoint import load_checkpoint

    assert load_checkpoint(ckpt)["state"]["total_frames"] >= 400
    assert not list(ckpt.parent.glob(".*tmp*"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mlflow_server(tmp_path):
    port = _free_port()
    env = dict(os.environ, MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false", MLFLOW_DISABLE_TELEMETRY="true")
    env.pop("MLFLOW_TRACKING_URI", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
         "--backend-store-uri", f"sqlite:///{tmp_path / 'server.db'}", "--artifacts-destination", str(tmp_path / "artifacts")],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    import urllib.request

    url = f"http://127.0.0.1:{port}"
    t0 = time.time()
    while True:
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=1) as r:
                if r.status == 200:
                    break
        except OSError:
            pass
        if time.time() - t0 > 90 or proc.poll() is not None:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("mlflow server did not start")
        time.sleep(0.5)
    yield url
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)


def test_tracking_against_a_real_mlflow_server(tmp_path, mlflow_server, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_server)
    recipe = load_recipe(
        QUICK,
        [*SMALL, "curriculum.0.timesteps=800", "curriculum.1.timesteps=200", "algorithm.learning_starts=200",
         f"training.output_dir={tmp_path / 'outputs'}", "evaluation.episodes=5"],
    )
    result = train(recipe)
    client = MlflowClient(mlflow_server)
    run = client.get_run(result.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["algorithm.name"] == "sac_v2"
    assert "train/return_ma50" in run.data.metrics
    assert {"recipe.yaml", "model"} <= {a.path for a in client.list_artifacts(result.run_id)}


@pytest.mark.cuda
def test_training_on_cuda(tmp_path, cuda_device):
    result = train(small(tmp_path, "training.device=cuda", "tracking.enabled=false"))
    assert result.total_frames == 904
