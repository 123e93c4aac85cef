"""jaxnav: a batched JAX world for event-camera human-following robots.

Entry points: `make_env`, `rollout` and `episodes`, `plot` (matplotlib, imported on use),
`python -m jaxnav.bench`.
"""

from jaxnav.detection import (Detection, ExternalDetector, GaussianDetector, NoiseModelError, TableDetector,
                              load_noise_model)
from jaxnav.env import OBS_NAMES, EnvConfig, FollowEnv, Params, make_env
from jaxnav.reward import Cause
from jaxnav.rollout import Episodes, Trajectory, episodes, rollout
from jaxnav.maps import load_scenario
from jaxnav.scenario import Scenario, ScenarioError, StartRegion, save_scenario
from jaxnav.wrappers import AutoReset

__all__ = [
    "AutoReset", "Cause", "Detection", "EnvConfig", "Episodes", "ExternalDetector", "FollowEnv", "GaussianDetector",
    "NoiseModelError", "OBS_NAMES", "Params", "Scenario", "ScenarioError", "StartRegion", "TableDetector", "Trajectory",
    "episodes", "load_noise_model", "load_scenario", "make_env", "rollout", "save_scenario",
]


def __getattr__(name):
    if name == "plot":
        import importlib

        return importlib.import_module("jaxnav.plot")
    raise AttributeError(f"module 'jaxnav' has no attribute {name!r}")
