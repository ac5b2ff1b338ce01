"""Run a policy on a scenario for many seeds, in parallel worker processes.

Two engines fly an episode, with identical results (tested):

* ``"env"``: the PettingZoo env (``uav_subsume_env.parallel_env``) with any
  :class:`~uav_subsume_env.evaluation.policies.Policy`, one episode at a time;
* ``"batched"``: in the env's ``residual`` action mode, a chunk of episodes runs as
  E envs of one batched :class:`~uav_subsume_env.envs.core.Simulator`. For the
  baseline (a zero residual *is* the paper's controller, flown by the env's own inner
  loop) the simulator runs alone, with the start states from the env's own
  ``reset(seed)``; any other policy flies in the training vector env
  (:class:`~uav_subsume_env.envs.vector.UavSubsumeVecEnv`, slot for slot the
  PettingZoo env), handed each episode's live ``{agent: obs}`` as the env hands them.
  The simulator guarantees that env e behaves the same whatever the batch, so each
  episode is the one the PettingZoo env flies, at a fraction of the cost (numpy call
  overhead is shared by the batch).

``engine="auto"`` picks ``batched`` when it applies. Episode i uses seed
``seed + i``; chunks of episodes go to ``workers`` processes (spawn context) and the
results are put back in episode order, so the output does not depend on the number of
workers or the chunking.

Samples are recorded every ``record_every`` physics substeps (default 10: the agent
rate) into :class:`EpisodeRecord` s. The closest approaches (UAV, wall, ground) and
the collision / arrival events are exact at the physics rate: every substep is seen
and its minima folded into the next kept sample, and event samples are always kept.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import multiprocessing as mp
import os
import pickle
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._atomic import atomic_write_bytes, atomic_write_text
from ..provenance import provenance
from .metrics import SAFETY_LIMITS, EpisodeMetrics, aggregate, episode_metrics
from .record import EpisodeRecord, RecordBuilder

__all__ = [
    "EvalSpec",
    "EvaluationResult",
    "make_env",
    "run_episode",
    "run_episodes",
    "evaluate",
    "default_workers",
]

ProgressFn = Callable[[EpisodeMetrics], None]
TickFn = Callable[[float], None]  # fraction of a chunk's simulated time done
#: ``runner(spec, chunks, keep_records, bar) -> {chunk index: (metrics, records)}``
ChunkRunner = Callable[..., Mapping[int, tuple]]

#: Policy specs that are the zero residual in the env's residual action mode.
_ZERO_RESIDUAL_SPECS = ("baseline", "zero")


@dataclass(frozen=True)
class EvalSpec:
    """What to evaluate (plain data, so that it travels to worker processes).

    Attributes:
        scenario: registered scenario name.
        policy: policy spec for :func:`~uav_subsume_env.evaluation.load_policy`.
        overrides: scenario field overrides (``parallel_env(scenario, **overrides)``).
        record_every: keep one sample every this many physics substeps.
        engine: ``"auto"``, ``"env"`` or ``"batched"``.
        layer_defs: the registered guidance layers the scenario flies
            (:func:`~uav_subsume_env.guidance.layers.layer_definitions`), registered
            in each worker before it builds the env.
    """

    scenario: str = "paper"
    policy: str = "baseline"
    overrides: dict[str, Any] = field(default_factory=dict)
    record_every: int = 10
    engine: str = "auto"
    layer_defs: tuple[dict[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.engine not in ("auto", "env", "batched"):
            raise ValueError(
                f"engine must be 'auto', 'env' or 'batched', got {self.engine!r}"
            )
        if int(self.record_every) != self.record_every or self.record_every < 1:
            raise ValueError(
                f"record_every must be an integer >= 1, got {self.record_every!r}"
            )


def make_env(spec: EvalSpec) -> Any:
    """The PettingZoo ParallelEnv of ``spec`` (scenario and overrides)."""
    from uav_subsume_env.envs.parallel import parallel_env

    return parallel_env(spec.scenario, **dict(spec.overrides))


def _resolve_engine(spec: EvalSpec, env: Any) -> str:
    """``"batched"``: all episodes of a chunk side by side in one simulator (the
    residual action mode, any policy); ``"env"``: one PettingZoo episode at a time."""
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    batched_ok = base.scenario.action_mode == "residual"
    if spec.engine == "batched" and not batched_ok:
        raise ValueError(
            "engine 'batched' needs the residual action mode; got policy "
            f"{spec.policy!r} in mode {base.scenario.action_mode!r} (use engine 'env')"
        )
    if spec.engine == "auto":
        return "batched" if batched_ok else "env"
    return spec.engine


def _zero_residual(spec: EvalSpec) -> bool:
    """The spec is the zero residual (the baseline flown by the env's inner loop)."""
    name, _, arg = spec.policy.partition(":")
    return name in _ZERO_RESIDUAL_SPECS and not arg


def _world_extras(env: Any) -> dict[str, Any]:
    world = env.world
    return {
        "footprints": tuple(world.footprint(i) for i in range(world.n_buildings)),
        "tops": np.asarray(world.tops),
    }


def _activity(sim: Any) -> np.ndarray:
    """(n, L) activity of the last substep (the baseline's shadow in other modes);
    all off right after a reset, before any guidance step."""
    out = sim.guidance_out
    if out is None:
        return np.zeros((sim.n, len(sim.layers)), bool)
    return np.asarray(out.activity, bool)


def _sample(sim: Any, alive_before: np.ndarray) -> dict[str, np.ndarray]:
    """All per-aircraft sample arrays of the simulator's current state, (n, ...).

    The UAV distance is taken among the aircraft alive *before* the substep, so the
    sample at which two UAVs collide (or one arrives) still has its true distance.
    """
    from uav_subsume_env.world import UrbanMap

    E, U = sim.n_envs, sim.n_uavs
    p = np.asarray(sim.x[:, 0:3])
    d_uav = UrbanMap.min_uav_distance(
        p.reshape(E, U, 3), alive_before.reshape(E, U)
    ).reshape(-1)
    return {
        "p_n": p,
        "alive": np.asarray(sim.alive),
        "arrived": np.asarray(sim.arrived),
        "collision_kind": np.asarray(sim.collision_kind),
        "uav_distance": d_uav,
        "wall_clearance": np.asarray(sim.wall_clearance),
        "agl": np.asarray(sim.agl),
        "activity": _activity(sim),
        "delta": np.asarray(sim.delta),
        "Va": np.asarray(sim.air.Va),
    }


class _SubstepTap:
    """Calls ``hook()`` after every substep of ``sim`` while active (context manager),
    through the simulator's documented ``substep_hook``: the env's agent step then
    runs its substeps one compiled call each, and the harness sees every one of them
    through the public env API, without changing the env.
    """

    def __init__(self, sim: Any, hook: Callable[[], None]) -> None:
        self.sim, self.hook = sim, hook

    def __enter__(self) -> _SubstepTap:
        self.sim.substep_hook = self.hook
        return self

    def __exit__(self, *exc: Any) -> None:
        self.sim.substep_hook = None


def _meta(spec: EvalSpec, engine: str, sc: Any) -> dict[str, Any]:
    return {
        "policy": spec.policy,
        "engine": engine,
        "overrides": _plain(spec.overrides),
        "start_jitter": list(sc.start_jitter),
        "turbulence": bool(sc.turbulence),
        "time_limit": float(sc.time_limit),
    }


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, int | float | str | bool) or obj is None:
        return obj
    return repr(obj)


def _reset_policy(policy: Any, seed: int) -> None:
    """Call ``policy.reset(seed=seed)``, or ``policy.reset()``, when it exists."""
    reset = getattr(policy, "reset", None)
    if not callable(reset):
        return
    import inspect

    try:
        params = inspect.signature(reset).parameters
    except (TypeError, ValueError):
        params = {}
    if "seed" in params or any(p.kind == p.VAR_KEYWORD for p in params.values()):
        reset(seed=seed)
    else:
        reset()


def run_episode(
    env: Any,
    policy: Any,
    seed: int,
    spec: EvalSpec | None = None,
) -> EpisodeRecord:
    """Fly one episode in the PettingZoo ``env`` with ``policy``; record it.

    Args:
        env: a ``uav_subsume_env`` ParallelEnv.
        policy: object with ``act(observations) -> actions`` (and optional
            ``reset(seed)``).
        seed: the episode seed (``env.reset(seed=seed)``).
        spec: recording options (``record_every``) and metadata; default
            ``EvalSpec()``.

    Returns:
        The :class:`EpisodeRecord`.
    """
    spec = spec or EvalSpec()
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    obs, _ = env.reset(seed=int(seed))
    _reset_policy(policy, int(seed))
    sim = base.sim
    U = sim.n_uavs
    builder = RecordBuilder(U, tuple(sim.layers), spec.record_every)
    state = {"alive": np.array(sim.alive)}

    def add(force: bool = False) -> None:
        s = _sample(sim, state["alive"])
        changed = bool(np.any(s["alive"] != state["alive"]))
        state["alive"] = np.array(s["alive"])
        builder.add(float(sim.t[0]), **s, force=force or changed)

    add(force=True)
    with _SubstepTap(sim, add):
        while env.agents:
            actions = policy.act(obs)
            obs, _, _, _, _ = env.step(actions)
    return builder.build(
        agents=tuple(base.possible_agents),
        waypoints_n=np.asarray(base.engine.waypoints),
        scenario=base.scenario.name,
        seed=int(seed),
        meta=_meta(spec, "env", base.scenario),
        **_world_extras(base),
    )


class _ChunkRecorder:
    """The records of E episodes flown side by side in one simulator (batched
    engines): every substep's sample goes to the running episodes' builders; an
    episode's record is built once, when it ends."""

    def __init__(
        self,
        spec: EvalSpec,
        engine: Any,
        seeds: Sequence[int],
        progress: ProgressFn | None,
    ) -> None:
        sc, sim = engine.scenario, engine.sim
        self.sim, self.seeds, self.progress = sim, list(seeds), progress
        self.E, self.U = len(self.seeds), sc.n_uavs
        self.builders: list[RecordBuilder | None] = [
            RecordBuilder(self.U, tuple(sim.layers), spec.record_every)
            for _ in self.seeds
        ]
        self.running = np.ones(self.E, bool)
        self.records: list[EpisodeRecord | None] = [None] * self.E
        self.prev_alive = np.array(sim.alive)
        self._build = dict(
            agents=tuple(sc.agents),
            waypoints_n=np.asarray(engine.waypoints),
            scenario=sc.name,
            **_world_extras(engine),
        )
        self._meta = _meta(spec, "batched", sc)

    def add(self, force: bool = False) -> np.ndarray:
        """Sample the simulator now; returns (E, U) alive. A sample is kept when due,
        when ``force``, or when some UAV of its episode died or arrived."""
        E, U = self.E, self.U
        s = _sample(self.sim, self.prev_alive)
        t_env = np.asarray(self.sim.t)
        alive = s["alive"].reshape(E, U)
        changed = np.any(alive != self.prev_alive.reshape(E, U), axis=1)
        for e in np.flatnonzero(self.running):
            sl = slice(e * U, (e + 1) * U)
            self.builders[e].add(  # type: ignore[union-attr]
                float(t_env[e]),
                **{k: v[sl] for k, v in s.items()},
                force=bool(changed[e] or force),
            )
        self.prev_alive = np.array(s["alive"])
        return alive

    def finish(self, done: np.ndarray) -> None:
        """Build the records of the running episodes where ``done`` (E,) is True."""
        for e in np.flatnonzero(done & self.running):
            rec = self.builders[e].build(  # type: ignore[union-attr]
                seed=int(self.seeds[e]), meta=dict(self._meta), **self._build
            )
            self.records[e] = rec
            self.running[e] = False
            self.builders[e] = None
            if self.progress is not None:
                self.progress(episode_metrics(rec))

    def result(self) -> list[EpisodeRecord]:
        return [r for r in self.records if r is not None]


def _run_batched_impl(
    spec: EvalSpec,
    seeds: Sequence[int],
    env: Any,
    progress: ProgressFn | None = None,
    tick: TickFn | None = None,
) -> list[EpisodeRecord]:
    """Fly the zero-residual baseline of ``seeds`` side by side in one episode
    engine (E = len(seeds)), recording every substep through the simulator's
    ``substep_hook``; env e's episode is the one ``parallel_env`` flies with seed
    ``seeds[e]``."""
    from uav_subsume_env.envs.engine import Engine

    base = env.unwrapped if hasattr(env, "unwrapped") else env
    sc = base.scenario
    eng = Engine(sc, len(seeds))
    eng.reset([int(s) for s in seeds])
    sim = eng.sim
    zeros = np.zeros((eng.n, eng.action_dim))
    n_sub = eng.max_cycles * sc.substeps
    rec = _ChunkRecorder(spec, eng, seeds, progress)
    k = 0

    def add() -> None:
        nonlocal k
        final, boundary = k == n_sub - 1, (k + 1) % sc.substeps == 0
        alive = rec.add(force=final)
        # like the env, an episode ends at an agent-step boundary
        rec.finish((~alive.any(axis=1) & boundary) | final)
        k += 1

    rec.add()
    with _SubstepTap(sim, add):
        while k < n_sub and rec.running.any():
            eng.step(zeros, reward=False, observe=False)
            if tick is not None and k % 500 < sc.substeps:
                tick(k / n_sub)
    return rec.result()


def _run_vector_impl(
    spec: EvalSpec,
    seeds: Sequence[int],
    env: Any,
    progress: ProgressFn | None = None,
    tick: TickFn | None = None,
) -> list[EpisodeRecord]:
    """Fly the episodes of ``seeds`` side by side in the training vector env, each
    env's live agents handed to the policy as the PettingZoo env hands them.

    The vector env matches the PettingZoo env slot for slot (observations, resets,
    seeds), and the policy sees the same ``{agent: obs}`` dicts in the same order, so
    the records equal the ``env`` engine's. A policy that keeps per-episode state
    (no ``stateless = True``) gets one instance per episode.
    """
    from uav_subsume_env.envs.vector import UavSubsumeVecEnv

    from .policies import load_policy

    base = env.unwrapped if hasattr(env, "unwrapped") else env
    sc = base.scenario
    E, U = len(seeds), sc.n_uavs
    venv = UavSubsumeVecEnv(spec.scenario, n_envs=E, **dict(spec.overrides))
    venv.seed_each([int(s) for s in seeds])
    obs = venv.reset()
    first = load_policy(spec.policy, env)
    if getattr(first, "stateless", False):
        policies = [first] * E
    else:
        policies = [first] + [load_policy(spec.policy, env) for _ in range(E - 1)]
    for pol, s in zip(policies, seeds):
        _reset_policy(pol, int(s))
    sim = venv.sim
    agents = tuple(sc.agents)
    rec = _ChunkRecorder(spec, venv.engine, seeds, progress)
    rec.add(force=True)
    space = venv.action_space
    A = np.zeros((E * U, int(np.prod(space.shape))), space.dtype)
    n_steps, k = sc.steps_limit, 0
    with _SubstepTap(sim, rec.add):
        while rec.running.any():
            A[:] = 0
            alive = np.asarray(sim.alive)
            for e in np.flatnonzero(rec.running):
                live = [u for u in range(U) if alive[e * U + u]]
                acts = policies[e].act({agents[u]: obs[e * U + u] for u in live})
                for u in live:
                    A[e * U + u] = np.asarray(acts[agents[u]], space.dtype).reshape(-1)
            obs, _, dones, _ = venv.step(A)
            k += 1
            rec.finish(dones.reshape(E, U).all(axis=1))  # before the auto-reset
            if tick is not None and k % 50 == 0:
                tick(min(1.0, k / n_steps))
    venv.close()
    return rec.result()


def run_episodes(
    spec: EvalSpec,
    seeds: Sequence[int],
    progress: ProgressFn | None = None,
    tick: TickFn | None = None,
) -> list[EpisodeRecord]:
    """Fly the episodes of ``seeds`` in this process, in order.

    Args:
        spec: scenario, policy, overrides and engine.
        seeds: one seed per episode.
        progress: called with each episode's metrics as it finishes (the batched
            engine finishes episodes out of order).
        tick: called now and then with the fraction of the work done (0 to 1).

    Returns:
        One :class:`EpisodeRecord` per seed, in ``seeds`` order.
    """
    from .policies import load_policy

    env = make_env(spec)
    engine = _resolve_engine(spec, env)
    if engine == "batched":
        impl = _run_batched_impl if _zero_residual(spec) else _run_vector_impl
        recs = impl(spec, list(seeds), env, progress, tick)
        by_seed = {r.seed: r for r in recs}
        return [by_seed[int(s)] for s in seeds]
    policy = load_policy(spec.policy, env)
    out = []
    for i, s in enumerate(seeds):
        rec = run_episode(env, policy, int(s), spec)
        out.append(rec)
        if progress is not None:
            progress(episode_metrics(rec))
        if tick is not None:
            tick((i + 1) / len(seeds))
    env.close()
    return out


# ---------------------------------------------------------------------- workers


def _chunk_worker(
    spec: EvalSpec, seeds: list[int], keep_records: bool, queue: Any, chunk: int
) -> tuple[list[EpisodeMetrics], list[EpisodeRecord] | None]:
    """Worker entry: fly ``seeds``; send progress messages to ``queue``."""
    from uav_subsume_env.guidance.layers import ensure_registered

    ensure_registered(spec.layer_defs)

    def progress(m: EpisodeMetrics) -> None:
        queue.put(("done", chunk, bool(m.success)))

    def tick(frac: float) -> None:
        queue.put(("tick", chunk, float(frac)))

    recs = run_episodes(spec, seeds, progress, tick)
    mets = [episode_metrics(r) for r in recs]
    return mets, (recs if keep_records else None)


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class _Progress:
    """Episodes done, success so far and ETA: tqdm when present, else a stderr line.

    The ETA comes from the share of simulated time done in each chunk, since the
    batched engine finishes most of a chunk's episodes near its end.
    """

    def __init__(self, sizes: Sequence[int], enabled: bool, desc: str) -> None:
        self.sizes = list(sizes)
        self.total = sum(self.sizes)
        self.frac = [0.0] * len(self.sizes)
        self.enabled, self.done, self.ok = enabled, 0, 0
        self.t0 = time.monotonic()
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(
                    total=self.total,
                    desc=desc,
                    unit="ep",
                    file=sys.stderr,
                    dynamic_ncols=True,
                    bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} episodes "
                    "[{elapsed}{postfix}]",
                )
            except ImportError:
                self.bar = None

    def _eta(self) -> str:
        work = sum(f * n for f, n in zip(self.frac, self.sizes)) / max(self.total, 1)
        work = max(work, self.done / max(self.total, 1))
        if work <= 0:
            return "?"
        left = (time.monotonic() - self.t0) * (1.0 - work) / work
        return f"{int(left // 60)}:{int(left % 60):02d}"

    def _show(self, advance: int) -> None:
        if not self.enabled:
            return
        text = f"success {self.ok}/{self.done}, ETA {self._eta()}"
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=False)
            self.bar.update(advance)
            if not advance:
                self.bar.refresh()
            return
        print(
            f"\r{self.done}/{self.total} episodes, {text}   ",
            end="" if self.done < self.total else "\n",
            file=sys.stderr,
            flush=True,
        )

    def update(self, success: bool, chunk: int | None = None) -> None:
        """One episode finished."""
        self.done += 1
        self.ok += bool(success)
        self._show(1)

    def tick(self, chunk: int, frac: float) -> None:
        """Chunk ``chunk`` has done ``frac`` of its work."""
        self.frac[chunk] = max(self.frac[chunk], float(frac))
        self._show(0)

    def message(self, msg: tuple) -> None:
        """Handle a worker message ``("done", chunk, ok)`` or ``("tick", chunk, f)``."""
        kind, chunk, value = msg
        if kind == "done":
            self.update(bool(value), chunk)
        else:
            self.tick(chunk, value)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class EvaluationResult:
    """Per-episode metrics (episode order), their aggregate and the run's config."""

    config: dict[str, Any]
    episodes: list[EpisodeMetrics]
    summary: dict[str, Any]
    records: list[EpisodeRecord] | None = None
    wall_time: float = 0.0

    def table(self, title: str = "") -> str:
        """The aggregate as a printable table."""
        from .report import format_table

        return format_table(self.summary, title)

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``summary.json`` (what was asked, the aggregate, every episode),
        ``uavs.csv``, ``episodes.csv`` and ``run.json`` (how it ran: workers, chunk
        size, backend, wall time, the command; :data:`RUN_KEYS`); return paths.
        Each file is written atomically."""
        from .report import write_results

        cfg = {k: v for k, v in self.config.items() if k not in RUN_KEYS}
        prov = dict(cfg.get("provenance", {}))
        run = {k: self.config[k] for k in RUN_KEYS if k in self.config}
        run["wall_time_s"] = round(self.wall_time, 2)
        if "command" in prov:
            run["command"] = prov.pop("command")
            cfg["provenance"] = prov
        paths = write_results(out_dir, self.summary, self.episodes, cfg)
        paths["run"] = atomic_write_text(
            Path(out_dir) / "run.json", json.dumps(run, indent=2) + "\n"
        )
        return paths


#: where an evaluation with ``out_dir`` keeps its finished chunks until it is done
PARTIAL_DIR = ".partial"
#: the entries of a result's config that say how it ran, not what was asked: written
#: to ``run.json`` beside ``summary.json``, so that ``summary.json`` and the CSV files
#: depend on the question only (a resumed run's equal an uninterrupted one's)
RUN_KEYS = ("workers", "chunk_size", "backend", "wall_time_s", "resumed")


class ChunkStore:
    """The finished chunks of one evaluation, on disk under ``OUT/.partial``.

    ``run.json`` there holds the run's key (scenario, policy, seeds, overrides,
    engine, sampling, package version); each finished chunk is one
    ``chunk_<first seed>_<n>.pkl`` (its seeds and :class:`EpisodeMetrics`), written
    atomically as it completes. ``resume=True`` continues the unfinished run in
    ``out_dir`` (a different key is a one-line error naming what differs);
    ``resume=False`` starts afresh, dropping an unfinished run there.
    """

    def __init__(self, out_dir: str | Path, key: dict[str, Any], resume: bool) -> None:
        self.out = Path(out_dir)
        self.dir = self.out / PARTIAL_DIR
        self.key = json.loads(json.dumps(key))  # as it reads back
        key_file = self.dir / "run.json"
        if resume:
            if not key_file.is_file():
                raise ValueError(
                    f"--resume: {str(self.out)!r} holds no unfinished evaluation "
                    f"(no {PARTIAL_DIR}/run.json); run without --resume"
                )
            old = json.loads(key_file.read_text())
            diff = sorted(
                k for k in set(old) | set(self.key) if old.get(k) != self.key.get(k)
            )
            if diff:
                raise ValueError(
                    f"--resume: {str(self.out)!r} holds an evaluation with other "
                    f"arguments ({_differences(old, self.key, diff)}); use another "
                    "--out or the same arguments"
                )
        elif self.dir.exists():
            shutil.rmtree(self.dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        if not key_file.is_file():
            atomic_write_text(key_file, json.dumps(self.key, indent=2) + "\n")

    def load(self) -> dict[int, EpisodeMetrics]:
        """The metrics of every finished episode, by seed."""
        done: dict[int, EpisodeMetrics] = {}
        for f in sorted(self.dir.glob("chunk_*.pkl")):
            doc = pickle.loads(f.read_bytes())
            if doc.get("key") != self.key:
                raise ValueError(
                    f"{f}: a chunk of another evaluation; remove {self.dir}"
                )
            for s, m in zip(doc["seeds"], doc["metrics"], strict=True):
                done[int(s)] = m
        return done

    def save(self, seeds: Sequence[int], metrics: Sequence[EpisodeMetrics]) -> None:
        """Record one finished chunk."""
        doc = {
            "key": self.key,
            "seeds": [int(s) for s in seeds],
            "metrics": list(metrics),
        }
        name = f"chunk_{int(seeds[0]):09d}_{len(seeds)}.pkl"
        atomic_write_bytes(self.dir / name, pickle.dumps(doc, protocol=4))

    def finish(self) -> None:
        """The run's results are written: drop the chunks."""
        shutil.rmtree(self.dir, ignore_errors=True)


def _differences(old: dict, new: dict, keys: Sequence[str]) -> str:
    parts = []
    for k in keys:
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):  # name the inner keys
            inner = sorted(j for j in set(a) | set(b) if a.get(j) != b.get(j))
            parts.append(f"{k}: {', '.join(inner)} differ")
        else:
            parts.append(f"{k}: {a!r} there, {b!r} now")
    return "; ".join(parts)


def _held(seeds: Sequence[Sequence[int]]) -> str:
    return ", ".join(f"{c[0]}..{c[-1]}" if len(c) > 1 else f"{c[0]}" for c in seeds)


def _pool_run(
    spec: EvalSpec,
    items: list[tuple[int, list[int]]],
    n_workers: int,
    keep_records: bool,
    bar: Any,
    on_result: Callable[[int, tuple], None],
) -> list[int]:
    """Fly the chunks ``items`` (index, seeds) in a process pool; returns the indices
    of the chunks lost to a worker that died (killed, out of memory)."""
    ctx = mp.get_context("spawn")
    lost: list[int] = []
    with ctx.Manager() as manager:
        queue = manager.Queue()
        pool = ProcessPoolExecutor(min(n_workers, len(items)), mp_context=ctx)
        try:
            futs = {
                pool.submit(_chunk_worker, spec, ch, keep_records, queue, i): i
                for i, ch in items
            }
            pending = set(futs)
            while pending:
                finished, pending = wait(
                    pending, timeout=0.5, return_when=FIRST_COMPLETED
                )
                while not queue.empty():
                    bar.message(queue.get())
                for f in finished:
                    try:
                        res = f.result()
                    except BrokenProcessPool:
                        lost.append(futs[f])
                        continue
                    on_result(futs[f], res)
            while not queue.empty():
                bar.message(queue.get())
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            for p in list(getattr(pool, "_processes", {}).values()):
                p.kill()
            raise
        pool.shutdown(wait=True)
    return sorted(lost)


def _chunks(seeds: list[int], size: int) -> list[list[int]]:
    return [seeds[i : i + size] for i in range(0, len(seeds), size)]


def evaluate(
    scenario: str = "paper",
    policy: str = "baseline",
    episodes: int = 50,
    seed: int = 0,
    workers: int | None = None,
    jitter: tuple[float, float, float] | None = None,
    overrides: dict[str, Any] | None = None,
    engine: str = "auto",
    chunk_size: int | None = None,
    record_every: int = 10,
    progress: bool = True,
    keep_records: bool = False,
    runner: ChunkRunner | None = None,
    out_dir: str | Path | None = None,
    resume: bool = False,
) -> EvaluationResult:
    """Evaluate ``policy`` on ``scenario`` over ``episodes`` seeds.

    Args:
        scenario: registered scenario name (``uav_subsume_env.list_scenarios()``).
        policy: policy spec (``"baseline"``, ``"zero"``, ``"name:arg"``).
        episodes: number of episodes; episode i uses seed ``seed + i`` (the seed
            drives the turbulence and, when on, the start jitter).
        seed: first seed (>= 0).
        workers: worker processes (default all cores; 1 runs in this process).
        jitter: start jitter ``(position m, altitude m, heading rad)`` half-widths;
            None keeps the scenario's.
        overrides: more scenario field overrides (e.g. ``{"time_limit": 5.0}``).
            Without ``layers``, an ``sb3:`` model flies with the layers of its
            sidecar (:func:`~uav_subsume_env.evaluation.learned.trained_layers`).
        engine: ``"auto"``, ``"env"`` or ``"batched"`` (see the module docstring).
        chunk_size: episodes per worker task (default: balanced over the workers;
            at most 25 for the batched engine).
        record_every: sample every this many physics substeps.
        progress: show a progress bar on stderr.
        keep_records: also return the :class:`EpisodeRecord` s (memory!).
        runner: fly the chunks elsewhere: ``runner(spec, chunks, keep_records,
            bar)`` returns ``{chunk index: _chunk_worker(...)'s result}`` and
            feeds ``bar.message`` the workers' progress messages (e.g. Ray tasks,
            :mod:`.ray_backend`); None: this process or a local process pool.
        out_dir: write the results there (``summary.json``, ``uavs.csv``,
            ``episodes.csv``, ``run.json``; :meth:`EvaluationResult.write`), and
            record each finished chunk in ``out_dir/.partial`` as it completes
            (:class:`ChunkStore`), removed once the results are written.
        resume: continue the unfinished evaluation in ``out_dir`` (same arguments:
            else a ``ValueError`` naming what differs): only its missing seeds are
            flown, and the files equal an uninterrupted run's, bit for bit.

    A worker process that dies (killed, out of memory) is reported on stderr with
    the seeds not finished then, and those are flown once more in a new pool; a
    second loss raises ``RuntimeError`` naming them (the finished chunks stay in
    ``out_dir/.partial`` for ``resume``). The result always holds every asked seed.

    Returns:
        :class:`EvaluationResult` with metrics in episode order.
    """
    if isinstance(episodes, bool) or int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if chunk_size is not None and (
        isinstance(chunk_size, bool)
        or not isinstance(chunk_size, int | np.integer)
        or chunk_size < 1
    ):
        raise ValueError(
            f"chunk_size must be None or an integer >= 1, got {chunk_size!r}"
        )
    ov = dict(overrides or {})
    if jitter is not None:
        j = tuple(float(v) for v in jitter)
        if len(j) != 3 or any(not math.isfinite(v) or v < 0 for v in j):
            raise ValueError(
                f"jitter must be 3 finite numbers >= 0 (m, m, rad), got {jitter!r}"
            )
        ov["start_jitter"] = j
    if "layers" not in ov:  # a trained model flies with the layers it learned on
        from .learned import trained_layers

        layers = trained_layers(policy)
        if layers is not None:
            ov["layers"] = layers
    spec = EvalSpec(scenario, policy, ov, record_every, engine)
    # fail fast, in this process, on a bad scenario / override / policy
    env = make_env(spec)
    resolved = env.scenario
    from uav_subsume_env.guidance import user_layer_names
    from uav_subsume_env.guidance.layers import layer_definitions

    layer_defs = layer_definitions(user_layer_names(resolved.resolved_layers))
    if layer_defs:
        spec = dataclasses.replace(spec, layer_defs=layer_defs)
    engine_used = _resolve_engine(spec, env)
    if not (engine_used == "batched" and _zero_residual(spec)):
        from .policies import load_policy

        load_policy(policy, env)
    env.close()

    n_workers = default_workers() if workers is None else int(workers)
    if n_workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    seeds = [int(seed) + i for i in range(int(episodes))]
    n_workers = min(n_workers, len(seeds))
    if chunk_size is None:
        per = math.ceil(len(seeds) / n_workers)
        if engine_used == "env":
            per = math.ceil(len(seeds) / (4 * n_workers))  # balance the load
        chunk_size = max(1, min(per, 25))
    config = {
        "scenario": scenario,
        "policy": policy,
        "episodes": int(episodes),
        "seed": int(seed),
        "seeds": f"{seeds[0]}..{seeds[-1]}",
        "workers": n_workers,
        "engine": engine_used,
        "chunk_size": int(chunk_size),
        "record_every": int(record_every),
        "overrides": _plain(ov),
        **({"registered_layers": _plain(layer_defs)} if layer_defs else {}),
        "safety_limits": asdict(SAFETY_LIMITS),
        "provenance": provenance(resolved),
    }
    if runner is not None:
        config["backend"] = str(getattr(runner, "name", type(runner).__name__))
    store, done = None, {}
    if out_dir is not None:
        key = {k: v for k, v in config.items() if k not in RUN_KEYS}
        key["provenance"] = {
            k: v for k, v in key["provenance"].items() if k != "command"
        }
        store = ChunkStore(out_dir, key, resume)
        done = store.load()
        if keep_records and done:
            raise ValueError("keep_records: the records of resumed chunks are gone")
    elif resume:
        raise ValueError("resume needs out_dir (the folder of the unfinished run)")
    todo = [s for s in seeds if s not in done]
    chunks = _chunks(todo, int(chunk_size))

    bar = _Progress([len(c) for c in chunks], progress, f"{scenario}/{policy}")
    t0 = time.monotonic()
    results: dict[int, tuple] = {}

    def finished(i: int, res: tuple) -> None:
        results[i] = res
        if store is not None:
            store.save(chunks[i], res[0])

    try:
        if not chunks:  # every seed came from the resumed run
            pass
        elif runner is not None:
            if "on_result" in inspect.signature(runner).parameters:
                got = runner(spec, chunks, keep_records, bar, on_result=finished)
            else:  # a runner of its own: its chunks are recorded at the end
                got = runner(spec, chunks, keep_records, bar)
            for i, res in dict(got).items():
                if i not in results:
                    finished(i, res)
        elif n_workers == 1:
            for i, ch in enumerate(chunks):
                recs = run_episodes(
                    spec,
                    ch,
                    lambda m: bar.update(m.success),
                    lambda f, i=i: bar.tick(i, f),
                )
                finished(
                    i,
                    (
                        [episode_metrics(r) for r in recs],
                        recs if keep_records else None,
                    ),
                )
        else:
            items = list(enumerate(chunks))
            for attempt in (1, 2):
                lost = _pool_run(spec, items, n_workers, keep_records, bar, finished)
                if not lost:
                    break
                held = _held([chunks[i] for i in lost])
                if attempt == 2:
                    raise RuntimeError(
                        f"a worker process died again flying seeds {held}; the other "
                        "chunks are saved"
                        + (f" in {store.dir} (rerun with --resume)" if store else "")
                    )
                print(
                    f"warning: a worker process died (killed or out of memory); "
                    f"flying seeds {held} again",
                    file=sys.stderr,
                )
                items = [(i, chunks[i]) for i in lost]
    finally:
        bar.close()
    wall = time.monotonic() - t0
    by_seed = dict(done)
    for i, ch in enumerate(chunks):
        by_seed.update(zip(ch, results[i][0], strict=True))
    missing = [s for s in seeds if s not in by_seed]
    if missing:  # never a result that silently lacks seeds
        raise RuntimeError(f"evaluation lost seeds {_held([missing])}")
    mets = [by_seed[s] for s in seeds]
    recs = (
        [r for i in range(len(chunks)) for r in results[i][1]] if keep_records else None
    )
    if done:
        config["resumed"] = {"seeds_done_before": len(done)}
    out = EvaluationResult(config, mets, aggregate(mets), recs, wall)
    if store is not None:
        out.write(out_dir)
        store.finish()
    return out
