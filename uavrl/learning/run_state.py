"""What a training run knows of itself: its counters, its recent episodes, its clock, and
the summary it returns. All of it goes into a checkpoint (:meth:`TrainState.as_dict`)."""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torchrl._utils import timeit

from uavrl.world.physics import OUTCOME

__all__ = ["EpisodeWindow", "TrainState", "TrainResult", "TrainClock", "record_episodes"]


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


class TrainClock:
    """The training wall clock: ``state.train_seconds`` plus the seconds since it was read
    last. It starts at the call of ``train`` (setup counts) and stops before the final
    evaluation (which does not); a run resumed from a checkpoint without its seconds
    (``state.clocked`` False) has no total."""

    def __init__(self, state: TrainState, started: float | None, complete: bool) -> None:
        self.state = state
        # perf_counter when the seconds in ``state.train_seconds`` end; None once training is over
        self.mark: float | None = None if complete else (time.perf_counter() if started is None else started)

    @staticmethod
    def now() -> float:
        return time.perf_counter()

    def seconds(self) -> float:
        """Seconds of training so far."""
        if self.mark is None:
            return self.state.train_seconds
        return self.state.train_seconds + time.perf_counter() - self.mark

    def read(self) -> None:
        """Move the seconds since the clock was read last into the state (a checkpoint then holds them)."""
        if self.mark is not None:
            now = time.perf_counter()
            self.state.train_seconds += now - self.mark
            self.mark = now

    def stop(self) -> None:
        """Training is over: its seconds are final, and the sections' time since the last
        logged point is added to ``state.section_seconds``."""
        self.read()
        self.mark = None
        self.state.add_sections(timeit.todict(percall=False))
        timeit.erase()


def record_episodes(batch, state: TrainState) -> None:
    """The episodes that ended in ``batch``, into the state's window."""
    nxt = batch["next"]
    done = nxt["done"].squeeze(-1)
    if bool(done.any()):
        state.window.add(nxt["episode_reward"][done].squeeze(-1).float().cpu(), nxt["outcome"][done].squeeze(-1).cpu())
