"""Training: curriculum stages, the collect -> extend -> update -> log loop, checkpoints.

Read top to bottom: :func:`train` sets the run up (tracker, algorithm, buffer, state,
or all of them from a checkpoint: :mod:`uavrl.learning.run_setup`), then
:class:`_Run` runs each stage: make its env and collector, then for each collected
batch extend the learner (:mod:`uavrl.learning.learners`), make the updates it is due
(each the algorithm's own ``update``, ``uavrl/learning/algos/<name>.py``), log
(:mod:`uavrl.learning.run_log`), validate (:mod:`uavrl.learning.selection`) and
checkpoint. Stage k+1 starts from all of stage k's learned parameters (the same
modules carry on), and from its replay buffer when ``training.carry_buffer`` is set.
The end of the run is :mod:`uavrl.learning.run_end`.

A resumed run is the same run: a checkpoint holds everything random that the env
and the loop own (the global generator, the env's generator, PPO's shuffling
generator), the episodes in flight (the collector's carried tensordict), the
filled part of the replay buffer, the learner's counters, and the tracking
operations not yet delivered. On resume the run repeats the steps after its last
checkpoint exactly, and the points its earlier process had already logged for
them are left out (:meth:`uavrl.records.tracking.Tracker.skip_logged_points`).
"""

from __future__ import annotations

import math
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torchrl._utils import timeit
from torchrl.collectors import Collector
from torchrl.envs import RewardSum, TransformedEnv
from tqdm.auto import tqdm

from uavrl.config.provenance import provenance
from uavrl.config.recipes import Recipe, Stage, recipe_to_dict, self_contained, stage_scenario
from uavrl.learning.algos import Algorithm, make_algorithm
from uavrl.learning.learners import (
    ReplayLearner,
    RolloutLearner,
    frames_per_batch,
    make_learner,
    make_replay_buffer,
)
from uavrl.learning.run_end import final_evaluation, policy_config, save_outputs
from uavrl.learning.run_log import TIMED, NonFiniteLoss, TrainLog
from uavrl.learning.run_setup import SPOOL_NAME, load_resume, open_run, restore_buffer
from uavrl.learning.run_state import TrainClock, TrainResult, TrainState, record_episodes
from uavrl.learning.selection import PolicySelection
from uavrl.learning.stopping import STOP, Interrupted, handle_signals, stop_point, writing
from uavrl.records.checkpoint import (
    buffer_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from uavrl.records.run_checkpoints import CHECKPOINT_ARTIFACT
from uavrl.records.urls import masked
from uavrl.world.stack import make_env

__all__ = [
    "NonFiniteLoss",
    "StopTraining",
    "TrainResult",
    "train",
    "make_train_env",
    "make_collector",
    "make_replay_buffer",
    "ReplayLearner",
    "RolloutLearner",
    "TIMED",
    "TRAIN_SECONDS_TAG",
]

#: 2: episodes in flight, generators, learner state, tracking ops and an id are in it.
CHECKPOINT_VERSION = 2
#: The tag of a finished run's training wall clock in seconds (every process of it summed).
TRAIN_SECONDS_TAG = "uavrl.train_seconds"


class StopTraining(Exception):
    """Raised by a ``progress`` hook to end the run early on purpose (a tune's pruner):
    the run ends KILLED, tagged ``uavrl.stopped`` with the reason, and this propagates."""


def make_train_env(recipe: Recipe, stage: Stage, seed: int) -> TransformedEnv:
    """Stage ``stage``'s env as ``recipe.env`` says (its reward's parts included), with
    each episode's return summed (TorchRL's ``RewardSum``)."""
    env = make_env(stage_scenario(stage), batch_size=recipe.env.num_envs, device=recipe.training.device, seed=seed,
                   **recipe.env.env_kwargs(gamma=recipe.algorithm.gamma))
    env.append_transform(RewardSum())
    return env


def make_collector(env, policy, frames_per_batch: int, total_frames: int, init_random_frames: int) -> Collector:
    """TorchRL's single-process collector (the env is already batched over the UAVs)."""
    return Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                     init_random_frames=init_random_frames or None, auto_register_policy_transforms=False)


def train(
    recipe: Recipe | None,
    resume: str | Path | None = None,
    parent_run_id: str | None = None,
    tags: dict[str, str] | None = None,
    run_id: str | None = None,
    progress: Callable[[int, dict[str, float], Algorithm], None] | None = None,
) -> TrainResult:
    """Train ``recipe`` through its curriculum, or resume a checkpoint; returns a summary.

    Args:
        recipe: the run's recipe (ignored with ``resume``: the checkpoint's is used).
        resume: an MLflow run id, a run folder or a checkpoint file.
        parent_run_id: nest a new MLflow run under this one.
        tags: extra tags of a new run.
        run_id: start from scratch inside this existing MLflow run (a study child
            killed before its first checkpoint); its earlier points are superseded.
        progress: called at every logged point with ``(timesteps, metrics, algorithm)``
            (Brax's ``progress_fn``, plus the learner so a caller can evaluate its
            actor); :class:`StopTraining` from it ends the run KILLED, any other
            exception ends it FAILED; both propagate.
    """
    started = TrainClock.now()  # the training clock: its setup counts
    ckpt, ckpt_path = None, None
    if resume is not None:
        recipe, ckpt, ckpt_path = load_resume(resume, recipe)
        run_id = ckpt.get("run_id")
    torch.manual_seed(recipe.training.seed)
    tracker, out_dir = open_run(recipe, ckpt, ckpt_path, run_id, parent_run_id, tags)
    probe = make_train_env(recipe, recipe.curriculum[0], seed=0)
    algo = make_algorithm(recipe, probe.action_spec_unbatched, torch.device(recipe.training.device))
    del probe
    return _Run(recipe, algo, tracker, out_dir, ckpt, progress, started).go()


@dataclass
class StageInFlight:
    """The stage being collected: its index, env, collector and learner, and what of them
    a checkpoint keeps. TorchRL's ``Collector.state_dict`` leaves out the env's runtime
    state ("not generally serializable"); this env keeps all of it in the collector's
    carried tensordict, so the episodes in flight are saved whole, with the env's
    generator and the learner's counters."""

    stage: int
    env: TransformedEnv
    collector: Collector
    learner: ReplayLearner | RolloutLearner

    def state_dict(self, losses: dict[str, list[torch.Tensor]]) -> dict[str, Any]:
        """With ``losses``, the updates' metrics not yet logged."""
        return {"stage": self.stage, "carrier": self.collector._carrier.clone(),
                "env_rng": self.env.base_env.rng.get_state(), "learner": self.learner.state_dict(),
                "losses": {name: torch.stack(v) for name, v in losses.items() if v}}

    def load_state_dict(self, state: dict[str, Any]) -> dict[str, list[torch.Tensor]]:
        """Back to ``state``; returns its losses."""
        self.collector._carrier = state["carrier"].to(self.collector._carrier.device)
        self.env.base_env.rng.set_state(state["env_rng"])
        self.learner.load_state_dict(state["learner"])
        return {name: list(v.unbind(0)) for name, v in state.get("losses", {}).items()}


class _Run:
    """One training run: its stages, checkpoints, and its end."""

    def __init__(self, recipe: Recipe, algo: Algorithm, tracker, out_dir: Path, ckpt: dict[str, Any] | None,
                 progress: Callable[[int, dict[str, float], Algorithm], None] | None = None,
                 started: float | None = None) -> None:
        self.recipe, self.algo, self.tracker, self.out_dir = recipe, algo, tracker, out_dir
        self.ckpt_path = out_dir / "checkpoint.pt"
        self.state = TrainState()
        self.buffer = make_replay_buffer(recipe) if algo.off_policy else None
        self.stage_resume: dict[str, Any] | None = None  # the stage in flight at the checkpoint
        self.live: StageInFlight | None = None
        self.complete, self.evaluation, self.checkpoint_id = False, {}, ""
        select = recipe.training.select
        self.selection = PolicySelection(select, recipe.env, recipe.training.device) if select.enabled else None
        if ckpt:
            self._restore(ckpt)
        self.clock = TrainClock(self.state, started, self.complete)
        self.log = TrainLog(algo, tracker, self.state, self.clock, self.selection is not None, progress)

    def _restore(self, ckpt: dict[str, Any]) -> None:
        """The run as its checkpoint left it (the stage in flight is restored when it starts)."""
        if ckpt.get("version") != CHECKPOINT_VERSION:
            print(f"resume: a checkpoint of an older uavrl (version {ckpt.get('version')}); it resumes, "
                  "but not exactly where it stopped (episodes in flight and generators are not in it)", file=sys.stderr)
        self.algo.load_state_dict(ckpt["algorithm"])
        self.state = TrainState.from_dict(ckpt["state"])
        set_rng_state(ckpt["rng"])
        self.stage_resume, self.rng_at_checkpoint = ckpt.get("stage_state"), ckpt["rng"]
        self.complete, self.evaluation = bool(ckpt.get("complete")), ckpt.get("evaluation") or {}
        self.checkpoint_id = ckpt.get("id", "")
        if self.selection is not None:
            self.selection.load_state_dict(ckpt.get("selection"))
        if self.buffer is not None:
            restore_buffer(self.buffer, ckpt, self.state, self.recipe, self.complete)

    # -- checkpoints -----------------------------------------------------------
    def checkpoint(self, complete: bool = False, cadence: bool = True) -> None:
        """Write the checkpoint; ``cadence=False`` (a stop on request) leaves the
        ``checkpoint_every`` schedule where it was, as in a run that never stopped."""
        t, state = self.recipe.training, self.state
        with timeit("checkpoint"):
            self.clock.read()
            stage_state = None if self.live is None else self.live.state_dict(self.log.losses)
            self.checkpoint_id = uuid.uuid4().hex
            payload = {
                "version": CHECKPOINT_VERSION,
                "id": self.checkpoint_id,  # a spool file written after it names it
                "recipe": self_contained(recipe_to_dict(self.recipe)),  # loads where the map files are not
                "provenance": provenance(self.recipe),
                "policy": policy_config(self.algo, self.recipe),  # with "actor": a policy file on its own
                "actor": self.algo.actor.state_dict(),
                "run_id": self.tracker.run_id, "output_dir": str(self.out_dir),
                "algorithm": self.algo.state_dict(), "state": state.as_dict(), "rng": rng_state(),
                "buffer": buffer_state(self.buffer) if (self.buffer is not None and t.checkpoint_buffer) else None,
                "stage_state": stage_state, "tracking": self.tracker.pending(), "complete": complete,
                "evaluation": self.evaluation,
                "selection": None if self.selection is None else self.selection.state_dict(),
            }
            with writing():
                save_checkpoint(payload, self.ckpt_path)
            if cadence:
                state.last_checkpoint = state.total_frames
            # the run's artifact too: any machine with the tracking server can resume it
            self.tracker.log_artifact(self.ckpt_path, CHECKPOINT_ARTIFACT.rsplit("/", 1)[0])
        if STOP["hard"]:
            raise KeyboardInterrupt

    # -- the whole run -----------------------------------------------------------
    def go(self) -> TrainResult:
        state = self.state
        timeit.erase()
        with handle_signals():
            delivered = self._go()
        return TrainResult(self.tracker.run_id, state.total_frames, state.window.rate("success"), self.out_dir,
                           self.evaluation, self.tracker.url(), delivered,
                           state.train_seconds if state.clocked else math.nan, dict(state.section_seconds),
                           self.algo.updates)

    def _go(self) -> bool:
        """The stages, the final evaluation and outputs; a stop, a failure or the end
        each leave the run in its state. Returns whether tracking took everything."""
        recipe, tracker, state = self.recipe, self.tracker, self.state
        try:
            if not self.complete:
                for k in range(state.stage, len(recipe.curriculum)):
                    self.run_stage(k)
                self._restore_selected()
                stop_point()  # a stop asked for during the last validation: resume before it
                self.clock.stop()  # the evaluation is not training time
                if state.clocked:
                    tracker.set_tags({TRAIN_SECONDS_TAG: f"{state.train_seconds:.1f}"})
                self.evaluation = final_evaluation(recipe, self.algo, tracker, state)
                stop_point()
                save_outputs(recipe, self.algo, state, tracker, self.out_dir)
                self.checkpoint(complete=True)
        except Interrupted:  # raised right after a checkpoint
            self._stopped(f"checkpoint at {state.total_frames} timesteps in {self.ckpt_path}")
        except KeyboardInterrupt:
            self._stopped(f"stopped at once; the last checkpoint ({state.last_checkpoint} timesteps) is kept in {self.ckpt_path}")
        except StopTraining as exc:
            tracker.set_tags({"uavrl.stopped": str(exc) or "stopped by the progress hook"})
            self._finish("KILLED")
            raise
        except BaseException as exc:
            if isinstance(exc, NonFiniteLoss):
                tracker.set_tags({"failure": str(exc)})
                print(f"\n{exc}; the last good checkpoint ({state.last_checkpoint} timesteps) is kept at {self.ckpt_path}",
                      file=sys.stderr)
            self._finish("FAILED")
            raise
        delivered = self._finish("FINISHED")
        if STOP["requested"]:  # a stop asked for while the last checkpoint was written
            print(f"\ninterrupted: the run had just finished ({tracker.run_id or self.out_dir})", file=sys.stderr)
            raise SystemExit(130)
        return delivered

    def _stopped(self, what: str) -> None:
        self._finish("KILLED")
        print(f"\ninterrupted: {what}; resume with: uavrl train --resume {self.tracker.run_id or self.out_dir}",
              file=sys.stderr)
        raise SystemExit(130) from None

    def _finish(self, status: str) -> bool:
        delivered = self.tracker.finish(status, timeout=self.recipe.tracking.drain_timeout,
                                        after_checkpoint=self.checkpoint_id)
        if not delivered:
            print(f"\ntracking: {masked(self.tracker.uri)} did not answer; the run's undelivered points, tags and "
                  f"model are kept in {self.out_dir} ({SPOOL_NAME}); deliver them later with: "
                  f"uavrl train --resume {self.out_dir}", file=sys.stderr)
        return delivered

    # -- one stage -------------------------------------------------------------------
    def run_stage(self, k: int) -> None:
        """Collect, learn, log, checkpoint until stage ``k`` has its timesteps."""
        recipe, state, t = self.recipe, self.state, self.recipe.training
        if k != state.stage:
            state.stage, state.stage_frames = k, 0
            if self.buffer is not None and not t.carry_buffer:
                self.buffer.empty()
        stage = recipe.curriculum[k]
        if len(state.stage_starts) <= k:
            state.stage_starts.append(state.total_frames)
            self.tracker.set_tags({"stage": f"{k}:{stage.label}"})
        remaining = stage.timesteps - state.stage_frames
        if remaining > 0:
            env = make_train_env(recipe, stage, seed=t.seed * 1000 + k)
            try:
                self._loop(k, env, remaining)
            finally:
                self.live = None
                env.close()
        if self.buffer is not None and not t.carry_buffer and k + 1 < len(recipe.curriculum):
            self.buffer.empty()  # the next stage starts on its own map's transitions
        self.checkpoint()  # end of stage
        stop_point()

    def _loop(self, k: int, env, remaining: int) -> None:
        """Stage ``k``'s loop: collect -> extend -> update -> log (-> validate, checkpoint)."""
        recipe, algo, state, log, t = self.recipe, self.algo, self.state, self.log, self.recipe.training
        fpb = frames_per_batch(recipe, algo.off_policy)
        init_random = max(0, recipe.algorithm.learning_starts - state.total_frames) if algo.off_policy else 0
        learner = make_learner(recipe, k, algo, self.buffer, state)
        to_collect = math.ceil(remaining / fpb) * fpb
        collector = make_collector(env, algo.policy, fpb, to_collect, init_random)
        self.live = StageInFlight(k, env, collector, learner)
        self._resume_stage(k)
        last = k == len(recipe.curriculum) - 1
        bar = tqdm(total=state.stage_frames + to_collect, initial=state.stage_frames, unit="step", dynamic_ncols=True,
                   desc=f"{recipe.curriculum[k].label} {k + 1}/{len(recipe.curriculum)}", disable=not t.progress,
                   file=sys.stderr, mininterval=0.5 if sys.stderr.isatty() else 15.0)
        log.start()
        try:
            batches = iter(collector)
            while True:
                with timeit("collect"):
                    batch = next(batches, None)
                if batch is None:
                    break
                state.total_frames += batch.numel()
                state.stage_frames += batch.numel()
                record_episodes(batch, state)
                learner.extend(batch)
                for metrics in learner.updates(batch):
                    log.add(metrics)
                bar.update(batch.numel())
                if state.total_frames - state.last_log >= t.log_every:
                    log.point(k, bar)
                if last and self.selection is not None and self.selection.due(state.total_frames, state.stage_starts[k]):
                    self._select()
                if state.total_frames - state.last_checkpoint >= t.checkpoint_every:
                    self.checkpoint()
                collector.update_policy_weights_()
                if STOP["requested"]:  # Ctrl-C or SIGTERM: a checkpoint of this very point, then stop
                    self.checkpoint(cadence=False)
                    raise Interrupted
            if state.total_frames > state.last_log:  # the stage's last point
                log.point(k, bar)
        finally:
            bar.close()
            collector.shutdown()

    def _resume_stage(self, k: int) -> None:
        """Back to the moment of the checkpoint, if it was taken in stage ``k``; the global
        generator last, since building the collector may have drawn from it."""
        resumed, self.stage_resume = self.stage_resume, None
        if resumed is None or resumed["stage"] != k:
            return
        self.log.losses = self.live.load_state_dict(resumed)
        set_rng_state(self.rng_at_checkpoint)

    def _select(self) -> None:
        """Fly the actor on the validation maps; the selection keeps it if it is the best."""
        with timeit("select"):
            metrics = self.selection.consider(self.algo.actor, self.state.total_frames)
        self.tracker.log_metrics(metrics, step=self.state.total_frames)

    def _restore_selected(self) -> None:
        """The run ends with the selected actor (the last stage's best on the validation maps)."""
        if self.selection is None:
            return
        if self.selection.last_at != self.state.total_frames:  # the last actor is a candidate too
            self._select()
        self.selection.finish(self.algo.actor, self.tracker)
