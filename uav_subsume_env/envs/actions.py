"""Action decoding: an agent's action vector to the simulator's command, all modes.

One place for what an action means (the env docstring's "Action Space"): its bounds
per mode, and its translation into what :meth:`~uav_subsume_env.envs.core.Simulator.run`
takes. Actions are (n, A) float64 arrays, one row per UAV, already clipped to the
bounds.

* ``residual``: ``3 R`` (+1 with ``residual_speed``) values in [-1, 1]: slot r's
  rotation vector ``a[3r:3r+3] * residual_max_angle`` [rad]; the optional last value
  times ``speed_offset_max`` is added to V_d [m/s].
* ``guidance``: 7 values in [-1, 1]: desired attitude ``q_nd = q_nw (x)
  exp(a[0:3] * guidance_max_angle)`` relative to the wind frame at the step start,
  rate feed-forward ``a[3:6] * guidance_max_rate`` [rad/s] (q_nd propagated with it
  over the substeps), airspeed offset ``a[6] * speed_offset_max`` [m/s].
* ``surfaces``: ``[delta_e, delta_a, delta_r]`` in ``[-delta_max, delta_max]`` rad and
  ``delta_t`` in [0, 1].

``effort`` is the squared norm of the normalised action (the reward term).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from uav_subsume_env.rotations import quat_from_rotvec, quat_multiply

__all__ = ["ACTION_MODES", "Command", "action_bounds", "decode", "residual_commands"]

FloatArray = NDArray[np.float64]

ACTION_MODES = ("residual", "guidance", "surfaces")


class Command(NamedTuple):
    """What :meth:`Simulator.run` gets for one agent step (``run_kwargs``) and the
    effort term (n,) of the actions it came from."""

    run_kwargs: dict[str, Any]
    effort: FloatArray


def action_bounds(
    mode: str, n_residual_slots: int, residual_speed: bool, delta_max: float
) -> tuple[FloatArray, FloatArray]:
    """(lo, hi) float64 bounds of one UAV's action in ``mode``."""
    if mode == "residual":
        adim = 3 * n_residual_slots + int(residual_speed)
        return -np.ones(adim), np.ones(adim)
    if mode == "guidance":
        return -np.ones(7), np.ones(7)
    if mode == "surfaces":
        dm = float(delta_max)
        return np.array([-dm, -dm, -dm, 0.0]), np.array([dm, dm, dm, 1.0])
    raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {mode!r}")


def residual_commands(
    A: FloatArray,
    n_slots: int,
    max_angle: float,
    Vd: float,
    speed_offset_max: float,
    residual_speed: bool,
) -> tuple[FloatArray, FloatArray | None, FloatArray]:
    """Residual-mode actions (n, 3 R [+1]) in [-1, 1] to simulator commands.

    Returns:
        ``residuals (n, R, 3)`` rotation vectors [rad] (``A * max_angle``; guidance
        clips the norm), ``Vd (n,)`` desired airspeed [m/s] or None without the speed
        offset, and ``effort (n,)`` the squared norm of the normalised action.
    """
    n = A.shape[0]
    res = A[:, : 3 * n_slots].reshape(n, n_slots, 3) * max_angle
    Vd_out = Vd + A[:, 3 * n_slots] * speed_offset_max if residual_speed else None
    return res, Vd_out, np.sum(A * A, axis=1)


def decode(
    scenario: Any,
    A: FloatArray,
    q_nw: FloatArray | None,
    n_residual_slots: int,
    delta_max: float,
    margins: tuple[float, float, float] | None,
) -> Command:
    """Clipped actions (n, A) of ``scenario.action_mode`` to a :class:`Command`.

    Args:
        scenario: the :class:`~uav_subsume_env.envs.scenario.Scenario` (scales).
        A: (n, A) actions within :func:`action_bounds`.
        q_nw: (n, 4) wind frames at the step start (``guidance`` mode; unused, and
            may be None, in the others).
        n_residual_slots: R.
        delta_max: surface limit [rad] (``surfaces`` effort scale).
        margins: the reward's (wall, AGL, separation) margins [m], passed on (None:
            no margin integral).
    """
    sc, mode = scenario, scenario.action_mode
    kw: dict[str, Any] = {"margins": margins}
    if mode == "residual":
        res, Vd, effort = residual_commands(
            A, n_residual_slots, sc.residual_max_angle, sc.Vd, sc.speed_offset_max,
            sc.residual_speed,
        )  # fmt: skip
        kw.update(residuals=res, Vd=Vd)
    elif mode == "guidance":
        q0 = quat_multiply(q_nw, quat_from_rotvec(A[:, 0:3] * sc.guidance_max_angle))
        w_cmd = A[:, 3:6] * sc.guidance_max_rate
        # q_nd carried along by its rate feed-forward over the substeps
        kw.update(
            q_cmd=(q0, w_cmd, np.zeros_like(w_cmd)),
            Vd=sc.Vd + A[:, 6] * sc.speed_offset_max,
            shadow=True,
            propagate=True,
        )
        effort = np.sum(A * A, axis=1)
    elif mode == "surfaces":
        scale = np.array([delta_max] * 3 + [1.0])
        effort = np.sum((A / scale) ** 2, axis=1)
        kw.update(surfaces=A, shadow=True)
    else:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {mode!r}")
    return Command(kw, effort)
