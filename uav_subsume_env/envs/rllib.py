"""The PettingZoo env as an RLlib multi-agent env (needs the ``[ray]`` extra).

RLlib builds envs in every env-runner process from a *name* and a plain
``env_config`` dict, so the env is registered with ``ray.tune.registry.register_env``
under :data:`RLLIB_ENV_NAME` and built by :func:`make_rllib_env` from::

    {"scenario": "trap", "overrides": {"time_limit": 60.0, "layers": [...]}}

(JSON-able values; lists become the tuples that ``Scenario`` fields are). The creator
lives in the installed package, not in the checkout's ``train/``, so any Ray worker
that has ``uav_subsume_env`` installed can unpickle and call it.

The wrapper is RLlib's own ``ParallelPettingZooEnv``, with one correction
(:func:`rllib_env_class`): RLlib sets ``terminateds["__all__"]`` only when
*every* agent of the step terminated and ``truncateds["__all__"]`` only when every
one truncated, so a step at the time limit in which one UAV arrives (terminated) and
the others are cut off (truncated) would end the PettingZoo episode with both
``__all__`` False. RLlib's vector env (``SyncVectorMultiAgentEnv``) auto-resets on
``__all__`` only, so its next step would go to the finished env (which raises).
Here ``__all__`` is set from the env's own live-agent list: the
episode is over when no agent is left; it is a termination when every agent of the
last step terminated, else a truncation.

Nothing here is imported by ``import uav_subsume_env``; ray is imported lazily.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = [
    "RLLIB_ENV_NAME",
    "SHARED_POLICY_ID",
    "env_config",
    "make_parallel_env",
    "make_rllib_env",
    "register_rllib_env",
    "rllib_env_class",
    "shared_policy_mapping",
]

#: The name under which :func:`register_rllib_env` registers the env with Ray Tune.
RLLIB_ENV_NAME = "uav_subsume_env"
#: The id of the one policy (RLModule) that every UAV shares.
SHARED_POLICY_ID = "shared_policy"


def shared_policy_mapping(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    """RLlib ``policy_mapping_fn``: every agent to :data:`SHARED_POLICY_ID`."""
    return SHARED_POLICY_ID


def _tuples(v: Any) -> Any:
    if isinstance(v, list | tuple):
        return tuple(_tuples(x) for x in v)
    if isinstance(v, Mapping):
        return {k: _tuples(x) for k, x in v.items()}
    return v


def env_config(scenario: str, overrides: Mapping[str, Any] | None = None) -> dict:
    """The plain ``env_config`` dict for RLlib (scenario name + field overrides, and
    the definitions of the registered guidance layers the scenario flies, for the
    env runners to register: ``layer_defs``).

    Tuples become lists so that the dict is JSON-able (RLlib logs and checkpoints it);
    :func:`make_parallel_env` turns them back into tuples.
    """
    from uav_subsume_env.guidance import user_layer_names
    from uav_subsume_env.guidance.layers import layer_definitions

    from .scenario import make_scenario

    ov = {k: _tuples(v) for k, v in dict(overrides or {}).items()}
    layers = make_scenario(scenario, **ov).resolved_layers
    defs = layer_definitions(user_layer_names(layers))

    def plain(v: Any) -> Any:
        if isinstance(v, list | tuple):
            return [plain(x) for x in v]
        if isinstance(v, Mapping):
            return {str(k): plain(x) for k, x in v.items()}
        return v

    out = {"scenario": str(scenario), "overrides": plain(dict(overrides or {}))}
    if defs:
        out["layer_defs"] = plain(list(defs))
    return out


def make_parallel_env(config: Mapping[str, Any]) -> Any:
    """The PettingZoo ParallelEnv of an ``env_config`` dict (see :func:`env_config`).

    Raises:
        ValueError: a missing ``scenario`` or unknown keys.
    """
    from uav_subsume_env.guidance.layers import ensure_registered

    from .parallel import parallel_env

    cfg = dict(config)
    bad = sorted(set(cfg) - {"scenario", "overrides", "layer_defs"})
    if bad:
        raise ValueError(
            f"env_config: unknown key(s) {bad}; allowed: ['layer_defs', "
            "'overrides', 'scenario']"
        )
    if "scenario" not in cfg:
        raise ValueError("env_config needs a 'scenario' name")
    ensure_registered(cfg.get("layer_defs") or ())
    ov = {k: _tuples(v) for k, v in dict(cfg.get("overrides") or {}).items()}
    if "rewards" in ov:
        ov["rewards"] = dict(ov["rewards"])
    return parallel_env(str(cfg["scenario"]), **ov)


def _wrapper_class() -> type:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    class UavParallelPettingZooEnv(ParallelPettingZooEnv):
        """RLlib's ``ParallelPettingZooEnv`` with ``__all__`` from the live agents."""

        def step(self, action_dict: dict) -> tuple[dict, dict, dict, dict, dict]:
            obs, rew, terms, truncs, infos = self.par_env.step(action_dict)
            over = not self.par_env.agents
            all_term = over and all(terms.values())
            terms["__all__"] = bool(all_term)
            truncs["__all__"] = bool(over and not all_term)
            return obs, rew, terms, truncs, infos

    return UavParallelPettingZooEnv


_WRAPPER: type | None = None


def rllib_env_class() -> type:
    """``UavParallelPettingZooEnv``: RLlib's ``ParallelPettingZooEnv`` subclass
    with ``__all__`` from the env's live agents (built on first use: imports ray)."""
    global _WRAPPER
    if _WRAPPER is None:
        _WRAPPER = _wrapper_class()
    return _WRAPPER


def make_rllib_env(config: Mapping[str, Any]) -> Any:
    """RLlib env creator: ``env_config`` -> the wrapped multi-agent env.

    ``config`` may be RLlib's ``EnvContext`` (a dict with worker attributes).
    """
    return rllib_env_class()(make_parallel_env(dict(config)))


def register_rllib_env(name: str = RLLIB_ENV_NAME) -> str:
    """Register :func:`make_rllib_env` with Ray Tune under ``name``; returns it."""
    from ray.tune.registry import register_env

    register_env(name, make_rllib_env)
    return name
