"""Shared builders for the open-loop guidance tests (synthetic inputs, no world)."""

from __future__ import annotations

import numpy as np

from uav_subsume_env.guidance import (
    CollisionLatch,
    GuidanceConfig,
    GuidanceInput,
    compose,
    initial_state,
    make_waypoints,
)
from uav_subsume_env.rotations import quat_conjugate, quat_multiply, quat_rotate

E1 = np.array([1.0, 0.0, 0.0])


def make_input(
    p_n,
    v_n,
    p_o_n=None,
    p_o_dot_n=None,
    is_uav=None,
    wind_n=None,
    dt=0.01,
    x_w_n=None,
    **kw,
) -> GuidanceInput:
    """A GuidanceInput from (n, 3) arrays; obstacles (n, K, 3) with ids 0..K-1."""
    p_n = np.atleast_2d(np.asarray(p_n, float))
    v_n = np.atleast_2d(np.asarray(v_n, float))
    n = p_n.shape[0]
    wind = np.zeros((n, 3)) if wind_n is None else np.broadcast_to(wind_n, (n, 3))
    vr = v_n - wind
    Va = np.linalg.norm(vr, axis=1)
    if x_w_n is None:
        x_w_n = vr / np.maximum(Va, 1e-12)[:, None]
    extra = {}
    if p_o_n is not None:
        p_o_n = np.asarray(p_o_n, float).reshape(n, -1, 3)
        K = p_o_n.shape[1]
        extra = dict(
            p_o_n=p_o_n,
            p_o_dot_n=np.zeros_like(p_o_n) if p_o_dot_n is None else p_o_dot_n,
            obstacle_id=np.tile(np.arange(K), (n, 1)),
            is_uav=np.zeros((n, K), bool) if is_uav is None else is_uav,
            valid=np.ones((n, K), bool),
        )
    extra.update(kw)
    return GuidanceInput(
        p_n, v_n, Va, np.asarray(x_w_n, float), dt, wind_n=wind, **extra
    )


def forced_state(n, layers, config, waypoints_n, coll_sign=None, ground=False):
    """A state with the collision latch on obstacle 0 (sign given) and/or ground on."""
    st = initial_state(
        n, layers, config, make_waypoints(n, waypoints_n, config, R_sw=1e-6)
    )
    if coll_sign is not None:
        st = st._replace(
            collision=CollisionLatch(
                np.zeros(n, np.int64),
                np.zeros(n, bool),
                np.broadcast_to(np.asarray(coll_sign, float), (n,)).copy(),
            )
        )
    if ground:
        st = st._replace(ground_active=np.ones(n, bool))
    return st


def run_compose(layers, inp, state, config=None, residuals=None):
    """compose() with a default config."""
    return compose(
        layers, inp, GuidanceConfig() if config is None else config, state, residuals
    )


def fd_rate(q_minus, q_plus, h):
    """Body-frame rate 2 vec(q* (x) q_dot) from a central difference over 2h."""
    q0 = 0.5 * (q_minus + q_plus)
    q0 = q0 / np.linalg.norm(q0, axis=-1, keepdims=True)
    q_dot = (q_plus - q_minus) / (2.0 * h)
    return 2.0 * quat_multiply(quat_conjugate(q0), q_dot)[..., 1:]


def x_axis(q):
    """x axis of the frame of q_na, in n."""
    return quat_rotate(q, E1)
