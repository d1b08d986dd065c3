"""Evaluation speed: 10,000 episodes of a 3 x 512 policy on test II, batched (finished
rows stop costing), and the single-trajectory planning time M_t at batch 1.

The episodes must last as long as real routes, so the benchmark's policy pays for a
3 x 512 actor network every step while the route is flown by the APF planner's
command (a fresh 3 x 512 network would crash within ~70 steps and flatter the
numbers). The learned quick-recipe policy is timed beside it when a model is given.

    python benchmarks/evaluate_speed.py [--episodes 10000] [--model outputs/.../model.pt]
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn

from uavrl.algos import make_algorithm
from uavrl.evaluate import episode_metrics, load_policy, planning_time, run_episodes
from uavrl.kernel import WorldKernel
from uavrl.nets import deterministic_action_fn
from uavrl.physics import OUTCOME
from uavrl.planners import APFPlanner
from uavrl.recipes import load_recipe
from uavrl.stack import make_env

SCENARIO = "test_sudden_threat"


class CostlyActor(nn.Module):
    """Runs the 3 x 512 actor every step (its cost is paid), flies the APF planner's command."""

    def __init__(self, actor: nn.Module, planner: APFPlanner) -> None:
        super().__init__()
        self.actor, self.planner = actor, planner
        self.net = deterministic_action_fn(actor)

    def forward(self, td):
        a_net = self.net(td["observation"])
        td = self.planner(td)
        td.set("action", td["action"] + 0.0 * a_net)
        return td


def single_trajectory_seconds(actor: nn.Module, planner: APFPlanner, runs: int = 5) -> tuple[float, float, int]:
    env = make_env(SCENARIO, batch_size=1, seed=0)
    kernel = WorldKernel(env.base_env)
    act = deterministic_action_fn(actor)
    times, steps = [], 0
    with torch.no_grad():
        for _ in range(runs):
            td = env.reset()
            t0 = time.perf_counter()
            s = kernel.state_from(td)
            n = 0
            while True:
                a_net = act(kernel.observation(s))
                a = planner.choose(s.position, s.heading, s.goal, s.centers, s.radii, s.appear_at, s.steps) + 0.0 * a_net
                s, _, outcome = kernel.step(s, a)
                n += 1
                if int(outcome) != OUTCOME["flying"]:
                    break
            times.append(time.perf_counter() - t0)
            steps = n
    return sorted(times)[len(times) // 2], sorted(times)[len(times) // 2] / steps, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--model", help="a trained model.pt to time beside (e.g. from recipes/quick.yaml)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    torch.manual_seed(0)
    recipe = load_recipe("recipes/sac.yaml")  # 3 x 512
    actor = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu").actor
    planner = APFPlanner((300.0, 300.0))
    policy = CostlyActor(actor, planner)
    t0 = time.perf_counter()
    ep = run_episodes(policy, SCENARIO, episodes=args.episodes, seed=0)
    batched = time.perf_counter() - t0
    m = episode_metrics(ep.outcome, ep.returns, ep.turn, ep.steps)
    steps_mean = float(ep.steps.double().mean())
    single, per_step, n_steps = single_trajectory_seconds(actor, planner)
    lines = [
        "## Evaluation speed",
        "",
        f"`{SCENARIO}`, {args.episodes:,} episodes at once, a 3 × 512 actor evaluated every step (routes flown by "
        f"the APF planner's command so that episodes last as long as routes: mean {steps_mean:.0f} steps, outcome "
        f"{m['success_rate']:.0%} success / {m['crash_rate']:.0%} crash / {m['range_exceeded_rate']:.0%} range exceeded), CPU, "
        f"torch threads {torch.get_num_threads()}.",
        "",
        "| what | time | target |",
        "|---|---:|---:|",
        f"| {args.episodes:,} episodes, batched (finished rows compacted away) | {batched:.1f} s ({batched / args.episodes * 1000:.2f} ms per trajectory) | < 120 s |",
        f"| one trajectory at batch 1, step by step (M_t as on board), {n_steps} steps | {single:.3f} s ({per_step * 1000:.3f} ms per step) | < 0.1 s |",
        "| the paper's M_t | 0.57 s per trajectory | |",
    ]
    if args.model:
        learned, lrec = load_policy(args.model)
        t = planning_time(learned, SCENARIO, lrec.env, trajectories=5)
        t0 = time.perf_counter()
        ep2 = run_episodes(learned, SCENARIO, episodes=args.episodes, env_section=lrec.env, seed=0)
        b2 = time.perf_counter() - t0
        m2 = episode_metrics(ep2.outcome, ep2.returns, ep2.turn, ep2.steps)
        lines.append(
            f"| learned policy `{args.model}` ({lrec.network.actor}): {args.episodes:,} episodes batched "
            f"(success {m2['success_rate']:.0%}) / one trajectory at batch 1 | {b2:.1f} s / {t['planning_seconds']:.3f} s | |"
        )
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        from _report import write_section

        write_section("evaluate_speed", text)


if __name__ == "__main__":
    main()
