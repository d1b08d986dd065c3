"""Minutes of training to a policy: the shipped recipes' whole curricula, one seed at a time
alone on this machine (issue 9's target: each seed in 15 minutes on 2 cores).

The study trains two seeds at once, one per core, so its cells' minutes (docs/results.md,
"Every seed") are those of a shared machine; this trains one run with every core, as a
user running ``uavrl train recipes/best-td3.yaml`` would. The number is the run's
``uavrl.train_seconds``: setup, every stage and policy selection, not the final
evaluation (turned off here, as is tracking).

    python benchmarks/train_time.py [--recipes recipes/best-td3.yaml ...] [--seeds 0] [key=value ...]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from _report import write_section

from uavrl.recipes import load_recipe
from uavrl.train import train


def updates(recipe) -> str:
    """The table's updates per timestep: the recipe's ratio off-policy; PPO's epochs over
    each batch instead (its recipe may carry a ratio it never reads)."""
    a = recipe.algorithm
    if a.off_policy:
        return f"{a.updates_per_step:g}"
    return f"PPO: {a.ppo.epochs} epochs of {a.ppo.frames_per_batch:,} / {a.batch_size}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--recipes", nargs="+", default=["recipes/best-sac.yaml", "recipes/best-td3.yaml",
                                                     "recipes/best-ppo.yaml"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    rows = []
    for path in args.recipes:
        for seed in args.seeds:
            recipe = load_recipe(path, [*args.overrides, f"training.seed={seed}", "evaluation.scenarios=[]",
                                        "tracking.enabled=false", "training.progress=false",
                                        f"training.output_dir=outputs/bench-train-time/{Path(path).stem}-{seed}"])
            t0 = time.perf_counter()
            result = train(recipe)
            call = time.perf_counter() - t0
            stages = " + ".join(f"{s.timesteps:,}" for s in recipe.curriculum)
            rows.append(f"| `{path}` | {seed} | {stages} | {recipe.env.num_envs} | "
                        f"{updates(recipe)} | {result.train_seconds / 60:.1f} | {call / 60:.1f} |")
            print(rows[-1], flush=True)
    text = "\n".join([
        "## Training time of " + ", ".join(f"`{p}`" for p in args.recipes),
        "",
        f"Each recipe's whole curriculum, one run at a time alone on the machine, torch threads "
        f"{torch.get_num_threads()}, CPU; the final evaluation and tracking off. Minutes: the run's "
        "`uavrl.train_seconds` (setup, every stage, policy selection), and the whole call.",
        "",
        "| recipe | seed | timesteps | UAVs per step | updates per timestep | training (min) | call (min) |",
        "|---|---:|---|---:|---:|---:|---:|",
        *rows,
    ])
    print(text)
    if not args.no_write:  # a section per set of recipes (and overrides), so runs of other sets stay
        name = "train_time:" + ",".join(Path(p).stem for p in args.recipes)
        if args.seeds != [0]:  # seed 0's section stays beside other seeds'
            name += ":seeds=" + ",".join(map(str, args.seeds))
        write_section(name + "".join(f" {o}" for o in args.overrides).replace(" ", "_"), text)


if __name__ == "__main__":
    main()
