"""SB3 callbacks: episode outcome rates and periodic evaluation with the harness."""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from uav_subsume_env._atomic import atomic_path, atomic_write_text

__all__ = [
    "EpisodeOutcomeCallback",
    "HarnessEvalCallback",
    "RunProgressBar",
    "save_model",
]


def save_model(model: Any, path: Path, meta: dict[str, Any]) -> Path:
    """Save ``model`` to ``path`` (.zip) with a ``.json`` sidecar the
    ``sb3:PATH`` policy loader reads (algorithm, scenario, overrides, spaces)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    zp = path if path.suffix == ".zip" else path.with_suffix(".zip")
    with atomic_path(zp) as tmp:
        model.save(str(tmp))
    side = dict(meta)
    side["timesteps"] = int(model.num_timesteps)
    side["obs_shape"] = list(model.observation_space.shape)
    side["act_shape"] = list(model.action_space.shape)
    atomic_write_text(zp.with_suffix(".json"), json.dumps(side, indent=2, default=list))
    return zp


class EpisodeOutcomeCallback(BaseCallback):
    """Logs ``rollout/collision_<kind>``, ``rollout/arrival`` and
    ``rollout/episodes`` over the last ``window`` finished UAV episodes (black-death
    padding excluded; the vector env marks real episodes with ``"episode"``)."""

    def __init__(self, window: int = 200, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.outcomes: deque[str] = deque(maxlen=window)
        self.episodes = 0

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            if "episode" in info:
                self.episodes += 1
                if info.get("is_success"):
                    self.outcomes.append("arrived")
                else:
                    self.outcomes.append(info.get("collision", "none"))
        return True

    def _on_rollout_end(self) -> None:
        if not self.outcomes:
            return
        o = np.array(self.outcomes)
        for k in ("ground", "building", "uav", "arrived"):
            name = "arrival" if k == "arrived" else f"collision_{k}"
            self.logger.record(f"rollout/{name}", float(np.mean(o == k)))
        self.logger.record("rollout/episodes", self.episodes)

    def get_state(self) -> dict[str, Any]:
        """The window and count a resumed run continues (:mod:`train.checkpoint`)."""
        return {"outcomes": list(self.outcomes), "episodes": self.episodes}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state`'s dict."""
        self.outcomes.clear()
        self.outcomes.extend(state["outcomes"])
        self.episodes = int(state["episodes"])


class HarnessEvalCallback(BaseCallback):
    """Every ``every`` timesteps: save the model, evaluate it with
    :func:`uav_subsume_env.evaluation.evaluate` (policy ``sb3:<path>``, the PettingZoo
    env), log ``eval/*`` and keep ``best_model.zip`` (highest UAV arrival rate, then
    fewest collisions).

    Args:
        run_dir: the run folder (``eval/`` and ``best_model.zip`` go there).
        scenario: scenario name.
        overrides: scenario overrides (the training env's, with the layers).
        every: timesteps between evaluations.
        episodes, seed, workers: harness arguments.
        meta: sidecar metadata for saved models.
    """

    def __init__(
        self,
        run_dir: Path,
        scenario: str,
        overrides: dict[str, Any],
        every: int,
        episodes: int = 4,
        seed: int = 100_000,
        workers: int = 1,
        meta: dict[str, Any] | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.run_dir = Path(run_dir)
        self.scenario, self.overrides = scenario, dict(overrides)
        self.every, self.episodes, self.seed = int(every), int(episodes), int(seed)
        self.workers = int(workers)
        self.meta = dict(meta or {})
        self._next = self.every
        self.best: tuple[float, float] | None = None
        self.history: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        if self.every > 0 and self.num_timesteps >= self._next:
            self._next += self.every
            self.evaluate_now()
        return True

    def get_state(self) -> dict[str, Any]:
        """The next evaluation step, the best score and the history so far."""
        return {"next": self._next, "best": self.best, "history": list(self.history)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state`'s dict and rewrite ``eval/history.jsonl`` to its
        history (rows of evaluations after the checkpoint are dropped: the resumed
        run makes them again)."""
        self._next = int(state["next"])
        self.best = None if state["best"] is None else tuple(state["best"])
        self.history = [dict(r) for r in state["history"]]
        path = self.run_dir / "eval" / "history.jsonl"
        if path.exists() or self.history:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in self.history))

    def evaluate_now(self) -> dict[str, Any]:
        """Evaluate the current model; returns the harness summary."""
        from uav_subsume_env.evaluation import evaluate

        path = save_model(
            self.model, self.run_dir / "eval" / "latest_model.zip", self.meta
        )
        res = evaluate(
            self.scenario,
            policy=f"sb3:{path}",
            episodes=self.episodes,
            seed=self.seed,
            workers=self.workers,
            overrides=self.overrides,
            progress=False,
        )
        s = res.summary
        row = {
            "timesteps": int(self.num_timesteps),
            "success": s["success"]["rate"],
            "uav_arrival": s["uav_arrival"]["rate"],
            "uav_collision": s["uav_collision"]["rate"],
            "uav_collision_ground": s["uav_collision_ground"]["rate"],
            "uav_collision_building": s["uav_collision_building"]["rate"],
            "time_to_goal_median": (s.get("time_to_goal") or {}).get("median"),
            "wall_s": round(res.wall_time, 1),
        }
        for k, v in row.items():
            if k != "timesteps" and v is not None:
                self.logger.record(f"eval/{k}", v)
        self.logger.dump(self.num_timesteps)
        self.history.append(row)
        with open(self.run_dir / "eval" / "history.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        key = (row["uav_arrival"] or 0.0, -(row["uav_collision"] or 0.0))
        if self.best is None or key > self.best:
            self.best = key
            save_model(self.model, self.run_dir / "best_model.zip", self.meta)
        if self.verbose:
            print(f"eval @ {self.num_timesteps}: {row}", flush=True)
        return s


class RunProgressBar(BaseCallback):
    """One progress bar over a whole run learnt in several ``learn`` calls (SB3's
    ``progress_bar=True`` draws a new bar per call); starts at the model's timesteps
    (a resumed run) and ends at ``total``. Call :meth:`close` after the last call."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = int(total)
        self.pbar: Any = None

    def _on_training_start(self) -> None:
        if self.pbar is None:
            import warnings

            from tqdm import TqdmExperimentalWarning
            from tqdm.rich import tqdm

            with warnings.catch_warnings():  # "rich is experimental", as SB3 does
                warnings.simplefilter("ignore", TqdmExperimentalWarning)
                self.pbar = tqdm(total=self.total, initial=self.model.num_timesteps)

    def _on_step(self) -> bool:
        self.pbar.update(self.training_env.num_envs)
        return True

    def close(self) -> None:
        """Close the bar (nothing when none was drawn)."""
        if self.pbar is not None:
            self.pbar.refresh()
            self.pbar.close()
            self.pbar = None
