"""A training run's logged points: every ``training.log_every`` timesteps, the
training window's rates, the losses since the last point, the throughput and where
the time went, to each subscriber in turn (MLflow, the training curve, the progress
bar, the caller's ``progress`` hook)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch
from torchrl._utils import timeit

from uavrl.learning.algos import Algorithm
from uavrl.learning.run_state import TrainClock, TrainState
from uavrl.world.physics import OUTCOME

__all__ = ["NonFiniteLoss", "TIMED", "TrainLog", "check_finite"]

#: The sections timed with TorchRL's ``timeit`` and logged as ``time/<name>``.
TIMED = ("collect", "buffer", "update", "select", "log", "checkpoint")


class NonFiniteLoss(RuntimeError):
    """A loss became NaN or infinite."""


def check_finite(metrics: dict[str, torch.Tensor], frames: int) -> None:
    """Raise :class:`NonFiniteLoss` where an update's metric is NaN or infinite."""
    # One host sync per update (not one per metric); the names only when one is bad.
    if metrics and not bool(torch.isfinite(torch.stack([v.float().reshape(()) for v in metrics.values()])).all()):
        for k, v in metrics.items():
            if not bool(torch.isfinite(v).all()):
                raise NonFiniteLoss(f"{k} became {float(v)} at timestep {frames}: training stopped")


class TrainLog:
    """The updates' metrics since the last logged point, and the points themselves."""

    def __init__(self, algo: Algorithm, tracker, state: TrainState, clock: TrainClock, selecting: bool,
                 progress: Callable[[int, dict[str, float], Algorithm], None] | None = None) -> None:
        self.algo, self.tracker, self.state, self.clock = algo, tracker, state, clock
        self.selecting, self.progress = selecting, progress
        self.losses: dict[str, list[torch.Tensor]] = {}  # per update, since the last logged point
        self.tick = (time.perf_counter(), state.total_frames)

    def add(self, metrics: dict[str, torch.Tensor]) -> None:
        """One update's metrics (checked finite)."""
        check_finite(metrics, self.state.total_frames)
        for name, v in metrics.items():
            self.losses.setdefault(name, []).append(v)

    def start(self) -> None:
        """The throughput's interval starts here (a stage's first batch)."""
        self.tick = (time.perf_counter(), self.state.total_frames)

    def point(self, stage: int, bar) -> None:
        """One logged point, to every subscriber."""
        state = self.state
        with timeit("log"):
            metrics = self.metrics(stage)
            self.losses.clear()
            state.last_log = state.total_frames
            self.tracker.log_metrics(metrics, step=state.total_frames)
            self.tracker.flush()  # one queued log_batch per logged point: the run shows live
            if state.window.returns:
                state.curve.append((state.total_frames, metrics["train/return_ma50"],
                                    metrics["train/success_rate_ma50"]))
            bar.set_postfix(ret=f"{metrics['train/return_ma50']:.1f}", succ=f"{metrics['train/success_rate_ma50']:.2f}",
                            sps=f"{metrics['perf/steps_per_second']:.0f}", refresh=False)
        if self.progress is not None:
            self.progress(state.total_frames, metrics, self.algo)

    def metrics(self, stage: int) -> dict[str, float]:
        state = self.state
        now = time.perf_counter()
        fps = (state.total_frames - self.tick[1]) / max(now - self.tick[0], 1e-9)
        self.tick = (now, state.total_frames)
        w = state.window
        metrics: dict[str, Any] = {
            "train/return_ma50": w.mean_return(),
            "train/success_rate_ma50": w.rate("success"),
            "train/crash_rate_ma50": w.rate("crash"),
            "train/range_exceeded_rate_ma50": w.rate("range_exceeded"),
            "train/episodes": w.episodes,
            "train/stage": stage,
            "perf/steps_per_second": fps,
        }
        if state.clocked:
            metrics["perf/train_seconds"] = self.clock.seconds()
        if w.returns:
            metrics["train/episode_return"] = w.returns[-1]
            metrics["train/success_rate"] = float(w.outcomes[-1] == OUTCOME["success"])
        for k, v in self.losses.items():
            if v:
                metrics[f"loss/{k}" if k.startswith("loss") else f"train/{k}"] = float(torch.stack(v).mean())
        # Where the time of this interval went (seconds), from TorchRL's timeit (its
        # registry is process-wide); every section of this algorithm at every point,
        # 0 where it was not entered (a first point has no earlier log to time).
        spent = timeit.todict(percall=False)
        state.add_sections(spent)
        names = tuple(n for n in TIMED if (n != "buffer" or self.algo.off_policy) and (n != "select" or self.selecting))
        metrics.update({f"time/{name}": spent.get(name, 0.0) for name in names})
        timeit.erase()
        return metrics
