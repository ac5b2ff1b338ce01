"""The env layer: scenarios, the PettingZoo ``ParallelEnv`` (and AEC form), the
single-agent Gymnasium view, observation layout and rendering.

Light to import: the simulator core, PettingZoo conversions and matplotlib load when an
env is built or rendered.
"""

from .observation import REWARD_TERMS, ObservationLayout, ObsField, make_layout
from .parallel import UavSubsumeParallelEnv, env, parallel_env, raw_env
from .scenario import (
    ACTION_MODES,
    LAYOUTS,
    SCENARIOS,
    RewardConfig,
    Scenario,
    geojson_scenario,
    get_scenario,
    list_scenarios,
    make_scenario,
    register_layout,
    register_scenario,
)
from .single import GYM_IDS, UavSubsumeSingleEnv

__all__ = [
    "ACTION_MODES",
    "GYM_IDS",
    "LAYOUTS",
    "REWARD_TERMS",
    "SCENARIOS",
    "ObsField",
    "ObservationLayout",
    "RewardConfig",
    "Scenario",
    "UavSubsumeParallelEnv",
    "UavSubsumeSingleEnv",
    "env",
    "geojson_scenario",
    "get_scenario",
    "list_scenarios",
    "make_layout",
    "make_scenario",
    "parallel_env",
    "raw_env",
    "register_layout",
    "register_scenario",
]
