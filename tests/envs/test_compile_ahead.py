"""The cold-cache compile-ahead child: it runs the driver's calls without error, it is
started only when the guidance is not cached, and it can be switched off."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.envs import _compile_ahead as ca
from uav_subsume_env.envs.core import SimConfig, Simulator
from uav_subsume_env.world.layouts import (
    PAPER_START_HEADING,
    PAPER_STARTS,
    PAPER_WAYPOINTS,
    paper_layout,
)


def _sim() -> Simulator:
    cfg = SimConfig()
    sim = Simulator(paper_layout(), 1, 7, cfg)
    x0 = fw.trim_state(
        cfg.airframe, 50.0, PAPER_STARTS, np.full(7, PAPER_START_HEADING),
        wind_n=np.asarray(cfg.mean_wind_n),
    )  # fmt: skip
    sim.reset(x0[None], PAPER_WAYPOINTS, [0])
    sim.run(1)
    return sim


_SIGNATURES = """
import sys
sys.path.insert(0, {tests!r})
from numba.core import event
from test_compile_ahead import _sim
from uav_subsume_env.envs import _compile_ahead as ca

stack = []
class Nested(event.Listener):  # what compiles directly under the driver's compile
    def on_start(self, ev):
        name = ev.data["dispatcher"].py_func.__name__
        if stack == ["_run_envs"]:
            print("nested", name)
        stack.append(name)
    def on_end(self, ev):
        stack.pop()
event.register("numba:compile", Nested())
sim = _sim()  # cold cache, compile-ahead off: the driver compiles every kernel here
for k, sig in ca.signatures(sim):
    print("job", k.py_func.__name__, sig in k.signatures)
"""


def test_child_signatures_are_the_driver_signatures(tmp_path):
    """On a cold cache with compile-ahead off the driver compiles every kernel it
    calls out of line, nested in its own compile; those are exactly the kernels of
    :func:`signatures`, with exactly its types (read-only flags included), so in a
    cold process the driver compiles nothing but itself once the jobs are done. (A
    second copy of the reset's ``_sense_envs``, as literal-typed flags once made,
    would show here as a nested compile outside the jobs.)"""
    # NUMBA_OPT=0: what compiles, nested in what and with which types, does not
    # depend on LLVM's optimisation level (Numba inlines kernel_inline in its own
    # IR), which takes much of the compile time
    env = dict(
        os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"),
        UAV_SUBSUME_COMPILE_AHEAD="0", NUMBA_OPT="0",
    )  # fmt: skip
    code = _SIGNATURES.format(tests=os.path.dirname(__file__))
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True,
        check=True,
    ).stdout.split("\n")  # fmt: skip
    rows = [r.split() for r in out if r.strip()]
    jobs = [r[1:] for r in rows if r[0] == "job"]
    nested = {r[1] for r in rows if r[0] == "nested"}
    assert [j[0] for j in jobs] == [
        "guidance_step_k", "governor_step_k", "collisions_envs_k", "autopilot_step_k",
        "rk4_steps_k", "guidance_waypoint_k", "wall_clearance_k", "min_uav_distance_k",
        "refill_streams_k", "dryden_update_k", "dryden_advance_k", "dryden_wind_out_k",
    ]  # fmt: skip
    assert all(j[1] == "True" for j in jobs), jobs
    assert nested and nested <= {j[0] for j in jobs}, nested
    assert set(ca.CHILD_KERNELS) <= {j[0] for j in jobs}


def test_child_entry_compiles_the_jobs_and_removes_its_file(tmp_path):
    sim = _sim()
    jobs = [
        (k.py_func.__module__, k.py_func.__name__, s) for k, s in ca.signatures(sim)
    ]
    path = tmp_path / "jobs.pkl"
    path.write_bytes(pickle.dumps(jobs))  # Numba types pickle
    ca._compile(str(path))
    assert not path.exists()
    for k, sig in ca.signatures(sim):
        assert sig in k.signatures


def test_started_only_when_needed(monkeypatch):
    sim = _sim()
    assert ca._CHILD is None
    ca.start(sim)  # the guidance is compiled in this process: nothing to do
    assert ca._CHILD is None
    monkeypatch.setattr(ca, "_cached", lambda d: False)
    monkeypatch.setenv("UAV_SUBSUME_COMPILE_AHEAD", "0")
    ca.start(sim)
    assert ca._CHILD is None
    monkeypatch.delenv("UAV_SUBSUME_COMPILE_AHEAD")
    ca.start(sim)
    child = ca._CHILD
    if (os.cpu_count() or 1) < 2:
        assert child is None
        return
    assert child is not None
    compiled = []  # what wait() compiles here (spies on the kernels' compile)

    class Spy:
        def __init__(self, k):
            self.k, self.py_func = k, k.py_func

        def compile(self, sig):
            compiled.append(self.py_func.__name__)
            return self.k.compile(sig)

    real = ca.signatures
    monkeypatch.setattr(ca, "signatures", lambda s: [(Spy(k), g) for k, g in real(s)])
    ca.wait(sim)  # the half left to this process, then the child
    assert child.returncode == 0 and ca._CHILD is None
    here = [k.py_func.__name__ for k, _ in real(sim)]
    assert compiled == [n for n in here if n not in ca.CHILD_KERNELS]
    assert compiled and not set(compiled) & set(ca.CHILD_KERNELS)
    for k, sig in real(sim):
        if k.py_func.__name__ not in ca.CHILD_KERNELS:
            assert sig in k.signatures, k.py_func.__name__
