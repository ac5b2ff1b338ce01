"""The trained residuals shipped in docs/results/rl/models still load and still do
what their result tables say (a regression check of the obs/action layout)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from uav_subsume_env.evaluation import evaluate  # noqa: E402

MODELS = Path(__file__).resolve().parents[2] / "docs" / "results" / "rl" / "models"


def test_trap_model_escapes_where_the_baseline_crashes():
    # the baseline hits the pocket's wall at ~25 s; the residual turns away
    kw = dict(
        episodes=1, seed=0, workers=1, progress=False, overrides={"time_limit": 30.0}
    )
    base = evaluate("trap", "baseline", **kw)
    learned = evaluate("trap", f"sb3:{MODELS / 'trap_escape_ppo.zip'}", **kw)
    (b,) = base.episodes[0].uavs
    (m,) = learned.episodes[0].uavs
    assert b.collided and b.collision_kind == "building"
    assert not m.collided and m.min_wall_clearance > 100.0
