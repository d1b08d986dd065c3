"""Is the residual turning step-to-step noise a deadband would remove? A policy flown
with every action of magnitude below a threshold set to 0 (deterministic, start jitter
5 / ±10°, both test maps); M_a counts the actions flown. Behind docs/results.md's
"Levers on the residual turning".

    python benchmarks/action_deadband.py MODEL [--thresholds 0,0.03,0.06,0.1] [--episodes 500]
"""

from __future__ import annotations

import argparse

import torch
from tensordict import TensorDictBase
from torch import nn

from uavrl.evaluate import evaluate_policy, load_policy

MAPS = ("test_unfamiliar", "test_sudden_threat")


class Deadband(nn.Module):
    """``actor``'s action, 0 where its magnitude is below ``threshold``."""

    def __init__(self, actor: nn.Module, threshold: float) -> None:
        super().__init__()
        self.actor, self.threshold = actor, threshold

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td = self.actor(td)
        a = td["action"]
        td["action"] = torch.where(a.abs() < self.threshold, torch.zeros_like(a), a)
        return td


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("model")
    ap.add_argument("--thresholds", default="0,0.03,0.06,0.1")
    ap.add_argument("--episodes", type=int, default=500)
    args = ap.parse_args()
    torch.set_num_threads(1)
    actor, recipe = load_policy(args.model)
    print(f"{args.model}: deterministic, {args.episodes} episodes per map, start jitter 5 / ±10°\n")
    print("| deadband | " + " | ".join(f"{m}: M_s, M_a, M_l" for m in MAPS) + " |")
    print("|---:|" + "---|" * len(MAPS))
    for th in (float(x) for x in args.thresholds.split(",")):
        cells = []
        for sc in MAPS:
            m = evaluate_policy(Deadband(actor, th), sc, args.episodes, "deterministic", 5, 10, recipe.env)
            cells.append(f"{m['success_rate']:.1%}, {m['smoothness']:.1f}, {m['length']:.1f}")
        print(f"| {th:g} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
