"""``python -m train --backend rllib``: a residual task with RLlib PPO on Ray.

One policy (``shared_policy``) flies every UAV: the env is RLlib's own PettingZoo
parallel-env wrapper over ``uav_subsume_env.parallel_env`` (see
:mod:`uav_subsume_env.envs.rllib`), registered with ``ray.tune.registry.register_env``
and built in every env runner from the plain ``env_config`` ``{"scenario",
"overrides"}``. Env runners are Ray actors (``num_env_runners`` of them, each with
``env.n_envs`` envs); the learner runs in this process (CPU, or one GPU with
``device = "cuda"``).

The config file is the SB3 backend's (:mod:`train.config`), read the RLlib way:

* ``algo = "ppo"`` (the only algorithm of this backend), ``seed``,
  ``total_timesteps`` (agent steps summed over UAVs, as in SB3: training stops at the
  first iteration that reaches it), ``device``, ``torch_threads`` (learner);
* ``[env]``: ``scenario``, ``n_envs`` (= ``num_envs_per_env_runner``), ``layers``,
  ``[env.overrides]``, ``[env.rewards]`` exactly as for SB3 (``respawn`` must stay
  off; ``policy`` is SB3's and is not used here);
* ``[algo_kwargs]``: ``PPOConfig.training`` arguments (``lr``, ``gamma``,
  ``lambda_``, ``train_batch_size_per_learner``, ``minibatch_size``, ``num_epochs``,
  ``clip_param``, ...), plus sub-tables named after an ``AlgorithmConfig`` method
  (``env_runners``, ``learners``, ``resources``, ``reporting``, ``debugging``,
  ``fault_tolerance``) passed to it, and ``model_config`` (``DefaultModelConfig``
  fields: ``fcnet_hiddens``, ``fcnet_activation``, ``vf_share_layers``, ...);
* ``[checkpoint] every`` (agent steps) and ``[eval]`` (harness evaluations of the
  latest checkpoint, as the ``rllib:`` policy) as for SB3.

The run folder gets ``config.json``, ``progress.jsonl`` (one line per iteration),
``checkpoints/step_<n>/`` and the final ``checkpoint/`` (RLlib Algorithm
checkpoints, each with a ``uav_policy.json`` sidecar: scenario, overrides, layers,
action mapping), ``eval/`` and ``result.json``. Evaluate with
``uav-subsume evaluate --policy rllib:runs/<run>`` (the final checkpoint's RLModule).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from uav_subsume_env._atomic import atomic_folder, atomic_write_text

from .checkpoint import (
    MANIFEST,
    RLLIB_FORMAT,
    NotResumable,
    read_manifest,
    start_run_dir,
    write_manifest,
)
from .config import TrainConfig
from .final_eval import final_evaluation

__all__ = ["RLLIB_ALGOS", "build_algorithm_config", "train_rllib", "save_checkpoint"]

RLLIB_ALGOS = ("ppo",)

#: ``[algo_kwargs]`` sub-tables passed to the ``AlgorithmConfig`` method of that name.
_METHOD_SECTIONS = (
    "env_runners",
    "learners",
    "resources",
    "reporting",
    "debugging",
    "fault_tolerance",
)


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def build_algorithm_config(
    cfg: TrainConfig,
    num_env_runners: int | None = None,
) -> Any:
    """The RLlib ``PPOConfig`` of ``cfg`` (shared policy, registered env).

    Args:
        cfg: the training config (see the module docstring for the mapping).
        num_env_runners: env-runner actors; None: ``algo_kwargs.env_runners``'s
            ``num_env_runners``, else 2.

    Raises:
        ValueError: another algorithm than PPO, or an unknown RLlib argument.
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    from uav_subsume_env.envs.rllib import (
        RLLIB_ENV_NAME,
        SHARED_POLICY_ID,
        env_config,
        shared_policy_mapping,
    )

    if cfg.algo not in RLLIB_ALGOS:
        raise ValueError(
            f"the rllib backend trains {', '.join(RLLIB_ALGOS)}; got algo "
            f"{cfg.algo!r} (use --backend sb3 for it)"
        )
    if cfg.env.respawn:
        raise ValueError(
            "env.respawn is a feature of the SB3 vector env; the rllib backend runs "
            "whole PettingZoo episodes (set respawn = false)"
        )
    kw = dict(cfg.algo_kwargs)
    sections = {k: dict(kw.pop(k)) for k in _METHOD_SECTIONS if k in kw}
    model = dict(kw.pop("model_config", {}))
    runners = sections.pop("env_runners", {})
    if num_env_runners is not None:
        runners["num_env_runners"] = int(num_env_runners)
    runners.setdefault("num_env_runners", 2)
    runners.setdefault("num_envs_per_env_runner", cfg.env.n_envs)
    # RLlib drops the samples of env runners slower than sample_timeout_s (60 s by
    # default): an iteration of this simulator (~20-50 env steps/s per core) can take
    # longer, so wait for every runner unless the config says otherwise
    runners.setdefault("sample_timeout_s", None)
    learners = sections.pop("learners", {})
    device = cfg.device
    if device == "auto":
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    learners.setdefault("num_gpus_per_learner", 0 if device == "cpu" else 1)

    conf = PPOConfig().environment(
        RLLIB_ENV_NAME,
        env_config=env_config(cfg.env.scenario, cfg.env.scenario_overrides()),
    )
    conf = conf.multi_agent(
        policies={SHARED_POLICY_ID},
        policy_mapping_fn=shared_policy_mapping,
    )
    try:
        conf = conf.env_runners(**runners)
        conf = conf.learners(**learners)
        for name, args in sections.items():
            conf = getattr(conf, name)(**args)
        debugging = sections.get("debugging", {})
        if "seed" not in debugging:
            conf = conf.debugging(seed=cfg.seed)
        conf = conf.training(**kw)
        if model:
            act = model.get("fcnet_activation")
            if isinstance(act, str):
                model["fcnet_activation"] = act.lower()
            conf = conf.rl_module(model_config=DefaultModelConfig(**model))
    except TypeError as e:
        raise ValueError(f"[algo_kwargs]: {e}") from None
    return conf


def _sidecar(cfg: TrainConfig, conf: Any, layers: tuple[str, ...], steps: int) -> dict:
    from uav_subsume_env.envs.rllib import SHARED_POLICY_ID

    return {
        "format": "uav_subsume_env.rllib/1",
        "algo": cfg.algo,
        "scenario": cfg.env.scenario,
        "overrides": _plain(cfg.env.scenario_overrides()),
        "layers": list(layers),
        "module_id": SHARED_POLICY_ID,
        "normalize_actions": bool(conf.normalize_actions),
        "clip_actions": bool(conf.clip_actions),
        "config": cfg.name,
        "agent_steps": int(steps),
    }


def save_checkpoint(algo: Any, path: Path, sidecar: dict) -> Path:
    """``algo.save_to_path`` plus the ``uav_policy.json`` sidecar, written to a
    temporary folder beside ``path`` and renamed to it (an older ``path`` is
    replaced): a killed run leaves no half-written checkpoint under ``path``."""
    from uav_subsume_env.evaluation.rllib_policy import SIDECAR

    path = Path(path).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_folder(path) as tmp:
        algo.save_to_path(str(tmp))
        atomic_write_text(tmp / SIDECAR, json.dumps(sidecar, indent=2) + "\n")
    return path


def _agent_steps(result: dict) -> int:
    """Agent steps sampled so far (summed over agents) from a ``train()`` result."""
    r = result.get("env_runners", {})
    v = r.get("num_agent_steps_sampled_lifetime")
    if isinstance(v, dict):
        return int(sum(float(x) for x in v.values()))
    if v is not None:
        return int(v)
    return int(r.get("num_env_steps_sampled_lifetime", 0))


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _iteration_row(result: dict, steps: int, wall: float) -> dict[str, Any]:
    r = result.get("env_runners", {})
    learner = result.get("learners", {}).get("shared_policy", {})
    return {
        "iteration": int(result.get("training_iteration", 0)),
        "agent_steps": steps,
        "env_steps": int(r.get("num_env_steps_sampled_lifetime", 0)),
        "episodes": int(r.get("num_episodes_lifetime", 0)),
        "episode_return_mean": _num(r.get("episode_return_mean")),
        "episode_len_mean": _num(r.get("episode_len_mean")),
        "time_this_iter_s": _num(result.get("time_this_iter_s")),
        "sample_s": _num(r.get("sample")),
        "policy_loss": _num(learner.get("policy_loss")),
        "vf_loss": _num(learner.get("vf_loss")),
        "entropy": _num(learner.get("entropy")),
        "wall_s": round(wall, 2),
    }


def train_rllib(
    cfg: TrainConfig,
    run_dir: str | Path,
    num_env_runners: int | None = None,
    ray_address: str | None = None,
    num_cpus: int | None = None,
    max_iterations: int | None = None,
    verbose: int = 1,
    resume: bool = False,
) -> dict[str, Any]:
    """Train ``cfg`` with RLlib PPO into ``run_dir``; returns a result dict.

    Args:
        cfg: the training config.
        run_dir: the run folder (created).
        num_env_runners: env-runner actors (default: see
            :func:`build_algorithm_config`).
        ray_address: an existing Ray cluster; None: a local Ray (or the connected
            one).
        num_cpus: CPUs of a local Ray started here (default: all).
        max_iterations: stop after this many ``train()`` iterations (counted over
            the whole run, a resumed one included) even before ``total_timesteps``.
        verbose: 0 silent, 1 one line per iteration on stderr.
        resume: continue the run of ``run_dir`` from the checkpoint named by
            ``checkpoints/latest.json`` (``cfg`` must be its ``config.json``): the
            algorithm's state is restored into a freshly built one (weights,
            optimiser, connectors, iteration and step counters), ``progress.jsonl``
            and ``eval/history.jsonl`` are cut back to that checkpoint, and the env
            runners are seeded from ``(seed, iteration)`` so that they do not fly
            the first iteration's episodes again. Not bit for bit.

    Returns:
        Paths (``checkpoint``, ``run_dir``), agent steps, iterations, timings
        (``train_wall_s``, ``agent_steps_per_s``) and evaluation results.
    """
    from uav_subsume_env.envs.rllib import make_parallel_env, register_rllib_env
    from uav_subsume_env.evaluation.ray_backend import import_ray, init_ray

    if cfg.algo not in RLLIB_ALGOS:
        raise ValueError(
            f"the rllib backend trains {', '.join(RLLIB_ALGOS)}; got algo "
            f"{cfg.algo!r} (use --backend sb3 for it)"
        )
    if max_iterations is not None and max_iterations < 1:
        raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
    run_dir = Path(run_dir).resolve()
    man: dict[str, Any] | None = None
    if resume:
        man = read_manifest(run_dir, RLLIB_FORMAT)
        if not (run_dir / man["checkpoint"]).is_dir():
            raise NotResumable(
                f"{run_dir / 'checkpoints' / MANIFEST}: its checkpoint "
                f"{man['checkpoint']} is missing"
            )
    ov = cfg.env.scenario_overrides()
    probe = make_parallel_env({"scenario": cfg.env.scenario, "overrides": ov})
    layers = tuple(probe.layers)
    probe.close()
    ray = import_ray()
    if resume:
        run_dir.mkdir(parents=True, exist_ok=True)
    else:
        start_run_dir(run_dir, cfg.to_dict(), "rllib")
    if cfg.torch_threads:
        import torch

        torch.set_num_threads(cfg.torch_threads)
    started = init_ray(ray_address, num_cpus)
    try:
        register_rllib_env()
        conf = build_algorithm_config(cfg, num_env_runners)
        if man is not None and "seed" not in cfg.algo_kwargs.get("debugging", {}):
            ss = np.random.SeedSequence([cfg.seed, int(man["iteration"])])
            conf = conf.debugging(seed=int(ss.generate_state(1)[0] % 2**31))
        t_build = time.perf_counter()
        algo = conf.build_algo()
        if man is not None:
            algo.restore_from_path(str(run_dir / man["checkpoint"]))
        build_s = time.perf_counter() - t_build
        steps, wall_before = 0, 0.0
        rows: list[dict[str, Any]] = []
        history: list[dict[str, Any]] = []
        if man is None:
            atomic_write_text(run_dir / "progress.jsonl", "")
        else:
            steps, wall_before = int(man["agent_steps"]), float(man["train_wall_s"])
            rows = _cut_jsonl(run_dir / "progress.jsonl", "agent_steps", steps)
            history = _cut_jsonl(run_dir / "eval" / "history.jsonl", "timesteps", steps)
        if verbose:
            what = f"resuming at {steps} of" if resume else "for"
            print(
                f"training RLlib PPO on {cfg.env.scenario} (shared policy, layers "
                f"{layers}) with {conf.num_env_runners} env runners x "
                f"{conf.num_envs_per_env_runner} envs {what} {cfg.total_timesteps} "
                f"agent steps; run folder {run_dir}",
                file=sys.stderr,
                flush=True,
            )
        t0, n0 = time.perf_counter(), len(rows)
        every, ev_every = cfg.checkpoint_every, cfg.eval.every
        next_ckpt = (steps // every + 1) * every if every else 0
        next_eval = (steps // ev_every + 1) * ev_every if ev_every else 0

        def checkpoint(path: Path) -> Path:
            """A checkpoint, then the manifest naming it (written last)."""
            ckpt = save_checkpoint(algo, path, _sidecar(cfg, conf, layers, steps))
            write_manifest(
                run_dir,
                {
                    "format": RLLIB_FORMAT,
                    "checkpoint": str(ckpt.relative_to(run_dir)),
                    "agent_steps": steps,
                    "iteration": len(rows),
                    "train_wall_s": wall_before + time.perf_counter() - t0,
                },
            )
            return ckpt

        try:
            while steps < cfg.total_timesteps and not (
                max_iterations and len(rows) >= max_iterations
            ):
                result = algo.train()
                prev, steps = steps, _agent_steps(result)
                if steps <= prev:
                    print(
                        f"warning: iteration {len(rows) + 1} sampled no agent steps "
                        "(env runners slower than env_runners.sample_timeout_s?)",
                        file=sys.stderr,
                        flush=True,
                    )
                row = _iteration_row(
                    result, steps, wall_before + time.perf_counter() - t0
                )
                rows.append(row)
                with open(run_dir / "progress.jsonl", "a") as f:
                    f.write(json.dumps(row) + "\n")
                if verbose:
                    ret = row["episode_return_mean"]
                    print(
                        f"iter {row['iteration']}: {steps} agent steps, "
                        f"{row['episodes']} episodes, return "
                        f"{'n/a' if ret is None else f'{ret:.2f}'}, "
                        f"{row['time_this_iter_s'] or 0:.1f} s",
                        file=sys.stderr,
                        flush=True,
                    )
                ckpt = None
                step_dir = run_dir / "checkpoints" / f"step_{steps:09d}"
                if every and steps >= next_ckpt:
                    ckpt = checkpoint(step_dir)
                    next_ckpt = (steps // every + 1) * every
                if ev_every and steps >= next_eval:
                    if ckpt is None:
                        ckpt = checkpoint(step_dir)
                    history.append(_evaluate(cfg, ckpt, steps, run_dir, verbose))
                    next_eval = (steps // ev_every + 1) * ev_every
            wall = wall_before + time.perf_counter() - t0
            final = run_dir / "checkpoint"
            if man is None or man["checkpoint"] != "checkpoint" or len(rows) > n0:
                final = checkpoint(final)
        finally:
            algo.stop()
    finally:
        if started:
            ray.shutdown()
    sample_s = sum(r["sample_s"] or 0.0 for r in rows)
    result_d: dict[str, Any] = {
        "backend": "rllib",
        "checkpoint": str(final),
        "policy": f"rllib:{final}",
        "run_dir": str(run_dir),
        "iterations": len(rows),
        "timesteps": steps,
        **({"resumed_at": int(man["agent_steps"])} if man is not None else {}),
        "build_s": round(build_s, 2),
        "train_wall_s": round(wall, 2),
        "agent_steps_per_s": round(steps / max(wall, 1e-9), 1),
        "env_runners": int(conf.num_env_runners),
        "envs_per_env_runner": int(conf.num_envs_per_env_runner),
        "sample_s": round(sample_s, 2),
    }
    if history:
        result_d["eval_history"] = history
    if cfg.eval.final_episodes:
        result_d["final_eval"] = final_evaluation(
            cfg, f"rllib:{final}", _eval_overrides(cfg), run_dir, verbose=verbose
        )
    atomic_write_text(
        run_dir / "result.json", json.dumps(result_d, indent=2, default=str)
    )
    return result_d


def _cut_jsonl(path: Path, key: str, limit: int) -> list[dict[str, Any]]:
    """The rows of ``path`` (JSON lines) with ``row[key] <= limit``; the file is
    rewritten to them (rows past a resumed checkpoint are made again)."""
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:  # a line cut by the kill
            continue
        if isinstance(row, dict) and int(row.get(key, limit + 1)) <= limit:
            rows.append(row)
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in rows))
    return rows


def _eval_overrides(cfg: TrainConfig) -> dict[str, Any]:
    def t(v: Any) -> Any:
        return tuple(t(x) for x in v) if isinstance(v, list) else v

    return {
        **cfg.env.scenario_overrides(),
        **{k: t(v) for k, v in cfg.eval.overrides.items()},
    }


def _evaluate(
    cfg: TrainConfig, ckpt: Path, steps: int, run_dir: Path, verbose: int
) -> dict[str, Any]:
    """A harness evaluation of checkpoint ``ckpt``; appended to eval/history.jsonl."""
    from uav_subsume_env.evaluation import evaluate

    ev = cfg.eval
    res = evaluate(
        cfg.env.scenario,
        policy=f"rllib:{ckpt}",
        episodes=ev.episodes,
        seed=ev.seed,
        workers=ev.workers,
        overrides=_eval_overrides(cfg),
        progress=False,
    )
    row = {
        "timesteps": steps,
        "checkpoint": str(ckpt),
        "success": res.summary["success"]["rate"],
        "uav_arrival": res.summary["uav_arrival"]["rate"],
        "uav_collision": res.summary["uav_collision"]["rate"],
    }
    (run_dir / "eval").mkdir(parents=True, exist_ok=True)
    with open(run_dir / "eval" / "history.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    if verbose:
        print(f"eval at {steps} agent steps: {row}", file=sys.stderr, flush=True)
    return row
