"""The shortest-route pilot flying itself, over its settings: success, M_l and M_a on
the test maps (and any other scenario) from jittered starts. Behind docs/results.md's
numbers of the pilot at other margins, aims, tie-breaks and gains (the guidance
teacher's own routes, before a policy imitates them).

    python benchmarks/pilot_sweep.py --margin 4 6 8 [--lookahead 12] [--veer-left 0 5] [--gain 1 0.5] [--episodes 32]
"""

from __future__ import annotations

import argparse
import itertools

import torch

from uavrl.evaluate import run_episodes
from uavrl.experts import ShortestRoutePilot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--margin", type=float, nargs="+", default=[4.0])
    ap.add_argument("--lookahead", type=float, nargs="+", default=[12.0])
    ap.add_argument("--replan-distance", type=float, default=3.0)
    ap.add_argument("--line-of-sight", action="store_true")
    ap.add_argument("--veer-left", type=float, nargs="+", default=[0.0])
    ap.add_argument("--gain", type=float, nargs="+", default=[1.0])
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--scenarios", nargs="+", default=["test_unfamiliar", "test_sudden_threat"])
    args = ap.parse_args()
    torch.set_num_threads(1)
    print("| margin | aim | veer_left | gain | scenario | success | M_l | M_a |")
    print("|---:|---:|---:|---:|---|---:|---:|---:|")
    for margin, lookahead, veer, gain in itertools.product(args.margin, args.lookahead, args.veer_left, args.gain):
        for scenario in args.scenarios:
            pilot = ShortestRoutePilot(margin=margin, lookahead=lookahead, replan_distance=args.replan_distance,
                                       line_of_sight=args.line_of_sight, veer_left=veer, gain=gain)
            ep = run_episodes(pilot, scenario, args.episodes, jitter_radius=5, jitter_heading_deg=10)
            ok = ep.outcome == 1
            length = float(ep.steps[ok].float().mean()) if bool(ok.any()) else float("nan")
            turn = float(ep.turn[ok].mean()) if bool(ok.any()) else float("nan")
            print(f"| {margin:g} | {lookahead:g} | {veer:g} | {gain:g} | {scenario} | {float(ok.float().mean()):.1%} | {length:.1f} | {turn:.1f} |")


if __name__ == "__main__":
    main()
