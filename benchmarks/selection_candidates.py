"""Every candidate of a policy selection, flown on the test maps: which rule picks well?

Trains RECIPE (with ``training.select`` on) once, keeps every actor that the selection
validated (not only the ones its rule could still choose), then flies each on both
test maps, deterministic and stochastic, from starts jittered by 5 / ±10°
(``--episodes`` each). Prints one row per candidate (its validation numbers beside its
test numbers) and the candidate each selection rule (tolerance × prefer) chooses, and
appends one JSON line to ``--out``. The rules see only the validation numbers; the test
maps are here to judge them, never to choose. One seed is a probe, not a result.

    python benchmarks/selection_candidates.py TAG RECIPE [overrides ...] [--episodes 1000]
    python benchmarks/selection_candidates.py --table [FILE]   # the JSON lines as markdown tables
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from uavrl import selection as selection_module
from uavrl.evaluate import evaluate_policy, load_policy
from uavrl.recipes import load_recipe
from uavrl.selection import Candidate, choose
from uavrl.train import train

RULES = [(0.0, "smoothness"), (0.01, "smoothness"), (0.02, "smoothness"), (0.01, "length"), (0.02, "length")]


def _cell(v: list[float]) -> str:
    success, turn, length = v
    return f"{100 * success:.1f}%" + ("" if turn != turn else f", {turn:.1f}, {length:.0f}")


def tables(path: str) -> None:
    """Every probe of ``path``, one markdown table each."""
    for line in Path(path).read_text().splitlines():
        probe = json.loads(line)
        print(f"`{probe['tag']}`: `{probe['recipe']}` {' '.join(probe['overrides'])} ({probe['min']} min)\n")
        print("| timestep | chosen by | validation: score, M_a, M_l | test I det. | test I stoch. "
              "| test II det. | test II stoch. |")
        print("|---:|---|---|---|---|---|---|")
        for row in probe["candidates"]:
            by = ", ".join(k for k, v in probe["picks"].items() if v == row["timestep"])
            val = (f"{100 * row['val_score']:.1f}%, {row.get('deterministic/smoothness', float('nan')):.1f}, "
                   f"{row.get('deterministic/length', float('nan')):.0f}")
            cells = " | ".join(_cell(row[k]) for k in ("unf/det", "unf/sto", "sud/det", "sud/sto"))
            print(f"| {row['timestep']} | {by} | {val} | {cells} |")
        print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    if "--table" in sys.argv:  # its own form: no TAG or RECIPE
        i = sys.argv.index("--table")
        tables(sys.argv[i + 1] if len(sys.argv) > i + 1 else "outputs/probes/selection_candidates.jsonl")
        return
    ap.add_argument("tag")
    ap.add_argument("recipe")
    ap.add_argument("overrides", nargs="*")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--out", default="outputs/probes/selection_candidates.jsonl")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out_dir = Path(args.out).parent / args.tag
    recipe = load_recipe(args.recipe, [*args.overrides, "tracking.enabled=false", "training.progress=false",
                                       f"training.output_dir={out_dir}", "evaluation.episodes=10"])
    if not recipe.training.select.enabled:
        raise SystemExit(f"{args.recipe}: training.select.every is 0; this probe needs policy selection on")

    seen: list[tuple[Candidate, dict[str, float]]] = []
    consider = selection_module.PolicySelection.consider

    def recording(self, actor, frames):  # the selection as it is, and a copy of every candidate
        metrics = consider(self, actor, frames)
        first = self.select.modes[0]
        seen.append((Candidate(frames, metrics["select/score"], metrics.get(f"select/{first}/smoothness", float("nan")),
                               metrics.get(f"select/{first}/length", float("nan")),
                               {k: v.detach().clone() for k, v in actor.state_dict().items()}), metrics))
        return metrics

    selection_module.PolicySelection.consider = recording
    t0 = time.perf_counter()
    result = train(recipe)
    minutes = round((time.perf_counter() - t0) / 60, 1)
    actor, trained = load_policy(result.output_dir)

    rows = []
    for cand, val in seen:
        actor.load_state_dict(cand.actor)
        row = {"timestep": cand.frames, "val_score": round(cand.success, 3),
               **{k.removeprefix("select/"): round(v, 3) for k, v in val.items()
                  if k.startswith("select/") and k.count("/") == 2}}
        for sc in ("test_unfamiliar", "test_sudden_threat"):
            for mode in ("deterministic", "stochastic"):
                m = evaluate_policy(actor, sc, args.episodes, mode, 5, 10, trained.env, seed=1)
                row[f"{sc[5:8]}/{mode[:3]}"] = (round(m["success_rate"], 4), round(m["smoothness"], 1),
                                                round(m["length"], 1))
        rows.append(row)
        print(json.dumps(row), flush=True)
    candidates = [c for c, _ in seen]
    picks = {f"tol{tol}/{prefer}": choose(candidates, tol, prefer).frames for tol, prefer in RULES}
    print(json.dumps({"picks": picks}), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as f:
        f.write(json.dumps({"tag": args.tag, "recipe": args.recipe, "overrides": args.overrides, "min": minutes,
                            "candidates": rows, "picks": picks}) + "\n")


if __name__ == "__main__":
    main()
