"""The episode engine: E envs x U UAVs of a scenario, one compiled call per step.

Every front-end is a view of this class: the PettingZoo ``ParallelEnv`` is an
``Engine`` with E = 1 plus dicts, the SB3 ``VecEnv`` an ``Engine`` with E = M plus
SB3's semantics, and the evaluation harness drives one directly. Arrays are env-major
over the n = E U aircraft (row ``e * U + u`` is UAV u of env e).

One agent step (:meth:`Engine.step`), as data::

    actions (n, A) --check, clip--> (n, A) --actions.decode--> Command
      --Simulator.run(substeps)--> StepSummary(crashed, arrived, margin) (n,)
      --reward terms (n, T) @ weights--> rewards (n,)
      --> StepResult(observations (n, D), rewards, terminated, truncated, events,
                     activity (n, L), reward_terms, clipped, live)

Seeding: env e owns a ``numpy.random.SeedSequence``; ``reset(seeds)`` with an int for
env e makes it ``SeedSequence(seed)``, None continues it; each (re)start spawns a
turbulence and a jitter stream from it (:func:`~.scenario.episode_streams`), so env e
flies the same episode whatever E is and whatever the other envs do.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from . import actions as _actions
from .core import CRASH_NAMES, Simulator
from .observation import (
    REWARD_TERMS,
    ObservationLayout,
    ObsSources,
    build_observations,
    make_layout,
    reward_terms,
    reward_weights,
    sim_sources,
)
from .scenario import Scenario, episode_streams, make_scenario

#: flyability warnings already given in this process
_WARNED: set[str] = set()

__all__ = [
    "Engine",
    "StepEvents",
    "StepResult",
    "CRASH_NAMES",
    "REWARD_TERMS",
    "check_seed",
    "engine_view",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class StepEvents(NamedTuple):
    """What happened to each aircraft during the step, (n,) each."""

    crashed: BoolArray
    arrived: BoolArray
    waypoint_switched: BoolArray
    collision_kind: NDArray[np.int8]  # key of CRASH_NAMES (0: none)


class StepResult(NamedTuple):
    """One agent step of every env; (n, ...) rows env-major."""

    observations: NDArray | None  # (n, D) after the step; finished UAVs frozen
    rewards: FloatArray | None  # (n,) 0 for UAVs not live at the step start
    terminated: BoolArray  # (n,) crashed or arrived in this step
    truncated: BoolArray  # (n,) live, not terminated, and its env hit the limit
    events: StepEvents
    activity: BoolArray  # (n, L) layer activity of the last substep (the baseline's)
    reward_terms: FloatArray | None  # (n, T) unweighted, columns REWARD_TERMS
    clipped: NDArray[np.int64]  # (n,) action entries clipped into the bounds
    live: BoolArray  # (n,) flying at the step start


def _outward_f32(a: FloatArray, up: bool) -> NDArray[np.float32]:
    """float32 bounds that contain the float64 ones."""
    f = a.astype(np.float32)
    lim = np.float32(np.inf if up else -np.inf)
    bad = (f.astype(np.float64) < a) if up else (f.astype(np.float64) > a)
    return np.where(bad, np.nextafter(f, lim), f).astype(np.float32)


def check_seed(seed: Any) -> int:
    """``seed`` as an int, or a ValueError naming it (an integer >= 0 is asked)."""
    try:
        ok = not isinstance(seed, bool) and int(seed) == seed and seed >= 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"seed must be an integer >= 0 or None, got {seed!r}")
    return int(seed)


def engine_view(name: str, doc: str) -> property:
    """A read-only attribute of a front-end that is its engine's ``name``."""
    return property(lambda self: getattr(self.engine, name), doc=doc)


class EngineViews:
    """The read-only views every front-end (``self.engine`` an :class:`Engine`)
    gives of its engine."""

    scenario = engine_view("scenario", "The resolved :class:`Scenario`.")
    world = engine_view("world", "The :class:`UrbanMap` flown through.")
    sim = engine_view("sim", "The engine's :class:`Simulator` (read-only use).")
    sim_config = engine_view("sim_config", "The :class:`SimConfig` flown.")
    airframe = engine_view("airframe", "The :class:`Airframe` flown.")
    layers = engine_view("layers", "Guidance layer order, residual slots included.")
    residual_slots = engine_view("residual_slots", "Names of the residual slots.")
    layout = engine_view("layout", "The observation layout (named slices).")


class Engine:
    """E envs of ``scenario`` with U UAVs each in one batched simulator.

    Args:
        scenario: registered name or a :class:`~.scenario.Scenario`.
        n_envs: E.
        **overrides: scenario fields (errors name a bad key or value).

    Attributes:
        scenario, n_envs (E), n_uavs (U), n (E U), world, sim_config, sim (the
        :class:`~.core.Simulator`; read-only use), layout (observation layout),
        layers, residual_slots, action_low / action_high ((A,) float64 bounds),
        action_box / observation_box (one UAV's gymnasium Boxes),
        starts_n ((U, 3) nominal starts [m]), start_headings ((U,) [rad]),
        trim_state (``trim_state(p_n, heading, wind_n=...)``: trimmed states),
        waypoints ((U, W, 3) NED [m]), switch_radii ((W,) [m]), plan ((U, W, 4) the
        layout's flight-plan rows), steps ((E,) agent steps since each env's reset),
        max_cycles (agent steps until truncation, settable).
    """

    def __init__(
        self, scenario: str | Scenario = "paper", n_envs: int = 1, **overrides: Any
    ) -> None:
        if isinstance(n_envs, bool) or int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
        from uav_subsume_env.dynamics import fixedwing as fw

        self.scenario = sc = make_scenario(scenario, **overrides)
        self.n_envs = E = int(n_envs)
        self.n_uavs = U = sc.n_uavs
        self.n = E * U
        self.world = sc.build_world()
        self.sim_config = sc.sim_config
        self.airframe = self.sim_config.airframe
        self.layers = sc.resolved_layers
        self.residual_slots = sc.residual_slots
        self.sim = Simulator(self.world, E, U, self.sim_config)
        self.starts_n, self.start_headings = sc.nominal_starts(self.world)
        #: :class:`~uav_subsume_env.envs.flyability.Flyability` of the geometry
        self.flyability = sc.flyability(self.world)
        if not self.flyability.flyable:
            r = self.flyability.reasons
            more = f" (and {len(r) - 1} more)" if len(r) > 1 else ""
            msg = (
                f"scenario {sc.name!r} is not flyable for this airframe at "
                f"{sc.Vd:g} m/s: {r[0]}{more}"
            )
            if msg not in _WARNED:  # once per process, not once per env
                _WARNED.add(msg)
                warnings.warn(msg, stacklevel=3)
        self.waypoints = sc.waypoint_lists(self.world, self.starts_n)  # (U, W, 3)
        W = self.waypoints.shape[1]
        self.switch_radii = sc.switch_radii(W)
        self.plan = np.concatenate(
            [
                self.waypoints,
                np.broadcast_to(self.switch_radii[None, :, None], (U, W, 1)),
            ],
            axis=2,
        )
        self._plan_n = np.tile(self.plan, (E, 1, 1))
        self._wps_e = np.broadcast_to(self.waypoints, (E, U, W, 3))
        self._radii_e = np.broadcast_to(self.switch_radii, (E, U, W))
        self.layout: ObservationLayout = make_layout(
            self.sim.n_candidates, sc.n_neighbours, W, self.layers
        )
        self.obs_dtype = np.dtype(sc.obs_dtype)
        self.trim_state = functools.partial(fw.trim_state, self.airframe, sc.Vd)
        self.action_low, self.action_high = _actions.action_bounds(
            sc.action_mode, len(self.residual_slots), sc.residual_speed,
            self.airframe.delta_max,
        )  # fmt: skip
        self.action_dim = int(self.action_low.shape[0])
        #: one UAV's action Box (float32 bounds containing the float64 ones) and
        #: observation Box, shared by every front-end
        self.action_box = spaces.Box(
            _outward_f32(self.action_low, False),
            _outward_f32(self.action_high, True),
            dtype=np.float32,
        )
        self.observation_box = spaces.Box(
            -np.inf, np.inf, shape=(self.layout.size,), dtype=self.obs_dtype
        )
        self._weights = reward_weights(sc.rewards)
        rw = sc.rewards
        self._margins = (rw.clearance_margin, rw.agl_margin, rw.separation_margin)
        self.max_cycles = sc.steps_limit
        self.steps = np.zeros(E, np.int64)
        self._seed_seqs = [np.random.SeedSequence() for _ in range(E)]
        self._fresh = np.ones(self.n, bool)  # (re)started since the last substep
        self._was_reset = False

    # ------------------------------------------------------------------ limits
    @property
    def max_cycles(self) -> int:
        """Agent steps until truncation (at most the scenario's)."""
        return self._max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"max_cycles must be an integer >= 1, got {value!r}")
        self._max_cycles = min(int(value), self.scenario.steps_limit)

    # ------------------------------------------------------------------ reset
    def _start_states(self, envs: NDArray[np.int64], seeds: Sequence) -> tuple:
        """x0 (E, U, 13) for ``envs`` (other rows identity) and their turbulence
        seeds, each drawn from its env's sequence."""
        sc, U = self.scenario, self.n_uavs
        x0 = np.zeros((self.n_envs, U, 13))
        x0[:, :, 6] = 1.0
        p = np.empty((len(envs), U, 3))
        hd = np.empty((len(envs), U))
        turb = []
        for k, e in enumerate(envs):  # per env reset, not per agent step
            s = seeds[e]
            if s is not None:
                self._seed_seqs[e] = np.random.SeedSequence(s)
            turb_ss, jitter_ss = episode_streams(self._seed_seqs[e])
            turb.append(turb_ss)
            rng = np.random.default_rng(jitter_ss)
            p[k], hd[k] = sc.jittered_starts(self.starts_n, self.start_headings, rng)
        xs = self.trim_state(
            p.reshape(-1, 3), hd.reshape(-1), wind_n=np.asarray(sc.mean_wind_n)
        )
        x0[envs] = xs.reshape(len(envs), U, 13)
        return x0, turb

    def _seeds(self, seeds: Any) -> list[int | None]:
        E = self.n_envs
        if seeds is None:
            return [None] * E
        if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
            return [check_seed(seeds) + e for e in range(E)]
        seeds = list(seeds)
        if len(seeds) != E:
            raise ValueError(
                f"seeds must have {E} entries (one per env), got {len(seeds)}"
            )
        return [None if s is None else check_seed(s) for s in seeds]

    def _env_mask(self, env_mask: Any) -> BoolArray:
        if env_mask is None:
            return np.ones(self.n_envs, bool)
        m = np.asarray(env_mask)
        if m.dtype != np.bool_ or m.shape != (self.n_envs,):
            raise ValueError(
                f"env_mask must be a bool array of shape ({self.n_envs},), got "
                f"{m.dtype} {m.shape}"
            )
        return m

    def reset(self, seeds: Any = None, env_mask: Any = None) -> NDArray:
        """Start new episodes in the envs of ``env_mask`` (default: all).

        Args:
            seeds: None (every env continues its sequence; fresh entropy at first),
                an int s (env e gets ``s + e``) or E entries of int / None.
            env_mask: (E,) bool, the envs to reset; the others fly on untouched.

        Returns:
            (n, D) observations of every aircraft.
        """
        mask = self._env_mask(env_mask)
        if not self._was_reset and not mask.all():
            raise ValueError("the first reset must reset every env (env_mask=None)")
        s = self._seeds(seeds)
        envs = np.flatnonzero(mask)
        x0, turb = self._start_states(envs, s)
        self.sim.reset(
            x0, self._wps_e, turb, env_mask=None if mask.all() else mask,
            R_sw=self._radii_e,
        )  # fmt: skip
        self.steps[envs] = 0
        self._fresh |= np.repeat(mask, self.n_uavs)
        self._was_reset = True
        return self.observe()

    def respawn(self, uav_mask: Any) -> None:
        """Restart the UAVs of ``uav_mask`` ((E, U) or (n,) bool) alone, at fresh
        jittered starts drawn from their envs' sequences; the others fly on."""
        E, U = self.n_envs, self.n_uavs
        m = np.asarray(uav_mask)
        if m.dtype != np.bool_ or m.size != self.n or m.ndim not in (1, 2):
            raise ValueError(
                f"uav_mask must be a bool array of shape ({E}, {U}) or ({self.n},), "
                f"got {m.dtype} {m.shape}"
            )
        m = m.reshape(E, U)
        if not m.any():
            return
        emask = m.any(axis=1)
        x0, turb = self._start_states(np.flatnonzero(emask), [None] * E)
        self.sim.reset(
            x0, self._wps_e, turb, env_mask=emask, R_sw=self._radii_e, uav_mask=m
        )
        self._fresh |= m.reshape(-1)

    # ------------------------------------------------------------------ observations
    def _baseline(self) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        """The baseline reference each UAV is shown: (q_nr, w_nr_r, Vd, activity);
        right after a (re)start the wind frame, no rate, V_d and no activity."""
        sim, sc = self.sim, self.scenario
        n, fresh = sim.n, self._fresh
        out, ref = sim.guidance_out, sim.reference
        if out is None or ref is None:
            return (
                sim.q_nw, np.zeros((n, 3)), np.full(n, sc.Vd),
                np.zeros((n, len(self.layers)), bool),
            )  # fmt: skip
        if fresh.any():
            return (
                np.where(fresh[:, None], sim.q_nw, ref.q_nr),
                np.where(fresh[:, None], 0.0, ref.w_nr_r),
                np.where(fresh, sc.Vd, out.Vd),
                np.where(fresh[:, None], False, out.activity),
            )
        return ref.q_nr, ref.w_nr_r, out.Vd, out.activity

    def sources(self) -> ObsSources:
        """The observation sources of every aircraft now."""
        sc = self.scenario
        q_nr, w_nr, Vd, act = self._baseline()
        return sim_sources(
            self.sim, self.n_envs, sc.n_neighbours, self._plan_n, sc.time_limit, q_nr,
            w_nr, Vd, act,
        )  # fmt: skip

    def observe(self) -> NDArray:
        """(n, D) observations of every aircraft (finished ones frozen)."""
        return build_observations(self.layout, self.sources(), self.obs_dtype)

    def activity(self) -> BoolArray:
        """(n, L) layer activity of the last substep (False right after a start)."""
        return np.asarray(self._baseline()[3], bool)

    # ------------------------------------------------------------------ step
    def check_actions(self, actions: Any) -> FloatArray:
        """(n, A) float64 actions, shape and finiteness (live rows) checked."""
        n, adim = self.n, self.action_dim
        try:
            A = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"actions must be a numeric array of shape ({n}, {adim}), got "
                f"{type(actions).__name__}"
            ) from None
        if A.shape == (n,) and adim == 1:
            A = A[:, None]
        if A.shape != (n, adim):
            raise ValueError(f"actions have shape {A.shape}, expected ({n}, {adim})")
        live = np.asarray(self.sim.alive)
        bad = ~np.all(np.isfinite(A), axis=1) & live
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"non-finite value in the action of slot {k} (env {k // self.n_uavs}, "
                f"uav_{k % self.n_uavs}): {A[k].tolist()}"
            )
        return A

    def step(
        self, actions: Any, *, reward: bool = True, observe: bool = True
    ) -> StepResult:
        """One agent step of every env (``substeps`` physics substeps, the action
        held); rows of UAVs that are not flying are ignored.

        Args:
            actions: (n, A) in the scenario's action mode (:mod:`.actions`); finite
                values outside the bounds are clipped and counted.
            reward: False skips the clearance-margin integral (evaluation runs):
                ``rewards`` and ``reward_terms`` of the result are then None.
            observe: False skips the observations (``observations`` is then None).
        """
        if not self._was_reset:
            raise RuntimeError("step() called before reset()")
        sim, sc, U = self.sim, self.scenario, self.n_uavs
        A = self.check_actions(actions)
        live0 = np.array(sim.alive)
        A = np.where(live0[:, None], A, 0.0)
        lo, hi = self.action_low, self.action_high
        clipped = np.sum((A < lo) | (A > hi), axis=1)
        A = np.clip(A, lo, hi)
        cmd = _actions.decode(
            sc, A, sim.q_nw, len(self.residual_slots), self.airframe.delta_max,
            self._margins if reward else None,
        )  # fmt: skip
        p_start = np.array(sim.x[:, 0:3])
        wp_start, idx_start = sim.p_wp_n, sim.wp_index
        crashed, arrived, margin = sim.run(sc.substeps, **cmd.run_kwargs)
        self._fresh[:] = False
        self.steps += 1
        p_end = sim.x[:, 0:3]
        d0 = np.linalg.norm(wp_start - p_start, axis=1)
        d1 = np.linalg.norm(wp_start - p_end, axis=1)
        switched = (sim.wp_index > idx_start) & ~arrived
        terms = rew = None
        if reward:
            terms = reward_terms(d0, d1, switched, arrived, crashed, margin, cmd.effort)
            rew = np.where(live0, terms @ self._weights, 0.0)
        terminated = (crashed | arrived) & live0
        limit = np.repeat(self.steps >= self._max_cycles, U)
        truncated = live0 & ~terminated & limit
        events = StepEvents(
            crashed & live0, arrived & live0, switched & live0,
            np.array(sim.collision_kind),
        )  # fmt: skip
        return StepResult(
            self.observe() if observe else None, rew, terminated, truncated, events,
            self.activity(), terms, clipped, live0,
        )  # fmt: skip

    def env_done(self) -> BoolArray:
        """(E,) envs whose episode is over: no UAV flying, or the time limit."""
        alive = np.asarray(self.sim.alive).reshape(self.n_envs, self.n_uavs)
        return (self.steps >= self._max_cycles) | ~alive.any(axis=1)
