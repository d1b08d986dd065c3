"""Geodesic distance to the goal around the circles: the length of the shortest route
from each point of the map, on a grid, batched over maps.

The paper's reward pays the decrease of the potential field each step. With a
discount of 0.99 a policy that learns it flies greedily down the field: straight at
the goal, then round a circle once its repulsion is felt. That route is 8-12 % longer
than the shortest one, and where the attraction and the repulsion balance the policy
dithers left and right. A reward that pays the decrease of the *geodesic* distance is
greatest along the shortest route itself, so a greedy policy flies it
(``env.shaping: geodesic``, :class:`uavrl.transforms.GeodesicProgress`).

The distance solves the eikonal equation ``|grad D| = c`` with ``D = 0`` at the goal,
by the Jacobi form of Dijkstra's relaxation on a grid with a 16-neighbour stencil (the
eight neighbours and the eight knight moves, within about 1.5 % of the Euclidean
length in any direction), every map of the batch at once. The cost ``c`` is 1 in open
space, rises linearly over a ``margin`` around each circle and is ``1 + band_cost``
inside it, so the shortest route keeps a margin where it can and the field is finite
everywhere (a UAV that strays into a circle's margin is still guided out).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["GEODESIC_BAND_COST", "GEODESIC_CELLS", "geodesic_field", "geodesic_grid_shape", "field_lookup",
           "field_cells", "GeodesicFields", "STENCIL"]

#: Grid cells along the map's longer side, and the cost inside a circle above open
#: space's 1: the defaults every field of the env is solved with.
GEODESIC_CELLS = 100
GEODESIC_BAND_COST = 4.0

#: (di, dj) offsets of the 32-neighbour stencil: every direction (di, dj) with
#: |di|, |dj| <= 3 in lowest terms, at most 18.4 degrees apart.
STENCIL: tuple[tuple[int, int], ...] = tuple(
    (di, dj) for di in range(-3, 4) for dj in range(-3, 4)
    if (di, dj) != (0, 0) and math.gcd(abs(di), abs(dj)) == 1
)


def _cost(xs: Tensor, ys: Tensor, centers: Tensor, radii: Tensor, active: Tensor, margin: float,
          band_cost: float) -> Tensor:
    """Traversal cost [B, nx, ny] at the grid nodes: 1, rising by ``band_cost`` over the margin."""
    px = xs.view(1, -1, 1, 1)
    py = ys.view(1, 1, -1, 1)
    cx = centers[..., 0].unsqueeze(1).unsqueeze(1)  # [B, 1, 1, K]
    cy = centers[..., 1].unsqueeze(1).unsqueeze(1)
    gap = torch.sqrt((px - cx).square() + (py - cy).square()) - radii.unsqueeze(1).unsqueeze(1)
    depth = ((margin - gap) / max(margin, 1e-6)).clamp(0.0, 1.0)
    depth = depth.masked_fill(~active.unsqueeze(1).unsqueeze(1), 0.0)
    return 1.0 + band_cost * depth.amax(-1)


@torch.no_grad()
def geodesic_field(
    goal: Tensor,
    centers: Tensor,
    radii: Tensor,
    active: Tensor,
    size: tuple[float, float],
    cells: int = GEODESIC_CELLS,
    margin: float = 5.0,
    band_cost: float = GEODESIC_BAND_COST,
    check_every: int = 16,
) -> Tensor:
    """The geodesic distance to ``goal`` [B, 2] at the nodes of a grid over the map.

    ``centers`` [B, K, 2], ``radii`` [B, K], ``active`` [B, K] (inactive circles are
    not there). The grid has ``cells`` cells along the longer side, the same spacing
    on both; node ``(i, j)`` is the point ``(i h, j h)``. Returns [B, nx, ny].
    """
    h = max(float(size[0]), float(size[1])) / cells
    nx, ny = geodesic_grid_shape(size, cells)
    dev, dt = goal.device, goal.dtype
    xs = torch.arange(nx, device=dev, dtype=dt) * h
    ys = torch.arange(ny, device=dev, dtype=dt) * h
    cost = _cost(xs, ys, centers, radii, active, margin, band_cost)
    # Seed: the exact (Euclidean) distance at every node that sees the goal past every
    # circle and its margin; the relaxation fills in the nodes behind circles.
    gx, gy = goal[:, 0].view(-1, 1, 1), goal[:, 1].view(-1, 1, 1)
    to_goal = torch.sqrt((xs.view(1, -1, 1) - gx).square() + (ys.view(1, 1, -1) - gy).square())
    inf = torch.tensor(float("inf"), device=dev, dtype=dt)
    dist = torch.where(_sees_goal(xs, ys, goal, centers, radii + margin, active), to_goal, inf)
    pad = 3
    big = torch.full((goal.shape[0], nx + 2 * pad, ny + 2 * pad), float("inf"), device=dev, dtype=dt)
    edges = [(di, dj, h * math.hypot(di, dj)) for di, dj in STENCIL]
    seen = ~torch.isinf(dist).flatten(1).any(-1)  # [B]: maps whose every node sees the goal
    if bool(seen.all()):  # the seed is the field
        return dist
    seed = dist
    costs = [0.5 * (cost + _shifted(cost, di, dj, pad, big, fill=1.0 + band_cost)) * length for di, dj, length in edges]
    for it in range(4 * (nx + ny)):  # a bound far above the relaxations any map needs
        prev = dist
        big[:, pad:-pad, pad:-pad] = dist
        for (di, dj, _), step in zip(edges, costs, strict=True):
            dist = torch.minimum(dist, big[:, pad + di: pad + di + nx, pad + dj: pad + dj + ny] + step)
        if (it + 1) % check_every == 0 and torch.equal(dist, prev):
            break
    # A map that sees the goal from everywhere keeps its seed, as when solved alone (the
    # relaxation can move it by rounding): a map's field does not depend on its batch.
    return torch.where(seen.view(-1, 1, 1), seed, dist)


def geodesic_grid_shape(size: tuple[float, float], cells: int = GEODESIC_CELLS) -> tuple[int, int]:
    """``(nx, ny)``: the nodes of the field's grid over a map of ``size``."""
    w, hgt = float(size[0]), float(size[1])
    h = max(w, hgt) / cells
    return math.ceil(w / h) + 1, math.ceil(hgt / h) + 1


def _sees_goal(xs: Tensor, ys: Tensor, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> Tensor:
    """[B, nx, ny]: the segment from the node to the goal misses every active circle."""
    px, py = xs.view(1, -1, 1, 1), ys.view(1, 1, -1, 1)
    gx, gy = goal[:, 0].view(-1, 1, 1, 1), goal[:, 1].view(-1, 1, 1, 1)
    cx, cy = centers[..., 0][:, None, None, :], centers[..., 1][:, None, None, :]
    dx, dy = gx - px, gy - py
    t = (((cx - px) * dx + (cy - py) * dy) / (dx.square() + dy.square()).clamp_min(1e-12)).clamp(0.0, 1.0)
    gap = torch.sqrt((px + t * dx - cx).square() + (py + t * dy - cy).square())
    blocked = (gap < radii[:, None, None, :]) & active[:, None, None, :]
    return ~blocked.any(-1)


def _shifted(t: Tensor, di: int, dj: int, pad: int, scratch: Tensor, fill: float) -> Tensor:
    """``t`` at ``(i + di, j + dj)`` for each node, ``fill`` beyond the grid."""
    buf = torch.full_like(scratch, fill)
    nx, ny = t.shape[-2:]
    buf[:, pad:-pad, pad:-pad] = t
    return buf[:, pad + di: pad + di + nx, pad + dj: pad + dj + ny]


def field_lookup(field: Tensor, position: Tensor, size: tuple[float, float], cells: int = GEODESIC_CELLS,
                 rows: Tensor | None = None) -> Tensor:
    """The field at ``position`` [B, 2] (or [B, P, 2]: P points per row), bilinear between
    the grid nodes (clamped to the grid). Returns [B, 1] ([B, P]).

    ``field`` is [B, nx, ny], one per row, or with ``rows`` [B] (each row's index into it)
    [U, nx, ny]: the distinct maps only, so a batch of many UAVs on few maps never
    copies a field per UAV."""
    points = position.dim() == 3
    pos = position if points else position.unsqueeze(1)  # [B, P, 2]
    h = max(float(size[0]), float(size[1])) / cells
    nx, ny = field.shape[-2:]
    u = (pos[..., 0] / h).clamp(0.0, nx - 1 - 1e-4)
    v = (pos[..., 1] / h).clamp(0.0, ny - 1 - 1e-4)
    iu, jv = u.floor(), v.floor()
    fu, fv = u - iu, v - jv
    if rows is None:
        rows = torch.arange(field.shape[0], device=field.device)
    base = rows.unsqueeze(-1) * (nx * ny) + iu.long() * ny + jv.long()  # [B, P]
    corners = torch.tensor((0, 1, ny, ny + 1), device=field.device)
    f = field.reshape(-1)[base.unsqueeze(-1) + corners]  # [B, P, 4]: (i, j), (i, j+1), (i+1, j), (i+1, j+1)
    lo = torch.lerp(f[..., 0], f[..., 1], fv)
    hi = torch.lerp(f[..., 2], f[..., 3], fv)
    return torch.lerp(lo, hi, fu)


def field_cells(field: Tensor, size: tuple[float, float]) -> int:
    """The ``cells`` a field [.., nx, ny] of a map of ``size`` was solved with."""
    w, h = float(size[0]), float(size[1])
    return int(field.shape[-2] - 1) if w >= h else int(field.shape[-1] - 1)


class GeodesicFields:
    """The geodesic fields of a batch of maps, each solved once and remembered.

    A map is its goal and its circles (centres, radii, active mask: an emergent circle
    appearing makes a new map). :meth:`maps` gives the fields of the distinct maps among
    a batch's rows and each row's index into them: the same rows as the last call cost
    one comparison; otherwise each distinct map is looked up in a memo of the last
    ``memo`` maps solved and the missing ones are solved together
    (:func:`geodesic_field`). So a batch of 10,000 UAVs on one test map solves and holds
    one field, a partial reset solves only the new maps, and evaluation's shrinking
    batches solve nothing. It is a cache, not state: it reads only what it is given, so
    resumes and reordered batches are served right. Beyond ``memo`` maps the least
    recently used are forgotten (never one of the batch being served).
    """

    def __init__(self, map_size: tuple[float, float], cells: int = GEODESIC_CELLS, margin: float = 5.0,
                 band_cost: float = GEODESIC_BAND_COST, memo: int = 512) -> None:
        self.map_size = (float(map_size[0]), float(map_size[1]))
        self.cells, self.margin, self.band_cost, self.memo = int(cells), float(margin), float(band_cost), int(memo)
        self._last: tuple[Tensor, Tensor, Tensor] | None = None  # (keys [B, F], fields [U, nx, ny], rows [B])
        self._memo: dict[bytes, Tensor] = {}
        self.solved = 0  # maps solved so far (a counter for tests and benchmarks)

    def maps(self, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> tuple[Tensor, Tensor]:
        """(fields [U, nx, ny] of the distinct maps, rows [B]: each row's map) for
        ``goal`` [B, 2], ``centers`` [B, K, 2], ``radii`` [B, K], ``active`` [B, K] (bool)."""
        b = goal.shape[0]
        keys = torch.cat((goal, centers.reshape(b, -1), radii, active.to(goal.dtype)), -1)
        if self._last is not None and self._last[0].shape == keys.shape and torch.equal(self._last[0], keys):
            return self._last[1], self._last[2]
        unique, inverse = torch.unique(keys, dim=0, return_inverse=True)
        k = centers.shape[1]
        host = unique.detach().to("cpu", torch.float64).numpy()
        tags = [row.tobytes() for row in host]  # one per distinct map: a few, not one per UAV
        missing = [i for i, t in enumerate(tags) if t not in self._memo]
        for t in tags:  # least recently used first: the maps in use now move to the end
            if t in self._memo:
                self._memo[t] = self._memo.pop(t)
        if missing:
            idx = torch.tensor(missing, device=keys.device)
            m = unique[idx]
            solved = geodesic_field(m[:, :2], m[:, 2:2 + 2 * k].reshape(-1, k, 2), m[:, 2 + 2 * k:2 + 3 * k],
                                    m[:, 2 + 3 * k:] > 0.5, self.map_size, self.cells, self.margin, self.band_cost)
            self.solved += len(missing)
            for i, f in zip(missing, solved, strict=True):
                self._memo[tags[i]] = f
        # A memo shared across envs may live on another device than this batch.
        fields = torch.stack([self._memo[t] for t in tags]).to(keys.device)
        # Forget the least recently used maps beyond ``memo``, never one of this batch's.
        current = set(tags)
        excess = len(self._memo) - self.memo
        if excess > 0:
            for t in [t for t in self._memo if t not in current][:excess]:
                del self._memo[t]
        self._last = (keys.clone(), fields, inverse)
        return fields, inverse

    def fields(self, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> Tensor:
        """[B, nx, ny]: each row's field (a copy per row; :meth:`distance` avoids it)."""
        fields, rows = self.maps(goal, centers, radii, active)
        return fields[rows]

    def distance(self, points: Tensor, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> Tensor:
        """The geodesic distance to the goal at ``points`` [B, P, 2] (or [B, 2]): [B, P] ([B, 1])."""
        fields, rows = self.maps(goal, centers, radii, active)
        return field_lookup(fields, points, self.map_size, self.cells, rows)
