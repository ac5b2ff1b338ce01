"""Training configs: TOML or JSON files in ``train/configs/`` as frozen dataclasses.

A config file (all sections optional but ``[env]``)::

    name = "trap_escape_ppo"
    algo = "ppo"                  # ppo | sac | td3 | a2c
    seed = 0
    total_timesteps = 500_000     # SB3 timesteps = agent steps summed over slots
    device = "auto"               # auto (CUDA when present) | cpu | cuda
    policy = "MlpPolicy"
    torch_threads = 1             # 0: leave torch's default

    [env]
    scenario = "trap"
    n_envs = 16                   # M envs; SB3 sees M * n_uavs slots
    layers = ["waypoint", "residual", "collision", "uav", "ground", "wind"]
    respawn = false
    [env.overrides]               # any Scenario field
    start_jitter = [40.0, 10.0, 0.1]
    [env.rewards]                 # RewardConfig fields
    alive = -0.01

    [algo_kwargs]                 # passed to the SB3 algorithm
    n_steps = 256
    policy_kwargs = { net_arch = [128, 128], activation_fn = "tanh" }

    [checkpoint]
    every = 100_000               # timesteps; 0: off

    [eval]                        # evaluation harness, on the PettingZoo env
    every = 100_000               # timesteps; 0: off
    episodes = 4
    seed = 100_000
    workers = 1
    final_episodes = 8            # after training; 0: off

Unknown keys raise ``ValueError`` naming them (as ``Scenario.replace`` does).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ALGOS",
    "EnvSection",
    "EvalSection",
    "TrainConfig",
    "load_config",
    "config_from_dict",
    "apply_overrides",
]

ALGOS = ("ppo", "sac", "td3", "a2c")


def _unknown(cls: type, d: Mapping[str, Any], where: str) -> None:
    allowed = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(d) - allowed)
    if bad:
        raise ValueError(f"{where}: unknown key(s) {bad}; allowed: {sorted(allowed)}")


@dataclass(frozen=True)
class EnvSection:
    """The training env: scenario, M, residual slot placement, options.

    Attributes:
        scenario: registered scenario name.
        n_envs: M envs in the batched vector env.
        layers: guidance layer order with the residual slot(s); None: the
            scenario's default (residual below the safety layers).
        respawn: restart a finished UAV alone at a fresh start while the others fly on.
        overrides: more ``Scenario`` field overrides.
        rewards: ``RewardConfig`` fields (weights, margins).
    """

    scenario: str = "paper"
    n_envs: int = 8
    layers: tuple[str, ...] | None = None
    respawn: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    rewards: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if int(self.n_envs) != self.n_envs or self.n_envs < 1:
            raise ValueError(f"env.n_envs must be an integer >= 1, got {self.n_envs}")
        if self.layers is not None:
            object.__setattr__(self, "layers", tuple(self.layers))

    def scenario_overrides(self) -> dict[str, Any]:
        """Keyword overrides for ``parallel_env`` / ``UavSubsumeVecEnv``."""
        ov = {k: _tuples(v) for k, v in self.overrides.items()}
        if self.layers is not None:
            ov["layers"] = tuple(self.layers)
        if self.rewards:
            ov["rewards"] = dict(self.rewards)
        return ov


def _tuples(v: Any) -> Any:
    """Lists from TOML/JSON to tuples (Scenario fields are tuples)."""
    if isinstance(v, list):
        return tuple(_tuples(x) for x in v)
    return v


@dataclass(frozen=True)
class EvalSection:
    """Periodic and final evaluation with the evaluation harness.

    Attributes:
        every: timesteps between evaluations (0: off).
        episodes: episodes per periodic evaluation.
        seed: first evaluation seed (apart from the training seeds).
        workers: harness worker processes.
        final_episodes: episodes of the final evaluation (0: off).
        overrides: scenario overrides for evaluation only (e.g. a time limit).
    """

    every: int = 0
    episodes: int = 4
    seed: int = 100_000
    workers: int = 1
    final_episodes: int = 0
    overrides: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrainConfig:
    """One training run (see the module docstring for the file format)."""

    name: str = "run"
    algo: str = "ppo"
    seed: int = 0
    total_timesteps: int = 100_000
    device: str = "auto"
    policy: str = "MlpPolicy"
    torch_threads: int = 1
    env: EnvSection = field(default_factory=EnvSection)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    checkpoint_every: int = 0
    eval: EvalSection = field(default_factory=EvalSection)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.device not in ("auto", "cpu", "cuda") and not str(
            self.device
        ).startswith("cuda:"):
            raise ValueError(f"device must be auto, cpu or cuda[:i], got {self.device}")
        for k in ("total_timesteps", "checkpoint_every", "seed", "torch_threads"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{k} must be an integer >= 0, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (round-trips through :func:`config_from_dict`)."""
        return json.loads(json.dumps(dataclasses.asdict(self), default=list))


def config_from_dict(d: Mapping[str, Any]) -> TrainConfig:
    """Build a :class:`TrainConfig` from a parsed file; unknown keys raise."""
    d = dict(d)
    if "checkpoint" in d:
        ck = dict(d.pop("checkpoint"))
        bad = sorted(set(ck) - {"every"})
        if bad:
            raise ValueError(f"[checkpoint]: unknown key(s) {bad}; allowed: ['every']")
        d["checkpoint_every"] = int(ck.get("every", 0))
    env = dict(d.pop("env", {}))
    _unknown(EnvSection, env, "[env]")
    ev = dict(d.pop("eval", {}))
    _unknown(EvalSection, ev, "[eval]")
    _unknown(TrainConfig, d, "config")
    for k in ("total_timesteps", "checkpoint_every"):
        if k in d and isinstance(d[k], float) and math.isfinite(d[k]):
            d[k] = int(d[k])
    return TrainConfig(**d, env=EnvSection(**env), eval=EvalSection(**ev))


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The dict of a ``.toml`` or ``.json`` config file, ``name`` defaulting to its
    stem; one-line errors for a missing file, a bad suffix or bad syntax."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no config file at {str(p)!r}")
    if p.suffix == ".toml":
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib  # type: ignore[no-redef]
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{p.name}: {e}") from None
    elif p.suffix == ".json":
        try:
            data = json.loads(p.read_text())
        except ValueError as e:
            raise ValueError(f"{p.name}: {e}") from None
    else:
        raise ValueError(f"config must be .toml or .json, got {p.name!r}")
    data.setdefault("name", p.stem)
    return data


def set_nested(d: dict[str, Any], sets: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` strings to the nested dict ``d`` in place (value
    parsed as JSON, else a string); returns ``d``."""
    for s in sets:
        key, sep, raw = s.partition("=")
        if not sep:
            raise ValueError(f"--set expects key=value, got {s!r}")
        try:
            val = json.loads(raw)
        except ValueError:
            val = raw
        node = d
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set {key}: {p!r} is not a section")
        node[parts[-1]] = val
    return d


def load_config(path: str | Path) -> TrainConfig:
    """Read a ``.toml`` or ``.json`` training config."""
    return config_from_dict(read_config_file(path))


def apply_overrides(cfg: TrainConfig, sets: list[str]) -> TrainConfig:
    """Apply ``key.sub=value`` strings (value parsed as JSON, else a string)."""
    d = cfg.to_dict()
    d["checkpoint"] = {"every": d.pop("checkpoint_every")}
    return config_from_dict(set_nested(d, sets))
