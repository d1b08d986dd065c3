"""Export a trained policy, or the whole on-board planning step, for a flight computer.

Two graphs, both plain torch over plain tensors (no TensorDict, no torchrl), batch
dimension dynamic:

- ``policy``: ``observation [B, 33]`` (34 with ``env.observe_previous_action``, 2 more
  with ``env.route_preview``) ->
  ``action [B, 1]`` in [-1, 1], the deterministic action (tanh of the Gaussian's
  mean for SAC and PPO, TD3's action);
- ``planner``: the paper's observation computed inside the graph from the world as
  the aircraft knows it, then the action and the next pose under the turn limit and
  step length of the recipe's world. Inputs ``position [B, 2]``, ``heading [B, 1]``
  (radians, counter-clockwise from +x), ``goal [B, 2]``, ``obstacle_center [B, K, 2]``,
  ``obstacle_radius [B, K]``, ``obstacle_active [B, K]`` (bool; absent obstacles are
  masked), ``range_used [B, 1]`` (steps flown / max steps), plus ``prev_action [B, 1]``
  for a policy that observes it; outputs ``action``, ``next_position``,
  ``next_heading``. The same pure functions as :class:`uavrl.world.kernel.WorldKernel`.
  For a policy trained on the field that attracts round the circles
  (``env.attraction: geodesic``) the field is an input, ``field [B, nx, ny]``, the
  geodesic distance to the goal on the grid of :func:`uavrl.world.geodesic.geodesic_field`
  (solved once per map and again when a circle appears; docs/deploy.md solves it
  with numpy alone), before ``prev_action``; a policy with ``env.route_preview`` reads
  its preview from that field inside the graph (:func:`uavrl.world.geodesic.route_preview`).

Formats, from the file's suffix: ``.onnx`` (``torch.onnx.export``, dynamo exporter;
the metadata in the model's ``metadata_props``) and ``.pt2`` (a ``torch.export``
ExportedProgram; the metadata in its extra file ``uavrl.json``). Files are written to
a temporary name and renamed, so a failed export leaves nothing behind.
"""

from __future__ import annotations

import copy
import importlib.metadata
import json
import math
import os
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torchrl.modules import ProbabilisticActor

from uavrl.config.provenance import provenance
from uavrl.config.recipes import Recipe, stage_scenario
from uavrl.evaluation.actors import action_bounds
from uavrl.learning.policies import load_policy
from uavrl.world.apf import ApfParams
from uavrl.world.geodesic import (
    GEODESIC_BAND_COST,
    GEODESIC_CELLS,
    geodesic_grid_shape,
    route_preview,
)
from uavrl.world.kernel import assemble_observation
from uavrl.world.physics import fly
from uavrl.world.scenarios import PAPER_SCENARIOS
from uavrl.world.transforms import probe_offsets, probe_potentials

__all__ = ["FORMATS", "GRAPHS", "ExportError", "PolicyGraph", "PlannerGraph", "GeodesicPlannerGraph", "export",
           "read_metadata"]

FORMATS = (".onnx", ".pt2")
GRAPHS = ("policy", "planner")
METADATA_FILE = "uavrl.json"


class ExportError(ValueError):
    """Bad export input: the message is one line naming what was wrong."""


class PolicyGraph(nn.Module):
    """``observation -> deterministic action``, with the actor's own MLP and bounds.

    Exported graphs pay per node (ONNX Runtime, batch 1: about a microsecond each), so
    the Gaussian head keeps only the rows of the mean, and the affine map onto the
    bounds is left out when they are [-1, 1] (tanh's own range).
    """

    def __init__(self, actor: nn.Module) -> None:
        super().__init__()


        low, high = action_bounds(actor)
        self.register_buffer("low", low.detach().clone().float().reshape(-1))
        self.register_buffer("high", high.detach().clone().float().reshape(-1))
        self.dim = int(self.low.numel())
        self.unit_bounds = bool((self.low == -1).all() and (self.high == 1).all())
        if isinstance(actor, ProbabilisticActor):
            mlp = copy.deepcopy(actor.module[0].module[0])  # loc and scale; the mean is the first half
            head = mlp[-1]
            mean = nn.Linear(head.in_features, self.dim, bias=head.bias is not None)
            with torch.no_grad():
                mean.weight.copy_(head.weight[: self.dim])
                if head.bias is not None:
                    mean.bias.copy_(head.bias[: self.dim])
            mlp[-1] = mean
            self.mlp = mlp
        else:
            self.mlp = actor[0].module
        self.observation_size = int(self.mlp[0].in_features)

    def forward(self, observation: Tensor) -> Tensor:
        out = torch.tanh(self.mlp(observation))
        if self.unit_bounds:
            return out
        return self.low + (self.high - self.low) * (out + 1) / 2


class PlannerGraph(nn.Module):
    """One on-board step: the paper's observation, the policy's action, the next pose.

    For the paper's field (improved repulsion, walls repelling) the observation is
    computed in a form written for few graph nodes, because at batch 1 ONNX Runtime's
    cost is about a microsecond per node, not the arithmetic: one matrix product
    gives every probe point, its offset to the goal and its four wall distances; one
    tensor holds the gaps to every circle and wall of every probe; the nearest
    obstacle point reuses probe 0, the UAV itself. It is the same mathematics as
    :func:`uavrl.world.kernel.assemble_observation` (what users train on) in another order
    of float operations; a test holds the two together. Other fields take the shared
    functions as they are.
    """

    def __init__(self, policy: PolicyGraph, recipe: Recipe, map_size: tuple[float, float], lean: bool = True) -> None:
        """``lean=False`` keeps the shared functions for every field (the reference form,
        which benchmarks/export_speed.py times beside the lean one)."""
        super().__init__()
        self.policy = policy
        w = recipe.env.world
        self.apf: ApfParams = recipe.env.apf
        self.size = (float(map_size[0]), float(map_size[1]))
        self.diagonal = math.hypot(*self.size)
        self.turn_limit = math.radians(w.turn_limit_deg)
        self.step_length = float(w.step_length)
        self.observe_previous_action = bool(recipe.env.observe_previous_action)
        offsets = probe_offsets(spacing=recipe.env.probe_step)  # [P, 2], probe 0 the UAV itself
        self.register_buffer("offsets", offsets.float())
        self.register_buffer("size_t", torch.tensor(self.size, dtype=torch.float32))
        self.lean = lean and self.apf.repulsive == "improved" and self.apf.walls and bool((offsets[0] == 0).all())
        if self.lean:
            self._build_lean(offsets)

    def _build_lean(self, offsets: Tensor) -> None:
        """The constants of the lean form (float64 built, float32 stored)."""
        p = offsets.shape[0]
        fwd, left = offsets[:, 0], offsets[:, 1]
        mx, my = self.size
        # z = [px, py, cos, sin, gx, gy] @ W + b ->
        #   [probe - goal: x (P), y (P) | probes, (x, y) interleaved (2P) | wall gaps x, mx-x, y, my-y (4P)
        #    | goal - position (2) | rotation rows (sin, cos, -cos, sin) (4)
        #    | the nearest point of each wall, from the UAV: (-x, 0), (mx - x, 0), (0, -y), (0, my - y) (8)]
        px = torch.zeros(6, p, dtype=torch.float64)  # each probe's x and y as rows of z's coefficients
        py = torch.zeros(6, p, dtype=torch.float64)
        px[0], px[2], px[3] = 1.0, fwd, -left
        py[1], py[2], py[3] = 1.0, left, fwd
        gx, gy = torch.zeros(6, 1, dtype=torch.float64), torch.zeros(6, 1, dtype=torch.float64)
        gx[4], gy[5] = 1.0, 1.0
        unit = torch.eye(6, dtype=torch.float64)
        blocks = [px - gx, py - gy, torch.stack((px, py), -1).reshape(6, 2 * p),
                  torch.stack((px, -px, py, -py), -1).reshape(6, 4 * p),
                  unit[:, 4:5] - unit[:, 0:1], unit[:, 5:6] - unit[:, 1:2],
                  unit[:, 3:4], unit[:, 2:3], -unit[:, 2:3], unit[:, 3:4]]
        to_wall = torch.zeros(6, 8, dtype=torch.float64)
        to_wall[0, 0] = to_wall[0, 2] = to_wall[1, 5] = to_wall[1, 7] = -1.0
        weight = torch.cat([*blocks, to_wall], 1)
        bias = torch.zeros(weight.shape[1], dtype=torch.float64)
        walls = bias[4 * p: 8 * p].view(p, 4)
        walls[:, 1], walls[:, 3] = mx, my
        bias[-6], bias[-1] = mx, my
        self.register_buffer("lean_w", weight.float())
        self.register_buffer("lean_b", bias.float())
        half = 0.5 * self.apf.k_att  # improved attraction: half k_att times the goal distance
        scale = half * half if self.apf.attractive == "improved" else half
        self.register_buffer("lean_goal_sum", (torch.cat((torch.eye(p), torch.eye(p))) * scale).float())
        # body frame (4) and map position (2), scaled
        self.register_buffer("lean_scale", torch.tensor([1 / self.diagonal] * 4 + [1 / mx, 1 / my], dtype=torch.float32))
        self.lean_p = p
        # The planner's forward feeds the policy [body, position] unscaled and the scale
        # sits in the first layer's columns instead (one node fewer; the same products).
        self.lean_policy = copy.deepcopy(self.policy)
        with torch.no_grad():
            self.lean_policy.mlp[0].weight[:, :6] *= self.lean_scale
        # alpha exp(-beta (rho - rho0)) = exp(-beta rho + beta rho0 + ln alpha)
        self.lean_shift = self.apf.beta_rep * self.apf.rho0 + math.log(self.apf.alpha_rep)

    def observation(self, position: Tensor, heading: Tensor, goal: Tensor, centers: Tensor, radii: Tensor,
                    active: Tensor, range_used: Tensor, prev_action: Tensor | None = None) -> Tensor:
        """The policy's observation ([B, 33], 34 with ``prev_action``)."""
        if self.lean:
            return self._lean_observation(position, heading, goal, centers, radii, active, range_used, prev_action)
        potential = probe_potentials(position, heading, goal, centers, radii, active, self.offsets, self.size, self.apf)
        return assemble_observation(position, heading, goal, centers, radii, active, range_used, potential,
                                    self.size, self.size_t, self.diagonal, prev_action)

    def _lean_observation(self, position: Tensor, heading: Tensor, goal: Tensor, centers: Tensor, radii: Tensor,
                          active: Tensor, range_used: Tensor, prev_action: Tensor | None, scaled: bool = True) -> Tensor:
        """The observation; ``scaled=False`` leaves the first six numbers (body frame, map
        position) unscaled, for ``lean_policy``, whose first layer carries the scale."""
        p, apf = self.lean_p, self.apf
        z = torch.cat((position, torch.cos(heading), torch.sin(heading), goal), -1)
        to_goal, probes, wall_gap, goal_rel, rot, to_wall = torch.addmm(self.lean_b, z, self.lean_w).split(
            [2 * p, 2 * p, 4 * p, 2, 4, 8], -1)
        attraction = (to_goal * to_goal) @ self.lean_goal_sum  # squared, times (k_att / 2)^2 when improved
        if apf.attractive == "improved":
            attraction = torch.sqrt(attraction)
        diff = probes.reshape(-1, p, 1, 2) - centers.unsqueeze(1)  # [B, P, K, 2]
        dist = torch.linalg.vector_norm(diff, dim=-1)  # [B, P, K]
        radius = torch.where(active, radii, -math.inf)  # an absent circle is infinitely far
        gap = torch.cat((dist - radius.unsqueeze(1), wall_gap.reshape(-1, p, 4)), -1)  # [B, P, K + 4]
        repulsion = torch.where(gap > apf.rho0, 0.0, torch.exp(gap * -apf.beta_rep + self.lean_shift)).sum(-1)
        potential = attraction + repulsion
        lo = potential.amin(-1, keepdim=True)
        # (U - lo) <= (hi - lo) in floats too, so no clip is needed; a flat field gives 0 / tiny = 0
        normalised = (potential - lo) / (potential.amax(-1, keepdim=True) - lo).clamp_min(1e-30)
        # The nearest boundary point, from probe 0 (the UAV): a circle's is (pos - c)(r / d - 1) away.
        # (d > 0: a live UAV is outside every circle, so never at a centre)
        to_circle = diff[:, 0] * (radius / dist[:, 0] - 1.0).unsqueeze(-1)
        best = gap[:, 0].argmin(-1, keepdim=True)
        nearest = torch.cat((to_circle, to_wall.reshape(-1, 4, 2)), 1).gather(1, best.unsqueeze(-1).expand(-1, 1, 2))
        rel = torch.cat((goal_rel.unsqueeze(1), nearest), 1)  # [B, 2, 2]
        body = (rel @ rot.reshape(-1, 2, 2)).reshape(-1, 4)  # eqs. 17-19: (s dx - c dy, c dx + s dy)
        # No clamps (each a graph node): inside the map, which a live UAV is, the body-frame
        # offsets are within the diagonal and the position within the map's size, so the
        # env's clamps are no-ops; range_used and prev_action come in their ranges by the
        # contract (docs/deploy.md). The test holds both forms together on such states.
        framed = [torch.cat((body, position), -1) * self.lean_scale] if scaled else [body, position]
        parts = [*framed, range_used, normalised]
        if prev_action is not None:
            parts.append(prev_action)
        return torch.cat(parts, -1)

    def _lean_fly(self, position: Tensor, heading: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """:func:`uavrl.world.physics.fly` in fewer nodes: the action is already in [-1, 1]
        (tanh), and [-pi, pi) is reached as ``h - 2 pi floor(h / 2 pi + 1/2)``."""
        turned = heading + action * self.turn_limit
        wrapped = turned - torch.floor(turned * (0.5 / math.pi) + 0.5) * (2 * math.pi)
        step = torch.cat((torch.cos(turned), torch.sin(turned)), -1)
        return position + (step if self.step_length == 1.0 else step * self.step_length), wrapped

    def forward(self, position: Tensor, heading: Tensor, goal: Tensor, obstacle_center: Tensor, obstacle_radius: Tensor,
                obstacle_active: Tensor, range_used: Tensor, prev_action: Tensor | None = None
                ) -> tuple[Tensor, Tensor, Tensor]:
        if self.lean:
            obs = self._lean_observation(position, heading, goal, obstacle_center, obstacle_radius, obstacle_active,
                                         range_used, prev_action, scaled=False)
            action = self.lean_policy(obs)
        else:
            obs = self.observation(position, heading, goal, obstacle_center, obstacle_radius, obstacle_active,
                                   range_used, prev_action)
            action = self.policy(obs)
        if self.lean and self.policy.unit_bounds:
            next_position, next_heading = self._lean_fly(position, heading, action)
        else:
            next_position, next_heading = fly(position, heading, action, self.turn_limit, self.step_length)
        return action, next_position, next_heading


class GeodesicPlannerGraph(PlannerGraph):
    """The planning step of a policy trained with ``env.attraction: geodesic``.

    The geodesic distance is solved per map by an iterative relaxation
    (:func:`uavrl.world.geodesic.geodesic_field`), which is no single graph, so it comes in as
    the input ``field`` [B, nx, ny] and the graph looks it up at the probe points,
    bilinear, as the env does (:func:`uavrl.world.geodesic.field_lookup`); the rest is the
    env's own functions (the lean form is written for the paper's closed-form field).
    """

    def __init__(self, policy: PolicyGraph, recipe: Recipe, map_size: tuple[float, float]) -> None:
        super().__init__(policy, recipe, map_size, lean=False)
        self.field_shape = tuple(geodesic_grid_shape(self.size))
        self.route_preview = float(recipe.env.route_preview)  # > 0: the observation's route preview, from ``field``

    def forward(self, position: Tensor, heading: Tensor, goal: Tensor, obstacle_center: Tensor, obstacle_radius: Tensor,
                obstacle_active: Tensor, range_used: Tensor, field: Tensor, prev_action: Tensor | None = None
                ) -> tuple[Tensor, Tensor, Tensor]:
        potential = probe_potentials(position, heading, goal, obstacle_center, obstacle_radius, obstacle_active,
                                     self.offsets, self.size, self.apf, field=field)
        preview = route_preview(field, position, heading, self.size, self.route_preview) if self.route_preview else None
        obs = assemble_observation(position, heading, goal, obstacle_center, obstacle_radius, obstacle_active,
                                   range_used, potential, self.size, self.size_t, self.diagonal, prev_action, preview)
        action = self.policy(obs)
        next_position, next_heading = fly(position, heading, action, self.turn_limit, self.step_length)
        return action, next_position, next_heading


def _largest_paper_obstacles() -> int:
    return max(len(s.obstacles) for s in PAPER_SCENARIOS.values())


def _metadata(recipe: Recipe, graph: str, observation_size: int, map_size: tuple[float, float] | None,
              max_obstacles: int | None, inputs: list[str], outputs: list[str], source: str) -> dict[str, Any]:

    w = recipe.env.world
    meta: dict[str, Any] = {
        "uavrl_version": importlib.metadata.version("uavrl"),
        "graph": graph,
        "algorithm": recipe.algorithm.name,
        "recipe": recipe.name,
        "source": source,
        "inputs": inputs,
        "outputs": outputs,
        "observation_size": observation_size,
        "action_low": -1.0,
        "action_high": 1.0,
        "turn_limit_deg": w.turn_limit_deg,
        "step_length": w.step_length,
        "probe_spacing": recipe.env.probe_step,
        "max_steps": w.max_steps,
        "observe_previous_action": recipe.env.observe_previous_action,
        "route_preview": recipe.env.route_preview,
        **provenance(recipe),  # input_class, flight_inputs, training_help (uavrl.config.provenance)
    }
    if graph == "planner":
        meta["map_size"] = list(map_size)
        meta["max_obstacles"] = max_obstacles
        meta["apf"] = asdict(recipe.env.apf)
        meta["attraction"] = recipe.env.attraction
        if recipe.env.attraction == "geodesic":
            fields = recipe.env.geodesic_fields(map_size)
            meta["field"] = {"shape": list(geodesic_grid_shape(map_size)), "cells": GEODESIC_CELLS,
                             "margin": fields.margin, "band_cost": GEODESIC_BAND_COST, "solver": fields.solver}
    return meta


def _example_inputs(graph: str, module: nn.Module, batch: int, k: int) -> tuple[tuple[Tensor, ...], list[str]]:
    if graph == "policy":
        return (torch.zeros(batch, module.observation_size),), ["observation"]
    g = torch.Generator().manual_seed(0)
    args = [torch.rand(batch, 2, generator=g) * 100 + 10, torch.rand(batch, 1, generator=g),
            torch.rand(batch, 2, generator=g) * 100 + 150, torch.rand(batch, k, 2, generator=g) * 100 + 50,
            torch.rand(batch, k, generator=g) * 10 + 10, torch.ones(batch, k, dtype=torch.bool),
            torch.rand(batch, 1, generator=g)]
    names = ["position", "heading", "goal", "obstacle_center", "obstacle_radius", "obstacle_active", "range_used"]
    if isinstance(module, GeodesicPlannerGraph):
        args.append(torch.rand(batch, *module.field_shape, generator=g) * 400)
        names.append("field")
    if module.observe_previous_action:
        args.append(torch.zeros(batch, 1))
        names.append("prev_action")
    return tuple(args), names


def export(source: str | Path, out: str | Path, graph: str = "policy", max_obstacles: int | None = None,
           map_size: tuple[float, float] | None = None, tracking_uri: str | None = None) -> dict[str, Any]:
    """Export ``source`` (as for ``uavrl evaluate``) to ``out``; returns the metadata written.

    ``map_size`` (for the walls' repulsion in the planner) defaults to the size of the
    recipe's last training map.

    Raises :class:`ExportError` for an unknown suffix or graph, a source that is not a
    policy, or ``max_obstacles`` below what the paper's scenarios need; nothing is left
    at ``out`` then.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise ExportError(f"{out}: unknown format {out.suffix or '(no suffix)'!r}; expected one of {list(FORMATS)}")
    if graph not in GRAPHS:
        raise ExportError(f"--graph: expected one of {list(GRAPHS)}, got {graph!r}")
    need = _largest_paper_obstacles()
    k = need if max_obstacles is None else int(max_obstacles)
    if graph == "planner" and k < need:
        raise ExportError(f"--max-obstacles: {k} is fewer than the {need} obstacles of the paper's largest scenario")

    as_path = Path(source)
    if (as_path.suffix or os.sep in str(source)) and not as_path.exists():  # a path, not an MLflow run id
        raise ExportError(f"{source}: no such file or folder")
    try:
        actor, recipe = load_policy(source, tracking_uri)
    except Exception as exc:  # noqa: BLE001 - whatever fails to load is not a policy; say why in one line
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ExportError(f"{source}: not a uavrl policy ({why})") from None
    if map_size is None:
        map_size = stage_scenario(recipe.curriculum[-1]).size
    policy = PolicyGraph(actor).eval()
    module: nn.Module = policy
    if graph == "planner":
        geodesic = recipe.env.attraction == "geodesic"
        module = (GeodesicPlannerGraph(policy, recipe, map_size) if geodesic else PlannerGraph(policy, recipe, map_size)
                  ).eval()
    args, inputs = _example_inputs(graph, module, 2, k)
    outputs = ["action"] if graph == "policy" else ["action", "next_position", "next_heading"]
    meta = _metadata(recipe, graph, policy.observation_size, map_size, k, inputs, outputs, str(source))
    batch = torch.export.Dim("batch", min=1)
    dynamic = {name: {0: batch} for name in inputs}
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=suffix, dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with torch.no_grad():
            if suffix == ".pt2":
                ep = torch.export.export(module, args, dynamic_shapes=dynamic)
                torch.export.save(ep, tmp, extra_files={METADATA_FILE: json.dumps(meta)})
            else:
                _export_onnx(module, args, inputs, outputs, dynamic, meta, tmp)
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o666 & ~umask)  # mkstemp's 0600 is for the temporary name only
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
        for extra in tmp.parent.glob(tmp.name + "*"):  # ONNX external-data side files, if any
            extra.unlink(missing_ok=True)
    return meta


def _export_onnx(module: nn.Module, args: tuple[Tensor, ...], inputs: list[str], outputs: list[str],
                 dynamic: dict[str, Any], meta: dict[str, Any], path: Path) -> None:
    import onnx  # optional (the `export` extra): only an ONNX export or read needs it

    # ONNX has no hypot: decompose it (the APF's distances) before conversion.
    ep = torch.export.export(module, args, dynamic_shapes=dynamic)
    ep = ep.run_decompositions({torch.ops.aten.hypot.default: _hypot})
    program = torch.onnx.export(ep, args, input_names=inputs, output_names=outputs, dynamo=True,
                                external_data=False, optimize=True, verbose=False)
    model = program.model_proto
    del model.metadata_props[:]
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, json.dumps(value)  # every value JSON, strings too
    onnx.save(model, str(path))


def _hypot(x: Tensor, y: Tensor) -> Tensor:
    return torch.sqrt(x * x + y * y)


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The uavrl metadata of an exported ``.onnx`` or ``.pt2`` file (values decoded from JSON)."""
    path = Path(path)
    if path.suffix == ".pt2":
        extra = {METADATA_FILE: ""}
        torch.export.load(path, extra_files=extra)
        return json.loads(extra[METADATA_FILE])
    import onnx  # optional (the `export` extra): only an ONNX export or read needs it

    model = onnx.load(str(path), load_external_data=False)
    return {p.key: json.loads(p.value) for p in model.metadata_props}
