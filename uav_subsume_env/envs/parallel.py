"""The PettingZoo ``ParallelEnv``: teams of fixed-wing UAVs in a city.

A view of the episode engine (:class:`~uav_subsume_env.envs.engine.Engine`, E = 1):
dicts keyed by agent name exist only here; everything below is batched arrays over
aircraft.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from .core import CRASH_NAMES
from .engine import Engine, EngineViews
from .observation import REWARD_TERMS
from .scenario import Scenario

__all__ = ["UavSubsumeParallelEnv", "parallel_env", "raw_env", "env"]

FloatArray = NDArray[np.float64]


class UavSubsumeParallelEnv(EngineViews, ParallelEnv):
    """Fixed-wing UAV teams crossing a city under subsumption guidance.

    ## Description

    Each agent ``uav_i`` is a Set B Aerosonde (6-DOF, RK4) flying through an urban map
    in mean wind plus Dryden turbulence toward its waypoints. The env runs the
    paper's subsumption controller (ground avoidance > collision avoidance > waypoint
    tracking, then wind compensation; one quaternion product, eqs. 18-19) with its
    reference governor and sliding-surface autopilot at the physics rate
    (``physics_dt``, 100 Hz); agents act every ``agent_dt`` (10 Hz) and the action is
    held over the substeps. Scenarios (map, starts, waypoints, wind, clearances,
    rewards, limits) are named configs, see :mod:`uav_subsume_env.envs.scenario`.

    ## Action Space

    ``Box(float32)``, chosen by ``action_mode``; bounds are documented per mode. Finite
    values outside the Box are clipped and counted in ``infos[agent]["clipped"]``.

    * ``residual`` (default): ``3 R`` (+1 with ``residual_speed``) values in [-1, 1].
      Slot r's rotation vector is ``a[3r:3r+3] * residual_max_angle`` [rad], expressed
      in the frame left by the layers below it and inserted at its place in the layer
      list (default ``("waypoint", "residual", "collision", "uav", "ground",
      "wind")``); its
      norm is clipped to ``residual_max_angle``. The optional last value times
      ``speed_offset_max`` is added to V_d [m/s]. **A zero action is exactly the
      paper's baseline** (bit for bit).
    * ``guidance``: 7 values in [-1, 1]: ``r = a[0:3] * guidance_max_angle`` is the
      rotation vector of the desired attitude relative to the wind frame at the start
      of the step (``q_nd = q_nw (x) exp(r)``), ``w = a[3:6] * guidance_max_rate`` its
      rate feed-forward in d [rad/s] (q_nd is propagated with it over the substeps),
      ``a[6] * speed_offset_max`` the offset to V_d [m/s]. Goes to the autopilot
      directly (guidance and governor bypassed). The baseline's own command is in the
      observation (``baseline_attitude``, ``baseline_rate``).
    * ``surfaces``: physical units ``[delta_e, delta_a, delta_r]`` in
      ``[-delta_max, delta_max]`` rad and ``delta_t`` in [0, 1]; autopilot bypassed.

    ## Observation Space

    ``Box(-inf, inf, (D,), float32)`` (``obs_dtype="float64"`` for bit-exact onboard
    data). Named slices are in ``env.layout.slices`` (an
    :class:`~uav_subsume_env.envs.observation.ObservationLayout`); every entry is a
    physical quantity times a power-of-two scale; ``env.layout.get(obs, name)`` gives
    it back in SI units. With K obstacle candidates (``detect_k`` buildings, 1 latched
    building, ``min(uav_k, U - 1)`` UAVs), M neighbours, W waypoints, L layers:

    =================  ======  =====  =======  ==============================
    slice              shape   scale  unit     content
    =================  ======  =====  =======  ==============================
    position           3       2^-10  m        p_n, NED
    velocity           3       2^-6   m/s      v_n, ground velocity, NED
    airspeed           1       2^-6   m/s      V_a
    aero_angles        2       1      rad      alpha, beta
    attitude           6       1      -        R_b^n[:, 0], R_b^n[:, 1]
                                               (body x, y in NED)
    rates              3       1      rad/s    w_nb^b
    agl                1       2^-8   m        height above the ground
    waypoint_error     3       2^-10  m        p_wp - p_n
    waypoint_progress  2       1      -        index / W, 1 if on the final waypoint
    obstacle_rel       K x 6   mixed  m, m/s   (p_o - p_n) 2^-8,
                                               (p_o_dot - v_n) 2^-6
    obstacle_flags     K x 3   1      -        valid, is_uav, in_box
    neighbour_rel      M x 6   mixed  m, m/s   nearest live UAVs: (p_j - p) 2^-8,
                                               (v_j - v) 2^-6
    neighbour_mask     M       1      -        neighbour present
    wind               3       2^-4   m/s      wind (mean + gust), NED
    baseline_attitude  3       1      rad      rotvec of q_wr (baseline reference in the
                                               current wind frame; 0 before
                                               the first step)
    baseline_rate      3       1      rad/s    w_nr^r of the baseline reference
    baseline_speed     1       2^-6   m/s      V_d
    activity           L       1      -        task activity per layer (last substep)
    time               1       1      -        t / time_limit
    onboard_state      13      mixed  SI       [p_n 2^-10, v_b 2^-6, q_nb, w_nb^b]
    onboard_air        6       mixed  SI       vr_n 2^-6, x_w^n
    onboard_obstacles  K x 11  mixed  SI       p_o_n 2^-10, p_o_dot_n 2^-6, id, is_uav,
                                               valid, in_box, roof_D 2^-10 (as
                                               guidance sees them)
    onboard_ground     6       mixed  m, m/s   p_g_n 2^-10, p_g_dot_n 2^-6
    flight_plan        W x 4   2^-10  m        waypoints and switch radii (0: padding)
    controls           4       1      rad, -   last [delta_e, delta_a, delta_r, delta_t]
    =================  ======  =====  =======  ==============================

    The ``onboard_*``, ``flight_plan`` and ``controls`` slices are what the flight
    computer holds; the baseline policy runs its guidance, governor and autopilot from
    them. ``env.layout.table()`` prints the table with index ranges.

    ## Rewards

    ``reward = sum_k w_k term_k`` with weights ``Scenario.rewards``
    (:class:`~uav_subsume_env.envs.scenario.RewardConfig`); the unweighted terms are in
    ``infos[agent]["reward_terms"]``: ``progress`` (m of progress toward the waypoint
    current at the step start, / 100), ``waypoint`` (1 when an intermediate waypoint is
    switched), ``arrival`` (1 on arrival), ``collision`` (1 on a crash), ``clearance``
    (seconds inside the wall / AGL / UAV-separation margins, weighted by depth),
    ``effort`` (squared norm of the normalised action), ``alive`` (1 per step).

    ## Starting State

    The scenario's starts (``starts`` or a lattice west of the map) flying
    ``start_heading`` through the air at the trim of V_d (Set B, alpha = -0.0204 rad)
    with ground velocity = air velocity + mean wind, plus uniform jitter
    ``start_jitter`` (position, altitude, heading) drawn per UAV. Turbulence starts
    stationary. Randomness: ``SeedSequence(seed)`` spawned into a turbulence stream
    per UAV and a jitter stream.

    ## Episode End

    An agent **terminates** when it crashes (ground, building, or another UAV closer
    than ``2 r_uav_collision``) or reaches its final waypoint (``R_sw_final``), and is
    then frozen and removed from the others' obstacle lists. All live agents are
    **truncated** at ``time_limit`` (or after ``max_cycles`` steps). Finished agents
    leave ``agents``; ``agents == []`` at the end.

    ## Arguments

    ``parallel_env(scenario="paper", render_mode=None, **overrides)``; ``overrides``
    are :class:`~uav_subsume_env.envs.scenario.Scenario` fields:

    ====================  ==================================================
    argument              meaning
    ====================  ==================================================
    scenario              registered name or a ``Scenario``
    render_mode           None, ``"rgb_array"`` (top view) or ``"human"``
    n_uavs                number of UAVs (``city``: 1..50)
    action_mode           ``"residual"``, ``"guidance"``, ``"surfaces"``
    layers                guidance layer order incl. residual slots
    physics_dt, agent_dt  100 Hz and 10 Hz by default [s]
    time_limit            truncation [s]
    mean_wind_n           mean wind [m/s]; ``turbulence`` on/off
    h_safe, r_clear       AGL to keep, obstacle clearance [m]
    Vd, r_uav             desired airspeed [m/s], protective sphere [m]
    start_jitter          (position m, altitude m, heading rad)
    rewards               dict of reward weights / margins
    n_neighbours          neighbours in the observation
    obs_dtype             ``"float32"`` or ``"float64"``
    ====================  ==================================================

    ## Version History

    * v0: initial release. On the compiled core (0.2.0) trajectories agree with the
      numpy engine to ~1e-13 and the 50-seed paper evaluation is unchanged seed for
      seed; a state that would have become non-finite now ends the UAV's flight
      (crash reason ``"envelope"``).
    """

    metadata = {
        "name": "uav_subsume_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario = "paper",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported; allowed: None, "
                f"{self.metadata['render_modes']}"
            )
        self._init_args = (scenario, render_mode, dict(overrides))
        self.render_mode = render_mode
        #: the episode engine (E = 1) this env is a view of
        self.engine = eng = Engine(scenario, 1, **overrides)
        sc = eng.scenario
        self.possible_agents = list(sc.agents)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._state_fields = 3 + 3 + 6 + 3 + 3 + 1
        self.state_space = spaces.Box(
            -np.inf,
            np.inf,
            shape=(sc.n_uavs * self._state_fields + 1,),
            dtype=eng.obs_dtype,
        )
        self._was_reset = False
        self._fig = None

    # pickling: rebuild from the constructor arguments, then restore the state
    def __getstate__(self) -> dict[str, Any]:
        return {"init": self._init_args, "dyn": self._dynamic_state()}

    def __setstate__(self, state: dict[str, Any]) -> None:
        scenario, render_mode, overrides = state["init"]
        self.__init__(scenario, render_mode, **overrides)
        if state["dyn"] is not None:
            self.__dict__.update(state["dyn"])

    def _dynamic_state(self) -> dict[str, Any] | None:
        if not getattr(self, "_was_reset", False):
            return None
        keep = (
            "engine", "agents", "_traj", "_clipped_total", "_returns", "_was_reset",
        )  # fmt: skip
        return {k: self.__dict__[k] for k in keep if k in self.__dict__}

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        """The observation Box of ``agent`` (built once: the same object every call)."""
        self._check_agent(agent)
        return self.engine.observation_box

    def action_space(self, agent: str) -> spaces.Box:
        """The action Box of ``agent`` (built once: the same object every call)."""
        self._check_agent(agent)
        return self.engine.action_box

    def _check_agent(self, agent: Any) -> int:
        try:
            return self._index[agent]
        except (KeyError, TypeError):
            raise ValueError(
                f"unknown agent {agent!r}; agents are {self.possible_agents[0]} ... "
                f"{self.possible_agents[-1]}"
            ) from None

    @property
    def max_cycles(self) -> int:
        """Agent steps until truncation (settable, e.g. by PettingZoo's api test)."""
        return self.engine.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.engine.max_cycles = value

    # ------------------------------------------------------------------ reset
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, NDArray], dict[str, dict]]:
        """Start an episode.

        Args:
            seed: int >= 0 seeds the env's ``SeedSequence``; None continues the
                current sequence (fresh entropy on the first reset).
            options: unused (accepted for API compatibility: PettingZoo's
                ``api_test`` resets with arbitrary options).

        Returns:
            ``(observations, infos)`` for every agent.
        """
        O = self.engine.reset(None if seed is None else [seed])
        U = self.scenario.n_uavs
        self.agents = list(self.possible_agents)
        self._clipped_total = np.zeros(U, np.int64)
        self._returns = np.zeros(U)
        self._traj = [self.sim.x[:, 0:3].copy()]
        self._was_reset = True
        obs = {a: O[self._index[a]] for a in self.agents}
        infos = {a: {"t": 0.0, "wp_index": 0} for a in self.agents}
        if self.render_mode == "human":
            self.render()
        return obs, infos

    # ------------------------------------------------------------------ step
    def _stack_actions(self, actions: dict[str, Any]) -> FloatArray:
        if not isinstance(actions, dict):
            raise ValueError(
                f"actions must be a dict {{agent: array}}, got {type(actions).__name__}"
            )
        U = self.scenario.n_uavs
        adim = self.engine.action_dim
        live = set(self.agents)
        if actions.keys() == live:  # the usual case: one conversion for all
            try:
                arr = np.asarray(list(actions.values()), dtype=np.float64)
            except (TypeError, ValueError):
                arr = None  # the per-agent loop below names the bad one
            if arr is not None and arr.shape == (len(actions), adim):
                if len(actions) == U and list(actions) == self.possible_agents:
                    return arr  # every agent, in order: the rows as they are
                A = np.zeros((U, adim))
                A[[self._index[a] for a in actions]] = arr
                return A
        A = np.zeros((U, adim))
        for agent, a in actions.items():
            i = self._check_agent(agent)
            if agent not in live:
                raise ValueError(
                    f"{agent}: got an action but the agent is done (terminated or "
                    "truncated); live agents: " + ", ".join(self.agents)
                )
            try:
                arr = np.asarray(a, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(
                    f"{agent}: action must be a numeric array of shape ({adim},), "
                    f"got {type(a).__name__}"
                ) from None
            if arr.shape != (adim,):
                raise ValueError(
                    f"{agent}: action has shape {arr.shape}, expected ({adim},)"
                )
            A[i] = arr
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing action for live agent(s) {missing}")
        return A  # finiteness: Engine.check_actions (its message names the uav)

    def step(self, actions: dict[str, Any]):
        """One agent step (``substeps`` physics substeps with the action held).

        Args:
            actions: ``{agent: array}`` for every live agent.

        Returns:
            ``(observations, rewards, terminations, truncations, infos)`` for the
            agents live at the start of the step.
        """
        if not self._was_reset:
            raise RuntimeError("step() called before reset()")
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset()")
        r = self.engine.step(self._stack_actions(actions))
        self._traj.append(self.sim.x[:, 0:3].copy())
        self._returns += r.rewards
        self._clipped_total += r.clipped
        ev = r.events
        t_now = float(self.sim.t[0])
        # whole columns to Python lists once (indexing numpy scalars per agent is
        # what cost most here)
        O = r.observations
        rw, te, tr = r.rewards.tolist(), r.terminated.tolist(), r.truncated.tolist()
        cr, ar = ev.crashed.tolist(), ev.arrived.tolist()
        sw = ev.waypoint_switched.tolist()
        kind = ev.collision_kind.tolist()
        act, rt = r.activity.tolist(), r.reward_terms.tolist()
        wp, cl = self.sim.wp_index.tolist(), r.clipped.tolist()
        ct = self._clipped_total.tolist()
        layers, names = self.layers, CRASH_NAMES
        obs, rewards, terms_d, truncs, infos = {}, {}, {}, {}, {}
        for a in self.agents:
            i = self._index[a]
            obs[a] = O[i]
            rewards[a] = rw[i]
            terms_d[a] = te[i]
            truncs[a] = tr[i]
            infos[a] = {
                "t": t_now,
                "events": {
                    "crashed": cr[i],
                    "collision": names.get(kind[i], "unknown"),
                    "arrived": ar[i],
                    "waypoint_switched": sw[i],
                },
                "activity": dict(zip(layers, act[i])),
                "reward_terms": dict(zip(REWARD_TERMS, rt[i])),
                "wp_index": wp[i],
                "clipped": cl[i],
                "clipped_total": ct[i],
            }
        self.agents = [a for a in self.agents if not (terms_d[a] or truncs[a])]
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms_d, truncs, infos

    # ------------------------------------------------------------------ observations
    def observe_all(self) -> NDArray:
        """(U, D) observations of every possible agent (dead ones frozen)."""
        return self.engine.observe()

    # ------------------------------------------------------------------ state
    def state(self) -> NDArray:
        """Global state for centralised critics, ``state_space`` shaped: per UAV
        ``[p_n 2^-10, v_n 2^-6, R_b^n[:, :2], w_nb^b, (p_wp - p_n) 2^-10, alive]``,
        then ``t / time_limit``."""
        from uav_subsume_env.rotations import quat_to_matrix

        if not self._was_reset:
            raise RuntimeError("state() called before reset()")
        sim, sc = self.sim, self.scenario
        x = sim.x
        R = quat_to_matrix(x[:, 6:10])
        per = np.concatenate(
            [
                x[:, 0:3] * 2.0**-10,
                sim.v_n * 2.0**-6,
                R[:, :, 0],
                R[:, :, 1],
                x[:, 10:13],
                (sim.p_wp_n - x[:, 0:3]) * 2.0**-10,
                sim.alive[:, None].astype(np.float64),
            ],
            axis=1,
        )
        s = np.concatenate([per.ravel(), [float(sim.t[0]) / sc.time_limit]])
        return s.astype(self.engine.obs_dtype)

    # ------------------------------------------------------------------ render
    def render(self) -> NDArray[np.uint8] | None:
        """``rgb_array``: an (H, W, 3) uint8 top view (like the paper's Fig. 2);
        ``human``: draws it in a matplotlib window and returns None."""
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn(
                "render() called without a render_mode; returning None"
            )
            return None
        from . import render as _r

        if not self._was_reset:
            raise RuntimeError("render() called before reset()")
        traj = np.stack(self._traj, axis=0)
        kw = {
            "world": self.world,
            "trajectories": traj,
            "waypoints": self.engine.waypoints,
            "alive": np.asarray(self.sim.alive),
            "crashed": np.asarray(self.sim.crashed),
            "names": self.possible_agents,
            "title": f"{self.scenario.name}  t = {float(self.sim.t[0]):.1f} s",
        }
        if self.render_mode == "rgb_array":
            return _r.top_view_rgb(**kw)
        self._fig = _r.top_view_human(self._fig, **kw)
        return None

    def close(self) -> None:
        """Close the render window, if any."""
        if self._fig is not None:
            from . import render as _r

            _r.close(self._fig)
            self._fig = None


def parallel_env(
    scenario: str | Scenario = "paper", render_mode: str | None = None, **overrides
) -> UavSubsumeParallelEnv:
    """The PettingZoo ``ParallelEnv`` for ``scenario`` with field ``overrides``."""
    return UavSubsumeParallelEnv(scenario, render_mode=render_mode, **overrides)


def raw_env(
    scenario: str | Scenario = "paper", render_mode: str | None = None, **overrides
):
    """The AEC form (``parallel_to_aec``), unwrapped."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(scenario, render_mode=render_mode, **overrides))


def env(
    scenario: str | Scenario = "paper", render_mode: str | None = None, **overrides
):
    """The AEC env with PettingZoo's standard ``OrderEnforcingWrapper`` (out-of-Box
    actions are clipped and counted by the env itself, as in the parallel form)."""
    from pettingzoo.utils import wrappers

    return wrappers.OrderEnforcingWrapper(
        raw_env(scenario, render_mode=render_mode, **overrides)
    )
