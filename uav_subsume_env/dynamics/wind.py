"""Mean wind plus MIL-F-8785C Dryden turbulence as compiled kernels (PHYSICS.md §4).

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
The state and the noise of one aircraft are ordered ``[u, v1, w1, v2, w2]`` (v1, w1:
first states of the v, w filters; v2, w2: second states).

Code layout (issue 11). Every equation is a per-aircraft ``@njit`` kernel that
allocates nothing (compiled without Numba's runtime): :func:`dryden_parameters_k`
(L, sigma from h), :func:`ou_normalized_k` / :func:`double_pole_normalized_k` (exact
transitions), :func:`output_matrix_k` (H), :func:`gust_frame_k` (R_g_n from the mean
wind), :func:`dryden_update_k` (the recompute-when-moved rule), :func:`dryden_reset_k`,
:func:`set_mean_wind_k` and ONE step kernel :func:`dryden_step_k` =
:func:`dryden_update_k` + :func:`dryden_advance_k` + :func:`dryden_wind_out_k` (and
:func:`dryden_step_next_k`, the same step reading the aircraft's next pre-drawn noise
row). They take a :class:`DrydenKernelParams` made from the frozen
:class:`DrydenConfig` and a :class:`DrydenState` of arrays with the aircraft first. The
public functions and :class:`Wind` are thin wrappers around one compiled loop over them.

Randomness (ARCHITECTURE.md "Randomness"): one ``numpy.random.Generator`` per aircraft.
Aircraft i consumes exactly 5 standard normals per step and 5 per reset from its own
stream, in order; its wind never depends on the batch size or on the noise block size.
The normals are drawn ahead into ``Wind.noise`` (n, B, 5) by a compiled refill
(:func:`refill_streams_k`, NumPy's own ziggurat over each aircraft's bit generator,
:mod:`uav_subsume_env._random`; the driver runs it per thread for its aircraft,
:meth:`Wind.reserve` for all of them) and read by the kernels at the
per-aircraft position ``Wind.noise_pos``; see :class:`Wind` for the protocol a
compiled driver follows to run K substeps in one call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import kernel
from uav_subsume_env._random import bitgen_addresses, standard_normal_k

__all__ = [
    "DrydenConfig",
    "DrydenParams",
    "DrydenKernelParams",
    "DrydenState",
    "DRYDEN_SIMULINK",
    "DRYDEN_BEARD_LIGHT_LOW",
    "DRYDEN_OFF",
    "DRYDEN_PRESETS",
    "POE_LEVELS",
    "NOISE_PER_STEP",
    "dryden_parameters",
    "forming_filter",
    "ou_discrete",
    "double_pole_discrete",
    "double_pole_stationary",
    "dryden_kernel_params",
    "dryden_parameters_k",
    "ou_discrete_k",
    "ou_normalized_k",
    "double_pole_q_k",
    "double_pole_discrete_k",
    "double_pole_stationary_k",
    "double_pole_normalized_k",
    "output_matrix_k",
    "gust_frame_k",
    "set_mean_wind_k",
    "dryden_reset_k",
    "dryden_update_k",
    "dryden_advance_k",
    "dryden_wind_out_k",
    "dryden_step_k",
    "dryden_step_next_k",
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

    @property
    def kernel_params(self) -> DrydenKernelParams:
        """The settings as a :class:`DrydenKernelParams` for the kernels (cached)."""
        return dryden_kernel_params(self)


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


#: Standard normals one aircraft consumes per step (and per reset): [u, v1, w1, v2, w2].
NOISE_PER_STEP = 5


class DrydenParams(NamedTuple):
    """Dryden scale lengths (m) and intensities (m/s), each shaped like the altitude."""

    L_u: FloatArray
    L_v: FloatArray
    L_w: FloatArray
    sigma_u: FloatArray
    sigma_v: FloatArray
    sigma_w: FloatArray


class DrydenKernelParams(NamedTuple):
    """:class:`DrydenConfig` as plain numbers and tables, the kernels' ``dp`` argument.

    Build it with ``config.kernel_params`` (or :func:`dryden_kernel_params`).
    """

    turbulence: bool  # False: mean wind only, no noise read
    fixed: bool  # True: (L, sigma) below, independent of altitude
    L_u: float  # fixed scale lengths, m (0 in the altitude model)
    L_v: float
    L_w: float
    sigma_u: float  # fixed intensities, m/s (0 in the altitude model)
    sigma_v: float
    sigma_w: float
    sigma_low: float  # 0.1 W6, m/s: sigma_w near the ground
    sigma_2000: float  # POE-table sigma at 2000 ft, m/s
    L_high: float  # scale length above 2000 ft, m
    h_min: float  # altitude clip, m
    poe_alt_ft: FloatArray  # (12,) MIL-F-8785C Fig. 7 altitudes, ft
    poe_sigma_fts: FloatArray  # (12,) sigma of the chosen POE level, ft/s
    has_heading: bool  # True: gust u axis along heading (cos/sin below)
    cos_heading: float
    sin_heading: float
    recompute_tol: float  # relative move of h or Va that triggers a recomputation


@lru_cache(maxsize=64)
def dryden_kernel_params(config: DrydenConfig) -> DrydenKernelParams:
    """The kernels' parameters of ``config`` (cached per config; do not mutate)."""
    table = _POE_SIGMA_FTS[config.poe]
    fixed = config.fixed
    L = config.scale_lengths if fixed else (0.0, 0.0, 0.0)
    s = config.intensities if fixed else (0.0, 0.0, 0.0)
    heading = config.component_heading
    return DrydenKernelParams(
        turbulence=bool(config.turbulence),
        fixed=bool(fixed),
        L_u=float(L[0]),
        L_v=float(L[1]),
        L_w=float(L[2]),
        sigma_u=float(s[0]),
        sigma_v=float(s[1]),
        sigma_w=float(s[2]),
        sigma_low=float(config.sigma_low),
        sigma_2000=float(np.interp(2000.0, _POE_ALT_FT, table)) * FT,
        L_high=float(config.L_high),
        h_min=float(config.h_min),
        poe_alt_ft=_POE_ALT_FT.copy(),
        poe_sigma_fts=table.copy(),
        has_heading=heading is not None,
        cos_heading=1.0 if heading is None else math.cos(heading),
        sin_heading=0.0 if heading is None else math.sin(heading),
        recompute_tol=float(config.recompute_tol),
    )


class DrydenState(NamedTuple):
    """Per-aircraft Dryden state: arrays with the aircraft first, written in place.

    ``Wind.state`` holds the live arrays; the kernels read and write row ``i``.
    """

    z: FloatArray  # (n, 5) normalised filter state [u, v1, w1, v2, w2] ~ N(0, I)
    Phi_u: FloatArray  # (n,) u transition e^{-a_u}
    G_u: FloatArray  # (n,) u noise gain sqrt(1 - e^{-2 a_u})
    Phi_v: FloatArray  # (n, 2, 2) v transition Phi_z on [z_v1, z_v2]
    G_v: FloatArray  # (n, 2, 2) lower Cholesky factor of I - Phi_z Phi_z^T
    Phi_w: FloatArray  # (n, 2, 2) w transition
    G_w: FloatArray  # (n, 2, 2)
    H: FloatArray  # (n, 3, 5) output matrix, gust_n = H @ z
    L: FloatArray  # (n, 3) scale lengths in use (L_u, L_v, L_w), m
    sigma: FloatArray  # (n, 3) intensities in use, m/s
    h_ref: FloatArray  # (n,) altitude of the last recomputation of L, sigma, H
    Va_ref: FloatArray  # (n,) airspeed of the last recomputation of the transition
    h_tol: FloatArray  # (n,) recompute L, sigma, H when |h - h_ref| > h_tol (-1: force)
    Va_tol: FloatArray  # (n,) recompute the transition when |Va - Va_ref| > Va_tol
    dt_ref: FloatArray  # (n,) dt of the transition in use (a new dt forces both)
    cos_g: FloatArray  # (n,) cos of the gust-frame heading (R_g_n)
    sin_g: FloatArray  # (n,) sin of the gust-frame heading
    mean_n: FloatArray  # (n, 3) mean wind, NED, m/s
    gust_n: FloatArray  # (n, 3) current turbulence, NED, m/s


def _new_state(n: int) -> DrydenState:
    """Zero state of n aircraft: parameters NaN, every recomputation forced."""
    z2 = np.zeros((n, 2, 2))
    return DrydenState(
        z=np.zeros((n, NOISE_PER_STEP)),
        Phi_u=np.zeros(n),
        G_u=np.zeros(n),
        Phi_v=z2,
        G_v=z2.copy(),
        Phi_w=z2.copy(),
        G_w=z2.copy(),
        H=np.zeros((n, 3, NOISE_PER_STEP)),
        L=np.full((n, 3), np.nan),
        sigma=np.full((n, 3), np.nan),
        h_ref=np.full(n, np.nan),
        Va_ref=np.full(n, np.nan),
        h_tol=np.full(n, -1.0),
        Va_tol=np.full(n, -1.0),
        dt_ref=np.full(n, np.nan),
        cos_g=np.ones(n),
        sin_g=np.zeros(n),
        mean_n=np.zeros((n, 3)),
        gust_n=np.zeros((n, 3)),
    )


# ---------------------------------------------------------------- kernels
# Every kernel is compiled with ``_nrt=False`` (no Numba runtime): they allocate
# nothing, so they need none, and without it Numba emits no reference counting for
# the arrays they receive (with it, a DrydenState of 19 arrays costs about 40 atomic
# operations per call wherever Numba's pruning fails, e.g. around a call that is not
# inlined). Allocating inside a kernel is then a compile error. error_model="numpy":
# x / 0 gives inf/nan as in numpy (the numpy engine's semantics), no exception branch.
@kernel
def _interp_k(x, xp, fp):
    """``np.interp(x, xp, fp)`` for one point, same arithmetic (xp increasing)."""
    if x != x:
        return x
    last = xp.shape[0] - 1
    if x < xp[0]:
        return fp[0]
    if x > xp[last]:
        return fp[last]
    j = 0
    while j < last and xp[j + 1] <= x:
        j += 1
    if j == last or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


@kernel
def dryden_parameters_k(dp, h):
    """Scale lengths and intensities at altitude h, m (PHYSICS.md §4.2, table §4.3).

    Returns:
        (L_u, L_v, L_w, sigma_u, sigma_v, sigma_w): m and m/s.
    """
    if dp.fixed:
        return dp.L_u, dp.L_v, dp.L_w, dp.sigma_u, dp.sigma_v, dp.sigma_w
    h_ft = (dp.h_min if h < dp.h_min else h) / FT  # clipped at h_min (10 ft)
    sig_low = dp.sigma_low
    # low altitude, h <= 1000 ft (formulas in ft)
    h_lo = 1000.0 if h_ft > 1000.0 else h_ft
    d = 0.177 + 0.000823 * h_lo
    L_uv_lo = h_lo / d**1.2 * FT  # L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    L_w_lo = h_lo * FT  # L_w = h
    sig_uv_lo = sig_low / d**0.4  # sigma_u = sigma_v = sigma_w / (...)^0.4
    # 1000 < h < 2000 ft: blend the parameters; above: isotropic, sigma from Fig. 7
    t = (h_ft - 1000.0) / 1000.0
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    L_mid = (1000.0 * FT) + t * (dp.L_high - 1000.0 * FT)
    sig_mid = sig_low + t * (dp.sigma_2000 - sig_low)
    sig_hi = _interp_k(h_ft, dp.poe_alt_ft, dp.poe_sigma_fts) * FT
    if h_ft >= 2000.0:
        sig_mid = sig_hi
    if h_ft <= 1000.0:
        return L_uv_lo, L_uv_lo, L_w_lo, sig_uv_lo, sig_uv_lo, sig_low
    return L_mid, L_mid, L_mid, sig_mid, sig_mid, sig_mid


@kernel
def ou_discrete_k(T, dt):
    """Exact step of the u filter A = -1/T, B = 1 (§4.4): (phi, q).

    phi = e^{-dt/T}, q = (T/2)(1 - e^{-2 dt/T}) the discrete process variance.
    """
    a = dt / T
    return math.exp(-a), 0.5 * T * -math.expm1(-2.0 * a)


@kernel
def ou_normalized_k(a):
    """u step in normalised coordinates, a = V dt / L: z <- phi z + g n; (phi, g)."""
    return math.exp(-a), math.sqrt(-math.expm1(-2.0 * a))


@kernel
def double_pole_q_k(b):
    """Normalised process covariance I - Phi_z Phi_z^T of the v/w step, b = 2 dt / T.

    Returns:
        (q11, q12, q22).
    """
    eb = math.exp(-b)
    if b < 0.02:
        # q11 = 1 - e^{-b}(1 + b + b^2/2) = e^{-b} sum_{k>=3} b^k/k! cancels for small
        # b, so use the series there (terms to b^7: relative error < 5e-13 for
        # b < 0.02; the direct form's absolute error ~1e-16 is what matters above it).
        series = (b * b * b / 6.0) * (
            1.0 + b * (0.25 + b * (0.05 + b * (1 / 120 + b / 840)))
        )
        q11 = eb * series
    else:
        q11 = 1.0 - eb * (1.0 + b + 0.5 * b * b)
    q12 = 0.5 * b * b * eb
    q22 = q11 + 2.0 * b * eb
    return q11, q12, q22


@kernel
def double_pole_discrete_k(T, dt, Phi, Q):
    """Exact step of the v/w filter A = [[0, 1], [-1/T^2, -2/T]], B = [0; 1] (§4.4).

    Writes Phi (2, 2) = e^{-a} [[1 + a, dt], [-dt/T^2, 1 - a]], a = dt/T, and the Van
    Loan covariance Q (2, 2) = D Q_z D, D = diag(T^{3/2}/2, T^{1/2}/2).
    """
    a = dt / T
    e = math.exp(-a)
    Phi[0, 0] = e * (1.0 + a)
    Phi[0, 1] = e * dt
    Phi[1, 0] = -e * dt / T**2
    Phi[1, 1] = e * (1.0 - a)
    q11, q12, q22 = double_pole_q_k(2.0 * a)
    Q[0, 0] = 0.25 * T**3 * q11
    Q[0, 1] = 0.25 * T**2 * q12
    Q[1, 0] = Q[0, 1]
    Q[1, 1] = 0.25 * T * q22


@kernel
def double_pole_stationary_k(T, P):
    """Writes P (2, 2) = diag(T^3/4, T/4), the stationary covariance of v/w."""
    P[0, 0] = 0.25 * T**3
    P[0, 1] = 0.0
    P[1, 0] = 0.0
    P[1, 1] = 0.25 * T


@kernel
def double_pole_normalized_k(a):
    """Normalised v/w step for a = V dt / L: z <- Phi_z z + G n.

    Returns:
        (p11, p12, p21, p22, l11, l21, l22): Phi_z = [[p11, p12], [p21, p22]] =
        e^{-a} [[1 + a, a], [-a, 1 - a]] and G = [[l11, 0], [l21, l22]], the lower
        Cholesky factor of I - Phi_z Phi_z^T (so z stays N(0, I)).
    """
    e = math.exp(-a)
    ea = e * a
    q11, q12, q22 = double_pole_q_k(2.0 * a)
    l11 = math.sqrt(q11)
    l21 = q12 / (1e-300 if l11 < 1e-300 else l11)
    r = q22 - l21 * l21
    l22 = math.sqrt(0.0 if r < 0.0 else r)
    return e + ea, ea, -ea, e - ea, l11, l21, l22


@kernel
def output_matrix_k(sigma_u, sigma_v, sigma_w, cos_g, sin_g, H):
    """Writes H (3, 5) with gust_n = H @ z, z = [u, v1, w1, v2, w2] (§4.4, §4.5).

    Gust frame: u = sigma_u z_u, v = sigma_v/2 (z_v1 + sqrt3 z_v2), w = sigma_w/2
    (z_w1 + sqrt3 z_w2); then R_g_n: north = c u - s v, east = s u + c v, down = w.
    """
    for r in range(3):
        for j in range(NOISE_PER_STEP):
            H[r, j] = 0.0
    H[0, 0] = cos_g * sigma_u
    H[1, 0] = sin_g * sigma_u
    hv = 0.5 * sigma_v
    H[0, 1] = -sin_g * hv
    H[1, 1] = cos_g * hv
    hv = hv * _SQRT3
    H[0, 3] = -sin_g * hv
    H[1, 3] = cos_g * hv
    H[2, 2] = 0.5 * sigma_w
    H[2, 4] = (0.5 * _SQRT3) * sigma_w


@kernel
def gust_frame_k(dp, north, east):
    """(cos, sin) of the gust-frame heading (R_g_n): the configured heading, else
    that of the horizontal mean wind (north, east), m/s; north when that is zero."""
    if dp.has_heading:
        return dp.cos_heading, dp.sin_heading
    hor = math.hypot(north, east)
    if hor > 0.0:
        return north / hor, east / hor
    return 1.0, 0.0


@kernel
def set_mean_wind_k(dp, st, i, mean_n):
    """Set aircraft i's mean wind ``mean_n`` (3,), NED, m/s, and its gust frame.

    Writes st.mean_n[i], st.cos_g[i], st.sin_g[i]; sets st.h_tol[i] = st.Va_tol[i] =
    -1 so that the next step rebuilds H and the transition.
    """
    for c in range(3):
        st.mean_n[i, c] = mean_n[c]
    c, s = gust_frame_k(dp, mean_n[0], mean_n[1])
    st.cos_g[i] = c
    st.sin_g[i] = s
    st.h_tol[i] = -1.0
    st.Va_tol[i] = -1.0


@kernel
def _gust_k(st, i):
    """st.gust_n[i] = st.H[i] @ st.z[i] (§4.5)."""
    H, z, gust_n = st.H[i], st.z[i], st.gust_n[i]
    for r in range(3):
        acc = H[r, 0] * z[0]
        for j in range(1, NOISE_PER_STEP):
            acc += H[r, j] * z[j]
        gust_n[r] = acc


@kernel
def _set_parameters_k(dp, st, i, h):
    """L, sigma and H of aircraft i at altitude h."""
    L_u, L_v, L_w, s_u, s_v, s_w = dryden_parameters_k(dp, h)
    st.L[i, 0] = L_u
    st.L[i, 1] = L_v
    st.L[i, 2] = L_w
    st.sigma[i, 0] = s_u
    st.sigma[i, 1] = s_v
    st.sigma[i, 2] = s_w
    output_matrix_k(s_u, s_v, s_w, st.cos_g[i], st.sin_g[i], st.H[i])


@kernel
def _set_double_pole_k(Phi_z, G, a):
    """Phi_z, G (2, 2) = the normalised v/w step for a = V dt / L."""
    p11, p12, p21, p22, l11, l21, l22 = double_pole_normalized_k(a)
    Phi_z[0, 0] = p11
    Phi_z[0, 1] = p12
    Phi_z[1, 0] = p21
    Phi_z[1, 1] = p22
    G[0, 0] = l11
    G[0, 1] = 0.0
    G[1, 0] = l21
    G[1, 1] = l22


@kernel
def dryden_reset_k(dp, st, i, h, Va):
    """Restart aircraft i in stationarity at altitude h, airspeed Va (§4.4 step 4).

    The caller has written z0 ~ N(0, I) into st.z[i] (drawn from the aircraft's
    stream). Writes st.L[i], st.sigma[i], st.H[i], st.gust_n[i] (turbulence on) and the
    references h_ref, Va_ref; the transition is built at the next step (tolerances -1).
    """
    if dp.turbulence:
        _set_parameters_k(dp, st, i, h)
        _gust_k(st, i)
    st.h_ref[i] = h
    st.Va_ref[i] = Va
    st.h_tol[i] = -1.0
    st.Va_tol[i] = -1.0


@kernel
def dryden_update_k(dp, st, i, dt, h, Va):
    """Recompute aircraft i's coefficients where it has moved (config.recompute_tol).

    L, sigma and H are rebuilt when |h - h_ref| > h_tol, the exact transition when
    either h or Va moved (|Va - Va_ref| > Va_tol) or dt changed. Va < 0 is taken as 0
    (frozen gusts). The state z is kept (normalised coordinates, §4.4 step 5).
    """
    if dt != st.dt_ref[i]:
        st.dt_ref[i] = dt
        st.h_tol[i] = -1.0
        st.Va_tol[i] = -1.0
    stale_h = abs(h - st.h_ref[i]) > st.h_tol[i]
    stale_V = abs(Va - st.Va_ref[i]) > st.Va_tol[i]
    if stale_h or stale_V:
        _recompute_k(dp, st, i, dt, h, Va, stale_h)


@kernel
def _recompute_k(dp, st, i, dt, h, Va, stale_h):
    """The recomputation of :func:`dryden_update_k` (off the per-step path)."""
    if stale_h:  # altitude moved: new L, sigma and H
        _set_parameters_k(dp, st, i, h)
        st.h_ref[i] = h
        if dp.fixed:
            st.h_tol[i] = math.inf
        else:
            ah = abs(h)
            st.h_tol[i] = dp.recompute_tol * (dp.h_min if ah < dp.h_min else ah)
    # new exact transition for a = V dt / L
    V = 0.0 if Va < 0.0 else Va
    Vdt = V * dt
    phi, g = ou_normalized_k(Vdt / st.L[i, 0])
    st.Phi_u[i] = phi
    st.G_u[i] = g
    _set_double_pole_k(st.Phi_v[i], st.G_v[i], Vdt / st.L[i, 1])
    _set_double_pole_k(st.Phi_w[i], st.G_w[i], Vdt / st.L[i, 2])
    st.Va_ref[i] = Va
    st.Va_tol[i] = dp.recompute_tol * (1.0 if V < 1.0 else V)


@kernel
def dryden_advance_k(st, i, n):
    """Filter step of aircraft i with the coefficients in use (turbulence on only).

    z[i] <- Phi z[i] + G n (normalised exact step), then gust_n[i] = H[i] z[i]; n is
    the (5,) standard normals [u, v1, w1, v2, w2]. Writes st.z[i], st.gust_n[i].
    """
    z = st.z[i]
    z_u, z_v1, z_w1, z_v2, z_w2 = z[0], z[1], z[2], z[3], z[4]
    Pv, Gv, Pw, Gw = st.Phi_v[i], st.G_v[i], st.Phi_w[i], st.G_w[i]
    # u: z <- e^{-a} z + sqrt(1 - e^{-2a}) n;  v, w: z <- Phi_z z + G n
    z[0] = st.Phi_u[i] * z_u + st.G_u[i] * n[0]
    z[1] = Pv[0, 0] * z_v1 + Pv[0, 1] * z_v2 + Gv[0, 0] * n[1]
    z[2] = Pw[0, 0] * z_w1 + Pw[0, 1] * z_w2 + Gw[0, 0] * n[2]
    z[3] = Pv[1, 0] * z_v1 + Pv[1, 1] * z_v2 + Gv[1, 0] * n[1] + Gv[1, 1] * n[3]
    z[4] = Pw[1, 0] * z_w1 + Pw[1, 1] * z_w2 + Gw[1, 0] * n[2] + Gw[1, 1] * n[4]
    _gust_k(st, i)


@kernel
def dryden_step_k(dp, st, i, dt, h, Va, noise5, wind_out):
    """Advance aircraft i's turbulence by dt (exact discretisation, §4.4).

    Args:
        dp: DrydenKernelParams.
        st: DrydenState (row i read and written).
        i: aircraft index.
        dt: step, s (> 0).
        h: altitude above ground, m.
        Va: airspeed, m/s (< 0 taken as 0).
        noise5: (5,) standard normals of this aircraft for this step, [u, v1, w1, v2,
            w2]; unused when turbulence is off.
        wind_out: (3,) written: total wind mean_n + R_g_n u_g, NED, m/s.

    Writes st.z[i], st.gust_n[i] and, on a recomputation, the coefficients of row i.
    """
    if dp.turbulence:
        dryden_update_k(dp, st, i, dt, h, Va)
        dryden_advance_k(st, i, noise5)
    dryden_wind_out_k(dp, st, i, wind_out)


@kernel
def dryden_step_next_k(dp, st, noise, pos, i, dt, h, Va, wind_out):
    """:func:`dryden_step_k` with aircraft i's next noise row, for the driver.

    Uses ``noise[i, pos[i]]`` as noise5 and advances ``pos[i] += 1`` (turbulence on;
    off: nothing is read and pos is unchanged). ``Wind.reserve(k)`` must have been
    called before the k steps taken since. Writes what dryden_step_k writes.
    """
    if dp.turbulence:
        dryden_update_k(dp, st, i, dt, h, Va)
        dryden_advance_k(st, i, noise[i, pos[i]])
        pos[i] += 1
    dryden_wind_out_k(dp, st, i, wind_out)


@kernel
def dryden_wind_out_k(dp, st, i, wind_out):
    """Writes wind_out (3,) = mean_n[i] + gust_n[i], NED, m/s (off: mean_n[i])."""
    for c in range(3):
        wind_out[c] = (
            st.mean_n[i, c] + st.gust_n[i, c] if dp.turbulence else st.mean_n[i, c]
        )


@kernel
def refill_streams_k(addr, noise, pos, k, i0, i1):
    """Per-aircraft streams: give every aircraft i0 <= i < i1 with fewer than k
    unread rows of ``noise`` a full buffer (its unread rows move to the front, new
    draws of its own stream follow; ``pos[i] = 0``), k <= the buffer's capacity.

    ``addr`` (n, 3) int64: each aircraft's bit-generator addresses
    (:attr:`Wind.stream_addresses`). The rows drawn are those of
    ``rngs[i].standard_normal(out=...)``, bit for bit.
    """
    cap = noise.shape[1]
    for i in range(i0, i1):
        p = pos[i]
        if cap - p >= k:
            continue
        row, a = noise[i], addr[i]
        r = cap - p
        for j in range(r):
            for c in range(NOISE_PER_STEP):
                row[j, c] = row[p + j, c]
        for j in range(r, cap):
            for c in range(NOISE_PER_STEP):
                row[j, c] = standard_normal_k(a)
        pos[i] = 0


# ---------------------------------------------------------------- compiled loops
@kernel
def _parameters_loop(dp, h, out):
    """out (6, m) = (L_u, L_v, L_w, sigma_u, sigma_v, sigma_w) at each h (m,)."""
    for k in range(h.shape[0]):
        p = dryden_parameters_k(dp, h[k])
        for j in range(6):
            out[j, k] = p[j]


@kernel
def _ou_loop(T, dt, phi, q):
    for k in range(T.shape[0]):
        phi[k], q[k] = ou_discrete_k(T[k], dt)


@kernel
def _double_pole_loop(T, dt, Phi, Q):
    for k in range(T.shape[0]):
        double_pole_discrete_k(T[k], dt, Phi[k], Q[k])


@kernel
def _stationary_loop(T, P):
    for k in range(T.shape[0]):
        double_pole_stationary_k(T[k], P[k])


@kernel
def _set_mean_loop(dp, st, idx, mean_n):
    for k in range(idx.shape[0]):
        set_mean_wind_k(dp, st, idx[k], mean_n[idx[k]])


@kernel
def _reset_loop(dp, st, idx, h, Va):
    for k in range(idx.shape[0]):
        i = idx[k]
        dryden_reset_k(dp, st, i, h[i], Va[i])


@kernel
def _step_loop(dp, st, noise, pos, dt, h, Va, wind_out):
    """dryden_step_next_k for every aircraft, written with its three parts: they are
    small enough for LLVM to inline into the loop, dryden_step_next_k is not, and a
    call passing the whole DrydenState costs more than the step itself."""
    for i in range(h.shape[0]):
        if dp.turbulence:
            dryden_update_k(dp, st, i, dt, h[i], Va[i])
            dryden_advance_k(st, i, noise[i, pos[i]])
            pos[i] += 1
        dryden_wind_out_k(dp, st, i, wind_out[i])


# ---------------------------------------------------------------- public functions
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
    out = np.empty((6, h.size))
    _parameters_loop(config.kernel_params, np.ascontiguousarray(h).reshape(-1), out)
    return DrydenParams(*(out[j].reshape(h.shape) for j in range(6)))


def forming_filter(
    L: float, sigma: float, Va: float, axis: str
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Continuous state-space form (A, B, C) of one Dryden filter (PHYSICS.md §4.4).

    Driven by unit-intensity white noise, E[n(t) n(t + tau)] = delta(tau). A reference
    for tests and analysis; the simulation uses the exact discrete kernels.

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
    phi, q = np.empty(T.size), np.empty(T.size)
    _ou_loop(np.ascontiguousarray(T).reshape(-1), float(dt), phi, q)
    return phi.reshape(T.shape)[()], q.reshape(T.shape)[()]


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
    Phi, Q = np.empty((T.size, 2, 2)), np.empty((T.size, 2, 2))
    _double_pole_loop(np.ascontiguousarray(T).reshape(-1), float(dt), Phi, Q)
    return Phi.reshape(T.shape + (2, 2)), Q.reshape(T.shape + (2, 2))


def double_pole_stationary(T: ArrayLike) -> FloatArray:
    """Stationary covariance P = diag(T^3/4, T/4) of the v/w filter, (..., 2, 2)."""
    T = np.asarray(T, dtype=np.float64)
    P = np.empty((T.size, 2, 2))
    _stationary_loop(np.ascontiguousarray(T).reshape(-1), P)
    return P.reshape(T.shape + (2, 2))


class Wind:
    """Mean wind plus Dryden turbulence for n aircraft, one random stream each.

    A step is one compiled loop over aircraft calling :func:`dryden_step_k`; the
    parameters and filter coefficients of an aircraft are recomputed only when its
    altitude or airspeed has moved by more than ``config.recompute_tol`` (or dt
    changes). Normal deviates are drawn ahead in blocks of ``block`` steps per
    aircraft; the block size does not change the results.

    Args:
        n: number of aircraft.
        mean_wind_n: (3,) or (n, 3) mean wind in NED, m/s.
        config: turbulence settings (default ``DRYDEN_SIMULINK``).
        rngs: a sequence of n ``numpy.random.Generator`` (aircraft i uses ``rngs[i]``
            only, so its wind does not depend on the batch), or a single Generator
            shared by the batch (then every aircraft's wind depends on n).
        block: steps of noise drawn ahead per refill.

    Compiled driver protocol (K substeps of every aircraft in one compiled call)::

        wind.reserve(K)                          # Python, before the call
        dp, st = wind.kernel_params, wind.state  # NamedTuples (live arrays)
        noise, pos = wind.noise, wind.noise_pos  # fetch AFTER reserve (may reallocate)
        # per-aircraft streams: wind.prepare(K) instead of reserve(K), and the
        # compiled call refills its own rows first (each thread its aircraft):
        # refill_streams_k(wind.stream_addresses, noise, pos, K, i0, i1)
        # compiled: for substep j = 0..K-1, for every aircraft i (any order/thread):
        dryden_step_next_k(dp, st, noise, pos, i, dt, h_i, Va_i, wind_i)
        # == dryden_step_k(dp, st, i, dt, h_i, Va_i, noise[i, pos[i]], wind_i)
        #    followed by pos[i] += 1; so substep j reads row noise[i, pos0[i] + j]

    dryden_step_next_k is too large for LLVM to inline, and a call passing the whole
    DrydenState costs more than the step (measured: 29 ns per aircraft-step with the
    three parts below inlined into the loop, about 80 ns through the call). A hot loop
    can therefore write it out, as ``_step_loop`` does::

        if dp.turbulence:
            dryden_update_k(dp, st, i, dt, h_i, Va_i)
            dryden_advance_k(st, i, noise[i, pos[i]])
            pos[i] += 1
        dryden_wind_out_k(dp, st, i, wind_i)

    Rules: at most K steps of any aircraft per ``reserve(K)``; one aircraft's row of
    ``st``, ``noise`` and ``pos`` is touched by one thread at a time (aircraft are
    independent); resets (``reset``) happen in Python between calls; ``dt`` > 0
    (``step`` checks it, the kernels do not). With per-aircraft streams each
    aircraft's rows are used in draw order whatever the others do, so an aircraft may
    also skip substeps; with a shared Generator every aircraft must take the same
    number of steps (equal positions; ``reserve`` raises otherwise). Stepping every
    aircraft once per substep gives, bit for bit, K calls of ``step``.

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
        self._dp = self._config.kernel_params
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

        self._is_reset = False
        self._st = _new_state(n)
        self._set_mean(mean_wind_n, np.arange(n))
        # noise[i, pos[i]:] are aircraft i's drawn, unread rows (pos == cap: none)
        cap = self._block_len if self._config.turbulence else 0
        self._noise = np.zeros((n, cap, NOISE_PER_STEP))
        self._pos = np.full(n, cap, dtype=np.int64)
        self._addr: NDArray[np.int64] | None = None  # see stream_addresses

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_addr"] = None  # addresses of this process's generators
        return state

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
    def kernel_params(self) -> DrydenKernelParams:
        """The kernels' ``dp`` argument (``config.kernel_params``)."""
        return self._dp

    @property
    def state(self) -> DrydenState:
        """The live per-aircraft state arrays (the kernels' ``st``; not a copy)."""
        return self._st

    @property
    def noise(self) -> FloatArray:
        """(n, cap, 5) pre-drawn normals, live; reallocated by ``reserve``."""
        return self._noise

    @property
    def noise_pos(self) -> NDArray[np.int64]:
        """(n,) int64 next unread row of ``noise`` per aircraft, live."""
        return self._pos

    @property
    def stream_addresses(self) -> NDArray[np.int64]:
        """(n, 3) int64 bit-generator addresses of the aircraft streams for
        :func:`refill_streams_k` (:func:`~uav_subsume_env._random.bitgen_addresses`;
        zeros without per-aircraft streams). Valid while this Wind lives."""
        if self._addr is None:
            addr = np.zeros((self._n, 3), np.int64)
            for i, g in enumerate(self._rngs or ()):
                addr[i] = bitgen_addresses(g)
            self._addr = addr
        return self._addr

    @property
    def mean_wind_n(self) -> FloatArray:
        """(n, 3) mean wind in NED, m/s (copy)."""
        return self._st.mean_n.copy()

    @property
    def gust_n(self) -> FloatArray:
        """(n, 3) turbulence part of the current wind in NED, m/s (copy)."""
        return self._st.gust_n.copy()

    @property
    def wind_n(self) -> FloatArray:
        """(n, 3) current total wind in NED, m/s (new array)."""
        return np.add(self._st.mean_n, self._st.gust_n)

    @property
    def params(self) -> DrydenParams:
        """Parameters in use per aircraft, (n,) each (NaN before the first step)."""
        st = self._st
        return DrydenParams(*np.concatenate((st.L, st.sigma), axis=1).T.copy())

    @property
    def R_g_n(self) -> FloatArray:
        """(n, 3, 3) rotation from the gust frame to NED."""
        c, s = self._st.cos_g, self._st.sin_g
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
                if self._addr is not None:  # new generators: their addresses
                    self._addr[i] = bitgen_addresses(g)
        if not self._is_reset:
            if idx.size != n:
                raise ValueError("the first reset must include every aircraft")
            self._is_reset = True
        if idx.size == 0:
            return self.wind_n
        if self._config.turbulence:
            self._draw_start(idx, reseeded=rngs is not None)
        _reset_loop(self._dp, self._st, idx.astype(np.int64), h, Va)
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
            return self._st.mean_n.copy()
        h = np.asarray(h, dtype=np.float64)
        Va = np.asarray(Va, dtype=np.float64)
        if h.shape != (self._n,) or Va.shape != (self._n,):
            h, Va = self._as_n(h, "h"), self._as_n(Va, "Va")
        if not dt > 0.0:
            raise ValueError(f"dt={dt} s must be > 0")
        self.reserve(1)
        wind_n = np.empty((self._n, 3))
        _step_loop(
            self._dp,
            self._st,
            self._noise,
            self._pos,
            float(dt),
            np.ascontiguousarray(h),
            np.ascontiguousarray(Va),
            wind_n,
        )
        return wind_n

    def reserve(self, k: int) -> None:
        """Make sure every aircraft has at least k drawn, unread noise rows.

        Refills every aircraft stream that runs short in one compiled call
        (:func:`refill_streams_k`: its unread rows move to the front of its buffer
        and new rows follow them, so each stream is used strictly in draw order), or
        draws blocks of the shared Generator. May reallocate ``noise`` (fetch it
        after this call); resets ``noise_pos`` of the refilled aircraft in place.
        No-op with turbulence off.
        """
        self.prepare(k)
        if self._config.turbulence and self._rngs is not None:  # per-aircraft streams
            addr, n = self.stream_addresses, self._n
            refill_streams_k(addr, self._noise, self._pos, int(k), 0, n)

    def prepare(self, k: int) -> None:
        """:meth:`reserve` for a compiled driver that refills the per-aircraft
        streams itself (:func:`refill_streams_k` over its aircraft, see the class
        docstring): only makes the buffer hold k rows; a shared Generator is
        refilled here. No-op with turbulence off."""
        if int(k) != k or k < 0:
            raise ValueError(f"k={k} must be an integer >= 0")
        k = int(k)
        if not self._config.turbulence:
            return
        if self._rng_shared is not None:
            if self._noise.shape[1] - int(self._pos.max()) < k:
                self._refill_shared(k)
        elif k > self._noise.shape[1]:
            self._grow(k)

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
        m = np.ascontiguousarray(np.broadcast_to(m, (self._n, 3)))
        _set_mean_loop(self._dp, self._st, idx.astype(np.int64), m)

    def _grow(self, k: int) -> None:
        """Per-aircraft streams: a buffer of k > cap rows, the old rows at its end
        (every aircraft then has fewer than k unread rows, which the next
        :func:`refill_streams_k` moves to the front, drawing the rest)."""
        cap = self._noise.shape[1]
        new = np.empty((self._n, k, NOISE_PER_STEP))
        new[:, k - cap :] = self._noise
        self._pos += k - cap
        self._noise = new

    def _refill_shared(self, k: int) -> None:
        """Shared Generator: draw whole (n, block, 5) blocks, as many as needed.

        The batch consumes the shared stream block by block in lockstep (all
        positions equal), so each block is drawn exactly as a step-by-step run would.
        """
        noise, pos = self._noise, self._pos
        p = int(pos[0])
        if np.any(pos != p):
            raise RuntimeError(
                "shared-Generator mode needs every aircraft stepped in lockstep "
                "(all noise_pos equal)"
            )
        n, B, cap = self._n, self._block_len, noise.shape[1]
        r = cap - p
        m = -(-(k - r) // B)  # blocks to draw
        if r == 0 and m * B == cap:
            self._rng_shared.standard_normal(out=noise)
        else:
            new = np.empty((n, r + m * B, NOISE_PER_STEP))
            new[:, :r] = noise[:, p:]
            blocks = self._rng_shared.standard_normal((m, n, B, NOISE_PER_STEP))
            for b in range(m):
                new[:, r + b * B : r + (b + 1) * B] = blocks[b]
            self._noise = new
        pos.fill(0)

    def _draw_start(self, idx: NDArray[np.intp], reseeded: bool) -> None:
        """Draw z0 ~ N(0, I) for aircraft idx, keeping each stream in use order.

        A stream's normals are used strictly in the order drawn (z0, then 5 per step),
        so an aircraft's wind does not depend on the block size or on where in the
        block it was reset: z0 is the aircraft's next unread row (or a fresh draw when
        it has none). A new stream (``reseeded``) gives z0 and its buffered rows of the
        old stream are dropped.
        """
        z = self._st.z
        if self._rng_shared is not None:  # batch-dependent anyway: keep it simple
            z[idx] = self._rng_shared.standard_normal((NOISE_PER_STEP, idx.size)).T
            return
        noise, pos = self._noise, self._pos
        cap = noise.shape[1]
        for i in idx:
            if reseeded or pos[i] == cap:
                z[i] = self._rngs[i].standard_normal(NOISE_PER_STEP)
                if reseeded:
                    pos[i] = cap
            else:
                z[i] = noise[i, pos[i]]
                pos[i] += 1
