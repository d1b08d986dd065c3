"""Pictures: scenario maps with the potential-field heat map and routes (paper Figs. 7-9, 12-13)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

from uavrl.world.geodesic import GeodesicFields

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from uavrl.world.apf import ApfParams, total_potential  # noqa: E402
from uavrl.world.scenarios import Scenario, resolve_scenario  # noqa: E402

__all__ = ["ROUTE_LEGEND_MAX", "potential_grid", "plot_scenario", "mark_emergent", "plot_route_outcomes", "plot_training_curves", "save_figure"]


def potential_grid(
    scenario: Scenario,
    goal: tuple[float, float],
    params: ApfParams | None = None,
    resolution: float = 1.0,
    include_emergent: bool = True,
    attraction: str = "paper",
    geodesic_margin: float = 5.0,
    geodesic_solver: str = "stencil",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The total potential (eq. 15) on a grid: ``xs [W], ys [H], U [H, W]``; with
    ``attraction="geodesic"`` its attraction is the distance round the circles."""
    params = params or ApfParams()
    xs = torch.arange(resolution / 2, scenario.size[0], resolution, dtype=torch.float64)
    ys = torch.arange(resolution / 2, scenario.size[1], resolution, dtype=torch.float64)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    points = torch.stack((gx, gy), -1).reshape(1, -1, 2)
    obs = [o for o in scenario.obstacles if include_emergent or o.appear_at == 0]
    centers = torch.tensor([o.center for o in obs], dtype=torch.float64).reshape(1, -1, 2)
    radii = torch.tensor([o.radius for o in obs], dtype=torch.float64).reshape(1, -1)
    active = torch.ones_like(radii, dtype=torch.bool)
    goal_t = torch.tensor([goal], dtype=torch.float64)
    along = None
    if attraction == "geodesic":
        along = GeodesicFields(scenario.size, margin=geodesic_margin, solver=geodesic_solver).distance(points, goal_t, centers, radii, active)
    elif attraction != "paper":
        raise ValueError(f"attraction: expected 'paper' or 'geodesic', got {attraction!r}")
    u = total_potential(points, goal_t, centers, radii, active, scenario.size, params, along)
    return xs.numpy(), ys.numpy(), u.reshape(len(ys), len(xs)).numpy()


def plot_scenario(
    scenario: str | Scenario | Mapping[str, Any],
    routes: Mapping[str, np.ndarray] | Sequence[np.ndarray] | None = None,
    *,
    field: bool = True,
    params: ApfParams | None = None,
    goal: tuple[float, float] | None = None,
    ax: Axes | None = None,
    title: str | None = None,
    resolution: float = 1.0,
    attraction: str = "paper",
    geodesic_margin: float = 5.0,
    geodesic_solver: str = "stencil",
) -> Figure:
    """Draw the map: obstacles (emergent ones dashed, with their step), start, target,
    the potential-field heat map (``attraction``, ``geodesic_margin`` and
    ``geodesic_solver`` as the env section's), and optional
    routes (``[T, 2]`` arrays, by name)."""
    s = resolve_scenario(scenario)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 6.4 * s.size[1] / s.size[0]), dpi=110)
    else:
        fig = ax.figure
    shown_goal = goal or s.target.position or (s.size[0] * 0.9, s.size[1] * 0.9)
    if field:
        xs, ys, u = potential_grid(s, shown_goal, params, resolution, attraction=attraction,
                                  geodesic_margin=geodesic_margin, geodesic_solver=geodesic_solver)
        inside = np.zeros_like(u, dtype=bool)
        gx, gy = np.meshgrid(xs, ys)
        for o in s.obstacles:
            inside |= (gx - o.center[0]) ** 2 + (gy - o.center[1]) ** 2 < o.radius**2
        shown = np.ma.array(u, mask=inside)
        im = ax.imshow(
            shown, origin="lower", extent=(0, s.size[0], 0, s.size[1]), cmap="viridis", interpolation="bilinear"
        )
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="potential U (eq. 15)")
        # Contours make the repulsion visible: it bends the attractive field's
        # circles within rho_0 of every obstacle and wall.
        ax.contour(gx, gy, shown, levels=30, colors="white", linewidths=0.4, alpha=0.6)
    for o in s.obstacles:
        if o.appear_at > 0:
            ax.add_patch(Circle(o.center, o.radius, fill=True, facecolor="#d62728", alpha=0.35, edgecolor="#d62728", linestyle="--", linewidth=1.5))
            ax.annotate(f"appears at step {o.appear_at}", o.center, ha="center", va="center", fontsize=7, color="#7f0000")
        else:
            ax.add_patch(Circle(o.center, o.radius, facecolor="#333333", edgecolor="black"))
    if s.random_obstacles is not None:
        r = s.random_obstacles
        extra = f", and an emergent one in {r.emergent:.0%} of them" if r.emergent > 0 else ""
        ax.text(4, s.size[1] - 8, f"+ up to {r.count} random circles per episode{extra}", fontsize=7, color="white")
    tgt_kw = dict(facecolor="none" if s.target.random else "#ff4136", edgecolor="#ff4136", linewidth=1.5)
    ax.add_patch(Circle(shown_goal, s.target.radius, **tgt_kw))
    ax.annotate("target" + (" (random; example)" if s.target.random else ""), shown_goal, xytext=(-10, -14), textcoords="offset points", ha="right", fontsize=8, color="white")
    sx, sy = s.start.position
    if s.start.jitter_radius > 0:
        ax.add_patch(Circle((sx, sy), s.start.jitter_radius, fill=False, edgecolor="white", linestyle=":"))
    h = np.radians(s.start.heading_deg)
    ax.annotate("", xy=(sx + 15 * np.cos(h), sy + 15 * np.sin(h)), xytext=(sx, sy), arrowprops=dict(arrowstyle="->", color="white"))
    ax.plot([sx], [sy], "o", color="white", markersize=4)
    if routes is not None:
        items = routes.items() if isinstance(routes, Mapping) else ((None, r) for r in routes)
        for name, route in items:
            route = np.asarray(route)
            ax.plot(route[:, 0], route[:, 1], linewidth=1.6, label=name)
        if isinstance(routes, Mapping):
            ax.legend(loc="best", fontsize=8)
    ax.set_xlim(0, s.size[0])
    ax.set_ylim(0, s.size[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(title or s.name)
    return fig


#: Above this many routes, a legend line each would cover the map: group them by outcome.
ROUTE_LEGEND_MAX = 8

_OUTCOME_STYLE = {"success": dict(color="#ffffff", alpha=0.45, linewidth=1.0, zorder=3),
                  "crash": dict(color="#ff4136", alpha=0.95, linewidth=1.8, zorder=4),
                  "range_exceeded": dict(color="#ff851b", alpha=0.95, linewidth=1.8, zorder=4)}


def plot_route_outcomes(
    ax: Axes, name: str, routes: Sequence[np.ndarray], outcomes: Sequence[str], turns: Sequence[float],
    lengths: Sequence[float],
) -> None:
    """Draw many routes coloured by outcome, failures on top, with one legend line per
    outcome: how many of the routes, and their mean ``Σ|a|`` and length."""
    n = len(routes)
    for outcome in sorted(set(outcomes), key=lambda o: o != "success"):
        idx = [i for i, o in enumerate(outcomes) if o == outcome]
        style = _OUTCOME_STYLE.get(outcome, _OUTCOME_STYLE["crash"])
        for k, i in enumerate(idx):
            route = np.asarray(routes[i])
            label = (f"{name}: {outcome} {len(idx)} of {n} (mean Σ|a| {np.mean([turns[j] for j in idx]):.1f}, "
                     f"length {np.mean([lengths[j] for j in idx]):.1f})") if k == 0 else None
            ax.plot(route[:, 0], route[:, 1], label=label, **style)
            if outcome != "success":
                ax.plot([route[-1, 0]], [route[-1, 1]], "o", color=style["color"], markersize=4, zorder=5)
    ax.legend(loc="best", fontsize=8)


def mark_emergent(ax: Axes, scenario: str | Scenario | Mapping[str, Any], routes: Mapping[str, np.ndarray]) -> None:
    """Mark on each route where it was when an emergent obstacle appeared (test II's
    threat), so a reader sees how late the policy had to react."""
    s = resolve_scenario(scenario)
    marked = False
    for o in (o for o in s.obstacles if o.appear_at > 0):
        for route in routes.values():
            route = np.asarray(route)
            if len(route) > o.appear_at:
                x, y = route[o.appear_at]
                ax.plot([x], [y], "x", color="red", markersize=7)
                marked = True
        if marked:
            ax.plot([], [], "x", color="red", label=f"position when the obstacle appeared (step {o.appear_at})")
    if marked:
        ax.legend(loc="best", fontsize=7)


def plot_training_curves(
    curves: Mapping[str, Sequence[tuple[int, float, float]]],
    title: str | None = None,
    stages: Sequence[tuple[int, str]] = (),
) -> Figure:
    """Return and success rate (50-episode moving averages) against timesteps, by run label.

    ``stages``: (timestep, label) where each curriculum stage starts, drawn as a
    dashed line with the stage's name (a change of map explains a dip).
    """
    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(10, 3.8), dpi=110)
    for label, points in curves.items():
        pts = np.asarray(points, dtype=float)
        if pts.size == 0:
            continue
        ax_r.plot(pts[:, 0], pts[:, 1], label=label)
        ax_s.plot(pts[:, 0], pts[:, 2], label=label)
    for i, (start, label) in enumerate(stages):
        for ax in (ax_r, ax_s):
            if i > 0:
                ax.axvline(start, color="0.4", linestyle="--", linewidth=0.9)
            ax.text(start, 0.98, f" {i + 1}: {label}", transform=ax.get_xaxis_transform(), va="top",
                    fontsize=7, color="0.3", clip_on=True)
            ax.set_xlim(left=0)
    ax_r.set_xlabel("timesteps")
    ax_r.set_ylabel("episode return (MA 50)")
    ax_s.set_xlabel("timesteps")
    ax_s.set_ylabel("success rate (MA 50)")
    ax_s.set_ylim(-0.02, 1.02)
    for ax in (ax_r, ax_s):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` (parents created) atomically, and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path
