"""Wall-clock time of a recipe's first N timesteps (its first curriculum stage, cut to N).

    python benchmarks/recipe_wallclock.py [--recipe recipes/sac.yaml] [--timesteps 10000] [key=value ...]

With overrides (e.g. ``training.precision=bf16``) the result gets a section of its own.
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

import torch

from uavrl.config.recipes import load_recipe
from uavrl.learning.train import train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--recipe", default="recipes/sac.yaml")
    ap.add_argument("--timesteps", type=int, default=10_000)
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    recipe = load_recipe(args.recipe, args.overrides)
    first = recipe.curriculum[0]
    recipe = load_recipe(
        args.recipe,
        [*args.overrides, f"curriculum=[{{scenario: {first.scenario}, timesteps: {args.timesteps}}}]",
         "evaluation.scenarios=[]", "tracking.enabled=false", "training.progress=false",
         "training.output_dir=outputs/bench-wallclock"],
    )
    t0 = time.perf_counter()
    result = train(recipe)
    seconds = time.perf_counter() - t0
    a = recipe.algorithm
    text = "\n".join([
        f"## Wall clock: {Path(args.recipe).name}, first {args.timesteps:,} timesteps",
        "",
        f"`{Path(args.recipe).name}` ({a.name}, networks {recipe.network.actor}, batch {a.batch_size}, "
        f"{a.updates_per_step:g} update per timestep after {a.learning_starts} random steps, "
        f"{recipe.env.num_envs} UAV(s), stage `{first.scenario}`"
        + (f", overrides `{' '.join(args.overrides)}`" if args.overrides else "")
        + f"), CPU, torch threads {torch.get_num_threads()}, one seed: "
        f"**{seconds / 60:.1f} minutes** for {result.total_frames:,} timesteps "
        f"({result.total_frames / seconds:.1f} timesteps/s); training success over the last 50 episodes "
        f"{result.final_success_rate:.0%}.",
    ])
    print(text)
    if not args.no_write:
        from _report import write_section

        suffix = "".join("_" + re.sub(r"[^A-Za-z0-9]+", "-", o) for o in args.overrides)
        write_section(f"wallclock_{Path(args.recipe).stem}{suffix}", text)


if __name__ == "__main__":
    main()
