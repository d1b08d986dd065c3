"""Policy selection on validation maps: keep the best policy of the last stage, not the last one.

An off-policy learner's policy keeps moving to the end of training, and where it
stops is partly luck: the same recipe and seed, trained on two commits of the code,
has ended both at 100 % on the test maps and at 0 % (docs/results.md). With
``training.select``, every ``every`` timesteps of the last curriculum stage the actor
is flown on a validation set and the best one so far is kept; the run ends with it
(the final evaluation, ``model.pt`` and the shipped policy are that actor). The
stage's last actor is always among the candidates.

The validation maps are the test maps' geometry with random circles: the start at
(10, 10) heading 45° and the target at (280, 280), as in test I and II, and four
circles of radius 20-35 drawn afresh for every episode, in half of the episodes one
of them across the start-target line (the head-on case that policies fail). One
batched run flies ``episodes`` episodes, each on its own map, from a generator
seeded by :data:`VALIDATION_SEED`, so every candidate meets the same maps. The test
maps themselves, and the generalisation set (:mod:`uavrl.generalisation`, fixed maps
from ``generate_scenario``), are never flown here. The best policy is the one with
the highest mean success over the validation modes; between equal successes, the one
that turns least (``M_a`` of the first mode).

Neither TorchRL nor the collectors select checkpoints on a validation set (its
trainers keep the last policy), so this is ours.
"""

from __future__ import annotations

import math
from typing import Any

from torch import nn

from uavrl.scenarios import RandomObstacles, Scenario, Start, Target

__all__ = ["VALIDATION_SEED", "VALIDATION_MAPS", "PolicySelection", "validate"]

#: The seed of the validation run's generator (its maps and its jitter).
VALIDATION_SEED = 8_000_000

#: Test I's start and target, four random circles per episode, one head-on in half.
VALIDATION_MAPS = Scenario(
    name="validation",
    start=Start(position=(10.0, 10.0), heading_deg=45.0),
    target=Target(position=(280.0, 280.0)),
    random_obstacles=RandomObstacles(count=4, radius=(20.0, 35.0), clearance=10.0, head_on=0.5),
)


def validate(actor: nn.Module, select, env, device: str, mode: str, seed: int) -> tuple[float, float]:
    """Success rate and ``M_a`` of ``actor`` on ``select.episodes`` validation maps in ``mode``."""
    from uavrl.evaluate import episode_metrics, run_episodes

    ep = run_episodes(actor, VALIDATION_MAPS, select.episodes, mode, select.jitter_radius, select.jitter_heading_deg,
                      env, device, seed)
    m = episode_metrics(ep.outcome, ep.returns, ep.turn, ep.steps, env.world.step_length, env.world.turn_limit_deg)
    return m["success_rate"], m["smoothness"]


class PolicySelection:
    """The best actor so far on the validation maps, its score and when it was seen.

    ``select`` is the recipe's ``training.select`` section; ``env`` its env section (the
    observation the actor reads). The state (``state_dict``) goes into checkpoints, so a
    resumed run keeps the best policy of the process before it.
    """

    def __init__(self, select, env, device: str) -> None:
        self.select, self.env, self.device = select, env, device
        self.best_score: tuple[float, float] | None = None
        self.best_frames = -1
        self.best_actor: dict[str, Any] | None = None
        self.next_at: int | None = None  # the timestep of the next validation
        self.last_at = -1  # the timestep of the last one

    def due(self, frames: int, stage_start: int) -> bool:
        """Whether a validation is due at ``frames`` (the last stage began at ``stage_start``)."""
        if self.next_at is None or self.next_at < stage_start:
            self.next_at = stage_start + self.select.every
        return frames >= self.next_at

    def consider(self, actor: nn.Module, frames: int) -> dict[str, float]:
        """Fly ``actor`` on the validation maps; keep it if it is the best so far.
        Returns the metrics to log (``select/...``)."""
        s = self.select
        metrics: dict[str, float] = {}
        successes, smoothness = [], math.nan
        for i, mode in enumerate(s.modes):
            success, turn = validate(actor, s, self.env, self.device, mode, VALIDATION_SEED)
            successes.append(success)
            metrics[f"select/{mode}/success_rate"] = success
            if not math.isnan(turn):
                metrics[f"select/{mode}/smoothness"] = turn
            if i == 0:
                smoothness = turn
        score = (sum(successes) / len(successes), -smoothness if not math.isnan(smoothness) else -math.inf)
        if self.best_score is None or score > self.best_score:
            self.best_score, self.best_frames = score, frames
            self.best_actor = {k: v.detach().clone() for k, v in actor.state_dict().items()}
        self.next_at, self.last_at = frames + s.every, frames
        metrics["select/score"] = score[0]
        metrics["select/best_timestep"] = float(self.best_frames)
        return metrics

    def restore_best(self, actor: nn.Module) -> int | None:
        """Load the best actor into ``actor``; its timestep, or None where none was seen."""
        if self.best_actor is None:
            return None
        actor.load_state_dict(self.best_actor)
        return self.best_frames

    def state_dict(self) -> dict[str, Any]:
        return {"best_score": self.best_score, "best_frames": self.best_frames, "best_actor": self.best_actor,
                "next_at": self.next_at, "last_at": self.last_at}

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        if not state:
            return
        score = state["best_score"]
        self.best_score = None if score is None else (float(score[0]), float(score[1]))
        self.best_frames = int(state["best_frames"])
        self.best_actor = state["best_actor"]
        self.next_at, self.last_at = state["next_at"], int(state["last_at"])
