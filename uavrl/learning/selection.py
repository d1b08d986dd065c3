"""Policy selection on validation maps: keep the best policy of the last stage, not the last one.

An off-policy learner's policy keeps moving to the end of training, and where it
stops is partly luck: the same recipe and seed, trained on two commits of the code,
has ended both at 100 % on the test maps and at 0 %. With
``training.select``, every ``every`` timesteps of the last curriculum stage the actor
is flown on a validation set and the best one so far is kept; the run ends with it
(the final evaluation, ``model.pt`` and the shipped policy are that actor). The
stage's last actor is always among the candidates.

The validation maps are the test maps' geometry with random circles: the start at
(10, 10) heading 45° and the target at (280, 280), as in test I and II, and four
circles of radius 20-35 drawn afresh for every episode, in half of the episodes one
of them across the start-target line (the head-on case that policies fail), each from
a start jittered by 5 and up to 10 degrees. One batched run flies ``episodes``
episodes, each on its own map, from a generator
seeded by :data:`VALIDATION_SEED`, so every candidate meets the same maps. The test
maps themselves, and the generalisation set (:mod:`uavrl.evaluation.generalisation`, fixed maps
from ``generate_scenario``), are never flown here. The best policy is the one with
the highest mean success over the validation modes; between equal successes, the one
that turns least (``M_a`` of the first mode). The best success only rises, so the
chosen actor is the only candidate kept, and the choice is the rule applied to all of
them, whatever came after.

Neither TorchRL nor the collectors select checkpoints on a validation set (its
trainers keep the last policy), so this is ours.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, replace
from typing import Any

from torch import nn

from uavrl.evaluation.evaluate import EvaluationRequest, episode_metrics, run_episodes
from uavrl.world.geodesic import GeodesicFields
from uavrl.world.scenarios import VALIDATION_SCENARIOS, Scenario

__all__ = ["VALIDATION_SEED", "VALIDATION_MAPS", "Candidate", "PolicySelection", "choose", "validate",
           "validation_maps"]

#: The seed of the validation run's generator (its maps and its jitter).
VALIDATION_SEED = 8_000_000

#: The validation starts' jitter: radius and heading (degrees), the studies' own.
JITTER_RADIUS, JITTER_HEADING_DEG = 5.0, 10.0

#: Test I's start and target, four random circles per episode, one head-on in half
#: (the scenario named ``validation``).
VALIDATION_MAPS = VALIDATION_SCENARIOS["validation"]


def validation_maps(emergent: float = 0.0) -> Scenario:
    """:data:`VALIDATION_MAPS`, with an emergent threat across the start-target line in
    ``emergent`` of the episodes (test II's kind of case; the scenario ``validation_emergent``)."""
    if emergent == 0:
        return VALIDATION_MAPS
    return replace(VALIDATION_MAPS, name="validation_emergent",
                   random_obstacles=replace(VALIDATION_MAPS.random_obstacles, emergent=emergent))


def validate(actor: nn.Module, select, env, device: str, mode: str, seed: int,
             geodesic: GeodesicFields | None = None) -> tuple[float, float, float]:
    """Success rate, ``M_a`` and ``M_l`` of ``actor`` on ``select.episodes`` validation maps in ``mode``
    (``geodesic``: the maps' solved fields, reused from an earlier validation)."""

    ep = run_episodes(actor, VALIDATION_MAPS, EvaluationRequest(episodes=select.episodes, mode=mode,
                      jitter_radius=JITTER_RADIUS, jitter_heading_deg=JITTER_HEADING_DEG, env=env, device=device,
                      seed=seed), geodesic=geodesic)
    m = episode_metrics(ep.outcome, ep.returns, ep.turn, ep.steps, env.world.step_length, env.world.turn_limit_deg)
    return m["success_rate"], m["smoothness"], m["length"]


@dataclass
class Candidate:
    """One validated actor: its timestep, mean success over the modes, ``M_a`` and ``M_l``
    of the first mode (NaN where it never succeeded) and its weights."""

    frames: int
    success: float
    smoothness: float
    length: float
    actor: dict[str, Any]

    def rank(self) -> tuple[float, float, int]:
        """The order among equally successful candidates: less ``M_a``, then more success, then earlier."""
        return (math.inf if math.isnan(self.smoothness) else self.smoothness), -self.success, self.frames


def choose(candidates: list[Candidate]) -> Candidate:
    """The rule: of the candidates with the best success, the one that turns least; then
    the more successful; then the earliest."""
    top = max(c.success for c in candidates)
    return min((c for c in candidates if c.success >= top - _EPS), key=Candidate.rank)


_EPS = 1e-9  # a mean over modes of k / episodes is not exact in binary


class PolicySelection:
    """The validated actors that can still be chosen, and the chosen one so far.

    ``select`` is the recipe's ``training.select`` section; ``env`` its env section (the
    observation the actor reads). The state (``state_dict``) goes into checkpoints, so a
    resumed run chooses among the candidates of the process before it too.
    """

    def __init__(self, select, env, device: str) -> None:
        self.select, self.env, self.device = select, env, device
        self.candidates: list[Candidate] = []
        self.next_at: int | None = None  # the timestep of the next validation
        self.last_at = -1  # the timestep of the last one
        # Every validation flies the same maps (one seed): with the geodesic attraction
        # their fields (a circle appearing makes another) are solved at the first one
        # and looked up after. Solving them was nine tenths of a validation's time.
        self.geodesic = (env.geodesic_fields(VALIDATION_MAPS.size, memo=4 * select.episodes)
                         if env.attraction == "geodesic" else None)

    @property
    def best(self) -> Candidate | None:
        """The chosen candidate so far (None before the first validation)."""
        return choose(self.candidates) if self.candidates else None

    @property
    def best_frames(self) -> int:
        return -1 if self.best is None else self.best.frames

    @property
    def best_score(self) -> float | None:
        """The chosen candidate's mean success over the modes."""
        return None if self.best is None else self.best.success

    def due(self, frames: int, stage_start: int) -> bool:
        """Whether a validation is due at ``frames`` (the last stage began at ``stage_start``)."""
        if self.next_at is None or self.next_at < stage_start:
            self.next_at = stage_start + self.select.every
        return frames >= self.next_at

    def consider(self, actor: nn.Module, frames: int) -> dict[str, float]:
        """Fly ``actor`` on the validation maps and add it to the candidates.
        Returns the metrics to log (``select/...``)."""
        s = self.select
        metrics: dict[str, float] = {}
        successes, first = [], (math.nan, math.nan)
        for i, mode in enumerate(s.modes):
            success, turn, length = validate(actor, s, self.env, self.device, mode, VALIDATION_SEED, geodesic=self.geodesic)
            successes.append(success)
            metrics[f"select/{mode}/success_rate"] = success
            if not math.isnan(turn):
                metrics[f"select/{mode}/smoothness"] = turn
                metrics[f"select/{mode}/length"] = length
            if i == 0:
                first = (turn, length)
        new = Candidate(frames, sum(successes) / len(successes), first[0], first[1],
                        {k: v.detach().clone() for k, v in actor.state_dict().items()})
        # The best success only rises, so an actor not chosen now never will be: keep the chosen one.
        self.candidates = [choose([*self.candidates, new])]
        self.next_at, self.last_at = frames + s.every, frames
        metrics["select/score"] = new.success
        metrics["select/best_timestep"] = float(self.best_frames)
        return metrics

    def restore_best(self, actor: nn.Module) -> int | None:
        """Load the chosen actor into ``actor``; its timestep, or None where none was seen."""
        best = self.best
        if best is None:
            return None
        actor.load_state_dict(best.actor)
        return best.frames

    def finish(self, actor: nn.Module, tracker) -> None:
        """Load the chosen actor into ``actor`` at the run's end, tag ``tracker``'s run with
        its timestep and say which it is."""
        frames = self.restore_best(actor)
        if frames is None:
            return
        tracker.set_tags({"uavrl.selected_timestep": str(frames)})
        print(f"selection: the actor of timestep {frames} (validation score {self.best_score:.3f}) is the run's policy",
              file=sys.stderr)

    def state_dict(self) -> dict[str, Any]:
        return {"candidates": [vars(c).copy() for c in self.candidates], "next_at": self.next_at,
                "last_at": self.last_at}

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        if not state:
            return
        if "candidates" not in state:  # a checkpoint of the code that kept the best actor alone
            score = state["best_score"]
            state = {**state, "candidates": [] if score is None else [
                {"frames": state["best_frames"], "success": score[0], "smoothness": -score[1], "length": math.nan,
                 "actor": state["best_actor"]}]}
        self.candidates = [Candidate(int(c["frames"]), float(c["success"]), float(c["smoothness"]),
                                     float(c["length"]), c["actor"]) for c in state["candidates"]]
        self.next_at, self.last_at = state["next_at"], int(state["last_at"])
