"""A resumed run is the same run: SIGKILL at a random moment, ``uavrl train --resume``,
then bit-identical weights and the same metric history as a run left alone, each
(metric, step) in MLflow once. Real subprocesses, a real SQLite store."""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from uavrl.records.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parent.parent
CAP = 600  # seconds: a generous cap on waits for events, not a timing assertion
# Wall-clock values (these, and eval/*/seconds_*) differ between any two runs; they are
# checked for "once per step" only.
TIMING = ("perf/", "time/")


def _args(tmp: Path, recipe: str, extra: list[str]) -> list[str]:
    return [
        str(ROOT / "recipes" / recipe),
        "training.progress=false",
        f"training.output_dir={tmp / 'outputs'}",
        f"tracking.tracking_uri=sqlite:///{tmp / 'mlflow.db'}",
        *extra,
    ]


def _env() -> dict[str, str]:
    return dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true", PYTHONUNBUFFERED="1")


def _train(tmp: Path, args: list[str]) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "uavrl.cli", "train", *args], cwd=tmp, env=_env(),
                       capture_output=True, text=True, timeout=CAP)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def _train_here(tmp: Path, recipe: str, extra: list[str]) -> None:
    """The run left alone, in this process (the same code as ``uavrl train``)."""
    from uavrl.config.recipes import load_recipe
    from uavrl.learning.train import train

    train(load_recipe(ROOT / "recipes" / recipe, _args(tmp, recipe, extra)[1:]))


def _only_run(client: MlflowClient):
    exp = client.get_experiment_by_name("uavrl")
    (run,) = client.search_runs([exp.experiment_id])
    return run


def _history(client: MlflowClient, run_id: str) -> dict[str, list[tuple[int, float]]]:
    run = client.get_run(run_id)
    return {k: sorted((m.step, m.value) for m in client.get_metric_history(run_id, k)) for k in run.data.metrics}


def _wait_for_step(client: MlflowClient, db: Path, step: int, proc: subprocess.Popen) -> str:
    """Block until the run has logged ``train/stage`` at ``step`` or later; its run id."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < CAP:
        assert proc.poll() is None, proc.stdout.read()[-3000:]
        if db.exists():
            exp = client.get_experiment_by_name("uavrl")
            runs = client.search_runs([exp.experiment_id]) if exp else []
            if runs:
                hist = client.get_metric_history(runs[0].info.run_id, "train/stage")
                if hist and max(m.step for m in hist) >= step:
                    return runs[0].info.run_id
        time.sleep(0.1)
    raise TimeoutError(f"no point at step {step} within {CAP} s")


def _wait_for_checkpoint(tmp: Path, frames: int, proc: subprocess.Popen) -> None:
    """Block until the run's checkpoint holds ``frames`` timesteps or more."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < CAP:
        assert proc.poll() is None, proc.stdout.read()[-3000:]
        found = list((tmp / "outputs").glob("*/checkpoint.pt"))
        if found and load_checkpoint(found[0])["state"]["total_frames"] >= frames:
            return
        time.sleep(0.05)
    raise TimeoutError(f"no checkpoint at {frames} within {CAP} s")


def _kill_and_resume(tmp: Path, args: list[str], kill: tuple[str, int], total: int,
                     elsewhere: bool = False) -> tuple[str, MlflowClient]:
    """SIGKILL the run once it has logged a point at ``kill[1]`` (``("point", step)``)
    or written a checkpoint there (``("checkpoint", step)``), then resume it; with
    ``elsewhere``, as another machine would: the run's folder gone, from another working
    folder, with nothing but the tracking store (the checkpoint comes from its artifacts)."""
    tmp.mkdir(parents=True, exist_ok=True)
    # The store made before the run starts: a client opening a new SQLite store creates
    # its tables, and two processes doing so at once can collide (one of them fails).
    client = MlflowClient(f"sqlite:///{tmp / 'mlflow.db'}")
    client.search_experiments()
    proc = subprocess.Popen([sys.executable, "-m", "uavrl.cli", "train", *args], cwd=tmp, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        if kill[0] == "point":
            _wait_for_step(client, tmp / "mlflow.db", kill[1], proc)
        else:
            _wait_for_checkpoint(tmp, kill[1], proc)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    run_id = _only_run(client).info.run_id
    ckpt = load_checkpoint(client.get_run(run_id).data.tags["uavrl.checkpoint"])
    assert ckpt["state"]["total_frames"] < total, "killed after the end: nothing to resume"
    if not elsewhere:
        _train(tmp, ["--resume", run_id])
        return run_id, client
    shutil.rmtree(tmp / "outputs")
    (tmp / "elsewhere").mkdir()
    r = subprocess.run([sys.executable, "-m", "uavrl.cli", "train", "--resume", run_id], cwd=tmp / "elsewhere",
                       env=dict(_env(), MLFLOW_TRACKING_URI=f"sqlite:///{tmp / 'mlflow.db'}"),
                       capture_output=True, text=True, timeout=CAP)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "checkpoint fetched from run" in r.stderr
    assert client.get_run(run_id).data.tags["uavrl.checkpoint"].startswith(str(tmp / "elsewhere" / "outputs"))
    return run_id, client


def _same_run(a: Path, b: Path, run_a: str, run_b: str, client_a: MlflowClient, client_b: MlflowClient) -> None:
    out_b = b / "elsewhere" / "outputs" if (b / "elsewhere").is_dir() else b / "outputs"
    wa = load_checkpoint(next((a / "outputs").iterdir()) / "model.pt")["actor"]
    wb = load_checkpoint(next(out_b.iterdir()) / "model.pt")["actor"]
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa), "weights differ"
    ca = load_checkpoint(next((a / "outputs").iterdir()) / "checkpoint.pt")["algorithm"]["loss"]
    cb = load_checkpoint(next(out_b.iterdir()) / "checkpoint.pt")["algorithm"]["loss"]
    assert all(torch.equal(ca[k], cb[k]) for k in ca), "critics, targets or temperature differ"
    ha, hb = _history(client_a, run_a), _history(client_b, run_b)
    assert ha.keys() == hb.keys()
    for key, points in hb.items():
        steps = Counter(s for s, _ in points)
        assert max(steps.values()) == 1, f"{key}: steps logged twice: {[s for s, c in steps.items() if c > 1]}"
        assert [s for s, _ in points] == [s for s, _ in ha[key]], key
        if not key.startswith(TIMING) and "seconds" not in key:
            assert points == ha[key], f"{key}: values differ from the run left alone"
    assert client_b.get_run(run_b).info.status == "FINISHED"


CASES = {
    # The reviewer's case, shrunk to CI size: two stages, killed between two checkpoints.
    # SAC: checkpoints at 304, 400 (stage end), 704, 1000 (end); points every 104
    # timesteps and at 400: killed as the checkpoint at 704 lands, between the points at
    # 608 and 712 (the losses of 608-704 are in the checkpoint, the rest is done again).
    # Policy selection every 200 timesteps of stage 2 (at 600, 800, 1000): the best actor
    # of 600 is in the checkpoint, and the run's final policy is the same either way.
    # 3-step returns: the steps held back for their future are in the checkpoint too.
    "sac": ("quick.yaml", ["algorithm.n_steps=3", "network.actor=[16, 16]", "network.critic=[16, 16]", "env.world.max_steps=100",
                           "curriculum.0.timesteps=400", "curriculum.1.timesteps=600", "algorithm.learning_starts=200",
                           "training.checkpoint_every=300", "training.log_every=100",
                           "training.select.every=200", "training.select.episodes=8",
                           "evaluation.episodes=5", "evaluation.scenarios=[test_unfamiliar]"], ("checkpoint", 704), 1000),
    # PPO: checkpoints at 512 (stage end), 1280, 1536 (end); a point every 256: killed
    # once the point at 768 is in MLflow (the points after 512 come again, each logged once).
    "ppo": ("quick-ppo.yaml", ["network.actor=[16, 16]", "network.critic=[16, 16]", "env.world.max_steps=100",
                               "curriculum.0.timesteps=512", "curriculum.1.timesteps=1024",
                               "algorithm.ppo.frames_per_batch=256", "algorithm.ppo.epochs=2",
                               "training.checkpoint_every=700", "training.log_every=256",
                               "evaluation.episodes=5", "evaluation.scenarios=[test_unfamiliar]"], ("point", 768), 1536),
}


@pytest.mark.long
@pytest.mark.parametrize("case", sorted(CASES))
def test_sigkill_then_resume_is_the_same_run(tmp_path, case):
    recipe, extra, kill, total = CASES[case]
    a, b = tmp_path / "left_alone", tmp_path / "killed"
    a.mkdir()
    _train_here(a, recipe, extra)
    client_a = MlflowClient(f"sqlite:///{a / 'mlflow.db'}")
    run_a = _only_run(client_a).info.run_id
    # SAC resumes as another machine would (its folder gone, the checkpoint from MLflow's
    # artifacts); PPO on the same disk.
    elsewhere = case == "sac"
    args = _args(b, recipe, extra)
    if elsewhere:
        args = [x if not x.startswith("training.output_dir=") else "training.output_dir=outputs" for x in args]
    run_b, client_b = _kill_and_resume(b, args, kill, total, elsewhere=elsewhere)
    _same_run(a, b, run_a, run_b, client_a, client_b)


def test_resume_without_a_checkpointed_buffer_waits_learning_starts_again(tmp_path, monkeypatch):
    import uavrl.learning.stopping as stopping
    import uavrl.learning.train as tr
    from uavrl.config.recipes import load_recipe

    recipe = load_recipe(ROOT / "recipes" / "quick.yaml", [
        "network.actor=[16, 16]", "network.critic=[16, 16]", "training.progress=false", "tracking.enabled=false",
        f"training.output_dir={tmp_path}", "curriculum=[{scenario: train_open, timesteps: 1000}]",
        "evaluation.scenarios=[]", "algorithm.learning_starts=400", "training.checkpoint_buffer=false",
        "training.checkpoint_every=100000", "algorithm.updates_per_step=1.0",
    ])
    real_record = tr.record_episodes

    def stop_at_400(batch, state):  # as a Ctrl-C would, at timestep 400
        real_record(batch, state)
        if state.total_frames == 400:
            stopping.STOP["requested"] = True

    monkeypatch.setattr(tr, "record_episodes", stop_at_400)
    with pytest.raises(SystemExit) as stopped:
        tr.train(recipe)
    assert stopped.value.code == 130
    (out,) = tmp_path.iterdir()
    ckpt = load_checkpoint(out / "checkpoint.pt")
    assert ckpt["state"]["total_frames"] == 400 and ckpt["buffer"] is None
    monkeypatch.setattr(tr, "record_episodes", real_record)

    update_frames = []
    real_learn = tr.ReplayLearner.updates

    def learn(self, batch):
        for m in real_learn(self, batch):
            update_frames.append(self.state.total_frames)
            yield m

    monkeypatch.setattr(tr.ReplayLearner, "updates", learn)
    result = tr.train(None, resume=out)
    assert result.total_frames == 1000
    # No update until the empty buffer has refilled learning_starts transitions; without
    # the warm-up the first would come once it holds a batch (256), at 656.
    first = 400 + 400
    assert min(update_frames) == first
    assert len(update_frames) == 8 * len(range(first, 1001, 8))  # 8 UAVs, one update per timestep


def test_training_seconds_add_up_over_resumes_and_leave_out_the_evaluation(tmp_path, monkeypatch):
    """The run's ``uavrl.train_seconds`` on a clock this test drives: 10 s per env made
    (setup counts), 100 s per collected batch, a million per evaluation (which must not
    count). Stopped in training, resumed, stopped again in the final evaluation, resumed:
    each process's training up to its last checkpoint, summed."""
    import types

    import uavrl.evaluation.evaluate as ev
    import uavrl.learning.stopping as stopping
    import uavrl.learning.train as tr
    from uavrl.config.recipes import load_recipe

    clock = types.SimpleNamespace(now=0.0, stop_at=None, stop_in_evaluation=False)
    import uavrl.learning.run_end as run_end
    import uavrl.learning.run_state as run_state

    monkeypatch.setattr(run_state, "time", types.SimpleNamespace(perf_counter=lambda: clock.now))
    real_record, real_evaluate, real_env = tr.record_episodes, ev.evaluate_policy, tr.make_train_env

    def record(batch, state):  # 8 UAVs: one batch is 8 timesteps
        clock.now += 100.0
        real_record(batch, state)
        if state.total_frames == clock.stop_at:
            stopping.STOP["requested"] = True  # as a Ctrl-C would

    def evaluate(*args, **kwargs):
        clock.now += 1e6
        if clock.stop_in_evaluation:
            stopping.STOP["requested"] = True
        return real_evaluate(*args, **kwargs)

    def make_env(*args, **kwargs):
        clock.now += 10.0
        return real_env(*args, **kwargs)

    monkeypatch.setattr(run_end, "evaluate_policy", evaluate)
    monkeypatch.setattr(tr, "record_episodes", record)
    monkeypatch.setattr(tr, "make_train_env", make_env)
    recipe = load_recipe(ROOT / "recipes" / "quick.yaml", [
        "network.actor=[16, 16]", "network.critic=[16, 16]", "training.progress=false",
        f"tracking.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}", f"training.output_dir={tmp_path / 'out'}",
        "curriculum=[{scenario: train_open, timesteps: 1000}]", "evaluation.scenarios=[test_unfamiliar]",
        "evaluation.episodes=2", "training.checkpoint_every=100000", "training.log_every=200",
    ])
    clock.stop_at = 400
    with pytest.raises(SystemExit):
        tr.train(recipe)
    (out,) = (tmp_path / "out").iterdir()

    def seconds() -> float:
        return load_checkpoint(out / "checkpoint.pt")["state"]["train_seconds"]

    # two envs made (the probe for the specs, the stage's), 50 batches
    assert seconds() == 2 * 10 + 50 * 100.0
    clock.stop_at, clock.stop_in_evaluation = None, True
    with pytest.raises(SystemExit):
        tr.train(None, resume=out)
    first_two = 2 * 10 + 50 * 100.0 + 2 * 10 + 75 * 100.0
    assert seconds() == first_two  # the end-of-stage checkpoint: the evaluation is not in it
    clock.stop_in_evaluation = False
    result = tr.train(None, resume=out)
    assert result.train_seconds == first_two + 10  # the last process made its probe env, then trained no more
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert client.get_run(result.run_id).data.tags["uavrl.train_seconds"] == f"{first_two + 10:.1f}"
    points = sorted(client.get_metric_history(result.run_id, "perf/train_seconds"), key=lambda m: m.step)
    assert [m.value for m in points] == sorted(m.value for m in points) and points[-1].value <= first_two
    assert seconds() == first_two + 10  # the complete run's checkpoint


def test_a_run_resumed_from_a_checkpoint_without_its_clock_has_no_training_time(tmp_path, monkeypatch):
    import uavrl.learning.stopping as stopping
    import uavrl.learning.train as tr
    from uavrl.config.recipes import load_recipe
    from uavrl.records.checkpoint import save_checkpoint

    recipe = load_recipe(ROOT / "recipes" / "quick.yaml", [
        "network.actor=[16, 16]", "network.critic=[16, 16]", "training.progress=false",
        f"tracking.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}", f"training.output_dir={tmp_path / 'out'}",
        "curriculum=[{scenario: train_open, timesteps: 600}]", "evaluation.scenarios=[]",
        "training.checkpoint_every=100000", "training.log_every=200",
    ])
    real_record = tr.record_episodes

    def stop_at_400(batch, state):
        real_record(batch, state)
        if state.total_frames == 400:
            stopping.STOP["requested"] = True

    monkeypatch.setattr(tr, "record_episodes", stop_at_400)
    with pytest.raises(SystemExit):
        tr.train(recipe)
    monkeypatch.setattr(tr, "record_episodes", real_record)
    (out,) = (tmp_path / "out").iterdir()
    ckpt = load_checkpoint(out / "checkpoint.pt")
    del ckpt["state"]["train_seconds"]  # as an older uavrl wrote it
    save_checkpoint(ckpt, out / "checkpoint.pt")
    result = tr.train(None, resume=out)
    assert math.isnan(result.train_seconds)
    run = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}").get_run(result.run_id)
    assert "uavrl.train_seconds" not in run.data.tags
    assert load_checkpoint(out / "checkpoint.pt")["state"]["train_seconds"] is None
