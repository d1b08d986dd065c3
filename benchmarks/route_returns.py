"""What the reward prefers: the discounted return of each policy's route, beside the
shortest-route pilot's, under one recipe's reward. Behind docs/results.md's "Why the
routes swerve late".

Each policy flies the fixed start of each map deterministically (one route); the
pilot (:class:`uavrl.experts.ShortestRoutePilot`, several clearances) flies the same
start. The reward is the recipe's training reward (the action-rate penalty included),
so a route with a higher return at the recipe's gamma is one its training should have
preferred.

    python benchmarks/route_returns.py policies/sac.pt policies/td3.pt [--recipe-of policies/sac.pt]
"""

from __future__ import annotations

import argparse

import torch
from torchrl.envs.utils import step_mdp

from uavrl.evaluate import evaluation_policy, load_policy
from uavrl.experts import ShortestRoutePilot
from uavrl.stack import make_env

GAMMAS = (0.99, 0.995, 1.0)


@torch.no_grad()
def fly(policy, env) -> dict[str, float]:
    td, rewards, turn = env.reset(), [], 0.0
    for _ in range(10_000):
        td = env.step(policy(td))
        rewards.append(float(td["next", "reward"][0, 0]))
        turn += float(td["action"][0].clamp(-1, 1).abs().sum())
        if bool(td["next", "done"][0, 0]):
            break
        td = step_mdp(td)
    row = {f"G({g})": sum(r * g**i for i, r in enumerate(rewards)) for g in GAMMAS}
    row.update(steps=len(rewards), M_a=turn, outcome=int(td["next", "outcome"][0, 0]))
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("policies", nargs="+")
    ap.add_argument("--recipe-of", help="the policy whose recipe's reward counts (default: the first)")
    ap.add_argument("--scenario", action="append", help="default: test_unfamiliar and test_sudden_threat")
    ap.add_argument("--margins", default="1,4,8", help="the pilot's clearances")
    args = ap.parse_args()
    torch.set_num_threads(1)
    _, recipe = load_policy(args.recipe_of or args.policies[0])
    e = recipe.env
    kw = {"apf": e.apf, "world": e.world, "reward_baseline": e.reward_baseline, "turn_penalty": e.turn_penalty,
          "action_rate_penalty": e.action_rate_penalty, "action_rate_power": e.action_rate_power, "shaping": e.shaping,
          "probe_spacing": e.probe_spacing,
          "shaping_gamma": recipe.algorithm.gamma, "attraction": e.attraction, "geodesic_margin": e.geodesic_margin,
          "geodesic_solver": e.geodesic_solver, "route_preview": e.route_preview}
    print(f"Reward of {args.recipe_of or args.policies[0]}'s recipe ({recipe.name}: action_rate_penalty "
          f"{e.action_rate_penalty:g}, turn_penalty {e.turn_penalty:g}, shaping {e.shaping}, attraction "
          f"{e.attraction}); fixed start, one route each.\n")
    print("| map | route | " + " | ".join(f"return, γ = {g:g}" for g in GAMMAS) + " | steps | M_a | reached |")
    print("|---|---|" + "---:|" * (len(GAMMAS) + 3))
    for sc in args.scenario or ["test_unfamiliar", "test_sudden_threat"]:
        flights = []
        for path in args.policies:
            actor, r = load_policy(path)
            if ((r.env.attraction, r.env.geodesic_margin, r.env.geodesic_solver, r.env.probe_step)
                    != (e.attraction, e.geodesic_margin, e.geodesic_solver, e.probe_step)):
                raise SystemExit(f"{path}: trained on attraction {r.env.attraction!r} (geodesic margin "
                                 f"{r.env.geodesic_margin:g}, solver {r.env.geodesic_solver}, probes {r.env.probe_step:g} "
                                 f"apart), the reward's recipe has {e.attraction!r} ({e.geodesic_margin:g}, "
                                 f"{e.geodesic_solver}, {e.probe_step:g}): its observation would not be the one it learned on")
            env = make_env(sc, batch_size=1, seed=0, observe_previous_action=r.env.observe_previous_action, **kw)
            flights.append((path, fly(evaluation_policy(actor, "deterministic"), env)))
        for m in (float(x) for x in args.margins.split(",")):
            env = make_env(sc, batch_size=1, seed=0, **kw)
            flights.append((f"shortest-route pilot, {m:g} clear", fly(ShortestRoutePilot(margin=m), env)))
        for name, row in flights:
            print(f"| {sc} | {name} | " + " | ".join(f"{row[f'G({g})']:.1f}" for g in GAMMAS)
                  + f" | {row['steps']} | {row['M_a']:.1f} | {'yes' if row['outcome'] == 1 else 'no'} |")


if __name__ == "__main__":
    main()
