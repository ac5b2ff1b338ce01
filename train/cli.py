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

A run killed at any moment continues from its latest checkpoint to the configured
total with ``--resume`` (SB3 and RLlib runs; the run folder's own ``config.json``);
an SB3 run so resumed ends with the parameters of an uninterrupted one, bit for bit
(:mod:`train.checkpoint`)::

    python -m train --resume runs/trap_escape_ppo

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

import numpy as np

from uav_subsume_env._atomic import atomic_write_text
from uav_subsume_env.overrides import add_import_option, import_modules

from .config import TrainConfig, apply_overrides, config_from_dict, load_config
from .final_eval import final_evaluation

__all__ = ["add_arguments", "run", "resume", "main", "train", "resolve_device"]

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
    add_import_option(
        p, "one that registers guidance layers (register_layer) named in env.layers"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", type=int, default=1)
    p.add_argument(
        "--resume",
        default=None,
        metavar="RUN_DIR",
        help="continue the run in RUN_DIR from its latest checkpoint to its "
        "configured total (its own config.json and backend; sb3 and rllib)",
    )
    p.add_argument(
        "--backend",
        choices=("sb3", "rllib", "benchmarl"),
        default=None,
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
    resume: bool = False,
) -> dict[str, Any]:
    """Train ``cfg`` into ``run_dir``; returns a result dict (paths, timings, eval).

    The env is a :class:`~uav_subsume_env.envs.vector.UavSubsumeVecEnv` of
    ``cfg.env.n_envs`` envs. The run learns in segments of ``cfg.checkpoint_every``
    timesteps with a complete checkpoint before the first and after each
    (:mod:`train.checkpoint`); harness evaluations run as a callback; the final model
    is ``run_dir/model.zip`` (+ ``model.json``).

    Args:
        resume: continue the run of ``run_dir`` from its latest checkpoint (``cfg``
            must be its ``config.json``; see :func:`resume`).
    """
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import configure_logger

    from uav_subsume_env.envs.vector import UavSubsumeVecEnv

    from .callbacks import (
        EpisodeOutcomeCallback,
        HarnessEvalCallback,
        RunProgressBar,
        save_model,
    )
    from .checkpoint import (
        load_sb3_checkpoint,
        save_sb3_checkpoint,
        segment_seeds,
        set_rng_state,
        start_run_dir,
    )

    _check_sb3(cfg)
    run_dir = Path(run_dir)
    if resume:
        run_dir.mkdir(parents=True, exist_ok=True)
    else:
        start_run_dir(run_dir, cfg.to_dict(), "sb3")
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
    state: dict[str, Any] | None = None
    if resume:
        model, state = load_sb3_checkpoint(run_dir, cfg.algo, venv, device)
    else:
        model = make_model(cfg, venv, run_dir, device)
    # one TensorBoard run folder (tb/<algo>_<i>) for the whole run, resumed or not
    tb = configure_logger(0, str(run_dir / "tb"), cfg.algo, not resume)
    model.set_logger(tb)
    outcomes = EpisodeOutcomeCallback()
    cbs: list[Any] = [outcomes]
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
    bar = RunProgressBar(cfg.total_timesteps) if progress else None
    if bar is not None:
        cbs.append(bar)
    segment, wall_before = 0, 0.0
    if state is not None:
        segment, wall_before = int(state["segment"]), float(state["train_wall_s"])
        outcomes.set_state(state["outcomes"])
        if evcb is not None:
            evcb.set_state(state["eval"])
        venv.episodes_done = int(state["episodes"])
        # last: loading the model and building the callbacks drew from them
        set_rng_state(state["rng"])
        model.action_space.np_random.bit_generator.state = state["action_space_rng"]
    if verbose:
        what = f"resuming at {model.num_timesteps} of" if resume else "for"
        print(
            f"training {cfg.algo.upper()} on {cfg.env.scenario} x {cfg.env.n_envs} "
            f"envs ({venv.num_envs} UAV slots, layers {venv.layers}) {what} "
            f"{cfg.total_timesteps} steps on {device}; run folder {run_dir}",
            file=sys.stderr,
            flush=True,
        )
    t0 = time.perf_counter()

    def checkpoint() -> None:
        save_sb3_checkpoint(
            model,
            run_dir,
            cfg.algo,
            meta,
            {
                "segment": segment,
                "train_wall_s": wall_before + time.perf_counter() - t0,
                "outcomes": outcomes.get_state(),
                "eval": None if evcb is None else evcb.get_state(),
                "episodes": int(venv.episodes_done),
            },
        )

    if not resume:
        checkpoint()
    every = cfg.checkpoint_every
    try:
        while model.num_timesteps < cfg.total_timesteps:
            n = model.num_timesteps
            end = (n // every + 1) * every if every else cfg.total_timesteps
            end = min(end, cfg.total_timesteps)
            # the env state is not in a checkpoint: every segment starts from a reset
            # seeded by (seed, segment), resumed or not
            venv.seed_each(segment_seeds(cfg.seed, segment, cfg.env.n_envs))
            model._last_obs = venv.reset()
            model._last_episode_starts = np.ones((venv.num_envs,), dtype=bool)
            model.learn(
                end - n,
                callback=CallbackList(cbs),
                reset_num_timesteps=False,
                tb_log_name=cfg.algo,
            )
            segment += 1
            checkpoint()
    finally:
        if bar is not None:
            bar.close()
    wall = wall_before + time.perf_counter() - t0
    path = save_model(model, run_dir / "model.zip", meta)
    result: dict[str, Any] = {
        "model": str(path),
        "run_dir": str(run_dir),
        "timesteps": int(model.num_timesteps),
        "train_wall_s": round(wall, 2),
        "steps_per_s": round(model.num_timesteps / max(wall, 1e-9), 1),
        "device": device,
        "episodes": int(venv.episodes_done),
        "segments": segment,
    }
    if state is not None:
        result["resumed_at"] = int(state["timesteps"])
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


#: Options that change what a run trains: --resume takes them from its config.json.
_NOT_WITH_RESUME = (
    "config",
    "algo",
    "total_timesteps",
    "n_envs",
    "seed",
    "device",
    "run_dir",
    "eval_every",
    "eval_episodes",
    "final_eval_episodes",
    "checkpoint_every",
    "algorithm",
    "frames",
)
_RLLIB_ONLY = ("num_env_runners", "ray_address", "ray_num_cpus", "max_iterations")


def _error(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def _check_sb3(cfg: TrainConfig) -> None:
    """Config errors of the SB3 backend found before anything is built."""
    if cfg.algo_kwargs.get("optimize_memory_usage"):
        raise ValueError(
            "algo_kwargs.optimize_memory_usage: the replay buffer's next observation "
            "would cross the env reset of every checkpoint segment (set it false)"
        )


def _rllib_flags(args: argparse.Namespace) -> str:
    given = [o for o in _RLLIB_ONLY if getattr(args, o, None) is not None]
    return ", ".join("--" + o.replace("_", "-") for o in given)


def _run_backend(
    args: argparse.Namespace,
    backend: str,
    cfg: TrainConfig,
    run_dir: Path,
    resuming: bool,
) -> int:
    """Train with ``backend``; a config or resume error is one line (exit code 2)."""
    from .checkpoint import NotResumable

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
                resume=resuming,
            )
        except ValueError as e:  # NotResumable included
            return _error(str(e))
    else:
        try:
            _check_sb3(cfg)
        except ValueError as e:
            return _error(str(e))
        try:
            result = train(
                cfg,
                run_dir,
                progress=not args.no_progress,
                verbose=args.verbose,
                resume=resuming,
            )
        except NotResumable as e:
            return _error(str(e))
    print(json.dumps(result, indent=2, default=str))
    return 0


def resume(args: argparse.Namespace) -> int:
    """``--resume RUN_DIR``: continue the run of that folder from its latest
    checkpoint to its configured total (its own ``config.json``, its backend).

    A folder without a run config or checkpoint, or with other options that change
    the training, is a one-line error (exit code 2); a finished run (its
    ``result.json`` written) says so and returns 0.
    """
    from .checkpoint import (
        RLLIB_FORMAT,
        SB3_FORMAT,
        NotResumable,
        read_manifest,
        read_run,
        remove_leftovers,
    )

    run_dir = Path(args.resume)
    given = [o for o in _NOT_WITH_RESUME if getattr(args, o, None) is not None]
    flags = ["--" + o.replace("_", "-") for o in given]
    flags += ["--set"] if getattr(args, "set", None) else []
    if flags:
        return _error(
            f"{', '.join(flags)}: --resume continues {run_dir} with its own "
            "config.json (drop them)"
        )
    try:
        d, backend = read_run(run_dir)
    except NotResumable as e:
        return _error(str(e))
    if args.backend is not None and args.backend != backend:
        return _error(f"{run_dir} is a {backend} run, not {args.backend}")
    if backend != "rllib" and _rllib_flags(args):
        return _error(f"{_rllib_flags(args)} need --backend rllib")
    try:
        cfg = config_from_dict(d)
    except (ValueError, TypeError) as e:
        return _error(f"{run_dir / 'config.json'}: {e}")
    done = run_dir / "result.json"
    if done.is_file():
        try:
            steps = json.loads(done.read_text()).get("timesteps")
        except ValueError:
            steps = "?"
        print(
            f"{run_dir}: the run is complete ({steps} of {cfg.total_timesteps} "
            "timesteps, result.json written); nothing to resume",
            file=sys.stderr,
        )
        return 0
    try:
        read_manifest(run_dir, RLLIB_FORMAT if backend == "rllib" else SB3_FORMAT)
    except NotResumable as e:
        return _error(str(e))
    remove_leftovers(run_dir)
    return _run_backend(args, backend, cfg, run_dir, resuming=True)


def run(args: argparse.Namespace) -> int:
    """Run the training described by parsed ``args`` (see :func:`add_arguments`)."""
    try:
        import_modules(getattr(args, "imports", None) or ())
    except ValueError as e:
        return _error(str(e))
    if getattr(args, "resume", None):
        return resume(args)
    backend = getattr(args, "backend", None) or "sb3"
    if backend == "benchmarl":
        from .benchmarl import run_benchmarl

        return run_benchmarl(args)
    given = [o for o in ("algorithm", "frames") if getattr(args, o, None) is not None]
    if given:
        flags = ", ".join("--" + o for o in given)
        return _error(f"{flags} need --backend benchmarl")
    try:
        cfg = _config_from_args(args)
    except ValueError as e:
        return _error(str(e))
    if backend != "rllib" and _rllib_flags(args):
        return _error(f"{_rllib_flags(args)} need --backend rllib")
    if args.run_dir:
        run_dir = Path(args.run_dir)
    else:
        run_dir = Path(args.out) / f"{cfg.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    return _run_backend(args, backend, cfg, run_dir, resuming=False)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m train``."""
    p = argparse.ArgumentParser(
        prog="python -m train",
        description="Train a residual guidance layer with stable-baselines3 "
        "(default) or RLlib on Ray (--backend rllib).",
    )
    return run(add_arguments(p).parse_args(argv))
