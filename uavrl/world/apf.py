"""The artificial potential field (paper eqs. 11-15), as pure batched torch functions.

Every function broadcasts over any leading shape. The convention for the total
potential is::

    points   [..., P, 2]   where the potential is evaluated
    goal     [..., 2]      one goal per leading index
    centers  [..., K, 2]   obstacles, padded to K
    radii    [..., K]
    active   [..., K]      bool: the obstacle exists and has appeared

so a batch of ``N`` UAVs with 26 probe points each passes ``points [N, 26, 2]``.
Distances to obstacles are *signed* distances to the boundary (negative inside),
so a probe inside an obstacle sees a large potential (paper-spec section 8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

__all__ = [
    "ApfParams",
    "attractive_improved",
    "attractive_classic",
    "repulsive_improved",
    "repulsive_classic",
    "circle_distance",
    "wall_distance",
    "total_potential",
]

#: The classic repulsion's floor on the distance (eq. 13 divides by it).
CLASSIC_MIN_DISTANCE = 1e-3


@dataclass(frozen=True)
class ApfParams:
    """Parameters of the potential field (paper section "Parameter settings").

    ``attractive`` / ``repulsive`` choose the improved forms (eqs. 12, 14, the
    defaults) or the classic ones (eqs. 11, 13) for ablations.
    """

    k_att: float = 2.0
    alpha_rep: float = 0.2
    beta_rep: float = 0.24
    rho0: float = 15.0
    k_rep: float = 1.0
    attractive: Literal["improved", "classic"] = "improved"
    repulsive: Literal["improved", "classic"] = "improved"
    walls: bool = True

    def __post_init__(self) -> None:
        if self.attractive not in ("improved", "classic"):
            raise ValueError(f"attractive: expected 'improved' or 'classic', got {self.attractive!r}")
        if self.repulsive not in ("improved", "classic"):
            raise ValueError(f"repulsive: expected 'improved' or 'classic', got {self.repulsive!r}")
        for name in ("k_att", "alpha_rep", "beta_rep", "rho0", "k_rep"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected a number > 0, got {getattr(self, name)!r}")


def attractive_improved(distance: Tensor, k_att: float = 2.0) -> Tensor:
    """Eq. 12: ``U_att = 1/2 k_att rho`` (linear in the distance to the goal)."""
    return 0.5 * k_att * distance


def attractive_classic(distance: Tensor, k_att: float = 2.0) -> Tensor:
    """Eq. 11: ``U_att = 1/2 k_att rho^2``."""
    return 0.5 * k_att * distance.square()


def repulsive_improved(
    rho: Tensor, alpha_rep: float = 0.2, beta_rep: float = 0.24, rho0: float = 15.0
) -> Tensor:
    """Eq. 14: ``alpha exp(-beta (rho - rho0))`` for ``rho <= rho0``, else 0.

    ``rho`` is the signed distance to the obstacle boundary. The step from
    ``alpha`` to 0 at ``rho0`` is the paper's own.
    """
    value = torch.exp(rho.sub(rho0).mul_(-beta_rep)).mul_(alpha_rep)
    return value.masked_fill_(rho > rho0, 0.0)


def repulsive_classic(
    rho: Tensor, k_rep: float = 1.0, rho0: float = 15.0, min_distance: float = 1e-3
) -> Tensor:
    """Eq. 13: ``1/2 k_rep (1/rho - 1/rho0)^2`` for ``rho <= rho0``, else 0.

    The classic form is infinite on the boundary; ``rho`` is clamped to
    ``min_distance`` so that points on or inside an obstacle stay finite.
    """
    safe = rho.clamp_min(min_distance)
    value = 0.5 * k_rep * (1.0 / safe - 1.0 / rho0).square()
    return value.masked_fill_(rho > rho0, 0.0)


def circle_distance(points: Tensor, centers: Tensor, radii: Tensor) -> Tensor:
    """Signed distance from ``points [..., P, 2]`` to circles ``[..., K]``: ``[..., P, K]``."""
    dx = points[..., :, None, 0] - centers[..., None, :, 0]
    dy = points[..., :, None, 1] - centers[..., None, :, 1]
    return torch.hypot(dx, dy) - radii.unsqueeze(-2)


def wall_distance(points: Tensor, size: tuple[float, float]) -> Tensor:
    """Signed distance from ``points [..., 2]`` to the four walls: ``[..., 4]``.

    Order: ``x``, ``M_x - x``, ``y``, ``M_y - y`` (negative outside the map).
    """
    x, y = points[..., 0], points[..., 1]
    return torch.stack((x, size[0] - x, y, size[1] - y), dim=-1)


def _repulsive(rho: Tensor, params: ApfParams) -> Tensor:
    if params.repulsive == "improved":
        return repulsive_improved(rho, params.alpha_rep, params.beta_rep, params.rho0)
    return repulsive_classic(rho, params.k_rep, params.rho0, CLASSIC_MIN_DISTANCE)


def total_potential(
    points: Tensor,
    goal: Tensor,
    centers: Tensor,
    radii: Tensor,
    active: Tensor,
    size: tuple[float, float] | None,
    params: ApfParams = ApfParams(),  # noqa: B008 - frozen dataclass, safe default
    goal_distance: Tensor | None = None,
) -> Tensor:
    """Eq. 15: attractive plus the repulsion of every active obstacle and wall.

    Returns ``[..., P]``. ``size`` is the map ``(M_x, M_y)``; walls repel when
    ``params.walls`` is true and ``size`` is given. ``goal_distance`` [..., P], when
    given, is the distance the attraction pays for instead of the straight line (the
    geodesic one, :class:`uavrl.world.geodesic.GeodesicFields`).
    """
    if goal_distance is None:
        goal_distance = torch.hypot(
            points[..., 0] - goal[..., None, 0], points[..., 1] - goal[..., None, 1]
        )
    if params.attractive == "improved":
        potential = attractive_improved(goal_distance, params.k_att)
    else:
        potential = attractive_classic(goal_distance, params.k_att)
    if centers.shape[-2] > 0:
        # An absent obstacle gets radius -inf, so its distance is +inf and it
        # repels with exactly 0; masking the [..., K] radii is cheaper than
        # masking the [..., P, K] potentials.
        radii = torch.where(active, radii, torch.full_like(radii, -math.inf))
        potential = potential + _repulsive(circle_distance(points, centers, radii), params).sum(-1)
    if params.walls and size is not None:
        potential = potential + _repulsive(wall_distance(points, size), params).sum(-1)
    return potential
