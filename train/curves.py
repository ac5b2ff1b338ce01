"""Print a run's learning curve from its TensorBoard logs.

python -m train.curves runs/trap_escape_ppo-<time> [--tags rollout/ep_rew_mean ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_TAGS = (
    "rollout/ep_rew_mean",
    "rollout/ep_len_mean",
    "rollout/success_rate",
    "rollout/collision_building",
    "rollout/collision_ground",
    "eval/uav_arrival",
    "eval/uav_collision",
)


def scalars(run_dir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """``{tag: [(step, value), ...]}`` from every event file under ``run_dir``."""
    from tensorboard.backend.event_processing.event_accumulator import (
        EventAccumulator,
    )

    out: dict[str, list[tuple[int, float]]] = {}
    for f in sorted(Path(run_dir).rglob("events.out.tfevents.*")):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags().get("scalars", []):
            out.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
    return {k: sorted(v) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    """Print one row per logged step with the chosen tags."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run_dir")
    ap.add_argument("--tags", nargs="+", default=list(DEFAULT_TAGS))
    args = ap.parse_args(argv)
    s = scalars(args.run_dir)
    tags = [t for t in args.tags if t in s]
    steps = sorted({st for t in tags for st, _ in s[t]})
    print("timesteps  " + "  ".join(f"{t.split('/')[-1]:>18}" for t in tags))
    for st in steps:
        vals = []
        for t in tags:
            d = dict(s[t])
            vals.append(f"{d[st]:>18.3f}" if st in d else f"{'':>18}")
        print(f"{st:>9}  " + "  ".join(vals))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
