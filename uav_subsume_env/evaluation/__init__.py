"""Evaluation: run policies over many seeds, metrics, tables, figures and animations.

Public API::

    from uav_subsume_env.evaluation import evaluate, load_policy, EpisodeRecord
    res = evaluate("paper", policy="baseline", episodes=50, seed=0, workers=None)
    print(res.table()); res.write("out/eval")

    rec = record_episode("paper", seed=3)               # one EpisodeRecord
    render_figures(rec, "out/fig"); animate_episode(rec, "out/fig/episode.gif")

Metrics are pure functions of an :class:`EpisodeRecord` (:func:`episode_metrics`,
:func:`uav_metrics`, :func:`aggregate`, :func:`wilson_interval`). Figures and the
animation import matplotlib lazily (Agg backend), on first use.
"""

from __future__ import annotations

from typing import Any

from .harness import (
    EvalSpec,
    EvaluationResult,
    default_workers,
    evaluate,
    make_env,
    run_episode,
    run_episodes,
)
from .metrics import (
    SAFETY_LIMITS,
    EpisodeMetrics,
    Interval,
    SafetyLimits,
    UavMetrics,
    aggregate,
    episode_metrics,
    uav_metrics,
    wilson_interval,
)
from .policies import (
    Policy,
    PolicyLoader,
    ZeroPolicy,
    load_policy,
    policy_names,
    register_policy,
)
from .record import COLLISION_NAMES, EpisodeRecord, RecordBuilder
from .report import format_table, write_results

__all__ = [
    "COLLISION_NAMES",
    "SAFETY_LIMITS",
    "EpisodeMetrics",
    "EpisodeRecord",
    "EvalSpec",
    "EvaluationResult",
    "Interval",
    "Policy",
    "PolicyLoader",
    "RecordBuilder",
    "SafetyLimits",
    "UavMetrics",
    "ZeroPolicy",
    "aggregate",
    "animate_episode",
    "default_workers",
    "episode_metrics",
    "evaluate",
    "format_table",
    "load_policy",
    "make_env",
    "plot_3d",
    "plot_activity",
    "plot_time_series",
    "plot_top_view",
    "policy_names",
    "record_episode",
    "register_policy",
    "render_figures",
    "run_episode",
    "run_episodes",
    "save_figure",
    "uav_metrics",
    "wilson_interval",
    "write_results",
]

_LAZY = {
    "plot_top_view": "figures",
    "plot_time_series": "figures",
    "plot_3d": "figures",
    "plot_activity": "figures",
    "save_figure": "figures",
    "render_figures": "figures",
    "animate_episode": "animation",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        mod = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(mod, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def record_episode(
    scenario: str = "paper",
    seed: int = 0,
    policy: str = "baseline",
    overrides: dict[str, Any] | None = None,
    record_every: int = 10,
    engine: str = "auto",
) -> EpisodeRecord:
    """Fly and record one seeded episode (in this process).

    Args:
        scenario: registered scenario name.
        seed: episode seed.
        policy: policy spec.
        overrides: scenario field overrides.
        record_every: sample every this many physics substeps.
        engine: ``"auto"``, ``"env"`` or ``"batched"``.

    Returns:
        The :class:`EpisodeRecord`.
    """
    spec = EvalSpec(scenario, policy, dict(overrides or {}), record_every, engine)
    return run_episodes(spec, [int(seed)])[0]
