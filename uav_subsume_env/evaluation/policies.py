"""Policies for evaluation: a small protocol, built-ins and a loader registry.

A policy maps the PettingZoo observation dict to an action dict. ``load_policy(spec,
env)`` builds one from a string spec ``"name"`` or ``"name:argument"``:

- ``"baseline"``: the paper's subsumption guidance (the project's baseline agent);
- ``"zero"``: the zero action of every agent's action space (in the env's default
  ``residual`` action mode this *is* the baseline, flown by the env's inner loop);
- more through :func:`register_policy`, e.g. a saved stable-baselines3 residual
  model as ``"sb3:runs/ppo/model.zip"`` once its loader is registered.

Loaders are called in each worker process, so a spec string (not a policy object)
is what travels to the workers.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .learned import LOADERS as _LEARNED_LOADERS

__all__ = [
    "Policy",
    "PolicyLoader",
    "ZeroPolicy",
    "load_policy",
    "register_policy",
    "policy_names",
]


@runtime_checkable
class Policy(Protocol):
    """What the harness needs of a policy.

    ``act(observations)`` takes ``{agent: obs}`` for the live agents and returns
    ``{agent: action}`` for the same agents. An optional ``reset()`` (or
    ``reset(seed=...)``) method is
    called at the start of every episode when present.
    """

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        """Actions of the live agents."""
        ...


#: ``loader(argument, env) -> Policy``; ``argument`` is the text after ``"name:"``
#: (``None`` if absent), ``env`` the PettingZoo ParallelEnv it will act in.
PolicyLoader = Callable[[str | None, Any], Policy]

_REGISTRY: dict[str, tuple[PolicyLoader, str]] = {}


def register_policy(
    name: str, loader: PolicyLoader, description: str = "", overwrite: bool = False
) -> None:
    """Register a policy loader under ``name`` (used as ``"name"`` or ``"name:arg"``).

    Args:
        name: spec prefix, no ``":"``.
        loader: ``loader(argument, env) -> Policy``.
        description: one line for ``--help`` and listings.
        overwrite: replace an existing loader of that name.
    """
    if not name or ":" in name:
        raise ValueError(f"policy name must be non-empty without ':', got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"policy {name!r} is already registered")
    _REGISTRY[name] = (loader, description)


def policy_names() -> dict[str, str]:
    """Registered policy names and their one-line descriptions."""
    _register_entry_points()
    return {k: d for k, (_, d) in sorted(_REGISTRY.items())}


def load_policy(spec: str, env: Any) -> Policy:
    """Build the policy named by ``spec`` for ``env``.

    Args:
        spec: ``"name"`` or ``"name:argument"`` (e.g. ``"baseline"``,
            ``"sb3:model.zip"``).
        env: the PettingZoo ParallelEnv the policy will act in.

    Returns:
        An object with ``act(observations) -> actions``.

    Raises:
        ValueError: unknown name (the message lists the known ones).
    """
    _register_entry_points()
    name, _, arg = str(spec).partition(":")
    if name not in _REGISTRY:
        raise ValueError(
            f"unknown policy {name!r}; known: {', '.join(sorted(_REGISTRY))}"
        )
    policy = _REGISTRY[name][0](arg or None, env)
    if not callable(getattr(policy, "act", None)):
        raise TypeError(f"policy {spec!r}: loader returned an object without act()")
    return policy


class ZeroPolicy:
    """The zero action of each agent's action space (the baseline in residual mode)."""

    def __init__(self, env: Any) -> None:
        self._zeros = {}
        for a in env.possible_agents:
            space = env.action_space(a)
            z = np.zeros(space.shape, dtype=space.dtype)
            if hasattr(space, "low"):  # keep zero inside a space that excludes it
                z = np.clip(z, space.low, space.high).astype(space.dtype)
            self._zeros[a] = z
        self.name = "zero"

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        """Zero actions for the live agents."""
        return {a: self._zeros[a].copy() for a in observations}


def _load_zero(arg: str | None, env: Any) -> Policy:
    if arg:
        raise ValueError(f"policy 'zero' takes no argument, got {arg!r}")
    return ZeroPolicy(env)


def _load_baseline(arg: str | None, env: Any) -> Policy:
    """The project's subsumption baseline agent
    (:class:`uav_subsume_env.agents.SubsumptionPolicy`), configured from ``env``.

    In the env's default ``residual`` action mode it returns the zero residual (the
    env runs the paper's guidance itself); in the ``guidance`` and ``surfaces`` modes
    it runs the guidance from the observation.
    """
    if arg:
        raise ValueError(f"policy 'baseline' takes no argument, got {arg!r}")
    from uav_subsume_env.agents import SubsumptionPolicy

    return SubsumptionPolicy.for_env(env)


_ENTRY_POINTS_DONE = False


def _register_entry_points() -> None:
    """Register loaders advertised as ``uav_subsume_env.policies`` entry points."""
    global _ENTRY_POINTS_DONE
    if _ENTRY_POINTS_DONE:
        return
    _ENTRY_POINTS_DONE = True
    try:
        from importlib.metadata import entry_points

        for ep in entry_points(group="uav_subsume_env.policies"):
            if ep.name not in _REGISTRY:
                try:
                    register_policy(ep.name, ep.load(), f"(plugin {ep.value})")
                except Exception:  # a broken plugin must not break evaluation
                    continue
    except Exception:
        return


register_policy("zero", _load_zero, "zero action for every agent")
register_policy(
    "baseline",
    _load_baseline,
    "the paper's subsumption guidance (ground > collision > waypoint, wind)",
)


# SB3 models, random and adversarial residuals: loaders owned by :mod:`.learned`
# (light to import; SB3 and torch load when a model is)
for _name, (_loader, _description) in _LEARNED_LOADERS.items():
    register_policy(_name, _loader, _description)


def _load_rllib(arg: str | None, env: Any) -> Policy:
    """Loader that imports :mod:`.rllib_policy` (ray, torch) only when used."""
    from .rllib_policy import load_rllib_policy

    return load_rllib_policy(arg, env)


register_policy(
    "rllib",
    _load_rllib,
    "an RLlib checkpoint (train --backend rllib; needs the ray extra): rllib:DIR",
)


def _load_benchmarl(arg: str | None, env: Any) -> Policy:
    """Loader that imports :mod:`.benchmarl_policy` (benchmarl, torch) only when
    used."""
    from .benchmarl_policy import load_benchmarl_policy

    return load_benchmarl_policy(arg, env)


register_policy(
    "benchmarl",
    _load_benchmarl,
    "a BenchMARL run (train --backend benchmarl; needs the marl extra): benchmarl:DIR",
)
