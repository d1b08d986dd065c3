"""``make_env``: the world plus the APF transforms, giving the paper's 33-number observation."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torchrl.envs import Compose, TransformedEnv

from uavrl.apf import ApfParams
from uavrl.env import UAVWorldEnv, WorldParams
from uavrl.scenarios import Scenario
from uavrl.transforms import (
    BodyFrame,
    CatBoundedTensors,
    MapPosition,
    NearestObstacle,
    PotentialFieldNorm,
    PotentialProbes,
    PotentialReward,
    TurnPenalty,
)

__all__ = ["OBSERVATION_LAYOUT", "OBSERVATION_SIZE", "make_env", "apf_transforms"]

#: The 33 numbers of ``"observation"``, in order: (name, slice, low, high).
OBSERVATION_LAYOUT: tuple[tuple[str, slice, float, float], ...] = (
    ("goal_body", slice(0, 2), -1.0, 1.0),  # P'_g
    ("obstacle_body", slice(2, 4), -1.0, 1.0),  # P'_o
    ("position_map", slice(4, 6), 0.0, 1.0),  # P'_a
    ("range_used", slice(6, 7), 0.0, 1.0),  # L'
    ("potential_field", slice(7, 33), 0.0, 1.0),  # U'_f
)
OBSERVATION_SIZE = 33


def apf_transforms(
    map_size: tuple[float, float],
    apf: ApfParams | None = None,
    reward_baseline: float = 0.5,
    compile_probes: bool = False,
    keep_parts: bool = False,
    *,
    probe_spacing: float = 1.0,
) -> Compose:
    """The paper's transform stack for a world of ``map_size``.

    ``probe_spacing`` is the distance between probes along each direction: the
    paper's step length ``l`` (``make_env`` passes ``WorldParams.step_length``).
    """
    diagonal = math.hypot(*map_size)
    parts = [name for name, *_ in OBSERVATION_LAYOUT]
    return Compose(
        PotentialProbes(map_size, apf, spacing=probe_spacing, compile=compile_probes),
        PotentialReward(baseline=reward_baseline),
        PotentialFieldNorm(),
        NearestObstacle(map_size),
        BodyFrame(diagonal, point_key="goal", out_key="goal_body"),
        BodyFrame(diagonal, point_key="nearest_obstacle", out_key="obstacle_body"),
        MapPosition(map_size),
        CatBoundedTensors(parts, out_key="observation", del_keys=not keep_parts),
    )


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
) -> TransformedEnv:
    """The batched world with the APF transforms: ``"observation"`` is the paper's 33 numbers.

    Args:
        scenario: a paper scenario name, a :class:`~uavrl.scenarios.Scenario`, a
            mapping in the YAML form, or a path to a YAML file.
        batch_size: number of UAVs stepped at once: ``N`` or TorchRL's ``[N]``.
        device: where every tensor lives.
        seed: seed of the env's own generator.
        apf: potential-field parameters (an ``ApfParams`` or its fields as a mapping).
        world: vehicle and episode constants (a ``WorldParams`` or a mapping); its
            ``step_length`` is also the probes' spacing.
        reward_baseline: ``R_0``, subtracted every step.
        compile_probes: run the probe-potential kernel through ``torch.compile``.
        keep_parts: keep the observation's parts (``goal_body``...) beside it.
        turn_penalty: ``reward -= turn_penalty * |a|`` each step (0: the paper's reward).
    """
    if isinstance(apf, Mapping):
        apf = ApfParams(**apf)
    if isinstance(world, Mapping):
        world = WorldParams(**world)
    base = UAVWorldEnv(scenario, batch_size=batch_size, device=device, params=world, seed=seed)
    env = TransformedEnv(
        base,
        apf_transforms(
            base.size, apf, reward_baseline, compile_probes, keep_parts,
            probe_spacing=base.params.step_length,
        ),
    )
    if turn_penalty > 0:
        env.append_transform(TurnPenalty(turn_penalty))
    return env
