"""The harness run on a trained model at the end of training, shared by both
backends (:mod:`train.cli` for SB3, :mod:`train.rllib` for RLlib)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

__all__ = ["final_evaluation"]


def final_evaluation(
    cfg: Any,
    policy: str,
    overrides: dict[str, Any],
    run_dir: Path,
    progress: bool = False,
    verbose: bool = False,
) -> dict[str, Any]:
    """The harness run on a trained model at the end of training (both backends):
    ``cfg.eval.final_episodes`` episodes, written to ``run_dir/eval/final``.

    Returns:
        The summary's success, arrival, collision and time-to-goal entries.
    """
    from uav_subsume_env.evaluation import evaluate

    ev = cfg.eval
    res = evaluate(
        cfg.env.scenario,
        policy=policy,
        episodes=ev.final_episodes,
        seed=ev.seed,
        workers=ev.workers,
        overrides=overrides,
        progress=progress,
    )
    res.write(run_dir / "eval" / "final")
    if verbose:
        print(res.table(f"final evaluation of {policy}"), file=sys.stderr)
    return {
        k: res.summary[k]
        for k in ("success", "uav_arrival", "uav_collision", "time_to_goal")
    }
