"""The generalisation set: test-I-like maps no recipe trains on, and a policy's results there.

Each map comes from :func:`uavrl.world.scenarios.generate_scenario` with a seed from
``GENERALISATION_SEED`` on: four circles of radius 20-35 between a start region
near one corner and a target region near the other, like test I. Training never
draws from these seeds (training maps are random per episode, from the env's own
generator), so the set is unseen by construction. A seed whose map has no
collision-free path (the shortest-path yardstick is infinite) is skipped, so the
set always holds ``count`` flyable maps, the same ones on every machine.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from torch import nn

from uavrl.evaluation.evaluate import EvaluationRequest, episode_metrics, run_episodes
from uavrl.pilots.planners import shortest_path_length
from uavrl.world.physics import OUTCOME
from uavrl.world.scenarios import Scenario, generate_scenario

__all__ = ["GENERALISATION_REQUEST", "GENERALISATION_SEED", "generalisation_maps", "evaluate_generalisation", "generalisation_summary"]

#: The first seed of the set; no recipe trains on ``generate_scenario`` seeds.
GENERALISATION_SEED = 7_000_000
#: The studies' flights of the set: 20 deterministic episodes a map from starts jittered by 5 / 10 degrees.
GENERALISATION_REQUEST = EvaluationRequest(episodes=20, mode="deterministic", jitter_radius=5.0, jitter_heading_deg=10.0)


@functools.lru_cache(maxsize=8)
def generalisation_maps(count: int = 100, first_seed: int = GENERALISATION_SEED) -> tuple[Scenario, ...]:
    """``count`` flyable test-I-like maps, named ``gen_<seed>``, the same on every call
    (built once per process: a study evaluates every child on them)."""

    if count < 1:
        raise ValueError(f"count: expected an integer >= 1, got {count!r}")
    maps: list[Scenario] = []
    seed = first_seed
    while len(maps) < count:
        s = generate_scenario(seed, name=f"gen_{seed}")
        seed += 1
        if math.isfinite(shortest_path_length(s)):
            maps.append(s)
        if seed - first_seed > 20 * count:  # pragma: no cover - the generator's maps are almost all flyable
            raise RuntimeError(f"generalisation_maps: only {len(maps)} flyable maps in {seed - first_seed} seeds")
    return tuple(maps)


def evaluate_generalisation(
    policy: nn.Module,
    maps: Sequence[Scenario],
    request: EvaluationRequest = GENERALISATION_REQUEST,
    record_failures: int = 1,
) -> list[dict[str, Any]]:
    """One row per map: success, ``M_a``, ``M_l``, the gap to the map's shortest path,
    and (for maps with a failed episode) up to ``record_failures`` failed routes. Map
    ``i`` is flown with ``request``'s seed + ``i``."""

    es, episodes = request.env, request.episodes
    rows = []
    for i, sc in enumerate(maps):
        ep = run_episodes(policy, sc, replace(request, seed=request.seed + i),
                          record_routes=episodes if record_failures else 0)
        m = episode_metrics(ep.outcome, ep.returns, ep.turn, ep.steps, es.world.step_length, es.world.turn_limit_deg)
        bound = shortest_path_length(sc)
        row = {"map": sc.name, "episodes": m["episodes"], "success_rate": m["success_rate"],
               "crash_rate": m["crash_rate"], "smoothness": m["smoothness"], "length": m["length"],
               "shortest_length": bound, "length_gap": m["length"] / bound - 1 if m["success_rate"] > 0 else math.nan}
        failed = [k for k in range(min(episodes, len(ep.routes))) if int(ep.outcome[k]) != OUTCOME["success"]]
        row["failed_routes"] = [ep.routes[k].tolist() for k in failed[:record_failures]]
        rows.append(row)
    return rows


def generalisation_summary(rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    """The set's numbers: success over all episodes, maps solved in every episode, and the
    means over maps (with a success) of the length gap and ``M_a``."""

    def mean(key: str) -> float:
        vals = [r[key] for r in rows if not math.isnan(r[key])]
        return sum(vals) / len(vals) if vals else math.nan

    episodes = sum(r["episodes"] for r in rows)
    return {
        "maps": float(len(rows)),
        "success_rate": sum(r["success_rate"] * r["episodes"] for r in rows) / episodes if episodes else math.nan,
        "maps_always_solved": float(sum(r["success_rate"] == 1.0 for r in rows)),
        "maps_never_solved": float(sum(r["success_rate"] == 0.0 for r in rows)),
        "length_gap": mean("length_gap"),
        "smoothness": mean("smoothness"),
    }
