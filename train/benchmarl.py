"""``python -m train --backend benchmarl``: MAPPO, IPPO or MASAC with BenchMARL.

The env is the package's BenchMARL task (:mod:`uav_subsume_env.envs.benchmarl`: the
TorchRL ``PettingZooWrapper`` of :mod:`uav_subsume_env.envs.torchrl`, one agent
group ``"uav"``, the global state for centralised critics). One command trains::

    python -m train --backend benchmarl --algorithm mappo
    python -m train --backend benchmarl --algorithm masac \\
        --config train/configs/paper_team_benchmarl.toml --frames 200000 --out runs

The config file (TOML or JSON; default ``train/configs/paper_team_benchmarl.toml``)::

    name = "paper_team_benchmarl"
    algorithm = "mappo"        # mappo | ippo | masac (--algorithm)
    seed = 0
    frames = 150_000           # env steps collected, each flies every UAV (--frames)
    device = "auto"            # learner: auto (CUDA when present) | cpu | cuda
    torch_threads = 1          # 0: leave torch's default

    [env]                      # as train/config.py's: scenario, n_envs, layers,
    scenario = "paper"         # [env.overrides], [env.rewards] (respawn: no)
    n_envs = 4                 # envs per collection batch (BenchMARL's
                               # on/off_policy_n_envs_per_worker)
    [experiment]               # any BenchMARL ExperimentConfig field, over its
    lr = 3e-4                  # base_experiment.yaml
    [mappo]                    # MappoConfig fields over BenchMARL's mappo.yaml
    lmbda = 0.95               # ([ippo], [masac] likewise)
    [model]                    # the MLP of actor and critic ([critic_model]: the
    num_cells = [128, 128]     # critic's, when it differs)
    activation = "tanh"        # tanh | relu | elu | gelu
    [checkpoint]
    every = 0                  # frames (a multiple of the collected batch); 0: end
    [eval]                     # the harness after training, as for SB3/RLlib
    final_episodes = 4
    seed = 100_000
    workers = 1

BenchMARL's own evaluation loop is off unless ``[experiment] evaluation = true``; it
logs CSV only (``loggers = ["csv"]``) and keeps replay buffers out of checkpoints
(``exclude_buffer_from_checkpoint``: MASAC's would be gigabytes).

The run folder (``runs/<name>-<time>/`` or ``--run-dir``) gets ``config.json``,
``progress.jsonl`` (one line per iteration), the BenchMARL experiment folder
(``<algorithm>_<task>_mlp__<id>/`` with ``config.pkl``, ``checkpoints/`` and its
CSV ``scalars/``), the ``model.json`` manifest (algorithm, scenario, overrides,
layers, the final checkpoint), ``eval/final`` and ``result.json``. Evaluate with
``uav-subsume evaluate --scenario paper --policy benchmarl:runs/<run>``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uav_subsume_env._atomic import atomic_write_text

from .config import EnvSection, EvalSection, read_config_file, set_nested
from .final_eval import final_evaluation

__all__ = [
    "BENCHMARL_ALGOS",
    "DEFAULT_CONFIG",
    "BenchmarlConfig",
    "benchmarl_config_from_dict",
    "load_benchmarl_config",
    "ProgressCallback",
    "algorithm_config",
    "build_experiment",
    "config_from_args",
    "experiment_config",
    "train_benchmarl",
    "run_benchmarl",
]

#: The algorithms of this backend (BenchMARL's continuous-action MAPPO, IPPO, MASAC).
BENCHMARL_ALGOS = ("mappo", "ippo", "masac")
DEFAULT_CONFIG = Path(__file__).parent / "configs" / "paper_team_benchmarl.toml"

_ACTIVATIONS = ("tanh", "relu", "elu", "gelu")
_MODEL_KEYS = ("num_cells", "activation")
#: ExperimentConfig fields this backend sets itself.
_OWNED = {
    "save_folder": "the run folder is --run-dir / --out",
    "max_n_frames": "use frames = ... (or --frames)",
    "restore_file": "this command starts fresh runs",
}
#: This backend's ExperimentConfig defaults (over BenchMARL's base_experiment.yaml).
_EXPERIMENT_DEFAULTS: dict[str, Any] = {
    "loggers": ["csv"],
    "create_json": False,
    "evaluation": False,
    "render": False,
    "checkpoint_at_end": True,
    "exclude_buffer_from_checkpoint": True,
    "max_n_iters": None,
}


def _unknown(d: Mapping[str, Any], allowed: set[str] | tuple, where: str) -> None:
    bad = sorted(set(d) - set(allowed))
    if bad:
        raise ValueError(f"{where}: unknown key(s) {bad}; allowed: {sorted(allowed)}")


@dataclass(frozen=True)
class BenchmarlConfig:
    """One BenchMARL training run (see the module docstring for the file format)."""

    name: str = "benchmarl"
    algorithm: str = "mappo"
    seed: int = 0
    frames: int = 150_000
    device: str = "auto"
    torch_threads: int = 1
    env: EnvSection = field(default_factory=EnvSection)
    experiment: dict[str, Any] = field(default_factory=dict)
    mappo: dict[str, Any] = field(default_factory=dict)
    ippo: dict[str, Any] = field(default_factory=dict)
    masac: dict[str, Any] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)
    critic_model: dict[str, Any] = field(default_factory=dict)
    checkpoint_every: int = 0
    eval: EvalSection = field(default_factory=EvalSection)

    def __post_init__(self) -> None:
        if self.algorithm not in BENCHMARL_ALGOS:
            raise ValueError(
                f"unknown algorithm {self.algorithm!r} for --backend benchmarl; "
                f"known: {', '.join(BENCHMARL_ALGOS)}"
            )
        for k in ("frames", "seed", "torch_threads", "checkpoint_every"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{k} must be an integer >= 0, got {v!r}")
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        if self.device not in ("auto", "cpu", "cuda") and not str(
            self.device
        ).startswith("cuda:"):
            raise ValueError(f"device must be auto, cpu or cuda[:i], got {self.device}")
        if self.env.respawn:
            raise ValueError(
                "env.respawn is a feature of the SB3 vector env; BenchMARL runs whole "
                "PettingZoo episodes (set respawn = false)"
            )
        if self.eval.every:
            raise ValueError(
                "[eval] every: periodic evaluations of this backend are BenchMARL's "
                "([experiment] evaluation = true, evaluation_interval = frames)"
            )
        for sec in ("model", "critic_model"):
            d = getattr(self, sec)
            _unknown(d, _MODEL_KEYS, f"[{sec}]")
            act = d.get("activation")
            if act is not None and str(act).lower() not in _ACTIVATIONS:
                raise ValueError(
                    f"[{sec}] activation must be one of {list(_ACTIVATIONS)}: {act!r}"
                )
        for k, why in _OWNED.items():
            if k in self.experiment:
                raise ValueError(f"[experiment] {k} is set by this command: {why}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (round-trips through the file format)."""
        d = json.loads(json.dumps(dataclasses.asdict(self), default=list))
        d["checkpoint"] = {"every": d.pop("checkpoint_every")}
        return d


def benchmarl_config_from_dict(d: Mapping[str, Any]) -> BenchmarlConfig:
    """A :class:`BenchmarlConfig` from a parsed file; unknown keys raise."""
    d = dict(d)
    fields = {f.name for f in dataclasses.fields(BenchmarlConfig)}
    _unknown(d, fields - {"checkpoint_every"} | {"checkpoint"}, "config")
    for sec in ("env", "eval", "checkpoint", "experiment", *BENCHMARL_ALGOS):
        if not isinstance(d.get(sec, {}), Mapping):
            raise ValueError(f"[{sec}] must be a table, got {d[sec]!r}")
    if "checkpoint" in d:
        ck = dict(d.pop("checkpoint"))
        _unknown(ck, {"every"}, "[checkpoint]")
        d["checkpoint_every"] = ck.get("every", 0)
    env = dict(d.pop("env", {}))
    _unknown(env, {f.name for f in dataclasses.fields(EnvSection)}, "[env]")
    ev = dict(d.pop("eval", {}))
    _unknown(ev, {f.name for f in dataclasses.fields(EvalSection)}, "[eval]")
    if isinstance(d.get("frames"), float) and math.isfinite(d["frames"]):
        d["frames"] = int(d["frames"])
    return BenchmarlConfig(**d, env=EnvSection(**env), eval=EvalSection(**ev))


def load_benchmarl_config(path: str | Path) -> BenchmarlConfig:
    """Read a ``.toml`` or ``.json`` BenchMARL training config."""
    return benchmarl_config_from_dict(read_config_file(path))


def _apply_sets(cfg: BenchmarlConfig, sets: list[str]) -> BenchmarlConfig:
    """``key.sub=value`` strings (value parsed as JSON, else a string)."""
    return benchmarl_config_from_dict(set_nested(cfg.to_dict(), sets))


def _resolve_device(device: str) -> str:
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _model_config(section: Mapping[str, Any], base: Mapping[str, Any]) -> Any:
    import torch.nn as nn
    from benchmarl.models import MlpConfig

    names = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "gelu": nn.GELU}
    mc = MlpConfig.get_from_yaml()
    d = {**dict(base), **dict(section)}
    if "num_cells" in d:
        cells = d["num_cells"]
        cells = list(cells) if isinstance(cells, list | tuple) else [cells]
        if not cells or any(
            isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in cells
        ):
            raise ValueError(f"[model] num_cells must be integers >= 1, got {cells!r}")
        mc.num_cells = [int(c) for c in cells]
    if "activation" in d:
        mc.activation_class = names[str(d["activation"]).lower()]
    return mc


def algorithm_config(cfg: BenchmarlConfig) -> Any:
    """BenchMARL's ``MappoConfig`` / ``IppoConfig`` / ``MasacConfig`` of ``cfg``:
    its YAML defaults with the ``[mappo]`` / ``[ippo]`` / ``[masac]`` fields.

    Raises:
        ValueError: a field the algorithm's config does not have.
    """
    from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig

    cls = {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}[
        cfg.algorithm
    ]
    ac = cls.get_from_yaml()
    kw = getattr(cfg, cfg.algorithm)
    _unknown(
        kw,
        {f.name for f in dataclasses.fields(cls)},
        f"[{cfg.algorithm}] ({cls.__name__})",
    )
    return dataclasses.replace(ac, **kw)


def experiment_config(cfg: BenchmarlConfig, run_dir: Path, device: str) -> Any:
    """BenchMARL's ``ExperimentConfig`` of ``cfg``: its YAML defaults, this backend's
    (CSV logs, no BenchMARL evaluation, a final checkpoint without replay buffers),
    ``env.n_envs`` envs per batch, the learner on ``device``, then ``[experiment]``;
    saving into ``run_dir``, ``frames`` frames, ``[checkpoint] every``.

    Raises:
        ValueError: an unknown field, or one BenchMARL's ``validate`` rejects
            (intervals that are not multiples of the collected batch, ...).
    """
    from benchmarl.experiment import ExperimentConfig

    ec = ExperimentConfig.get_from_yaml()
    allowed = {f.name for f in dataclasses.fields(ExperimentConfig)}
    _unknown(cfg.experiment, allowed - set(_OWNED), "[experiment] (ExperimentConfig)")
    values = {
        **_EXPERIMENT_DEFAULTS,
        "on_policy_n_envs_per_worker": cfg.env.n_envs,
        "off_policy_n_envs_per_worker": cfg.env.n_envs,
        "train_device": device,
        **cfg.experiment,
        "save_folder": str(run_dir),
        "max_n_frames": cfg.frames,
        "restore_file": None,
    }
    if cfg.checkpoint_every:
        values["checkpoint_interval"] = cfg.checkpoint_every
    ec = dataclasses.replace(ec, **values)
    try:
        ec.validate(algorithm_config(cfg).on_policy())
    except ValueError as e:
        raise ValueError(f"[experiment]: {e}") from None
    return ec


try:  # the base class of the progress callback; without [marl] train_benchmarl
    from benchmarl.experiment import Callback as _Callback  # says what to install
except ImportError:
    _Callback = object


class ProgressCallback(_Callback):
    """BenchMARL callback: one ``progress.jsonl`` row per iteration (and a line on
    stderr with ``verbose``); counts the agent steps (live UAVs) collected.

    It also keeps torch's thread count at what it was when the experiment was set
    up: TorchRL's collector closes its ``SerialEnv`` as soon as the last batch is
    in, and ``SerialEnv.close`` raises the count (to 2 from 1 here), so the last
    iteration's small matrix products ran in two OpenMP threads whose spinning
    worker made that iteration's training ~15x slower on this 2-core machine.
    """

    def __init__(self, path: str | Path, group: str, verbose: int = 1) -> None:
        self.experiment = None
        self.path, self.group, self.verbose = Path(path), group, verbose
        self.rows: list[dict[str, Any]] = []
        self._t0 = self._t_iter = time.perf_counter()
        self._collected: dict[str, Any] = {}
        self._threads = 0
        self.agent_steps = 0

    def __getstate__(self) -> dict[str, Any]:  # BenchMARL pickles its callbacks
        return {"path": self.path, "group": self.group, "verbose": self.verbose}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["path"], state["group"], state["verbose"])

    def on_setup(self) -> None:
        """Start ``progress.jsonl`` (kept when BenchMARL resumes a run) and the
        clock."""
        import torch

        exp = self.experiment
        if exp is None or not exp.config.restore_file:
            atomic_write_text(self.path, "")
        self._threads = torch.get_num_threads()
        self._t0 = self._t_iter = time.perf_counter()

    def on_batch_collected(self, batch: Any) -> None:
        """Count the batch's agent steps, frames and ended episodes; put torch's
        thread count back (see the class docstring)."""
        import torch

        if torch.get_num_threads() != self._threads:
            torch.set_num_threads(self._threads)
        steps = int(batch.get((self.group, "mask")).sum().item())
        self.agent_steps += steps
        self._collected = {
            "frames_this_iter": int(batch.numel()),
            "agent_steps_this_iter": steps,
            "episodes": int(batch.get(("next", "done")).sum().item()),
        }

    def on_train_end(self, training_td: Any, group: str) -> None:
        """Write the iteration's row (losses: means over the optimiser steps)."""
        exp = self.experiment
        now = time.perf_counter()
        ret = float(exp.mean_return)
        row: dict[str, Any] = {
            "iteration": int(exp.n_iters_performed) + 1,
            "frames": int(exp.total_frames),
            "agent_steps": self.agent_steps,
            **self._collected,
            "episode_return_mean": ret if math.isfinite(ret) else None,
        }
        for key, value in training_td.items():
            v = float(value.float().mean().item())
            row[str(key)] = v if math.isfinite(v) else None
        row["time_this_iter_s"] = round(now - self._t_iter, 3)
        row["wall_s"] = round(now - self._t0, 2)
        self._t_iter = now
        self.rows.append(row)
        with open(self.path, "a") as f:
            f.write(json.dumps(row) + "\n")
        if self.verbose:
            r = row["episode_return_mean"]
            print(
                f"iter {row['iteration']}: {row['frames']} frames, "
                f"{row['agent_steps']} agent steps, {row['episodes']} episodes "
                f"ended, return {'n/a' if r is None else f'{r:.2f}'}, "
                f"{row['time_this_iter_s']:.1f} s",
                file=sys.stderr,
                flush=True,
            )


def build_experiment(
    cfg: BenchmarlConfig,
    run_dir: str | Path,
    callbacks: list[Any] | None = None,
) -> Any:
    """The BenchMARL ``Experiment`` of ``cfg`` saving into ``run_dir`` (created).

    Raises:
        ValueError: a bad config (unknown BenchMARL field, intervals that are not
            multiples of the collected batch, ...).
    """
    from benchmarl.experiment import Experiment

    from uav_subsume_env.envs.benchmarl import benchmarl_task

    run_dir = Path(run_dir).resolve()
    device = _resolve_device(cfg.device)
    task = benchmarl_task(
        cfg.env.scenario,
        _plain(cfg.env.scenario_overrides()),
        name=cfg.name,
    )
    ec = experiment_config(cfg, run_dir, device)
    run_dir.mkdir(parents=True, exist_ok=True)
    return Experiment(
        task=task,
        algorithm_config=algorithm_config(cfg),
        model_config=_model_config(cfg.model, {}),
        critic_model_config=_model_config(cfg.critic_model, cfg.model),
        seed=cfg.seed,
        config=ec,
        callbacks=list(callbacks or []),
    )


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def _no_progress_bar() -> Any:
    """Context: BenchMARL's tqdm bar disabled (it has no option for it)."""
    import contextlib

    import benchmarl.experiment.experiment as mod

    @contextlib.contextmanager
    def ctx():
        old = mod.tqdm
        mod.tqdm = functools.partial(old, disable=True)
        try:
            yield
        finally:
            mod.tqdm = old

    return ctx()


def train_benchmarl(
    cfg: BenchmarlConfig,
    run_dir: str | Path,
    progress: bool = True,
    verbose: int = 1,
) -> dict[str, Any]:
    """Train ``cfg`` with BenchMARL into ``run_dir``; returns a result dict.

    Args:
        cfg: the training config.
        run_dir: the run folder (created).
        progress: show BenchMARL's progress bar.
        verbose: 0 silent, 1 one line per iteration on stderr.

    Returns:
        Paths (``checkpoint``, ``run_dir``, ``experiment_dir``), ``policy`` (the
        ``benchmarl:`` spec), frames, agent steps, iterations, timings and the final
        evaluation.
    """
    import contextlib

    from uav_subsume_env.envs.rllib import make_parallel_env
    from uav_subsume_env.envs.torchrl import GROUP, import_torchrl
    from uav_subsume_env.evaluation.benchmarl_policy import (
        MANIFEST,
        MANIFEST_FORMAT,
    )

    import_torchrl()
    try:
        import benchmarl  # noqa: F401
    except ImportError as e:
        raise ValueError(
            "--backend benchmarl needs BenchMARL (the [marl] extra: pip install "
            f"torch==<your torch> -e '.[marl]'); {e}"
        ) from None
    run_dir = Path(run_dir).resolve()
    # the BenchMARL configs first, so that a bad one writes nothing
    experiment_config(cfg, run_dir, _resolve_device(cfg.device))
    _model_config(cfg.model, {})
    _model_config(cfg.critic_model, cfg.model)
    ov = cfg.env.scenario_overrides()
    probe = make_parallel_env({"scenario": cfg.env.scenario, "overrides": _plain(ov)})
    layers, agents = tuple(probe.layers), list(probe.possible_agents)
    probe.close()
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        run_dir / "config.json",
        json.dumps(dict(cfg.to_dict(), backend="benchmarl"), indent=2),
    )
    if cfg.torch_threads:
        import torch

        torch.set_num_threads(cfg.torch_threads)
    cb = ProgressCallback(run_dir / "progress.jsonl", GROUP, verbose)
    t_build = time.perf_counter()
    exp = build_experiment(cfg, run_dir, callbacks=[cb])
    build_s = time.perf_counter() - t_build
    if verbose:
        ec = exp.config
        print(
            f"training BenchMARL {cfg.algorithm.upper()} on {cfg.env.scenario} "
            f"({len(agents)} UAVs in group {GROUP!r}, layers {layers}) for "
            f"{cfg.frames} frames, {ec.collected_frames_per_batch(exp.on_policy)} "
            f"per iteration from {ec.n_envs_per_worker(exp.on_policy)} envs, "
            f"learner on {ec.train_device}; run folder {run_dir}",
            file=sys.stderr,
            flush=True,
        )
    t0 = time.perf_counter()
    with contextlib.nullcontext() if progress else _no_progress_bar():
        exp.run()
    wall = time.perf_counter() - t0
    if cb._threads:  # closing the envs raised it (see ProgressCallback)
        import torch

        torch.set_num_threads(cb._threads)
    ckpt = exp.folder_name / "checkpoints" / f"checkpoint_{exp.total_frames}.pt"
    if not ckpt.is_file():
        raise RuntimeError(f"BenchMARL wrote no final checkpoint at {ckpt}")
    manifest = {
        "format": MANIFEST_FORMAT,
        "backend": "benchmarl",
        "algo": cfg.algorithm,
        "scenario": cfg.env.scenario,
        "overrides": _plain(ov),
        "layers": list(layers),
        "group": GROUP,
        "agents": agents,
        "share_policy_params": bool(exp.config.share_policy_params),
        "experiment_dir": str(exp.folder_name.relative_to(run_dir)),
        "checkpoint": str(ckpt.relative_to(run_dir)),
        "frames": int(exp.total_frames),
        "agent_steps": int(cb.agent_steps),
        "config": cfg.name,
    }
    atomic_write_text(run_dir / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    result: dict[str, Any] = {
        "backend": "benchmarl",
        "algorithm": cfg.algorithm,
        "checkpoint": str(ckpt),
        "policy": f"benchmarl:{run_dir}",
        "run_dir": str(run_dir),
        "experiment_dir": str(exp.folder_name),
        "iterations": int(exp.n_iters_performed),
        "frames": int(exp.total_frames),
        "timesteps": int(cb.agent_steps),
        "build_s": round(build_s, 2),
        "train_wall_s": round(wall, 2),
        "frames_per_s": round(exp.total_frames / max(wall, 1e-9), 1),
        "agent_steps_per_s": round(cb.agent_steps / max(wall, 1e-9), 1),
        "device": exp.config.train_device,
    }
    if cfg.eval.final_episodes:
        eval_ov = {**ov, **{k: _tuple(v) for k, v in cfg.eval.overrides.items()}}
        result["final_eval"] = final_evaluation(
            cfg, f"benchmarl:{run_dir}", eval_ov, run_dir, verbose=verbose
        )
    atomic_write_text(
        run_dir / "result.json", json.dumps(result, indent=2, default=str)
    )
    return result


def _tuple(v: Any) -> Any:
    return tuple(_tuple(x) for x in v) if isinstance(v, list) else v


#: ``python -m train`` options that mean nothing to this backend.
_NOT_HERE = (
    "algo",
    "total_timesteps",
    "eval_every",
    "eval_episodes",
    "checkpoint_every",
    "num_env_runners",
    "ray_address",
    "ray_num_cpus",
    "max_iterations",
)


def config_from_args(args: argparse.Namespace) -> BenchmarlConfig:
    """The config of ``python -m train --backend benchmarl ...`` arguments."""
    given = [o for o in _NOT_HERE if getattr(args, o, None) is not None]
    if given:
        flags = ", ".join("--" + o.replace("_", "-") for o in given)
        raise ValueError(
            f"{flags}: not used by --backend benchmarl (its options: --algorithm, "
            "--frames, --n-envs, --seed, --device, --final-eval-episodes, --set)"
        )
    cfg = load_benchmarl_config(getattr(args, "config", None) or DEFAULT_CONFIG)
    sets = list(getattr(args, "set", []) or [])
    for opt, key in (
        ("algorithm", "algorithm"),
        ("frames", "frames"),
        ("n_envs", "env.n_envs"),
        ("seed", "seed"),
        ("device", "device"),
        ("final_eval_episodes", "eval.final_episodes"),
    ):
        v = getattr(args, opt, None)
        if v is not None:
            sets.append(f"{key}={json.dumps(v)}")
    return _apply_sets(cfg, sets) if sets else cfg


def run_benchmarl(args: argparse.Namespace) -> int:
    """``python -m train --backend benchmarl``: parse, train, print the result."""
    try:
        cfg = config_from_args(args)
    except (ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if getattr(args, "run_dir", None):
        run_dir = Path(args.run_dir)
    else:
        out = getattr(args, "out", None) or "runs"
        run_dir = Path(out) / f"{cfg.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        result = train_benchmarl(
            cfg,
            run_dir,
            progress=not getattr(args, "no_progress", False),
            verbose=getattr(args, "verbose", 1),
        )
    except (ValueError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2, default=str))
    return 0
