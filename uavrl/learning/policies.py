"""A trained policy from its file: ``load_policy`` takes a ``model.pt``, a checkpoint, a
run folder or an MLflow run id and gives the actor (built from the network config the
file carries, :func:`uavrl.learning.nets.actor_from_config`) and the run's recipe."""

from __future__ import annotations

from pathlib import Path

from torch import nn

from uavrl.config.recipes import Recipe, recipe_from_mapping
from uavrl.learning.algos import make_algorithm
from uavrl.learning.nets import actor_from_config
from uavrl.records.checkpoint import load_checkpoint
from uavrl.records.run_checkpoints import find_model
from uavrl.world.stack import make_env

__all__ = ["load_policy"]


def load_policy(source: str | Path, tracking_uri: str | None = None) -> tuple[nn.Module, Recipe]:
    """The actor of a trained run: a ``model.pt``, a checkpoint, a run folder, or an MLflow run id."""

    p = find_model(source, tracking_uri)
    state = load_checkpoint(p)
    recipe = recipe_from_mapping(state["recipe"], str(p), saved=True)
    if "policy" in state and "actor" in state:  # the network's config is in the file: nothing else is built
        actor = actor_from_config(state["policy"])
        actor.load_state_dict(state["actor"])
    else:  # a file from before the config was saved: the actor of the whole algorithm, from its recipe

        algo = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")
        if "actor" in state:
            algo.actor.load_state_dict(state["actor"])
        else:
            algo.load_state_dict(state["algorithm"])
        actor = algo.actor
    actor.eval()
    return actor, recipe
