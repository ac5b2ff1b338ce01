"""``python -m train``: train a residual layer with SB3 from a config file.

Example::

    python -m train --config train/configs/trap_escape_ppo.toml
    python -m train --config train/configs/trap_escape_ppo.toml \\
        --total-timesteps 20000 --n-envs 8 --set algo_kwargs.learning_rate=1e-4
    tensorboard --logdir runs/

A run folder (``runs/<name>-<time>/`` unless ``--run-dir``) gets ``config.json``,
``tb/`` (TensorBoard), ``checkpoints/``, ``eval/`` (harness evaluations),
``best_model.zip``, and the final ``model.zip`` with its ``model.json`` sidecar, which
the evaluation CLI loads as ``--policy sb3:runs/<run>/model.zip``.

``--backend rllib`` trains the same config with RLlib PPO on Ray instead (one shared
policy, env runners as Ray actors; :mod:`train.rllib`); its final checkpoint loads
as ``--policy rllib:runs/<run>``::

    python -m train --backend rllib --config train/configs/trap_escape_rllib.toml

``--backend benchmarl`` trains MAPPO, IPPO or MASAC with BenchMARL on TorchRL
(:mod:`train.benchmarl`, its own config format); its run loads as
``--policy benchmarl:runs/<run>``::

    python -m train --backend benchmarl --algorithm mappo --frames 51200

For the project CLI: ``train.cli.add_arguments(parser)`` adds these options to any
``argparse`` parser and ``train.cli.run(args)`` runs them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from uav_subsume_env._atomic import atomic_write_text

from .config import TrainConfig, apply_overrides, load_config
from .final_eval import final_evaluation

__all__ = ["add_arguments", "run", "main", "train", "resolve_device"]

_DEFAULT_CONFIG = Path(__file__).parent / "configs" / "trap_escape_ppo.toml"


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the training options to ``p`` (also used by a ``train`` subcommand)."""
    p.add_argument(
        "--config",
        default=None,
        help="TOML or JSON config (default train/configs/trap_escape_ppo.toml; "
        "with --backend benchmarl train/configs/paper_team_benchmarl.toml)",
    )
    p.add_argument("--algo", default=None, help="override the algorithm (ppo, sac)")
    p.add_argument("--total-timesteps", type=int, default=None)
    p.add_argument("--n-envs", type=int, default=None, help="M envs (x n_uavs slots)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--device", default=None, help="auto (default), cpu or cuda")
    p.add_argument("--out", default="runs", help="parent folder of run folders")
    p.add_argument("--run-dir", default=None, help="exact run folder")
    p.add_argument("--eval-every", type=int, default=None, help="timesteps; 0: off")
    p.add_argument("--eval-episodes", type=int, default=None)
    p.add_argument("--final-eval-episodes", type=int, default=None)
    p.add_argument("--checkpoint-every", type=int, default=None, help="timesteps")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config key, e.g. env.overrides.time_limit=60",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", type=int, default=1)
    p.add_argument(
        "--backend",
        choices=("sb3", "rllib", "benchmarl"),
        default="sb3",
        help="sb3 (default): stable-baselines3 in this process; rllib: RLlib PPO on "
        "Ray, one shared policy, env runners as Ray actors (needs the ray extra; "
        "see train/rllib.py); benchmarl: MAPPO, IPPO or MASAC with BenchMARL "
        "(needs the marl extra; see train/benchmarl.py)",
    )
    p.add_argument(
        "--algorithm",
        default=None,
        metavar="NAME",
        help="benchmarl: mappo, ippo or masac (default: the config's)",
    )
    p.add_argument(
        "--frames",
        type=int,
        default=None,
        metavar="N",
        help="benchmarl: env steps to collect (each flies every UAV)",
    )
    p.add_argument(
        "--num-env-runners",
        type=int,
        default=None,
        metavar="N",
        help="rllib: env-runner actors (default: the config's, else 2)",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="rllib: an existing Ray cluster (auto, HOST:6379); default: a local Ray",
    )
    p.add_argument(
        "--ray-num-cpus",
        type=int,
        default=None,
        metavar="N",
        help="rllib: CPUs of the local Ray started (default: all)",
    )
    p.add_argument(
        "--max-iterations",
        type=int,
        default=None,
        metavar="N",
        help="rllib: stop after N training iterations (default: total_timesteps)",
    )
    return p


def _config_from_args(args: argparse.Namespace) -> TrainConfig:
    cfg = load_config(args.config or _DEFAULT_CONFIG)
    sets = list(args.set)
    for opt, key in (
        ("algo", "algo"),
        ("total_timesteps", "total_timesteps"),
        ("n_envs", "env.n_envs"),
        ("seed", "seed"),
        ("device", "device"),
        ("eval_every", "eval.every"),
        ("eval_episodes", "eval.episodes"),
        ("final_eval_episodes", "eval.final_episodes"),
        ("checkpoint_every", "checkpoint.every"),
    ):
        v = getattr(args, opt, None)
        if v is not None:
            sets.append(f"{key}={json.dumps(v)}")
    return apply_overrides(cfg, sets) if sets else cfg


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _policy_kwargs(kw: dict[str, Any]) -> dict[str, Any]:
    import torch.nn as nn

    kw = dict(kw)
    act = kw.get("activation_fn")
    if isinstance(act, str):
        names = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "gelu": nn.GELU}
        if act.lower() not in names:
            raise ValueError(f"activation_fn must be one of {sorted(names)}: {act!r}")
        kw["activation_fn"] = names[act.lower()]
    return kw


def make_model(cfg: TrainConfig, venv: Any, run_dir: Path | None, device: str):
    """The SB3 algorithm of ``cfg`` on ``venv``."""
    import stable_baselines3 as sb3

    cls = getattr(sb3, cfg.algo.upper())
    kw = dict(cfg.algo_kwargs)
    if "policy_kwargs" in kw:
        kw["policy_kwargs"] = _policy_kwargs(kw["policy_kwargs"])
    return cls(
        cfg.policy,
        venv,
        seed=cfg.seed,
        device=device,
        tensorboard_log=None if run_dir is None else str(run_dir / "tb"),
        verbose=0,
        **kw,
    )


def train(
    cfg: TrainConfig,
    run_dir: str | Path,
    progress: bool = True,
    verbose: int = 1,
) -> dict[str, Any]:
    """Train ``cfg`` into ``run_dir``; returns a result dict (paths, timings, eval).

    The env is a :class:`~uav_subsume_env.envs.vector.UavSubsumeVecEnv` of
    ``cfg.env.n_envs`` envs; checkpoints and harness evaluations run as callbacks;
    the final model is ``run_dir/model.zip`` (+ ``model.json``).
    """
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    from uav_subsume_env.envs.vector import UavSubsumeVecEnv

    from .callbacks import EpisodeOutcomeCallback, HarnessEvalCallback, save_model

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict(), indent=2))
    if cfg.torch_threads:
        import torch

        torch.set_num_threads(cfg.torch_threads)
    device = resolve_device(cfg.device)
    ov = cfg.env.scenario_overrides()
    venv = UavSubsumeVecEnv(
        cfg.env.scenario,
        cfg.env.n_envs,
        seed=cfg.seed,
        respawn=cfg.env.respawn,
        **ov,
    )
    meta = {
        "algo": cfg.algo,
        "scenario": cfg.env.scenario,
        "overrides": ov,
        "layers": list(venv.layers),
        "config": cfg.name,
    }
    model = make_model(cfg, venv, run_dir, device)
    cbs: list[Any] = [EpisodeOutcomeCallback()]
    if cfg.checkpoint_every:
        cbs.append(
            CheckpointCallback(
                max(1, cfg.checkpoint_every // venv.num_envs),
                str(run_dir / "checkpoints"),
                name_prefix=cfg.algo,
            )
        )
    ev = cfg.eval
    eval_ov = {**ov, **{k: _t(v) for k, v in ev.overrides.items()}}
    evcb = None
    if ev.every:
        evcb = HarnessEvalCallback(
            run_dir,
            cfg.env.scenario,
            eval_ov,
            ev.every,
            ev.episodes,
            ev.seed,
            ev.workers,
            meta,
            verbose=verbose,
        )
        cbs.append(evcb)
    if verbose:
        print(
            f"training {cfg.algo.upper()} on {cfg.env.scenario} x {cfg.env.n_envs} "
            f"envs ({venv.num_envs} UAV slots, layers {venv.layers}) for "
            f"{cfg.total_timesteps} steps on {device}; run folder {run_dir}",
            file=sys.stderr,
            flush=True,
        )
    t0 = time.perf_counter()
    model.learn(
        cfg.total_timesteps,
        callback=CallbackList(cbs),
        progress_bar=progress,
        tb_log_name=cfg.algo,
    )
    wall = time.perf_counter() - t0
    path = save_model(model, run_dir / "model.zip", meta)
    result: dict[str, Any] = {
        "model": str(path),
        "run_dir": str(run_dir),
        "timesteps": int(model.num_timesteps),
        "train_wall_s": round(wall, 2),
        "steps_per_s": round(model.num_timesteps / max(wall, 1e-9), 1),
        "device": device,
        "episodes": int(venv.episodes_done),
    }
    if evcb is not None:
        result["eval_history"] = evcb.history
    if ev.final_episodes:
        result["final_eval"] = final_evaluation(
            cfg, f"sb3:{path}", eval_ov, run_dir, progress, verbose
        )
    atomic_write_text(
        run_dir / "result.json", json.dumps(result, indent=2, default=str)
    )
    venv.close()
    return result


def _t(v: Any) -> Any:
    return tuple(_t(x) for x in v) if isinstance(v, list) else v


def run(args: argparse.Namespace) -> int:
    """Run the training described by parsed ``args`` (see :func:`add_arguments`)."""
    if getattr(args, "backend", "sb3") == "benchmarl":
        from .benchmarl import run_benchmarl

        return run_benchmarl(args)
    given = [o for o in ("algorithm", "frames") if getattr(args, o, None) is not None]
    if given:
        flags = ", ".join("--" + o for o in given)
        print(f"error: {flags} need --backend benchmarl", file=sys.stderr)
        return 2
    try:
        cfg = _config_from_args(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    backend = getattr(args, "backend", "sb3")
    rllib_only = ("num_env_runners", "ray_address", "ray_num_cpus", "max_iterations")
    if backend != "rllib":
        given = [o for o in rllib_only if getattr(args, o, None) is not None]
        if given:
            flags = ", ".join("--" + o.replace("_", "-") for o in given)
            print(f"error: {flags} need --backend rllib", file=sys.stderr)
            return 2
    if args.run_dir:
        run_dir = Path(args.run_dir)
    else:
        run_dir = Path(args.out) / f"{cfg.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    if backend == "rllib":
        from .rllib import train_rllib

        try:
            result = train_rllib(
                cfg,
                run_dir,
                num_env_runners=args.num_env_runners,
                ray_address=args.ray_address,
                num_cpus=args.ray_num_cpus,
                max_iterations=args.max_iterations,
                verbose=args.verbose,
            )
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(json.dumps(result, indent=2, default=str))
        return 0
    result = train(cfg, run_dir, progress=not args.no_progress, verbose=args.verbose)
    print(json.dumps(result, indent=2, default=str))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m train``."""
    p = argparse.ArgumentParser(
        prog="python -m train",
        description="Train a residual guidance layer with stable-baselines3 "
        "(default) or RLlib on Ray (--backend rllib).",
    )
    return run(add_arguments(p).parse_args(argv))
