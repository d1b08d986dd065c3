"""Is the residual turning step-to-step noise a command filter would remove? A policy
flown with its actions filtered (deterministic, start jitter 5 / ±10°, both test maps);
M_a counts the actions flown. Behind docs/results.md's "Levers on the residual turning".

Two filters, each at several widths:

- ``deadband``: every action of magnitude below the width set to 0;
- ``backlash`` (a play operator on the heading): the UAV's heading follows the heading
  the policy commands (the sum of its turns) to within the width, in turn-limit units,
  so a wobble of the command smaller than that is never flown and a steady turn is
  flown as commanded, late by at most the width.

    python benchmarks/action_deadband.py MODEL [--filter deadband|backlash] [--widths 0,0.03,0.06,0.1] [--episodes 500]
"""

from __future__ import annotations

import argparse

import torch
from tensordict import TensorDictBase
from torch import nn

from uavrl.evaluate import evaluate_policy, load_policy

MAPS = ("test_unfamiliar", "test_sudden_threat")
#: The backlash filter's state: how far the commanded heading is ahead of the flown one
#: (turn-limit units). A root key of the tensordict, so TorchRL's ``step_mdp`` carries it
#: to the next step and a compacted batch keeps each UAV's own.
LAG_KEY = "command_lag"


class _Filter(nn.Module):
    """``actor``'s actions, filtered at ``width`` by ``forward``."""

    def __init__(self, actor: nn.Module, width: float) -> None:
        super().__init__()
        self.actor, self.width = actor, width


class Deadband(_Filter):
    """``actor``'s action, 0 where its magnitude is below ``width``."""

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td = self.actor(td)
        a = td["action"]
        td["action"] = torch.where(a.abs() < self.width, torch.zeros_like(a), a)
        return td


class Backlash(_Filter):
    """``actor``'s turns through a play operator of ``width`` on the heading."""

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td = self.actor(td)
        command = td["action"].clamp(-1.0, 1.0)
        lag = td.get(LAG_KEY, None)
        fresh = td["steps"].reshape(command.shape) == 0
        lag = command if lag is None else torch.where(fresh, torch.zeros_like(command), lag) + command
        flown = (lag.sign() * (lag.abs() - self.width).clamp(min=0.0)).clamp(-1.0, 1.0)
        td.set(LAG_KEY, lag - flown)
        td["action"] = flown
        return td


FILTERS = {"deadband": Deadband, "backlash": Backlash}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("model")
    ap.add_argument("--filter", choices=sorted(FILTERS), default="deadband")
    ap.add_argument("--widths", "--thresholds", default="0,0.03,0.06,0.1")
    ap.add_argument("--episodes", type=int, default=500)
    args = ap.parse_args()
    torch.set_num_threads(1)
    actor, recipe = load_policy(args.model)
    print(f"{args.model}: deterministic, {args.episodes} episodes per map, start jitter 5 / ±10°\n")
    print(f"| {args.filter} | " + " | ".join(f"{m}: M_s, M_a, M_l" for m in MAPS) + " |")
    print("|---:|" + "---|" * len(MAPS))
    for width in (float(x) for x in args.widths.split(",")):
        cells = []
        for sc in MAPS:
            m = evaluate_policy(FILTERS[args.filter](actor, width), sc, args.episodes, "deterministic", 5, 10, recipe.env)
            cells.append(f"{m['success_rate']:.1%}, {m['smoothness']:.2f}, {m['length']:.1f}")
        print(f"| {width:g} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
