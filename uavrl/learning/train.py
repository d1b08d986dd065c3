"""Training: curriculum stages, the collect/update loop, tracking, checkpoints and resume.

Read top to bottom: ``train`` sets the run up (tracker, algorithm, buffer, state,
or all of them from a checkpoint), then :class:`_Run` runs each stage: make its
env and collector, then collect, learn (:class:`ReplayLearner` for SAC and TD3,
:class:`RolloutLearner` for PPO), log, checkpoint. Stage k+1 starts from all of
stage k's learned parameters (the same modules carry on), and from its replay
buffer when ``training.carry_buffer`` is set.

A resumed run is the same run: a checkpoint holds everything random that the env
and the loop own (the global generator, the env's generator, PPO's shuffling
generator), the episodes in flight (the collector's carried tensordict), the
filled part of the replay buffer, the learner's counters, and the tracking
operations not yet delivered. On resume the run repeats the steps after its last
checkpoint exactly, and the points its earlier process had already logged for
them are left out (:meth:`uavrl.records.tracking.Tracker.skip_logged_points`).
"""

from __future__ import annotations

import json
import math
import sys
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDictBase
from torchrl._utils import timeit
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import TransformedEnv
from tqdm.auto import tqdm

from uavrl.config.provenance import INPUT_CLASS_TAG, provenance
from uavrl.config.recipes import (
    Recipe,
    Stage,
    flatten,
    recipe_from_mapping,
    recipe_to_dict,
    self_contained,
    stage_scenario,
)
from uavrl.learning.algos import Algorithm, make_algorithm
from uavrl.learning.algos.base import (
    DEMONSTRATION_KEY,
    EXPERT_ACTION_KEY,
    ONE_STEP_NEXT_OBSERVATION,
    TRANSITION_KEYS,
)
from uavrl.learning.selection import PolicySelection
from uavrl.learning.stopping import STOP, Interrupted, handle_signals, stop_point, writing
from uavrl.records.checkpoint import (
    buffer_state,
    load_buffer_state,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from uavrl.records.run_checkpoints import (
    CHECKPOINT_ARTIFACT,
    CHECKPOINT_TAG,
    fetch_checkpoint,
    find_checkpoint,
)
from uavrl.records.tracking import (
    git_commit,
    make_tracker,
    read_spool,
)
from uavrl.records.urls import masked, masked_values
from uavrl.world.physics import OUTCOME
from uavrl.world.stack import make_env

if TYPE_CHECKING:  # the annotation's; guidance_labels imports them where it uses them
    from uavrl.learning.guidance import PilotLabels, PreviewLabels

__all__ = [
    "NonFiniteLoss",
    "StopTraining",
    "TrainResult",
    "train",
    "make_train_env",
    "make_replay_buffer",
    "ReplayLearner",
    "RolloutLearner",
]

#: 2: episodes in flight, generators, learner state, tracking ops and an id are in it.
CHECKPOINT_VERSION = 2
SPOOL_NAME = "tracking-pending.json"
#: The sections timed with TorchRL's ``timeit`` and logged as ``time/<name>``.
TIMED = ("collect", "buffer", "update", "select", "log", "checkpoint")
#: The tag of a finished run's training wall clock in seconds (every process of it summed).
TRAIN_SECONDS_TAG = "uavrl.train_seconds"


class NonFiniteLoss(RuntimeError):
    """A loss became NaN or infinite."""


class StopTraining(Exception):
    """Raised by a ``progress`` hook to end the run early on purpose (a tune's pruner):
    the run ends KILLED, tagged ``uavrl.stopped`` with the reason, and this propagates."""


@dataclass
class EpisodeWindow:
    """The last ``size`` finished training episodes: returns and outcomes."""

    size: int = 50
    returns: deque = field(default_factory=lambda: deque(maxlen=50))
    outcomes: deque = field(default_factory=lambda: deque(maxlen=50))
    episodes: int = 0

    def add(self, returns: torch.Tensor, outcomes: torch.Tensor) -> None:
        self.returns.extend(returns.tolist())
        self.outcomes.extend(outcomes.tolist())
        self.episodes += len(returns)

    def rate(self, outcome: str) -> float:
        if not self.outcomes:
            return math.nan
        return sum(o == OUTCOME[outcome] for o in self.outcomes) / len(self.outcomes)

    def mean_return(self) -> float:
        return sum(self.returns) / len(self.returns) if self.returns else math.nan


@dataclass
class TrainState:
    stage: int = 0
    stage_frames: int = 0
    total_frames: int = 0
    last_checkpoint: int = 0
    last_log: int = 0
    window: EpisodeWindow = field(default_factory=EpisodeWindow)
    curve: list[tuple[int, float, float]] = field(default_factory=list)  # (step, return_ma50, success_ma50)
    stage_starts: list[int] = field(default_factory=list)  # total_frames where each stage began
    # No off-policy updates before this timestep: set on a resume whose buffer was
    # not checkpointed, so the first updates sample ``learning_starts`` fresh transitions
    # (less the few that n-step returns still hold back).
    warmup_until: int = 0
    # Wall-clock seconds of training so far (from the call of ``train``: setup, every
    # stage and selection, not the final evaluation), summed over the processes of a
    # resumed run; ``clocked`` is False for a run resumed from a checkpoint without it.
    train_seconds: float = 0.0
    clocked: bool = True
    # Where those seconds went: each ``timeit`` section's total (collect, update,
    # select, ...), summed over the run and its resumed processes.
    section_seconds: dict[str, float] = field(default_factory=dict)

    def add_sections(self, spent: dict[str, float]) -> None:
        """Add TorchRL ``timeit`` totals (``timeit.todict(percall=False)``) to ``section_seconds``."""
        for name, seconds in spent.items():
            self.section_seconds[name] = self.section_seconds.get(name, 0.0) + float(seconds)

    def as_dict(self) -> dict[str, Any]:
        return {
            "stage": self.stage,
            "stage_frames": self.stage_frames,
            "total_frames": self.total_frames,
            "last_checkpoint": self.last_checkpoint,
            "last_log": self.last_log,
            "window": {"returns": list(self.window.returns), "outcomes": list(self.window.outcomes), "episodes": self.window.episodes},
            "curve": self.curve,
            "stage_starts": self.stage_starts,
            "warmup_until": self.warmup_until,
            "train_seconds": self.train_seconds if self.clocked else None,
            "section_seconds": dict(self.section_seconds),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainState:
        w = EpisodeWindow()
        w.returns.extend(d["window"]["returns"])
        w.outcomes.extend(d["window"]["outcomes"])
        w.episodes = d["window"]["episodes"]
        seconds = d.get("train_seconds")
        return cls(d["stage"], d["stage_frames"], d["total_frames"], d["last_checkpoint"], d["last_log"], w,
                   [tuple(x) for x in d["curve"]], list(d.get("stage_starts", [])), int(d.get("warmup_until", 0)),
                   float(seconds or 0.0), seconds is not None,
                   {k: float(v) for k, v in (d.get("section_seconds") or {}).items()})


@dataclass
class TrainResult:
    run_id: str | None
    total_frames: int
    final_success_rate: float
    output_dir: Path
    evaluation: dict[str, dict[str, float]]
    url: str | None = None  # the run's page on a tracking server
    delivered: bool = True  # False: tracking was unreachable at the end; see output_dir / SPOOL_NAME
    train_seconds: float = math.nan  # wall clock of training, resumed processes summed (not the evaluation); NaN: unknown
    section_seconds: dict[str, float] = field(default_factory=dict)  # of those, each timed section's (collect, update, ...)
    updates: int = 0  # gradient updates made (PPO: minibatch steps)


# ---------------------------------------------------------------------------
# Factories


def make_train_env(recipe: Recipe, stage: Stage, seed: int) -> TransformedEnv:
    from torchrl.envs import RewardSum

    env = make_env(stage_scenario(stage), batch_size=recipe.env.num_envs, device=recipe.training.device, seed=seed,
                   **recipe.env.env_kwargs(gamma=recipe.algorithm.gamma))
    env.append_transform(RewardSum())
    return env


def make_replay_buffer(recipe: Recipe) -> TensorDictReplayBuffer:
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(recipe.algorithm.buffer_size, device=recipe.training.device),
        batch_size=recipe.algorithm.batch_size,
    )


def make_collector(env, policy, frames_per_batch: int, total_frames: int, init_random_frames: int):
    from torchrl.collectors import Collector

    return Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        init_random_frames=init_random_frames or None,
        auto_register_policy_transforms=False,
    )


class NStepReturns:
    """Each collected ``[UAVs, time]`` batch as n-step transitions (``algorithm.n_steps``),
    through TorchRL's ``MultiStepTransform``: ``("next", "reward")`` the discounted sum
    of the next n rewards, ``("next", ...)`` the state n steps on (or where the episode
    ended), ``steps_to_next_obs`` the steps between, which TorchRL's value estimators
    raise gamma to. The transform holds back each UAV's last n steps until their
    future has been collected (a new stage drops them, up to ``chunk + n - 1`` steps
    of each UAV: its envs start new episodes);
    they are in the checkpoint, so a resumed run goes on from them (:meth:`state_dict`).

    ``MultiStepTransform`` moves every ``"next"`` entry to the window's last step
    but the done flags, which it leaves at the first: a window that ends in a
    collision would then bootstrap from the crash's observation as if the flight
    went on (``tests/test_train.py::test_n_step_transitions``). Copies of the flags
    under other names travel with the observation and replace them.
    """

    _CARRIED = ("terminated", "done")

    def __init__(self, n_steps: int, gamma: float, chunk: int = 16, device: str | torch.device | None = None,
                 extra_keys: tuple[str, ...] = ()) -> None:
        """``extra_keys``: keys of a transition's own state kept beside
        :data:`TRANSITION_KEYS` (the pilot's label). ``chunk``: env steps gathered per call of the transform. An off-policy batch
        is one env step of every UAV, and the transform costs about 3 ms a call
        whatever its length (as much as an update of best-sac.yaml's networks), so it
        runs once per ``chunk`` steps (0.2 ms a step at 16); the buffer gets those
        transitions up to ``chunk`` steps later."""
        from torchrl.envs.transforms import MultiStepTransform

        self.transform = MultiStepTransform(n_steps, gamma)
        self.chunk = chunk
        self.device = device  # where a checkpoint's held-back steps go back to (it is read onto the CPU)
        self.keys = (*TRANSITION_KEYS, *extra_keys)
        self._pending: list[TensorDictBase] = []  # collected steps not yet through the transform

    def __call__(self, batch: TensorDictBase) -> TensorDictBase | None:
        """The n-step transitions whose window is complete, flattened, with
        :data:`TRANSITION_KEYS`, ``steps_to_next_obs`` and
        :data:`ONE_STEP_NEXT_OBSERVATION`; ``None`` while fewer than ``chunk`` steps are
        pending or the first n steps are held back."""
        td = batch.select(*self.keys)
        td.set(ONE_STEP_NEXT_OBSERVATION, td.get(("next", "observation")))
        for k in self._CARRIED:
            td.set(("next", f"{k}_carried"), td.get(("next", k)))
        self._pending.append(td)
        if sum(p.shape[-1] for p in self._pending) < self.chunk:
            return None
        td = torch.cat(self._pending, -1) if len(self._pending) > 1 else self._pending[0]
        self._pending = []
        out = self.transform.inv(td)
        if out is None:
            return None
        for k in self._CARRIED:
            out.set(("next", k), out.get(("next", f"{k}_carried")))
        return out.select(*self.keys, ONE_STEP_NEXT_OBSERVATION, "steps_to_next_obs").reshape(-1)

    def state_dict(self) -> dict[str, Any]:
        """The steps held back: the transform's window (TorchRL offers no accessor for
        it) and those pending."""
        def packed(td: TensorDictBase | None) -> dict[str, Any] | None:
            return None if td is None else {"data": td.to_dict(), "batch_size": list(td.batch_size)}

        pending = torch.cat(self._pending, -1) if self._pending else None
        return {"window": packed(self.transform._buffer), "pending": packed(pending)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        from tensordict import TensorDict

        def unpacked(d: dict[str, Any] | None) -> TensorDictBase | None:
            return None if d is None else TensorDict(d["data"], batch_size=d["batch_size"], device=self.device)

        self.transform._buffer = unpacked(state["window"])
        pending = unpacked(state["pending"])
        self._pending = [] if pending is None else [pending]

    @staticmethod
    def one_step(flat: TensorDictBase) -> TensorDictBase:
        """``flat`` (single-step transitions: the expert's) with the keys an n-step
        buffer holds."""
        flat.set(ONE_STEP_NEXT_OBSERVATION, flat.get(("next", "observation")))
        flat.set("steps_to_next_obs", torch.ones(flat.shape, dtype=torch.int64, device=flat.device))
        return flat


# ---------------------------------------------------------------------------
# Learners: what happens to each collected batch


def guidance_labels(recipe: Recipe) -> PilotLabels | PreviewLabels | None:
    """The teacher that labels each collected batch (``algorithm.guidance.teacher``): the
    shortest-route pilot or field pursuit of the route preview; ``None`` without guidance."""
    g = recipe.algorithm.guidance
    if g.weight <= 0:
        return None
    from uavrl.learning.guidance import PilotLabels, PreviewLabels

    return (PreviewLabels if g.teacher == "preview" else PilotLabels)(g, recipe.env.world.turn_limit_deg)


class ReplayLearner:
    """SAC, TD3: every collected batch goes into the replay buffer; once past
    ``learning_starts``, ``updates_per_step`` updates per timestep (fractions carried
    over), each on a fresh sample; none before ``state.warmup_until``.
    """

    def __init__(self, recipe: Recipe, algo: Algorithm, buffer: TensorDictReplayBuffer, state: TrainState) -> None:
        self.a, self.algo, self.buffer, self.state = recipe.algorithm, algo, buffer, state
        self.credit = 0.0
        self.mark_own = recipe.uses_demonstrations  # the buffer then tells the expert's transitions apart
        self.labels = guidance_labels(recipe)
        self.keys = (*TRANSITION_KEYS, EXPERT_ACTION_KEY) if self.labels else TRANSITION_KEYS
        self.n_step = (NStepReturns(self.a.n_steps, self.a.gamma, device=recipe.training.device,
                                    extra_keys=self.keys[len(TRANSITION_KEYS):])
                       if self.a.n_steps > 1 else None)

    def learn(self, batch: TensorDictBase) -> Iterator[dict[str, torch.Tensor]]:
        a, buffer = self.a, self.buffer
        if self.labels is not None:
            with timeit("guidance"):
                self.labels(batch)
        with timeit("buffer"):
            flat = batch.reshape(-1).select(*self.keys) if self.n_step is None else self.n_step(batch)
            if flat is not None:
                if self.mark_own:
                    flat.set(DEMONSTRATION_KEY, torch.zeros(flat.shape[0], dtype=torch.bool, device=flat.device))
                buffer.extend(flat)
        frames = self.state.total_frames
        if frames < a.learning_starts or frames < self.state.warmup_until or len(buffer) < a.batch_size:
            return
        self.credit += batch.numel() * a.updates_per_step
        n_updates, self.credit = int(self.credit), self.credit - int(self.credit)
        for _ in range(n_updates):
            with timeit("buffer"):
                sample = buffer.sample()
            with timeit("update"):
                metrics = self.algo.update(sample)
            yield metrics

    def state_dict(self) -> dict[str, Any]:
        return {"credit": self.credit, "n_step": None if self.n_step is None else self.n_step.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.credit = float(state["credit"])
        if self.n_step is not None:
            self.n_step.load_state_dict(state["n_step"])


class RolloutLearner:
    """PPO: all epochs of minibatch updates on each on-policy rollout, then discard it."""

    def __init__(self, recipe: Recipe, k: int, algo: Algorithm) -> None:
        self.algo = algo
        self.generator = torch.Generator().manual_seed(recipe.training.seed * 7919 + k)
        self.labels = guidance_labels(recipe)

    def learn(self, batch: TensorDictBase) -> Iterator[dict[str, torch.Tensor]]:
        if self.labels is not None:
            with timeit("guidance"):
                self.labels(batch)
        with timeit("update"):
            metrics = self.algo.update_rollout(batch, self.generator)
        yield metrics

    def state_dict(self) -> dict[str, Any]:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.generator.set_state(state["generator"])


# ---------------------------------------------------------------------------
# Finding a run


def _output_dir(recipe: Recipe, run_id: str | None) -> Path:
    name = run_id or time.strftime("run-%Y%m%d-%H%M%S")
    return Path(recipe.training.output_dir) / name


# ---------------------------------------------------------------------------
# The run


def train(
    recipe: Recipe | None,
    resume: str | Path | None = None,
    parent_run_id: str | None = None,
    tags: dict[str, str] | None = None,
    run_id: str | None = None,
    progress: Callable[[int, dict[str, float], Algorithm], None] | None = None,
) -> TrainResult:
    """Train ``recipe`` through its curriculum, or resume a checkpoint; returns a summary.

    Args:
        recipe: the run's recipe (ignored with ``resume``: the checkpoint's is used).
        resume: an MLflow run id, a run folder or a checkpoint file.
        parent_run_id: nest a new MLflow run under this one.
        tags: extra tags of a new run.
        run_id: start from scratch inside this existing MLflow run (a study child
            killed before its first checkpoint); its earlier points are superseded.
        progress: called at every logged point with ``(timesteps, metrics, algorithm)``
            (Brax's ``progress_fn``, plus the learner so a caller can evaluate its
            actor); :class:`StopTraining` from it ends the run KILLED, any other
            exception ends it FAILED; both propagate.
    """
    started = time.perf_counter()  # the training clock: its setup counts
    ckpt, ckpt_path = None, None
    if resume is not None:
        recipe, ckpt, ckpt_path = _load_resume(resume, recipe)
        run_id = ckpt.get("run_id")
    torch.manual_seed(recipe.training.seed)
    tracker, out_dir = _open_run(recipe, ckpt, ckpt_path, run_id, parent_run_id, tags)
    probe = make_train_env(recipe, recipe.curriculum[0], seed=0)
    algo = make_algorithm(recipe, probe.action_spec_unbatched, torch.device(recipe.training.device))
    del probe
    return _Run(recipe, algo, tracker, out_dir, ckpt, progress, started).go()


def _load_resume(resume: str | Path, recipe: Recipe | None) -> tuple[Recipe, dict[str, Any], Path]:
    """The checkpoint to resume, its recipe (the run's; one given beside ``--resume`` is
    not used), and where it lies: on this disk, or fetched from the run's artifacts into
    this machine's outputs (a ``checkpoint.pt`` in a folder of its own there)."""
    uri = recipe.tracking.tracking_uri if recipe else None
    try:
        path = find_checkpoint(str(resume), uri)
    except FileNotFoundError:
        if Path(str(resume)).exists():
            raise
        base = Path(recipe.training.output_dir) if recipe else Path("outputs")
        path = fetch_checkpoint(str(resume), uri, base / str(resume))
        print(f"resume: checkpoint fetched from run {resume}'s artifacts into {path.parent}", file=sys.stderr)
        ckpt = load_checkpoint(path, "cpu")
        ckpt["output_dir"] = str(path.parent)  # the run continues in this machine's folder
    else:
        ckpt = load_checkpoint(path, "cpu")
    return recipe_from_mapping(ckpt["recipe"], f"checkpoint {resume}", saved=True), ckpt, path


def _open_run(recipe: Recipe, ckpt: dict[str, Any] | None, ckpt_path: Path | None, run_id: str | None,
              parent_run_id: str | None, tags: dict[str, str] | None):
    """The run's tracker and output folder: a new run with its params, tags and recipe;
    or the same run again, with what its last process had not delivered."""
    tracker = make_tracker(
        recipe.tracking.enabled,
        experiment=recipe.tracking.experiment,
        run_name=recipe.tracking.run_name or recipe.name,
        tracking_uri=recipe.tracking.tracking_uri,
        run_id=run_id,
        parent_run_id=parent_run_id,
    )
    out_dir = Path(ckpt["output_dir"]) if ckpt else _output_dir(recipe, tracker.run_id)
    tracker.spool_path = out_dir / SPOOL_NAME
    own_ckpt = out_dir / "checkpoint.pt"
    if ckpt_path is not None and ckpt_path.resolve() == own_ckpt.resolve():
        # Wherever it came from, the run's checkpoint tag names the file it now writes.
        tracker.set_tags({CHECKPOINT_TAG: str(own_ckpt.resolve())}, now=True)
    if run_id is not None:
        tracker.skip_logged_points()
        if ckpt is None:
            print(f"run {run_id}: no checkpoint was written; training it again from the start in the same "
                  "run (the points it has keep their values; the same steps are not logged again)", file=sys.stderr)
    if ckpt is None:
        resolved = recipe_to_dict(recipe)
        known = provenance(recipe)
        tracker.log_params(masked_values({**flatten(resolved), "input_class": known["input_class"]}))
        tracker.set_tags(
            {
                INPUT_CLASS_TAG: known["input_class"],
                "uavrl.training_help": json.dumps(known["training_help"]) if known["training_help"] else "none",
                "algorithm": recipe.algorithm.name,
                "scenario": " -> ".join(s.label for s in recipe.curriculum),
                "seed": recipe.training.seed,
                "git_commit": git_commit(),
                "recipe": recipe.name,
                CHECKPOINT_TAG: str(own_ckpt.resolve()),
                **(tags or {}),
            },
            now=True,
        )
        shown = {**resolved, "tracking": masked_values(resolved["tracking"])}  # the URL's password: not in the store
        tracker.log_dict(shown, "recipe.yaml")
    else:
        # A spool written after this very checkpoint holds all its undelivered ops and
        # the later ones; an older one (its run resumed and checkpointed since) does not.
        spool = read_spool(out_dir / SPOOL_NAME)
        fresh = spool is not None and spool.get("after_checkpoint") == ckpt.get("id")
        tracker.replay(spool["ops"] if fresh else ckpt.get("tracking", []))
    return tracker, out_dir


class _Run:
    """One training run: its stages, checkpoints, and its end."""

    def __init__(self, recipe: Recipe, algo: Algorithm, tracker, out_dir: Path, ckpt: dict[str, Any] | None,
                 progress: Callable[[int, dict[str, float], Algorithm], None] | None = None,
                 started: float | None = None) -> None:
        self.recipe, self.algo, self.tracker, self.out_dir = recipe, algo, tracker, out_dir
        self.progress = progress
        self.ckpt_path = out_dir / "checkpoint.pt"
        self.state = TrainState()
        self.buffer = make_replay_buffer(recipe) if algo.off_policy else None
        self.stage_resume: dict[str, Any] | None = None  # the stage in flight at the checkpoint
        self.live: tuple[int, Any, Any, Any] | None = None  # (stage, env, collector, learner)
        self.complete = False
        self.evaluation: dict[str, dict[str, float]] = {}
        self.losses: dict[str, list[torch.Tensor]] = {}  # per update, since the last logged point
        self.checkpoint_id = ""
        select = recipe.training.select
        self.selection = PolicySelection(select, recipe.env, recipe.training.device) if select.enabled else None
        if ckpt:
            if ckpt.get("version") != CHECKPOINT_VERSION:
                print(f"resume: a checkpoint of an older uavrl (version {ckpt.get('version')}); it resumes, "
                      "but not exactly where it stopped (episodes in flight and generators are not in it)",
                      file=sys.stderr)
            algo.load_state_dict(ckpt["algorithm"])
            self.state = TrainState.from_dict(ckpt["state"])
            set_rng_state(ckpt["rng"])
            self.stage_resume = ckpt.get("stage_state")
            self.complete = bool(ckpt.get("complete"))
            self.evaluation = ckpt.get("evaluation") or {}
            self.rng_at_checkpoint = ckpt["rng"]
            self.checkpoint_id = ckpt.get("id", "")
            if self.selection is not None:
                self.selection.load_state_dict(ckpt.get("selection"))
            if self.buffer is not None:
                if ckpt.get("buffer") is not None:
                    load_buffer_state(self.buffer, ckpt["buffer"])
                elif self._buffer_would_hold_data():
                    a = recipe.algorithm
                    self.state.warmup_until = max(self.state.warmup_until, self.state.total_frames + a.learning_starts)
                    print(f"resume: the replay buffer was not checkpointed (training.checkpoint_buffer: false); "
                          f"no updates for the next {a.learning_starts} timesteps (algorithm.learning_starts) "
                          "while it refills", file=sys.stderr)
        # perf_counter when the seconds in ``state.train_seconds`` end; None once training is over
        self.clock: float | None = None if self.complete else (time.perf_counter() if started is None else started)

    def _buffer_would_hold_data(self) -> bool:
        """Whether the run left alone would have transitions in its buffer at this point
        (not when the next stage empties it anyway)."""
        state, recipe = self.state, self.recipe
        if self.complete:
            return False
        stage_done = state.stage_frames >= recipe.curriculum[state.stage].timesteps
        last = state.stage + 1 >= len(recipe.curriculum)
        return not (stage_done and not last and not recipe.training.carry_buffer)

    # -- the training clock --------------------------------------------------------
    def train_seconds(self) -> float:
        """Seconds of training so far: the state's, plus those since the clock was read last."""
        if self.clock is None:
            return self.state.train_seconds
        return self.state.train_seconds + time.perf_counter() - self.clock

    def _read_clock(self) -> None:
        """Move the seconds since the clock was read last into the state (a checkpoint then holds them)."""
        if self.clock is not None:
            now = time.perf_counter()
            self.state.train_seconds += now - self.clock
            self.clock = now

    def _stop_clock(self) -> None:
        """Training is over: its seconds are final (the evaluation is not counted), and
        the run's tag ``uavrl.train_seconds`` (a tag: the last timestep has its metrics
        already, and each (metric, step) is logged once). Not for a run resumed from a
        checkpoint that did not keep them: its time before is unknown."""
        self._read_clock()
        self.clock = None
        self.state.add_sections(timeit.todict(percall=False))  # what ran since the last logged point
        timeit.erase()
        if self.state.clocked:
            self.tracker.set_tags({TRAIN_SECONDS_TAG: f"{self.state.train_seconds:.1f}"})

    # -- checkpoints -----------------------------------------------------------
    def checkpoint(self, complete: bool = False, cadence: bool = True) -> None:
        """Write the checkpoint; ``cadence=False`` (a stop on request) leaves the
        ``checkpoint_every`` schedule where it was, as in a run that never stopped."""
        t, state = self.recipe.training, self.state
        with timeit("checkpoint"):
            self._read_clock()
            stage_state = None
            if self.live is not None:
                k, env, collector, learner = self.live
                stage_state = {
                    "stage": k,
                    # TorchRL's Collector.state_dict leaves out the env's runtime state
                    # ("not generally serializable"); this env keeps all of it in the
                    # carried tensordict, so the episodes in flight are saved whole.
                    "carrier": collector._carrier.clone(),
                    "env_rng": env.base_env.rng.get_state(),
                    "learner": learner.state_dict(),
                    "losses": {name: torch.stack(v) for name, v in self.losses.items() if v},
                }
            self.checkpoint_id = uuid.uuid4().hex
            payload = {
                "version": CHECKPOINT_VERSION,
                "id": self.checkpoint_id,  # a spool file written after it names it
                "recipe": self_contained(recipe_to_dict(self.recipe)),  # loads where the map files are not
                "provenance": provenance(self.recipe),
                "policy": policy_config(self.algo, self.recipe),  # with "actor": a policy file on its own
                "actor": self.algo.actor.state_dict(),
                "run_id": self.tracker.run_id,
                "output_dir": str(self.out_dir),
                "algorithm": self.algo.state_dict(),
                "state": state.as_dict(),
                "rng": rng_state(),
                "buffer": buffer_state(self.buffer) if (self.buffer is not None and t.checkpoint_buffer) else None,
                "stage_state": stage_state,
                "tracking": self.tracker.pending(),
                "complete": complete,
                "evaluation": self.evaluation,
                "selection": None if self.selection is None else self.selection.state_dict(),
            }
            with writing():
                save_checkpoint(payload, self.ckpt_path)
            if cadence:
                state.last_checkpoint = state.total_frames
            # the run's artifact too: any machine with the tracking server can resume it
            self.tracker.log_artifact(self.ckpt_path, CHECKPOINT_ARTIFACT.rsplit("/", 1)[0])
        if STOP["hard"]:
            raise KeyboardInterrupt

    # -- the whole run -----------------------------------------------------------
    def go(self) -> TrainResult:
        tracker, state = self.tracker, self.state
        timeit.erase()
        with handle_signals():
            delivered = self._go()
        return TrainResult(tracker.run_id, state.total_frames, state.window.rate("success"), self.out_dir,
                           self.evaluation, tracker.url(), delivered,
                           state.train_seconds if state.clocked else math.nan, dict(state.section_seconds),
                           self.algo.updates)

    def _go(self) -> bool:
        """The stages, the final evaluation and outputs; a stop, a failure or the end
        each leave the run in its state. Returns whether tracking took everything."""
        recipe, tracker, state = self.recipe, self.tracker, self.state
        delivered = True
        try:
            if not self.complete:
                for k in range(state.stage, len(recipe.curriculum)):
                    self.run_stage(k)
                self._restore_selected()
                stop_point()  # a stop asked for during the last validation: resume before it
                self._stop_clock()
                self.evaluation = _final_evaluation(recipe, self.algo, tracker, state)
                stop_point()
                _save_outputs(recipe, self.algo, state, tracker, self.out_dir)
                self.checkpoint(complete=True)
        except Interrupted:  # raised right after a checkpoint
            self._stopped(f"checkpoint at {state.total_frames} timesteps in {self.ckpt_path}")
        except KeyboardInterrupt:
            self._stopped(f"stopped at once; the last checkpoint ({state.last_checkpoint} timesteps) is kept in {self.ckpt_path}")
        except StopTraining as exc:
            tracker.set_tags({"uavrl.stopped": str(exc) or "stopped by the progress hook"})
            self._finish("KILLED")
            raise
        except BaseException as exc:
            if isinstance(exc, NonFiniteLoss):
                tracker.set_tags({"failure": str(exc)})
                print(f"\n{exc}; the last good checkpoint ({state.last_checkpoint} timesteps) is kept at {self.ckpt_path}",
                      file=sys.stderr)
            self._finish("FAILED")
            raise
        else:
            delivered = self._finish("FINISHED")
            if STOP["requested"]:  # a stop asked for while the last checkpoint was written
                print(f"\ninterrupted: the run had just finished ({self.tracker.run_id or self.out_dir})",
                      file=sys.stderr)
                raise SystemExit(130)
        return delivered

    def _stopped(self, what: str) -> None:
        self._finish("KILLED")
        print(f"\ninterrupted: {what}; resume with: uavrl train --resume {self.tracker.run_id or self.out_dir}",
              file=sys.stderr)
        raise SystemExit(130) from None

    def _finish(self, status: str) -> bool:
        delivered = self.tracker.finish(status, timeout=self.recipe.tracking.drain_timeout,
                                        after_checkpoint=self.checkpoint_id)
        if not delivered:
            print(
                f"\ntracking: {masked(self.tracker.uri)} did not answer; the run's undelivered points, tags and model "
                f"are kept in {self.out_dir} ({SPOOL_NAME}); deliver them later with: "
                f"uavrl train --resume {self.out_dir}",
                file=sys.stderr,
            )
        return delivered

    @property
    def frames_per_batch(self) -> int:
        """One env step of every UAV off-policy, a rollout of whole env steps for PPO."""
        n = self.recipe.env.num_envs
        return n if self.algo.off_policy else math.ceil(self.recipe.algorithm.ppo.frames_per_batch / n) * n

    @property
    def planned_frames(self) -> int:
        """The timesteps the whole run collects: each stage's, rounded up to whole batches."""
        fpb = self.frames_per_batch
        return sum(math.ceil(s.timesteps / fpb) * fpb for s in self.recipe.curriculum)

    # -- one stage -------------------------------------------------------------------
    def run_stage(self, k: int) -> None:
        """Collect, learn, log, checkpoint until stage ``k`` has its timesteps."""
        recipe, state, tracker = self.recipe, self.state, self.tracker
        t = recipe.training
        if k != state.stage:
            state.stage, state.stage_frames = k, 0
            if self.buffer is not None and not t.carry_buffer:
                self.buffer.empty()
        stage = recipe.curriculum[k]
        if len(state.stage_starts) <= k:
            state.stage_starts.append(state.total_frames)
            tracker.set_tags({"stage": f"{k}:{stage.label}"})
        remaining = stage.timesteps - state.stage_frames
        if stage.demonstrations and state.stage_frames == 0 and self.buffer is not None:
            self._demonstrate(k)
        if remaining > 0:
            env = make_train_env(recipe, stage, seed=t.seed * 1000 + k)
            try:
                self._collect_and_learn(k, env, remaining)
            finally:
                self.live = None
                env.close()
        if self.buffer is not None and not t.carry_buffer and k + 1 < len(recipe.curriculum):
            self.buffer.empty()  # the next stage starts on its own map's transitions
        self.checkpoint()  # end of stage
        stop_point()

    def _demonstrate(self, k: int) -> None:
        """The expert's transitions on stage ``k``'s maps, into the replay buffer.

        A manual loop rather than a collector: the expert keeps a route per UAV
        between steps, and these frames must not count as the stage's timesteps nor
        reach the training success window.
        """
        from uavrl.pilots.experts import ShortestRoutePilot

        stage, t = self.recipe.curriculum[k], self.recipe.training
        env = make_train_env(self.recipe, stage, seed=t.seed * 1000 + 500 + k)
        labels = guidance_labels(self.recipe)
        # With guidance on, the demonstrator is the labelling pilot itself (its margin,
        # aim, replanning, line of sight, veer_left): its action is stored as the label
        # of its own transitions, so it must be the action the labeller would give.
        pilot = labels.pilot if labels is not None else ShortestRoutePilot(
            margin=stage.expert_margin, turn_limit_deg=self.recipe.env.world.turn_limit_deg)
        n = env.batch_size[0]
        try:
            td = env.reset()
            with torch.no_grad():
                for _ in tqdm(range(math.ceil(stage.demonstrations / n)), desc="demonstrations",
                              disable=not t.progress, file=sys.stderr, mininterval=15.0):
                    out, td = env.step_and_maybe_reset(pilot(td))
                    flat = out.select(*TRANSITION_KEYS)
                    if labels is not None:  # the pilot's label is its own action
                        flat.set(EXPERT_ACTION_KEY, flat["action"])
                    if self.recipe.algorithm.n_steps > 1:
                        flat = NStepReturns.one_step(flat)
                    flat.set(DEMONSTRATION_KEY, torch.ones(n, dtype=torch.bool, device=flat.device))
                    self.buffer.extend(flat)
        finally:
            env.close()

    def _collect_and_learn(self, k: int, env, remaining: int) -> None:
        recipe, algo, state = self.recipe, self.algo, self.state
        t, a = recipe.training, recipe.algorithm
        fpb = self.frames_per_batch
        if algo.off_policy:
            init_random = max(0, a.learning_starts - state.total_frames)
            learner = ReplayLearner(recipe, algo, self.buffer, state)
        else:
            init_random = 0
            learner = RolloutLearner(recipe, k, algo)
        planned = self.planned_frames  # for algorithm.lr_end
        to_collect = math.ceil(remaining / fpb) * fpb
        collector = make_collector(env, algo.policy, fpb, to_collect, init_random)
        resumed = self.stage_resume
        if resumed is not None and resumed["stage"] == k:
            # Back to the moment of the checkpoint: the episodes in flight, the env's
            # generator, the learner's counters; the global generator last, since
            # building the collector may have drawn from it.
            collector._carrier = resumed["carrier"].to(collector._carrier.device)
            env.base_env.rng.set_state(resumed["env_rng"])
            learner.load_state_dict(resumed["learner"])
            self.losses = {name: list(v.unbind(0)) for name, v in resumed.get("losses", {}).items()}
            set_rng_state(self.rng_at_checkpoint)
        self.stage_resume = None
        self.live = (k, env, collector, learner)
        labels = f"{recipe.curriculum[k].label} {k + 1}/{len(recipe.curriculum)}"
        bar = tqdm(
            total=state.stage_frames + to_collect,
            initial=state.stage_frames,
            desc=labels,
            disable=not t.progress,
            unit="step",
            dynamic_ncols=True,
            file=sys.stderr,
            mininterval=0.5 if sys.stderr.isatty() else 15.0,
        )
        losses = self.losses
        tick = [time.perf_counter(), state.total_frames]
        try:
            batches = iter(collector)
            while True:
                with timeit("collect"):
                    batch = next(batches, None)
                if batch is None:
                    break
                frames = batch.numel()
                state.total_frames += frames
                state.stage_frames += frames
                _record_episodes(batch, state)
                algo.anneal_lr((state.total_frames - frames) / planned)
                for m in learner.learn(batch):
                    _check_finite(m, state.total_frames)
                    for name, v in m.items():
                        losses.setdefault(name, []).append(v)
                bar.update(frames)
                if state.total_frames - state.last_log >= t.log_every:
                    self._log(losses, tick, k, bar)
                if self.selection is not None and k == len(recipe.curriculum) - 1 and \
                        self.selection.due(state.total_frames, state.stage_starts[k]):
                    self._select()
                if state.total_frames - state.last_checkpoint >= t.checkpoint_every:
                    self.checkpoint()
                collector.update_policy_weights_()
                if STOP["requested"]:  # Ctrl-C or SIGTERM: a checkpoint of this very point, then stop
                    self.checkpoint(cadence=False)
                    raise Interrupted
            if state.total_frames > state.last_log:  # the stage's last point
                self._log(losses, tick, k, bar)
        finally:
            bar.close()
            collector.shutdown()

    def _select(self) -> None:
        """Fly the actor on the validation maps; the selection keeps it if it is the best."""
        with timeit("select"):
            metrics = self.selection.consider(self.algo.actor, self.state.total_frames)
        self.tracker.log_metrics(metrics, step=self.state.total_frames)

    def _restore_selected(self) -> None:
        """The run ends with the selected actor (the last stage's best on the validation maps)."""
        if self.selection is None:
            return
        if self.selection.last_at != self.state.total_frames:  # the last actor is a candidate too
            self._select()
        frames = self.selection.restore_best(self.algo.actor)
        if frames is not None:
            self.tracker.set_tags({"uavrl.selected_timestep": str(frames)})
            print(f"selection: the actor of timestep {frames} (validation score "
                  f"{self.selection.best_score:.3f}) is the run's policy", file=sys.stderr)

    def _log(self, losses: dict[str, list[torch.Tensor]], tick: list, stage: int, bar) -> None:
        """One logged point: the metrics, then each subscriber in turn (MLflow, the
        training curve, the progress bar, the caller's ``progress`` hook)."""
        state = self.state
        with timeit("log"):
            metrics = self._metrics(losses, tick, stage)
            losses.clear()
            state.last_log = state.total_frames
            for subscriber in (self._to_tracker, self._to_curve, lambda step, m: _to_bar(bar, m)):
                subscriber(state.total_frames, metrics)
        if self.progress is not None:
            self.progress(state.total_frames, metrics, self.algo)

    def _metrics(self, losses: dict[str, list[torch.Tensor]], tick: list, stage: int) -> dict[str, float]:
        state = self.state
        now = time.perf_counter()
        fps = (state.total_frames - tick[1]) / max(now - tick[0], 1e-9)
        tick[:] = [now, state.total_frames]
        w = state.window
        metrics = {
            "train/return_ma50": w.mean_return(),
            "train/success_rate_ma50": w.rate("success"),
            "train/crash_rate_ma50": w.rate("crash"),
            "train/range_exceeded_rate_ma50": w.rate("range_exceeded"),
            "train/episodes": w.episodes,
            "train/stage": stage,
            "perf/steps_per_second": fps,
        }
        if state.clocked:
            metrics["perf/train_seconds"] = self.train_seconds()
        if w.returns:
            metrics["train/episode_return"] = w.returns[-1]
            metrics["train/success_rate"] = float(w.outcomes[-1] == OUTCOME["success"])
        for k, v in losses.items():
            if v:
                metrics[f"loss/{k}" if k.startswith("loss") else f"train/{k}"] = float(torch.stack(v).mean())
        if self.recipe.algorithm.lr_end is not None:  # the annealed rate of each optimiser
            for name, opt in self.algo.optimisers.items():
                metrics[f"train/lr_{name}"] = float(opt.param_groups[0]["lr"])
        # Where the time of this interval went (seconds), from TorchRL's timeit (its
        # registry is process-wide); every section of this algorithm at every point,
        # 0 where it was not entered (a first point has no earlier log to time).
        spent = timeit.todict(percall=False)
        self.state.add_sections(spent)
        names = tuple(n for n in TIMED if (n != "buffer" or self.algo.off_policy)
                      and (n != "select" or self.selection is not None))
        metrics.update({f"time/{name}": spent.get(name, 0.0) for name in names})
        timeit.erase()
        return metrics

    def _to_tracker(self, step: int, metrics: dict[str, float]) -> None:
        self.tracker.log_metrics(metrics, step=step)
        self.tracker.flush()  # one queued log_batch per logged point: the run shows live

    def _to_curve(self, step: int, metrics: dict[str, float]) -> None:
        if self.state.window.returns:
            self.state.curve.append((step, metrics["train/return_ma50"], metrics["train/success_rate_ma50"]))


def _to_bar(bar, metrics: dict[str, float]) -> None:
    bar.set_postfix(ret=f"{metrics['train/return_ma50']:.1f}", succ=f"{metrics['train/success_rate_ma50']:.2f}",
                    sps=f"{metrics['perf/steps_per_second']:.0f}", refresh=False)


def _record_episodes(batch, state: TrainState) -> None:
    nxt = batch["next"]
    done = nxt["done"].squeeze(-1)
    if bool(done.any()):
        state.window.add(nxt["episode_reward"][done].squeeze(-1).float().cpu(), nxt["outcome"][done].squeeze(-1).cpu())


def _check_finite(metrics: dict[str, torch.Tensor], frames: int) -> None:
    # One host sync per update (not one per metric); the names only when one is bad.
    if metrics and not bool(torch.isfinite(torch.stack([v.float().reshape(()) for v in metrics.values()])).all()):
        for k, v in metrics.items():
            if not bool(torch.isfinite(v).all()):
                raise NonFiniteLoss(f"{k} became {float(v)} at timestep {frames}: training stopped")


# ---------------------------------------------------------------------------
# The end of a run


def _final_evaluation(recipe: Recipe, algo: Algorithm, tracker, state: TrainState) -> dict[str, dict[str, float]]:
    from uavrl.evaluation.evaluate import evaluate_policy

    ev = recipe.evaluation
    results = {}
    for i, scenario in enumerate(ev.scenarios):
        stop_point()  # a stop asked for now resumes from the end-of-training checkpoint
        name = scenario if isinstance(scenario, str) else f"scenario{i}"
        r = evaluate_policy(
            algo.actor,
            scenario,
            episodes=ev.episodes,
            mode=ev.mode,
            jitter_radius=ev.jitter_radius,
            jitter_heading_deg=ev.jitter_heading_deg,
            env_section=recipe.env,
            device=recipe.training.device,
            seed=recipe.training.seed + 10_000 + i,
        )
        results[name] = r
        tracker.log_metrics({f"eval/{name}/{k}": v for k, v in r.items() if not math.isnan(v)}, step=state.total_frames)
    tracker.flush()
    return results


def policy_config(algo: Algorithm, recipe: Recipe) -> dict[str, Any]:
    """The network config that rebuilds the run's actor alone (:func:`uavrl.learning.nets.actor_config`)."""
    from uavrl.learning.nets import actor_config

    return actor_config(algo.actor, recipe.network, recipe.env.observation_size, provenance(recipe)["input_class"])


def _save_outputs(recipe: Recipe, algo: Algorithm, state: TrainState, tracker, out_dir: Path) -> None:
    from uavrl.evaluation.plots import plot_training_curves, save_figure

    model = out_dir / "model.pt"
    # Self-contained: scenario files are inlined, so the model loads where they are absent.
    data = self_contained(recipe_to_dict(recipe))
    save_checkpoint({"recipe": data, "actor": algo.actor.state_dict(), "policy": policy_config(algo, recipe),
                     "algorithm": recipe.algorithm.name, "provenance": provenance(recipe)}, model)
    tracker.log_artifact(model, "model")
    if state.curve:
        stages = [(start, s.label) for start, s in zip(state.stage_starts, recipe.curriculum, strict=False)]
        fig = plot_training_curves({recipe.algorithm.name: state.curve}, title=recipe.name, stages=stages)
        png = save_figure(fig, out_dir / "training_curves.png")
        tracker.log_artifact(png, "plots")
    tracker.flush()
