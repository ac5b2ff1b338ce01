"""The paper's subsumption controller as a policy: ``act(observations) -> actions``.

It works from observations alone, in every action mode:

* ``residual``: zeros (the env itself runs the baseline, so zero is the baseline);
* ``guidance``: the baseline reference read from the observation
  (``baseline_attitude``, ``baseline_rate``, ``baseline_speed``), normalised;
* ``surfaces``: its own :class:`~uav_subsume_env.guidance.SubsumptionGuidance`,
  :class:`~uav_subsume_env.guidance.ReferenceGovernor` and
  :class:`~uav_subsume_env.dynamics.autopilot.Autopilot` instances, fed from the
  ``onboard_*``, ``flight_plan``, ``wind`` and ``controls`` slices (the INS state, the
  obstacle returns exactly as the env's guidance sees them, the flight plan, the wind
  and the reset throttle). With ``obs_dtype="float64"`` and ``agent_dt == physics_dt``
  every input is bit-identical to the env's own inner loop (all observation scales are
  powers of two), so the trajectories equal the env's residual-mode baseline **bit for
  bit** (tested). With float32 observations or held controls (``agent_dt >
  physics_dt``) it flies the same controller on rounded / sampled inputs.

Its controller states reset per agent when that agent's ``time`` slice is 0 (a new
episode), or with :meth:`SubsumptionPolicy.reset`. The policy reads the env's
*configuration* once (:meth:`SubsumptionPolicy.for_env`: layout, layers, gains, dt),
never its state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["SubsumptionPolicy"]

_S_POS, _S_VEL, _S_WIND = 2.0**-10, 2.0**-6, 2.0**-4


class SubsumptionPolicy:
    """Baseline policy for a :class:`~uav_subsume_env.envs.UavSubsumeParallelEnv`.

    Args:
        layout: the env's :class:`~uav_subsume_env.envs.ObservationLayout`.
        agents: all possible agent names, in env order.
        action_mode: ``"residual"``, ``"guidance"`` or ``"surfaces"``.
        action_dim: action length (residual mode).
        layers: guidance layer names (surfaces mode).
        guidance_config: the env's ``GuidanceConfig`` (surfaces mode).
        dt: control period of the policy [s] (the env's ``agent_dt``).
        airframe, autopilot_gains: as in the env (surfaces mode).
        guidance_max_angle, guidance_max_rate, speed_offset_max: the env's action
            scales (guidance mode).
        action_dtype: dtype of the returned actions (float64 keeps surfaces exact).
    """

    def __init__(
        self,
        layout: Any,
        agents: Sequence[str],
        action_mode: str = "residual",
        *,
        action_dim: int = 3,
        layers: Sequence[str] = ("waypoint", "collision", "uav", "ground", "wind"),
        guidance_config: Any = None,
        dt: float = 0.1,
        airframe: Any = None,
        autopilot_gains: Any = None,
        guidance_max_angle: float = np.pi,
        guidance_max_rate: float = 2.0,
        speed_offset_max: float = 10.0,
        action_dtype: Any = np.float64,
    ) -> None:
        if action_mode not in ("residual", "guidance", "surfaces"):
            raise ValueError(
                f"action_mode {action_mode!r} is unknown; allowed: 'residual', "
                "'guidance', 'surfaces'"
            )
        self.layout = layout
        self.agents = list(agents)
        self._index = {a: i for i, a in enumerate(self.agents)}
        self.action_mode = action_mode
        self.action_dim = int(action_dim)
        self.layers = tuple(layers)
        self.dt = float(dt)
        self.guidance_max_angle = float(guidance_max_angle)
        self.guidance_max_rate = float(guidance_max_rate)
        self.speed_offset_max = float(speed_offset_max)
        self.action_dtype = np.dtype(action_dtype)
        self._gcfg = guidance_config
        self._af = airframe
        self._gains = autopilot_gains
        self._ctrl = None  # (guidance, governor, autopilot), built on first use
        self._last: NDArray | None = None

    @classmethod
    def for_env(cls, env: Any, **kw: Any) -> SubsumptionPolicy:
        """A policy configured from an env's public configuration (not its state)."""
        e = env.unwrapped if hasattr(env, "unwrapped") else env
        e = getattr(e, "par", e)  # the single-agent view wraps a parallel env
        sc = e.scenario
        args = dict(
            action_dim=e.action_space(e.possible_agents[0]).shape[0],
            layers=e.layers,
            guidance_config=e.sim_config.guidance,
            dt=sc.agent_dt,
            airframe=e.sim_config.airframe,
            autopilot_gains=e.sim_config.autopilot,
            guidance_max_angle=sc.guidance_max_angle,
            guidance_max_rate=sc.guidance_max_rate,
            speed_offset_max=sc.speed_offset_max,
        )
        args.update(kw)
        return cls(e.layout, e.possible_agents, sc.action_mode, **args)

    # ------------------------------------------------------------------ API
    def reset(self) -> None:
        """Forget controller states (they also reset per agent at ``time == 0``)."""
        self._ctrl = None
        self._last = None

    def act(self, observations: Mapping[str, NDArray]) -> dict[str, NDArray]:
        """Actions for the agents in ``observations`` (``{agent: obs}``, each of
        shape ``(layout.size,)``); a ValueError names an unknown agent or a wrong or
        non-finite observation."""
        if not isinstance(observations, Mapping):
            raise ValueError(
                "observations must be a dict {agent: observation}, got "
                f"{type(observations).__name__}"
            )
        D = self.layout.size
        for a, o in observations.items():
            if a not in self._index:
                raise ValueError(f"unknown agent {a!r} for this policy")
            o = np.asarray(o)
            if o.shape != (D,):
                raise ValueError(
                    f"{a}: observation has shape {o.shape}, expected ({D},)"
                )
            if not np.all(np.isfinite(o)):
                raise ValueError(f"{a}: observation has non-finite values")
        if self.action_mode == "residual":
            return {
                a: np.zeros(self.action_dim, self.action_dtype) for a in observations
            }
        if self.action_mode == "guidance":
            return self._guidance(observations)
        return self._surfaces(observations)

    __call__ = act

    # ------------------------------------------------------------------ guidance
    def _guidance(self, observations: Mapping[str, NDArray]) -> dict[str, NDArray]:
        L = self.layout
        out = {}
        Vd = self._gcfg.Vd if self._gcfg is not None else 50.0
        for a, o in observations.items():
            r = L.get(o, "baseline_attitude") / self.guidance_max_angle
            w = L.get(o, "baseline_rate") / self.guidance_max_rate
            v = (L.get(o, "baseline_speed") - Vd) / self.speed_offset_max
            act = np.clip(np.concatenate([r, w, v]), -1.0, 1.0)
            out[a] = act.astype(self.action_dtype)
        return out

    # ------------------------------------------------------------------ surfaces
    def _controllers(self, n: int):
        from uav_subsume_env.dynamics.airframe import AEROSONDE_50
        from uav_subsume_env.dynamics.autopilot import Autopilot
        from uav_subsume_env.guidance import (
            GuidanceConfig,
            ReferenceGovernor,
            SubsumptionGuidance,
        )

        cfg = self._gcfg if self._gcfg is not None else GuidanceConfig()
        af = self._af if self._af is not None else AEROSONDE_50
        return (
            SubsumptionGuidance(cfg, n, self.layers),
            ReferenceGovernor(cfg, n),
            Autopilot(af, n, self._gains),
        )

    def _surfaces(self, observations: Mapping[str, NDArray]) -> dict[str, NDArray]:
        from uav_subsume_env.guidance import GuidanceInput

        L, n = self.layout, len(self.agents)
        D = L.size
        if self._last is None:
            self._last = np.zeros((n, D))
        rows = np.array([self._index[a] for a in observations], np.int64)
        O = self._last
        for a, o in observations.items():
            O[self._index[a]] = np.asarray(o, np.float64)  # stale rows for dead agents
        # one batch over all possible agents in env order (same SIMD lanes as the env)
        g = {f.name: L.get(O, f.name, physical=False) for f in L.fields}
        fresh = np.zeros(n, bool)
        fresh[rows] = g["time"][rows, 0] == 0.0
        if self._ctrl is None:
            self._ctrl = self._controllers(n)
            fresh[:] = True
        guid, gov, ap = self._ctrl
        if fresh.any():
            plan = g["flight_plan"]  # (n, W, 4)
            wp = plan[..., 0:3] / _S_POS
            r = plan[..., 3] / _S_POS
            count = np.sum(r > 0, axis=1)
            r = np.where(r > 0, r, 1.0)
            mask = None if fresh.all() else fresh
            guid.set_waypoints(wp, R_sw=r, count=count, mask=mask)
            guid.reset(mask)
            gov.reset(mask)
            ap.reset(mask, delta_t=g["controls"][:, 3])
        st = g["onboard_state"]
        x = np.concatenate(
            [st[:, 0:3] / _S_POS, st[:, 3:6] / _S_VEL, st[:, 6:10], st[:, 10:13]],
            axis=1,
        )
        air = g["onboard_air"]
        ob = g["onboard_obstacles"]  # (n, K, 11)
        gr = g["onboard_ground"]
        wind_n = g["wind"] / _S_WIND
        inp = GuidanceInput(
            p_n=x[:, 0:3],
            v_n=g["velocity"] / _S_VEL,
            Va=g["airspeed"][:, 0] / _S_VEL,
            x_w_n=air[:, 3:6],
            dt=self.dt,
            wind_n=wind_n,
            vr_n=air[:, 0:3] / _S_VEL,
            p_o_n=ob[..., 0:3] / _S_POS,
            p_o_dot_n=ob[..., 3:6] / _S_VEL,
            obstacle_id=ob[..., 6].astype(np.int64),
            is_uav=ob[..., 7] > 0.5,
            valid=ob[..., 8] > 0.5,
            in_box=ob[..., 9] > 0.5,
            roof_D=ob[..., 10] / _S_POS,
            p_g_n=gr[:, 0:3] / _S_POS,
            p_g_dot_n=gr[:, 3:6] / _S_VEL,
        )
        out = guid(inp)
        ref = gov(out, inp)
        delta = ap(x, wind_n, ref.q_nr, ref.w_nr_r, ref.w_nr_r_dot, out.Vd, self.dt)
        return {
            a: delta[self._index[a]].astype(self.action_dtype) for a in observations
        }
