"""uavrl: real-time route planning of fixed-wing UAVs with TorchRL.

The batched world (:class:`~uavrl.env.UAVWorldEnv`), the APF transforms
(:mod:`uavrl.transforms`) and :func:`make_env`, which stacks them into the paper's
33-number observation. Importing uavrl registers the gymnasium view as
``"uavrl/RoutePlanning-v0"``.
"""

from uavrl.apf import ApfParams
from uavrl.env import UAVWorldEnv, WorldParams
from uavrl.scenarios import (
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
from uavrl.stack import OBSERVATION_LAYOUT, OBSERVATION_SIZE, apf_transforms, make_env

__version__ = "0.1.0"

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
]


def _register() -> None:
    import gymnasium

    if "uavrl/RoutePlanning-v0" not in gymnasium.registry:
        gymnasium.register(id="uavrl/RoutePlanning-v0", entry_point="uavrl.gym:RoutePlanningEnv")


_register()
