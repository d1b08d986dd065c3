"""``UAVWorldEnv``: the batched 2D world of the paper, as a TorchRL ``EnvBase``.

The world knows kinematics, collisions and termination; its reward is sparse
(arrival bonus, failure penalty). The paper's improvements (potential-field
probes, body-frame positions, normalisation, potential-difference reward) are the
transforms of :mod:`uavrl.world.transforms`, stacked by :func:`uavrl.make_env`.

``_step`` is stateless in the manner of TorchRL's Pendulum tutorial: the whole
state travels in the tensordict (``state_spec``), the env keeps only constants and
its random generator.

=====================  ===========  ==========================================
key                    shape        meaning
=====================  ===========  ==========================================
``position``           [N, 2]       UAV position in map units
``heading``            [N, 1]       heading, radians CCW from +x, in [-pi, pi)
``goal``               [N, 2]       target centre
``obstacle_center``    [N, K, 2]    circles, padded to K (K >= 1)
``obstacle_radius``    [N, K]
``obstacle_appear_at`` [N, K]       int64 step from which the circle exists
                                    (0: always; padding: never)
``obstacle_active``    [N, K]       bool, ``appear_at <= steps``
``steps``              [N, 1]       int64 steps flown this episode
``range_used``         [N, 1]       ``steps * l / L_max`` in [0, 1] (eq. 20)
``outcome``            [N, 1]       int64: 0 flying, 1 success, 2 crash,
                                    3 range exceeded (:data:`OUTCOME`)
``action``             [N, 1]       turn command in [-1, 1] (x 15 deg)
``reward``             [N, 1]       +R_ar on success, R_de on crash or range
                                    exceeded, else 0
``done``/``terminated`` [N, 1]      episode over (never ``truncated``)
=====================  ===========  ==========================================
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from uavrl.world.physics import OUTCOME, crashed, fly, outcome_of, reached, wrap_angle
from uavrl.world.scenarios import (
    Scenario,
    _free_target_points,
    resolve_scenario,
    sample_obstacles,
    sample_targets,
)

__all__ = ["WorldParams", "UAVWorldEnv", "NEVER", "batch_count"]

#: ``obstacle_appear_at`` of padding slots: they never appear.
NEVER = torch.iinfo(torch.int64).max


@dataclass(frozen=True)
class WorldParams:
    """Vehicle and episode constants (paper-spec sections 1 and 4)."""

    step_length: float = 1.0
    turn_limit_deg: float = 15.0
    max_steps: int = 800
    arrival_reward: float = 100.0
    failure_reward: float = -100.0

    def __post_init__(self) -> None:
        if not self.step_length > 0:
            raise ValueError(f"step_length: expected a number > 0, got {self.step_length!r}")
        if not 0 < self.turn_limit_deg <= 180:
            raise ValueError(f"turn_limit_deg: expected a number in (0, 180], got {self.turn_limit_deg!r}")
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ValueError(f"max_steps: expected an integer >= 1, got {self.max_steps!r}")

    @property
    def max_range(self) -> float:
        """``L_max = max_steps * l``."""
        return self.max_steps * self.step_length


def batch_count(batch_size: int | Sequence[int] | torch.Size) -> int:
    """``N`` from ``N``, ``[N]``, ``(N,)`` or ``torch.Size([N])`` (TorchRL's form); ``N >= 1``."""
    n = batch_size[0] if isinstance(batch_size, (list, tuple)) and len(batch_size) == 1 else batch_size
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ValueError(f"batch_size: expected an integer >= 1, got {batch_size!r}")
    return int(n)


class UAVWorldEnv(EnvBase):
    """N fixed-wing UAVs flying one scenario at once (see the module docstring).

    ``batch_size`` is ``N`` or TorchRL's ``[N]``. A reset that cannot place every
    random circle of a row (a crowded map) leaves it out, and one whose random
    target finds no free point in its draws takes a free point of a precomputed
    grid; either is reported once per env with a ``RuntimeWarning``.
    """

    batch_locked = True

    def __init__(
        self,
        scenario: str | Scenario | dict[str, Any] = "train_open",
        batch_size: int | Sequence[int] | torch.Size = 1,
        device: str | torch.device = "cpu",
        params: WorldParams | None = None,
        seed: int | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([batch_count(batch_size)]))
        self.scenario = resolve_scenario(scenario)
        self.params = params or WorldParams()
        self.dtype = dtype
        s = self.scenario
        self.size = (float(s.size[0]), float(s.size[1]))
        self.turn_limit = math.radians(self.params.turn_limit_deg)
        self.n_fixed = len(s.obstacles)
        self.n_obstacles = max(1, s.max_obstacles)
        f = dict(dtype=dtype, device=self.device)
        # Fixed obstacles, padded to K with slots that never appear.
        centers = torch.zeros(self.n_obstacles, 2, **f)
        radii = torch.ones(self.n_obstacles, **f)
        appear = torch.full((self.n_obstacles,), NEVER, dtype=torch.int64, device=self.device)
        for i, o in enumerate(s.obstacles):
            centers[i] = torch.tensor(o.center, **f)
            radii[i] = o.radius
            appear[i] = o.appear_at
        self._fixed_center, self._fixed_radius, self._fixed_appear = centers, radii, appear
        self._start_position = torch.tensor(s.start.position, **f)
        self._start_heading = math.radians(s.start.heading_deg)
        self._goal = None if s.target.random else torch.tensor(s.target.position, **f)
        self._warned: set[str] = set()
        self._make_specs()
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    # -- specs, built once -------------------------------------------------
    def _make_specs(self) -> None:
        n, k = self.batch_size[0], self.n_obstacles
        f = dict(dtype=self.dtype, device=self.device)
        b = (n,)
        state = Composite(
            position=Unbounded((*b, 2), **f),
            heading=Bounded(-math.pi, math.pi, (*b, 1), **f),
            goal=Unbounded((*b, 2), **f),
            obstacle_center=Unbounded((*b, k, 2), **f),
            obstacle_radius=Unbounded((*b, k), **f),
            obstacle_appear_at=Unbounded((*b, k), dtype=torch.int64, device=self.device),
            steps=Bounded(0, self.params.max_steps, (*b, 1), dtype=torch.int64, device=self.device),
            shape=b,
            device=self.device,
        )
        # What _step reads is the state; the rest of the observation derives from it.
        self.observation_spec = state.clone().update(
            Composite(
                obstacle_active=Categorical(2, (*b, k), dtype=torch.bool, device=self.device),
                range_used=Bounded(0.0, 1.0, (*b, 1), **f),
                outcome=Categorical(len(OUTCOME), (*b, 1), dtype=torch.int64, device=self.device),
                shape=b,
                device=self.device,
            )
        )
        self.state_spec = state
        self.action_spec = Bounded(-1.0, 1.0, (*b, 1), **f)
        self.reward_spec = Unbounded((*b, 1), **f)
        flag = Categorical(2, (*b, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=b, device=self.device
        )

    # -- seeding -------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.rng = torch.Generator(device=self.device).manual_seed(int(seed))

    # -- reset ---------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        n = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(n)
            rows = mask.nonzero().squeeze(-1)
            full = bool(mask.all())
        else:
            rows, full = None, True
        m = n if full else rows.numel()
        fresh = self._draw_episodes(m)
        if full:
            out = fresh
        else:
            # Only the rows being reset are drawn (the generator advances by
            # theirs alone); EnvBase merges them into the input by the mask.
            out = self._blank()
            out[rows] = fresh
        return out

    def _blank(self) -> TensorDictBase:
        return self.full_observation_spec.zero().update(self.full_done_spec.zero())

    def _draw_episodes(self, m: int) -> TensorDictBase:
        """Fresh start poses, targets and layouts for ``m`` rows."""
        s, gen = self.scenario, self.rng
        f = dict(dtype=self.dtype, device=self.device)
        position = self._start_position.expand(m, 2).clone()
        heading = torch.full((m, 1), self._start_heading, **f)
        if s.start.jitter_radius > 0:
            radius = s.start.jitter_radius * torch.rand(m, 1, generator=gen, **f).sqrt()
            angle = 2 * math.pi * torch.rand(m, 1, generator=gen, **f)
            position = position + radius * torch.cat((angle.cos(), angle.sin()), -1)
        if s.start.jitter_heading_deg > 0:
            spread = math.radians(s.start.jitter_heading_deg)
            heading = heading + (2 * torch.rand(m, 1, generator=gen, **f) - 1) * spread
        heading = wrap_angle(heading)

        # The target first (clear of the fixed obstacles), then the random circles,
        # which keep clear of it, of the fixed obstacles and of each other.
        centers = self._fixed_center.expand(m, -1, -1).clone()
        radii = self._fixed_radius.expand(m, -1).clone()
        appear = self._fixed_appear.expand(m, -1).clone()
        if self._goal is None:
            goal, drawn = sample_targets(centers, radii, appear != NEVER, position, self.size, s.target, gen)
            if not bool(drawn.all()):
                # Rare (a map whose free space is a sliver): a free grid point instead.
                free = _free_target_points(s, 1e-3, 4096).to(**f)
                rows = (~drawn).nonzero().squeeze(-1)
                goal[rows] = free[torch.randint(free.shape[0], (rows.numel(),), generator=gen, device=self.device)]
                self._warn_once(
                    "target",
                    f"{s.name}: target: {rows.numel()} of {m} rows found no free point for their "
                    "random target in their draws and took one of a grid of free points",
                )
        else:
            goal = self._goal.expand(m, 2).clone()
        layout = s.random_obstacles
        if layout is not None:
            k0 = self.n_fixed
            c, r, placed, appear_at = sample_obstacles(
                layout,
                self._start_position.expand(m, 2),
                s.start.jitter_radius,
                self.size,
                gen,
                fixed_centers=self._fixed_center[:k0],
                fixed_radii=self._fixed_radius[:k0],
                goal=goal,
                goal_keepout=s.target.radius + s.target.clearance,
                step_length=self.params.step_length,
            )
            centers[:, k0:], radii[:, k0:] = c, r
            appear[:, k0:] = torch.where(placed, appear_at, NEVER)
            placed = placed[:, : layout.count]  # the emergent slot is empty by chance, not for want of room
            if "random_obstacles" not in self._warned and not bool(placed.all()):
                self._warn_once(
                    "random_obstacles",
                    f"{s.name}: random_obstacles: {int((~placed).sum())} of {placed.numel()} circles "
                    f"of this reset found no free place and were left out (a crowded map: count "
                    f"{layout.count}, radius {list(layout.radius)}, clearance {layout.clearance})",
                )
        steps = torch.zeros(m, 1, dtype=torch.int64, device=self.device)
        false = torch.zeros(m, 1, dtype=torch.bool, device=self.device)
        return TensorDict(
            position=position,
            heading=heading,
            goal=goal,
            obstacle_center=centers,
            obstacle_radius=radii,
            obstacle_appear_at=appear,
            obstacle_active=appear <= steps,
            steps=steps,
            range_used=torch.zeros(m, 1, **f),
            outcome=torch.zeros(m, 1, dtype=torch.int64, device=self.device),
            done=false,
            terminated=false.clone(),
            truncated=false.clone(),
            batch_size=[m],
            device=self.device,
        )

    def _warn_once(self, key: str, message: str) -> None:
        """Warn about ``key`` the first time only (per env)."""
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message + "; reported once per env", RuntimeWarning, stacklevel=3)

    # -- step ----------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        p = self.params
        position, heading = fly(
            tensordict["position"],
            tensordict["heading"],
            tensordict["action"],
            self.turn_limit,
            p.step_length,
        )
        steps = tensordict["steps"] + 1
        centers = tensordict["obstacle_center"]
        radii = tensordict["obstacle_radius"]
        appear = tensordict["obstacle_appear_at"]
        goal = tensordict["goal"]
        active = appear <= steps
        crash = crashed(position, centers, radii, active, self.size)
        success = reached(position, goal, self.scenario.target.radius)
        outcome, terminated = outcome_of(crash, success, steps >= p.max_steps)
        reward = torch.where(
            outcome == OUTCOME["success"],
            p.arrival_reward,
            torch.where(terminated, p.failure_reward, 0.0),
        ).to(self.dtype)
        return TensorDict(
            position=position,
            heading=heading,
            goal=goal,
            obstacle_center=centers,
            obstacle_radius=radii,
            obstacle_appear_at=appear,
            obstacle_active=active,
            steps=steps,
            range_used=(steps.to(self.dtype) / p.max_steps).clamp(0.0, 1.0),
            outcome=outcome,
            reward=reward,
            done=terminated,
            terminated=terminated.clone(),
            truncated=torch.zeros_like(terminated),
            batch_size=self.batch_size,
            device=self.device,
        )
