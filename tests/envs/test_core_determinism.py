"""Bit-for-bit determinism of the compiled core: batch size, threads, processes, JIT.

The compiled driver runs blocks of envs in threads (``core._over_envs``); env e's
result must not depend on how many envs fly beside it, on the thread count or on the
process, and the same source must run as plain Python with ``NUMBA_DISABLE_JIT=1``.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import textwrap

import numpy as np

SCRIPT = textwrap.dedent(
    """
    import hashlib, sys
    import numpy as np
    from uav_subsume_env.dynamics import fixedwing as fw
    from uav_subsume_env.envs.core import SimConfig, Simulator
    from uav_subsume_env.world.layouts import (
        PAPER_START_HEADING, PAPER_STARTS, PAPER_WAYPOINTS, paper_layout)

    E, U, steps = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    cfg = SimConfig()
    x0 = fw.trim_state(cfg.airframe, 50.0, PAPER_STARTS[:U], np.full(U,
        PAPER_START_HEADING), wind_n=np.asarray(cfg.mean_wind_n))
    sim = Simulator(paper_layout(), E, U, cfg)
    sim.reset(np.broadcast_to(x0, (E, U, 13)), PAPER_WAYPOINTS, list(range(E)))
    sim.run(steps)
    x = np.ascontiguousarray(sim.x)
    print(hashlib.sha256(x.tobytes()).hexdigest())
    np.save(sys.argv[4], x) if len(sys.argv) > 4 else None
    """
)


def _run(env_extra: dict[str, str], *args: str) -> str:
    env = dict(os.environ)
    env.update(env_extra)
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    return out.stdout.strip().splitlines()[-1]


def _sim(E: int, seeds, U: int = 7):
    from uav_subsume_env.dynamics import fixedwing as fw
    from uav_subsume_env.envs.core import SimConfig, Simulator
    from uav_subsume_env.world.layouts import (
        PAPER_START_HEADING,
        PAPER_STARTS,
        PAPER_WAYPOINTS,
        paper_layout,
    )

    cfg = SimConfig()
    x0 = fw.trim_state(
        cfg.airframe,
        50.0,
        PAPER_STARTS[:U],
        np.full(U, PAPER_START_HEADING),
        wind_n=np.asarray(cfg.mean_wind_n),
    )
    sim = Simulator(paper_layout(), E, U, cfg)
    sim.reset(np.broadcast_to(x0, (E, U, 13)), PAPER_WAYPOINTS, list(seeds))
    return sim


def test_env_alone_equals_env_among_1024():
    big = _sim(1024, range(1024))
    big.run(40)
    for e in (0, 517, 1023):
        one = _sim(1, [e])
        one.run(40)
        np.testing.assert_array_equal(one.x, big.x[e * 7 : (e + 1) * 7])
        np.testing.assert_array_equal(one.wind_n, big.wind_n[e * 7 : (e + 1) * 7])


def test_thread_counts_and_processes_agree():
    # 16 envs: one even block per thread; 40 (5 driver chunks): chunk blocks that
    # the threads take in turn (core._over_envs)
    for E in ("16", "40"):
        sim = _sim(int(E), range(int(E)))
        sim.run(60)
        here = hashlib.sha256(np.ascontiguousarray(sim.x).tobytes()).hexdigest()
        h1 = _run({"NUMBA_NUM_THREADS": "1"}, E, "7", "60")
        h2 = _run({"NUMBA_NUM_THREADS": "2"}, E, "7", "60")
        assert h1 == h2 == here


def test_disable_jit_runs_the_same_source(tmp_path):
    sim = _sim(1, [0], U=2)
    sim.run(3)
    f = tmp_path / "x.npy"
    _run({"NUMBA_DISABLE_JIT": "1"}, "1", "2", "3", str(f))
    np.testing.assert_allclose(np.load(f), sim.x, rtol=1e-12, atol=1e-12)
