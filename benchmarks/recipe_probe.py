"""One seed of a recipe with overrides, trained and probed: a quick look before a study.

Trains RECIPE with the overrides (no tracking), then evaluates the final policy on
both test maps, deterministic and stochastic, with start jitter 5 / ±10°
(``--episodes`` each), and on 20 random test-I-like maps (20 episodes each,
deterministic). One JSON line per run goes to ``--out`` (appended), so a table of
probes is every probe that was run. One seed is a probe, not a result: studies
(``uavrl study``) give results.

    python benchmarks/recipe_probe.py TAG RECIPE [overrides ...] [--episodes 1000] [--out probes.jsonl]

``--model RUN`` evaluates a run trained before (its folder or model.pt) instead of
training one: a probe whose evaluation failed need not train again.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from uavrl.evaluate import evaluate_policy, load_policy
from uavrl.recipes import load_recipe
from uavrl.scenarios import generate_scenario
from uavrl.train import train

RANDOM_MAP_SEEDS = range(900_000, 900_020)  # no recipe trains on these


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("tag")
    ap.add_argument("recipe")
    ap.add_argument("overrides", nargs="*")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--out", default="outputs/probes/probes.jsonl")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--model", help="evaluate this trained run (its folder or model.pt) instead of training one")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out_dir = Path(args.out).parent / args.tag
    recipe = load_recipe(args.recipe, [*args.overrides, "tracking.enabled=false", "training.progress=false",
                                       f"training.output_dir={out_dir}", "evaluation.episodes=10"])
    t0 = time.perf_counter()
    row = {"tag": args.tag, "recipe": args.recipe, "overrides": args.overrides}
    if args.model:
        actor, trained = load_policy(args.model)
    else:
        result = train(recipe)
        row["min"] = round((time.perf_counter() - t0) / 60, 1)
        actor, trained = load_policy(result.output_dir)
    for sc in ("test_unfamiliar", "test_sudden_threat"):
        for mode in ("deterministic", "stochastic"):
            m = evaluate_policy(actor, sc, args.episodes, mode, 5, 10, trained.env, seed=1)
            row[f"{sc[5:8]}/{mode[:3]}"] = f"{m['success_rate'] * 100:.1f}% a{m['smoothness']:.1f} l{m['length']:.1f}"
    ok = [evaluate_policy(actor, generate_scenario(s), 20, "deterministic", 5, 10, trained.env, seed=2)["success_rate"]
          for s in RANDOM_MAP_SEEDS]
    row["rand20"] = f"{100 * sum(ok) / len(ok):.1f}%"
    print(json.dumps(row), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as f:
        f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
