"""The cold-cache compile-ahead child: it runs the driver's calls without error, it is
started only when the guidance is not cached, and it can be switched off."""

from __future__ import annotations

import os
import pickle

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


def test_child_entry_runs_the_driver_calls(tmp_path):
    sim = _sim()
    path = tmp_path / "sim.pkl"
    path.write_bytes(pickle.dumps(sim))
    ca._compile(str(path))  # in this process: every call must type and run
    assert not path.exists()
    from uav_subsume_env.guidance.subsumption import guidance_step_k

    # the child's call compiled no new signature: the driver's was already there
    sigs = [tuple(str(t) for t in s) for s in guidance_step_k.signatures]
    assert len(sigs) == len(set(sigs))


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
    ca.wait()
    assert child.returncode == 0 and ca._CHILD is None
