"""Evaluation speed: 10,000 episodes of a 3 x 512 policy on test II, batched (finished
rows stop costing), and the single-trajectory planning time M_t at batch 1.

The episodes must last as long as real routes, so the benchmark's policy pays for a
3 x 512 actor network every step while the route is flown by a trained policy's
command (a fresh 3 x 512 network would crash within ~70 steps and flatter the
numbers): by default the newest model of ``benchmarks/quick_recipe.py``
(``outputs/bench-quick/*/model.pt``), else the APF planner.

    python benchmarks/evaluate_speed.py [--episodes 10000] [--model outputs/.../model.pt]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from torch import nn

from uavrl.config.recipes import load_recipe
from uavrl.evaluation.actors import deterministic_action_fn
from uavrl.evaluation.evaluate import (
    EvaluationRequest,
    episode_metrics,
    planning_time,
    run_episodes,
)
from uavrl.learning.algos import make_algorithm
from uavrl.learning.policies import load_policy
from uavrl.pilots.planners import APFPlanner
from uavrl.world.stack import make_env

SCENARIO = "test_sudden_threat"


class CostlyActor(nn.Module):
    """Runs the 3 x 512 actor every step (its cost is paid), flies the pilot's command."""

    def __init__(self, actor: nn.Module, pilot: nn.Module) -> None:
        super().__init__()
        self.actor, self.pilot = actor, pilot
        self.net = deterministic_action_fn(actor)

    def forward(self, td):
        a_net = self.net(td["observation"])
        td = self.pilot(td)
        td.set("action", td["action"] + 0.0 * a_net)
        return td


def newest_quick_model() -> str | None:
    found = sorted(Path("outputs/bench-quick").glob("*/model.pt"), key=lambda p: p.stat().st_mtime)
    return str(found[-1]) if found else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--model", help="a trained model.pt to time beside (e.g. from recipes/quick.yaml)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    torch.manual_seed(0)
    recipe = load_recipe("recipes/sac.yaml")  # 3 x 512
    actor = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu").actor
    model = args.model or newest_quick_model()
    if model:
        pilot, pilot_recipe = load_policy(model)
        pilot_name = f"the trained policy `{model}` ({pilot_recipe.algorithm.name}, {pilot_recipe.network.actor})"
    else:
        pilot, pilot_name = APFPlanner((300.0, 300.0)), "the APF planner"
    policy = CostlyActor(actor, pilot)
    t0 = time.perf_counter()
    ep = run_episodes(policy, SCENARIO, EvaluationRequest(episodes=args.episodes, seed=0),
                      fly_copies_once=False)  # a benchmark of batched flight
    batched = time.perf_counter() - t0
    m = episode_metrics(ep.outcome, ep.returns, ep.turn, ep.steps)
    steps_mean = float(ep.steps.double().mean())
    # Batch 1: the per-step cost of observe-act-step does not depend on the weights, so the
    # fresh 3 x 512 actor's short trajectories give it; M_t for a route is that times its steps.
    eager = planning_time(actor, SCENARIO, EvaluationRequest(episodes=20))
    fused = planning_time(actor, SCENARIO, EvaluationRequest(episodes=20), compile=True)
    route = 414  # steps of a test-II route (the paper's SAC: M_l = 413.68)
    lines = [
        "## Evaluation speed",
        "",
        f"`{SCENARIO}`, {args.episodes:,} episodes at once, a 3 × 512 actor evaluated every step (routes flown by "
        f"{pilot_name}'s command so that episodes last as long as routes: mean {steps_mean:.0f} steps, outcome "
        f"{m['success_rate']:.0%} success / {m['crash_rate']:.0%} crash / {m['range_exceeded_rate']:.0%} range exceeded), CPU, "
        f"torch threads {torch.get_num_threads()}.",
        "",
        "| what | time | target |",
        "|---|---:|---:|",
        f"| {args.episodes:,} episodes, batched (finished rows compacted away) | {batched:.1f} s ({batched / args.episodes * 1000:.2f} ms per trajectory) | < 120 s |",
        f"| one trajectory at batch 1, step by step (M_t as on board), eager: {eager['planning_seconds_per_step'] * 1000:.3f} ms per step, so a {route}-step test-II route | {eager['planning_seconds_per_step'] * route:.3f} s | < 0.1 s |",
        f"| the same with observe-act-step fused by `torch.compile` (the default of `uavrl evaluate`; compiled once in {fused['planning_compile_seconds']:.0f} s): {fused['planning_seconds_per_step'] * 1000:.3f} ms per step, so a {route}-step route | {fused['planning_seconds_per_step'] * route:.3f} s | < 0.1 s |",
        "| the paper's M_t | 0.57 s per trajectory | |",
    ]
    if model:
        learned, lrec = pilot, pilot_recipe
        t = planning_time(learned, SCENARIO, EvaluationRequest(episodes=5, env=lrec.env), compile=True)
        t0 = time.perf_counter()
        ep2 = run_episodes(learned, SCENARIO, EvaluationRequest(episodes=args.episodes, env=lrec.env, seed=0),
                           fly_copies_once=False)
        b2 = time.perf_counter() - t0
        m2 = episode_metrics(ep2.outcome, ep2.returns, ep2.turn, ep2.steps)
        # The default: a fixed start flown deterministically is one episode counted N times.
        t0 = time.perf_counter()
        ep3 = run_episodes(learned, SCENARIO, EvaluationRequest(episodes=args.episodes, env=lrec.env, seed=0))
        b3 = time.perf_counter() - t0
        m3 = episode_metrics(ep3.outcome, ep3.returns, ep3.turn, ep3.steps)
        lines += [
            f"| the trained policy alone ({lrec.network.actor}): {args.episodes:,} episodes batched "
            f"(success {m2['success_rate']:.0%}) / one trajectory at batch 1 | {b2:.1f} s / {t['planning_seconds']:.3f} s | |",
            f"| the same {args.episodes:,} from the fixed start as `uavrl evaluate` flies them by default: one episode "
            f"counted {args.episodes:,} times (flown: {ep3.flown}; M_a {m3['smoothness']:.4f} against {m2['smoothness']:.4f} "
            f"flying all) | {b3:.2f} s ({b2 / b3:.0f}x less) | |",
        ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        from _report import write_section

        write_section("evaluate_speed", text)


if __name__ == "__main__":
    main()
