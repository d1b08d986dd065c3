"""How random maps keep their rules: broken placement rules, head-on placement rate,
and how often the first two circles form a narrow passage (``random_obstacles.pair``).

The map of docs/environment.md ("Random obstacles"): 300 x 300, the paper's circles
(80, 80) and (220, 220) r 30, start (10, 10), ``random_obstacles: {count: 3, radius:
[20, 35], clearance: 10, head_on: 1.0}``, a fixed target (280, 280) or a random one;
``--rows`` rows x ``--resets`` resets per seed. The rule checker is the one of
``tests/test_scenarios.py``. Then the training maps ``recipes/maps/random-four.yaml``
and ``random-four-pairs.yaml`` (``pair: 0.5``): broken rules, and the rows whose first
two circles lie 10-16 apart (boundary to boundary).

    python benchmarks/random_maps.py [--rows 512] [--resets 4] [--seeds 0 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_scenarios import broken_rules, head_on_rows, pair_rows, paper_like, resets  # noqa: E402

from uavrl.world.scenarios import Target, load_scenario  # noqa: E402

MAPS = Path(__file__).resolve().parent.parent / "recipes" / "maps"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rows", type=int, default=512)
    ap.add_argument("--resets", type=int, default=4)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--no-write", action="store_true", help="print only; do not write docs/benchmarks.md")
    args = ap.parse_args()
    rows = []
    for label, target in (("fixed (280, 280)", Target(position=(280.0, 280.0))), ("random", Target())):
        sc = paper_like(1.0, target).validate()
        for seed in args.seeds:
            tds = resets(sc, n=args.rows, times=args.resets, seed=seed)
            broken = sum(sum(broken_rules(td, sc).values()) for td in tds)
            on_line = sum(int(head_on_rows(td, sc).sum()) for td in tds)
            total = args.rows * args.resets
            rows.append(f"| {label} | {seed} | {total:,} | {broken} | {on_line:,} ({on_line / total:.0%}) |")
    text = "\n".join([
        "## Random maps: placement rules",
        "",
        "The paper-like map of docs/environment.md with `head_on: 1.0`: every placed circle checked against "
        "every rule (radius range, walls, start beyond its jitter, target disc, fixed obstacles, each other).",
        "",
        "| target | seed | rows x resets | broken rules | head-on circle placed on the line |",
        "|---|---:|---:|---:|---:|",
        *rows,
    ])
    pairs = []
    for name in ("random-four.yaml", "random-four-pairs.yaml"):
        sc = load_scenario(MAPS / name)
        for seed in args.seeds:
            tds = resets(sc, n=args.rows, times=args.resets, seed=seed)
            broken = sum(sum(broken_rules(td, sc).values()) for td in tds)
            narrow = sum(int(pair_rows(td, sc).sum()) for td in tds)  # both maps' pair_gap: [10, 16]
            total = args.rows * args.resets
            pairs.append(f"| `maps/{name}` | {seed} | {total:,} | {broken} | {narrow:,} ({narrow / total:.0%}) |")
    text += "\n".join([
        "",
        "",
        "The training maps: every rule checked as above, and the rows whose first two circles are 10-16 apart "
        "(boundary to boundary), the narrow passage `random_obstacles.pair` asks for.",
        "",
        "| map | seed | rows x resets | broken rules | first two circles 10-16 apart |",
        "|---|---:|---:|---:|---:|",
        *pairs,
    ])
    from _report import publish

    publish("random-maps", text, write=not args.no_write)


if __name__ == "__main__":
    main()
