"""``make_env``: the world plus the APF transforms, giving the paper's 33-number observation."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torchrl.envs import Compose, ExcludeTransform, TransformedEnv

from uavrl.world.apf import ApfParams
from uavrl.world.env import UAVWorldEnv, WorldParams
from uavrl.world.geodesic import GeodesicFields
from uavrl.world.scenarios import Scenario
from uavrl.world.transforms import (
    ActionRatePenalty,
    BodyFrame,
    CatBoundedTensors,
    GeodesicProgress,
    MapPosition,
    NearestObstacle,
    PotentialFieldNorm,
    PotentialProbes,
    PotentialReward,
    PotentialShaping,
    PreviousAction,
    RoutePreview,
    TurnPenalty,
)

__all__ = [
    "ATTRACTIONS", "CRITIC_PREVIEW_KEY", "OBSERVATION_LAYOUT", "OBSERVATION_SIZE", "SHAPINGS", "make_env", "apf_transforms",
    "observation_size",
]

#: The 33 numbers of ``"observation"``, in order: (name, slice, low, high).
OBSERVATION_LAYOUT: tuple[tuple[str, slice, float, float], ...] = (
    ("goal_body", slice(0, 2), -1.0, 1.0),  # P'_g
    ("obstacle_body", slice(2, 4), -1.0, 1.0),  # P'_o
    ("position_map", slice(4, 6), 0.0, 1.0),  # P'_a
    ("range_used", slice(6, 7), 0.0, 1.0),  # L'
    ("potential_field", slice(7, 33), 0.0, 1.0),  # U'_f
)
OBSERVATION_SIZE = 33
#: With ``observe_previous_action``, the 34th number: the last action, in [-1, 1].
PREVIOUS_ACTION = ("prev_action", slice(33, 34), -1.0, 1.0)
#: With ``route_preview``, the last two numbers: (sin, cos) of the angle to the point that
#: far down the geodesic field (after the previous action when it is observed).
ROUTE_PREVIEW = ("route_preview", 2, -1.0, 1.0)


def observation_size(observe_previous_action: bool = False, route_preview: float = 0.0) -> int:
    """The length of ``"observation"``: 33, plus 1 with the previous action, plus 2 with
    the route preview."""
    return OBSERVATION_SIZE + int(bool(observe_previous_action)) + (ROUTE_PREVIEW[1] if route_preview else 0)


#: The per-step potential rewards ``make_env`` offers (``shaping=``).
SHAPINGS = ("paper", "potential", "geodesic")
#: What the field's attraction pays for (``attraction=``): the straight-line distance
#: to the goal (the paper's, eq. 12) or the distance round the circles.
ATTRACTIONS = ("paper", "geodesic")
#: The key of the critic's privileged route preview (``critic_preview`` > 0).
CRITIC_PREVIEW_KEY = "critic_preview"


def apf_transforms(
    map_size: tuple[float, float],
    apf: ApfParams | None = None,
    reward_baseline: float = 0.5,
    compile_probes: bool = False,
    keep_parts: bool = False,
    *,
    probe_spacing: float = 1.0,
    shaping: str = "paper",
    shaping_gamma: float = 0.99,
    previous_action: str = "none",
    attraction: str = "paper",
    geodesic_margin: float = 5.0,
    geodesic: GeodesicFields | None = None,
    geodesic_solver: str = "stencil",
    route_preview: float = 0.0,
    critic_preview: float = 0.0,
) -> Compose:
    """The paper's transform stack for a world of ``map_size``.

    ``probe_spacing`` is the distance between probes along each direction: the
    paper's step length ``l`` (``make_env`` passes ``WorldParams.step_length``, or its
    own ``probe_spacing``).
    ``shaping`` is ``"paper"`` (eqs. 23-24, :class:`PotentialReward`),
    ``"potential"`` (:class:`PotentialShaping` with ``shaping_gamma``) or
    ``"geodesic"`` (:class:`GeodesicProgress`: the decrease of the distance to the
    goal around the circles).
    ``previous_action``: ``"none"``, ``"state"`` (kept as ``"prev_action"`` for an
    action-rate penalty) or ``"observe"`` (also the observation's 34th number).
    ``attraction``: ``"paper"`` (eq. 12 on the straight-line distance) or
    ``"geodesic"`` (eq. 12 on the distance round the circles: the field, and so the
    observation's 26 numbers and the paper's reward, slope down the shortest route).
    ``geodesic_margin``: the clearance that distance keeps from each circle where it can.
    ``geodesic_solver``: how it is solved (:data:`uavrl.world.geodesic.GEODESIC_SOLVERS`).
    ``geodesic``: the solved fields to use and add to (one made here if None), so that
    envs flying the same maps again do not solve them again.
    ``route_preview``: a distance > 0 appends (sin, cos) of the angle to the point that
    far down the geodesic field (:class:`uavrl.world.transforms.RoutePreview`); 0: none, the
    paper's observation. Needs ``attraction='geodesic'``.
    ``critic_preview``: a distance > 0 writes the same two numbers at that distance to
    ``"critic_preview"``, beside the observation, not in it: a privileged input for a
    critic in training (asymmetric actor-critic), which the policy never reads.
    """
    if shaping not in SHAPINGS:
        raise ValueError(f"shaping: expected one of {list(SHAPINGS)}, got {shaping!r}")
    if attraction not in ATTRACTIONS:
        raise ValueError(f"attraction: expected one of {list(ATTRACTIONS)}, got {attraction!r}")
    if not (isinstance(critic_preview, (int, float)) and critic_preview >= 0):
        raise ValueError(f"critic_preview: expected a distance >= 0, got {critic_preview!r}")
    if attraction != "geodesic" and shaping != "geodesic" and not critic_preview:
        geodesic = None
    elif geodesic is None:
        geodesic = GeodesicFields(map_size, margin=geodesic_margin, solver=geodesic_solver)
    elif (geodesic.map_size != (float(map_size[0]), float(map_size[1])) or geodesic.margin != float(geodesic_margin)
          or geodesic.solver != geodesic_solver):
        raise ValueError(f"geodesic: fields of a {geodesic.map_size} map with margin {geodesic.margin} by the "
                         f"{geodesic.solver!r} solver, but this env's map is {tuple(map_size)}, its geodesic_margin "
                         f"{geodesic_margin} and its geodesic_solver {geodesic_solver!r}")
    if not (isinstance(route_preview, (int, float)) and route_preview >= 0):
        raise ValueError(f"route_preview: expected a distance >= 0, got {route_preview!r}")
    if route_preview and attraction != "geodesic":
        raise ValueError("route_preview: the preview descends the geodesic field; it needs attraction='geodesic'")
    diagonal = math.hypot(*map_size)
    parts = [name for name, *_ in OBSERVATION_LAYOUT]
    if previous_action not in ("none", "state", "observe"):
        raise ValueError(f"previous_action: expected 'none', 'state' or 'observe', got {previous_action!r}")
    carry = [PreviousAction()] if previous_action != "none" else []
    if previous_action == "observe":
        parts.append(PREVIOUS_ACTION[0])
    preview = [RoutePreview(geodesic, route_preview, compile=compile_probes)] if route_preview else []
    if preview:
        parts.append(ROUTE_PREVIEW[0])
    if critic_preview:  # after the observation's own preview: a key of its own, never concatenated
        preview.append(RoutePreview(geodesic, critic_preview, out_key=CRITIC_PREVIEW_KEY, compile=compile_probes))
    return Compose(
        *carry,
        PotentialProbes(map_size, apf, spacing=probe_spacing, compile=compile_probes,
                        geodesic=geodesic if attraction == "geodesic" else None),
        _potential_reward(shaping, map_size, apf or ApfParams(), reward_baseline, shaping_gamma, geodesic),
        PotentialFieldNorm(),
        NearestObstacle(map_size),
        BodyFrame(diagonal, point_key="goal", out_key="goal_body"),
        BodyFrame(diagonal, point_key="nearest_obstacle", out_key="obstacle_body"),
        MapPosition(map_size),
        *preview,
        *_concatenate(parts, keep_parts, keep=(PREVIOUS_ACTION[0],) if previous_action == "observe" else ()),
    )


def _potential_reward(shaping: str, map_size: tuple[float, float], apf: ApfParams, baseline: float, gamma: float,
                      geodesic: GeodesicFields | None):
    if shaping == "paper":
        return PotentialReward(baseline=baseline)
    if shaping == "potential":
        return PotentialShaping(gamma, baseline=baseline)
    return GeodesicProgress(map_size, baseline=baseline, scale=apf.k_att / 2, geodesic=geodesic)


def _concatenate(parts: list[str], keep_parts: bool, keep: tuple[str, ...]) -> list:
    """The observation from its parts; the parts are dropped unless ``keep_parts``,
    except ``keep`` (state that the next step reads, such as the previous action)."""
    if keep_parts or not keep:
        return [CatBoundedTensors(parts, out_key="observation", del_keys=not keep_parts)]
    drop = [p for p in parts if p not in keep]
    return [CatBoundedTensors(parts, out_key="observation", del_keys=False), ExcludeTransform(*drop)]


def make_env(
    scenario: str | Scenario | Mapping[str, Any] = "train_open",
    batch_size: int | Sequence[int] | torch.Size = 1,
    device: str | torch.device = "cpu",
    *,
    seed: int | None = None,
    apf: ApfParams | Mapping[str, Any] | None = None,
    world: WorldParams | Mapping[str, Any] | None = None,
    reward_baseline: float = 0.5,
    compile_probes: bool = False,
    keep_parts: bool = False,
    turn_penalty: float = 0.0,
    action_rate_penalty: float = 0.0,
    action_rate_power: float = 1.0,
    shaping: str = "paper",
    shaping_gamma: float = 0.99,
    observe_previous_action: bool = False,
    attraction: str = "paper",
    geodesic_margin: float = 5.0,
    geodesic: GeodesicFields | None = None,
    probe_spacing: float | None = None,
    geodesic_solver: str = "stencil",
    route_preview: float = 0.0,
    critic_preview: float = 0.0,
) -> TransformedEnv:
    """The batched world with the APF transforms: ``"observation"`` is the paper's 33 numbers.

    Args:
        scenario: a paper scenario name, a :class:`~uavrl.world.scenarios.Scenario`, a
            mapping in the YAML form, or a path to a YAML file.
        batch_size: number of UAVs stepped at once: ``N`` or TorchRL's ``[N]``.
        device: where every tensor lives.
        seed: seed of the env's own generator.
        apf: potential-field parameters (an ``ApfParams`` or its fields as a mapping).
        world: vehicle and episode constants (a ``WorldParams`` or a mapping); its
            ``step_length`` is also the probes' spacing unless ``probe_spacing``.
        reward_baseline: ``R_0``, subtracted every step.
        compile_probes: run the probe-potential and route-preview kernels through
            ``torch.compile`` (the geodesic memo stays eager).
        keep_parts: keep the observation's parts (``goal_body``...) beside it.
        turn_penalty: ``reward -= turn_penalty * |a|`` each step (0: the paper's reward).
        action_rate_penalty: ``reward -= c * |a_t - a_{t-1}|^p`` each step, with
            ``a_{t-1}`` kept as ``"prev_action"`` (0: the paper's reward).
        action_rate_power: ``p`` (1: the change's size; 2: its square, which charges
            the left-right chatter and barely a turn ramped up over a few steps).
        observe_previous_action: append ``a_{t-1}`` to the observation (34 numbers;
            False: the paper's 33).
        shaping: ``"paper"`` (``U_t - U_{t+1} - R_0``), ``"potential"``
            (``U_t - shaping_gamma * U_{t+1} - R_0``, policy-invariant shaping) or
            ``"geodesic"`` (``D_t - D_{t+1} - R_0``, ``D`` the distance to the goal
            around the circles: shortest routes, :mod:`uavrl.world.geodesic`).
        attraction: ``"paper"`` (the field attracts by the straight-line distance,
            eq. 12) or ``"geodesic"`` (by the distance round the circles, keeping 5
            from them: the observation's field and the paper's reward then slope down
            the shortest route; :class:`uavrl.world.geodesic.GeodesicFields`).
        geodesic_margin: the clearance the geodesic distance (of ``attraction`` or
            ``shaping``) keeps from each circle where it can.
        geodesic: the solved geodesic fields to reuse and add to (a new, empty one if
            None): an env over maps that an earlier env flew solves none of them again.
        probe_spacing: distance between the field's probes along each of their five
            rays (None: the world's step length, the paper's).
        geodesic_solver: how the geodesic distance is solved: ``"stencil"`` (a grid
            relaxation) or ``"tangent"`` (exact routes round the circles).
        route_preview: append (sin, cos) of the angle from the heading to the point this
            far down the geodesic field (two numbers, last; 0: none, the paper's form).
        critic_preview: the same two numbers at this distance under ``"critic_preview"``,
            not in the observation: a critic's privileged input in training (0: none).
    """
    if isinstance(apf, Mapping):
        apf = ApfParams(**apf)
    if isinstance(world, Mapping):
        world = WorldParams(**world)
    base = UAVWorldEnv(scenario, batch_size=batch_size, device=device, params=world, seed=seed)
    spacing = base.params.step_length if probe_spacing is None else float(probe_spacing)
    env = TransformedEnv(
        base,
        apf_transforms(
            base.size, apf, reward_baseline, compile_probes, keep_parts,
            probe_spacing=spacing, shaping=shaping, shaping_gamma=shaping_gamma,
            previous_action="observe" if observe_previous_action else ("state" if action_rate_penalty > 0 else "none"),
            attraction=attraction, geodesic_margin=geodesic_margin, geodesic=geodesic,
            geodesic_solver=geodesic_solver, route_preview=route_preview, critic_preview=critic_preview,
        ),
    )
    if turn_penalty > 0:
        env.append_transform(TurnPenalty(turn_penalty))
    if action_rate_penalty > 0:
        env.append_transform(ActionRatePenalty(action_rate_penalty, power=action_rate_power))
    return env
