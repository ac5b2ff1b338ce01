"""PettingZoo-style versioned module: ``from uav_subsume_env import uav_subsume_v0``.

Re-exports ``env``, ``parallel_env`` and ``raw_env`` at version 0 of the env (see the
Version History of :class:`~uav_subsume_env.envs.parallel.UavSubsumeParallelEnv`).
"""

from .envs.parallel import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
