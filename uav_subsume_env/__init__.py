"""uav_subsume_env: multi-UAV fixed-wing flight in cities, with subsumption guidance.

``import uav_subsume_env`` loads numpy, gymnasium and pettingzoo only; torch, SB3 and
matplotlib load lazily where they are used. Public API::

    uav_subsume_env.parallel_env(scenario="paper", **overrides)   # PettingZoo Parallel
    uav_subsume_env.env(...)                                      # AEC (wrapped)
    uav_subsume_env.raw_env(...)                                  # AEC (unwrapped)
    uav_subsume_env.list_scenarios(), SCENARIOS, register_scenario(name, Scenario(...))
    gymnasium.make("uav_subsume_env/PaperSingle-v0")              # single-agent ids

The baseline policy is :class:`uav_subsume_env.agents.SubsumptionPolicy`.
"""

from ._version import __version__
from .envs import (
    GYM_IDS,
    SCENARIOS,
    Scenario,
    env,
    geojson_scenario,
    list_scenarios,
    parallel_env,
    raw_env,
    register_scenario,
)

__all__ = [
    "GYM_IDS",
    "SCENARIOS",
    "Scenario",
    "__version__",
    "env",
    "geojson_scenario",
    "list_scenarios",
    "parallel_env",
    "raw_env",
    "register_gym_ids",
    "register_scenario",
]


def register_gym_ids() -> None:
    """Register the Gymnasium ids of :data:`GYM_IDS` (done on import; idempotent).

    Each id is a :class:`~uav_subsume_env.envs.single.UavSubsumeSingleEnv` whose
    other UAVs fly the baseline (``others=SubsumptionPolicy.for_env``; give
    ``others=`` to ``gymnasium.make`` to fly them otherwise).
    """
    import gymnasium

    from .agents import SubsumptionPolicy

    for env_id, kwargs in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="uav_subsume_env.envs.single:UavSubsumeSingleEnv",
                kwargs={**kwargs, "others": SubsumptionPolicy.for_env},
                disable_env_checker=False,
            )


register_gym_ids()

#: Subpackages and modules loaded on first attribute access (PEP 562), so that
#: ``import uav_subsume_env`` then ``uav_subsume_env.evaluation.evaluate(...)`` works
#: without importing matplotlib or torch up front.
_SUBMODULES = (
    "agents",
    "cli",
    "demo",
    "dynamics",
    "envs",
    "evaluation",
    "guidance",
    "overrides",
    "rotations",
    "testing",
    "world",
)


def __getattr__(name: str):
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_SUBMODULES))
