"""The ``uavrl`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

__all__ = ["main"]


def _plot_scenario(args: argparse.Namespace) -> int:
    from uavrl.plots import plot_scenario, save_figure
    from uavrl.scenarios import ScenarioError

    try:
        fig = plot_scenario(args.scenario, field=not args.no_field)
    except ScenarioError as exc:
        print(f"uavrl plot scenario: {exc}", file=sys.stderr)
        return 2
    path = save_figure(fig, args.out)
    print(f"wrote {path}")
    return 0


def _train(args: argparse.Namespace) -> int:
    from uavrl.recipes import RecipeError, load_recipe

    if args.resume is None and args.recipe is None:
        print("uavrl train: give a RECIPE file, or --resume RUN", file=sys.stderr)
        return 2
    try:
        recipe = load_recipe(args.recipe, args.overrides) if args.recipe else None
    except RecipeError as exc:
        print(f"uavrl train: {exc}", file=sys.stderr)
        return 2
    from uavrl.train import NonFiniteLoss, train

    try:
        result = train(recipe, resume=args.resume)
    except FileNotFoundError as exc:
        print(f"uavrl train: {exc}", file=sys.stderr)
        return 2
    except NonFiniteLoss:
        return 1
    print(f"finished {result.total_frames} timesteps; training success (last 50 episodes) {result.final_success_rate:.2f}")
    for name, r in result.evaluation.items():
        print(f"  eval {name}: success {r['success_rate']:.2%}, return {r['return']:.1f}, length {r['length']:.1f}")
    if result.run_id:
        from uavrl.tracking import default_tracking_uri

        print(f"MLflow run {result.run_id}; see it with: mlflow ui --backend-store-uri {default_tracking_uri(recipe.tracking.tracking_uri if recipe else None)}")
    print(f"outputs in {result.output_dir}")
    return 0


def _scenarios(args: argparse.Namespace) -> int:
    from uavrl.scenarios import PAPER_SCENARIOS

    for name, s in PAPER_SCENARIOS.items():
        target = "random" if s.target.random else f"{list(s.target.position)}"
        emergent = sum(o.appear_at > 0 for o in s.obstacles)
        print(f"{name:20s} obstacles={len(s.obstacles)} (emergent {emergent})  target={target}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uavrl", description="Real-time UAV route planning with TorchRL.")
    sub = parser.add_subparsers(dest="command", required=True)

    plot = sub.add_parser("plot", help="draw pictures")
    plot_sub = plot.add_subparsers(dest="what", required=True)
    ps = plot_sub.add_parser("scenario", help="a map with its potential field")
    ps.add_argument("scenario", help="a paper scenario name or a scenario YAML file")
    ps.add_argument("--out", required=True, help="output image (PNG, SVG, PDF)")
    ps.add_argument("--no-field", action="store_true", help="leave out the potential-field heat map")
    ps.set_defaults(func=_plot_scenario)

    tr = sub.add_parser("train", help="train from a recipe", description="Train from a YAML recipe; KEY=VALUE overrides any recipe key.")
    tr.add_argument("recipe", nargs="?", help="recipe YAML file")
    tr.add_argument("overrides", nargs="*", help="recipe overrides, e.g. algorithm.lr=1e-3 training.seed=3")
    tr.add_argument("--resume", metavar="RUN", help="continue an MLflow run id (or a checkpoint path) from its last checkpoint")
    tr.set_defaults(func=_train)

    sc = sub.add_parser("scenarios", help="list the paper's scenarios")
    sc.set_defaults(func=_scenarios)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
