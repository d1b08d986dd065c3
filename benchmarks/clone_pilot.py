"""Can the paper's observation carry the shortest-route pilot's actions? A behaviour
clone of the pilot with DAgger, behind docs/results.md's "Why the routes swerve late".

A 64 x 64 deterministic actor (tanh output) on the 34 numbers of best-sac.yaml's
observation (the paper's 33 and the last action) is fitted by mean squared error to
the pilot's actions (:class:`uavrl.experts.ShortestRoutePilot`, 4 clear) on the
random training maps (``recipes/maps/random-four.yaml``, 64 UAVs): round 0 flies the
pilot; later rounds fly the pilot or the clone (beta: the pilot's share), always
labelled with the pilot's action at the state reached (DAgger). After each round: the
fit's last batch error, and the clone on both test maps and on the training maps
(200 jittered episodes each: success, M_a, M_l).

With ``--attraction geodesic`` the observation's potentials are those of the field
that attracts round the circles (best-sac.yaml's), whose slope already points down the
shortest route.

``--lookahead``, ``--replan-distance`` and ``--line-of-sight`` set the pilot as
``algorithm.guidance`` does (its defaults: 6, never, off).

``--temporal T --spatial S`` add CAPS's terms to the fit (as ``algorithm.smoothness``
does to an actor's loss): ``T |pi(s) - pi(s')|`` on each labelled transition and
``S |pi(s) - pi(s + eps)|``, ``eps ~ N(0, 0.05^2)``.

    python benchmarks/clone_pilot.py [--rounds 5] [--steps 1500] [--attraction geodesic] [--temporal 1 --spatial 0.5]
        [--lookahead 12 --replan-distance 3 --line-of-sight]
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn

from uavrl.evaluate import evaluate_policy
from uavrl.experts import ShortestRoutePilot
from uavrl.recipes import EnvSection
from uavrl.stack import make_env

MAPS = ("test_unfamiliar", "test_sudden_threat", "recipes/maps/random-four.yaml")


class Clone(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(34, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 1), nn.Tanh())

    def forward(self, td):
        td.set("action", self.net(td["observation"]))
        return td


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=1500, help="env steps of 64 UAVs per round")
    ap.add_argument("--attraction", choices=["paper", "geodesic"], default="paper")
    ap.add_argument("--temporal", type=float, default=0.0)
    ap.add_argument("--spatial", type=float, default=0.0)
    ap.add_argument("--lookahead", type=float, default=6.0, help="the pilot's (algorithm.guidance.lookahead)")
    ap.add_argument("--replan-distance", type=float, default=None, help="the pilot's (algorithm.guidance.replan_distance)")
    ap.add_argument("--line-of-sight", action="store_true", help="the pilot's (algorithm.guidance.line_of_sight)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    n = 64
    env = make_env(MAPS[2], batch_size=n, seed=1, observe_previous_action=True, attraction=args.attraction)
    pilot = ShortestRoutePilot(margin=4.0, lookahead=args.lookahead, replan_distance=args.replan_distance,
                               line_of_sight=args.line_of_sight)
    clone = Clone()
    xs, xn, ys = [], [], []
    t0 = time.perf_counter()
    print("| round | pilot's share | labelled states | fit error | test I: M_s, M_a, M_l | test II | training maps |")
    print("|---:|---:|---:|---:|---|---|---|")
    for rnd in range(args.rounds):
        beta = max(0.0, 1.0 - 0.5 * rnd)
        td = env.reset()
        with torch.no_grad():
            for _ in range(args.steps):
                label = pilot(td.clone())["action"]
                xs.append(td["observation"].clone())
                ys.append(label)
                act = clone.net(td["observation"])
                td.set("action", torch.where(torch.rand(n, 1) < beta, label, act))
                out, td = env.step_and_maybe_reset(td)
                xn.append(out["next", "observation"].clone())
        x, x1, y = torch.cat(xs), torch.cat(xn), torch.cat(ys)
        opt = torch.optim.Adam(clone.parameters(), 1e-3)
        for _ in range(3 if rnd < args.rounds - 1 else 6):
            perm = torch.randperm(len(x))
            for i in range(0, len(x), 256):
                b = perm[i : i + 256]
                mu = clone.net(x[b])
                loss = (mu - y[b]).pow(2).mean()
                fit = loss
                if args.temporal > 0:
                    loss = loss + args.temporal * (mu - clone.net(x1[b])).abs().mean()
                if args.spatial > 0:
                    loss = loss + args.spatial * (mu - clone.net(x[b] + 0.05 * torch.randn_like(x[b]))).abs().mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
        es = EnvSection(observe_previous_action=True, attraction=args.attraction)
        cells = []
        for sc in MAPS:
            m = evaluate_policy(clone, sc, 200, jitter_radius=5, jitter_heading_deg=10, env_section=es)
            cells.append(f"{100 * m['success_rate']:.1f}%, {m['smoothness']:.1f}, {m['length']:.1f}")
        print(f"| {rnd} | {beta:.1f} | {len(x):,} | {fit.item():.4f} | " + " | ".join(cells) + " |", flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
