"""Training for real: learning, all three algorithms, MLflow, resume after SIGKILL, Ctrl-C,
NaN guard, reproducibility (a real mlflow server: tests/test_tracking.py)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from uavrl.config.recipes import load_recipe
from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_policy
from uavrl.learning.train import NonFiniteLoss, train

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


@pytest.mark.long
def test_sac_learns_the_open_map(tmp_path):
    recipe = load_recipe(
        QUICK,
        ["training.progress=false", "tracking.enabled=false", f"training.output_dir={tmp_path}",
         "curriculum=[{scenario: train_open, timesteps: 4000}]", "evaluation.scenarios=[]"],
    )
    torch.manual_seed(0)
    from uavrl.learning.algos import make_algorithm
    from uavrl.world.stack import make_env

    untrained = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")
    before = evaluate_policy(untrained.actor, "train_open", EvaluationRequest(episodes=100, seed=1))["success_rate"]
    result = train(recipe)
    from uavrl.records.checkpoint import load_checkpoint

    trained = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")
    trained.actor.load_state_dict(load_checkpoint(result.output_dir / "model.pt")["actor"])
    after = evaluate_policy(trained.actor, "train_open", EvaluationRequest(episodes=100, seed=1))["success_rate"]
    assert before <= 0.2
    assert after >= 0.6, (before, after)


@pytest.mark.parametrize("algo", ["sac", "sac_v2", "td3", "ppo"])
def test_each_algorithm_trains_and_is_tracked(tmp_path, algo):
    recipe = small(tmp_path, f"algorithm.name={algo}", "algorithm.ppo.frames_per_batch=256", "algorithm.ppo.epochs=2")
    t0 = time.perf_counter()
    result = train(recipe)
    wall = time.perf_counter() - t0
    assert result.total_frames == 904 if algo != "ppo" else result.total_frames >= 900
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = client.get_run(result.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["algorithm.name"] == algo and run.data.params["network.actor"] == "[32, 32]"
    assert run.data.tags["algorithm"] == algo and run.data.tags["seed"] == "0"
    assert "git_commit" in run.data.tags and run.data.tags["stage"].startswith("1:")
    assert "train/success_rate_ma50" in run.data.metrics and "perf/steps_per_second" in run.data.metrics
    # The training's wall clock: at every point, and the run's tag once training is over;
    # it holds every timed section and is less than the call (which evaluated too).
    tag = float(run.data.tags["uavrl.train_seconds"])
    sections = sum(m.value for name in ("collect", "buffer", "update", "log", "checkpoint")
                   for m in client.get_metric_history(result.run_id, f"time/{name}"))
    assert sections <= tag + 0.05 and tag < wall and abs(tag - result.train_seconds) <= 0.05
    assert 0 < run.data.metrics["perf/train_seconds"] <= tag + 0.05
    # The result's own split of those seconds: every logged interval's sections, summed,
    # and the updates made: off-policy, 0.5 a timestep from the batch of env steps
    # that fills the buffer to a batch (past learning_starts, 200).
    spent = result.section_seconds
    assert spent["update"] > 0 and spent["collect"] > 0
    assert sections <= sum(spent.values()) <= result.train_seconds + 0.05
    first = recipe.algorithm.batch_size - recipe.env.num_envs  # timesteps in the buffer before that batch
    assert result.updates == (int((904 - first) * recipe.algorithm.updates_per_step) if algo != "ppo"
                              else result.total_frames // 256 * 2 * (256 // recipe.algorithm.batch_size))  # PPO: 2 epochs of each rollout
    # Where the time goes: TorchRL's timeit sections, seconds per logged interval.
    assert {"time/collect", "time/update", "time/log"} <= set(run.data.metrics)
    assert ("time/buffer" in run.data.metrics) == (algo != "ppo")
    assert any(k.startswith("loss/") for k in run.data.metrics)
    assert "eval/test_unfamiliar/success_rate" in run.data.metrics
    history = client.get_metric_history(result.run_id, "perf/steps_per_second")
    assert [m.step for m in history] == sorted(m.step for m in history) and len(history) >= 1
    artifacts = {a.path for a in client.list_artifacts(result.run_id)}
    assert {"recipe.yaml", "model", "checkpoint"} <= artifacts
    assert [a.path for a in client.list_artifacts(result.run_id, "checkpoint")] == ["checkpoint/checkpoint.pt"]
    assert any(a.path.endswith(".png") for a in client.list_artifacts(result.run_id, "plots")) or algo == "ppo"
    # The model and the checkpoint each stand alone: the actor from its saved config, the
    # weights of the one trained, built with no env and no algorithm.
    from uavrl.learning.policies import load_policy
    from uavrl.records.checkpoint import load_checkpoint

    model = load_checkpoint(result.output_dir / "model.pt")
    assert model["policy"] == {**load_checkpoint(result.output_dir / "checkpoint.pt")["policy"]}
    assert model["policy"]["observation_size"] == 33 and model["policy"]["input_class"] == "local"
    assert model["policy"]["kind"] == ("deterministic" if algo == "td3" else "tanh_normal")
    for f in ("model.pt", "checkpoint.pt"):
        actor, _ = load_policy(result.output_dir / f)
        assert all(torch.equal(v, model["actor"][k]) for k, v in actor.state_dict().items())


def test_progress_bar_names_each_stage(tmp_path, capsys):
    train(small(tmp_path, "tracking.enabled=false", "training.progress=true"))
    err = capsys.readouterr().err
    assert "open 1/2" in err and "obstacles 2/2" in err
    assert "600/600" in err and "304/304" in err  # each bar counts its own stage (to a whole batch)


def test_same_seed_same_result_bit_for_bit(tmp_path):
    a = train(small(tmp_path / "a", "tracking.enabled=false"))
    b = train(small(tmp_path / "b", "tracking.enabled=false"))
    from uavrl.records.checkpoint import load_checkpoint

    ma, mb = (load_checkpoint(r.output_dir / "model.pt")["actor"] for r in (a, b))
    assert all(torch.equal(ma[k], mb[k]) for k in ma)
    def numbers(r):  # timings differ between runs; NaN (no success) equals NaN
        return {k: ("nan" if isinstance(v, float) and v != v else v) for k, v in r.items() if "seconds" not in k}

    assert numbers(a.evaluation["test_unfamiliar"]) == numbers(b.evaluation["test_unfamiliar"])


def test_nan_loss_stops_with_failed_run_and_keeps_checkpoint(tmp_path, monkeypatch):
    from uavrl.learning.algos.sac import SAC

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
    from uavrl.records.checkpoint import load_checkpoint

    ckpt = load_checkpoint(run.data.tags["uavrl.checkpoint"])
    assert 0 < ckpt["state"]["total_frames"] < 900


def _spawn(args, tmp_path):
    env = dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true", PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "uavrl.cli", "train", *args], cwd=tmp_path, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )


CAP = 600  # seconds: a generous cap on waiting for an event, not a timing assertion


def _wait_checkpoint_frames(path: Path, frames: int, proc) -> None:
    from uavrl.records.checkpoint import load_checkpoint

    t0 = time.monotonic()
    while time.monotonic() - t0 < CAP:
        assert proc.poll() is None, proc.stdout.read()
        if path.exists() and load_checkpoint(path)["state"]["total_frames"] >= frames:
            return  # (written by rename: never seen half-written)
        time.sleep(0.2)
    raise TimeoutError(f"no checkpoint at {frames} timesteps within {CAP} s")


def _overrides(tmp_path, steps):
    return [*SMALL, f"curriculum.0.timesteps={steps[0]}", f"curriculum.1.timesteps={steps[1]}",
            "algorithm.learning_starts=200", "training.checkpoint_every=400", "evaluation.episodes=5",
            f"training.output_dir={tmp_path / 'outputs'}", f"tracking.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}"]


def _has_a_run(db: Path) -> bool:
    """The store exists with its tables and a run, read without MLflow: an MLflow client
    opened on a store that the training process is still creating would create its
    tables too, and one of the two would fail."""
    import sqlite3

    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            return con.execute("SELECT count(*) FROM runs").fetchone()[0] > 0
        finally:
            con.close()
    except sqlite3.Error:
        return False


def _checkpoint_of_first_run(tmp_path, proc) -> tuple[str, Path]:
    client = None
    t0 = time.monotonic()
    while time.monotonic() - t0 < CAP:
        assert proc.poll() is None, proc.stdout.read()
        if client is None and _has_a_run(tmp_path / "mlflow.db"):
            client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
        exp = client.get_experiment_by_name("uavrl") if client else None
        runs = client.search_runs([exp.experiment_id]) if exp else []
        if runs and "uavrl.checkpoint" in runs[0].data.tags:
            return runs[0].info.run_id, Path(runs[0].data.tags["uavrl.checkpoint"])
        time.sleep(0.2)
    raise TimeoutError


@pytest.mark.long
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_writes_checkpoint_and_marks_run_killed(tmp_path, sig):
    proc = _spawn([str(QUICK), *_overrides(tmp_path, (4000, 800))], tmp_path)
    run_id, ckpt = _checkpoint_of_first_run(tmp_path, proc)
    _wait_checkpoint_frames(ckpt, 400, proc)
    os.killpg(proc.pid, sig)
    out, _ = proc.communicate(timeout=CAP)
    assert proc.returncode == 130, out[-2000:]
    assert "resume with: uavrl train --resume" in out
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert client.get_run(run_id).info.status == "KILLED"
    from uavrl.records.checkpoint import load_checkpoint

    state = load_checkpoint(ckpt)
    assert state["state"]["total_frames"] >= 400 and state["stage_state"] is not None
    assert not list(ckpt.parent.glob(".*tmp*"))


def test_second_ctrl_c_during_the_checkpoint_write_leaves_a_whole_checkpoint(tmp_path, monkeypatch):
    """Two Ctrl-C while a checkpoint is being written: the write completes, the run
    stops at once (no second, mid-batch checkpoint), and resuming from that file
    ends where a run left alone does, weight for weight."""
    import uavrl.learning.train as tr
    from uavrl.records.checkpoint import load_checkpoint

    def recipe(where):
        return small(where, "tracking.enabled=false", "training.checkpoint_every=400", "evaluation.scenarios=[]")

    alone = train(recipe(tmp_path / "alone"))
    real_save = tr.save_checkpoint
    writes = {"n": 0}

    def save_with_two_ctrl_c(payload, path):
        writes["n"] += 1
        if writes["n"] == 2:  # the second checkpoint (600: the end of stage 1)
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)
        return real_save(payload, path)

    monkeypatch.setattr(tr, "save_checkpoint", save_with_two_ctrl_c)
    with pytest.raises(SystemExit) as stopped:
        train(recipe(tmp_path / "stopped"))
    assert stopped.value.code == 130
    monkeypatch.setattr(tr, "save_checkpoint", real_save)
    (out,) = (tmp_path / "stopped" / "outputs").iterdir()
    ckpt = load_checkpoint(out / "checkpoint.pt")
    assert ckpt["state"]["total_frames"] == 600 and not ckpt["complete"]
    assert not list(out.glob(".*tmp*"))
    resumed = train(None, resume=out)
    a = load_checkpoint(alone.output_dir / "model.pt")["actor"]
    b = load_checkpoint(resumed.output_dir / "model.pt")["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.cuda
def test_training_on_cuda(tmp_path, cuda_device):
    result = train(small(tmp_path, "training.device=cuda", "tracking.enabled=false"))
    assert result.total_frames == 904


def test_smoothness_options_train_and_the_model_loads_without_its_map_file(tmp_path):
    """A run with the action-rate penalty, the previous action observed and a map file;
    its model.pt carries the map, so it loads and flies after the file is gone."""
    from uavrl.evaluation.evaluate import evaluate_policy
    from uavrl.learning.policies import load_policy

    maps = tmp_path / "maps"
    maps.mkdir()
    (maps / "m.yaml").write_text("random_obstacles: {count: 2, radius: [10, 20], head_on: 0.5}\n")
    recipe = small(tmp_path, "tracking.enabled=false", f"curriculum.1.scenario={maps / 'm.yaml'}",
                   "env.action_rate_penalty=0.5", "env.observe_previous_action=true", "env.shaping=geodesic",
                   steps=(300, 200))
    calls = []
    result = train(recipe, progress=lambda step, metrics, algo: calls.append((step, metrics["train/stage"], algo)))
    # The progress hook sees every logged point (log_every 200; each stage's last point too).
    assert [c[0] for c in calls] == sorted({c[0] for c in calls}) and calls[-1][0] == result.total_frames >= 500
    assert [c[1] for c in calls][0] == 0 and calls[-1][1] == 1 and len(calls) >= 3
    assert all(c[2] is calls[0][2] for c in calls) and calls[0][2].actor is not None
    (maps / "m.yaml").unlink()
    actor, loaded = load_policy(result.output_dir / "model.pt")
    assert loaded.env.observe_previous_action and loaded.env.action_rate_penalty == 0.5
    assert loaded.curriculum[1].scenario["random_obstacles"]["count"] == 2
    assert evaluate_policy(actor, "test_unfamiliar", EvaluationRequest(episodes=3, env=loaded.env))["episodes"] == 3


def test_a_progress_hook_sees_every_logged_point_and_can_stop_the_run(tmp_path):
    from mlflow.tracking import MlflowClient

    from uavrl.learning.train import StopTraining

    seen = []

    def hook(step, metrics, algo):
        seen.append((step, metrics["train/stage"]))
        assert callable(algo.actor)
        if step >= 400:
            raise StopTraining("enough at 400")

    with pytest.raises(StopTraining, match="enough at 400"):
        train(small(tmp_path), progress=hook)
    assert [s for s, _ in seen] == [200, 400]  # every training.log_every, then the stop
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (run,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert run.info.status == "KILLED" and run.data.tags["uavrl.stopped"] == "enough at 400"


def test_n_step_transitions():
    """algorithm.n_steps: rewards summed with gamma over the next n steps, the state n
    steps on, the steps between; a window cut at the episode's end carries that step's
    terminated flag (TorchRL's MultiStepTransform alone leaves the first step's); the
    one-step next observation kept for CAPS; each UAV's last n steps held back."""
    from tensordict import TensorDict

    from uavrl.learning.algos.base import ONE_STEP_NEXT_OBSERVATION
    from uavrl.learning.learners import NStepReturns

    n_step = NStepReturns(3, 0.5, chunk=1)
    crash = 4  # UAV 0 crashes at step 4 and starts again at step 5; UAV 1 flies on
    got, batches = [], []
    for t in range(9):
        end = torch.tensor([[t == crash], [False]])
        obs = torch.tensor([[float(t if t <= crash else 100 + t)], [float(t)]]).unsqueeze(-1)
        batch = TensorDict({
            "observation": obs, "action": obs.clone(), ("next", "observation"): obs + 0.5,
            ("next", "reward"): torch.tensor([[[2.0 ** t]], [[1.0]]]),
            ("next", "done"): end.unsqueeze(-1), ("next", "terminated"): end.unsqueeze(-1),
        }, [2, 1])
        batches.append(batch)
        out = n_step(batch)
        if t < 3:
            assert out is None  # the first n steps wait for their future
            continue
        assert out.shape == (2,)
        got.append(out)
    first = got[0]  # the transitions of step 0, complete at step 3
    assert first["observation"].flatten().tolist() == [0.0, 0.0]
    assert first["next", "observation"].flatten().tolist() == [2.5, 2.5]  # step 2's next
    assert first["steps_to_next_obs"].flatten().tolist() == [3, 3]
    assert first["next", "reward"].flatten().tolist() == [1 + 0.5 * 2 + 0.25 * 4, 1.75]
    assert first[ONE_STEP_NEXT_OBSERVATION].flatten().tolist() == [0.5, 0.5]
    assert not first["next", "terminated"].any()
    cut = got[3]  # step 3's window for UAV 0 ends with the crash at step 4
    assert cut["observation"][0].item() == 3.0 and cut["next", "observation"][0].item() == 4.5
    assert cut["steps_to_next_obs"][0].item() == 2 and cut["next", "reward"][0].item() == 8 + 0.5 * 16
    assert cut["next", "terminated"][0].item() and cut["next", "done"][0].item()
    assert not cut["next", "terminated"][1].item() and cut["steps_to_next_obs"][1].item() == 3
    after = got[5]  # step 5: UAV 0's new episode does not reach back into the crash
    assert after["observation"][0].item() == 105.0 and after["next", "observation"][0].item() == 107.5
    assert not after["next", "terminated"][0].item()
    # Gathered 4 steps at a time, through a checkpoint: the same transitions, in UAV-major
    # chunks (each call flattens [UAVs, steps]).
    chunked, out_chunks = NStepReturns(3, 0.5, chunk=4), []
    for t, b in enumerate(batches):
        if t == 6:
            state = chunked.state_dict()
            chunked = NStepReturns(3, 0.5, chunk=4)
            chunked.load_state_dict(state)
        out = chunked(b)
        if out is not None:
            out_chunks.append(out.reshape(2, -1))
    alone = torch.stack([o["observation"] for o in got], 1)  # [UAVs, steps]
    together = torch.cat([o["observation"] for o in out_chunks], 1)
    assert together.shape[1] == 5 and torch.equal(together, alone[:, :5])  # steps 0-4 by step 7
    assert torch.equal(torch.cat([o["next", "reward"] for o in out_chunks], 1),
                       torch.stack([o["next", "reward"] for o in got], 1)[:, :5])


def test_an_n_step_run_fills_its_buffer_with_n_step_transitions(tmp_path):
    """A run with algorithm.n_steps: its (checkpointed) replay buffer holds transitions
    of up to 3 steps, mostly 3, each with its one-step next observation; CAPS trains."""
    from uavrl.learning.algos.base import ONE_STEP_NEXT_OBSERVATION
    from uavrl.learning.learners import make_replay_buffer
    from uavrl.records.checkpoint import load_buffer_state, load_checkpoint

    recipe = small(tmp_path, "tracking.enabled=false", "algorithm.n_steps=3", "algorithm.smoothness={temporal: 1.0}",
                   steps=(300, 200))
    logged = set()
    result = train(recipe, progress=lambda step, metrics, a: logged.update(metrics))
    assert "loss/loss_smooth_temporal" in logged
    buffer = make_replay_buffer(recipe)
    load_buffer_state(buffer, load_checkpoint(result.output_dir / "checkpoint.pt")["buffer"])
    data = buffer[:]
    steps = data["steps_to_next_obs"]
    assert set(steps.unique().tolist()) <= {1, 2, 3} and (steps == 3).float().mean() > 0.8
    one_step = data[ONE_STEP_NEXT_OBSERVATION]
    assert (one_step[steps == 1] == data["next", "observation"][steps == 1]).all()
    assert (one_step[steps == 3] != data["next", "observation"][steps == 3]).any(-1).all()


@pytest.mark.parametrize("algo", ["sac", "sac_v2", "td3"])
def test_n_step_returns_reach_the_critic_target(algo):
    """The loss module's value estimator sees each transition's steps_to_next_obs (what
    TorchRL raises gamma to), for every off-policy form; the critic's loss changes with
    it, unless every transition ends its episode (no bootstrap)."""
    from uavrl.learning.algos import make_algorithm
    from uavrl.learning.learners import NStepReturns
    from uavrl.world.stack import make_env

    recipe = load_recipe(QUICK, [*SMALL, f"algorithm.name={algo}", "algorithm.n_steps=3"])
    algo = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")
    rollout = make_env("train_open", batch_size=4).rollout(12, algo.policy, break_when_any_done=False)
    batch = NStepReturns(3, recipe.algorithm.gamma, chunk=12)(rollout)  # [4 UAVs, 12 steps] -> 4 x 9
    assert batch is not None and batch.shape == (4 * 9,)
    seen = []
    estimator = algo.loss.value_estimator
    inner = estimator.value_estimate

    def noted(td, *args, **kw):
        seen.append(td.get("steps_to_next_obs", None))
        return inner(td, *args, **kw)

    estimator.value_estimate = noted
    losses = {}
    for steps in (1, 3):
        b = batch.clone()
        b.set("steps_to_next_obs", torch.full_like(b["steps_to_next_obs"], steps))
        torch.manual_seed(0)
        losses[steps] = algo.compute_loss(b)["loss_qvalue"].item()
        assert seen and seen[-1] is not None and (seen[-1] == steps).all()
    if algo.name != "sac":  # the paper's form bootstraps from its V net, near 0 untrained
        assert losses[1] != pytest.approx(losses[3], rel=1e-4)
    b = batch.clone()
    b.set(("next", "terminated"), torch.ones_like(b["next", "terminated"]))
    b.set(("next", "done"), torch.ones_like(b["next", "done"]))
    ended = []
    for steps in (1, 3):
        b.set("steps_to_next_obs", torch.full_like(b["steps_to_next_obs"], steps))
        torch.manual_seed(0)
        ended.append(algo.compute_loss(b)["loss_qvalue"].item())
    assert ended[0] == pytest.approx(ended[1], rel=1e-6)
