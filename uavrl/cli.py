"""The ``uavrl`` command line."""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from uavrl.config.provenance import provenance
from uavrl.config.recipes import RecipeError, load_recipe
from uavrl.evaluation.evaluate import (
    MODES,
    EvaluationRequest,
    evaluate_scenarios,
    evaluation_table,
    run_episodes,
)
from uavrl.evaluation.plots import (
    ROUTE_LEGEND_MAX,
    mark_emergent,
    plot_route_outcomes,
    plot_scenario,
    save_figure,
)
from uavrl.learning.policies import load_policy
from uavrl.learning.train import NonFiniteLoss, train
from uavrl.orchestration.study import (
    load_study,
    redo_cells,
    reevaluate_cells,
    restore_cells,
    run_study,
)
from uavrl.orchestration.tune import load_tune, run_tune
from uavrl.orchestration.workers import (
    DEFAULT_HEARTBEAT,
    StorageUnavailable,
    default_storage,
    open_storage,
    spawn_workers,
)
from uavrl.pilots.planners import shortest_path
from uavrl.pilots.yardsticks import Yardstick, planner_env, yardsticks_for
from uavrl.records.tracking import (
    TrackingUnavailable,
    check_tracking_server,
    default_tracking_uri,
    prepare_tracking_store,
)
from uavrl.records.urls import masked
from uavrl.reporting.export import ExportError, export
from uavrl.reporting.report import build_report, ship_policies
from uavrl.world.scenarios import (
    PAPER_SCENARIOS,
    TEST_SCENARIOS,
    VALIDATION_SCENARIOS,
    ScenarioError,
    resolve_scenario,
)

__all__ = ["main"]


def _plot_scenario(args: argparse.Namespace) -> int:
    try:
        fig = plot_scenario(args.scenario, field=not args.no_field, attraction=args.attraction)
    except ScenarioError as exc:
        print(f"uavrl plot scenario: {exc}", file=sys.stderr)
        return 2
    path = save_figure(fig, args.out)
    print(f"wrote {path}")
    return 0


def _plot_route(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        print(f"uavrl plot route: --episodes: expected an integer >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    try:
        s = resolve_scenario(args.scenario, f"--scenario {args.scenario}")
    except ScenarioError as exc:
        print(f"uavrl plot route: {exc}", file=sys.stderr)
        return 2
    try:
        actor, recipe = load_policy(args.source)
    except FileNotFoundError as exc:
        print(f"uavrl plot route: {exc}", file=sys.stderr)
        return 2
    ep = run_episodes(actor, s, EvaluationRequest(episodes=args.episodes, mode=args.mode,
                      jitter_radius=args.jitter_radius, jitter_heading_deg=args.jitter_heading, env=recipe.env,
                      seed=args.seed), record_routes=args.episodes)
    lengths = [float(np.linalg.norm(np.diff(r, axis=0), axis=1).sum()) for r in ep.routes]
    shortest = {}
    if s.target.position is not None:
        length, path = shortest_path(s.start.position, s.target.position, [o for o in s.obstacles if o.appear_at == 0])
        if path:
            shortest[f"shortest collision-free path ({length:.1f} to the target's centre)"] = path
    title = f"{s.name}: {Path(args.source).name} ({args.mode})"
    if args.episodes > ROUTE_LEGEND_MAX:  # one legend line per outcome, not per route
        fig = plot_scenario(s, routes=shortest, title=title, attraction=recipe.env.attraction)
        plot_route_outcomes(fig.axes[0], recipe.algorithm.name, ep.routes, ep.route_outcomes,
                            [float(t) for t in ep.turn], lengths)
        mark_emergent(fig.axes[0], s, {str(i): r for i, r in enumerate(ep.routes)})
    else:
        names = [f"{recipe.algorithm.name} {i + 1}" if args.episodes > 1 else recipe.algorithm.name
                 for i in range(args.episodes)]
        routes = {f"{name}: {o}, Σ|a| {float(t):.1f}, length {n:.1f}": r
                  for name, r, o, t, n in zip(names, ep.routes, ep.route_outcomes, ep.turn, lengths, strict=True)}
        fig = plot_scenario(s, routes=routes | shortest, title=title, attraction=recipe.env.attraction)
        mark_emergent(fig.axes[0], s, routes)
    path = save_figure(fig, args.out)
    print(f"wrote {path}")
    return 0


def _export(args: argparse.Namespace) -> int:
    missing = [m for m in ("onnx", "onnxruntime", "onnxscript") if importlib.util.find_spec(m) is None]
    if missing and args.out.lower().endswith(".onnx"):
        print(f"uavrl export: ONNX export needs {', '.join(missing)}: pip install -c constraints.txt -e \".[export]\"",
              file=sys.stderr)
        return 2

    try:
        meta = export(args.source, args.out, graph=args.graph, max_obstacles=args.max_obstacles)
    except ExportError as exc:
        print(f"uavrl export: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {meta['graph']} of {meta['algorithm']} ({', '.join(meta['inputs'])} -> "
          f"{', '.join(meta['outputs'])})")
    return 0


def _train(args: argparse.Namespace) -> int:
    if args.resume is None and args.recipe is None:
        print("uavrl train: give a RECIPE file, or --resume RUN", file=sys.stderr)
        return 2
    try:
        recipe = load_recipe(args.recipe, args.overrides) if args.recipe else None
    except RecipeError as exc:
        print(f"uavrl train: {exc}", file=sys.stderr)
        return 2

    try:
        result = train(recipe, resume=args.resume)
    except (FileNotFoundError, TrackingUnavailable) as exc:
        print(f"uavrl train: {exc}", file=sys.stderr)
        return 2
    except NonFiniteLoss:
        return 1
    took = "" if math.isnan(result.train_seconds) else f" in {result.train_seconds / 60:.1f} minutes of training"
    print(f"finished {result.total_frames} timesteps{took}; "
          f"training success (last 50 episodes) {result.final_success_rate:.2f}")
    for name, r in result.evaluation.items():
        print(f"  eval {name}: success {r['success_rate']:.2%}, return {r['return']:.1f}, length {r['length']:.1f}")
    if result.run_id and result.url:
        print(f"MLflow run {result.run_id}: {result.url}")
    elif result.run_id:
        uri = default_tracking_uri(recipe.tracking.tracking_uri if recipe else None)
        print(f"MLflow run {result.run_id}; see it with: mlflow ui --backend-store-uri {masked(uri)}")
    print(f"outputs in {result.output_dir}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    if (args.source is None) == (args.planner is None):
        print("uavrl evaluate: give a SOURCE (model, checkpoint, run folder or MLflow run id) or --planner "
              "apf|apf-geodesic|field-pursuit|shortest-route", file=sys.stderr)
        return 2
    if args.planners and args.planner:
        print("uavrl evaluate: --planners flies the planners beside a SOURCE; --planner evaluates one alone: "
              "expected one of them", file=sys.stderr)
        return 2
    if args.episodes < 1:
        print(f"uavrl evaluate: --episodes: expected an integer >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    scenarios = args.scenario or ["test_unfamiliar", "test_sudden_threat"]
    try:
        for sc in scenarios:
            resolve_scenario(sc, f"--scenario {sc}")
    except ScenarioError as exc:
        print(f"uavrl evaluate: {exc}", file=sys.stderr)
        return 2
    if not args.pursuit_distance > 0:
        print(f"uavrl evaluate: --pursuit-distance: expected a distance > 0, got {args.pursuit_distance:g}", file=sys.stderr)
        return 2

    def fly(yardsticks: list[Yardstick], world=None) -> list[dict]:
        """The planners, deterministic, on the same maps, starts, episodes and seeds as the policy."""
        out = []
        for y in yardsticks:
            for i, sc in enumerate(scenarios):
                s = resolve_scenario(sc)
                out += evaluate_scenarios(y.build(s.size, world), [s], EvaluationRequest(episodes=args.episodes,
                                          mode="deterministic", jitter_radius=args.jitter_radius,
                                          jitter_heading_deg=args.jitter_heading, env=planner_env(world),
                                          device=args.device, seed=args.seed + i), planning_trajectories=0,
                                          record_routes=1, label=y.label, input_class=y.input_class)
        return out

    if args.planner:
        rows = fly([Yardstick(args.planner, args.pursuit_distance)])
    else:
        try:
            actor, recipe = load_policy(args.source)
        except FileNotFoundError as exc:
            print(f"uavrl evaluate: {exc}", file=sys.stderr)
            return 2
        known = provenance(recipe)
        help_ = "; ".join(f"{k}: {v}" for k, v in known["training_help"].items()) or "none"
        print(f"{args.source}: input class {known['input_class']} ({known['flight_inputs']}); "
              f"help in training only: {help_}")
        actor = actor.to(args.device)
        rows = []
        for mode in args.mode or ["deterministic"]:
            if mode not in MODES:
                print(f"uavrl evaluate: --mode: expected one of {', '.join(MODES)}, got {mode!r}", file=sys.stderr)
                return 2
            rows += evaluate_scenarios(actor, scenarios, EvaluationRequest(episodes=args.episodes, mode=mode,
                                       jitter_radius=args.jitter_radius, jitter_heading_deg=args.jitter_heading,
                                       env=recipe.env, device=args.device, seed=args.seed),
                                       planning_trajectories=args.planning_trajectories, record_routes=1,
                                       label=recipe.algorithm.name, compile_planner=not args.eager_planner)
        if args.planners:
            rows += fly(yardsticks_for([recipe.env]), recipe.env.world)
    print(evaluation_table(rows))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(json.dumps(rows, indent=1, default=float))
        tmp.replace(out)
        print(f"wrote {out}")
    return 0


def _workers_command(args: argparse.Namespace, what: str) -> int:
    """``uavrl study`` and ``uavrl tune``: this process as one worker, or ``--workers``
    processes, all on the same work store."""

    load, run = (load_study, run_study) if what == "study" else (load_tune, run_tune)
    if args.workers < 1 or args.heartbeat < 1:
        print(f"uavrl {what}: --workers and --heartbeat: expected integers >= 1", file=sys.stderr)
        return 2
    try:
        spec = load(args.recipe, args.overrides)[0]
        storage = args.storage or default_storage(default_tracking_uri(spec.tracking.tracking_uri),
                                                  Path(spec.output_dir) / spec.name)
        if what == "study" and args.reevaluate:  # nothing to train: finished cells evaluated again
            if args.redo or args.restore:
                print("uavrl study: --reevaluate with --redo or --restore: expected one of them", file=sys.stderr)
                return 2
            done = reevaluate_cells(args.recipe, args.reevaluate, args.overrides)
            print(f"uavrl study: {len(done)} run(s) evaluated again: {', '.join(done)}", file=sys.stderr)
            return 0
        if what == "study" and args.restore:  # nothing to train: the earlier runs come back
            if args.redo:
                print("uavrl study: --restore and --redo: expected one of them, not both", file=sys.stderr)
                return 2
            pairs = restore_cells(args.recipe, args.restore, args.overrides, storage)
            print(f"uavrl study: {', '.join(args.restore)}: {len({r for r, _ in pairs})} earlier child run(s) "
                  f"restored in MLflow, {sum(d is not None for _, d in pairs)} later one(s) deleted (tagged "
                  "uavrl.redone), the redo's cells still queued dropped", file=sys.stderr)
            return 0
        if what == "study" and args.redo:  # once, before any worker starts
            deleted = redo_cells(args.recipe, args.redo, args.overrides, storage)
            print(f"uavrl study: {', '.join(args.redo)} queued again; {len(deleted)} child run(s) deleted in MLflow "
                  "(tagged uavrl.redone)", file=sys.stderr)
        if args.workers > 1:
            uri = default_tracking_uri(spec.tracking.tracking_uri)
            check_tracking_server(uri)  # both stores answer before anything is made
            open_storage(storage, args.heartbeat)  # the tables of both stores made once, before the workers race to
            prepare_tracking_store(uri)
            return spawn_workers([what, args.recipe, *args.overrides, "--storage", storage,
                                  "--heartbeat", str(args.heartbeat)], args.workers)
        parent = run(args.recipe, args.overrides, storage=storage, heartbeat=args.heartbeat)
    except (RecipeError, TrackingUnavailable, StorageUnavailable) as exc:
        print(f"uavrl {what}: {exc}", file=sys.stderr)
        return 2
    if what == "study":
        print(f"study finished: MLflow parent run {parent}; build its report with: uavrl report {parent}")
    else:
        print(f"tune finished: MLflow parent run {parent}; the trials: optuna-dashboard {masked(storage)}")
    return 0


def _study(args: argparse.Namespace) -> int:
    return _workers_command(args, "study")


def _tune(args: argparse.Namespace) -> int:
    return _workers_command(args, "tune")


def _report(args: argparse.Namespace) -> int:
    try:
        paths = build_report(args.study, args.out, experiment=args.experiment)
        if args.ship:
            paths.update({f"ship/{k}": v for k, v in ship_policies(args.study, args.ship, experiment=args.experiment).items()})
    except LookupError as exc:
        print(f"uavrl report: {exc}", file=sys.stderr)
        return 2
    for p in paths.values():
        print(f"wrote {p}")
    return 0


def _scenarios(args: argparse.Namespace) -> int:
    for name, s in PAPER_SCENARIOS.items():
        target = "random" if s.target.random else f"{list(s.target.position)}"
        emergent = sum(o.appear_at > 0 for o in s.obstacles)
        print(f"{name:20s} obstacles={len(s.obstacles)} (emergent {emergent})  target={target}"
              + ("  (a test map: for the final table only)" if name in TEST_SCENARIOS else ""))
    for name, s in VALIDATION_SCENARIOS.items():
        r = s.random_obstacles
        print(f"{name:20s} random circles={r.count} per episode (emergent share {r.emergent:g})  "
              f"target={list(s.target.position)}  (validation family: where choices are made)")
    return 0


def _worker_options(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--storage", metavar="URL",
                   help=f"the work store the {what}'s workers share (SQLAlchemy URL, e.g. postgresql://user@host/db); "
                        "default: optuna.db beside an SQLite mlflow.db, else in the output folder")
    p.add_argument("--workers", type=int, default=1, help="worker processes on this machine (default 1)")
    p.add_argument("--heartbeat", type=int, default=DEFAULT_HEARTBEAT, metavar="SECONDS",
                   help=f"seconds between a worker's heartbeats; a dead worker's work is taken over after 4 missed "
                        f"(default {DEFAULT_HEARTBEAT})")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uavrl", description="Real-time UAV route planning with TorchRL.")
    sub = parser.add_subparsers(dest="command", required=True)

    plot = sub.add_parser("plot", help="draw pictures")
    plot_sub = plot.add_subparsers(dest="what", required=True)
    ps = plot_sub.add_parser("scenario", help="a map with its potential field")
    ps.add_argument("scenario", help="a paper scenario name or a scenario YAML file")
    ps.add_argument("--out", required=True, help="output image (PNG, SVG, PDF)")
    ps.add_argument("--no-field", action="store_true", help="leave out the potential-field heat map")
    ps.add_argument("--attraction", choices=["paper", "geodesic"], default="paper",
                    help="the field's attraction, as env.attraction: the straight line (the paper's) or round the circles")
    ps.set_defaults(func=_plot_scenario)
    pr = plot_sub.add_parser("route", help="a policy's routes on a map",
                             description="Fly a policy on a map (batched, as uavrl evaluate does) and draw its routes "
                                         "over the potential field, with the shortest collision-free path.")
    pr.add_argument("source", help="model.pt, checkpoint.pt, a run folder, an MLflow run id, or policies/*.pt")
    pr.add_argument("--scenario", default="test_sudden_threat", help="a paper scenario or a scenario YAML file "
                                                                     "(default test_sudden_threat)")
    pr.add_argument("--out", required=True, help="output image (PNG, SVG, PDF)")
    pr.add_argument("--episodes", type=int, default=1, help="routes to draw (default 1: the fixed start)")
    pr.add_argument("--mode", default="deterministic", choices=["deterministic", "stochastic"])
    pr.add_argument("--jitter-radius", type=float, default=0.0, help="start offset radius")
    pr.add_argument("--jitter-heading", type=float, default=0.0, help="start heading spread, ± degrees")
    pr.add_argument("--seed", type=int, default=0)
    pr.set_defaults(func=_plot_route)

    tr = sub.add_parser("train", help="train from a recipe", description="Train from a YAML recipe; KEY=VALUE overrides any recipe key.")
    tr.add_argument("recipe", nargs="?", help="recipe YAML file")
    tr.add_argument("overrides", nargs="*", help="recipe overrides, e.g. algorithm.lr=1e-3 training.seed=3")
    tr.add_argument("--resume", metavar="RUN", help="continue an MLflow run id (or a checkpoint path) from its last checkpoint")
    tr.set_defaults(func=_train)

    ex = sub.add_parser("export", help="the policy, or the whole on-board planning step, as ONNX or torch.export")
    ex.add_argument("source", help="model.pt, checkpoint.pt, a run folder, an MLflow run id, or policies/*.pt")
    ex.add_argument("--out", required=True, help="FILE.onnx (ONNX, the [export] extra) or FILE.pt2 (torch.export)")
    ex.add_argument("--graph", choices=["policy", "planner"], default="policy",
                    help="policy: observation -> action; planner: the world -> action and next pose, with the "
                         "map's geodesic field as an input for a geodesic-field policy (default: policy)")
    ex.add_argument("--max-obstacles", type=int, default=None,
                    help="planner: obstacle slots K (default: the paper's largest scenario, 5)")
    ex.set_defaults(func=_export)

    ev = sub.add_parser("evaluate", help="the paper's metrics over batched test episodes")
    ev.add_argument("source", nargs="?", help="model.pt, checkpoint.pt, a run folder, or an MLflow run id")
    ev.add_argument("--planner", choices=["apf", "apf-geodesic", "field-pursuit", "shortest-route"],
                    help="evaluate a yardstick instead: the APF planner (greedy descent of the paper's field, or of "
                         "the field of env.attraction: geodesic), pure pursuit of the point 24 down the geodesic field "
                         "(field-pursuit: what env.route_preview shows a policy), or the shortest route round the "
                         "circles (4 clear) pursued under the turn limit (it reads the whole map: a privileged expert)")
    ev.add_argument("--planners", action="store_true",
                    help="also fly the planners beside the policy, deterministic, on the same maps, starts, episodes "
                         "and seeds: the APF planner, field pursuit at the policy's route-preview distance (24 without "
                         "one) and the shortest-route pilot, each row with its input class")
    ev.add_argument("--pursuit-distance", type=float, default=24.0,
                    help="--planner field-pursuit: how far down the field the point pursued lies (default 24)")
    ev.add_argument("--scenario", action="append", help="test scenario (repeatable; default: both test maps)")
    ev.add_argument("--episodes", type=int, default=10_000, help="episodes per scenario and mode (the paper: 10,000)")
    ev.add_argument("--mode", action="append", help="deterministic (default) and/or stochastic; repeatable")
    ev.add_argument("--jitter-radius", type=float, default=0.0, help="start offset radius")
    ev.add_argument("--jitter-heading", type=float, default=0.0, help="start heading spread, ± degrees")
    ev.add_argument("--planning-trajectories", type=int, default=5, help="batch-1 trajectories timed for M_t")
    ev.add_argument("--eager-planner", action="store_true",
                    help="time M_t on the eager batch-1 step (default: fused by torch.compile first, compiled once in seconds)")
    ev.add_argument("--device", default="cpu")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--out", help="write the rows as JSON")
    ev.set_defaults(func=_evaluate)

    st = sub.add_parser("study", help="train and evaluate every (algorithm, seed) of a study recipe")
    st.add_argument("recipe", help="study recipe YAML (e.g. recipes/study-paper.yaml)")
    st.add_argument("overrides", nargs="*", help="KEY=VALUE overrides applied to every training recipe")
    _worker_options(st, "study")
    st.add_argument("--redo", action="append", default=[], metavar="LABEL",
                    help="train and evaluate this algorithm's cells again, every seed (after a fix to its recipe): "
                         "its child runs are deleted in MLflow first; repeatable")
    st.add_argument("--restore", action="append", default=[], metavar="LABEL",
                    help="undo the last --redo of this algorithm (its recipe change lost): the child runs it "
                         "deleted come back and the ones trained since are deleted; trains nothing; repeatable")
    st.add_argument("--reevaluate", action="append", default=[], metavar="LABEL",
                    help="evaluate this algorithm's finished cells again on today's code (after a change to the "
                         "evaluation), or `yardsticks` to fly the planners again; trains nothing; repeatable")
    st.set_defaults(func=_study)

    tu = sub.add_parser("tune", help="search recipe keys with Optuna (a tune file names the base recipe and the space)")
    tu.add_argument("recipe", help="tune YAML file (its format: docs/scale.md)")
    tu.add_argument("overrides", nargs="*", help="KEY=VALUE overrides applied to every trial's recipe")
    _worker_options(tu, "tune")
    tu.set_defaults(func=_tune)

    rp = sub.add_parser("report", help="tables and figures of a study, from MLflow alone")
    rp.add_argument("study", help="the study's parent run id, or its name")
    rp.add_argument("--out", default="report", help="output folder")
    rp.add_argument("--experiment", default="uavrl-studies", help="MLflow experiment to look for a study name in")
    rp.add_argument("--ship", metavar="DIR", help="also copy each algorithm's median-seed model.pt to DIR/<label>.pt, "
                    "with DIR/README.md (e.g. policies)")
    rp.set_defaults(func=_report)

    sc = sub.add_parser("scenarios", help="list the paper's scenarios")
    sc.set_defaults(func=_scenarios)
    return parser


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line, options and KEY=VALUE overrides in any order.

    argparse's intermixed parsing does not take subparsers, so the subcommand (and
    ``plot``'s own) is picked first and its parser alone parses the rest intermixed;
    ``argparse`` has no public way to walk its subparsers, hence ``_actions``.
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    leaf, rest, chosen = parser, argv, {}
    while True:
        subs = [a for a in leaf._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or not rest or rest[0] not in subs[0].choices:
            break
        chosen[subs[0].dest] = rest[0]
        leaf, rest = subs[0].choices[rest[0]], rest[1:]
    if leaf is parser or any(isinstance(a, argparse._SubParsersAction) for a in leaf._actions):
        return parser.parse_args(argv)  # no (or an unknown) subcommand: argparse's own message
    return leaf.parse_intermixed_args(rest, argparse.Namespace(**chosen))


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
