"""Training: curriculum stages, the collect/update loop, tracking, checkpoints and resume.

Read top to bottom: ``train`` builds the run (tracker, algorithm, state), then
each stage makes its env and collector and runs ``_run_stage``: collect, learn
(``_replay_learner`` for SAC and TD3, ``_rollout_learner`` for PPO), log,
checkpoint. Stage k+1 starts from all of stage k's learned
parameters (the same modules carry on), and from its replay buffer when
``training.carry_buffer`` is set.
"""

from __future__ import annotations

import math
import signal
import sys
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from uavrl.algos import Algorithm, make_algorithm
from uavrl.algos.base import TRANSITION_KEYS
from uavrl.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from uavrl.physics import OUTCOME
from uavrl.recipes import (
    Recipe,
    Stage,
    flatten,
    recipe_from_mapping,
    recipe_to_dict,
    stage_scenario,
)
from uavrl.stack import make_env
from uavrl.tracking import NullTracker, default_tracking_uri, git_commit, make_tracker

__all__ = ["NonFiniteLoss", "TrainResult", "train", "make_train_env", "make_replay_buffer", "find_checkpoint"]

CHECKPOINT_TAG = "uavrl.checkpoint"


class NonFiniteLoss(RuntimeError):
    """A loss became NaN or infinite."""


@dataclass
class EpisodeWindow:
    """The last ``size`` finished training episodes: returns and outcomes."""

    size: int = 50
    returns: deque = field(default_factory=lambda: deque(maxlen=50))
    outcomes: deque = field(default_factory=lambda: deque(maxlen=50))
    episodes: int = 0

    def add(self, returns: torch.Tensor, outcomes: torch.Tensor) -> None:
        self.returns.extend(returns.tolist())
        self.outcomes.extend(outcomes.tolist())
        self.episodes += len(returns)

    def rate(self, outcome: str) -> float:
        if not self.outcomes:
            return math.nan
        return sum(o == OUTCOME[outcome] for o in self.outcomes) / len(self.outcomes)

    def mean_return(self) -> float:
        return sum(self.returns) / len(self.returns) if self.returns else math.nan


@dataclass
class TrainState:
    stage: int = 0
    stage_frames: int = 0
    total_frames: int = 0
    last_checkpoint: int = 0
    last_log: int = 0
    window: EpisodeWindow = field(default_factory=EpisodeWindow)
    curve: list[tuple[int, float, float]] = field(default_factory=list)  # (step, return_ma50, success_ma50)

    def as_dict(self) -> dict[str, Any]:
        return {
            "stage": self.stage,
            "stage_frames": self.stage_frames,
            "total_frames": self.total_frames,
            "last_checkpoint": self.last_checkpoint,
            "last_log": self.last_log,
            "window": {"returns": list(self.window.returns), "outcomes": list(self.window.outcomes), "episodes": self.window.episodes},
            "curve": self.curve,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainState:
        w = EpisodeWindow()
        w.returns.extend(d["window"]["returns"])
        w.outcomes.extend(d["window"]["outcomes"])
        w.episodes = d["window"]["episodes"]
        return cls(d["stage"], d["stage_frames"], d["total_frames"], d["last_checkpoint"], d["last_log"], w, [tuple(x) for x in d["curve"]])


@dataclass
class TrainResult:
    run_id: str | None
    total_frames: int
    final_success_rate: float
    output_dir: Path
    evaluation: dict[str, dict[str, float]]


# ---------------------------------------------------------------------------
# Factories


def make_train_env(recipe: Recipe, stage: Stage, seed: int):
    from torchrl.envs import RewardSum

    e = recipe.env
    env = make_env(
        stage_scenario(stage),
        batch_size=e.num_envs,
        device=recipe.training.device,
        seed=seed,
        apf=e.apf,
        world=e.world,
        reward_baseline=e.reward_baseline,
        compile_probes=e.compile_probes,
        turn_penalty=e.turn_penalty,
    )
    env.append_transform(RewardSum())
    return env


def make_replay_buffer(recipe: Recipe):
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(recipe.algorithm.buffer_size, device=recipe.training.device),
        batch_size=recipe.algorithm.batch_size,
    )


def make_collector(env, policy, frames_per_batch: int, total_frames: int, init_random_frames: int):
    from torchrl.collectors import Collector

    return Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        init_random_frames=init_random_frames or None,
        auto_register_policy_transforms=False,
    )


# ---------------------------------------------------------------------------
# The run


def _output_dir(recipe: Recipe, run_id: str | None) -> Path:
    name = run_id or time.strftime("run-%Y%m%d-%H%M%S")
    return Path(recipe.training.output_dir) / name


def find_checkpoint(run: str, tracking_uri: str | None = None) -> Path:
    """A checkpoint path, or the MLflow run id whose tag points at one."""
    p = Path(run)
    if p.is_file():
        return p
    if p.is_dir() and (p / "checkpoint.pt").is_file():
        return p / "checkpoint.pt"
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    try:
        path = MlflowClient(default_tracking_uri(tracking_uri)).get_run(run).data.tags.get(CHECKPOINT_TAG)
    except MlflowException:
        path = None
    if not path or not Path(path).is_file():
        raise FileNotFoundError(f"--resume {run}: no checkpoint found (run tag {CHECKPOINT_TAG}={path!r})")
    return Path(path)


class _Interrupted(Exception):
    pass


_STOP = {"requested": False}


def _stop_point() -> None:
    if _STOP["requested"]:
        raise _Interrupted


def train(
    recipe: Recipe | None,
    resume: str | Path | None = None,
    parent_run_id: str | None = None,
    tags: dict[str, str] | None = None,
) -> TrainResult:
    """Train ``recipe`` through its curriculum (or resume a checkpoint); returns a summary."""
    ckpt = None
    if resume is not None:
        ckpt = load_checkpoint(find_checkpoint(str(resume), recipe.tracking.tracking_uri if recipe else None), "cpu")
        # The checkpoint's recipe is the run's; a recipe given beside --resume is not used.
        recipe = recipe_from_mapping(ckpt["recipe"], f"checkpoint {resume}")
    t = recipe.training
    device = torch.device(t.device)
    torch.manual_seed(t.seed)

    tracker = make_tracker(
        recipe.tracking.enabled,
        experiment=recipe.tracking.experiment,
        run_name=recipe.tracking.run_name or recipe.name,
        tracking_uri=recipe.tracking.tracking_uri,
        run_id=ckpt["run_id"] if ckpt and ckpt.get("run_id") else None,
        parent_run_id=parent_run_id,
    )
    out_dir = Path(ckpt["output_dir"]) if ckpt else _output_dir(recipe, tracker.run_id)
    ckpt_path = out_dir / "checkpoint.pt"
    if ckpt is None:
        resolved = recipe_to_dict(recipe)
        tracker.set_tags(
            {
                "algorithm": recipe.algorithm.name,
                "scenario": " -> ".join(s.label for s in recipe.curriculum),
                "seed": t.seed,
                "git_commit": git_commit(),
                "recipe": recipe.name,
                CHECKPOINT_TAG: str(ckpt_path.resolve()),
                **(tags or {}),
            }
        )
        tracker.log_params(flatten(resolved))
        tracker.log_dict(resolved, "recipe.yaml")

    probe = make_train_env(recipe, recipe.curriculum[0], seed=0)
    algo = make_algorithm(recipe, probe.action_spec_unbatched, device)
    del probe
    state = TrainState()
    buffer = make_replay_buffer(recipe) if algo.off_policy else None
    if ckpt:
        algo.load_state_dict(ckpt["algorithm"])
        state = TrainState.from_dict(ckpt["state"])
        set_rng_state(ckpt["rng"])
        if buffer is not None and ckpt.get("buffer") is not None:
            buffer.load_state_dict(ckpt["buffer"])

    def checkpoint() -> None:
        payload = {
            "recipe": recipe_to_dict(recipe),
            "run_id": tracker.run_id,
            "output_dir": str(out_dir),
            "algorithm": algo.state_dict(),
            "state": state.as_dict(),
            "rng": rng_state(),
            "buffer": buffer.state_dict() if (buffer is not None and t.checkpoint_buffer) else None,
        }
        save_checkpoint(payload, ckpt_path)
        state.last_checkpoint = state.total_frames

    # Ctrl-C and SIGTERM ask the loop to stop after the batch in hand (a signal raised
    # inside a vmapped loss would surface as an unrelated error); the loop then writes a
    # checkpoint and exits cleanly. A second Ctrl-C interrupts at once.
    _STOP["requested"] = False

    def on_signal(signum, frame):  # noqa: ARG001
        if _STOP["requested"] and signum == signal.SIGINT:
            raise KeyboardInterrupt
        _STOP["requested"] = True

    old_handlers = (
        {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)} if _main_thread() else {}
    )
    bar = tqdm(
        total=recipe.total_timesteps,
        initial=state.total_frames,
        disable=not t.progress,
        unit="step",
        dynamic_ncols=True,
        file=sys.stderr,
        mininterval=0.5 if sys.stderr.isatty() else 15.0,
    )
    evaluation: dict[str, dict[str, float]] = {}
    try:
        for k in range(state.stage, len(recipe.curriculum)):
            if k != state.stage:
                state.stage, state.stage_frames = k, 0
                if buffer is not None and not t.carry_buffer:
                    buffer.empty()
            stage = recipe.curriculum[k]
            tracker.set_tags({"stage": f"{k}:{stage.label}"})
            env = make_train_env(recipe, stage, seed=t.seed * 1000 + k)
            _run_stage(recipe, k, env, algo, buffer, state, tracker, bar, checkpoint)
            checkpoint()  # end of stage
            env.close()
        evaluation = _final_evaluation(recipe, algo, tracker, state)
        _save_outputs(recipe, algo, state, tracker, out_dir)
    except (KeyboardInterrupt, _Interrupted):
        checkpoint()
        bar.close()
        tracker.finish("KILLED")
        print(
            f"\ninterrupted: checkpoint at {state.total_frames} timesteps in {ckpt_path}; "
            f"resume with: uavrl train --resume {tracker.run_id or ckpt_path}",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
    except BaseException as exc:
        bar.close()
        if isinstance(exc, NonFiniteLoss):
            tracker.set_tags({"failure": str(exc)})
            print(f"\n{exc}; the last good checkpoint ({state.last_checkpoint} timesteps) is kept at {ckpt_path}", file=sys.stderr)
        tracker.finish("FAILED")
        raise
    else:
        bar.close()
        tracker.finish("FINISHED")
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    return TrainResult(tracker.run_id, state.total_frames, state.window.rate("success"), out_dir, evaluation)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


# ---------------------------------------------------------------------------
# Stages


def _record_episodes(batch, state: TrainState) -> None:
    nxt = batch["next"]
    done = nxt["done"].squeeze(-1)
    if bool(done.any()):
        state.window.add(nxt["episode_reward"][done].squeeze(-1).float().cpu(), nxt["outcome"][done].squeeze(-1).cpu())


def _check_finite(metrics: dict[str, torch.Tensor], frames: int) -> None:
    # One host sync per update (not one per metric); the names only when one is bad.
    if metrics and not bool(torch.isfinite(torch.stack([v.float().reshape(()) for v in metrics.values()])).all()):
        for k, v in metrics.items():
            if not bool(torch.isfinite(v).all()):
                raise NonFiniteLoss(f"{k} became {float(v)} at timestep {frames}: training stopped")


def _log(recipe, state: TrainState, tracker, losses: dict[str, list[torch.Tensor]], fps: float, stage: int, bar) -> None:
    w = state.window
    metrics = {
        "train/return_ma50": w.mean_return(),
        "train/success_rate_ma50": w.rate("success"),
        "train/crash_rate_ma50": w.rate("crash"),
        "train/range_exceeded_rate_ma50": w.rate("range_exceeded"),
        "train/episodes": w.episodes,
        "train/stage": stage,
        "perf/steps_per_second": fps,
    }
    if w.returns:
        metrics["train/episode_return"] = w.returns[-1]
        metrics["train/success_rate"] = float(w.outcomes[-1] == OUTCOME["success"])
    for k, v in losses.items():
        if v:
            metrics[f"loss/{k}" if k.startswith("loss") else f"train/{k}"] = float(torch.stack(v).mean())
    metrics = {k: v for k, v in metrics.items() if not (isinstance(v, float) and math.isnan(v))}
    tracker.log_metrics(metrics, step=state.total_frames)
    # One log_batch call per logged point (a few ms every log_every timesteps): the
    # run shows live, and a SIGKILL loses no point before it.
    tracker.flush()
    if w.returns:
        state.curve.append((state.total_frames, w.mean_return(), w.rate("success")))
    bar.set_postfix(ret=f"{w.mean_return():.1f}", succ=f"{w.rate('success'):.2f}", sps=f"{fps:.0f}", refresh=False)
    losses.clear()
    state.last_log = state.total_frames


def _replay_learner(recipe: Recipe, algo: Algorithm, buffer, state: TrainState):
    """SAC, TD3: every collected batch goes into the replay buffer; once past
    ``learning_starts``, ``updates_per_step`` updates per timestep (fractions carried
    over), each on a fresh sample."""
    a = recipe.algorithm
    credit = 0.0

    def learn(batch) -> Iterator[dict[str, torch.Tensor]]:
        nonlocal credit
        buffer.extend(batch.reshape(-1).select(*TRANSITION_KEYS))
        if state.total_frames < a.learning_starts or len(buffer) < a.batch_size:
            return
        credit += batch.numel() * a.updates_per_step
        n_updates, credit = int(credit), credit - int(credit)
        for _ in range(n_updates):
            yield algo.update(buffer.sample())

    return learn


def _rollout_learner(recipe: Recipe, k: int, algo: Algorithm):
    """PPO: all epochs of minibatch updates on each on-policy rollout, then discard it."""
    gen = torch.Generator().manual_seed(recipe.training.seed * 7919 + k)

    def learn(batch) -> Iterator[dict[str, torch.Tensor]]:
        yield algo.update_rollout(batch, gen)

    return learn


def _run_stage(recipe: Recipe, k: int, env, algo: Algorithm, buffer, state: TrainState, tracker, bar, checkpoint) -> None:
    """Collect, learn, log, checkpoint until stage ``k`` has its timesteps."""
    t, a = recipe.training, recipe.algorithm
    remaining = recipe.curriculum[k].timesteps - state.stage_frames
    if remaining <= 0:
        return
    n = env.batch_size[0]
    if algo.off_policy:  # one env step of all UAVs per batch
        fpb, init_random = n, max(0, a.learning_starts - state.total_frames)
        learn = _replay_learner(recipe, algo, buffer, state)
    else:  # a rollout of about frames_per_batch timesteps
        fpb, init_random = math.ceil(a.ppo.frames_per_batch / n) * n, 0
        learn = _rollout_learner(recipe, k, algo)
    collector = make_collector(env, algo.policy, fpb, math.ceil(remaining / fpb) * fpb, init_random)
    losses: dict[str, list[torch.Tensor]] = {}
    tick, tick_frames = time.perf_counter(), state.total_frames

    def log() -> None:
        nonlocal tick, tick_frames
        now = time.perf_counter()
        _log(recipe, state, tracker, losses, (state.total_frames - tick_frames) / max(now - tick, 1e-9), k, bar)
        tick, tick_frames = now, state.total_frames

    try:
        for batch in collector:
            frames = batch.numel()
            state.total_frames += frames
            state.stage_frames += frames
            _record_episodes(batch, state)
            for m in learn(batch):
                _check_finite(m, state.total_frames)
                for name, v in m.items():
                    losses.setdefault(name, []).append(v)
            bar.update(frames)
            if state.total_frames - state.last_log >= t.log_every:
                log()
            if state.total_frames - state.last_checkpoint >= t.checkpoint_every:
                checkpoint()
            collector.update_policy_weights_()
            _stop_point()
        if state.total_frames > state.last_log:  # the stage's last point
            log()
    finally:
        collector.shutdown()


# ---------------------------------------------------------------------------
# The end of a run


def _final_evaluation(recipe: Recipe, algo: Algorithm, tracker, state: TrainState) -> dict[str, dict[str, float]]:
    from uavrl.evaluate import evaluate_policy

    ev = recipe.evaluation
    results = {}
    for i, scenario in enumerate(ev.scenarios):
        name = scenario if isinstance(scenario, str) else f"scenario{i}"
        r = evaluate_policy(
            algo.actor,
            scenario,
            episodes=ev.episodes,
            mode=ev.mode,
            jitter_radius=ev.jitter_radius,
            jitter_heading_deg=ev.jitter_heading_deg,
            env_section=recipe.env,
            device=recipe.training.device,
            seed=recipe.training.seed + 10_000 + i,
        )
        results[name] = r
        tracker.log_metrics({f"eval/{name}/{k}": v for k, v in r.items() if not math.isnan(v)}, step=state.total_frames)
    return results


def _save_outputs(recipe: Recipe, algo: Algorithm, state: TrainState, tracker, out_dir: Path) -> None:
    from uavrl.plots import plot_training_curves, save_figure

    model = out_dir / "model.pt"
    save_checkpoint({"recipe": recipe_to_dict(recipe), "actor": algo.actor.state_dict(), "algorithm": recipe.algorithm.name}, model)
    tracker.log_artifact(model, "model")
    if state.curve:
        fig = plot_training_curves({recipe.algorithm.name: state.curve}, title=recipe.name)
        png = save_figure(fig, out_dir / "training_curves.png")
        tracker.log_artifact(png, "plots")
    if isinstance(tracker, NullTracker):
        return
    tracker.flush()
