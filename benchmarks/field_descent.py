"""Is the geodesic field rough? A pilot that steers down the field's gradient on a test
map, on the env's grid field and on the exact distance (the visibility-graph shortest
path, :func:`uavrl.planners.shortest_path`, solved at every node of the same grid),
each read bilinearly as the env reads it. Behind docs/results.md's "Is the field
rough?": if the descent on the exact field turned far less, a finer or exact field
would be the lever for the policy's turning.

    python benchmarks/field_descent.py [--scenario test_unfamiliar] [--margin 4] [--start 10 14] [--spacing 1 3]

The circles are those present from the start (a threat that appears later is left
out). The exact field takes about 90 s on one core (10,201 searches).
"""

from __future__ import annotations

import argparse
import math

import torch

from uavrl.geodesic import GEODESIC_CELLS, field_lookup, geodesic_field, geodesic_grid_shape
from uavrl.planners import shortest_path
from uavrl.scenarios import get_scenario


def exact_field(circles: list[tuple[float, float, float]], goal: tuple[float, float], size: tuple[float, float],
                margin: float, cells: int = GEODESIC_CELLS) -> torch.Tensor:
    """[1, nx, ny] shortest-path length to ``goal`` from each grid node, the circles grown
    by ``margin`` but never over the node (the route pilot's growth, without its
    narrowing in gaps: test I's gaps are 24.9 or wider); a node inside a circle is moved
    out to 0.6 from it and charged 5 per unit moved."""
    nx, ny = geodesic_grid_shape(size, cells)
    h = max(size) / cells
    out = torch.zeros(1, nx, ny, dtype=torch.float64)
    for i in range(nx):
        for j in range(ny):
            p, charge, grown = (i * h, j * h), 0.0, []
            for cx, cy, r in circles:
                d = math.hypot(p[0] - cx, p[1] - cy)
                if d < r + 0.6:
                    charge += 5.0 * (r + 0.6 - d)
                    scale = (r + 0.6) / max(d, 1e-6)
                    p, d = (cx + (p[0] - cx) * scale, cy + (p[1] - cy) * scale), r + 0.6
                grown.append((cx, cy, min(r + margin, d - 0.5)))
            out[0, i, j] = shortest_path(p, goal, grown)[0] + charge
    return out


def descend(field: torch.Tensor, size: tuple[float, float], start: tuple[float, float], heading_deg: float,
            goal: tuple[float, float], goal_radius: float, spacing: float, turn_limit_deg: float = 15.0) -> tuple[int, float]:
    """(steps, Σ|a|) of a UAV that turns each step onto the field's steepest descent
    (within the turn limit), step length 1, until it reaches the goal or 800 steps."""
    p, h, total = torch.tensor(start, dtype=torch.float64), math.radians(heading_deg), 0.0
    g, limit = torch.tensor(goal, dtype=torch.float64), math.radians(turn_limit_deg)
    offsets = torch.tensor([[spacing, 0.0], [-spacing, 0.0], [0.0, spacing], [0.0, -spacing]], dtype=torch.float64)
    for t in range(800):
        if float((p - g).norm()) < goal_radius:
            return t, total
        d = field_lookup(field, (p + offsets).unsqueeze(0), size)[0]
        want = math.atan2(-(d[2] - d[3]), -(d[0] - d[1]))
        a = max(-1.0, min(1.0, ((want - h + math.pi) % (2 * math.pi) - math.pi) / limit))
        total += abs(a)
        h += a * limit
        p = p + torch.tensor([math.cos(h), math.sin(h)], dtype=torch.float64)
    return 800, total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="test_unfamiliar")
    ap.add_argument("--margin", type=float, default=4.0)
    ap.add_argument("--start", type=float, nargs=2, default=[10.0, 14.0], help="off test I's symmetry line")
    ap.add_argument("--heading", type=float, default=45.0)
    ap.add_argument("--spacing", type=float, nargs="+", default=[1.0, 3.0])
    args = ap.parse_args()
    torch.set_num_threads(1)
    sc = get_scenario(args.scenario)
    circles = [(o.center[0], o.center[1], o.radius) for o in sc.obstacles if o.appear_at == 0]
    goal = sc.target.position
    grid = geodesic_field(torch.tensor([goal]), torch.tensor([[c[:2] for c in circles]]),
                          torch.tensor([[c[2] for c in circles]]), torch.ones(1, len(circles), dtype=torch.bool),
                          sc.size, margin=args.margin).double()
    exact = exact_field(circles, goal, sc.size, args.margin)
    print(f"{args.scenario}, start {tuple(args.start)}, heading {args.heading:g}, margin {args.margin:g}")
    print("| field | gradient spacing | steps | Σ|a| |")
    print("|---|---:|---:|---:|")
    for name, field in (("grid (the env's)", grid), ("exact (visibility graph at the nodes)", exact)):
        for spacing in args.spacing:
            steps, turn = descend(field, sc.size, tuple(args.start), args.heading, goal, sc.target.radius, spacing)
            print(f"| {name} | {spacing:g} | {steps} | {turn:.1f} |")


if __name__ == "__main__":
    main()
