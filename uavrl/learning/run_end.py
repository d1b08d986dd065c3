"""The end of a training run: the final evaluation on the recipe's maps, and the
outputs (``model.pt``, a policy file that loads alone, and the training curves)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from uavrl.config.provenance import provenance
from uavrl.config.recipes import Recipe, recipe_to_dict, self_contained
from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_policy
from uavrl.evaluation.plots import plot_training_curves, save_figure
from uavrl.learning.algos import Algorithm
from uavrl.learning.nets import actor_config
from uavrl.learning.run_state import TrainState
from uavrl.learning.stopping import stop_point
from uavrl.records.checkpoint import save_checkpoint

__all__ = ["final_evaluation", "policy_config", "save_outputs"]


def final_evaluation(recipe: Recipe, algo: Algorithm, tracker, state: TrainState) -> dict[str, dict[str, float]]:
    ev = recipe.evaluation
    results = {}
    for i, scenario in enumerate(ev.scenarios):
        stop_point()  # a stop asked for now resumes from the end-of-training checkpoint
        name = scenario if isinstance(scenario, str) else f"scenario{i}"
        r = evaluate_policy(algo.actor, scenario, EvaluationRequest(episodes=ev.episodes, mode=ev.mode,
                            jitter_radius=ev.jitter_radius, jitter_heading_deg=ev.jitter_heading_deg, env=recipe.env,
                            device=recipe.training.device, seed=recipe.training.seed + 10_000 + i))
        results[name] = r
        tracker.log_metrics({f"eval/{name}/{k}": v for k, v in r.items() if not math.isnan(v)}, step=state.total_frames)
    tracker.flush()
    return results


def policy_config(algo: Algorithm, recipe: Recipe) -> dict[str, Any]:
    """The network config that rebuilds the run's actor alone (:func:`uavrl.learning.nets.actor_config`)."""
    return actor_config(algo.actor, recipe.network, recipe.env.observation_size, provenance(recipe)["input_class"])


def save_outputs(recipe: Recipe, algo: Algorithm, state: TrainState, tracker, out_dir: Path) -> None:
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
