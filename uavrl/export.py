"""Export a trained policy, or the whole on-board planning step, for a flight computer.

Two graphs, both plain torch over plain tensors (no TensorDict, no torchrl), batch
dimension dynamic:

- ``policy``: ``observation [B, 33]`` (34 with ``env.observe_previous_action``) ->
  ``action [B, 1]`` in [-1, 1], the deterministic action (tanh of the Gaussian's
  mean for SAC and PPO, TD3's action);
- ``planner``: the paper's observation computed inside the graph from the world as
  the aircraft knows it, then the action and the next pose under the turn limit and
  step length of the recipe's world. Inputs ``position [B, 2]``, ``heading [B, 1]``
  (radians, counter-clockwise from +x), ``goal [B, 2]``, ``obstacle_center [B, K, 2]``,
  ``obstacle_radius [B, K]``, ``obstacle_active [B, K]`` (bool; absent obstacles are
  masked), ``range_used [B, 1]`` (steps flown / max steps), plus ``prev_action [B, 1]``
  for a policy that observes it; outputs ``action``, ``next_position``,
  ``next_heading``. The same pure functions as :class:`uavrl.kernel.WorldKernel`.

Formats, from the file's suffix: ``.onnx`` (``torch.onnx.export``, dynamo exporter;
the metadata in the model's ``metadata_props``) and ``.pt2`` (a ``torch.export``
ExportedProgram; the metadata in its extra file ``uavrl.json``). Files are written to
a temporary name and renamed, so a failed export leaves nothing behind.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from uavrl.apf import ApfParams
from uavrl.kernel import assemble_observation
from uavrl.physics import fly
from uavrl.recipes import Recipe
from uavrl.transforms import probe_offsets, probe_potentials

__all__ = ["FORMATS", "GRAPHS", "ExportError", "PolicyGraph", "PlannerGraph", "export", "read_metadata"]

FORMATS = (".onnx", ".pt2")
GRAPHS = ("policy", "planner")
METADATA_FILE = "uavrl.json"


class ExportError(ValueError):
    """Bad export input: the message is one line naming what was wrong."""


class PolicyGraph(nn.Module):
    """``observation -> deterministic action``, with the actor's own MLP and bounds."""

    def __init__(self, actor: nn.Module) -> None:
        super().__init__()
        from torchrl.modules import ProbabilisticActor

        from uavrl.nets import action_bounds

        low, high = action_bounds(actor)
        self.register_buffer("low", low.detach().clone().float().reshape(-1))
        self.register_buffer("high", high.detach().clone().float().reshape(-1))
        self.dim = int(self.low.numel())
        if isinstance(actor, ProbabilisticActor):
            self.mlp = actor.module[0].module[0]  # loc and scale; the mean is the first half
            self.gaussian = True
        else:
            self.mlp = actor[0].module
            self.gaussian = False
        self.observation_size = int(self.mlp[0].in_features)

    def forward(self, observation: Tensor) -> Tensor:
        out = self.mlp(observation)
        if self.gaussian:
            out = out[..., : self.dim]
        return self.low + (self.high - self.low) * (torch.tanh(out) + 1) / 2


class PlannerGraph(nn.Module):
    """One on-board step: the paper's observation, the policy's action, the next pose."""

    def __init__(self, policy: PolicyGraph, recipe: Recipe, map_size: tuple[float, float]) -> None:
        super().__init__()
        self.policy = policy
        w = recipe.env.world
        self.apf: ApfParams = recipe.env.apf
        self.size = (float(map_size[0]), float(map_size[1]))
        self.diagonal = math.hypot(*self.size)
        self.turn_limit = math.radians(w.turn_limit_deg)
        self.step_length = float(w.step_length)
        self.observe_previous_action = bool(recipe.env.observe_previous_action)
        self.register_buffer("offsets", probe_offsets(spacing=w.step_length).float())
        self.register_buffer("size_t", torch.tensor(self.size, dtype=torch.float32))

    def observation(self, position: Tensor, heading: Tensor, goal: Tensor, centers: Tensor, radii: Tensor,
                    active: Tensor, range_used: Tensor, prev_action: Tensor | None = None) -> Tensor:
        potential = probe_potentials(position, heading, goal, centers, radii, active, self.offsets, self.size, self.apf)
        return assemble_observation(position, heading, goal, centers, radii, active, range_used, potential,
                                    self.size, self.size_t, self.diagonal, prev_action)

    def forward(self, position: Tensor, heading: Tensor, goal: Tensor, obstacle_center: Tensor, obstacle_radius: Tensor,
                obstacle_active: Tensor, range_used: Tensor, prev_action: Tensor | None = None
                ) -> tuple[Tensor, Tensor, Tensor]:
        obs = self.observation(position, heading, goal, obstacle_center, obstacle_radius, obstacle_active, range_used,
                               prev_action)
        action = self.policy(obs)
        next_position, next_heading = fly(position, heading, action, self.turn_limit, self.step_length)
        return action, next_position, next_heading


def _largest_paper_obstacles() -> int:
    from uavrl.scenarios import PAPER_SCENARIOS

    return max(len(s.obstacles) for s in PAPER_SCENARIOS.values())


def _metadata(recipe: Recipe, graph: str, observation_size: int, map_size: tuple[float, float] | None,
              max_obstacles: int | None, inputs: list[str], outputs: list[str], source: str) -> dict[str, Any]:
    import uavrl

    w = recipe.env.world
    meta: dict[str, Any] = {
        "uavrl_version": uavrl.__version__,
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
        "max_steps": w.max_steps,
        "observe_previous_action": recipe.env.observe_previous_action,
    }
    if graph == "planner":
        meta["map_size"] = list(map_size)
        meta["max_obstacles"] = max_obstacles
        meta["apf"] = asdict(recipe.env.apf)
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
    from uavrl.evaluate import load_policy

    as_path = Path(source)
    if (as_path.suffix or os.sep in str(source)) and not as_path.exists():  # a path, not an MLflow run id
        raise ExportError(f"{source}: no such file or folder")
    try:
        actor, recipe = load_policy(source, tracking_uri)
    except Exception as exc:  # noqa: BLE001 - whatever fails to load is not a policy; say why in one line
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ExportError(f"{source}: not a uavrl policy ({why})") from None
    if map_size is None:
        from uavrl.recipes import stage_scenario

        map_size = stage_scenario(recipe.curriculum[-1]).size
    policy = PolicyGraph(actor).eval()
    module: nn.Module = policy if graph == "policy" else PlannerGraph(policy, recipe, map_size).eval()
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
    import onnx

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
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return {p.key: json.loads(p.value) for p in model.metadata_props}
