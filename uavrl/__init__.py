"""uavrl: real-time route planning of fixed-wing UAVs with TorchRL.

The batched world (:class:`~uavrl.world.env.UAVWorldEnv`), the APF transforms
(:mod:`uavrl.transforms`, the same module as :mod:`uavrl.world.transforms`) and
:func:`make_env`, which stacks them into the paper's 33-number observation. Importing
uavrl registers the gymnasium view as ``"uavrl/RoutePlanning-v0"``.

The code is in layers (:data:`LAYERS`, bottom first); a module imports from its own
layer and the layers below it, never above (``tests/test_layers.py``). The command
line, :mod:`uavrl.cli`, sits on top of them all.
"""

import gymnasium

from uavrl.world.apf import ApfParams
from uavrl.world.env import UAVWorldEnv, WorldParams
from uavrl.world.scenarios import (
    PAPER_SCENARIOS,
    Obstacle,
    RandomObstacles,
    Scenario,
    ScenarioError,
    Start,
    Target,
    generate_scenario,
    get_scenario,
    load_scenario,
    scenario_from_mapping,
)
from uavrl.world.stack import OBSERVATION_LAYOUT, OBSERVATION_SIZE, apf_transforms, make_env

__version__ = "0.1.0"

#: The subpackages, bottom first: each may import those before it, none after it.
LAYERS = ("records", "world", "config", "pilots", "evaluation", "learning", "reporting", "orchestration")

__all__ = [
    "ApfParams",
    "UAVWorldEnv",
    "WorldParams",
    "PAPER_SCENARIOS",
    "Obstacle",
    "RandomObstacles",
    "Scenario",
    "ScenarioError",
    "Start",
    "Target",
    "generate_scenario",
    "get_scenario",
    "load_scenario",
    "scenario_from_mapping",
    "OBSERVATION_LAYOUT",
    "OBSERVATION_SIZE",
    "apf_transforms",
    "make_env",
    "LAYERS",
]


def _register() -> None:
    if "uavrl/RoutePlanning-v0" not in gymnasium.registry:
        gymnasium.register(id="uavrl/RoutePlanning-v0", entry_point="uavrl.world.gym:RoutePlanningEnv")


_register()

from uavrl import _compat  # noqa: E402 - the old module names, after the package is whole

_compat.install()
