"""Mean wind plus MIL-F-8785C Dryden turbulence, batched over aircraft (PHYSICS.md §4).

Frames. The gust components ``u_g, v_g, w_g`` live in the *gust frame* g: a horizontal
frame whose x axis (u) points along ``config.component_heading`` (by default along the
horizontal mean wind, north when that is zero), y (v) 90° clockwise from it and z (w)
down. ``R_g_n`` (paper R_g^n) rotates g into NED, so the total wind is
``wind_n = mean_wind_n + R_g_n @ [u_g, v_g, w_g]`` (§4.5). The same frame is used at
every altitude, so there is no switch of frame at 2000 ft (a deliberate deviation from
Simulink, §4.2).

Filters (§4.1, unit-intensity white noise)::

    H_u(s) = sigma_u sqrt(2 L_u / V) / (1 + T_u s)                      T = L / V
    H_v(s) = sigma_v sqrt(L_v / V) (1 + sqrt(3) T_v s) / (1 + T_v s)^2  (w alike)

Discretisation is exact (§4.4): ``x_{k+1} = Phi x_k + chol(Q_d) n_k`` with
``Phi = e^{A dt}`` and ``Q_d`` the Van Loan covariance, in closed form here: the u
filter is an Ornstein-Uhlenbeck step and the v, w filters have a double pole, for which
``e^{At} = e^{-t/T} (I + t (A + I/T))``. Sample statistics therefore do not depend on
``dt``.

Internally each filter state is kept in *normalised* coordinates ``z = D^{-1} x``,
``D D^T = P`` the stationary covariance (``P = T/2`` for u, ``diag(T^3/4, T/4)`` for v
and w), so ``z`` is stationary N(0, I) whatever L and V are. The transition then
depends only on ``a = V dt / L``::

    u:    z <- e^{-a} z + sqrt(1 - e^{-2a}) n
    v, w: z <- e^{-a} [[1 + a, a], [-a, 1 - a]] z + chol(I - Phi_z Phi_z^T) n
    output: u_g = sigma_u z_u,  v_g = (sigma_v / 2) (z_v1 + sqrt(3) z_v2)

When V or h (hence L and sigma) change, the normalised state is kept, so the process
stays exactly stationary with the new parameters (no variance transient after a climb).

Randomness (ARCHITECTURE.md "Randomness"): one ``numpy.random.Generator`` per aircraft.
Aircraft i consumes exactly 5 standard normals per step and 5 per reset from its own
stream, in order; its wind never depends on the batch size or on the noise block size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DrydenConfig",
    "DrydenParams",
    "DRYDEN_SIMULINK",
    "DRYDEN_BEARD_LIGHT_LOW",
    "DRYDEN_OFF",
    "DRYDEN_PRESETS",
    "POE_LEVELS",
    "dryden_parameters",
    "forming_filter",
    "ou_discrete",
    "double_pole_discrete",
    "double_pole_stationary",
    "Wind",
]

FloatArray = NDArray[np.float64]

FT = 0.3048  # m per ft
_SQRT3 = math.sqrt(3.0)

# MIL-F-8785C Fig. 7, high-altitude intensity against altitude (ft, ft/s) [S11].
_POE_ALT_FT = np.array(
    [500, 1750, 3750, 7500, 15000, 25000, 35000, 45000, 55000, 65000, 75000, 80000],
    dtype=np.float64,
)
_POE_SIGMA_FTS = {
    "light": np.array([6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0, 0, 0, 0, 0], dtype=float),
    "moderate": np.array(
        [8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0, 0, 0], dtype=float
    ),
    "severe": np.array(
        [15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1],
        dtype=float,
    ),
}
#: Probability-of-exceedance levels and their MIL-F-8785C probabilities.
POE_LEVELS = {"light": 1e-2, "moderate": 1e-3, "severe": 1e-5}
_BLENDS = ("parameters",)


@dataclass(frozen=True, slots=True)
class DrydenConfig:
    """Dryden turbulence settings (SI units; PHYSICS.md §4.2, §4.6).

    Two ways to set the parameters:

    * MIL-F-8785C altitude model (``scale_lengths = intensities = None``): low altitude
      from ``W6``, high altitude from the ``poe`` table and ``L_high``, parameters
      blended linearly between 1000 and 2000 ft.
    * Fixed parameters: ``scale_lengths = (L_u, L_v, L_w)`` and ``intensities =
      (sigma_u, sigma_v, sigma_w)`` (both or neither), independent of altitude, as in
      Beard & McLain Table 4.1. ``W6``, ``poe`` and ``L_high`` are then unused.

    Attributes:
        turbulence: False gives the mean wind only (no random numbers are drawn).
        W6: wind speed at 6 m (20 ft), m/s; sets sigma_w = 0.1 W6 near the ground.
        poe: probability of exceedance of the high-altitude intensity: "light" (1e-2),
            "moderate" (1e-3) or "severe" (1e-5).
        L_high: scale length at medium/high altitude (above 2000 ft), m.
        blend: how 1000-2000 ft is bridged. Only "parameters" (linear in L and sigma,
            as JSBSim/Gazebo do) is implemented; Simulink blends the outputs.
        component_heading: heading of the gust u axis, rad clockwise from north; None
            aligns it with the horizontal mean wind (north when that is zero).
        h_min: altitudes below this are clipped to it (10 ft), m.
        scale_lengths: fixed (L_u, L_v, L_w), m, or None for the altitude model.
        intensities: fixed (sigma_u, sigma_v, sigma_w), m/s, or None.
        recompute_tol: the filter coefficients of an aircraft are recomputed when its
            airspeed or altitude has moved by more than this fraction since the last
            recomputation (0: whenever they change at all).
    """

    turbulence: bool = True
    W6: float = 15.0  # m/s
    poe: str = "light"
    L_high: float = 533.4  # m
    blend: str = "parameters"
    component_heading: float | None = None  # rad, clockwise from north
    h_min: float = 10.0 * FT  # m
    scale_lengths: tuple[float, float, float] | None = None  # m
    intensities: tuple[float, float, float] | None = None  # m/s
    recompute_tol: float = 0.01

    def __post_init__(self) -> None:
        """Validate the settings; raise ValueError saying what is allowed."""
        if self.poe not in POE_LEVELS:
            raise ValueError(
                f"poe={self.poe!r} is not a MIL-F-8785C level; "
                f"expected one of {sorted(POE_LEVELS)}"
            )
        if self.blend not in _BLENDS:
            raise ValueError(
                f"blend={self.blend!r} is not implemented; expected one of {_BLENDS} "
                "(Simulink's output blend is a documented deviation, PHYSICS.md §4.2)"
            )
        if not (math.isfinite(self.W6) and self.W6 >= 0.0):
            raise ValueError(f"W6={self.W6} m/s must be finite and >= 0")
        if not (math.isfinite(self.L_high) and self.L_high > 0.0):
            raise ValueError(f"L_high={self.L_high} m must be finite and > 0")
        if not (math.isfinite(self.h_min) and self.h_min > 0.0):
            raise ValueError(f"h_min={self.h_min} m must be finite and > 0")
        if not (math.isfinite(self.recompute_tol) and 0.0 <= self.recompute_tol < 1.0):
            raise ValueError(f"recompute_tol={self.recompute_tol} must be in [0, 1)")
        if self.component_heading is not None and not math.isfinite(
            self.component_heading
        ):
            raise ValueError(
                f"component_heading={self.component_heading} rad must be finite or None"
            )
        if (self.scale_lengths is None) != (self.intensities is None):
            raise ValueError(
                "scale_lengths and intensities must be given together (fixed "
                "parameters) or both be None (MIL-F-8785C altitude model)"
            )
        if self.scale_lengths is not None:
            for name, vals, lo in (
                ("scale_lengths", self.scale_lengths, 0.0),
                ("intensities", self.intensities, -1.0),
            ):
                if len(vals) != 3:
                    raise ValueError(f"{name} needs 3 entries (u, v, w), got {vals}")
                if not all(math.isfinite(v) and v > lo for v in vals):
                    raise ValueError(
                        f"{name}={vals} must be finite and "
                        + ("> 0" if lo == 0.0 else ">= 0")
                    )
            object.__setattr__(
                self, "scale_lengths", tuple(float(v) for v in self.scale_lengths)
            )
            object.__setattr__(
                self, "intensities", tuple(float(v) for v in self.intensities)
            )

    @property
    def fixed(self) -> bool:
        """True when the parameters do not depend on altitude."""
        return self.scale_lengths is not None

    @property
    def sigma_low(self) -> float:
        """Low-altitude vertical intensity sigma_w = 0.1 W6 (W20), m/s."""
        return 0.1 * self.W6


#: "The default settings as in Simulink" (PHYSICS.md §4.6): W6 = 15 m/s, light POE.
DRYDEN_SIMULINK = DrydenConfig()
#: Beard & McLain Table 4.1, light turbulence at low altitude (fixed parameters) [S5].
DRYDEN_BEARD_LIGHT_LOW = DrydenConfig(
    scale_lengths=(200.0, 200.0, 50.0), intensities=(1.06, 1.06, 0.7)
)
#: Mean wind only.
DRYDEN_OFF = DrydenConfig(turbulence=False)
DRYDEN_PRESETS = {
    "simulink": DRYDEN_SIMULINK,
    "beard_light_low": DRYDEN_BEARD_LIGHT_LOW,
    "off": DRYDEN_OFF,
}


class DrydenParams(NamedTuple):
    """Dryden scale lengths (m) and intensities (m/s), each shaped like the altitude."""

    L_u: FloatArray
    L_v: FloatArray
    L_w: FloatArray
    sigma_u: FloatArray
    sigma_v: FloatArray
    sigma_w: FloatArray


def dryden_parameters(h: ArrayLike, config: DrydenConfig) -> DrydenParams:
    """Scale lengths and intensities against altitude (PHYSICS.md §4.2, table §4.3).

    Args:
        h: (...) altitude above ground, m (clipped below at ``config.h_min``).
        config: turbulence settings.

    Returns:
        DrydenParams of (...) arrays: L_u, L_v, L_w in m, sigma_u, sigma_v, sigma_w in
        m/s.
    """
    h = np.asarray(h, dtype=np.float64)
    if config.fixed:
        L, s = config.scale_lengths, config.intensities
        return DrydenParams(*(np.full(h.shape, v) for v in (*L, *s)))
    h_ft = np.maximum(h, config.h_min) / FT
    sig_low = config.sigma_low
    # low altitude, h <= 1000 ft (formulas in ft)
    h_lo = np.minimum(h_ft, 1000.0)
    d = 0.177 + 0.000823 * h_lo
    L_uv_lo = h_lo / d**1.2 * FT
    L_w_lo = h_lo * FT
    sig_uv_lo = sig_low / d**0.4
    # 1000 < h < 2000 ft: blend the parameters; above: isotropic, sigma from Fig. 7
    table = _POE_SIGMA_FTS[config.poe]
    sig_2000 = float(np.interp(2000.0, _POE_ALT_FT, table)) * FT
    t = np.clip((h_ft - 1000.0) / 1000.0, 0.0, 1.0)
    L_mid = (1000.0 * FT) + t * (config.L_high - 1000.0 * FT)
    sig_mid = sig_low + t * (sig_2000 - sig_low)
    sig_hi = np.interp(h_ft, _POE_ALT_FT, table) * FT
    low = h_ft <= 1000.0
    high = h_ft >= 2000.0
    L_uv = np.where(low, L_uv_lo, L_mid)
    L_w = np.where(low, L_w_lo, L_mid)
    sig_mid = np.where(high, sig_hi, sig_mid)
    sig_uv = np.where(low, sig_uv_lo, sig_mid)
    sig_w = np.where(low, sig_low, sig_mid)
    return DrydenParams(L_uv, L_uv.copy(), L_w, sig_uv, sig_uv.copy(), sig_w)


def forming_filter(
    L: float, sigma: float, Va: float, axis: str
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Continuous state-space form (A, B, C) of one Dryden filter (PHYSICS.md §4.4).

    Driven by unit-intensity white noise, E[n(t) n(t + tau)] = delta(tau).

    Args:
        L: scale length, m.
        sigma: intensity, m/s.
        Va: airspeed, m/s (> 0).
        axis: "u" (first order) or "v"/"w" (double pole).

    Returns:
        A (k, k), B (k, 1), C (1, k) with k = 1 for "u" and 2 for "v", "w".
    """
    T = L / Va
    if axis == "u":
        C = sigma * math.sqrt(2.0 * L / Va) / T
        return np.array([[-1.0 / T]]), np.array([[1.0]]), np.array([[C]])
    if axis in ("v", "w"):
        K = sigma * math.sqrt(L / Va)
        A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
        return A, np.array([[0.0], [1.0]]), np.array([[K / T**2, _SQRT3 * K / T]])
    raise ValueError(f"axis={axis!r}; expected 'u', 'v' or 'w'")


def ou_discrete(T: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact discretisation of the first-order filter A = -1/T, B = 1.

    Args:
        T: (...) time constant L/V, s.
        dt: step, s.

    Returns:
        phi (...) = e^{-dt/T} and q (...) = (T/2)(1 - e^{-2 dt/T}), the discrete
        process variance (stationary variance T/2).
    """
    T = np.asarray(T, dtype=np.float64)
    a = dt / T
    return np.exp(-a), 0.5 * T * -np.expm1(-2.0 * a)


def _double_pole_q(b: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Normalised process covariance I - Phi_z Phi_z^T entries for b = 2 dt / T."""
    eb = np.exp(-b)
    # q11 = 1 - e^{-b}(1 + b + b^2/2) = e^{-b} sum_{k>=3} b^k/k! cancels for small b,
    # so use the series there (terms to b^7: relative error < 5e-13 for b < 0.02;
    # the direct form's absolute error ~1e-16 is what matters above that).
    series = (b * b * b / 6.0) * (
        1.0 + b * (0.25 + b * (0.05 + b * (1 / 120 + b / 840)))
    )
    q11 = np.where(b < 0.02, eb * series, 1.0 - eb * (1.0 + b + 0.5 * b * b))
    q12 = 0.5 * b * b * eb
    q22 = q11 + 2.0 * b * eb
    return q11, q12, q22


def double_pole_discrete(T: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact discretisation of the v/w filter A = [[0, 1], [-1/T^2, -2/T]], B = [0; 1].

    Closed form for the double pole: Phi = e^{-a} [[1 + a, dt], [-dt/T^2, 1 - a]] with
    a = dt/T, and Q_d = D Q_z D with D = diag(T^{3/2}/2, T^{1/2}/2), Q_z = I - Phi_z
    Phi_z^T, Phi_z = e^{-a} [[1 + a, a], [-a, 1 - a]]. Equal to Van Loan's result.

    Args:
        T: (...) time constant L/V, s.
        dt: step, s.

    Returns:
        Phi (..., 2, 2) and Q_d (..., 2, 2).
    """
    T = np.asarray(T, dtype=np.float64)
    a = dt / T
    e = np.exp(-a)
    Phi = np.empty(T.shape + (2, 2))
    Phi[..., 0, 0] = e * (1.0 + a)
    Phi[..., 0, 1] = e * dt
    Phi[..., 1, 0] = -e * dt / T**2
    Phi[..., 1, 1] = e * (1.0 - a)
    q11, q12, q22 = _double_pole_q(2.0 * a)
    Q = np.empty(T.shape + (2, 2))
    Q[..., 0, 0] = 0.25 * T**3 * q11
    Q[..., 0, 1] = Q[..., 1, 0] = 0.25 * T**2 * q12
    Q[..., 1, 1] = 0.25 * T * q22
    return Phi, Q


def double_pole_stationary(T: ArrayLike) -> FloatArray:
    """Stationary covariance P = diag(T^3/4, T/4) of the v/w filter, (..., 2, 2)."""
    T = np.asarray(T, dtype=np.float64)
    P = np.zeros(T.shape + (2, 2))
    P[..., 0, 0] = 0.25 * T**3
    P[..., 1, 1] = 0.25 * T
    return P


def _double_pole_normalized(a: FloatArray) -> tuple[FloatArray, ...]:
    """Normalised v/w transition for a = V dt / L.

    Returns:
        (p11, p12, p21, p22, l11, l21, l22): Phi_z = [[p11, p12], [p21, p22]] and the
        lower Cholesky factor [[l11, 0], [l21, l22]] of I - Phi_z Phi_z^T.
    """
    e = np.exp(-a)
    ea = e * a
    q11, q12, q22 = _double_pole_q(2.0 * a)
    l11 = np.sqrt(q11)
    l21 = q12 / np.maximum(l11, 1e-300)
    l22 = np.sqrt(np.maximum(q22 - l21 * l21, 0.0))
    return e + ea, ea, -ea, e - ea, l11, l21, l22


# Row order of the normalised state z and of the noise n, per aircraft:
# [u, v1, w1, v2, w2] (v1, w1: first states of the v, w filters; v2, w2: second).
_NS = 5
# Flat rows (row * 10 + col) of the nonzero transition entries in M (5, 10): the u OU
# step (z_u, n_u), then for (v, w): p11, p12, p21, p22 on the state columns and l11,
# l21, l22 on the noise columns, rows (v1, w1) = (1, 2) and (v2, w2) = (3, 4).
_M_ROWS = np.array([0, 5, 11, 22, 13, 24, 31, 42, 33, 44, 16, 27, 36, 47, 38, 49])


def _apply_H(H: FloatArray, z: FloatArray) -> FloatArray:
    """gust (3, k) = H (3, 5, k) @ z (5, k), written out elementwise (batch-stable)."""
    north = H[0, 0] * z[0] + H[0, 1] * z[1] + H[0, 3] * z[3]
    east = H[1, 0] * z[0] + H[1, 1] * z[1] + H[1, 3] * z[3]
    return np.stack((north, east, H[2, 2] * z[2] + H[2, 4] * z[4]))


class Wind:
    """Mean wind plus Dryden turbulence for n aircraft, one random stream each.

    Each step costs about ten numpy calls whatever n is; the parameters and filter
    coefficients of an aircraft are recomputed only when its altitude or airspeed has
    moved by more than ``config.recompute_tol`` (or dt changes). Normal deviates are
    drawn ahead in blocks of ``block`` steps per aircraft; the block size does not
    change the results.

    Args:
        n: number of aircraft.
        mean_wind_n: (3,) or (n, 3) mean wind in NED, m/s.
        config: turbulence settings (default ``DRYDEN_SIMULINK``).
        rngs: a sequence of n ``numpy.random.Generator`` (aircraft i uses ``rngs[i]``
            only, so its wind does not depend on the batch), or a single Generator
            shared by the batch (then every aircraft's wind depends on n).
        block: steps of noise drawn ahead per refill.

    Example:
        >>> import numpy as np
        >>> seeds = np.random.SeedSequence(1).spawn(2)
        >>> rngs = [np.random.default_rng(s) for s in seeds]
        >>> wind = Wind(2, [10.0, 0.0, 0.0], DRYDEN_SIMULINK, rngs)
        >>> wind.reset(h=[40.0, 40.0], Va=[50.0, 50.0]).shape
        (2, 3)
        >>> wind.step(0.01, np.full(2, 40.0), np.full(2, 50.0)).shape
        (2, 3)
    """

    def __init__(
        self,
        n: int,
        mean_wind_n: ArrayLike,
        config: DrydenConfig | None = None,
        rngs: Sequence[np.random.Generator] | np.random.Generator | None = None,
        *,
        block: int = 128,
    ) -> None:
        """Build the batch; call ``reset`` before ``step``."""
        if int(n) != n or n < 1:
            raise ValueError(f"n={n} must be a positive integer")
        n = int(n)
        if int(block) != block or block < 1:
            raise ValueError(f"block={block} must be a positive integer")
        self._n = n
        self._config = DRYDEN_SIMULINK if config is None else config
        self._block_len = int(block)
        if isinstance(rngs, np.random.Generator):
            self._rngs: list[np.random.Generator] | None = None
            self._rng_shared: np.random.Generator | None = rngs
        elif rngs is None:
            if self._config.turbulence:
                raise ValueError("rngs is required when config.turbulence is True")
            self._rngs, self._rng_shared = None, None
        else:
            rngs = list(rngs)
            if len(rngs) != n:
                raise ValueError(f"rngs has {len(rngs)} generators, expected n={n}")
            for i, g in enumerate(rngs):
                if not isinstance(g, np.random.Generator):
                    raise ValueError(
                        f"rngs[{i}] is {type(g).__name__}, expected numpy Generator"
                    )
            self._rngs, self._rng_shared = rngs, None

        # The einsum arrays have m = max(n, 2) columns (a zero dummy column when
        # n == 1): with a single column einsum switches to a dot kernel that sums in
        # another order, and aircraft i would not give the same bits alone as in a
        # batch. For m >= 2 it sums over the short axis in order, elementwise.
        m = self._m = max(n, 2)
        self._is_reset = False
        self._mean_n = np.zeros((n, 3))
        self._R = np.zeros((2, m))  # (cos, sin) of the gust-frame heading
        self._R[0] = 1.0
        self._set_mean(mean_wind_n, np.arange(n))

        self._X = np.zeros((2 * _NS, m))  # [z (5); noise (5)] per aircraft column
        self._MH = np.zeros((_NS + 3, 2 * _NS, m))  # [z_next; gust_n] = MH @ X
        self._MH_new = np.zeros_like(self._MH)  # rebuild buffer (zeros stay zero)
        self._H = np.zeros((3, _NS, m))  # gust_n = H @ z, in use
        self._H_new = np.zeros((3, _NS, m))  # rebuild buffer
        self._Y = np.zeros((_NS + 3, m))
        # parameters in use, L_u, L_v, L_w, sigma_u, v, w (real columns NaN until set)
        self._params = np.stack(dryden_parameters(np.ones(m), self._config))
        self._params[:, :n] = np.nan
        self._ref = np.full((2, n), np.nan)  # h, Va at the last recomputation
        self._thr = np.full((2, n), -1.0)  # recompute when |dev| > thr (-1: force)
        self._dev = np.zeros((2, n))
        self._stale = np.zeros((2, n), dtype=bool)
        self._stale_m = np.zeros((2, m), dtype=bool)  # stale: any, altitude
        self._hV = np.zeros((2, m))  # h, Va of the rebuild (dummy: 1, 0)
        self._hV[0] = 1.0
        self._dt: float | None = None
        self._noise = np.zeros((m, self._block_len, _NS))  # [aircraft, step, 5]
        self._k = self._block_len  # next row of _noise to use; == block: refill

    # ------------------------------------------------------------------ accessors
    @property
    def n(self) -> int:
        """Number of aircraft."""
        return self._n

    @property
    def config(self) -> DrydenConfig:
        """Turbulence settings."""
        return self._config

    @property
    def mean_wind_n(self) -> FloatArray:
        """(n, 3) mean wind in NED, m/s (copy)."""
        return self._mean_n.copy()

    @property
    def gust_n(self) -> FloatArray:
        """(n, 3) turbulence part of the current wind in NED, m/s (copy)."""
        return self._Y[_NS:, : self._n].T.copy()

    @property
    def wind_n(self) -> FloatArray:
        """(n, 3) current total wind in NED, m/s (new array)."""
        return np.add(self._mean_n, self._Y[_NS:, : self._n].T)

    @property
    def params(self) -> DrydenParams:
        """Parameters in use per aircraft, (n,) each (NaN before the first step)."""
        return DrydenParams(*self._params[:, : self._n].copy())

    @property
    def R_g_n(self) -> FloatArray:
        """(n, 3, 3) rotation from the gust frame to NED."""
        c, s = self._R
        R = np.zeros((self._n, 3, 3))
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
        return R

    # ------------------------------------------------------------------ reset / step
    def reset(
        self,
        h: ArrayLike,
        Va: ArrayLike,
        mask: ArrayLike | None = None,
        *,
        rngs: Sequence[np.random.Generator] | None = None,
        mean_wind_n: ArrayLike | None = None,
    ) -> FloatArray:
        """Start the filters of the masked aircraft in stationarity, x0 ~ N(0, P).

        Args:
            h: (n,) or scalar altitude above ground, m.
            Va: (n,) or scalar airspeed, m/s (the stationary draw does not depend on
                it; it is the reference for the first coefficient update).
            mask: (n,) bool, aircraft to reset; None resets all.
            rngs: optional new streams for the reset aircraft, one per True entry of
                ``mask`` in index order (n when mask is None). Per-aircraft mode only.
            mean_wind_n: optional new (3,) or (n, 3) mean wind for the reset aircraft.

        Returns:
            (n, 3) total wind in NED, m/s, after the reset.
        """
        n = self._n
        h = self._as_n(h, "h")
        Va = self._as_n(Va, "Va")
        if mask is None:
            idx = np.arange(n)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != bool:
                raise ValueError(f"mask must be (n,) = ({n},) bool, got {mask.shape}")
            idx = np.flatnonzero(mask)
        if mean_wind_n is not None:
            self._set_mean(mean_wind_n, idx)
        if rngs is not None:
            rngs = list(rngs)
            if self._rngs is None:
                raise ValueError("rngs can be replaced only in per-aircraft mode")
            if len(rngs) != idx.size:
                raise ValueError(
                    f"rngs has {len(rngs)} generators, expected {idx.size} "
                    "(one per reset aircraft)"
                )
            for i, g in zip(idx, rngs):
                self._rngs[i] = g
        if not self._is_reset:
            if idx.size != n:
                raise ValueError("the first reset must include every aircraft")
            self._is_reset = True
        if idx.size == 0:
            return self.wind_n
        if self._config.turbulence:
            self._draw_start(idx, reseeded=rngs is not None)
            p = np.stack(dryden_parameters(h[idx], self._config))
            self._params[:, idx] = p
            H = _build_H(p[3:], self._R[:, idx])
            self._Y[_NS:, idx] = _apply_H(H, self._X[:_NS, idx])
        self._ref[0, idx] = h[idx]
        self._ref[1, idx] = Va[idx]
        self._thr[:, idx] = -1.0  # coefficients for dt are built at the next step
        return self.wind_n

    def step(self, dt: float, h: ArrayLike, Va: ArrayLike) -> FloatArray:
        """Advance the turbulence by dt with the exact discretisation.

        Args:
            dt: step, s (> 0).
            h: (n,) altitude above ground, m.
            Va: (n,) airspeed, m/s (values below 0 are taken as 0: frozen gusts).

        Returns:
            (n, 3) total wind ``mean_wind_n + R_g_n @ u_g`` in NED, m/s (new array).
        """
        if not self._is_reset:
            raise RuntimeError("Wind.step called before Wind.reset")
        if not self._config.turbulence:
            return self._mean_n.copy()
        h = np.asarray(h, dtype=np.float64)
        Va = np.asarray(Va, dtype=np.float64)
        if h.shape != (self._n,) or Va.shape != (self._n,):
            h, Va = self._as_n(h, "h"), self._as_n(Va, "Va")
        if dt != self._dt:
            if not dt > 0.0:
                raise ValueError(f"dt={dt} s must be > 0")
            self._dt = float(dt)
            self._thr.fill(-1.0)
        # which aircraft have moved far enough to need new coefficients
        dev = self._dev
        np.subtract(h, self._ref[0], out=dev[0])
        np.subtract(Va, self._ref[1], out=dev[1])
        np.abs(dev, out=dev)
        if np.count_nonzero(np.greater(dev, self._thr, out=self._stale)):
            self._update(h, Va)
        if self._k == self._block_len:
            self._refill()
        X, Y = self._X, self._Y
        X[_NS:] = self._noise[:, self._k, :].T
        self._k += 1
        np.einsum("ijn,jn->in", self._MH, X, out=Y)
        X[:_NS] = Y[:_NS]
        return np.add(self._mean_n, Y[_NS:, : self._n].T)

    # ------------------------------------------------------------------ internals
    def _as_n(self, v: ArrayLike, name: str) -> FloatArray:
        v = np.asarray(v, dtype=np.float64)
        try:
            return np.ascontiguousarray(np.broadcast_to(v, (self._n,)))
        except ValueError:
            raise ValueError(
                f"{name} has shape {v.shape}, expected (n,) = ({self._n},) or scalar"
            ) from None

    def _set_mean(self, mean_wind_n: ArrayLike, idx: NDArray[np.intp]) -> None:
        m = np.asarray(mean_wind_n, dtype=np.float64)
        if m.shape not in ((3,), (self._n, 3)):
            raise ValueError(
                f"mean_wind_n has shape {m.shape}, expected (3,) or (n, 3) = "
                f"({self._n}, 3)"
            )
        if not np.all(np.isfinite(m)):
            raise ValueError("non-finite value in mean_wind_n")
        m = np.broadcast_to(m, (self._n, 3))[idx]
        self._mean_n[idx] = m
        heading = self._config.component_heading
        if heading is None:
            hor = np.hypot(m[:, 0], m[:, 1])
            safe = hor > 0.0
            c = np.where(safe, m[:, 0] / np.where(safe, hor, 1.0), 1.0)
            s = np.where(safe, m[:, 1] / np.where(safe, hor, 1.0), 0.0)
        else:
            c, s = math.cos(heading), math.sin(heading)
        self._R[0, idx], self._R[1, idx] = c, s
        if self._is_reset:
            self._thr[:, idx] = -1.0  # new output matrix at the next step

    def _refill(self) -> None:
        """Draw the next block of normals, one loop over aircraft per block."""
        if self._rng_shared is not None:
            self._rng_shared.standard_normal(out=self._noise[: self._n])
        else:
            for i, g in enumerate(self._rngs):
                g.standard_normal(out=self._noise[i])
        self._k = 0

    def _draw_start(self, idx: NDArray[np.intp], reseeded: bool) -> None:
        """Draw z0 ~ N(0, I) for aircraft idx, keeping each stream in use order.

        A stream's normals are used strictly in the order drawn (z0, then 5 per step),
        so an aircraft's wind does not depend on the block size or on where in the
        block it was reset: z0 takes the next unused pre-drawn row, the rest of that
        aircraft's block moves up one row and one new row is drawn at its end. A new
        stream (``reseeded``) instead gives z0 and then refills the rest of the block.
        """
        k, B = self._k, self._block_len
        if self._rng_shared is not None:  # batch-dependent anyway: keep it simple
            self._X[:_NS, idx] = self._rng_shared.standard_normal((_NS, idx.size))
            return
        for i in idx:
            g, row = self._rngs[i], self._noise[i]
            if k == B:  # block used up; the refill comes next
                self._X[:_NS, i] = g.standard_normal(_NS)
            elif reseeded:
                self._X[:_NS, i] = g.standard_normal(_NS)
                g.standard_normal(out=row[k:])
            else:
                self._X[:_NS, i] = row[k]
                row[k:-1] = row[k + 1 :].copy()
                g.standard_normal(out=row[-1])

    def _update(self, h: FloatArray, Va: FloatArray) -> None:
        """Rebuild parameters and exact transition of the stale aircraft (self._stale).

        Computed for every column, then committed where stale: no fancy indexing, and
        each aircraft's numbers are elementwise and depend on its own history only.
        L, sigma and H change only where the altitude moved, the transition wherever
        the altitude or the airspeed did.
        """
        cfg, n = self._config, self._n
        stale, stale_h = self._stale_m  # (m,) each; dummy column False
        np.any(self._stale, axis=0, out=stale[:n])
        hV = self._hV
        hV[0, :n] = h
        np.maximum(Va, 0.0, out=hV[1, :n])
        if np.count_nonzero(self._stale[0]):  # altitude moved: new L, sigma and H
            stale_h[:n] = self._stale[0]
            p = np.stack(dryden_parameters(hV[0], cfg))  # (6, m)
            np.copyto(self._params, p, where=stale_h)
            H = _build_H(p[3:], self._R, out=self._H_new)
            np.copyto(self._H, H, where=stale_h)
            sh = stale_h[:n]
            np.copyto(self._ref[0], h, where=sh)
            thr_h = (
                np.inf
                if cfg.fixed
                else cfg.recompute_tol * np.maximum(np.abs(h), cfg.h_min)
            )
            np.copyto(self._thr[0], thr_h, where=sh)
        a = (hV[1] * self._dt) / self._params[:3]  # (3, m): V dt / L for u, v, w
        MH = self._MH_new
        M = MH[:_NS]
        e_u = np.exp(-a[0])
        g_u = np.sqrt(-np.expm1(-2.0 * a[0]))
        # one scatter into the (flattened) transition: see _M_ROWS
        MH.reshape(-1, self._m)[_M_ROWS] = np.concatenate(
            (e_u[None], g_u[None], *_double_pole_normalized(a[1:]))
        )
        np.einsum("ikm,kjm->ijm", self._H, M, out=MH[_NS:])
        np.copyto(self._MH, MH, where=stale)
        sn = stale[:n]
        np.copyto(self._ref[1], Va, where=sn)
        thr_V = cfg.recompute_tol * np.maximum(hV[1, :n], 1.0)
        np.copyto(self._thr[1], thr_V, where=sn)


def _build_H(
    sigma: FloatArray, R: FloatArray, out: FloatArray | None = None
) -> FloatArray:
    """Output matrix H (3, 5, k) with gust_n = H @ z, from sigma (3, k) and R (2, k).

    Gust frame: u = su z_u, v = sv/2 (z_v1 + sqrt3 z_v2), w = sw/2 (z_w1 + sqrt3 z_w2);
    then north = c u - s v, east = s u + c v, down = w.
    """
    su, sv, sw = sigma
    c, s = R
    H = np.zeros((3, _NS, su.shape[-1])) if out is None else out
    H[0, 0], H[1, 0] = c * su, s * su
    hv = 0.5 * sv
    H[0, 1], H[1, 1] = -s * hv, c * hv
    hv = hv * _SQRT3
    H[0, 3], H[1, 3] = -s * hv, c * hv
    H[2, 2], H[2, 4] = 0.5 * sw, (0.5 * _SQRT3) * sw
    return H
