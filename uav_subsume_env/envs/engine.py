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

from uav_subsume_env._jit import entry_point, kernel
from uav_subsume_env.rotations import dist3

from . import actions as _actions
from .core import CRASH_NAMES, Simulator
from .observation import (
    REWARD_TERMS,
    ObservationBuilder,
    ObservationLayout,
    ObsInputs,
    make_layout,
    reward_terms_k,
    reward_weights,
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


@kernel
def _prepare_actions_k(A, live, lo, hi, out, clipped):
    """Actions (n, A) of one step: rows of aircraft not ``live`` zeroed, the others
    clipped into [lo, hi] (``clipped`` counts the entries moved) into ``out``.
    Returns the first live row with a non-finite entry, or -1 (then nothing else
    is meaningful)."""
    n, k = A.shape
    for i in range(n):
        clipped[i] = 0
        if not live[i]:
            for j in range(k):
                out[i, j] = 0.0
            continue
        for j in range(k):
            a = A[i, j]
            if not np.isfinite(a):
                return i
            if a < lo[j]:
                out[i, j] = lo[j]
                clipped[i] += 1
            elif a > hi[j]:
                out[i, j] = hi[j]
                clipped[i] += 1
            else:
                out[i, j] = a
    return -1


@kernel
def _step_outcome_k(
    p_start, x, waypoints_n, idx_start, idx_end, crashed, arrived, margin_s, effort,
    live0, limit, U, weights, do_reward, terms, rewards, terminated, truncated,
    ev_crashed, ev_arrived, ev_switched,
):  # fmt: skip
    """The bookkeeping of one agent step, per aircraft i (env ``i // U``): distances
    to the waypoint current at the step start (``waypoints_n[i, idx_start[i]]``)
    from ``p_start`` and from ``x[i, 0:3]`` after, the waypoint switch, the reward
    terms and their weighted sum (with ``do_reward``; 0 for aircraft not ``live0``),
    terminated (crashed or arrived), truncated (live, not terminated, ``limit[e]``)
    and the events, all masked by ``live0``."""
    for i in range(p_start.shape[0]):
        live = live0[i]
        wp = waypoints_n[i, idx_start[i]]
        d0, d1 = dist3(wp, p_start[i]), dist3(wp, x[i, 0:3])
        switched = idx_end[i] > idx_start[i] and not arrived[i]
        if do_reward:
            reward_terms_k(
                d0, d1, switched, arrived[i], crashed[i], margin_s[i], effort[i],
                terms[i],
            )  # fmt: skip
            r = 0.0
            for k in range(weights.shape[0]):
                r += terms[i, k] * weights[k]
            rewards[i] = r if live else 0.0
        done = (crashed[i] or arrived[i]) and live
        terminated[i] = done
        truncated[i] = live and not done and limit[i // U]
        ev_crashed[i] = crashed[i] and live
        ev_arrived[i] = arrived[i] and live
        ev_switched[i] = switched and live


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
        self._observer = ObservationBuilder(
            self.layout, self.n, U, sc.n_neighbours, self.obs_dtype
        )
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
        self._prep_entry: Any = None  # compiled entry points (see _jit.entry_point)
        self._outcome_entry: Any = None

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the compiled entry points (looked up again after)."""
        return {**self.__dict__, "_prep_entry": None, "_outcome_entry": None}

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
        self._observer.invalidate()  # the simulator's arrays may be new ones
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
        try:
            q_nr, w_nr_r, Vd, act = sim.baseline_arrays()  # live arrays, no copies
        except RuntimeError:  # no guidance output (before a step, or bypassed)
            return (
                sim.q_nw, np.zeros((n, 3)), np.full(n, sc.Vd),
                np.zeros((n, len(self.layers)), bool),
            )  # fmt: skip
        if fresh.any():
            return (
                np.where(fresh[:, None], sim.q_nw, q_nr),
                np.where(fresh[:, None], 0.0, w_nr_r),
                np.where(fresh, sc.Vd, Vd),
                np.where(fresh[:, None], False, act),
            )
        return q_nr, w_nr_r, Vd, act

    def observe(self, baseline: tuple | None = None) -> NDArray:
        """(n, D) observations of every aircraft (finished ones frozen): one
        compiled call (:class:`~.observation.ObservationBuilder`); ``baseline``:
        :meth:`_baseline` if the caller has it."""
        sim = self.sim
        q_nr, w_nr, Vd, act = self._baseline() if baseline is None else baseline
        a = sim.kernel_arrays()
        ks = sim.guidance.kstate
        f = np.ascontiguousarray
        inp = ObsInputs(
            a.x, a.wind_n, a.sens, a.agl, ks.waypoints_n, ks.wp_index, ks.wp_count,
            f(q_nr, np.float64), f(w_nr, np.float64), f(Vd, np.float64),
            f(act, np.bool_), a.steps, self._plan_n, a.delta, a.alive,
        )  # fmt: skip
        return self._observer(inp, sim.dt, self.scenario.time_limit)

    def activity(self, baseline: tuple | None = None) -> BoolArray:
        """(n, L) layer activity of the last substep (False right after a start); a
        copy. ``baseline``: :meth:`_baseline` if the caller has it."""
        base = self._baseline() if baseline is None else baseline
        return np.array(base[3], bool)

    # ------------------------------------------------------------------ step
    def check_actions(self, actions: Any) -> FloatArray:
        """(n, A) float64 actions, shape and finiteness (live rows) checked."""
        return self._prepare_actions(actions)[0]

    def _prepare_actions(
        self, actions: Any
    ) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
        """(raw (n, A) float64, clipped into the bounds with rows of aircraft not
        flying zeroed, (n,) entries clipped); a ValueError names a wrong shape or
        the first live row with a non-finite entry."""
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
        A = np.ascontiguousarray(A)
        out = np.empty((n, adim))
        clipped = np.empty(n, np.int64)
        args = (A, self.sim.kernel_arrays().alive, self.action_low, self.action_high,
                out, clipped)  # fmt: skip
        if self._prep_entry is None:
            self._prep_entry = entry_point(_prepare_actions_k, args)
        k = self._prep_entry(*args)
        if k >= 0:
            raise ValueError(
                f"non-finite value in the action of slot {k} (env {k // self.n_uavs}, "
                f"uav_{k % self.n_uavs}): {A[k].tolist()}"
            )
        return A, out, clipped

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
        sim, sc, n = self.sim, self.scenario, self.n
        _, A, clipped = self._prepare_actions(actions)
        ka = sim.kernel_arrays()  # the live arrays: x is the state after the run too
        live0 = ka.alive.copy()
        cmd = _actions.decode(
            sc, A, sim.q_nw if sc.action_mode == "guidance" else None,
            len(self.residual_slots), self.airframe.delta_max,
            self._margins if reward else None,
        )  # fmt: skip
        ks = sim.guidance.kstate
        p_start = ka.x[:, 0:3].copy()
        idx_start = ks.wp_index.copy()
        crashed, arrived, margin = sim.run(sc.substeps, **cmd.run_kwargs)
        self._fresh[:] = False
        self.steps += 1
        T = len(REWARD_TERMS)
        terms = np.empty((n, T)) if reward else np.empty((0, T))
        rew = np.empty(n) if reward else np.empty(0)
        terminated, truncated = np.empty(n, bool), np.empty(n, bool)
        ev = np.empty((3, n), bool)
        args = (
            p_start, ka.x, ks.waypoints_n, idx_start, ks.wp_index,
            crashed, arrived, margin, cmd.effort, live0, self.steps >= self._max_cycles,
            self.n_uavs, self._weights, bool(reward), terms, rew, terminated,
            truncated, ev[0], ev[1], ev[2],
        )  # fmt: skip
        if self._outcome_entry is None:
            self._outcome_entry = entry_point(_step_outcome_k, args)
        self._outcome_entry(*args)
        events = StepEvents(ev[0], ev[1], ev[2], np.array(sim.collision_kind))
        base = self._baseline()  # for the observations and the activity
        return StepResult(
            self.observe(base) if observe else None, rew if reward else None,
            terminated, truncated, events, self.activity(base),
            terms if reward else None, clipped, live0,
        )  # fmt: skip

    def env_done(self) -> BoolArray:
        """(E,) envs whose episode is over: no UAV flying, or the time limit."""
        alive = np.asarray(self.sim.alive).reshape(self.n_envs, self.n_uavs)
        return (self.steps >= self._max_cycles) | ~alive.any(axis=1)
