"""Where a policy turns: one deterministic route, step by step, printing each step
whose turn is large or that passes near a circle (the action, the gap to the nearest
active circle's boundary and the reward). Behind docs/results.md's "Where the turning
happens". At the end: the route's Σ|a| (M_a), its net turn Σa, and Σ|a| of the actions
averaged over 5, 11 and 21 steps: what is left after the averaging is the route's
shape (its swings), what goes is step-to-step noise.

    python benchmarks/route_actions.py MODEL [--scenario test_unfamiliar] [--min-action 0.3]
"""

from __future__ import annotations

import argparse

import torch
from torchrl.envs.utils import step_mdp

from uavrl.evaluate import _env_kwargs, evaluation_policy, load_policy
from uavrl.stack import make_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("model")
    ap.add_argument("--scenario", default="test_unfamiliar")
    ap.add_argument("--min-action", type=float, default=0.3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    actor, recipe = load_policy(args.model)
    env = make_env(args.scenario, batch_size=1, seed=0, **_env_kwargs(recipe.env))
    policy = evaluation_policy(actor, "deterministic")
    td, actions = env.reset(), []
    with torch.no_grad():
        for t in range(recipe.env.world.max_steps + 1):
            td = policy(td)
            a = float(td["action"][0, 0])
            gap = (td["position"][0] - td["obstacle_center"][0]).norm(dim=-1) - td["obstacle_radius"][0]
            gap = float(gap[td["obstacle_active"][0]].min())
            td = env.step(td)
            actions.append(a)
            if abs(a) >= args.min_action:
                print(f"step {t:4d}  a {a:+.2f}  gap {gap:5.1f}  reward {float(td['next', 'reward'][0, 0]):+.3f}")
            if bool(td["next", "done"].any()):
                break
            td = step_mdp(td)
    a = torch.tensor(actions)
    averaged = []
    for w in (5, 11, 21):
        # "full" padding: every action counts in w windows, so the first and last turns keep their weight
        smooth = torch.nn.functional.conv1d(a.view(1, 1, -1), torch.ones(1, 1, w) / w, padding=w - 1).view(-1)
        averaged.append(f"{w} steps {float(smooth.abs().sum()):.1f}")
    print(f"{t + 1} steps, sum |a| {float(a.abs().sum()):.1f}, net turn {float(a.sum()):+.1f}; "
          f"sum |a| averaged over {', '.join(averaged)}")


if __name__ == "__main__":
    main()
