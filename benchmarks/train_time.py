"""Minutes of training to a policy: the shipped recipes' whole curricula, one seed at a time
alone on this machine (the target: each seed in 15 minutes on 2 cores).

The study trains two seeds at once, one per core, so its cells' minutes (docs/results.md,
"Every seed") are those of a shared machine; this trains one run with every core, as a
user running ``uavrl train recipes/best-td3.yaml`` would. The number is the run's
``uavrl.train_seconds``: setup, every stage and policy selection, not the final
evaluation (turned off here, as is tracking).

With ``training.compile`` a run compiles: each run starts
with an empty compile cache (a fresh ``TORCHINDUCTOR_CACHE_DIR``, dynamo reset), so its
minutes include what a first run on a fresh install pays; ``--warm-cache`` keeps the
cache between runs. ``--evaluate`` keeps the recipe's final evaluation (not in the
minutes) and adds its success, ``M_a`` and ``M_l`` per map to the table: a check that
the run learned what the study's cells did.

    python benchmarks/train_time.py [--recipes recipes/best-td3.yaml ...] [--seeds 0] [--evaluate] [key=value ...]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import torch
from _report import write_section

from uavrl.config.recipes import load_recipe
from uavrl.learning.train import train


def updates(recipe) -> str:
    """The table's updates per timestep: the recipe's ratio off-policy; PPO's epochs over
    each batch instead (its recipe may carry a ratio it never reads)."""
    a = recipe.algorithm
    if a.off_policy:
        return f"{a.updates_per_step:g}"
    return f"PPO: {a.ppo.epochs} epochs of {a.ppo.frames_per_batch:,} / {a.batch_size}"


def sections(result) -> str:
    """The run's updates, the mean milliseconds of one, and where its training minutes went
    (TorchRL ``timeit`` sections summed over the run: the update, collection (with the env's
    steps and resets), policy selection's validations, the rest (buffer, guidance labels,
    setup, logging)): what tells a slower host (every update slower) from a seed that
    does more work."""
    s = result.section_seconds
    update, collect, select = (s.get(k, 0.0) for k in ("update", "collect", "select"))
    rest = result.train_seconds - update - collect - select
    per = f"{1000 * update / result.updates:.1f}" if result.updates else "-"
    return (f"{result.updates:,} | {per} | {update / 60:.1f} / {collect / 60:.1f} / {select / 60:.1f} / "
            f"{rest / 60:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--recipes", nargs="+", default=["recipes/best-sac.yaml", "recipes/best-td3.yaml",
                                                     "recipes/best-ppo.yaml"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--evaluate", action="store_true", help="keep the recipe's final evaluation (not timed)")
    ap.add_argument("--warm-cache", action="store_true", help="keep the compile cache between runs")
    ap.add_argument("overrides", nargs="*")
    # KEY=VALUE overrides may come anywhere, also after --seeds or --recipes (whose nargs would take them)
    argv = sys.argv[1:]
    overrides = [a for a in argv if "=" in a and not a.startswith("-")]
    args = ap.parse_args([a for a in argv if a not in overrides])
    args.overrides = overrides
    rows = []
    maps: list[str] = []
    for path in args.recipes:
        for seed in args.seeds:
            recipe = load_recipe(path, [*args.overrides, f"training.seed={seed}",
                                        *([] if args.evaluate else ["evaluation.scenarios=[]"]),
                                        "tracking.enabled=false", "training.progress=false",
                                        f"training.output_dir=outputs/bench-train-time/{Path(path).stem}-{seed}"])
            compiles = recipe.training.compile
            before = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
            with tempfile.TemporaryDirectory(prefix="uavrl-inductor-") as cache:
                if compiles and not args.warm_cache:  # what a first run on a fresh install compiles
                    os.environ["TORCHINDUCTOR_CACHE_DIR"] = cache
                    torch._dynamo.reset()
                try:
                    t0 = time.perf_counter()
                    result = train(recipe)
                    call = time.perf_counter() - t0
                finally:
                    if before is None:
                        os.environ.pop("TORCHINDUCTOR_CACHE_DIR", None)
                    else:
                        os.environ["TORCHINDUCTOR_CACHE_DIR"] = before
            stages = " + ".join(f"{s.timesteps:,}" for s in recipe.curriculum)
            row = (f"| `{path}` | {seed} | {stages} | {recipe.env.num_envs} | {updates(recipe)} | "
                   f"{'yes' if recipe.training.compile else 'no'} | "
                   f"{result.train_seconds / 60:.1f} | {call / 60:.1f} | {sections(result)}")
            if args.evaluate:
                maps = maps or list(result.evaluation)
                row += "".join(f" {m['success_rate']:.1%} | {m['smoothness']:.2f} | {m['length']:.1f} |"
                               for m in result.evaluation.values())
            rows.append(row)
            print(rows[-1], flush=True)
    head = ("| recipe | seed | timesteps | UAVs per step | updates per timestep | compiled loss | "
            "training (min) | call (min) | updates | ms per update | of the training: update / collect / "
            "select / rest (min) |")
    rule = "|---|---:|---|---:|---:|---|---:|---:|---:|---:|---|"
    for m in maps:
        head += f" {m}: success | M_a | M_l |"
        rule += "---:|---:|---:|"
    evaluated = (f" The final evaluation (not in the minutes) is the recipe's own: "
                 f"{recipe.evaluation.episodes:,} episodes per map, {recipe.evaluation.mode}, start jitter "
                 f"{recipe.evaluation.jitter_radius:g} / ±{recipe.evaluation.jitter_heading_deg:g}°."
                 if args.evaluate else " The final evaluation is off.")
    cold = "" if args.warm_cache else " A run that compiles starts with an empty compile cache."
    text = "\n".join([
        "## Training time of " + ", ".join(f"`{p}`" for p in args.recipes),
        "",
        f"Each recipe's whole curriculum, one run at a time alone on the machine, torch threads "
        f"{torch.get_num_threads()}, CPU; tracking off. Minutes: the run's "
        f"`uavrl.train_seconds` (setup, every stage, policy selection), and the whole call; "
        f"then where the training's minutes went (TorchRL `timeit` sections summed over the run).{evaluated}{cold}",
        "",
        head,
        rule,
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
