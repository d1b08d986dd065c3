"""Policy selection's validations: fields solved at every validation against the run's memo.

With ``env.attraction: geodesic`` (the best recipes) a validation flies its maps on the
geodesic field of each, and solving the fields was nine tenths of a validation's time.
Every validation of a run flies the same maps (one seed), so :class:`PolicySelection`
solves them at its first validation and looks them up after. This flies a shipped
policy through the validations of its own recipe (``training.select``: its episodes and
modes) both ways, alternating, and checks that both give the same numbers:

- fresh fields: :func:`uavrl.learning.selection.validate` with no memo, so each validation solves
  its maps (once each: its compacted envs share them);
- the run's memo: :meth:`PolicySelection.consider`, as training calls it.

Before the memo, each validation also solved its live maps again at every compaction
of its shrinking batch, so the old cost was above the "fresh" column.

    python benchmarks/selection_speed.py [--policies policies/sac.pt policies/td3.pt] [--rounds 3]
"""

from __future__ import annotations

import argparse
import math
import time

import torch
from _report import write_section

from uavrl.learning.policies import load_policy
from uavrl.learning.selection import VALIDATION_SEED, PolicySelection, validate


def time_policy(path: str, rounds: int) -> dict[str, float | int | str | bool]:
    actor, recipe = load_policy(path)
    s, env = recipe.training.select, recipe.env
    if env.attraction != "geodesic":
        raise SystemExit(f"{path}: env.attraction is {env.attraction!r}; the memo serves the geodesic field only")
    sel = PolicySelection(s, env, "cpu")
    fresh, memo, same = [], [], True
    for k in range(rounds):
        t0 = time.perf_counter()
        got = [validate(actor, s, env, "cpu", mode, VALIDATION_SEED) for mode in s.modes]
        fresh.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        metrics = sel.consider(actor, k + 1)
        memo.append(time.perf_counter() - t0)
        want = [(metrics[f"select/{m}/success_rate"], metrics.get(f"select/{m}/smoothness", math.nan),
                 metrics.get(f"select/{m}/length", math.nan)) for m in s.modes]
        same &= all(a == b or (math.isnan(a) and math.isnan(b)) for g, w in zip(got, want, strict=True)
                    for a, b in zip(g, w, strict=True))
    last_stage = recipe.curriculum[-1].timesteps
    per_run = last_stage // s.every + (last_stage % s.every != 0)  # and the stage's last actor, at its end
    return {"policy": path, "recipe": recipe.name, "episodes": s.episodes, "modes": "+".join(s.modes),
            "fresh": sum(fresh) / len(fresh), "first": memo[0], "after": sum(memo[1:]) / max(len(memo) - 1, 1),
            "validations": per_run, "solved": sel.geodesic.solved, "same": same}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--policies", nargs="+", default=["policies/sac.pt", "policies/td3.pt"])
    ap.add_argument("--rounds", type=int, default=3, help="validations timed each way (at least 2)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    if args.rounds < 2:
        raise SystemExit("--rounds: at least 2 (the memo's first validation solves the maps)")
    rows = [time_policy(p, args.rounds) for p in args.policies]
    lines = [
        "## Policy selection: validations with the run's field memo",
        "",
        f"Each shipped policy flown through its recipe's validations (`training.select`), {args.rounds} each way, "
        f"alternating, CPU, torch threads {torch.get_num_threads()}. Seconds per validation (every mode of it); "
        "per run: the validations of the recipe's last stage (every `select.every` timesteps and at its end).",
        "",
        "| policy | validation | fresh fields each time | memo: first | memo: after | ratio | "
        "per run: fresh / memo | same numbers |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        n = r["validations"]
        run_fresh, run_memo = n * r["fresh"], r["first"] + (n - 1) * r["after"]
        lines.append(
            f"| `{r['policy']}` ({r['recipe']}) | {r['episodes']} maps, {r['modes']}, {r['solved']} fields | "
            f"{r['fresh']:.1f} s | {r['first']:.1f} s | {r['after']:.1f} s | {r['fresh'] / r['after']:.1f}x | "
            f"{n} validations: {run_fresh / 60:.1f} / {run_memo / 60:.1f} min | {'yes' if r['same'] else 'NO'} |")
    text = "\n".join(lines)
    print(text)
    if not all(r["same"] for r in rows):
        raise SystemExit("the memo changed a validation's numbers")
    if not args.no_write:
        write_section("selection_speed", text)


if __name__ == "__main__":
    main()
