"""A single-UAV ``gymnasium.Env`` view of the world, for SB3, CleanRL and friends.

It drives :func:`uavrl.make_env` at ``batch_size=1``: the physics, the transforms
and the reward are the batched env's own, not a second implementation.

After ``import uavrl``::

    env = gymnasium.make("uavrl/RoutePlanning-v0", scenario="test_unfamiliar")

=================  ==========================================================
observation        ``Box(33,)`` float32: ``P'_g`` (2), ``P'_o`` (2), ``P'_a`` (2),
                   ``L'`` (1), ``U'_f`` (26); see ``docs/environment.md``
action             ``Box(-1, 1, (1,))``: turn ``a * 15`` degrees, positive left
reward             ``U_t - U_{t+1} - R_0``, plus ``R_ar`` on arrival or ``R_de``
                   on crash or range exceeded
terminated         success, crash or range exceeded (never truncated)
info               ``position``, ``heading_deg``, ``steps``; on the last step
                   ``outcome`` in {"success", "crash", "range_exceeded"}
=================  ==========================================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from torchrl.envs.utils import step_mdp

from uavrl.world.physics import OUTCOME
from uavrl.world.scenarios import Scenario
from uavrl.world.stack import make_env

__all__ = ["RoutePlanningEnv", "render_frame"]

_OUTCOME_NAMES = {v: k for k, v in OUTCOME.items()}


class RoutePlanningEnv(gymnasium.Env):
    """One UAV on one scenario; keyword arguments go to :func:`uavrl.make_env`."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        scenario: str | Scenario | Mapping[str, Any] = "train_open",
        render_mode: str | None = None,
        render_size: int = 300,
        **env_kwargs: Any,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        env_kwargs.setdefault("device", "cpu")
        self._env = make_env(scenario, batch_size=1, **env_kwargs)
        self.scenario = self._env.base_env.scenario
        self.render_mode = render_mode
        self.render_size = int(render_size)
        # The bounds of the env's own spec: the paper's 33 numbers and any it appends.
        space = self._env.observation_spec["observation"].space
        low = space.low.reshape(-1, space.low.shape[-1])[0].cpu().numpy().astype(np.float32)
        high = space.high.reshape(-1, space.high.shape[-1])[0].cpu().numpy().astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self._td = None
        self._route: list[tuple[float, float]] = []

    def _info(self, td) -> dict[str, Any]:
        pos = td["position"][0]
        return {
            "position": pos.detach().cpu().numpy().astype(np.float64),
            "heading_deg": math.degrees(float(td["heading"][0, 0])),
            "steps": int(td["steps"][0, 0]),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(seed)
        self._td = self._env.reset()
        self._route = [tuple(self._td["position"][0].tolist())]
        return self._td["observation"][0].cpu().numpy(), self._info(self._td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("step() called before reset()")
        a = torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, 1), device=self._env.device)
        self._td.set("action", a)
        out = self._env.step(self._td)["next"]
        obs = out["observation"][0].cpu().numpy()
        reward = float(out["reward"][0, 0])
        terminated = bool(out["terminated"][0, 0])
        info = self._info(out)
        self._route.append(tuple(out["position"][0].tolist()))
        if terminated:
            info["outcome"] = _OUTCOME_NAMES[int(out["outcome"][0, 0])]
        self._td = step_mdp(self._td, exclude_action=True)
        return obs, reward, terminated, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._td is None:
            raise RuntimeError("render() called before reset()")
        td = self._td
        return render_frame(
            self.scenario.size,
            td["obstacle_center"][0].cpu().numpy(),
            td["obstacle_radius"][0].cpu().numpy(),
            td["obstacle_active"][0].cpu().numpy(),
            td["goal"][0].cpu().numpy(),
            self.scenario.target.radius,
            np.asarray(self._route),
            self.render_size,
        )

    def close(self) -> None:
        self._td = None


def render_frame(
    size: tuple[float, float],
    centers: np.ndarray,
    radii: np.ndarray,
    active: np.ndarray,
    goal: np.ndarray,
    goal_radius: float,
    route: np.ndarray,
    pixels: int = 300,
) -> np.ndarray:
    """Rasterise the map into an ``[H, W, 3]`` uint8 frame (no plotting library needed)."""
    h = pixels
    w = max(1, int(round(pixels * size[0] / size[1])))
    ys, xs = np.mgrid[0:h, 0:w]
    wx = (xs + 0.5) * size[0] / w
    wy = (h - ys - 0.5) * size[1] / h
    img = np.full((h, w, 3), 245, dtype=np.uint8)
    for c, r, a in zip(centers, radii, active, strict=True):
        if a:
            img[(wx - c[0]) ** 2 + (wy - c[1]) ** 2 < r**2] = (40, 40, 40)
    img[(wx - goal[0]) ** 2 + (wy - goal[1]) ** 2 < goal_radius**2] = (220, 30, 30)
    if len(route):
        px = np.clip((route[:, 0] / size[0] * w).astype(int), 0, w - 1)
        py = np.clip(h - 1 - (route[:, 1] / size[1] * h).astype(int), 0, h - 1)
        img[py, px] = (30, 90, 220)
    return img
