"""Where a policy turns: one deterministic route, step by step, printing each step
whose turn is large or that passes near a circle (the action, the gap to the nearest
active circle's boundary and the reward). Behind docs/results.md's "Where the turning
happens". At the end: the route's Σ|a| (M_a), its net turn Σa, and Σ|a| of the actions
averaged over 5, 11 and 21 steps: what is left after the averaging is the route's
shape (its swings), what goes is step-to-step noise.

With ``--beside-pilot K`` it flies the shortest-route pilot from the same start too and
prints both routes K steps at a time (net turn, Σ|a|, position) instead of the large turns.
With ``--labels K`` it prints, K steps at a time along the policy's own route, what its
recipe's guidance pilot (``algorithm.guidance``: margin, aim, replanning, line of
sight, ``veer_left``) labels those states with, as in training: the policy's and the
labels' net turn and Σ|a|, Σ|a - label| and how far the UAV is from the pilot's route
before each label (it plans again past ``replan_distance``); ``--guidance KEY=VALUE``
changes one setting of that pilot, to see the labels another setting would train with.
Both print the routes instead of the large turns of ``--min-action``. With ``--handover
T0,...`` the pilot flies the first T0 steps and the policy the rest, for each T0: Σ|a|
from T0 on, beside what the policy turns from T0 on its own route and what the pilot
turns from there; where the first is above the pilot's, the policy leaves the pilot's
route for its own (docs/results.md, "The policy's own route").

    python benchmarks/route_actions.py MODEL [--scenario test_unfamiliar] [--min-action 0.3] [--beside-pilot 10]
        [--labels 20 [--guidance replan_distance=1]] [--handover 150,200,210]
"""

from __future__ import annotations

import argparse
import dataclasses

import torch
import yaml
from torchrl.envs.utils import step_mdp

from uavrl.evaluate import _env_kwargs, evaluation_policy, load_policy
from uavrl.experts import ShortestRoutePilot
from uavrl.guidance import PilotLabels
from uavrl.stack import make_env


def fly(policy, scenario: str, recipe, min_action: float | None = None,
        labeller: ShortestRoutePilot | None = None,
        seen: list[tuple[float, float]] | None = None,
        first: tuple[ShortestRoutePilot, int] | None = None) -> tuple[list[float], list[tuple[float, float]]]:
    """One route from the fixed start: each step's action and position, printing the
    steps whose turn is at least ``min_action`` (none: nothing printed). With
    ``labeller`` (a pilot: it keeps its route between steps, as in training), each
    state is labelled first; ``(label, distance to its route)`` go to ``seen``. With
    ``first = (pilot, t0)`` the pilot flies the first ``t0`` steps and ``policy`` the rest."""
    env = make_env(scenario, batch_size=1, seed=0, **_env_kwargs(recipe.env))
    td, actions, positions = env.reset(), [], []
    with torch.no_grad():
        for t in range(recipe.env.world.max_steps + 1):
            if labeller is not None:
                # The distance to the route as it was before this step's label: the
                # labeller replans once the UAV is replan_distance off (0 at the start).
                off = 0.0 if labeller._routes is None else float(labeller._near(td["position"])[0].amin())
                label = float(labeller(td.clone())["action"][0, 0])
                seen.append((label, off))
            td = (first[0] if first is not None and t < first[1] else policy)(td)
            a = float(td["action"][0, 0])
            gap = (td["position"][0] - td["obstacle_center"][0]).norm(dim=-1) - td["obstacle_radius"][0]
            gap = float(gap[td["obstacle_active"][0]].min())
            positions.append((float(td["position"][0, 0]), float(td["position"][0, 1])))
            td = env.step(td)
            actions.append(a)
            if min_action is not None and abs(a) >= min_action:
                print(f"step {t:4d}  a {a:+.2f}  gap {gap:5.1f}  reward {float(td['next', 'reward'][0, 0]):+.3f}")
            if bool(td["next", "done"].any()):
                break
            td = step_mdp(td)
    return actions, positions


def _pilot(recipe) -> ShortestRoutePilot:
    """The shortest-route pilot the policy is flown beside: 4 clear, aim 12, replanning 3 off its route."""
    return ShortestRoutePilot(margin=4.0, lookahead=12.0, replan_distance=3.0, line_of_sight=True,
                              turn_limit_deg=recipe.env.world.turn_limit_deg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("model")
    ap.add_argument("--scenario", default="test_unfamiliar")
    ap.add_argument("--min-action", type=float, default=0.3)
    ap.add_argument("--beside-pilot", type=int, default=0, metavar="K",
                    help="also fly the shortest-route pilot (4 clear, aim 12, replanning 3 off its route, line of sight) and print "
                         "both routes every K steps: net turn and sum |a| over the K steps, position")
    ap.add_argument("--labels", type=int, default=0, metavar="K",
                    help="label the policy's route with its recipe's guidance pilot and print K steps at a time: "
                         "net turn and sum |a| of the policy and of the labels, sum |a - label|, the largest distance to the pilot's route")
    ap.add_argument("--guidance", action="append", default=[], metavar="KEY=VALUE",
                    help="with --labels: change one setting of the recipe's guidance pilot (e.g. replan_distance=1), "
                         "to see the labels another setting would train with; repeatable")
    ap.add_argument("--handover", default="", metavar="T0,T0,...",
                    help="fly the shortest-route pilot (as --beside-pilot's) for T0 steps and the policy from there on, for each "
                         "T0, and print sum |a| from step T0 on: of that route, of the policy's own route and of the pilot's: "
                         "what the policy turns from the pilot's state, and whether it stays on the pilot's route")
    args = ap.parse_args()
    try:
        handover = [int(x) for x in args.handover.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--handover {args.handover}: expected whole step numbers separated by commas, e.g. 150,200,210")
    if any(t0 < 0 for t0 in handover):
        ap.error(f"--handover {args.handover}: expected steps >= 0")
    if args.guidance and not args.labels:
        ap.error("--guidance changes the labels of --labels: give --labels K too")
    torch.set_num_threads(1)
    actor, recipe = load_policy(args.model)
    section = recipe.algorithm.guidance
    names = [f.name for f in dataclasses.fields(section)]
    for item in args.guidance:
        key, eq, value = item.partition("=")
        if not eq or not value or key not in names:
            ap.error(f"--guidance {item}: expected KEY=VALUE with KEY one of {names}")
        try:
            section = dataclasses.replace(section, **{key: yaml.safe_load(value)})
        except (ValueError, TypeError) as err:
            ap.error(f"--guidance {item}: {err}")
    if args.labels and section.teacher != "pilot":
        ap.error(f"--labels compares with the pilot's labels; {args.model} trained with teacher "
                 f"{section.teacher!r}: give --guidance teacher=pilot (and the pilot's keys) to compare anyway")
    # The pilot training labels with, built as training builds it.
    labeller = PilotLabels(section, recipe.env.world.turn_limit_deg).pilot if args.labels else None
    seen: list[tuple[float, float]] = []
    actions, positions = fly(evaluation_policy(actor, "deterministic"), args.scenario, recipe,
                             None if args.beside_pilot or args.labels else args.min_action, labeller, seen)
    if labeller is not None:
        k = args.labels
        print(f"labels by the pilot of {section}")
        print("| steps | policy: net turn, sum abs | labels: net turn, sum abs | sum abs(a - label) | farthest from the pilot's route |")
        print("|---|---|---|---|---|")
        for t in range(0, len(actions), k):
            a, window = actions[t:t + k], seen[t:t + k]
            lab = [x for x, _ in window]
            print(f"| {t}-{t + len(a) - 1} | {sum(a):+.2f}, {sum(map(abs, a)):.2f} | {sum(lab):+.2f}, {sum(map(abs, lab)):.2f} | "
                  f"{sum(abs(x - y) for x, y in zip(a, lab, strict=True)):.2f} | {max(d for _, d in window):.2f} |")
        print(f"labels: sum |label| {sum(abs(x) for x, _ in seen):.1f}, routes planned {labeller.planned}")
    if args.beside_pilot or handover:
        p_actions, p_positions = fly(_pilot(recipe), args.scenario, recipe)
    if handover:
        policy = evaluation_policy(actor, "deterministic")
        print("| pilot to step T0, then the policy | sum abs from T0: that route | the policy's own route | the pilot's | steps |")
        print("|---|---:|---:|---:|---:|")
        for t0 in handover:
            # A fresh pilot each time: it keeps its planned route between steps.
            h_actions, _ = fly(policy, args.scenario, recipe, first=(_pilot(recipe), t0))
            print(f"| {t0} | {sum(map(abs, h_actions[t0:])):.1f} | {sum(map(abs, actions[t0:])):.1f} | "
                  f"{sum(map(abs, p_actions[t0:])):.1f} | {len(h_actions)} |")
    if args.beside_pilot:
        k = args.beside_pilot
        print("| steps | policy: net turn, sum abs, position | pilot: net turn, sum abs, position |")
        print("|---|---|---|")
        for t in range(0, max(len(actions), len(p_actions)), k):
            cells = []
            for acts, pos in ((actions, positions), (p_actions, p_positions)):
                w = acts[t:t + k]
                x, y = pos[min(t, len(pos) - 1)]
                cells.append(f"{sum(w):+.2f}, {sum(map(abs, w)):.2f}, ({x:.0f}, {y:.0f})" if w else "")
            print(f"| {t}-{t + k - 1} | {cells[0]} | {cells[1]} |")
        print(f"pilot: {len(p_actions)} steps, sum |a| {sum(map(abs, p_actions)):.1f}, net turn {sum(p_actions):+.1f}")
    a = torch.tensor(actions)
    averaged = []
    for w in (5, 11, 21):
        # "full" padding: every action counts in w windows, so the first and last turns keep their weight
        smooth = torch.nn.functional.conv1d(a.view(1, 1, -1), torch.ones(1, 1, w) / w, padding=w - 1).view(-1)
        averaged.append(f"{w} steps {float(smooth.abs().sum()):.1f}")
    print(f"{len(actions)} steps, sum |a| {float(a.abs().sum()):.1f}, net turn {float(a.sum()):+.1f}; "
          f"sum |a| averaged over {', '.join(averaged)}")


if __name__ == "__main__":
    main()
