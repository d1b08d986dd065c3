"""recipes/quick.yaml over several seeds: wall-clock time through the curriculum, final
training success, and the final policy on the test maps with start jitter.

    python benchmarks/quick_recipe.py [--seeds 0 1 2] [overrides ...]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from uavrl.config.recipes import load_recipe
from uavrl.learning.train import train

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--recipe", default=str(ROOT / "recipes" / "quick.yaml"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    rows = []
    for seed in args.seeds:
        recipe = load_recipe(
            args.recipe,
            [*args.overrides, f"training.seed={seed}", "tracking.enabled=false", "training.progress=false",
             "training.output_dir=outputs/bench-quick"],
        )
        t0 = time.perf_counter()
        result = train(recipe)
        minutes = (time.perf_counter() - t0) / 60
        ev = result.evaluation
        row = {"seed": seed, "minutes": minutes, "train_success": result.final_success_rate}
        for name, r in ev.items():
            row[name] = r
        rows.append(row)
        print(seed, f"{minutes:.1f} min", f"train success {result.final_success_rate:.2f}",
              {k: round(v["success_rate"], 3) for k, v in ev.items()}, flush=True)
    ev0 = recipe.evaluation
    names = [n for n in rows[0] if n not in ("seed", "minutes", "train_success")]
    head = "| seed | minutes | training success (last 50) | " + " | ".join(
        f"{n}: success / return / Σ\\|a\\| / length" for n in names) + " |"
    lines = [
        "## recipes/quick.yaml over seeds",
        "",
        f"`{Path(args.recipe).name}` ({recipe.algorithm.name}, networks {recipe.network.actor}, "
        f"{' + '.join(f'{s.timesteps:,} {s.label}' for s in recipe.curriculum)} timesteps, "
        f"{recipe.env.num_envs} UAVs in parallel, torch threads {torch.get_num_threads()}). Evaluation: "
        f"{ev0.episodes} episodes per map, {ev0.mode} policy, start jitter radius {ev0.jitter_radius:g}, "
        f"heading ±{ev0.jitter_heading_deg:g}°.",
        "",
        head,
        "|" + "---:|" * (3 + len(names)),
    ]
    for r in rows:
        cells = [f"{r[n]['success_rate']:.0%} / {r[n]['return']:.1f} / {r[n]['smoothness']:.1f} / {r[n]['length']:.1f}"
                 if r[n]["success_rate"] > 0 else f"{r[n]['success_rate']:.0%}" for n in names]
        lines.append(f"| {r['seed']} | {r['minutes']:.1f} | {r['train_success']:.0%} | " + " | ".join(cells) + " |")
    for n in names:
        s = [r[n]["success_rate"] for r in rows]
        lines.append("")
        lines.append(f"{n}: success mean {statistics.mean(s):.0%}, min {min(s):.0%} over {len(s)} seeds.")
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        from _report import write_section

        write_section("quick_recipe", text)


if __name__ == "__main__":
    main()
