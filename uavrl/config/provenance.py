"""What a policy knows when it flies (its input class), and what helped it in training only.

Two classes of flight-time input:

- ``local``: what a flight computer with the goal and its own sensing has: the paper's
  observation (26 probe potentials of the paper's field, the goal and the nearest
  obstacle in the body frame, the range used), plus the previous action if observed.
- ``map-wide``: anything solved from the whole map at flight time: the geodesic
  attraction (``env.attraction: geodesic``: the field's shortest route round every
  active circle) or the route preview (``env.route_preview``, the heading to a point
  down that route).

Help that a policy has in training only (a teacher's labels, a reward shaped on a
map-wide field, the maps its final policy is selected on, demonstrations) does not
change its class; :func:`training_help` records it apart, with its weight.

The classical planners have classes too (:data:`PLANNER_CLASSES`): the APF planner
descends the paper's field (``local``); field pursuit and the shortest-route pilot read
the whole map (``map-wide``).
"""

from __future__ import annotations

from typing import Any

from uavrl.world.stack import observation_size

__all__ = ["INPUT_CLASSES", "LOCAL", "MAP_WIDE", "PLANNER_CLASSES", "INPUT_CLASS_TAG", "input_class",
           "flight_inputs", "training_help", "provenance", "observation_size_of"]

LOCAL = "local"
MAP_WIDE = "map-wide"
INPUT_CLASSES = (LOCAL, MAP_WIDE)
#: The MLflow tag (and param) that carries a run's input class.
INPUT_CLASS_TAG = "uavrl.input_class"

#: Each classical planner's input class, by its ``uavrl evaluate --planner`` name.
PLANNER_CLASSES = {"apf": LOCAL, "apf-geodesic": MAP_WIDE, "field-pursuit": MAP_WIDE, "shortest-route": MAP_WIDE}


def input_class(env: Any) -> str:
    """``"map-wide"`` where the observation holds anything solved from the whole map (the
    geodesic attraction, the route preview), else ``"local"``. ``env``: an
    :class:`uavrl.config.recipes.EnvSection` (or anything with ``attraction`` and ``route_preview``)."""
    return MAP_WIDE if (env.attraction == "geodesic" or float(env.route_preview or 0) > 0) else LOCAL


def observation_size_of(env: Any) -> int:
    """The length of the observation of ``env`` (an env section)."""

    return observation_size(env.observe_previous_action, env.route_preview)


def flight_inputs(env: Any) -> str:
    """What the policy needs at flight time, in words."""
    n = observation_size_of(env)
    parts = ["the goal and the nearest obstacle in the body frame, the map position and the range used"]
    if env.attraction == "geodesic":
        parts.insert(0, "26 probe potentials of the map's geodesic field (solved from every active circle)")
    else:
        parts.insert(0, "26 probe potentials of the paper's field (the circles near the UAV)")
    if env.observe_previous_action:
        parts.append("the previous action")
    if env.route_preview:
        parts.append(f"the heading to the point {env.route_preview:g} down the geodesic field's route")
    return f"{n} inputs: " + "; ".join(parts)


def training_help(recipe: Any) -> dict[str, Any]:
    """The help a recipe's policy has in training only, with its weight: the teacher of
    ``algorithm.guidance``, a map-wide reward (``env.shaping: geodesic``), the maps its
    final policy is selected on (``training.select``). Empty where it has none."""
    a, t = recipe.algorithm, recipe.training
    help_: dict[str, Any] = {}
    if a.guidance.weight > 0:
        teacher = "field pursuit of the route preview" if a.guidance.teacher == "preview" else "shortest-route pilot"
        help_["teacher"] = f"{teacher} (map-wide), weight {a.guidance.weight:g}"
    if recipe.env.shaping == "geodesic":
        help_["reward"] = "progress along the geodesic field (map-wide)"
    if recipe.env.critic_preview:
        help_["critic"] = f"the route preview at {recipe.env.critic_preview:g} down the geodesic field (map-wide)"
    if t.select.every > 0:
        help_["selection"] = f"validation maps, {t.select.episodes} episodes every {t.select.every} timesteps"
    return help_


def provenance(recipe: Any) -> dict[str, Any]:
    """The input class, the flight-time inputs and the training-only help of ``recipe``:
    what a run, a checkpoint, a shipped policy and an exported file carry."""
    return {"input_class": input_class(recipe.env), "flight_inputs": flight_inputs(recipe.env),
            "training_help": training_help(recipe)}
