"""Evaluation: the paper's five metrics over batched test episodes (eqs. 25-29).

Over ``N`` episodes, ``N_s`` successful:

- ``M_s = N_s / N`` (``success_rate``);
- ``M_r``: mean return of the successful episodes (``return``), always scored with
  the paper's reward (:data:`SCORING_REWARD`) whatever the policy's own env pays, so
  one table's rows (learned policies on either field, planners) compare;
- ``M_a``: mean ``Σ_t |a_t|`` of the successful episodes, ``a`` in [-1, 1]
  (``smoothness``), and in degrees (``smoothness_deg``);
- ``M_l``: mean path length of the successful episodes (``length``);
- ``M_t``: planning time per successful trajectory, reported two ways: one
  trajectory planned step by step at batch 1, as a UAV on board would
  (``planning_seconds``), and the batched run's wall time divided by its
  trajectories (``seconds_per_trajectory_batched``);

plus ``crash_rate`` and ``range_exceeded_rate``. Every episode of a batch is its
row's first episode; rows that finish stop costing (the batch is compacted as it
empties, which the stateless env allows: its state is the tensordict's).

The modes (:func:`evaluation_policy`): ``deterministic`` is the actor's mean action
(tanh of the Gaussian's mean for SAC and PPO, TD3's action); ``stochastic`` samples
the tanh-Gaussian policy (SAC, PPO) or adds TD3's exploration noise ``N(0, sigma)``
clipped to the bounds, drawn from a generator seeded by the evaluation's seed.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, ProbabilisticTensorDictSequential, set_interaction_type
from torch import nn
from torchrl.envs.utils import step_mdp

from uavrl.config.provenance import input_class as class_of
from uavrl.config.recipes import EnvSection
from uavrl.evaluation.actors import action_bounds, deterministic_action_fn
from uavrl.pilots.planners import shortest_path_length
from uavrl.world.apf import ApfParams, total_potential
from uavrl.world.geodesic import GeodesicFields
from uavrl.world.kernel import WorldKernel, WorldState
from uavrl.world.physics import OUTCOME
from uavrl.world.scenarios import Scenario, resolve_scenario
from uavrl.world.stack import make_env

__all__ = [
    "EvaluationRequest",
    "MODES",
    "EvaluationPolicy",
    "evaluation_policy",
    "Episodes",
    "episode_metrics",
    "with_start_jitter",
    "run_episodes",
    "evaluate_policy",
    "planning_time",
]

MODES = ("deterministic", "stochastic")

#: The reward every evaluation's ``M_r`` is scored with, whatever the policy's env pays.
SCORING_REWARD = ("the paper's reward (eqs. 23-24 on the paper's field, R_0 = 0.5, +100 at the target, "
                  "-100 on a crash or range exceeded)")


def paper_potential(td: TensorDictBase, size: tuple[float, float]) -> torch.Tensor:
    """``[N]``: the paper's potential ``U`` (eq. 15, the paper's field) at each UAV's
    position, over the circles active in ``td``."""

    return total_potential(td["position"][..., None, :], td["goal"], td["obstacle_center"], td["obstacle_radius"],
                           td["obstacle_active"], size, ApfParams())[..., 0]


def paper_return(start_potential: torch.Tensor, end_potential: torch.Tensor, steps: torch.Tensor,
                 outcome: torch.Tensor, arrival: float = 100.0, failure: float = -100.0,
                 baseline: float = 0.5) -> torch.Tensor:
    """The paper's return of finished episodes: its per-step reward ``U_t - U_{t+1} - R_0``
    (eqs. 23-24) summed telescopes to ``U_0 - U_T - R_0 T``, plus the final reward."""
    final = torch.where(outcome == OUTCOME["success"], arrival,
                        torch.where(outcome == OUTCOME["flying"], 0.0, failure))
    return (start_potential - end_potential).double() - baseline * steps.double() + final.double()


class EvaluationPolicy(nn.Module):
    """``actor`` acting in an evaluation mode: writes ``"action"`` for the whole batch.

    - ``deterministic``: the actor under ``InteractionType.DETERMINISTIC`` (tanh of
      the Gaussian's mean for the tanh-Gaussian actors of SAC and PPO; TD3's action).
    - ``stochastic``: a probabilistic actor (SAC, PPO) samples its own distribution,
      ``tanh(loc + scale * eps)`` for the tanh-Gaussian, ``eps ~ N(0, 1)``; an actor
      with an exploration noise ``sigma`` (TD3) adds ``N(0, sigma)`` to its action and
      clips to the action bounds; any other policy runs under ``InteractionType.RANDOM``.

    The noise is drawn on the action's device from ``generator`` (the global RNG when
    None).
    """

    def __init__(
        self,
        actor: nn.Module,
        mode: str,
        exploration_noise: float | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
        if exploration_noise is None:
            exploration_noise = getattr(actor, "exploration_noise", None)
        if exploration_noise is not None and not exploration_noise >= 0:
            raise ValueError(f"exploration_noise: expected a number >= 0 or None, got {exploration_noise!r}")
        self.actor = actor
        self.mode = mode
        self.exploration_noise = exploration_noise
        self.generator = generator
        self._bounds: tuple[torch.Tensor, torch.Tensor] | None = None  # TD3's, found once

    def _randn(self, like: torch.Tensor) -> torch.Tensor:
        return torch.randn(like.shape, generator=self.generator, device=like.device, dtype=like.dtype)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if self.mode == "deterministic":
            with set_interaction_type(InteractionType.DETERMINISTIC):
                return self.actor(td)
        if isinstance(self.actor, ProbabilisticTensorDictSequential):
            dist = self.actor.get_dist(td)
            base = getattr(dist, "root_dist", None)
            if isinstance(base, torch.distributions.Normal) and isinstance(dist, torch.distributions.TransformedDistribution):
                # The distribution's own sampler, with the noise from our generator.
                action = base.loc + base.scale * self._randn(base.loc)
                for t in dist.transforms:
                    action = t(action)
            else:  # pragma: no cover - the actors of uavrl.learning.nets are tanh-Gaussian
                action = dist.sample()
            td.set((getattr(self.actor, "dist_sample_keys", None) or ["action"])[0], action)
            return td
        if self.exploration_noise is not None:
            with set_interaction_type(InteractionType.DETERMINISTIC):
                td = self.actor(td)
            action = td["action"]
            if self._bounds is None:
                try:
                    low, high = action_bounds(self.actor)
                except TypeError:  # an actor of another kind: the env's [-1, 1]
                    low, high = torch.tensor(-1.0), torch.tensor(1.0)
                self._bounds = (low.to(action), high.to(action))
            low, high = self._bounds
            td["action"] = torch.minimum(torch.maximum(action + self.exploration_noise * self._randn(action), low), high)
            return td
        with set_interaction_type(InteractionType.RANDOM):
            return self.actor(td)


def evaluation_policy(
    actor: nn.Module,
    mode: str,
    exploration_noise: float | None = None,
    generator: torch.Generator | None = None,
) -> EvaluationPolicy:
    """``actor`` in evaluation ``mode`` (:class:`EvaluationPolicy`).

    ``exploration_noise`` (TD3's ``sigma``) defaults to the actor's own attribute of
    that name, which :class:`uavrl.learning.algos.td3.TD3` sets from the recipe's
    ``algorithm.td3.exploration_noise`` (also for an actor :func:`uavrl.learning.policies.load_policy` rebuilds).
    """
    return EvaluationPolicy(actor, mode, exploration_noise, generator)


def policy_seed(seed: int) -> int:
    """The seed of the policy's noise in an evaluation seeded ``seed`` (another stream than the env's)."""
    return (int(seed) * 6364136223846793005 + 1442695040888963407) % 2**63


def with_start_jitter(scenario: Scenario, radius: float, heading_deg: float) -> Scenario:
    """The scenario with its start offset uniformly within ``radius`` and ``±heading_deg``."""
    if radius == 0 and heading_deg == 0:
        return scenario
    start = dataclasses.replace(scenario.start, jitter_radius=radius, jitter_heading_deg=heading_deg)
    return dataclasses.replace(scenario, start=start).validate(f"{scenario.name} (with start jitter)")


def episode_metrics(
    outcome: torch.Tensor,
    returns: torch.Tensor,
    turn: torch.Tensor,
    steps: torch.Tensor,
    step_length: float = 1.0,
    turn_limit_deg: float = 15.0,
) -> dict[str, float]:
    """The metrics of finished episodes (one value per episode in each ``[N]`` tensor).

    ``turn`` is ``Σ|a|`` with ``a`` the normalised action; ``steps`` the episode length
    in steps. Means over successful episodes are NaN when there are none.
    """
    n = outcome.numel()
    ok = outcome == OUTCOME["success"]
    ns = int(ok.sum())

    def mean(x: torch.Tensor) -> float:
        return float(x[ok].double().mean()) if ns else math.nan

    m_a = mean(turn)
    return {
        "episodes": n,
        "success_rate": ns / n if n else math.nan,
        "crash_rate": float((outcome == OUTCOME["crash"]).double().mean()) if n else math.nan,
        "range_exceeded_rate": float((outcome == OUTCOME["range_exceeded"]).double().mean()) if n else math.nan,
        "return": mean(returns),
        "smoothness": m_a,
        "smoothness_deg": m_a * turn_limit_deg,
        "length": mean(steps) * step_length if ns else math.nan,
    }


@dataclass(frozen=True)
class EvaluationRequest:
    """What an evaluation flies: ``episodes`` episodes in ``mode``, from the scenario's
    start jittered by ``jitter_radius`` and up to ``jitter_heading_deg`` degrees, in the
    world and observation of ``env`` (a recipe's env section, its reward left out: every
    route is scored with the paper's), on ``device``, every draw from ``seed``.

    One value for :func:`run_episodes`, :func:`evaluate_policy` and
    :func:`evaluate_scenarios`, so a caller states it once (``replace(request, mode=...)``
    for a variant)."""

    episodes: int = 100
    mode: str = "deterministic"
    jitter_radius: float = 0.0
    jitter_heading_deg: float = 0.0
    env: EnvSection = field(default_factory=EnvSection)
    device: str | torch.device = "cpu"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if self.env is None:  # the default world, as a caller that passes none means
            object.__setattr__(self, "env", EnvSection())


@dataclass
class Episodes:
    """Per-episode results of one batched run."""

    outcome: torch.Tensor
    returns: torch.Tensor
    turn: torch.Tensor
    steps: torch.Tensor
    seconds: float
    routes: list[np.ndarray] = field(default_factory=list)
    route_outcomes: list[str] = field(default_factory=list)
    flown: int = 0  # episodes simulated: 1 where the rows were copies of one (run_episodes), else all


def _copies_of_one(td: TensorDictBase) -> bool:
    """Every row of ``td`` holds the same state as its first."""
    return all(torch.equal(v, v[:1].expand_as(v)) for v in td.values(include_nested=True, leaves_only=True))


@torch.no_grad()
def run_episodes(
    policy: nn.Module,
    scenario: str | Scenario | Mapping[str, Any],
    request: EvaluationRequest,
    record_routes: int = 0,
    compact_below: float = 0.5,
    geodesic: GeodesicFields | None = None,
    fly_copies_once: bool = True,
) -> Episodes:
    """Fly ``request.episodes`` episodes at once; each row's first episode counts.

    ``Episodes.returns`` is scored with the paper's reward (:data:`SCORING_REWARD`), not
    with the reward of the policy's env, so returns compare across recipes and planners.
    ``record_routes`` keeps the positions of the first k episodes. ``policy`` acts
    through :func:`evaluation_policy` in the request's mode, its noise drawn from a
    generator seeded by its seed (a policy already wrapped in :class:`EvaluationPolicy`
    is used as it is, its mode must be the request's). ``geodesic``: solved fields to reuse (with the
    geodesic attraction), for a caller that flies the same maps again.

    ``fly_copies_once``: where every row starts in the same state (a fixed start on a
    fixed map) and ``mode`` is deterministic, the episodes are copies of one (the
    policy draws no noise and the env draws nothing after a reset), so that one is
    flown and counted ``episodes`` times; ``Episodes.flown`` says how many were flown.
    False flies them all (a benchmark of batched flight).
    """
    episodes, mode, device, seed, es = request.episodes, request.mode, request.device, request.seed, request.env
    if isinstance(policy, EvaluationPolicy) and policy.mode != mode:
        raise ValueError(f"mode: {mode!r}, but the policy is an EvaluationPolicy in mode {policy.mode!r}")
    sc = with_start_jitter(resolve_scenario(scenario), request.jitter_radius, request.jitter_heading_deg)
    kw = es.env_kwargs(reward=False)  # the paper's reward is scored apart (paper_return)
    if geodesic is None and es.attraction == "geodesic":  # one memo for the run: its compacted envs fly its maps
        geodesic = es.geodesic_fields(sc.size)
    env = make_env(sc, batch_size=episodes, device=device, seed=seed, geodesic=geodesic, **kw)
    dev = env.device
    if not isinstance(policy, EvaluationPolicy):
        policy = evaluation_policy(policy, mode, generator=torch.Generator(device=dev).manual_seed(policy_seed(seed)))
    ids = torch.arange(episodes, device=dev)  # which episode each live row is
    outcome = torch.zeros(episodes, dtype=torch.long, device=dev)
    turn = torch.zeros(episodes, device=dev)
    steps = torch.zeros(episodes, dtype=torch.long, device=dev)
    t0 = time.perf_counter()
    td = env.reset()
    size = env.base_env.size
    start_u = paper_potential(td, size).double()  # the scoring reward telescopes (paper_return)
    end_u = torch.zeros(episodes, dtype=torch.float64, device=dev)
    routes = [[p] for p in td["position"][:record_routes].cpu().numpy()] if record_routes else []
    copies = fly_copies_once and mode == "deterministic" and episodes > 1 and _copies_of_one(td)
    if copies:  # fly the first row alone: the same compaction as below, at the start
        ids, td = ids[:1], td[:1]
        env = make_env(sc, batch_size=1, device=device, seed=seed, geodesic=geodesic, **kw)
    live = torch.ones(ids.numel(), dtype=torch.bool, device=dev)  # rows still in their first episode
    for _ in range(es.world.max_steps + 1):
        td = policy(td)
        td = env.step(td)
        nxt = td["next"]
        alive = ids[live]
        turn.index_add_(0, alive, td["action"].clamp(-1.0, 1.0).abs().sum(-1)[live].to(turn.dtype))
        steps[alive] += 1
        if record_routes:
            rows = (live & (ids < record_routes)).nonzero().squeeze(-1).tolist()
            if rows:
                pos = nxt["position"][rows].cpu().numpy()
                for k, row in enumerate(rows):
                    routes[int(ids[row])].append(pos[k])
        newly = nxt["done"].squeeze(-1) & live
        if bool(newly.any()):
            outcome[ids[newly]] = nxt["outcome"].squeeze(-1)[newly]
            end_u[ids[newly]] = paper_potential(nxt, size).double()[newly]
            live = live & ~newly
            if not bool(live.any()):
                break
        td = step_mdp(td)
        # Finished rows ride along uncounted until few are left, then the batch is
        # compacted onto a smaller env (the state is all in the tensordict).
        if float(live.float().mean()) < compact_below:
            keep = live.nonzero().squeeze(-1)
            ids, td = ids[keep], td[keep]
            if hasattr(policy.actor, "keep_rows"):  # a planner with per-row state (its routes) keeps it
                policy.actor.keep_rows(keep)
            live = torch.ones(keep.numel(), dtype=torch.bool, device=dev)
            env = make_env(sc, batch_size=int(keep.numel()), device=device, seed=seed, geodesic=geodesic, **kw)
    seconds = time.perf_counter() - t0
    returns = paper_return(start_u, end_u, steps, outcome).float()  # the paper's ±100, whatever the world's
    if copies:  # every episode is the first one's
        for t in (outcome, returns, turn, steps):
            t[1:] = t[0]
        routes = [routes[0] for _ in routes]
    names = {v: k for k, v in OUTCOME.items()}
    return Episodes(
        outcome.cpu(), returns.cpu(), turn.cpu(), steps.cpu(), seconds,
        [np.asarray(r) for r in routes], [names[int(o)] for o in outcome[:record_routes].cpu()],
        1 if copies else episodes,
    )


def evaluate_policy(
    policy: nn.Module,
    scenario: str | Scenario | Mapping[str, Any],
    request: EvaluationRequest,
) -> dict[str, float]:
    """:func:`run_episodes` reduced to the metrics, with the amortised time per trajectory."""
    es = request.env
    ep = run_episodes(policy, scenario, request)
    m = episode_metrics(ep.outcome, ep.returns, ep.turn, ep.steps, es.world.step_length, es.world.turn_limit_deg)
    m["seconds_per_trajectory_batched"] = ep.seconds / ep.flown
    return m


@torch.no_grad()
def planning_time(
    actor: nn.Module,
    scenario: str | Scenario | Mapping[str, Any],
    request: EvaluationRequest | None = None,
    compile: bool = False,
) -> dict[str, float]:
    """``M_t`` as on board: one trajectory at batch 1, observe-act-step until it ends;
    ``request.episodes`` trajectories (5 without a request), deterministic, from its
    jittered starts, in its env, on its device.

    Each trajectory is timed from its first observation to its last step; the mean
    is over the successful ones (NaN when none), and the mean time per step over
    all. ``compile=True`` fuses observe-act-step with ``torch.compile`` first (its
    compilation, once per actor and map, is reported apart, not in ``M_t``): at
    batch 1 the cost is the number of small tensor operations, which fusing cuts.
    ``planning_field_seconds`` is the part of ``M_t`` spent solving the map's geodesic
    field (at the first observation and when a circle appears; 0 on the paper's field).
    """

    request = request or EvaluationRequest(episodes=5)
    trajectories, es = request.episodes, request.env
    sc = with_start_jitter(resolve_scenario(scenario), request.jitter_radius, request.jitter_heading_deg)
    env = make_env(sc, batch_size=1, device=request.device, seed=request.seed, **es.env_kwargs(reward=False))
    geodesic = es.attraction == "geodesic"
    kernel = WorldKernel(env.base_env, es.apf, es.reward_baseline, observe_previous_action=es.observe_previous_action,
                         probe_spacing=es.probe_step, route_preview=es.route_preview,
                         geodesic=es.geodesic_fields(env.base_env.size) if geodesic else None)
    act = deterministic_action_fn(actor)

    def plan_step(position, heading, goal, centers, radii, appear_at, steps, potential, prev_action, preview, field):
        state = WorldState(position, heading, goal, centers, radii, appear_at, steps, potential, prev_action, preview)
        nxt, _, outcome = kernel.step(state, act(kernel.observation(state)), field)
        return nxt.position, nxt.heading, nxt.steps, nxt.potential, nxt.prev_action, nxt.preview, outcome

    compile_seconds = 0.0
    step_fn = plan_step
    compiled = False
    if compile:
        s = kernel.state_from(env.reset())
        f0 = kernel.field_for(s, s.steps + 1) if geodesic else None
        t0 = time.perf_counter()
        try:
            fused = torch.compile(plan_step, dynamic=False)
            fused(s.position, s.heading, s.goal, s.centers, s.radii, s.appear_at, s.steps, s.potential, s.prev_action,
                  s.preview, f0)
            step_fn, compiled = fused, True
        except Exception as exc:  # noqa: BLE001 - no C++ compiler, unsupported op: plan eagerly
            warnings.warn(f"torch.compile of the planning step failed ({exc}); timing M_t eagerly", stacklevel=2)
        compile_seconds = time.perf_counter() - t0
    times, per_step, ok, solving = [], [], [], []
    for _ in range(trajectories):
        if geodesic:  # a fresh memo: each trajectory pays for solving its map's fields
            kernel.geodesic = es.geodesic_fields(env.base_env.size)
        td0 = env.reset()
        t_solve = time.perf_counter()
        s = kernel.state_from(td0)  # the first observation's probes: the map's field is solved here
        t_solve = t_first = time.perf_counter() - t_solve if geodesic else 0.0
        pos, heading, steps, potential, prev, preview = s.position, s.heading, s.steps, s.potential, s.prev_action, s.preview
        # The geodesic field changes only when a circle appears: the steps at which one
        # does, known from the map, are when a new field is taken from the memo (solved
        # then, inside the timed trajectory, as on board); every other step reuses it.
        appear = sorted({int(t) for t in s.appear_at.flatten().tolist() if int(t) > 0}) if geodesic else []
        field = None
        n = 0
        t0 = time.perf_counter()
        if geodesic:
            field = kernel.field_for(s, steps + 1)
            t_solve += time.perf_counter() - t0
        while True:
            if appear and n + 1 == appear[0]:  # the step that lands on an appearance
                appear.pop(0)
                t1 = time.perf_counter()
                field = kernel.field_for(s, steps + 1)
                t_solve += time.perf_counter() - t1
            pos, heading, steps, potential, prev, preview, outcome = step_fn(
                pos, heading, s.goal, s.centers, s.radii, s.appear_at, steps, potential, prev, preview, field
            )
            n += 1
            if int(outcome) != OUTCOME["flying"]:
                break
        dt = time.perf_counter() - t0 + t_first
        times.append(dt)
        solving.append(t_solve)
        per_step.append(dt / n)
        ok.append(int(outcome) == OUTCOME["success"])
    good = [t for t, s_ok in zip(times, ok, strict=True) if s_ok]
    solved = [t for t, s_ok in zip(solving, ok, strict=True) if s_ok]
    return {
        "planning_seconds": sum(good) / len(good) if good else math.nan,
        "planning_field_seconds": (sum(solved) / len(solved) if solved else math.nan) if geodesic else 0.0,
        "planning_seconds_per_step": sum(per_step) / len(per_step),
        "planning_trajectories": trajectories,
        "planning_successes": sum(ok),
        "planning_compile_seconds": compile_seconds,
        "planning_compiled": float(compiled),
    }


def evaluate_scenarios(
    policy: nn.Module,
    scenarios: list[Any],
    request: EvaluationRequest,
    planning_trajectories: int = 3,
    record_routes: int = 0,
    label: str = "policy",
    compile_planner: bool = False,
    input_class: str | None = None,
) -> list[dict[str, Any]]:
    """One row of metrics per scenario (the ``i``-th flown from ``request.seed + i``), with
    the mode, N, M_t both ways and the length bound.

    ``input_class``: what ``policy`` knows when it flies (:mod:`uavrl.config.provenance`); by
    default the class of the request's env section's observation."""
    es, seed, mode = request.env, request.seed, request.mode
    jitter_radius, jitter_heading_deg = request.jitter_radius, request.jitter_heading_deg
    rows = []
    for i, scenario in enumerate(scenarios):
        sc = resolve_scenario(scenario)
        ep = run_episodes(policy, sc, replace(request, seed=seed + i), record_routes)
        row: dict[str, Any] = {"policy": label, "input_class": input_class or class_of(es), "scenario": sc.name,
                               "mode": mode, "jitter_radius": jitter_radius, "jitter_heading_deg": jitter_heading_deg,
                               "seed": seed + i}
        row.update(episode_metrics(ep.outcome, ep.returns, ep.turn, ep.steps, es.world.step_length, es.world.turn_limit_deg))
        row["seconds_per_trajectory_batched"] = ep.seconds / ep.flown
        if planning_trajectories:  # learned actors only (see planning_time)
            row.update(planning_time(policy, sc, replace(request, episodes=planning_trajectories, mode="deterministic"),
                                     compile=compile_planner))
        if sc.target.position is not None:
            bound = shortest_path_length(sc)
            row["shortest_length"] = bound
            row["length_gap"] = row["length"] / bound - 1 if row["success_rate"] > 0 else math.nan
        row["routes"] = [r.tolist() for r in ep.routes]
        row["route_outcomes"] = ep.route_outcomes
        rows.append(row)
    return rows


def evaluation_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table in the layout of the paper's Tables 2 and 3."""

    def f(v, fmt):
        return "" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    head = ("| map | policy | inputs | mode | N | M_s | M_r | M_a | M_a (deg) | M_l | shortest | gap | "
            "M_t batch 1 (s) | M_t batched (s) | crash | range exceeded |")
    lines = [head, "|" + "---|" * 16]
    for r in rows:
        mode = r["mode"] + (f", jitter {r['jitter_radius']:g}/±{r['jitter_heading_deg']:g}°" if r["jitter_radius"] or r["jitter_heading_deg"] else "")
        lines.append(
            f"| {r['scenario']} | {r['policy']} | {r.get('input_class', '')} | {mode} | {r['episodes']} | {r['success_rate']:.1%} | {f(r['return'], '.2f')} | "
            f"{f(r['smoothness'], '.2f')} | {f(r['smoothness_deg'], '.1f')} | {f(r['length'], '.1f')} | "
            f"{f(r.get('shortest_length'), '.1f')} | {f(r.get('length_gap'), '+.1%')} | {f(r.get('planning_seconds'), '.4f')} | "
            f"{f(r['seconds_per_trajectory_batched'], '.5f')} | {r['crash_rate']:.1%} | {r['range_exceeded_rate']:.1%} |"
        )
    return "\n".join([*lines, "", f"M_r: {SCORING_REWARD}, for every row."])
