"""Registered layers for the user-layer tests (plain functions of the layer
signature; registered by :func:`register_test_layers`)."""

from __future__ import annotations

import math

from uav_subsume_env.guidance import register_layer, turn_to_k
from uav_subsume_env.guidance.layers import is_registered

#: the fixed direction of ``point_north_east`` (N, E, D), unnormalised
TARGET = (1.0, 1.0, -0.2)


def point_north_east(view, params, state, q_out, w_out):
    """Always active: the direction (1, 1, -0.2), whatever the layers below ask."""
    w_out[0], w_out[1], w_out[2] = TARGET
    turn_to_k(view.q_na, w_out, q_out)
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0
    return 1.0


def idle(view, params, state, q_out, w_out):
    """Never active, and leaves garbage in q_out (which must not matter)."""
    q_out[0] = math.nan
    return 0.0


def half_yaw(view, params, state, q_out, w_out):
    """A yaw of params[0] rad at activity params[1]; counts its calls in state[0]."""
    a = 0.5 * params[0]
    q_out[0], q_out[1], q_out[2], q_out[3] = math.cos(a), 0.0, 0.0, math.sin(a)
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.2
    state[0] += 1.0
    return params[1]


def nan_layer(view, params, state, q_out, w_out):
    """Active with a NaN rotation after its first call (must read as inactive)."""
    state[0] += 1.0
    if state[0] > 1.0:
        q_out[0] = math.nan
    else:
        q_out[0], q_out[1], q_out[2], q_out[3] = 1.0, 0.0, 0.0, 0.0
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0
    return 1.0


def chase_uav(view, params, state, q_out, w_out):
    """Adversary: turn toward the nearest other UAV of the env."""
    best, bd = -1, 1e300
    for j in range(view.p_u_n.shape[0]):
        if j == view.uav:
            continue
        d = 0.0
        for k in range(3):
            d += (view.p_u_n[j, k] - view.p_n[k]) ** 2
        if d < bd:
            best, bd = j, d
    if best < 0:
        return 0.0
    for k in range(3):
        w_out[k] = view.p_u_n[best, k] - view.p_n[k]
    turn_to_k(view.q_na, w_out, q_out)
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0
    return 1.0


def chase_building(view, params, state, q_out, w_out):
    """Adversary: turn (level) toward the first building the sensors hold."""
    for s in range(view.valid.shape[0]):
        if view.valid[s] and not view.is_uav[s]:
            for k in range(3):
                w_out[k] = view.p_o_n[s, k] - view.p_n[k]
            w_out[2] = 0.0
            turn_to_k(view.q_na, w_out, q_out)
            w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0
            return 1.0
    return 0.0


LAYERS = {
    "point_ne": (point_north_east, {}, 0),
    "idle": (idle, {}, 0),
    "half_yaw": (half_yaw, {"angle": 0.6, "activity": 0.5}, 1),
    "nan_layer": (nan_layer, {}, 1),
    "chase_uav": (chase_uav, {}, 0),
    "chase_building": (chase_building, {}, 0),
}


def register_test_layers() -> None:
    """Register every layer of :data:`LAYERS` (once)."""
    for name, (fn, params, size) in LAYERS.items():
        if not is_registered(name):
            register_layer(name, fn, params=params, state_size=size)


register_test_layers()
