"""taichi-evac: batched Taichi simulator of multi-robot-guided crowd evacuation.

Reproduces the two-scale model and controllers of Zheng et al., "Multi-Robot-Guided Crowd
Evacuation: Two-Scale Modeling and Control" (arXiv 2302.14752), as read by SPEC.md.

    >>> import taichi_evac as te
    >>> res = te.simulate(te.Scenario(humans=250, robots=16, controller="paper"), runs=8, seed=0)
    >>> res.evacuation_rate.mean()

Importing the package never initialises Taichi; :mod:`taichi_evac.runtime` does, on first use.
"""
import os as _os

# Taichi prints a banner on stdout at import; results own stdout (`taichi-evac run --json`).
_os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")

from .config import ConfigError, load_scenario, scenario_from_dict, scenario_to_dict
from .controllers import Controller, register
from .params import (PER_RUN_KEYS, ControllerGains, EstimatorParams, HerdParams, HumanParams,
                     ObstacleParams, RobotParams, Scenario)
from .simulation import SimResult, Simulator, simulate, simulate_runs
from .state import State, initial_state

from ._version import __version__

__all__ = [
    "Scenario", "HumanParams", "ObstacleParams", "RobotParams", "EstimatorParams",
    "ControllerGains", "HerdParams", "PER_RUN_KEYS", "simulate", "simulate_runs", "Simulator", "SimResult", "State", "initial_state",
    "Controller", "register", "ConfigError", "load_scenario", "scenario_from_dict",
    "scenario_to_dict", "__version__",
]
