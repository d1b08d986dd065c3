"""An independent, deliberately plain reference of the paper-spec (numpy, float64, loops).

Written from ``paper-spec.md`` alone, one UAV at a time, so that the batched
torch implementation is checked against something that shares none of its code.
"""

from __future__ import annotations

import math

import numpy as np

K_ATT, ALPHA, BETA, RHO0 = 2.0, 0.2, 0.24, 15.0
TURN = math.radians(15.0)


def repulsive(rho: float) -> float:
    return ALPHA * math.exp(-BETA * (rho - RHO0)) if rho <= RHO0 else 0.0


def potential(q, goal, obstacles, t, size):
    """obstacles: list of (cx, cy, r, appear_at); present when appear_at <= t."""
    u = 0.5 * K_ATT * math.dist(q, goal)
    for cx, cy, r, appear in obstacles:
        if appear <= t:
            u += repulsive(math.dist(q, (cx, cy)) - r)
    x, y = q
    for rho in (x, size[0] - x, y, size[1] - y):
        u += repulsive(rho)
    return u


def body(point, q, heading, size):
    dx, dy = point[0] - q[0], point[1] - q[1]
    th = math.pi / 2 - heading
    xr = math.cos(th) * dx - math.sin(th) * dy
    yr = math.sin(th) * dx + math.cos(th) * dy
    diag = math.hypot(*size)
    return [min(1.0, max(-1.0, xr / diag)), min(1.0, max(-1.0, yr / diag))]


def nearest_point(q, obstacles, t, size):
    best, point = math.inf, None
    for cx, cy, r, appear in obstacles:
        if appear <= t:
            d = math.dist(q, (cx, cy))
            if d - r < best:
                best = d - r
                point = (cx + r * (q[0] - cx) / d, cy + r * (q[1] - cy) / d)
    x, y = q
    for gap, p in ((x, (0.0, y)), (size[0] - x, (size[0], y)), (y, (x, 0.0)), (size[1] - y, (x, size[1]))):
        if gap < best:
            best, point = gap, p
    return point


def probes(q, heading, spacing=1.0):
    """The UAV's own position, then 5 directions from -90 to +90 degrees, 5 points each at
    ``spacing`` (the step length l) apart."""
    pts = [tuple(q)]
    for deg in (-90, -45, 0, 45, 90):
        a = heading + math.radians(deg)
        for d in range(1, 6):
            pts.append((q[0] + d * spacing * math.cos(a), q[1] + d * spacing * math.sin(a)))
    return pts


def observation(q, heading, goal, obstacles, t, size, max_steps=800, spacing=1.0):
    u = [potential(p, goal, obstacles, t, size) for p in probes(q, heading, spacing)]
    lo, hi = min(u), max(u)
    uf = [0.0 if hi == lo else (v - lo) / (hi - lo) for v in u]
    pa = [min(1.0, max(0.0, q[0] / size[0])), min(1.0, max(0.0, q[1] / size[1]))]
    return np.array(
        body(goal, q, heading, size)
        + body(nearest_point(q, obstacles, t, size), q, heading, size)
        + pa
        + [min(1.0, t / max_steps)]
        + uf
    )


def step(q, heading, action, goal, goal_radius, obstacles, t, size, max_steps=800):
    """Returns (q', heading', t', outcome, world_reward) with outcome in
    {None, 'success', 'crash', 'range_exceeded'}."""
    a = min(1.0, max(-1.0, action))
    heading = heading + a * TURN
    q = (q[0] + math.cos(heading), q[1] + math.sin(heading))
    t += 1
    crash = any(appear <= t and math.dist(q, (cx, cy)) < r for cx, cy, r, appear in obstacles)
    crash = crash or q[0] <= 0 or q[0] >= size[0] or q[1] <= 0 or q[1] >= size[1]
    success = math.dist(q, goal) < goal_radius
    if crash:
        return q, heading, t, "crash", -100.0
    if success:
        return q, heading, t, "success", 100.0
    if t >= max_steps:
        return q, heading, t, "range_exceeded", -100.0
    return q, heading, t, None, 0.0
