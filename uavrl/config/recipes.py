"""Recipes: one YAML file describes a whole run, typed and validated before anything runs.

A recipe may ``extends: other.yaml`` (a path relative to the file) and override
any of its keys; the command line overrides keys too (``algorithm.lr=1e-3``,
``curriculum.0.timesteps=5000``). Every key is known and typed: an unknown key,
a wrong type, a value out of range, a missing file or an unknown scenario is a
:class:`RecipeError` naming ``file:key`` and what was expected.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
import yaml

from uavrl.world.apf import ApfParams
from uavrl.world.env import WorldParams
from uavrl.world.geodesic import GeodesicFields
from uavrl.world.scenarios import PAPER_SCENARIOS, Scenario, ScenarioError, resolve_scenario
from uavrl.world.stack import observation_size

__all__ = [
    "RecipeError",
    "EnvSection",
    "Stage",
    "SacSection",
    "TD3Section",
    "PPOSection",
    "SmoothnessSection",
    "GuidanceSection",
    "AlgorithmSection",
    "NetworkSection",
    "SelectSection",
    "TrainingSection",
    "EvaluationSection",
    "TrackingSection",
    "Recipe",
    "load_recipe",
    "recipe_from_mapping",
    "recipe_to_dict",
    "flatten",
    "apply_overrides",
]


class RecipeError(ValueError):
    """A recipe that cannot run; the message names ``file:key``."""


def _check(cond: bool, key: str, expected: str, got: Any) -> None:
    if not cond:
        raise ValueError(f"{key}: expected {expected}, got {got!r}")


@dataclass(frozen=True)
class EnvSection:
    """The environment: parallel UAVs, potential field, vehicle, reward shaping."""

    num_envs: int = 8
    apf: ApfParams = field(default_factory=ApfParams)
    world: WorldParams = field(default_factory=WorldParams)
    reward_baseline: float = 0.5
    action_rate_penalty: float = 0.0  # reward -= c * |a_t - a_{t-1}| (0 = the paper)
    # "paper": U_t - U_{t+1} - R_0; "potential": U_t - gamma U_{t+1} - R_0;
    # "geodesic": D_t - D_{t+1} - R_0, D the distance to the goal around the circles
    shaping: Literal["paper", "potential", "geodesic"] = "paper"
    # "paper": the field attracts by the straight-line distance to the goal (eq. 12);
    # "geodesic": by the distance round the circles (observation and reward)
    attraction: Literal["paper", "geodesic"] = "paper"
    observe_previous_action: bool = False  # the observation's 34th number: a_{t-1} (False = the paper's 33)
    # > 0: the observation's last two numbers, (sin, cos) of the angle from the heading to
    # the point this far down the geodesic field (0: none, the paper's observation)
    route_preview: float = 0.0
    # > 0: the critics (not the policy) also read (sin, cos) of the angle to the point this
    # far down the geodesic field: a privileged input in training only (asymmetric actor-critic)
    critic_preview: float = 0.0

    @property
    def observation_size(self) -> int:
        return observation_size(self.observe_previous_action, self.route_preview)

    def env_kwargs(self, reward: bool = True, gamma: float = 0.99) -> dict[str, Any]:
        """This section as :func:`uavrl.world.stack.make_env`'s keywords: the one place a
        recipe's env becomes an env. ``reward=False`` leaves out what only training
        reads (the reward's penalties and shaping, the critics' privileged inputs): an
        evaluation scores every route with the paper's reward apart. ``gamma``: the discount of ``shaping: potential``."""
        kw: dict[str, Any] = {
            "apf": self.apf, "world": self.world, "reward_baseline": self.reward_baseline,
            "observe_previous_action": self.observe_previous_action, "attraction": self.attraction,
            "route_preview": self.route_preview,
        }
        if reward:
            kw.update(action_rate_penalty=self.action_rate_penalty, shaping=self.shaping, shaping_gamma=gamma,
                      critic_preview=self.critic_preview)
        return kw

    @property
    def critic_keys(self) -> tuple[tuple[str, int], ...]:
        """The critics' privileged inputs beside the observation: (key, size) each."""
        return (("critic_preview", 2),) if self.critic_preview else ()

    def geodesic_fields(self, map_size: tuple[float, float], memo: int = 512) -> GeodesicFields:
        """The memo (``memo`` maps) of geodesic fields for maps of ``map_size``, solved as
        the env solves them (its default margin and solver): every section-driven caller's
        builder."""
        return GeodesicFields(tuple(map_size), memo=memo)

    def __post_init__(self) -> None:
        _check(self.num_envs >= 1, "num_envs", "an integer >= 1", self.num_envs)
        _check(self.action_rate_penalty >= 0, "action_rate_penalty", "a number >= 0", self.action_rate_penalty)
        for key in ("shaping", "attraction"):  # the loader checks a file's; this, a section built in code
            choices = typing.get_args(typing.get_type_hints(EnvSection)[key])
            _check(getattr(self, key) in choices, key, f"one of {list(choices)}", getattr(self, key))
        _check(isinstance(self.route_preview, (int, float)) and not isinstance(self.route_preview, bool)
               and 0 <= self.route_preview <= 100, "route_preview", "a distance in [0, 100] (0: no preview)",
               self.route_preview)
        _check(isinstance(self.critic_preview, (int, float)) and not isinstance(self.critic_preview, bool)
               and 0 <= self.critic_preview <= 100, "critic_preview", "a distance in [0, 100] (0: none)",
               self.critic_preview)
        _check(not (self.critic_preview and self.route_preview), "critic_preview",
               "0 when route_preview is set (the policy and its critics already read the preview)", self.critic_preview)
        _check(not self.route_preview or self.attraction == "geodesic", "route_preview",
               "0 unless attraction is 'geodesic' (the preview descends the geodesic field)", self.route_preview)

    @property
    def probe_step(self) -> float:
        """The probes' spacing along each ray: the world's step length (the paper's)."""
        return float(self.world.step_length)


@dataclass(frozen=True)
class Stage:
    """One curriculum stage: a scenario (name, YAML path or mapping) and a budget."""

    scenario: Any = "train_open"
    timesteps: int = 100_000
    name: str | None = None

    def __post_init__(self) -> None:
        _check(self.timesteps >= 1, "timesteps", "an integer >= 1", self.timesteps)

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        return self.scenario if isinstance(self.scenario, str) else "custom"


@dataclass(frozen=True)
class SacSection:
    """The temperature: ``alpha: auto`` (the default) learns it, from 1.0, towards
    ``target_entropy``; ``alpha: <number>`` fixes it at that value."""

    alpha: float | Literal["auto"] = "auto"
    target_entropy: float | None = None  # None: -dim(action)
    alpha_lr: float | None = None  # None: algorithm.lr

    def __post_init__(self) -> None:
        _check(self.alpha == "auto" or self.alpha > 0, "alpha", "'auto' or a number > 0", self.alpha)
        _check(self.alpha_lr is None or self.alpha_lr > 0, "alpha_lr", "a number > 0 or null", self.alpha_lr)

    @property
    def learns_alpha(self) -> bool:
        """Whether the temperature is learned (an alpha optimiser exists)."""
        return self.alpha == "auto"

    @property
    def initial_alpha(self) -> float:
        """The temperature's value at the start (the fixed value when not learned)."""
        return 1.0 if self.alpha == "auto" else float(self.alpha)


@dataclass(frozen=True)
class TD3Section:
    policy_delay: int = 2
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    exploration_noise: float = 0.1
    #: weight of ``mean(z^2)`` in the actor's loss, z the actor's output before tanh:
    #: keeps the deterministic actor out of tanh's flat ends, where the Q gradient
    #: vanishes (and CAPS's terms are zero), so a saturated actor can come back.
    preactivation_l2: float = 0.0

    def __post_init__(self) -> None:
        _check(self.policy_delay >= 1, "policy_delay", "an integer >= 1", self.policy_delay)
        for k in ("policy_noise", "noise_clip", "exploration_noise", "preactivation_l2"):
            _check(getattr(self, k) >= 0, k, "a number >= 0", getattr(self, k))


@dataclass(frozen=True)
class PPOSection:
    frames_per_batch: int = 2048
    epochs: int = 10
    clip_epsilon: float = 0.2
    gae_lambda: float = 0.95
    entropy_coef: float = 0.0

    def __post_init__(self) -> None:
        _check(self.frames_per_batch >= 1, "frames_per_batch", "an integer >= 1", self.frames_per_batch)
        _check(self.epochs >= 1, "epochs", "an integer >= 1", self.epochs)
        _check(0 < self.clip_epsilon < 1, "clip_epsilon", "a number in (0, 1)", self.clip_epsilon)
        _check(0 <= self.gae_lambda <= 1, "gae_lambda", "a number in [0, 1]", self.gae_lambda)


@dataclass(frozen=True)
class SmoothnessSection:
    """Smooth policies by regularising the actor (CAPS, Mysore et al. 2021), any algorithm.

    Added to the actor's loss: ``temporal * |pi(s_t) - pi(s_t+1)|`` (consecutive
    states of a transition) and ``spatial * |pi(s) - pi(s + eps)|`` with
    ``eps ~ N(0, SPATIAL_SIGMA^2)`` per observation number (CAPS's 0.05); ``pi`` is the
    deterministic action. 0 and 0: the paper's losses.
    """

    temporal: float = 0.0
    spatial: float = 0.0

    def __post_init__(self) -> None:
        _check(self.temporal >= 0, "temporal", "a number >= 0", self.temporal)
        _check(self.spatial >= 0, "spatial", "a number >= 0", self.spatial)

    @property
    def enabled(self) -> bool:
        return self.temporal > 0 or self.spatial > 0


@dataclass(frozen=True)
class GuidanceSection:
    """Imitate a teacher on the states the policy flies (:mod:`uavrl.learning.guidance`).

    ``weight * |pi(s) - a_teacher(s)|^2`` is added to the actor's loss on every
    transition (``pi`` the deterministic action; 0: off, the paper's losses).
    ``teacher``: ``"pilot"``, the shortest-route pilot (it reads the whole map, in
    training only), keeping its clearance of 4 from the circles, aiming ``lookahead``
    along its route (a longer one turns more gently back onto it) and planning again
    once a UAV is 3 off its route; or ``"preview"``, field pursuit of the observation's
    route preview (:class:`uavrl.learning.guidance.PreviewLabels`; needs
    ``env.route_preview`` > 0; ``lookahead`` is the pilot's and unused), a label that is
    an exact function of the observation. ``gain`` < 1 turns only that share of the
    heading error to the pursued point each step (a UAV beside the route is labelled
    with a gentle turn back, not the turn limit).
    """

    weight: float = 0.0
    teacher: Literal["pilot", "preview"] = "pilot"
    lookahead: float = 6.0
    gain: float = 1.0

    def __post_init__(self) -> None:
        _check(self.weight >= 0, "weight", "a number >= 0", self.weight)
        _check(self.teacher in ("pilot", "preview"), "teacher", "'pilot' or 'preview'", self.teacher)
        _check(math.isfinite(self.gain) and 0 < self.gain <= 1, "gain", "a number in (0, 1]", self.gain)
        _check(self.lookahead > 0, "lookahead", "a number > 0", self.lookahead)


@dataclass(frozen=True)
class AlgorithmSection:
    """``sac``: the paper's 2018 form (V net + target V); ``sac_v2``: twin target Qs,
    learned temperature; ``td3``; ``ppo``. Table 1's values are the defaults of sac."""

    name: Literal["sac", "sac_v2", "td3", "ppo"] = "sac"
    lr: float = 3e-4
    gamma: float = 0.99
    batch_size: int = 256
    buffer_size: int = 1_000_000
    learning_starts: int = 1000
    updates_per_step: float = 1.0
    tau: float = 0.005
    sac: SacSection = field(default_factory=SacSection)
    td3: TD3Section = field(default_factory=TD3Section)
    ppo: PPOSection = field(default_factory=PPOSection)
    smoothness: SmoothnessSection = field(default_factory=SmoothnessSection)
    guidance: GuidanceSection = field(default_factory=GuidanceSection)
    # SAC and TD3: the critic's target from n-step returns, r_t + ... + gamma^(n-1) r_(t+n-1)
    # + gamma^n Q(s_(t+n), .), cut at the end of an episode (1: the one-step target).
    n_steps: int = 1

    def __post_init__(self) -> None:
        _check(self.lr > 0, "lr", "a number > 0", self.lr)
        _check(self.n_steps >= 1, "n_steps", "an integer >= 1", self.n_steps)
        _check(self.n_steps == 1 or self.name != "ppo", "n_steps",
               "1 for ppo (its advantage is GAE's, algorithm.ppo.gae_lambda); n-step returns are for sac, sac_v2, td3",
               self.n_steps)
        _check(0 <= self.gamma <= 1, "gamma", "a number in [0, 1]", self.gamma)
        _check(self.batch_size >= 1, "batch_size", "an integer >= 1", self.batch_size)
        if self.name == "sac":
            _check(self.batch_size % 2 == 0, "batch_size", "an even integer (the paper's SAC trains each Q net on half the batch)", self.batch_size)
        _check(self.buffer_size >= self.batch_size, "buffer_size", f"an integer >= batch_size ({self.batch_size})", self.buffer_size)
        _check(self.learning_starts >= 0, "learning_starts", "an integer >= 0", self.learning_starts)
        _check(self.updates_per_step > 0, "updates_per_step", "a number > 0", self.updates_per_step)
        _check(0 < self.tau <= 1, "tau", "a number in (0, 1]", self.tau)

    @property
    def off_policy(self) -> bool:
        return self.name != "ppo"


@dataclass(frozen=True)
class NetworkSection:
    actor: list[int] = field(default_factory=lambda: [512, 512, 512])
    critic: list[int] = field(default_factory=lambda: [512, 512, 512])
    activation: Literal["relu", "tanh", "elu"] = "relu"

    def __post_init__(self) -> None:
        for k in ("actor", "critic"):
            v = getattr(self, k)
            _check(len(v) >= 1 and all(n >= 1 for n in v), k, "a non-empty list of layer widths >= 1", v)


@dataclass(frozen=True)
class SelectSection:
    """Keep the best actor of the last stage on validation maps (:mod:`uavrl.learning.selection`).

    ``every`` timesteps of the last curriculum stage (0: off, the last actor is kept),
    the actor flies ``episodes`` episodes, each on its own random validation map, in
    each of ``modes``, from starts jittered by 5 and up to 10 degrees (the studies'
    jitter). The chosen actor: the one with the best mean success; of those tied, the
    one that turns least (``M_a`` of the first mode).
    """

    every: int = 0
    episodes: int = 200
    modes: list[Literal["deterministic", "stochastic"]] = field(default_factory=lambda: ["deterministic"])

    def __post_init__(self) -> None:
        _check(self.every >= 0, "every", "an integer >= 0 (0: off)", self.every)
        _check(self.episodes >= 1, "episodes", "an integer >= 1", self.episodes)
        _check(len(self.modes) >= 1 and len(set(self.modes)) == len(self.modes), "modes",
               "a non-empty list of distinct modes (deterministic, stochastic)", self.modes)

    @property
    def enabled(self) -> bool:
        return self.every > 0


@dataclass(frozen=True)
class TrainingSection:
    seed: int = 0
    device: str = "cpu"
    carry_buffer: bool = True  # the replay buffer carries over to the next stage
    checkpoint_every: int = 10_000  # timesteps
    checkpoint_buffer: bool = True  # save the replay buffer (its filled part) in checkpoints
    log_every: int = 1000  # timesteps
    precision: Literal["float32", "bf16"] = "float32"
    compile: bool = False
    output_dir: str = "outputs"
    progress: bool = True
    select: SelectSection = field(default_factory=SelectSection)

    def __post_init__(self) -> None:
        _check(self.checkpoint_every >= 1, "checkpoint_every", "an integer >= 1", self.checkpoint_every)
        _check(self.log_every >= 1, "log_every", "an integer >= 1", self.log_every)

        try:
            torch.device(self.device)
        except (RuntimeError, TypeError):
            raise ValueError(f"device: expected a torch device such as 'cpu' or 'cuda', got {self.device!r}") from None


@dataclass(frozen=True)
class EvaluationSection:
    scenarios: list[Any] = field(default_factory=list)
    episodes: int = 100
    mode: Literal["deterministic", "stochastic"] = "deterministic"
    jitter_radius: float = 0.0
    jitter_heading_deg: float = 0.0

    def __post_init__(self) -> None:
        _check(self.episodes >= 1, "episodes", "an integer >= 1", self.episodes)
        _check(self.jitter_radius >= 0, "jitter_radius", "a number >= 0", self.jitter_radius)
        _check(self.jitter_heading_deg >= 0, "jitter_heading_deg", "a number >= 0", self.jitter_heading_deg)


@dataclass(frozen=True)
class TrackingSection:
    enabled: bool = True
    experiment: str = "uavrl"
    run_name: str | None = None
    tracking_uri: str | None = None  # None: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db
    # Seconds the end of a run waits for an unreachable server before it keeps the
    # undelivered points on disk (``uavrl train --resume`` delivers them).
    drain_timeout: float = 30.0

    def __post_init__(self) -> None:
        _check(self.drain_timeout >= 0, "drain_timeout", "a number of seconds >= 0", self.drain_timeout)


@dataclass(frozen=True)
class Recipe:
    name: str = "recipe"
    env: EnvSection = field(default_factory=EnvSection)
    algorithm: AlgorithmSection = field(default_factory=AlgorithmSection)
    network: NetworkSection = field(default_factory=NetworkSection)
    curriculum: list[Stage] = field(default_factory=lambda: [Stage()])
    training: TrainingSection = field(default_factory=TrainingSection)
    evaluation: EvaluationSection = field(default_factory=EvaluationSection)
    tracking: TrackingSection = field(default_factory=TrackingSection)

    def __post_init__(self) -> None:
        _check(len(self.curriculum) >= 1, "curriculum", "at least one stage", self.curriculum)
        g = self.algorithm.guidance
        if g.weight > 0 and g.teacher == "preview":
            _check(self.env.route_preview > 0, "algorithm.guidance.teacher",
                   "'pilot' unless env.route_preview > 0 (the 'preview' teacher reads the preview)", g.teacher)
        # TorchRL's TD3Loss builds the next state's Q input from what the actor reads
        # (value_loss selects the actor's in_keys of step_mdp), so a Q net with inputs of
        # its own would find them missing there; SACLoss and PPO's value net have no such limit.
        _check(not (self.env.critic_preview and self.algorithm.name == "td3"), "env.critic_preview",
               "0 for td3 (TorchRL's TD3Loss gives its Q nets only the actor's inputs at the next state); "
               "sac, sac_v2 or ppo", self.env.critic_preview)

    @property
    def total_timesteps(self) -> int:
        return sum(s.timesteps for s in self.curriculum)


# ---------------------------------------------------------------------------
# Building typed sections from mappings


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is list:
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    if tp is type(None):
        return "null"
    if dataclasses.is_dataclass(tp) or tp is dict:
        return "a mapping"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(tp, str(tp))


def _convert(value: Any, tp: Any, key: str, source: Mapping[str, str]) -> Any:
    origin = typing.get_origin(tp)
    where = source.get(key, source.get("", "<recipe>"))

    def fail() -> RecipeError:
        return RecipeError(f"{where}:{key}: expected {_type_name(tp)}, got {value!r}")

    if tp is Any:
        return value
    if tp is dict or origin is dict:
        if not isinstance(value, Mapping):
            raise fail()
        return dict(value)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise fail()
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(value, a, key, source)
            except RecipeError:
                continue
        raise fail()
    if origin is list:
        if not isinstance(value, list):
            raise fail()
        (item,) = typing.get_args(tp)
        return [_convert(v, item, f"{key}.{i}", source) for i, v in enumerate(value)]
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise fail()
        return _build(tp, value, key, source)
    if tp is bool:
        if not isinstance(value, bool):
            raise fail()
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail()
        return value
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads 1e-3 (no dot) as a string; accept what a person means.
            try:
                number = float(value)
            except ValueError:
                raise fail() from None
            if not math.isfinite(number):
                raise fail()
            return number
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise fail()
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise fail()
        return value
    raise fail()  # pragma: no cover


def _build(cls: type, data: Mapping[str, Any], prefix: str, source: Mapping[str, str]) -> Any:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for k in data:
        if k not in names:
            key = f"{prefix}.{k}" if prefix else str(k)
            where = source.get(key, source.get("", "<recipe>"))
            gone = f" (removed: every run uses {REMOVED_KEYS[_removed(key)]!r})" if _removed(key) else ""
            raise RecipeError(f"{where}:{key}: unknown key{gone}; expected one of {', '.join(names)}")
    kwargs = {}
    for name in names:
        if name in data:
            key = f"{prefix}.{name}" if prefix else name
            kwargs[name] = _convert(data[name], hints[name], key, source)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        msg = str(exc)
        field_name = msg.split(":", 1)[0]
        key = f"{prefix}.{field_name}" if prefix else field_name
        where = source.get(key, source.get(prefix, source.get("", "<recipe>")))
        raise RecipeError(f"{where}:{key}:{msg.split(':', 1)[1] if ':' in msg else ' ' + msg}") from None


def _validate_scenarios(recipe: Recipe, source: Mapping[str, str]) -> None:
    checks = [(f"curriculum.{i}.scenario", s.scenario) for i, s in enumerate(recipe.curriculum)]
    checks += [(f"evaluation.scenarios.{i}", s) for i, s in enumerate(recipe.evaluation.scenarios)]
    for key, scenario in checks:
        where = source.get(key, source.get("", "<recipe>"))
        if not isinstance(scenario, (str, Mapping)):
            raise RecipeError(f"{where}:{key}: expected a scenario name, a YAML path or a mapping, got {scenario!r}")
        try:
            resolve_scenario(scenario, f"{where}:{key}")
        except ScenarioError as exc:
            text = str(exc)
            if not text.startswith(f"{where}:{key}"):
                text = f"{where}:{key}: {text}"
            raise RecipeError(text) from None


#: Keys of earlier releases, gone from the recipe (each had one value that every run used),
#: with that value. A recipe saved in a model, a checkpoint or a run carries them; it
#: loads when each holds that value. A file of the user's naming one fails as any unknown
#: key does, with this hint.
REMOVED_KEYS = {
    "algorithm.loss_function": "l2",
    "algorithm.ppo.critic_coef": 0.5,
    "algorithm.ppo.max_grad_norm": 0.5,
    "env.apf.classic_min_distance": 1e-3,
    "training.checkpoint_artifacts": True,
    # set by no shipped or reported recipe (the env's own keywords remain, uavrl.make_env)
    "env.turn_penalty": 0.0,
    "env.action_rate_power": 1.0,
    "env.geodesic_margin": 5.0,
    "env.geodesic_solver": "stencil",
    "env.probe_spacing": None,
    "env.compile_probes": False,
    "algorithm.smoothness.spatial_sigma": 0.05,
    "algorithm.smoothness.magnitude": 0.0,
    "algorithm.smoothness.power": 1.0,
    "algorithm.guidance.margin": 4.0,
    "algorithm.guidance.replan_distance": 3.0,
    "algorithm.guidance.line_of_sight": False,
    "algorithm.guidance.veer_left": 0.0,
    "algorithm.imitation": 0.0,
    "algorithm.lr_end": None,
    "curriculum.*.demonstrations": 0,
    "curriculum.*.expert_margin": 4.0,
    "training.select.jitter_radius": 5.0,
    "training.select.jitter_heading_deg": 10.0,
    "training.select.tolerance": 0.0,
    "training.select.prefer": "smoothness",
    "training.select.emergent": 0.0,
}


def _removed(key: str) -> str | None:
    """The :data:`REMOVED_KEYS` entry ``key`` (``curriculum.3.x``) falls under, if any."""
    parts = key.split(".")
    general = ".".join("*" if p.isdigit() else p for p in parts)
    return key if key in REMOVED_KEYS else general if general in REMOVED_KEYS else None


def _saved_form(data: Mapping[str, Any], source: str) -> dict[str, Any]:
    """A recipe saved by an earlier release in today's form: its removed keys dropped
    (:data:`REMOVED_KEYS`; another value than the one every run used is an error), and
    SAC's temperature in one key (``fixed_alpha: true`` with ``alpha_init: x`` is
    ``alpha: x``; a learned temperature's start lives in the checkpoint's state)."""
    data = copy.deepcopy(dict(data))
    for key, value in REMOVED_KEYS.items():
        *path, last = key.split(".")
        nodes = [data]
        for part in path:
            nodes = [n for node in nodes for n in
                     ((node if isinstance(node, list) else []) if part == "*" else
                      [node.get(part)] if isinstance(node, dict) else [])]
        for i, node in enumerate(nodes):
            if isinstance(node, dict) and last in node and node.pop(last) != value:
                where = key.replace("*", str(i))
                raise RecipeError(f"{source}:{where}: this key is gone (every run now uses {value!r}); "
                                  "the file was saved with another value")
    sac = data.get("algorithm", {}).get("sac") if isinstance(data.get("algorithm"), dict) else None
    if isinstance(sac, dict) and ("alpha_init" in sac or "fixed_alpha" in sac):
        start, fixed = sac.pop("alpha_init", None), sac.pop("fixed_alpha", None)
        if sac.get("alpha") in (None, "auto"):
            sac["alpha"] = float(start if start is not None else 1.0) if fixed else "auto"
    return data


def recipe_from_mapping(data: Mapping[str, Any], source: Mapping[str, str] | str = "<recipe>",
                        saved: bool = False) -> Recipe:
    """Build and validate a :class:`Recipe` from a mapping (``extends`` already resolved).
    ``saved``: the recipe a model, checkpoint or run was saved with, maybe by an earlier
    release (:func:`_saved_form`)."""
    src = {"": source} if isinstance(source, str) else dict(source)
    if saved:
        data = _saved_form(data, src.get("", "<recipe>"))
    recipe = _build(Recipe, data, "", src)
    _validate_scenarios(recipe, src)
    return recipe


# ---------------------------------------------------------------------------
# Files, inheritance, overrides


def _read_yaml(path: Path, key: str = "") -> dict[str, Any]:
    if not path.is_file():
        raise RecipeError(f"{path}:{key or '<file>'}: no such recipe file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise RecipeError(f"{path}:<file>: not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise RecipeError(f"{path}:<file>: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _merge(base: dict, over: Mapping, origin: str, source: dict[str, str], prefix: str = "") -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v, origin, source, key)
        else:
            out[k] = copy.deepcopy(v)
            for existing in [s for s in source if s == key or s.startswith(key + ".")]:
                del source[existing]
            _mark(v, key, origin, source)
    return out


def _mark(value: Any, key: str, origin: str, source: dict[str, str]) -> None:
    source[key] = origin
    if isinstance(value, Mapping):
        for k, v in value.items():
            _mark(v, f"{key}.{k}", origin, source)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _mark(v, f"{key}.{i}", origin, source)


def _load_tree(path: Path, source: dict[str, str], seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    path = path.resolve() if path.is_absolute() else path
    if path.resolve() in [p.resolve() for p in seen]:
        raise RecipeError(f"{path}:extends: recipes extend each other in a cycle")
    data = _read_yaml(path)
    if "defaults" in data:
        raise RecipeError(f"{path}:defaults: unknown key; the parent recipe is named by `extends:`")
    parent = data.pop("extends", None)
    base: dict[str, Any] = {}
    if parent is not None:
        if not isinstance(parent, str):
            raise RecipeError(f"{path}:extends: expected a path to a recipe file, got {parent!r}")
        parent_path = (path.parent / parent) if not Path(parent).is_absolute() else Path(parent)
        if not parent_path.is_file():
            raise RecipeError(f"{path}:extends: no such recipe file {parent_path}")
        base = _load_tree(parent_path, source, (*seen, path))
    return _merge(base, data, str(path), source)


def _set_path(data: dict[str, Any], dotted: str, value: Any, origin: str) -> None:
    parts = dotted.split(".")
    node: Any = data
    for i, p in enumerate(parts[:-1]):
        key = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not p.isdigit() or int(p) >= len(node):
                raise RecipeError(f"{origin}:{key}: expected an index below {len(node)}")
            node = node[int(p)]
        else:
            if p not in node or node[p] is None:
                node[p] = {}
            node = node[p]
            if not isinstance(node, (dict, list)):
                raise RecipeError(f"{origin}:{key}: is a value, not a section")
    last = parts[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise RecipeError(f"{origin}:{dotted}: expected an index below {len(node)}")
        node[int(last)] = value
    else:
        node[last] = value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str], source: dict[str, str]) -> dict[str, Any]:
    """Apply ``key.path=value`` overrides (values parsed as YAML) to a recipe mapping."""
    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise RecipeError(f"command line:{item}: expected key.path=value")
        key, text = item.split("=", 1)
        key = key.strip()
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            value = text
        origin = f"command line ({item})"
        _set_path(data, key, value, origin)
        _mark(value, key, origin, source)
    return data


def load_recipe(path: str | Path, overrides: Sequence[str] = ()) -> Recipe:
    """Load ``path`` (resolving ``extends``), apply overrides, validate."""
    data, source = load_recipe_mapping(path, overrides)
    return recipe_from_mapping(data, source)


def load_recipe_mapping(path: str | Path, overrides: Sequence[str] = ()) -> tuple[dict[str, Any], dict[str, str]]:
    path = Path(path)
    source: dict[str, str] = {"": str(path)}
    data = _load_tree(path, source)
    data.setdefault("name", path.stem)
    # Overrides may name any key, also one the files leave at its default.
    data = _merge(recipe_to_dict(Recipe()), data, str(path), {})
    data = apply_overrides(data, overrides, source)
    # Scenario paths in a recipe are relative to the file that names them.
    for i, stage in enumerate(data.get("curriculum", []) or []):
        _relative_scenario(stage, "scenario", source.get(f"curriculum.{i}.scenario", str(path)))
    return data, source


def _relative_scenario(node: Any, key: str, origin: str) -> None:
    if isinstance(node, dict) and isinstance(node.get(key), str) and node[key].endswith((".yaml", ".yml")):
        p = Path(node[key])
        if not p.is_absolute() and not origin.startswith("command line"):
            node[key] = str(Path(origin).parent / p)


def recipe_to_dict(recipe: Recipe) -> dict[str, Any]:
    """The fully resolved recipe as plain data (for MLflow and checkpoints)."""
    return dataclasses.asdict(recipe)


def self_contained(data: dict[str, Any]) -> dict[str, Any]:
    """``recipe_to_dict``'s data with every scenario file replaced by its mapping, so the
    recipe loads on a machine without those files (a shipped ``model.pt``)."""

    def inline(scenario: Any) -> Any:
        if isinstance(scenario, str) and scenario not in PAPER_SCENARIOS and Path(scenario).is_file():
            return dict(_read_yaml(Path(scenario)))
        return scenario

    out = copy.deepcopy(data)
    for stage in out.get("curriculum", []):
        stage["scenario"] = inline(stage["scenario"])
    ev = out.get("evaluation", {})
    ev["scenarios"] = [inline(s) for s in ev.get("scenarios", [])]
    return out


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists by index)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten(v, key))
        elif isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v):
            for i, x in enumerate(v):
                out.update(flatten(x, f"{key}.{i}"))
        else:
            out[key] = v
    return out


def stage_scenario(stage: Stage) -> Scenario:
    return resolve_scenario(stage.scenario)
