"""The trained residuals shipped in docs/results/rl/models still load and still do
what their result tables say (a regression check of the obs/action layout)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from uav_subsume_env.evaluation import evaluate  # noqa: E402

MODELS = Path(__file__).resolve().parents[2] / "docs" / "results" / "rl" / "models"


def test_trap_model_escapes_where_the_baseline_crashes():
    # the baseline hits the pocket's wall at ~25 s; the residual turns away and
    # reaches the waypoint (~50 s; with the residual clipped to 10 deg from the first
    # detection it passes the pocket at ~50 m, no longer ~220 m)
    kw = dict(episodes=1, seed=0, workers=1, progress=False)
    base = evaluate("trap", "baseline", **kw, overrides={"time_limit": 30.0})
    learned = evaluate("trap", f"sb3:{MODELS / 'trap_escape_ppo.zip'}", **kw)
    (b,) = base.episodes[0].uavs
    (m,) = learned.episodes[0].uavs
    assert b.collided and b.collision_kind == "building"
    assert m.reached and not m.collided and m.min_wall_clearance > 20.0


def test_fast_model_flies_faster_than_the_baseline():
    kw = dict(
        episodes=1,
        seed=0,
        workers=1,
        progress=False,
        overrides={"time_limit": 15.0, "residual_speed": True},
        keep_records=True,
    )
    base = evaluate("paper_single", "baseline", **kw)
    fast = evaluate("paper_single", f"sb3:{MODELS / 'paper_fast_ppo.zip'}", **kw)
    va_b = float(base.records[0].Va[50:].mean())  # after the first 5 s
    va_f = float(fast.records[0].Va[50:].mean())
    assert abs(va_b - 50.0) < 1.0 and va_f > va_b + 3.0
    assert not fast.episodes[0].uavs[0].collided
