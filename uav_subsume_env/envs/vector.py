"""Every UAV of M envs as one stable-baselines3 ``VecEnv`` (shared-policy training).

:class:`UavSubsumeVecEnv` is a view of the episode engine
(:class:`~uav_subsume_env.envs.engine.Engine`, E = M: one batched simulator, one
compiled call per step) that presents the
``num_envs = M * U`` UAVs to SB3 as independent slots, env-major (slot
``k = e * U + u`` is UAV ``u`` of env ``e``), so that one policy is trained on all of
them (parameter sharing). Observations, rewards and terminations are those of the
PettingZoo env: the same functions (:mod:`~uav_subsume_env.envs.observation`,
:class:`~uav_subsume_env.envs.scenario.Scenario`) applied to (M * U)-row arrays, with
no per-agent Python in the step (tested: env e's slots equal a standalone
``parallel_env`` run with seed ``seed + e`` and the same actions).

SB3 semantics (``DummyVecEnv.step_wait``): :meth:`reset` returns observations only;
``dones = terminated | truncated``; a finished slot carries
``infos[k]["terminal_observation"]`` and ``infos[k]["TimeLimit.truncated"]``, and the
returned observation is already that of its next episode (auto-reset on the same
step).

**Finished UAVs ("black death").** A UAV that crashes or arrives while others of its
env still fly reports ``done`` once, with its real final observation as
``terminal_observation``. Until its env resets, its slot then returns zero
observations and zero reward (its actions are ignored, the aircraft stays frozen in
the simulator). When the env resets (all its UAVs finished, or the time limit), such a
padding slot reports ``done`` again with ``infos[k]["black_death"] = True`` and a zero
``terminal_observation`` (``TimeLimit.truncated`` False), so that SB3's GAE does not
run from the padding into the next real episode. Padding segments carry no
``"episode"`` / ``"is_success"`` entries: episode statistics (which this class writes
itself, SB3 ``Monitor`` style, into ``infos[k]["episode"]``) count real UAV episodes
only. Do **not** wrap it in ``VecMonitor``, which would count the padding segments.
With ``respawn=True`` a finished UAV is instead restarted alone at a fresh start
state (``Simulator.reset(..., uav_mask=...)``; see :meth:`_respawn`), and its
env resets only at the time limit.

**Seeding.** Env e owns a ``numpy.random.SeedSequence``; ``seed(s)`` (or
``UavSubsumeVecEnv(seed=s)``) makes it ``SeedSequence(s + e)`` at the next reset, the
same as ``parallel_env(...).reset(seed=s + e)``; each (auto-)reset of env e spawns
from its sequence exactly as the PettingZoo env does on ``reset()``, so env e behaves
the same whatever M is and whatever the other envs do.

Only the ``residual`` action mode is supported (the residual-task training this class
exists for).

Example:
    >>> from uav_subsume_env.envs.vector import UavSubsumeVecEnv
    >>> venv = UavSubsumeVecEnv("paper", n_envs=8, seed=0)  # doctest: +SKIP
    >>> venv.num_envs  # 8 envs x 7 UAVs  # doctest: +SKIP
    56
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvStepReturn,
)

from .core import CRASH_NAMES
from .engine import Engine, EngineViews, check_seed
from .scenario import Scenario

__all__ = ["UavSubsumeVecEnv", "make_vec_env"]

FloatArray = NDArray[np.float64]


class UavSubsumeVecEnv(EngineViews, VecEnv):
    """M envs x U UAVs of a scenario as one SB3 ``VecEnv`` of ``M * U`` slots.

    Args:
        scenario: registered scenario name or a ``Scenario``.
        n_envs: M, envs simulated together (one ``Simulator`` with E = M).
        seed: base seed (env e gets ``seed + e``); None: fresh entropy.
        respawn: restart a finished UAV alone instead of black death (see the
            module docstring).
        **overrides: scenario fields (as for ``parallel_env``); ``action_mode``
            must stay ``"residual"``.

    Attributes:
        n_envs, n_uavs: M and U.
        scenario: the resolved :class:`Scenario`.
        layout: the observation layout (named slices), as in the PettingZoo env.
        sim: the batched simulator (read-only use).
    """

    def __init__(
        self,
        scenario: str | Scenario = "paper",
        n_envs: int = 1,
        *,
        seed: int | None = None,
        respawn: bool = False,
        **overrides: Any,
    ) -> None:
        #: the episode engine (E = M) this VecEnv is a view of
        self.engine = eng = Engine(scenario, n_envs, **overrides)
        sc = eng.scenario
        if sc.action_mode != "residual":
            raise ValueError(
                "UavSubsumeVecEnv supports action_mode 'residual' only, got "
                f"{sc.action_mode!r}"
            )
        self._init_args = (scenario, int(n_envs), seed, bool(respawn), dict(overrides))
        self.n_envs = M = eng.n_envs
        self.n_uavs = U = eng.n_uavs
        self.respawn = bool(respawn)
        self.render_mode = None
        super().__init__(M * U, eng.observation_box, eng.action_box)
        N = self.num_envs
        self._pending_seeds: list[int | None] = (
            [None] * M if seed is None else [check_seed(seed) + e for e in range(M)]
        )
        self._actions: NDArray | None = None
        self._ep_ret = np.zeros(N)
        self._ep_len = np.zeros(N, np.int64)
        self._t_start = time.perf_counter()
        self._was_reset = False
        self.episodes_done = 0  # real UAV episodes finished so far
        self.clipped_total = 0  # action entries clipped into the Box

    # ------------------------------------------------------------------ seeding
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed env e with ``seed + e`` at the next :meth:`reset` (SB3 semantics).

        Returns:
            The seed of every slot (``num_envs`` entries; the U slots of an env share
            its seed).
        """
        if seed is None:
            self._pending_seeds = [None] * self.n_envs
            return [None] * self.num_envs
        check_seed(seed)
        self._pending_seeds = [int(seed) + e for e in range(self.n_envs)]
        return list(np.repeat(self._pending_seeds, self.n_uavs).tolist())

    def seed_each(self, seeds: Sequence[int]) -> None:
        """Seed env e with ``seeds[e]`` at the next :meth:`reset` (M seeds), the same
        as ``parallel_env(...).reset(seed=seeds[e])`` for each env."""
        seeds = list(seeds)
        if len(seeds) != self.n_envs:
            raise ValueError(f"seed_each needs {self.n_envs} seeds, got {len(seeds)}")
        for s in seeds:
            check_seed(s)
        self._pending_seeds = [int(s) for s in seeds]

    # ------------------------------------------------------------------ reset
    def _reset_envs(self, env_mask: NDArray[np.bool_]) -> None:
        seeds = [s if m else None for s, m in zip(self._pending_seeds, env_mask)]
        for e in np.flatnonzero(env_mask):
            self._pending_seeds[e] = None
        self.engine.reset(seeds, env_mask)
        slots = np.repeat(env_mask, self.n_uavs)
        self._ep_ret[slots] = 0.0
        self._ep_len[slots] = 0

    def reset(self) -> NDArray:
        """Reset every env (seeds from :meth:`seed` apply now); observations
        ``(num_envs, D)``."""
        self._reset_envs(np.ones(self.n_envs, bool))
        self._reset_seeds()
        self._reset_options()
        self._was_reset = True
        self._actions = None
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._observations()

    # ------------------------------------------------------------------ observations
    def _observations(self, O_all: NDArray | None = None) -> NDArray:
        """(num_envs, D): live slots observed, finished ones zero."""
        if O_all is None:
            O_all = self.observe_all()
        obs = np.array(O_all, self.engine.obs_dtype)  # a copy (O_all is kept)
        obs[~np.asarray(self.sim.alive)] = 0  # (7x faster than np.where here)
        return obs

    def observe_all(self) -> NDArray:
        """(num_envs, D) observations of every slot, finished ones frozen (not zero)."""
        return self.engine.observe()

    # ------------------------------------------------------------------ step
    def step_async(self, actions: NDArray) -> None:
        """Store ``actions`` (num_envs, A) for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """One agent step of every env; see the module docstring for the semantics.

        Returns:
            ``obs (num_envs, D)``, ``rewards (num_envs,) float32``,
            ``dones (num_envs,) bool``, ``infos`` (list of dicts).
        """
        if not self._was_reset:
            raise RuntimeError("step() called before reset()")
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        A, self._actions = self._actions, None
        U, N = self.n_uavs, self.num_envs
        r = self.engine.step(A)
        self.clipped_total += int(r.clipped.sum())
        live0, rew = r.live, r.rewards
        self._ep_ret += rew
        self._ep_len += live0
        terminated, truncated = r.terminated, r.truncated
        env_done = self.engine.env_done()  # (M,) -> reset now
        padding_end = ~live0 & np.repeat(env_done, U)
        dones = terminated | truncated | padding_end

        O_all = r.observations  # the real last observation of every slot
        obs = self._observations(O_all)
        infos: list[dict[str, Any]] = [{} for _ in range(N)]
        finished = np.flatnonzero(terminated | truncated)
        if finished.size or padding_end.any():
            ev = r.events
            now = time.perf_counter()
            for k in finished:  # finished UAV episodes only
                infos[k] = {
                    "terminal_observation": O_all[k].copy(),
                    "TimeLimit.truncated": bool(truncated[k]),
                    "episode": {
                        "r": float(self._ep_ret[k]),
                        "l": int(self._ep_len[k]),
                        "t": round(now - self._t_start, 6),
                    },
                    "is_success": bool(ev.arrived[k]),
                    "crashed": bool(ev.crashed[k]),
                    "collision": CRASH_NAMES.get(int(ev.collision_kind[k]), "unknown"),
                    "env": int(k // U),
                    "uav": int(k % U),
                }
            zero = np.zeros(self.observation_space.shape, self.engine.obs_dtype)
            for k in np.flatnonzero(padding_end):
                infos[k] = {
                    "terminal_observation": zero.copy(),
                    "TimeLimit.truncated": False,
                    "black_death": True,
                }
            self.episodes_done += int(finished.size)
        restart = np.repeat(env_done, U)
        if self.respawn:
            self._respawn(terminated & ~restart)
            restart |= terminated
        if env_done.any():
            self._reset_envs(env_done)
        if restart.any():  # next episodes' first observations
            obs = self._observations()
        return obs, rew.astype(np.float32), dones, infos

    def _respawn(self, slots: NDArray[np.bool_]) -> None:
        """Restart the UAVs of ``slots`` alone at fresh (jittered) starts."""
        if not slots.any():
            return
        self.engine.respawn(slots)
        self._ep_ret[slots] = 0.0
        self._ep_len[slots] = 0

    # ------------------------------------------------------------------ VecEnv API
    def close(self) -> None:
        """Nothing to release."""

    def _indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int | np.integer):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of this (shared) env, once per slot."""
        v = getattr(self, attr_name)
        return [v for _ in self._indices(indices)]

    def set_attr(
        self, attr_name: str, value: Any, indices: VecEnvIndices = None
    ) -> None:
        """Set an attribute of the shared env (all slots at once)."""
        if indices is not None and len(list(self._indices(indices))) != self.num_envs:
            raise ValueError("set_attr on a subset of slots is not supported")
        setattr(self, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the shared env once, result repeated per slot."""
        r = getattr(self, method_name)(*method_args, **method_kwargs)
        return [r for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None):
        """No Gymnasium wrappers inside: False for every slot."""
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[NDArray | None]:
        """Rendering is not supported by the training vector env."""
        return [None for _ in range(self.num_envs)]

    # pickling (SubprocVecEnv-free, but SB3 saves/loads env args via cloudpickle)
    def __getstate__(self) -> dict[str, Any]:
        return {"init": self._init_args}

    def __setstate__(self, state: dict[str, Any]) -> None:
        scenario, M, seed, respawn, ov = state["init"]
        self.__init__(scenario, M, seed=seed, respawn=respawn, **ov)


def make_vec_env(
    scenario: str | Scenario = "paper",
    n_envs: int = 1,
    seed: int | None = None,
    **overrides: Any,
) -> UavSubsumeVecEnv:
    """:class:`UavSubsumeVecEnv` with ``num_envs = n_envs * n_uavs`` slots."""
    return UavSubsumeVecEnv(scenario, n_envs, seed=seed, **overrides)
