"""The env as a BenchMARL task (needs the ``[marl]`` extra).

BenchMARL's custom-task pattern: a :class:`UavSubsumeClass` (``TaskClass``) that
builds the TorchRL env of :func:`~uav_subsume_env.envs.torchrl.make_torchrl_env`
from a plain config, and a ``Task`` enum, :class:`UavSubsumeTask`, whose member
``PAPER_TEAM`` is the 7-UAV paper scenario with one residual slot below the safety
layers, as ``train/configs/paper_team_*.toml`` train it::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from uav_subsume_env.envs.benchmarl import UavSubsumeTask

    task = UavSubsumeTask.PAPER_TEAM.get_task()  # or benchmarl_task("city", {...})
    Experiment(task, MappoConfig.get_from_yaml(), MlpConfig.get_from_yaml(), 0,
               ExperimentConfig.get_from_yaml()).run()

The task config is ``{"scenario": str, "overrides": {...}, "return_state": bool}``
(overrides: ``Scenario`` fields as JSON values, lists for tuples). One agent group,
``"uav"``; continuous actions only; the global state (``state()``) is the task's
state, which MAPPO's and MASAC's centralised critics read. Env ``k`` that BenchMARL
builds from one ``get_env_fun`` is seeded ``seed + k`` (its later resets continue
that seed's sequence), so the envs of a collection batch fly different episodes.

The class lives in the package (not in the checkout's ``train/``) because BenchMARL
pickles the task into each experiment's ``config.pkl``, which the ``benchmarl:``
evaluation policy reads back.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Callable, Mapping
from typing import Any

from .torchrl import MARL_EXTRA_HINT

try:
    from benchmarl.environments.common import Task, TaskClass
    from torchrl.data import Composite
except ImportError as _e:  # one line naming the extra, at import
    raise ImportError(
        f"the BenchMARL task needs benchmarl and torchrl (the [marl] extra: "
        f"{MARL_EXTRA_HINT}); {_e}"
    ) from None

__all__ = [
    "ENV_NAME",
    "PAPER_TEAM_CONFIG",
    "UavSubsumeClass",
    "UavSubsumeTask",
    "benchmarl_task",
    "task_overrides",
]

#: BenchMARL's environment name of these tasks (experiment folder names, logs).
ENV_NAME = "uav_subsume_env"

#: The paper team task: 7 UAVs, residual slot below collision/uav/ground avoidance.
PAPER_TEAM_CONFIG: dict[str, Any] = {
    "scenario": "paper",
    "overrides": {
        "layers": ["waypoint", "residual", "collision", "uav", "ground", "wind"],
        "start_jitter": [20.0, 5.0, 0.05],
        "rewards": {"effort": -0.05, "alive": -0.02},
    },
    "return_state": True,
}

_KEYS = ("scenario", "overrides", "return_state")


def _tuples(v: Any) -> Any:
    if isinstance(v, list | tuple):
        return tuple(_tuples(x) for x in v)
    return v


def task_overrides(config: Mapping[str, Any]) -> dict[str, Any]:
    """``parallel_env`` keyword overrides of a task config (lists to tuples)."""
    ov = {k: _tuples(v) for k, v in dict(config.get("overrides") or {}).items()}
    if "rewards" in ov:
        ov["rewards"] = dict(config["overrides"]["rewards"])
    return ov


def _check_config(config: Mapping[str, Any]) -> None:
    bad = sorted(set(config) - set(_KEYS))
    if bad:
        raise ValueError(
            f"uav_subsume_env task config: unknown key(s) {bad}; allowed: "
            f"{sorted(_KEYS)}"
        )
    if not isinstance(config.get("scenario"), str):
        raise ValueError("uav_subsume_env task config needs a 'scenario' name")


class UavSubsumeClass(TaskClass):
    """A BenchMARL task over one scenario of this package (see the module doc)."""

    def __init__(self, name: str, config: dict[str, Any] | None) -> None:
        config = copy.deepcopy(dict(config or {}))
        _check_config(config)
        config.setdefault("overrides", {})
        config.setdefault("return_state", True)
        super().__init__(name=name, config=config)

    def get_env_fun(
        self,
        num_envs: int,
        continuous_actions: bool,
        seed: int | None,
        device: Any,
    ) -> Callable[[], Any]:
        """A maker of TorchRL envs; the k-th env it makes is seeded ``seed + k``."""
        from .torchrl import make_torchrl_env

        if not continuous_actions:
            raise ValueError("uav_subsume_env tasks have continuous actions only")
        scenario = self.config["scenario"]
        ov = task_overrides(self.config)
        state = bool(self.config["return_state"])
        counter = itertools.count()

        def make() -> Any:
            k = next(counter)
            return make_torchrl_env(
                scenario,
                seed=None if seed is None else int(seed) + k,
                return_state=state,
                device=str(device),
                **ov,
            )

        return make

    def supports_continuous_actions(self) -> bool:
        """Residual, guidance and surface actions are Boxes."""
        return True

    def supports_discrete_actions(self) -> bool:
        """No discrete action mode."""
        return False

    def has_render(self, env: Any) -> bool:
        """No video rendering during BenchMARL evaluations."""
        return False

    def max_steps(self, env: Any) -> int:
        """Agent steps of a full episode (``time_limit / dt``)."""
        return int(env.max_cycles)

    def group_map(self, env: Any) -> dict[str, list[str]]:
        """``{"uav": [uav_0, ...]}``."""
        return env.group_map

    def _only(self, env: Any, keep: str) -> Composite:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            group_spec = spec[group]
            for key in list(group_spec.keys()):
                if key != keep:
                    del group_spec[key]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def observation_spec(self, env: Any) -> Composite:
        """The per-UAV observation only (mask, info and state left out)."""
        return self._only(env, "observation")

    def info_spec(self, env: Any) -> Composite | None:
        """The per-UAV ``arrived`` / ``crashed`` flags."""
        return self._only(env, "info")

    def state_spec(self, env: Any) -> Composite | None:
        """The global state, when the config asks for it."""
        if "state" in env.observation_spec.keys():
            return Composite({"state": env.observation_spec["state"].clone()})
        return None

    def action_mask_spec(self, env: Any) -> Composite | None:
        """No action masks (continuous actions)."""
        return None

    def action_spec(self, env: Any) -> Composite:
        """``("uav", "action")``: one Box per UAV."""
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        """The environment's name in BenchMARL."""
        return ENV_NAME


class UavSubsumeTask(Task):
    """The tasks of this package as a BenchMARL ``Task`` enum.

    ``get_task()`` (or ``get_from_yaml()`` without a path) takes the built-in config
    (:data:`PAPER_TEAM_CONFIG` for ``PAPER_TEAM``); ``get_task(config={...})`` and
    ``get_from_yaml(path)`` any other.
    """

    PAPER_TEAM = None

    @staticmethod
    def associated_class() -> type[UavSubsumeClass]:
        """The ``TaskClass`` of these tasks."""
        return UavSubsumeClass

    def get_from_yaml(self, path: str | None = None) -> UavSubsumeClass:
        """The task with its built-in config, or with the YAML file at ``path``."""
        if path is not None:
            return super().get_from_yaml(path)
        return self.get_task(config=copy.deepcopy(_BUILTIN[self.name]))


_BUILTIN: dict[str, dict[str, Any]] = {"PAPER_TEAM": PAPER_TEAM_CONFIG}


def benchmarl_task(
    scenario: str = "paper",
    overrides: Mapping[str, Any] | None = None,
    return_state: bool = True,
    name: str | None = None,
) -> UavSubsumeClass:
    """A BenchMARL task over ``scenario`` with ``Scenario`` field ``overrides``.

    Args:
        scenario: registered scenario name.
        overrides: ``Scenario`` fields (JSON values: lists for tuples).
        return_state: give the critics the env's global state.
        name: the task's name in BenchMARL (default: the scenario's).

    Raises:
        ValueError: no scenario name (an unknown scenario or field raises when
            the first env is built).
    """
    config = {
        "scenario": str(scenario),
        "overrides": copy.deepcopy(dict(overrides or {})),
        "return_state": bool(return_state),
    }
    return UavSubsumeClass(name=(name or str(scenario)).upper(), config=config)
