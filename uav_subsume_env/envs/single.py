"""Single-agent Gymnasium view: one learning UAV, the others flown by a given policy.

``gymnasium.make("uav_subsume_env/<Name>-v0")`` (ids in :data:`GYM_IDS`). The
observation, action, reward and termination of the learner are exactly those of its
slot in :class:`~uav_subsume_env.envs.parallel.UavSubsumeParallelEnv`. The other UAVs
get zeros in the residual action mode (the env's own inner loop is the baseline) and
otherwise the actions of the policy that ``others(parallel_env)`` builds; the
Gymnasium ids pass the baseline,
:meth:`SubsumptionPolicy.for_env <uav_subsume_env.agents.SubsumptionPolicy.for_env>`
(registered by ``uav_subsume_env``: the env layer does not import policies). The
episode ends when the learner terminates or is truncated.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from .parallel import UavSubsumeParallelEnv

__all__ = ["UavSubsumeSingleEnv", "GYM_IDS"]

#: Gymnasium id -> keyword arguments of :class:`UavSubsumeSingleEnv`.
GYM_IDS: dict[str, dict[str, Any]] = {
    "uav_subsume_env/PaperSingle-v0": {"scenario": "paper_single"},
    "uav_subsume_env/Paper-v0": {"scenario": "paper", "learner": 3},
    "uav_subsume_env/City-v0": {"scenario": "city"},
    "uav_subsume_env/CitySingle-v0": {"scenario": "city_single"},
    "uav_subsume_env/Trap-v0": {"scenario": "trap"},
    "uav_subsume_env/GeoJSON-v0": {"scenario": "geojson"},
    "uav_subsume_env/Manhattan-v0": {"scenario": "manhattan"},
}


class UavSubsumeSingleEnv(gym.Env):
    """One learning UAV of a :class:`UavSubsumeParallelEnv`; see that class for the
    spaces, rewards, starting state and episode end (Version History: v0 initial).

    Args:
        scenario: scenario name or ``Scenario``.
        learner: index of the learning UAV.
        render_mode: None, ``"rgb_array"`` or ``"human"``.
        others: ``others(parallel_env) -> policy`` builds the policy of the other
            UAVs (an object with ``act({agent: obs}) -> {agent: action}`` and an
            optional ``reset()``), e.g.
            ``uav_subsume_env.agents.SubsumptionPolicy.for_env`` (what the
            Gymnasium ids pass); called once, at the first step that needs it. May
            be None in the residual action mode (the others get zeros, i.e. the
            baseline) or with a single UAV.
        **overrides: scenario fields.

    Raises:
        ValueError: a bad ``learner``, or no ``others`` where other UAVs need it.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(
        self,
        scenario: Any = "paper_single",
        learner: int = 0,
        render_mode: str | None = None,
        *,
        others: Callable[[UavSubsumeParallelEnv], Any] | None = None,
        **overrides: Any,
    ) -> None:
        self.par = UavSubsumeParallelEnv(scenario, render_mode=render_mode, **overrides)
        n = len(self.par.possible_agents)
        if isinstance(learner, bool) or int(learner) != learner or not 0 <= learner < n:
            raise ValueError(
                f"learner must be an integer in [0, {n - 1}], got {learner!r}"
            )
        self.learner = self.par.possible_agents[int(learner)]
        self.render_mode = render_mode
        self.observation_space = self.par.observation_space(self.learner)
        self.action_space = self.par.action_space(self.learner)
        self.layout = self.par.layout
        mode = self.par.scenario.action_mode
        if others is None and mode != "residual" and n > 1:
            raise ValueError(
                f"in the {mode!r} action mode the other {n - 1} UAV(s) need a policy: "
                "pass others=SubsumptionPolicy.for_env (uav_subsume_env.agents), or "
                "use gymnasium.make with a uav_subsume_env id"
            )
        self._make_others = others
        self._others: Any = None
        self._last_obs: dict[str, np.ndarray] = {}

    def _other_actions(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        others = {a: o for a, o in obs.items() if a != self.learner}
        if not others:
            return {}
        if self.par.scenario.action_mode == "residual":
            z = np.zeros(self.action_space.shape, np.float32)
            return dict.fromkeys(others, z)
        if self._others is None:
            self._others = self._make_others(self.par)
        return self._others.act(others)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset; returns ``(obs, info)`` of the learner."""
        super().reset(seed=seed)
        obs, infos = self.par.reset(seed=seed, options=options)
        if self._others is not None and callable(getattr(self._others, "reset", None)):
            self._others.reset()
        self._last_obs = obs
        return obs[self.learner], infos[self.learner]

    def step(self, action: Any):
        """Step with the learner's action; the others fly their policy."""
        actions = self._other_actions(self._last_obs)
        actions[self.learner] = action
        actions = {a: v for a, v in actions.items() if a in self.par.agents}
        obs, rew, term, trunc, infos = self.par.step(actions)
        self._last_obs = obs
        me = self.learner
        return obs[me], rew[me], term[me], trunc[me], infos[me]

    def render(self):
        """See :meth:`UavSubsumeParallelEnv.render`."""
        return self.par.render()

    def close(self) -> None:
        """Close the render window."""
        self.par.close()
