"""The paper's run, full length (slow: minutes)."""

from __future__ import annotations

import pytest

from uav_subsume_env.evaluation import episode_metrics, record_episode


@pytest.mark.slow
def test_paper_seed2_all_arrive_without_collision():
    """Seed 2 of the paper scenario (turbulence on), as shown in REPRODUCTION.md."""
    rec = record_episode("paper", seed=2)
    m = episode_metrics(rec)
    assert m.success, [(u.agent, u.reached, u.collision_kind) for u in m.uavs]
    assert m.min_wall_clearance > 5.0
    assert m.min_agl > 30.0
    assert all(120.0 < u.time_to_goal < 170.0 for u in m.uavs)
