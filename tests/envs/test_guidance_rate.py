"""Guidance slower than the physics (``Scenario.guidance_dt``,
``SimConfig.guidance_every``): the default is every substep, bit for bit; with G > 1
the guidance output is held for G substeps, each env keeps its own phase (from its
reset) inside a chunk of envs, and bad values get one-line errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_subsume_env.envs.core import SimConfig
from uav_subsume_env.envs.engine import Engine
from uav_subsume_env.envs.scenario import make_scenario


def _engine(E: int, seeds, guidance_dt: float = 0.05) -> Engine:
    eng = Engine("paper", E, guidance_dt=guidance_dt)
    eng.reset(list(seeds))
    return eng


def _fly(n_steps: int, **kw) -> np.ndarray:
    eng = Engine("paper", 2, **kw)
    eng.reset([0, 1])
    A = np.zeros((eng.n, 3))
    for _ in range(n_steps):
        eng.step(A, reward=False, observe=False)
    return np.array(eng.sim.x)


def test_guidance_dt_of_the_physics_step_is_the_default_bit_for_bit():
    assert make_scenario("paper").guidance_every == 1
    np.testing.assert_array_equal(_fly(30), _fly(30, guidance_dt=0.01))


def test_guidance_output_is_held_between_guidance_steps():
    """G = 5: q_nd and the airspeed command change only at substeps 0, 5, 10, ...;
    the reference the governor makes of them changes every substep."""
    sim = _engine(1, [0]).sim
    sim.run(300)  # among the buildings
    q, ref = [], []

    def hook() -> None:
        q.append(np.array(sim.guidance_out.q_nd))
        ref.append(np.array(sim.reference.q_nr))

    sim.substep_hook = hook
    sim.run(20)
    for k in range(1, 20):
        held = np.array_equal(q[k], q[k - 1])
        assert held == (k % 5 != 0), k
        assert not np.array_equal(ref[k], ref[k - 1]), k


def test_each_env_keeps_its_own_guidance_phase_in_a_chunk():
    """Env 4 reset 3 substeps after the others (so its guidance steps fall on other
    substeps than its chunk's): it flies as a fresh env alone, and env 1 as env 1
    alone."""
    big = _engine(10, range(10))
    big.sim.run(3)
    mask = np.zeros(10, bool)
    mask[4] = True
    big.reset([4] * 10, env_mask=mask)
    big.sim.run(40)
    four, one = _engine(1, [4]), _engine(1, [1])
    four.sim.run(40)
    one.sim.run(43)
    np.testing.assert_array_equal(four.sim.x, big.sim.x[4 * 7 : 5 * 7])
    np.testing.assert_array_equal(one.sim.x, big.sim.x[1 * 7 : 2 * 7])


def test_paper_run_at_20_hz_guidance_keeps_the_team_safe():
    """The paper scenario with guidance at 20 Hz (physics and autopilot at 100 Hz):
    every UAV of seeds 0 and 1 arrives, none collides."""
    from uav_subsume_env.evaluation.harness import evaluate

    res = evaluate(
        "paper", "baseline", episodes=2, workers=1, progress=False,
        overrides={"guidance_dt": 0.05},
    )  # fmt: skip
    assert res.config["provenance"]["scenario"]["guidance_dt"] == 0.05
    for ep in res.episodes:
        assert ep.success and not ep.any_collision, ep


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (0.015, "whole multiple of physics_dt"),
        (0.03, "divides agent_dt"),
        (0.2, "divides agent_dt"),
        (-0.05, "finite number > 0"),
        (math.nan, "finite number > 0"),
        (True, "finite number > 0"),
        ("0.05", "finite number > 0"),
    ],
)
def test_bad_guidance_dt_is_a_one_line_error(value, match):
    with pytest.raises(ValueError, match=match):
        make_scenario("paper", guidance_dt=value)


@pytest.mark.parametrize("value", [0, -1, 2.5, True])
def test_bad_guidance_every_is_a_one_line_error(value):
    with pytest.raises(ValueError, match="guidance_every must be an integer >= 1"):
        SimConfig(guidance_every=value)
