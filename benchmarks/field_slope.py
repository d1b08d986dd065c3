"""Where does the geodesic field point? The direction of steepest descent of the env's
field (read bilinearly on its grid, as the env reads it) along the shortest-route
pilot's route, against the exact distance's (``uavrl.geodesic.tangent_distance`` at
the point itself), for each solver of ``env.geodesic_solver``. Behind docs/results.md's
"The field's solver".

Points within ``--clear`` of a circle's boundary are left out (inside the margin the
field climbs out of the circle; there the direction is not the route's). Printed per
map and solver: how far the slope's direction is from the exact one (mean and largest,
degrees) and how much it swings between consecutive points of the route (the mean and
largest change from one step to the next).

    python benchmarks/field_slope.py [--scenarios test_unfamiliar test_sudden_threat] [--margin 5] [--clear 8]
"""

from __future__ import annotations

import argparse
import math

import torch
from torchrl.envs.utils import step_mdp

from uavrl.experts import ShortestRoutePilot
from uavrl.geodesic import GEODESIC_SOLVERS, field_lookup, solve_fields, tangent_distance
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


def descent(distance, points: torch.Tensor, e: float) -> torch.Tensor:
    """[P]: the direction (radians) in which ``distance`` [1, P, 2] -> [1, P] falls fastest."""
    dx = distance(points + torch.tensor([e, 0.0])) - distance(points - torch.tensor([e, 0.0]))
    dy = distance(points + torch.tensor([0.0, e])) - distance(points - torch.tensor([0.0, e]))
    return torch.atan2(-dy, -dx)[0]


def wrap_deg(a: torch.Tensor) -> torch.Tensor:
    return torch.rad2deg(torch.remainder(a + math.pi, 2 * math.pi) - math.pi).abs()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", default=["test_unfamiliar", "test_sudden_threat"])
    ap.add_argument("--margin", type=float, default=5.0, help="the field's margin (env.geodesic_margin)")
    ap.add_argument("--clear", type=float, default=8.0, help="leave out points this near a circle's boundary")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print("| map | solver | points | off the exact direction: mean, largest (deg) | swing step to step: mean, largest (deg) |")
    print("|---|---|---:|---:|---:|")
    for name in args.scenarios:
        sc = get_scenario(name)
        # Every circle, the emergent one too: the route's second half flies beside it.
        centers = torch.tensor([[list(o.center) for o in sc.obstacles]])
        radii = torch.tensor([[o.radius for o in sc.obstacles]])
        active = torch.ones_like(radii, dtype=torch.bool)
        goal = torch.tensor([list(sc.target.position)])
        route = pilot_route(name)
        gap = (route.unsqueeze(1) - centers[0]).norm(dim=-1) - radii[0]
        points = route[(gap > args.clear).all(-1)].unsqueeze(0)
        exact = descent(lambda p: tangent_distance(p, goal, centers, radii, active, sc.size, margin=args.margin),
                        points, 0.05)
        for solver in GEODESIC_SOLVERS:
            field = solve_fields(solver, goal, centers, radii, active, sc.size, margin=args.margin)
            seen = descent(lambda p, f=field: field_lookup(f, p, sc.size), points, 0.25)
            off, swing = wrap_deg(seen - exact), wrap_deg(seen.diff())
            print(f"| {name} | {solver} | {points.shape[1]} | {float(off.mean()):.1f}, {float(off.max()):.1f} | "
                  f"{float(swing.mean()):.2f}, {float(swing.max()):.1f} |")
        print(f"| {name} | exact, at the point | {points.shape[1]} | 0, 0 | {float(wrap_deg(exact.diff()).mean()):.2f}, "
              f"{float(wrap_deg(exact.diff()).max()):.1f} |")


if __name__ == "__main__":
    main()
