"""First use on a cold Numba cache: compile half of the driver's kernels in a second
process.

A fresh checkout compiles the whole closed loop on its first ``Simulator`` step
(about a minute and a half on one core). The kernels the driver calls out of line
(:func:`signatures`) do not depend on anything the first ``reset`` compiles, so when
the guidance's cache is empty the first :class:`~uav_subsume_env.envs.core.Simulator`
starts ``python -m uav_subsume_env.envs._compile_ahead FILE``: a child process that
compiles the largest of them (:data:`CHILD_KERNELS`: the guidance, the governor, the
collisions and the wall clearance, ~45 s here) for the driver's argument types (Numba
types of the very arrays the driver passes, read-only flags included, pickled to
FILE) into the same on-disk cache while this process compiles the reset's kernels.
Before the driver compiles, :func:`wait` compiles the rest of them in this process
(the autopilot, RK4, the turbulence and the event kernels, ~15 s) and then waits for
the child; the driver then finds them all compiled or cached. Results are the same
either way (the same compiled code), only sooner: the cold first step took 47-56 s
instead of 65-85 s in alternated runs on this machine (benchmarks/README.md, "Eighth
pass").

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

import numpy as np
from numba.core import types

__all__ = ["CHILD_KERNELS", "signatures", "start", "wait"]

#: the kernels of :func:`signatures` the child compiles; :func:`wait` compiles the
#: others here, after the reset's kernels (the two halves take about as long)
CHILD_KERNELS = (
    "guidance_step_k", "governor_step_k", "collisions_envs_k", "wall_clearance_k",
)  # fmt: skip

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
    """(kernel, Numba argument types) of every kernel the driver calls out of line
    in guidance mode, for ``sim``'s arrays (the expressions of ``core._run_envs``;
    a mismatch only costs the work: ``tests/envs/test_compile_ahead.py`` checks
    that the driver compiles nothing else). ``_sense_envs`` is not among them: the
    reset compiles it; nor are the turbulence kernels before the first reset (it
    makes ``sim.wind``)."""
    from uav_subsume_env.dynamics.autopilot import autopilot_step_k
    from uav_subsume_env.dynamics.fixedwing import rk4_steps_k
    from uav_subsume_env.dynamics.wind import (
        dryden_advance_k,
        dryden_update_k,
        dryden_wind_out_k,
        refill_streams_k,
    )
    from uav_subsume_env.guidance.governor import governor_step_k
    from uav_subsume_env.guidance.subsumption import (
        guidance_step_k,
        guidance_waypoint_k,
    )
    from uav_subsume_env.world.urban import (
        collisions_envs_k,
        min_uav_distance_k,
        wall_clearance_k,
    )

    g, gv, ap, cp, w = sim.guidance, sim.governor, sim.autopilot, sim._cp, sim.wind
    st, sens, gout, ref, dt = sim._st, sim._sens, sim._gout, sim._ref, cp.dt
    m = sim.world.arrays
    i, f = 0, 0.0  # the types only
    # x[:, 0:3] in the driver: strided ("A"; numpy calls one row C-contiguous)
    xs = types.Array(types.float64, 2, "A")
    x3 = st.x[i, 0:3]  # a row's first three (1-D C)
    calls = [
        (guidance_step_k, (
            g.params, g.codes, g.slots, sens, i, i, cp.n_uavs, dt, g.kstate,
            st.zero_res, g.user, st.Vd_base, gout,
        )),
        (governor_step_k, (
            gv.params, gv.kstate, i, i, dt, sens.Va, sens.x_w_n, gout.q_nd,
            gout.w_nd_d, gout.w_nd_d_dot, ref,
        )),
        (collisions_envs_k, (
            m, i, i, cp.n_uavs, xs, xs, st.live, cp.dmin, cp.uav_collisions,
            st.col_kind, st.col_other, st.col_t, st.col_p,
        )),
        (autopilot_step_k, (
            ap.params, ap.state, i, i, st.x, st.wind_n, ref.q_nr, ref.w_nr_r,
            ref.w_nr_r_dot, gout.Vd, st.zero1, dt, st.delta_cmd,
        )),
        (rk4_steps_k, (
            sim._af, i, i, st.live, st.x_prev, st.delta_cmd, st.wind_n, st.zero3, dt,
            st.rk4_work, st.x,
        )),
        (guidance_waypoint_k, (g.kstate, i, i, sens.p_n, gout)),
        (wall_clearance_k, (m, x3, f)),
        (min_uav_distance_k, (xs, st.alive[0:0], i)),
    ]  # fmt: skip
    if w is not None:
        noise_row = np.zeros(w.noise.shape[-1])  # noise[i, pos[i]] in the driver
        calls += [
            (refill_streams_k, (w.stream_addresses, w.noise, w.noise_pos, i, i, i)),
            (dryden_update_k, (w.kernel_params, w.state, i, dt, f, f)),
            (dryden_advance_k, (w.state, i, noise_row)),
            (dryden_wind_out_k, (w.kernel_params, w.state, i, st.wind_n[i])),
        ]
    return [
        (k, tuple(a if isinstance(a, types.Type) else k.typeof_pyval(a) for a in args))
        for k, args in calls
    ]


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
        (k.py_func.__module__, k.py_func.__name__, sig)
        for k, sig in signatures(sim)
        if k.py_func.__name__ in CHILD_KERNELS
    ]
    fd, path = tempfile.mkstemp(prefix="uav_subsume_compile_", suffix=".pkl")
    with os.fdopen(fd, "wb") as f:
        pickle.dump(jobs, f)
    _CHILD = subprocess.Popen(
        [sys.executable, "-m", "uav_subsume_env.envs._compile_ahead", path],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def wait(sim: Any, timeout: float = 600.0) -> None:
    """If a child runs: compile the kernels of :func:`signatures` it leaves to this
    process (for ``sim``'s arrays, after its first reset), then wait for it (the
    driver compiles after it)."""
    global _CHILD
    if _CHILD is None:
        return
    try:
        for k, sig in signatures(sim):
            if k.py_func.__name__ not in CHILD_KERNELS:
                k.compile(sig)
    finally:  # the child is waited for (or killed) even if a compile here fails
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
