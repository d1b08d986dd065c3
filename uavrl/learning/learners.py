"""What happens to each collected batch: into the replay buffer and sampled
(:class:`ReplayLearner`, SAC and TD3), or learned from whole and dropped
(:class:`RolloutLearner`, PPO). Both have the same two steps, which the loop calls in
turn: ``extend(batch)`` (the teacher's labels, n-step windows, the buffer) and
``updates(batch)`` (the gradient updates it is due, each one the algorithm's
``update``: ``uavrl/learning/algos/<name>.py``)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl._utils import timeit
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.transforms import MultiStepTransform

from uavrl.config.recipes import Recipe
from uavrl.learning.algos import Algorithm
from uavrl.learning.algos.base import EXPERT_ACTION_KEY, ONE_STEP_NEXT_OBSERVATION, TRANSITION_KEYS
from uavrl.learning.guidance import PilotLabels, PreviewLabels

if TYPE_CHECKING:
    from uavrl.learning.run_state import TrainState

__all__ = [
    "NStepReturns", "ReplayLearner", "RolloutLearner", "frames_per_batch", "guidance_labels", "make_learner",
    "make_replay_buffer",
]


def make_replay_buffer(recipe: Recipe) -> TensorDictReplayBuffer:
    """The off-policy buffer of ``recipe.algorithm`` (its size and batch), on the training device."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(recipe.algorithm.buffer_size, device=recipe.training.device),
        batch_size=recipe.algorithm.batch_size,
    )


def frames_per_batch(recipe: Recipe, off_policy: bool) -> int:
    """Timesteps a collected batch holds: one env step of every UAV off-policy, a rollout
    of whole env steps (``ppo.frames_per_batch`` rounded up to them) for PPO."""
    n = recipe.env.num_envs
    return n if off_policy else math.ceil(recipe.algorithm.ppo.frames_per_batch / n) * n


def guidance_labels(recipe: Recipe) -> PilotLabels | PreviewLabels | None:
    """The teacher that labels each collected batch (``algorithm.guidance.teacher``): the
    shortest-route pilot or field pursuit of the route preview; ``None`` without guidance."""
    g = recipe.algorithm.guidance
    if g.weight <= 0:
        return None
    return (PreviewLabels if g.teacher == "preview" else PilotLabels)(g, recipe.env.world.turn_limit_deg)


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
        def unpacked(d: dict[str, Any] | None) -> TensorDictBase | None:
            return None if d is None else TensorDict(d["data"], batch_size=d["batch_size"], device=self.device)

        self.transform._buffer = unpacked(state["window"])
        pending = unpacked(state["pending"])
        self._pending = [] if pending is None else [pending]


class ReplayLearner:
    """SAC, TD3: every collected batch goes into the replay buffer; once past
    ``learning_starts``, ``updates_per_step`` updates per timestep (fractions carried
    over), each on a fresh sample; none before ``state.warmup_until``.
    """

    def __init__(self, recipe: Recipe, algo: Algorithm, buffer: TensorDictReplayBuffer, state: TrainState) -> None:
        self.a, self.algo, self.buffer, self.state = recipe.algorithm, algo, buffer, state
        self.credit = 0.0
        self.labels = guidance_labels(recipe)
        privileged = [k for key, _ in recipe.env.critic_keys for k in (key, ("next", key))]
        self.keys = (*TRANSITION_KEYS, *privileged, *((EXPERT_ACTION_KEY,) if self.labels else ()))
        self.n_step = (NStepReturns(self.a.n_steps, self.a.gamma, device=recipe.training.device,
                                    extra_keys=self.keys[len(TRANSITION_KEYS):])
                       if self.a.n_steps > 1 else None)

    def extend(self, batch: TensorDictBase) -> None:
        """The teacher's labels on ``batch``, then its transitions (n-step windows where
        complete) into the buffer."""
        if self.labels is not None:
            with timeit("guidance"):
                self.labels(batch)
        with timeit("buffer"):
            flat = batch.reshape(-1).select(*self.keys) if self.n_step is None else self.n_step(batch)
            if flat is not None:
                self.buffer.extend(flat)

    def updates(self, batch: TensorDictBase) -> Iterator[dict[str, torch.Tensor]]:
        """The updates ``batch``'s timesteps earn, each on a fresh sample: their metrics."""
        a, buffer = self.a, self.buffer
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

    def extend(self, batch: TensorDictBase) -> None:
        """The teacher's labels on the rollout (it is learned from whole, not stored)."""
        if self.labels is not None:
            with timeit("guidance"):
                self.labels(batch)

    def updates(self, batch: TensorDictBase) -> Iterator[dict[str, torch.Tensor]]:
        with timeit("update"):
            metrics = self.algo.update_rollout(batch, self.generator)
        yield metrics

    def state_dict(self) -> dict[str, Any]:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.generator.set_state(state["generator"])


def make_learner(recipe: Recipe, k: int, algo: Algorithm, buffer: TensorDictReplayBuffer | None,
                 state: TrainState) -> ReplayLearner | RolloutLearner:
    """Stage ``k``'s learner for ``algo``: replay for an off-policy algorithm, rollouts for PPO."""
    return ReplayLearner(recipe, algo, buffer, state) if algo.off_policy else RolloutLearner(recipe, k, algo)
