"""Batched evaluation: N episodes at once, each row counted until its first episode ends."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from typing import Any

import torch
from tensordict.nn import InteractionType, set_interaction_type
from torch import nn

from uavrl.physics import OUTCOME
from uavrl.recipes import EnvSection
from uavrl.scenarios import Scenario, resolve_scenario
from uavrl.stack import make_env

__all__ = ["evaluate_policy", "with_start_jitter"]


def with_start_jitter(scenario: Scenario, radius: float, heading_deg: float) -> Scenario:
    if radius == 0 and heading_deg == 0:
        return scenario
    start = dataclasses.replace(scenario.start, jitter_radius=radius, jitter_heading_deg=heading_deg)
    return dataclasses.replace(scenario, start=start).validate(f"{scenario.name} (with start jitter)")


@torch.no_grad()
def evaluate_policy(
    actor: nn.Module,
    scenario: str | Scenario | Mapping[str, Any],
    episodes: int = 100,
    mode: str = "deterministic",
    jitter_radius: float = 0.0,
    jitter_heading_deg: float = 0.0,
    env_section: EnvSection | None = None,
    device: str | torch.device = "cpu",
    seed: int = 0,
) -> dict[str, float]:
    """Success rate, return, smoothness, length (successful episodes) and failure rates.

    The reward is the paper's (no turn penalty), so returns compare across recipes.
    """
    sc = with_start_jitter(resolve_scenario(scenario), jitter_radius, jitter_heading_deg)
    es = env_section or EnvSection()
    env = make_env(
        sc, batch_size=episodes, device=device, seed=seed, apf=es.apf, world=es.world, reward_baseline=es.reward_baseline
    )
    interaction = InteractionType.DETERMINISTIC if mode == "deterministic" else InteractionType.RANDOM
    td = env.reset()
    n = episodes
    finished = torch.zeros(n, dtype=torch.bool, device=env.device)
    ret = torch.zeros(n, device=env.device)
    turn = torch.zeros(n, device=env.device)
    length = torch.zeros(n, device=env.device)
    outcome = torch.zeros(n, dtype=torch.long, device=env.device)
    t0 = time.perf_counter()
    with set_interaction_type(interaction):
        for _ in range(env.base_env.params.max_steps + 1):
            td = actor(td)
            td = env.step(td)
            nxt = td["next"]
            live = ~finished
            ret += torch.where(live, nxt["reward"].squeeze(-1), 0.0)
            turn += torch.where(live, td["action"].clamp(-1, 1).abs().squeeze(-1), 0.0)
            length += live.float()
            done = nxt["done"].squeeze(-1) & live
            outcome = torch.where(done, nxt["outcome"].squeeze(-1), outcome)
            finished |= done
            if bool(finished.all()):
                break
            from torchrl.envs.utils import step_mdp

            td = step_mdp(td)
    elapsed = time.perf_counter() - t0
    ok = outcome == OUTCOME["success"]
    ns = int(ok.sum())

    def mean(x: torch.Tensor) -> float:
        return float(x[ok].mean()) if ns else math.nan

    step_deg = env.base_env.params.turn_limit_deg
    return {
        "success_rate": ns / n,
        "crash_rate": float((outcome == OUTCOME["crash"]).float().mean()),
        "range_exceeded_rate": float((outcome == OUTCOME["range_exceeded"]).float().mean()),
        "return": mean(ret),
        "smoothness": mean(turn),
        "smoothness_deg": mean(turn) * step_deg if ns else math.nan,
        "length": mean(length) * env.base_env.params.step_length if ns else math.nan,
        "seconds_per_trajectory_batched": elapsed / n,
        "episodes": n,
    }
