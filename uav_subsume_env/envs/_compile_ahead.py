"""First use on a cold Numba cache: compile the guidance in a second process.

A fresh checkout compiles the whole closed loop on its first ``Simulator`` step
(about a minute on one core). The guidance, governor, autopilot, RK4 and collision
kernels (about half of that) do not depend on anything the first ``reset``
compiles, so when the guidance's cache is empty the first
:class:`~uav_subsume_env.envs.core.Simulator` starts
``python -m uav_subsume_env.envs._compile_ahead FILE``: a child process that compiles
them for the driver's argument types (:func:`signatures`: Numba types of the very
arrays the driver passes, read-only flags included, pickled to FILE) into the same
on-disk cache while this process compiles the reset's kernels; the driver then loads
them from the cache (:func:`wait` before compiling the driver). Results are the same
either way (the same compiled code), only sooner.

Off with ``UAV_SUBSUME_COMPILE_AHEAD=0``, with ``NUMBA_DISABLE_JIT=1``, on one core,
and whenever the guidance kernel is already cached or compiled in this process.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
from typing import Any

__all__ = ["signatures", "start", "wait"]

_CHILD: subprocess.Popen | None = None


def _cached(dispatcher: Any) -> bool:
    """The dispatcher has overloads here or an index file in its on-disk cache
    (any signature); True when it cannot tell."""
    if getattr(dispatcher, "overloads", None) is None or dispatcher.overloads:
        return True
    try:
        index = dispatcher._cache._cache_file._index_path  # Numba's cache file
    except AttributeError:
        return True
    return os.path.exists(index)


def signatures(sim: Any) -> list[tuple[Any, tuple]]:
    """(kernel, Numba argument types) of the driver's guidance, governor, autopilot,
    RK4 and collision calls in guidance mode, for ``sim``'s arrays (the expressions
    of ``core._run_envs``; a mismatch only costs the child's work)."""
    from uav_subsume_env.dynamics.autopilot import autopilot_step_k
    from uav_subsume_env.dynamics.fixedwing import rk4_steps_k
    from uav_subsume_env.guidance.governor import governor_step_k
    from uav_subsume_env.guidance.subsumption import guidance_step_k
    from uav_subsume_env.world.urban import collisions_envs_k

    g, gv, ap, cp = sim.guidance, sim.governor, sim.autopilot, sim._cp
    st, sens, gout, ref, dt = sim._st, sim._sens, sim._gout, sim._ref, cp.dt
    i = 0  # no rows: the types only (x[:, 0:3] is strided, as in the driver)
    calls = [
        (guidance_step_k, (
            g.params, g.codes, g.slots, sens, i, i, cp.n_uavs, dt, g.kstate,
            st.zero_res, g.user, st.Vd_base, gout,
        )),
        (governor_step_k, (
            gv.params, gv.kstate, i, i, dt, sens.Va, sens.x_w_n, gout.q_nd,
            gout.w_nd_d, gout.w_nd_d_dot, ref,
        )),
        (autopilot_step_k, (
            ap.params, ap.state, i, i, st.x, st.wind_n, ref.q_nr, ref.w_nr_r,
            ref.w_nr_r_dot, gout.Vd, st.zero1, dt, st.delta_cmd,
        )),
        (rk4_steps_k, (
            sim._af, i, i, st.live, st.x_prev, st.delta_cmd, st.wind_n, st.zero3, dt,
            st.rk4_work, st.x,
        )),
        (collisions_envs_k, (
            sim.world.arrays, i, i, cp.n_uavs, st.x_prev[:, 0:3], st.x[:, 0:3],
            st.live, cp.dmin, cp.uav_collisions, st.col_kind, st.col_other, st.col_t,
            st.col_p,
        )),
    ]  # fmt: skip
    return [(k, tuple(k.typeof_pyval(a) for a in args)) for k, args in calls]


def start(sim: Any) -> None:
    """Start the child compiling the driver's kernels for ``sim``, if worth it."""
    global _CHILD
    from uav_subsume_env.guidance.subsumption import guidance_step_k

    if _CHILD is not None or os.environ.get("UAV_SUBSUME_COMPILE_AHEAD") == "0":
        return
    if os.environ.get("NUMBA_DISABLE_JIT") == "1" or (os.cpu_count() or 1) < 2:
        return
    if _cached(guidance_step_k):
        return
    jobs = [
        (k.py_func.__module__, k.py_func.__name__, sig) for k, sig in signatures(sim)
    ]
    fd, path = tempfile.mkstemp(prefix="uav_subsume_compile_", suffix=".pkl")
    with os.fdopen(fd, "wb") as f:
        pickle.dump(jobs, f)
    _CHILD = subprocess.Popen(
        [sys.executable, "-m", "uav_subsume_env.envs._compile_ahead", path],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def wait(timeout: float = 600.0) -> None:
    """Wait for the child, if one runs (the driver compiles after it)."""
    global _CHILD
    if _CHILD is None:
        return
    try:
        _CHILD.wait(timeout)
    except subprocess.TimeoutExpired:
        _CHILD.kill()
    _CHILD = None


def _compile(path: str) -> None:
    """The child: compile each (module, kernel, signature) of the pickled jobs."""
    import importlib

    with open(path, "rb") as f:
        jobs = pickle.load(f)
    os.unlink(path)
    for module, name, sig in jobs:
        getattr(importlib.import_module(module), name).compile(sig)


if __name__ == "__main__":
    _compile(sys.argv[1])
