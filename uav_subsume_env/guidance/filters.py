"""Second-order state-variable filter for rates and accelerations (PHYSICS.md §6.8).

Per component::

    x_f'' = omega_f^2 (u - x_f) - 2 zeta omega_f x_f'          (zeta = 1 by default)

so that ``x_f ~ u`` and ``x_f' ~ u'``. Two discretisations of one step of length dt:

* ``"exact"`` (default): the exact zero-order-hold solution,
  ``z+ = Phi z + Gamma u`` with ``Phi = expm(A dt)`` for
  ``A = [[0, 1], [-w^2, -2 zeta w]]`` (closed form, any zeta > 0).
  It is stable for every ``omega_f dt``.
* ``"semi_implicit"``: semi-implicit Euler, ``x_f'+ = x_f' + dt x_f''``, then
  ``x_f+ = x_f + dt x_f'+`` (as PROTO did; keep ``omega_f dt <= 0.2``).

The filter is batched over any leading shape; ``init`` marks entries that start fresh on
this step: they are set to ``x_f = u``, ``x_f' = 0`` (§6.8) instead of stepping.

Compiled kernels (``@kernel`` of :mod:`uav_subsume_env._jit`; per aircraft, allocate
nothing): ``filter_coefficients_k`` (the step's six coefficients), ``filter_update``
(one scalar filter) and ``filter_step_k`` (the m filters of one aircraft, in place).
The batched API below is a thin wrapper over one compiled loop.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import kernel, kernel_inline

__all__ = [
    "FilterState",
    "filter_coefficients",
    "filter_step",
    "StateVariableFilter",
    "filter_coefficients_k",
    "filter_update",
    "filter_step_k",
]

FloatArray = NDArray[np.float64]

_METHODS = ("exact", "semi_implicit")


class FilterState(NamedTuple):
    """State of a batch of second-order filters.

    Attributes:
        x: (..., m) filtered value.
        x_dot: (..., m) filtered derivative.
        init: (...) bool; True where the next step (re)initialises from its input.
    """

    x: FloatArray
    x_dot: FloatArray
    init: NDArray[np.bool_]

    @classmethod
    def zeros(cls, shape: tuple[int, ...], m: int) -> FilterState:
        """A fresh state of leading shape ``shape``, ``m`` components, all to init."""
        return cls(np.zeros(shape + (m,)), np.zeros(shape + (m,)), np.ones(shape, bool))


# --------------------------------------------------------------------------- kernels


@kernel_inline
def filter_coefficients_k(omega_f, dt, zeta, semi_implicit):
    """``(a, b, c, d, e, f)`` of one step (see :func:`filter_coefficients`); no checks.

    ``x+ = a x + b x' + e u``, ``x'+ = c x + d x' + f u``.
    """
    w = omega_f
    if semi_implicit:
        c = -dt * w * w
        d = 1.0 - 2.0 * zeta * w * dt
        f = dt * w * w
        # x+ = x + dt x'+
        return (1.0 + dt * c, dt * d, c, d, dt * f, f)
    # expm(M) for 2x2 M = A dt: exp(tr/2) [ch(s) I + sh(s)/s (M - tr/2 I)],
    # s^2 = (zeta^2 - 1) (w dt)^2.
    wt = w * dt
    half_tr = -zeta * wt
    s2 = (zeta * zeta - 1.0) * wt * wt
    if s2 > 1e-14:
        s = math.sqrt(s2)
        ch, shs = math.cosh(s), math.sinh(s) / s
    elif s2 < -1e-14:
        s = math.sqrt(-s2)
        ch, shs = math.cos(s), math.sin(s) / s
    else:  # critically damped limit
        ch, shs = 1.0, 1.0
    ex = math.exp(half_tr)
    # M - tr/2 I = [[zeta w dt, dt], [-w^2 dt, -zeta w dt]]
    a = ex * (ch + shs * zeta * wt)
    b = ex * shs * dt
    c = -ex * shs * w * w * dt
    d = ex * (ch - shs * zeta * wt)
    # ZOH input gain: a constant u has the fixed point (u, 0): Gamma = (I - Phi) e1.
    return (a, b, c, d, 1.0 - a, -c)


@kernel
def filter_update(x, x_dot, u, init, coef):
    """One step of one scalar filter: the new ``(x_f, x_f_dot)``; ``(u, 0)`` on init."""
    if init:
        return u, 0.0
    a, b, c, d, e, f = coef
    return a * x + b * x_dot + e * u, c * x + d * x_dot + f * u


@kernel_inline
def filter_step_k(x, x_dot, init, u, coef):
    """One step of the m filters of one aircraft, in place.

    Args:
        x, x_dot: (m,) state views, overwritten.
        init: bool, (re)initialise from u (the caller clears its flag).
        u: (m,) input.
        coef: :func:`filter_coefficients_k` of the step.
    """
    for j in range(x.shape[0]):
        x[j], x_dot[j] = filter_update(x[j], x_dot[j], u[j], init, coef)


@kernel
def _filter_loop(x, x_dot, init, u, coef):
    for r in range(x.shape[0]):
        filter_step_k(x[r], x_dot[r], init[r], u[r], coef)
        init[r] = False


# --------------------------------------------------------------------------- API


@functools.lru_cache(maxsize=256)
def filter_coefficients(
    omega_f: float, dt: float, zeta: float = 1.0, method: str = "exact"
) -> tuple[float, float, float, float, float, float]:
    """Coefficients of one step: ``x+ = a x + b x' + e u``, ``x'+ = c x + d x' + f u``.

    Args:
        omega_f: bandwidth [rad/s], > 0.
        dt: step [s], > 0.
        zeta: damping ratio, > 0.
        method: ``"exact"`` or ``"semi_implicit"``.

    Returns:
        ``(a, b, c, d, e, f)``.
    """
    if method not in _METHODS:
        raise ValueError(f"filter method must be one of {_METHODS}, got {method!r}")
    if not (omega_f > 0 and dt > 0 and zeta > 0):
        raise ValueError(
            f"need omega_f > 0, dt > 0, zeta > 0; got {omega_f}, {dt}, {zeta}"
        )
    coef = filter_coefficients_k(
        float(omega_f), float(dt), float(zeta), method == "semi_implicit"
    )
    return tuple(float(c) for c in coef)


def filter_step(
    state: FilterState,
    u: ArrayLike,
    dt: float,
    omega_f: float,
    zeta: float = 1.0,
    method: str = "exact",
) -> FilterState:
    """One filter step for the input ``u`` held over ``dt``.

    Entries with ``state.init`` are set to ``(u, 0)`` and their flag cleared.

    Args:
        state: current state, x and x_dot of shape (..., m).
        u: (..., m) input.
        dt: step [s].
        omega_f: bandwidth [rad/s].
        zeta: damping ratio.
        method: ``"exact"`` or ``"semi_implicit"``.

    Returns:
        The new state; ``x`` is the filtered value and ``x_dot`` its derivative.
    """
    coef = filter_coefficients(omega_f, dt, zeta, method)
    x0 = np.asarray(state.x, np.float64)
    shape = x0.shape
    m = shape[-1]
    x = np.array(x0, np.float64).reshape(-1, m)
    xd = np.array(np.broadcast_to(state.x_dot, shape), np.float64).reshape(-1, m)
    uu = np.array(np.broadcast_to(np.asarray(u, np.float64), shape)).reshape(-1, m)
    init = np.array(np.broadcast_to(state.init, shape[:-1]), bool).reshape(-1)
    _filter_loop(x, xd, init, uu, coef)
    return FilterState(x.reshape(shape), xd.reshape(shape), init.reshape(shape[:-1]))


class StateVariableFilter:
    """Stateful wrapper of :func:`filter_step` for a batch of shape ``(n, m)``.

    Args:
        n: number of aircraft.
        m: components per aircraft.
        omega_f: bandwidth [rad/s].
        zeta: damping ratio (1 = critically damped, §6.8).
        method: ``"exact"`` or ``"semi_implicit"``.
    """

    def __init__(
        self,
        n: int,
        m: int,
        omega_f: float,
        zeta: float = 1.0,
        method: str = "exact",
    ) -> None:
        filter_coefficients(omega_f, 1.0, zeta, method)  # validates
        self.omega_f, self.zeta, self.method = float(omega_f), float(zeta), method
        self.state = FilterState.zeros((n,), m)

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Mark aircraft (all, or where ``mask`` (n,) is True) to re-initialise."""
        init = self.state.init.copy()
        init[...] = True if mask is None else (init | np.asarray(mask, bool))
        self.state = self.state._replace(init=init)

    def __call__(self, u: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
        """Step with input ``u`` (n, m); returns ``(x_f, x_f_dot)``, each (n, m)."""
        self.state = filter_step(
            self.state, u, dt, self.omega_f, self.zeta, self.method
        )
        return self.state.x, self.state.x_dot
