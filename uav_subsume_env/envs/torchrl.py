"""The PettingZoo env as a TorchRL env (needs the ``[marl]`` extra).

:func:`make_torchrl_env` wraps :func:`~uav_subsume_env.envs.parallel.parallel_env` in
TorchRL's own ``PettingZooWrapper`` with every UAV in one agent group
(:data:`GROUP`, ``"uav"``), so that tensordicts carry ``("uav", "observation")`` of
shape ``(n_uavs, D)``, ``("uav", "action")`` of shape ``(n_uavs, A)`` and per-UAV
``reward``, ``done``, ``terminated``, ``truncated`` and ``mask``:

* UAVs leave at different steps (arrived, crashed): ``use_mask=True``, so a finished
  UAV's ``("uav", "mask")`` is False and its observation and reward are zero from the
  step after it finished; it stays ``done`` (and reads as both terminated and
  truncated, TorchRL's convention for agents that left) until the episode ends;
* the episode ends when the last UAV has finished (``done_on_any=False``), not when
  the first one does;
* with ``return_state=True`` (default) the env's global state (``state()``,
  ``state_space``) is the root ``"state"`` entry, for centralised critics.

Two things of the env do not fit TorchRL's wrapper as they are, and a thin PettingZoo
adapter (:class:`TorchRLParallelAdapter`) between the two changes them: the wrapper
sends an action for every agent of the group, finished ones too, which the env
rejects (the adapter drops them); and it builds its info spec from the first reset's
infos and then writes every info entry of a step into it, while the env's step infos
are nested dicts with strings (the adapter reports the fixed numeric fields of
:data:`INFO_FIELDS` instead, at reset and at every step).

Nothing here is imported by ``import uav_subsume_env``; torchrl is imported lazily.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

from pettingzoo.utils.wrappers import BaseParallelWrapper

__all__ = [
    "GROUP",
    "INFO_FIELDS",
    "MARL_EXTRA_HINT",
    "TorchRLParallelAdapter",
    "import_torchrl",
    "make_torchrl_env",
    "torchrl_wrapper_class",
]

#: The one agent group every UAV belongs to.
GROUP = "uav"
#: Per-UAV info entries of the TorchRL env (float 0/1 at the step a UAV finished).
INFO_FIELDS = ("arrived", "crashed")
#: How to install what this module needs.
MARL_EXTRA_HINT = "pip install torch==<your torch> -e '.[marl]'"


def import_torchrl() -> Any:
    """``torchrl``, or an ImportError of one line naming the ``[marl]`` extra."""
    try:
        import torchrl
    except ImportError as e:
        raise ImportError(
            f"the TorchRL env needs torchrl (the [marl] extra: {MARL_EXTRA_HINT}); {e}"
        ) from None
    return torchrl


class TorchRLParallelAdapter(BaseParallelWrapper):
    """The env as TorchRL's ``PettingZooWrapper`` can drive it (see the module doc).

    Actions for agents that are no longer live are dropped; infos are reduced to the
    floats of :data:`INFO_FIELDS` for every agent reported, at reset and at each step.
    Everything else (spaces, ``state()``, ``state_space``, ``layers``, ``scenario``,
    ``max_cycles``...) is the wrapped env's.
    """

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.metadata = getattr(env, "metadata", {})

    @property
    def possible_agents(self) -> list[str]:
        """The wrapped env's agent names."""
        return self.env.possible_agents

    @property
    def agents(self) -> list[str]:
        """The live agents."""
        return self.env.agents

    @staticmethod
    def _info(raw: Mapping[str, Any]) -> dict[str, float]:
        ev = raw.get("events", {})
        return {k: float(bool(ev.get(k, False))) for k in INFO_FIELDS}

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict, dict]:
        """Reset the env; infos as :data:`INFO_FIELDS` (all zero)."""
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, {a: self._info(i) for a, i in infos.items()}

    def step(self, actions: dict) -> tuple[dict, dict, dict, dict, dict]:
        """Step the live agents only; infos as :data:`INFO_FIELDS`."""
        live = set(self.env.agents)
        obs, rew, terms, truncs, infos = self.env.step(
            {a: v for a, v in actions.items() if a in live}
        )
        return obs, rew, terms, truncs, {a: self._info(i) for a, i in infos.items()}


_WRAPPER: type | None = None


def torchrl_wrapper_class() -> type:
    """TorchRL's ``PettingZooWrapper`` with direct ``agents`` and ``state()``.

    The wrapper reads ``self.agents`` two or more times a step and ``self.state()``
    once; as attributes of the wrapped env they go through ``EnvBase.__getattr__``,
    which lists ``dir()`` of the ``nn.Module`` each time (a third of the wrapper's
    time per step here). Built on first use (imports torchrl).
    """
    global _WRAPPER
    if _WRAPPER is None:
        from torchrl.envs.libs.pettingzoo import PettingZooWrapper

        class UavPettingZooWrapper(PettingZooWrapper):
            """``PettingZooWrapper`` reading ``agents`` and ``state()`` directly."""

            @property
            def agents(self) -> list[str]:
                """The live agents of the wrapped env."""
                return self._env.agents

            def state(self) -> Any:
                """The wrapped env's global state."""
                return self._env.state()

        _WRAPPER = UavPettingZooWrapper
    return _WRAPPER


def make_torchrl_env(
    scenario: str = "paper",
    *,
    seed: int | None = None,
    return_state: bool = True,
    device: str = "cpu",
    group: str = GROUP,
    **overrides: Any,
) -> Any:
    """The scenario as a TorchRL ``PettingZooWrapper``: one agent group, masks for
    UAVs that left, done when the last UAV is (see the module docstring).

    Args:
        scenario: registered scenario name.
        seed: seed of the reset TorchRL's wrapper makes when it is built; later
            resets continue that seed's sequence (so the first ``env.reset()`` is
            the seed's second episode; ``env.set_seed(s)`` re-seeds likewise);
            None: fresh entropy.
        return_state: add the env's global state as the root ``"state"`` entry.
        device: torch device of the tensordicts.
        group: name of the agent group.
        **overrides: ``Scenario`` field overrides, as for ``parallel_env``.

    Returns:
        A ``torchrl.envs.PettingZooWrapper`` (of :func:`torchrl_wrapper_class`;
        batch size ``()``).

    Raises:
        ImportError: torchrl is not installed (one line naming the ``[marl]`` extra).
    """
    import_torchrl()
    from .parallel import parallel_env

    pz = parallel_env(scenario, **overrides)
    with warnings.catch_warnings():
        # TorchRL names the one PettingZoo release it is tested with at every build
        warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
        return torchrl_wrapper_class()(
            TorchRLParallelAdapter(pz),
            group_map={str(group): list(pz.possible_agents)},
            use_mask=True,
            done_on_any=False,
            return_state=bool(return_state),
            categorical_actions=True,
            seed=None if seed is None else int(seed),
            device=device,
        )
