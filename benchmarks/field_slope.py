"""Where does the geodesic field point? The direction of steepest descent of the env's
field (read bilinearly on its grid, as the env reads it) along the shortest-route
pilot's route, against the exact distance's (``uavrl.geodesic.tangent_distance`` at
the point itself), for each solver of ``env.geodesic_solver``. Behind docs/results.md's
"The field's solver".

Points within ``--clear`` of a circle's boundary are left out (inside the margin the
field climbs out of the circle; there the direction is not the route's). Printed per
map and solver: how far the slope's direction is from the exact one (mean and largest,
degrees) and how much it swings between consecutive points of the route (the mean and
largest change from one step to the next). With ``--fly MODEL`` it also flies that
policy deterministically from each map's fixed start with the field of each solver and
each of ``--cells`` (the field's grid) and prints its Σ|a|: does the policy fly
otherwise on a finer or exact field than the one it was trained on?

    python benchmarks/field_slope.py [--scenarios test_unfamiliar test_sudden_threat] [--margin 5] [--clear 8]
        [--fly policies/sac.pt [--cells 100 200 300]]
"""

from __future__ import annotations

import argparse
import math

import torch
from torchrl.envs.utils import step_mdp

from uavrl.evaluate import _env_kwargs, evaluation_policy, load_policy
from uavrl.experts import ShortestRoutePilot
from uavrl.geodesic import (
    GEODESIC_SOLVERS,
    GeodesicFields,
    field_lookup,
    solve_fields,
    tangent_distance,
)
from uavrl.scenarios import get_scenario
from uavrl.stack import make_env


def pilot_route(scenario: str) -> torch.Tensor:
    """[T, 2]: the positions of the shortest-route pilot (4 clear, aim 12) from the fixed start."""
    env = make_env(scenario, batch_size=1, seed=0)
    pilot = ShortestRoutePilot(margin=4.0, lookahead=12.0, replan_distance=3.0, line_of_sight=True)
    td, points = env.reset(), []
    with torch.no_grad():
        for _ in range(env.base_env.params.max_steps):
            points.append(td["position"][0].clone())
            td = env.step(pilot(td))
            if bool(td["next", "done"].any()):
                break
            td = step_mdp(td)
    return torch.stack(points)


def fly(model: str, scenario: str, solver: str, cells: int) -> tuple[float, int]:
    """(Σ|a|, steps) of ``model``'s deterministic route from the fixed start, its
    geodesic field solved by ``solver`` on a grid of ``cells``."""
    actor, recipe = load_policy(model)
    if recipe.env.attraction != "geodesic":
        raise SystemExit(f"--fly {model}: its recipe's env.attraction is {recipe.env.attraction!r}; "
                         "expected 'geodesic' (the paper's field has no solver)")
    kwargs = {**_env_kwargs(recipe.env), "geodesic_solver": solver}
    fields = GeodesicFields(get_scenario(scenario).size, cells=cells, margin=recipe.env.geodesic_margin, solver=solver)
    env = make_env(scenario, batch_size=1, seed=0, geodesic=fields, **kwargs)
    policy = evaluation_policy(actor, "deterministic")
    td, turned, steps = env.reset(), 0.0, 0
    with torch.no_grad():
        for _ in range(recipe.env.world.max_steps + 1):
            td = env.step(policy(td))
            turned, steps = turned + float(td["action"].abs().sum()), steps + 1
            if bool(td["next", "done"].any()):
                break
            td = step_mdp(td)
    return turned, steps


def descent(distance, points: torch.Tensor, e: float) -> torch.Tensor:
    """[P]: the direction (radians) in which ``distance`` [1, P, 2] -> [1, P] falls fastest."""
    dx = distance(points + torch.tensor([e, 0.0])) - distance(points - torch.tensor([e, 0.0]))
    dy = distance(points + torch.tensor([0.0, e])) - distance(points - torch.tensor([0.0, e]))
    return torch.atan2(-dy, -dx)[0]


def wrap_deg(a: torch.Tensor) -> torch.Tensor:
    return torch.rad2deg(torch.remainder(a + math.pi, 2 * math.pi) - math.pi).abs()


def slope_rows(name: str, margin: float, clear: float) -> list[str]:
    """The table's rows for one map: each solver's slope against the exact one."""
    sc = get_scenario(name)
    # Every circle, the emergent one too: the route's second half flies beside it.
    centers = torch.tensor([[list(o.center) for o in sc.obstacles]])
    radii = torch.tensor([[o.radius for o in sc.obstacles]])
    active = torch.ones_like(radii, dtype=torch.bool)
    goal = torch.tensor([list(sc.target.position)])
    route = pilot_route(name)
    gap = (route.unsqueeze(1) - centers[0]).norm(dim=-1) - radii[0]
    points = route[(gap > clear).all(-1)].unsqueeze(0)
    exact = descent(lambda p: tangent_distance(p, goal, centers, radii, active, sc.size, margin=margin), points, 0.05)
    rows = []
    for solver in GEODESIC_SOLVERS:
        field = solve_fields(solver, goal, centers, radii, active, sc.size, margin=margin)
        seen = descent(lambda p, f=field: field_lookup(f, p, sc.size), points, 0.25)
        off, swing = wrap_deg(seen - exact), wrap_deg(seen.diff())
        rows.append(f"| {name} | {solver} | {points.shape[1]} | {float(off.mean()):.1f}, {float(off.max()):.1f} | "
                    f"{float(swing.mean()):.2f}, {float(swing.max()):.1f} |")
    own = wrap_deg(exact.diff())
    rows.append(f"| {name} | exact, at the point | {points.shape[1]} | 0, 0 | {float(own.mean()):.2f}, "
                f"{float(own.max()):.1f} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", default=["test_unfamiliar", "test_sudden_threat"])
    ap.add_argument("--margin", type=float, default=5.0, help="the field's margin (env.geodesic_margin)")
    ap.add_argument("--clear", type=float, default=8.0, help="leave out points this near a circle's boundary")
    ap.add_argument("--fly", metavar="MODEL", help="also fly this policy on each solver's field and each --cells grid")
    ap.add_argument("--cells", type=int, nargs="+", default=[100, 200, 300])
    args = ap.parse_args()
    torch.set_num_threads(1)
    print("| map | solver | points | off the exact direction: mean, largest (deg) | swing step to step: mean, largest (deg) |")
    print("|---|---|---:|---:|---:|")
    for name in args.scenarios:
        for row in slope_rows(name, args.margin, args.clear):
            print(row)
    if args.fly:
        print(f"\n{args.fly}, deterministic from the fixed start:")
        print("| map | solver | cells | sum abs(a) | steps |")
        print("|---|---|---:|---:|---:|")
        for name in args.scenarios:
            for solver in GEODESIC_SOLVERS:
                for cells in args.cells:
                    turned, steps = fly(args.fly, name, solver, cells)
                    print(f"| {name} | {solver} | {cells} | {turned:.1f} | {steps} |", flush=True)


if __name__ == "__main__":
    main()
