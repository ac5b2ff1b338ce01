"""Shared test configuration: hypothesis profiles (seeded, no wall-clock deadlines),
and one compile of the closed loop per test session under pytest-xdist."""

import os
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "default",
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("thorough", max_examples=1000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

#: a first reset and step of the paper PettingZoo env (the Simulator, the driver, the
#: observations): what nearly every test worker would otherwise compile itself
_WARM_UP = """
import numpy as np
import uav_subsume_env as u
env = u.parallel_env("paper")
env.reset(seed=0)
env.step({a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents})
"""


def _driver_cached() -> bool:
    """The compiled driver is in Numba's on-disk cache of these sources (the check
    the compile-ahead makes before it starts its child)."""
    from uav_subsume_env.envs._compile_ahead import _cached
    from uav_subsume_env.envs.core import _run_envs

    return _cached(_run_envs)


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    """With ``-n N`` (the README's test command) and a cold Numba cache, compile the
    closed loop once in the controller before the workers start: they then load it
    from the on-disk cache instead of each compiling the same kernels at the same
    time. A failure here is left to the tests to report."""
    if hasattr(config, "workerinput") or config.option.collectonly:
        return  # a worker, or nothing will run
    if not getattr(config.option, "numprocesses", None):
        return  # one process: it compiles once anyway
    if os.environ.get("NUMBA_DISABLE_JIT") == "1" or _driver_cached():
        return
    tr = config.pluginmanager.get_plugin("terminalreporter")
    if tr is not None:
        tr.write_line(
            "cold Numba cache: compiling the closed loop once (about a minute)"
        )
    subprocess.run([sys.executable, "-c", _WARM_UP], capture_output=True, check=False)
