"""The paper's APF improvements as TorchRL transforms (eqs. 16-24).

Each transform reads and writes the keys named in its constructor, so it works on
any TorchRL env that exposes them (see ``docs/transforms.md``). Geometry
conventions: positions ``[..., 2]`` in map units, headings ``[..., 1]`` in radians
counter-clockwise from +x, obstacles as ``center [..., K, 2]``, ``radius [..., K]``
and ``active [..., K]`` (bool).

==========================  ==========================================  =========================
transform                   reads -> writes                             paper
==========================  ==========================================  =========================
:class:`PotentialProbes`    position, heading, goal, obstacles ->       probe points (Fig. 5),
                            ``probe_potential`` [..., 26] (raw U)       eq. 15
:class:`PotentialFieldNorm` ``probe_potential`` -> ``potential_field``  eq. 21
:class:`NearestObstacle`    position, obstacles -> ``nearest_obstacle`` P_o (nearest boundary
                            (world coordinates)                         point, walls included)
:class:`BodyFrame`          position, heading, a point -> its body-     eqs. 17-19
                            frame coordinates / map diagonal
:class:`MapPosition`        ``position`` -> ``position_map``            eq. 16
:class:`PotentialReward`    ``probe_potential[..., 0]`` at t and t+1 -> eqs. 23-24
                            ``reward += U_t - U_{t+1} - R_0``
:class:`PotentialShaping`   the same, ``reward += U_t - gamma U_{t+1}   not in the paper (Ng et
                            - R_0`` (U of a terminal state is 0)        al. 1999 shaping)
:class:`TurnPenalty`        ``action`` -> ``reward -= c |a_t|``         not in the paper
:class:`PreviousAction`     ``action`` -> ``prev_action`` (0 after a    state for the penalty,
                            reset)                                      optionally observed
:class:`ActionRatePenalty`  ``action``, ``prev_action`` -> ``reward -=  not in the paper
                            c |a_t - a_{t-1}|``
:class:`CatBoundedTensors`  parts -> ``observation`` with the parts'    (CatTensors, bounded)
                            bounds
==========================  ==========================================  =========================
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs import CatTensors, Transform

from uavrl.world.apf import ApfParams, total_potential, wall_distance
from uavrl.world.geodesic import (
    GEODESIC_BAND_COST,
    GEODESIC_CELLS,
    GeodesicFields,
    field_cells,
    field_lookup,
    route_preview,
)

__all__ = [
    "probe_offsets",
    "probe_points",
    "probe_potentials",
    "minmax_normalise",
    "body_frame",
    "nearest_obstacle_point",
    "PotentialProbes",
    "PotentialFieldNorm",
    "NearestObstacle",
    "BodyFrame",
    "MapPosition",
    "RoutePreview",
    "PotentialReward",
    "PotentialShaping",
    "TurnPenalty",
    "PreviousAction",
    "ActionRatePenalty",
    "CatBoundedTensors",
]


# ---------------------------------------------------------------------------
# Pure functions (the transforms are thin wrappers; the bare benchmark calls these)


def probe_offsets(
    directions_deg: Sequence[float] = (-90.0, -45.0, 0.0, 45.0, 90.0),
    points_per_direction: int = 5,
    spacing: float = 1.0,
    include_own: bool = True,
) -> Tensor:
    """Probe points in the UAV's frame, ``[P, 2]`` as (forward, left).

    Order (paper-spec section 8): the UAV's own position first, then direction by
    direction from right (-90 deg) to left (+90 deg), distances ``spacing * 1..n``.
    """
    rows = [(0.0, 0.0)] if include_own else []
    for d in directions_deg:
        a = math.radians(d)
        for i in range(1, points_per_direction + 1):
            rows.append((spacing * i * math.cos(a), spacing * i * math.sin(a)))
    return torch.tensor(rows, dtype=torch.float64)


def probe_points(position: Tensor, heading: Tensor, offsets: Tensor) -> Tensor:
    """World coordinates of the probes: ``[..., P, 2]``."""
    c, s = torch.cos(heading), torch.sin(heading)  # [..., 1]
    fwd, left = offsets[:, 0], offsets[:, 1]  # [P]
    x = position[..., :1] + fwd * c - left * s
    y = position[..., 1:] + fwd * s + left * c
    return torch.stack((x, y), -1)


def probe_potentials(
    position: Tensor,
    heading: Tensor,
    goal: Tensor,
    centers: Tensor,
    radii: Tensor,
    active: Tensor,
    offsets: Tensor,
    size: tuple[float, float] | None,
    params: ApfParams,
    geodesic: GeodesicFields | None = None,
    field: Tensor | None = None,
    rows: Tensor | None = None,
) -> Tensor:
    """Raw potential ``U`` (eq. 15) at every probe point: ``[..., P]``.

    With ``geodesic``, the attraction pays for the distance to the goal round the
    circles instead of the straight line (``env.attraction: geodesic``); ``field``
    [N, nx, ny] is that distance already solved for each row's map, or with ``rows``
    [N] (each row's index into it, :meth:`GeodesicFields.maps`) [U, nx, ny] for the
    distinct maps only. Given ``field`` it is pure tensor operations, so it compiles
    (the batch-1 planning step, ``make_env(compile_probes=True)``).
    """
    points = probe_points(position, heading, offsets)
    goal_distance = None
    if field is not None:
        n = field.shape[0] if rows is None else rows.shape[0]
        goal_distance = field_lookup(field, points.reshape(n, -1, 2), size, field_cells(field, size), rows
                                     ).reshape(points.shape[:-1])
    elif geodesic is not None:
        n = len(points.shape[:-2])  # leading dims, flattened into one batch for the memo
        goal_distance = geodesic.distance(
            *(t.reshape(-1, *t.shape[n:]) for t in (points, goal, centers, radii, active))
        ).reshape(points.shape[:-1])
    return total_potential(points, goal, centers, radii, active, size, params, goal_distance)


def minmax_normalise(values: Tensor) -> Tensor:
    """Eq. 21 over the last dim: ``(U - min) / (max - min)``, 0 where max = min."""
    lo = values.amin(-1, keepdim=True)
    span = values.amax(-1, keepdim=True) - lo
    safe = torch.where(span > 0, span, torch.ones_like(span))
    return torch.where(span > 0, (values - lo) / safe, torch.zeros_like(values)).clamp(0.0, 1.0)


def body_frame(point: Tensor, position: Tensor, heading: Tensor, scale: float) -> Tensor:
    """Eqs. 17-19: ``A (point - position) / scale``, clipped to [-1, 1].

    ``theta = pi/2 - heading``; the result has ``y'`` along the heading and ``x'``
    to the right.
    """
    d = point - position
    c, s = torch.cos(heading), torch.sin(heading)
    x = s * d[..., :1] - c * d[..., 1:]
    y = c * d[..., :1] + s * d[..., 1:]
    return (torch.cat((x, y), -1) / scale).clamp(-1.0, 1.0)


def nearest_obstacle_point(
    position: Tensor,
    centers: Tensor,
    radii: Tensor,
    active: Tensor,
    size: tuple[float, float] | None,
) -> Tensor:
    """Nearest boundary point (by signed boundary distance) of any active circle or wall.

    ``[..., 2]`` in world coordinates; with nothing to be near, the position itself.
    """
    diff = position.unsqueeze(-2) - centers  # [..., K, 2]
    dist = torch.linalg.vector_norm(diff, dim=-1, keepdim=True)
    unit = diff / dist.clamp_min(1e-9)
    circle_pts = centers + radii.unsqueeze(-1) * unit
    circle_gap = torch.where(active, dist.squeeze(-1) - radii, torch.full_like(radii, math.inf))
    candidates, gaps = [circle_pts], [circle_gap]
    if size is not None:
        x, y = position[..., 0], position[..., 1]
        zero, mx, my = torch.zeros_like(x), torch.full_like(x, size[0]), torch.full_like(y, size[1])
        walls = torch.stack(
            (torch.stack((zero, y), -1), torch.stack((mx, y), -1), torch.stack((x, zero), -1), torch.stack((x, my), -1)),
            -2,
        )
        candidates.append(walls)
        gaps.append(wall_distance(position, size))
    pts = torch.cat(candidates, -2)
    gap = torch.cat(gaps, -1)
    best = gap.argmin(-1, keepdim=True)
    nearest = pts.gather(-2, best.unsqueeze(-1).expand(*best.shape, 2)).squeeze(-2)
    nothing = torch.isinf(gap.gather(-1, best))
    return torch.where(nothing, position, nearest)


# ---------------------------------------------------------------------------
# Transforms


def _batch_shape(spec: Composite, key) -> torch.Size:
    return spec[key].shape[:-1]


class _ObservationTransform(Transform):
    """Shared plumbing: compute ``out_key`` from ``in_keys`` on step and reset outputs.

    On a partial reset (a ``"_reset"`` mask in the input) only the rows being
    reset are computed: the env merges the others back from its input, so
    computing them would double the transform's cost in batched collection.
    """

    def _compute(self, *values: Tensor) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _out_spec(self, batch_shape: torch.Size, like: TensorSpec) -> TensorSpec:  # pragma: no cover
        raise NotImplementedError

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        values = [next_tensordict.get(k) for k in self.in_keys]
        next_tensordict.set(self.out_keys[0], self._compute(*values))
        return next_tensordict

    forward = _call

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or tensordict_reset.batch_dims != 1:
            return self._call(tensordict_reset)
        mask = mask.reshape(tensordict_reset.batch_size)
        if bool(mask.all()):
            return self._call(tensordict_reset)
        rows = mask.nonzero().squeeze(-1)
        part = self._compute(*(tensordict_reset.get(k)[rows] for k in self.in_keys))
        out = part.new_zeros((tensordict_reset.batch_size[0], *part.shape[1:]))
        out[rows] = part
        tensordict_reset.set(self.out_keys[0], out)
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        like = observation_spec[self.in_keys[0]]
        observation_spec[self.out_keys[0]] = self._out_spec(_batch_shape(observation_spec, self.in_keys[0]), like)
        return observation_spec


class PotentialProbes(_ObservationTransform):
    """Raw potential ``U`` at the probe points (26 by default) -> ``out_key``.

    Args:
        map_size: ``(M_x, M_y)`` for wall repulsion; ``None`` for no walls.
        params: the potential field (:class:`uavrl.world.apf.ApfParams`).
        in_keys: position, heading, goal, obstacle centres, radii, active mask.
        directions_deg, points_per_direction: the probe rays (Figure 5: 5 x 5).
        spacing: distance between probes along a ray, the paper's step length ``l``
            (``make_env`` passes ``WorldParams.step_length``, or its ``probe_spacing``).
        compile: run the probe kernel through ``torch.compile`` (shapes dynamic).
        geodesic: the attraction pays for the geodesic distance to the goal (round
            the circles, :class:`uavrl.world.geodesic.GeodesicFields`) instead of the
            straight line; ``None``: the paper's field. Its memo (Python) runs
            eagerly and hands the kernel the solved fields, so the kernel compiles
            with it too.
    """

    def __init__(
        self,
        map_size: tuple[float, float] | None,
        params: ApfParams | None = None,
        in_keys: Sequence[str] = (
            "position",
            "heading",
            "goal",
            "obstacle_center",
            "obstacle_radius",
            "obstacle_active",
        ),
        out_key: str = "probe_potential",
        directions_deg: Sequence[float] = (-90.0, -45.0, 0.0, 45.0, 90.0),
        points_per_direction: int = 5,
        spacing: float = 1.0,
        compile: bool = False,
        geodesic: GeodesicFields | None = None,
    ) -> None:
        super().__init__(in_keys=list(in_keys), out_keys=[out_key])
        self.map_size = None if map_size is None else (float(map_size[0]), float(map_size[1]))
        self.params = params or ApfParams()
        self.geodesic = geodesic
        self.register_buffer(
            "offsets", probe_offsets(directions_deg, points_per_direction, spacing).float()
        )
        self._kernel: Callable[..., Tensor] = torch.compile(probe_potentials, dynamic=True) if compile else probe_potentials

    @property
    def n_probes(self) -> int:
        return self.offsets.shape[0]

    def _compute(self, pos: Tensor, heading: Tensor, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> Tensor:
        offsets = self.offsets.to(dtype=pos.dtype)
        if self.geodesic is not None:
            lead = pos.shape[:-1]  # flattened into one batch for the memo, as GeodesicFields.distance does
            pos, heading, goal, centers, radii, active = (
                t.reshape(-1, *t.shape[len(lead):]) for t in (pos, heading, goal, centers, radii, active))
            fields, rows = self.geodesic.maps(goal, centers, radii, active)
            out = self._kernel(pos, heading, goal, centers, radii, active, offsets, self.map_size, self.params,
                               field=fields, rows=rows)
            return out.reshape(*lead, -1)
        return self._kernel(pos, heading, goal, centers, radii, active, offsets, self.map_size, self.params)

    def _out_spec(self, batch_shape: torch.Size, like: TensorSpec) -> TensorSpec:
        return Unbounded((*batch_shape, self.n_probes), dtype=like.dtype, device=like.device)


class PotentialFieldNorm(_ObservationTransform):
    """Min-max normalisation of the probe potentials over the probes (eq. 21): [0, 1]."""

    def __init__(self, in_key: str = "probe_potential", out_key: str = "potential_field") -> None:
        super().__init__(in_keys=[in_key], out_keys=[out_key])

    def _compute(self, potentials: Tensor) -> Tensor:
        return minmax_normalise(potentials)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        like = observation_spec[self.in_keys[0]]
        observation_spec[self.out_keys[0]] = Bounded(0.0, 1.0, like.shape, dtype=like.dtype, device=like.device)
        return observation_spec


class NearestObstacle(_ObservationTransform):
    """World coordinates of the nearest obstacle boundary point, walls included."""

    def __init__(
        self,
        map_size: tuple[float, float] | None,
        in_keys: Sequence[str] = ("position", "obstacle_center", "obstacle_radius", "obstacle_active"),
        out_key: str = "nearest_obstacle",
    ) -> None:
        super().__init__(in_keys=list(in_keys), out_keys=[out_key])
        self.map_size = None if map_size is None else (float(map_size[0]), float(map_size[1]))

    def _compute(self, pos: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> Tensor:
        return nearest_obstacle_point(pos, centers, radii, active, self.map_size)

    def _out_spec(self, batch_shape: torch.Size, like: TensorSpec) -> TensorSpec:
        return Unbounded((*batch_shape, 2), dtype=like.dtype, device=like.device)


class RoutePreview(_ObservationTransform):
    """The route ahead: (sin, cos) of the angle from the heading to the point ``distance``
    down the geodesic field (:func:`uavrl.world.geodesic.route_preview`) -> ``out_key`` [N, 2].

    Not the paper's: its 26 probes see the field 5 ahead, where the shortest route's
    next turn may not show yet; this is the field itself ``distance`` along its slope
    (``env.route_preview``). ``geodesic``: the fields the env's probes read (the same
    memo, so no map is solved twice). ``compile``: run the descent through
    ``torch.compile`` (shapes dynamic; the memo stays eager): its loop of small
    operations is about half of an eager env step's time."""

    def __init__(
        self,
        geodesic: GeodesicFields,
        distance: float,
        in_keys: Sequence[str] = ("position", "heading", "goal", "obstacle_center", "obstacle_radius",
                                  "obstacle_active"),
        out_key: str = "route_preview",
        compile: bool = False,
    ) -> None:
        super().__init__(in_keys=list(in_keys), out_keys=[out_key])
        if not distance > 0:
            raise ValueError(f"route_preview: expected a distance > 0, got {distance!r}")
        self.geodesic, self.distance = geodesic, float(distance)
        self._kernel: Callable[..., Tensor] = torch.compile(route_preview, dynamic=True) if compile else route_preview

    def _compute(self, pos: Tensor, heading: Tensor, goal: Tensor, centers: Tensor, radii: Tensor,
                 active: Tensor) -> Tensor:
        fields, rows = self.geodesic.maps(goal, centers, radii, active)
        return self._kernel(fields, pos, heading, self.geodesic.map_size, self.distance, rows)

    def _out_spec(self, batch_shape: torch.Size, like: TensorSpec) -> TensorSpec:
        return Bounded(-1.0, 1.0, (*batch_shape, 2), dtype=like.dtype, device=like.device)


class BodyFrame(_ObservationTransform):
    """A point in the UAV's body frame, divided by ``scale`` (the map diagonal), in [-1, 1]."""

    def __init__(
        self,
        scale: float,
        point_key: str = "goal",
        out_key: str = "goal_body",
        position_key: str = "position",
        heading_key: str = "heading",
    ) -> None:
        super().__init__(in_keys=[point_key, position_key, heading_key], out_keys=[out_key])
        if not scale > 0:
            raise ValueError(f"scale: expected a number > 0, got {scale!r}")
        self.scale = float(scale)

    def _compute(self, point: Tensor, pos: Tensor, heading: Tensor) -> Tensor:
        return body_frame(point, pos, heading, self.scale)

    def _out_spec(self, batch_shape: torch.Size, like: TensorSpec) -> TensorSpec:
        return Bounded(-1.0, 1.0, (*batch_shape, 2), dtype=like.dtype, device=like.device)


class MapPosition(_ObservationTransform):
    """Eq. 16: ``position / (M_x, M_y)``, clipped to [0, 1].

    Written here rather than as ``ObservationNorm`` + ``ClipTransform`` because
    ``ClipTransform`` declares its bounds widened by an epsilon, and the paper's
    observation has exact bounds.
    """

    def __init__(self, map_size: tuple[float, float], in_key: str = "position", out_key: str = "position_map") -> None:
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self.register_buffer("size", torch.tensor([float(map_size[0]), float(map_size[1])]))

    def _compute(self, pos: Tensor) -> Tensor:
        return (pos / self.size.to(pos.dtype)).clamp(0.0, 1.0)

    def _out_spec(self, batch_shape: torch.Size, like: TensorSpec) -> TensorSpec:
        return Bounded(0.0, 1.0, (*batch_shape, 2), dtype=like.dtype, device=like.device)


class _RewardTerm(Transform):
    """A term added to the reward on ``step``, computed from the step's input and output."""

    def _term(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> Tensor:  # pragma: no cover
        raise NotImplementedError

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        key = self.out_keys[0]
        reward = next_tensordict.get(key)
        next_tensordict.set(key, reward + self._term(tensordict, next_tensordict).to(reward.dtype))
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    forward = _call

    def transform_reward_spec(self, reward_spec: TensorSpec) -> TensorSpec:
        return reward_spec


class PotentialReward(_RewardTerm):
    """Eqs. 23-24: ``reward += (U_t - U_{t+1}) - R_0``.

    ``U`` is ``potential_key[..., index]`` (by default the probe at the UAV's own
    position); ``U_t`` is read from the step's input (the world as it was at t),
    ``U_{t+1}`` from its output. The paper writes ``U_{t+1} - U_t``; the decrease is
    what its text means (paper-spec section 4).
    """

    def __init__(
        self,
        baseline: float = 0.5,
        potential_key: str = "probe_potential",
        index: int | None = 0,
        reward_key: str = "reward",
        scale: float = 1.0,
    ) -> None:
        super().__init__(in_keys=[potential_key], out_keys=[reward_key])
        self.baseline = float(baseline)
        self.index = index
        self.scale = float(scale)

    def _potential(self, td: TensorDictBase) -> Tensor:
        u = td.get(self.in_keys[0])
        return u[..., self.index : self.index + 1] if self.index is not None else u

    def _term(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> Tensor:
        return self.scale * (self._potential(tensordict) - self._potential(next_tensordict)) - self.baseline


class TurnPenalty(_RewardTerm):
    """An optional smoothness term: ``reward -= coef * |action|`` (not in the paper).

    Nothing in the paper's reward discourages chattering between left and right;
    this charges every step for the turn it commanded.
    """

    def __init__(self, coef: float, action_key: str = "action", reward_key: str = "reward") -> None:
        super().__init__(in_keys=[action_key], out_keys=[reward_key])
        if coef < 0:
            raise ValueError(f"coef: expected a number >= 0, got {coef!r}")
        self.coef = float(coef)

    def _term(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> Tensor:
        return -self.coef * tensordict.get(self.in_keys[0]).clamp(-1.0, 1.0).abs().sum(-1, keepdim=True)


class PotentialShaping(PotentialReward):
    """Potential-based shaping (Ng et al. 1999): ``reward += gamma * Phi(s') - Phi(s) - R_0``.

    An alternative to :class:`PotentialReward` (not the paper's form). ``Phi = -scale * U``
    at the UAV's position and ``Phi`` of a terminal state is 0, so the discounted sum
    of the shaping telescopes to ``-Phi(s_0)`` whatever the route: the optimal policy
    is that of the sparse reward plus the step cost ``R_0`` (the shortest safe route),
    while the potential still guides exploration. Use the learner's own ``gamma``.
    """

    def __init__(self, gamma: float, baseline: float = 0.5, done_key: str = "terminated", **kwargs) -> None:
        super().__init__(baseline=baseline, **kwargs)
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma: expected a number in (0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        self.done_key = done_key

    def _term(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> Tensor:
        u_next = self._potential(next_tensordict)
        alive = (~next_tensordict.get(self.done_key)).to(u_next.dtype)
        return self.scale * (self._potential(tensordict) - self.gamma * alive * u_next) - self.baseline


class GeodesicProgress(_RewardTerm):
    """``reward += scale * (D(p_t) - D(p_{t+1})) - R_0``, ``D`` the geodesic distance to
    the goal around the active circles (:mod:`uavrl.world.geodesic`), not the paper's form.

    The paper's ``U_t - U_{t+1}`` pays for flying down the potential field; a greedy
    policy on it goes straight at the goal and round a circle only once its repulsion
    is felt, and dithers where attraction and repulsion balance. The decrease of the
    geodesic distance is largest along the shortest route (keeping ``margin`` from the
    circles), so the same greedy policy flies that. ``scale`` defaults to the slope of
    the paper's attraction (``k_att / 2``), so in open space the two rewards agree.

    The field is a grid per map (:class:`uavrl.world.geodesic.GeodesicFields`: solved once
    per goal and set of circles, an emergent circle appearing making a new one); it is
    a cache, not state: the transform reads everything it needs from the tensordict, so
    resumes and batches indexed apart (evaluation's compaction) are served right.
    ``geodesic`` shares one memo with :class:`PotentialProbes` when both use it. TorchRL
    has no reward transform of this kind.
    """

    def __init__(
        self,
        map_size: tuple[float, float],
        baseline: float = 0.5,
        scale: float = 1.0,
        cells: int = GEODESIC_CELLS,
        margin: float = 5.0,
        band_cost: float = GEODESIC_BAND_COST,
        reward_key: str = "reward",
        geodesic: GeodesicFields | None = None,
    ) -> None:
        super().__init__(in_keys=["position", "goal", "obstacle_center", "obstacle_radius", "obstacle_active"],
                         out_keys=[reward_key])
        self.baseline, self.scale = float(baseline), float(scale)
        self.geodesic = geodesic or GeodesicFields(map_size, cells, margin, band_cost)

    def fields(self, td: TensorDictBase) -> Tensor:
        """The geodesic fields [B, nx, ny] of ``td``'s rows (a flat batch)."""
        return self.geodesic.fields(*(td.get(k) for k in self.in_keys[1:]))

    def distance(self, td: TensorDictBase, world: TensorDictBase | None = None) -> Tensor:
        """``D`` at ``td``'s positions, [*batch, 1], on the map of ``world`` (default ``td``)."""
        world = td if world is None else world
        pos = td.get("position")
        maps = [world.get(k) for k in self.in_keys[1:]]
        lead = pos.shape[:-1]
        flat = [m.reshape(-1, *m.shape[len(lead):]) for m in maps]
        return self.geodesic.distance(pos.reshape(-1, 2), *flat).reshape(*lead, 1)

    def _term(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> Tensor:
        # One field for both ends of the step: the world after it (a circle that appears
        # on this step is in it), so the difference never jumps.
        d0 = self.distance(tensordict, next_tensordict)
        return self.scale * (d0 - self.distance(next_tensordict)) - self.baseline


class PreviousAction(Transform):
    """Keeps the last action as the observation key ``out_key`` (zeros after a reset).

    The state that :class:`ActionRatePenalty` charges against, and, with
    ``make_env(observe_previous_action=True)``, a 34th observation number. TorchRL
    has no transform that carries the last action as state, hence this one.
    """

    def __init__(self, action_dim: int = 1, action_key: str = "action", out_key: str = "prev_action") -> None:
        super().__init__(in_keys=[action_key], out_keys=[out_key])
        self.action_dim = int(action_dim)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        ref = next_tensordict.get("position")
        action = tensordict.get(self.in_keys[0]).clamp(-1.0, 1.0)
        next_tensordict.set(self.out_keys[0], action.to(ref.dtype))
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    forward = _call

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        ref = tensordict_reset.get("position")
        tensordict_reset.set(self.out_keys[0], ref.new_zeros((*ref.shape[:-1], self.action_dim)))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        ref = observation_spec["position"]
        observation_spec[self.out_keys[0]] = Bounded(
            -1.0, 1.0, (*ref.shape[:-1], self.action_dim), dtype=ref.dtype, device=ref.device
        )
        return observation_spec


class ActionRatePenalty(_RewardTerm):
    """``reward -= coef * |a_t - a_{t-1}|^power`` (not in the paper): charges changes of the turn.

    Unlike :class:`TurnPenalty`, a steady turn costs nothing; what it charges is the
    left-right alternation. ``a_{t-1}`` is ``prev_key`` of the step's input, kept by
    :class:`PreviousAction` (``make_env`` adds both). At ``power`` 1 a turn up to a
    peak and back costs twice the peak however slowly it ramps, so the cheapest turn
    is long and shallow; at 2 a ramp of many small changes costs almost nothing and
    the chatter (changes near 1 or more) the most.
    """

    def __init__(self, coef: float, action_key: str = "action", prev_key: str = "prev_action", reward_key: str = "reward",
                 power: float = 1.0) -> None:
        super().__init__(in_keys=[action_key, prev_key], out_keys=[reward_key])
        if coef < 0:
            raise ValueError(f"coef: expected a number >= 0, got {coef!r}")
        if not power >= 1:
            raise ValueError(f"power: expected a number >= 1, got {power!r}")
        self.coef, self.power = float(coef), float(power)

    def _term(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> Tensor:
        action = tensordict.get(self.in_keys[0]).clamp(-1.0, 1.0)
        prev = tensordict.get(self.in_keys[1]).to(action.dtype)
        change = (action - prev).abs()
        return -self.coef * (change if self.power == 1 else change.pow(self.power)).sum(-1, keepdim=True)


class CatBoundedTensors(CatTensors):
    """``CatTensors`` that keeps the parts' bounds.

    TorchRL's ``CatTensors`` declares its output ``Unbounded``; the paper's
    observation has exact per-element ranges, so when every part is ``Bounded``
    the output spec is ``Bounded`` with the concatenated lows and highs. Order is
    the order of ``in_keys`` (no sorting).
    """

    def __init__(self, in_keys: Sequence[str], out_key: str = "observation", del_keys: bool = True) -> None:
        super().__init__(in_keys=list(in_keys), out_key=out_key, del_keys=del_keys, sort=False)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parts = [observation_spec[k].clone() for k in self.in_keys]
        observation_spec = super().transform_observation_spec(observation_spec)
        if all(isinstance(p, Bounded) for p in parts):
            out = observation_spec[self.out_keys[0]]
            low = torch.cat([p.space.low.expand(p.shape) for p in parts], self.dim)
            high = torch.cat([p.space.high.expand(p.shape) for p in parts], self.dim)
            observation_spec[self.out_keys[0]] = Bounded(low, high, out.shape, dtype=out.dtype, device=out.device)
        return observation_spec
