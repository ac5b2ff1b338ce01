"""Batched six-degree-of-freedom fixed-wing model (PHYSICS.md §1.3, §2, §3).

Frames: n = NED (flat earth, inertial), b = body (x forward, y right, z down),
w = wind (x along the air-relative velocity). ``quat_to_matrix(q_nb) == R_b_n``.

State ``x (n, 13) = [p_n (0:3), v_b (3:6), q_nb (6:10), w_nb_b (10:13)]``: NED position
[m], body-axis ground velocity [m/s], unit quaternion rotating b into n, body rate
[rad/s]. Controls ``delta (n, 4) = [delta_e, delta_a, delta_r, delta_t]`` (rad x 3,
throttle in [0, 1]; not saturated here). ``wind_n (n, 3)`` (or ``(3,)``) is the total
wind in NED [m/s]; an optional ``gust_b (n, 3)`` is an extra wind in body axes.

Every function works on a batch of n aircraft with no Python loop over them. Single
aircraft inputs ``(13,)``/``(4,)``/``(3,)`` give single outputs. Internally the hot
path works component-major on ``(13, n)`` buffers with a small, fixed number of numpy
calls per derivative evaluation (call overhead dominates at small n).

>>> from uav_subsume_env.dynamics.airframe import AEROSONDE_50
>>> tr = trim(AEROSONDE_50, 50.0)
>>> x1 = step(AEROSONDE_50, tr.x, tr.delta, np.zeros(3), 0.01)
>>> bool(np.allclose(x1[V_B], tr.x[V_B], atol=1e-9))
True
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env.dynamics.airframe import Airframe
from uav_subsume_env.rotations import (
    quat_from_euler,
    quat_multiply,
    quat_rotate_inverse,
)

__all__ = [
    "P_N",
    "V_B",
    "Q_NB",
    "W_NB_B",
    "AirData",
    "Trim",
    "TrimError",
    "air_data",
    "propulsion",
    "forces_moments",
    "derivatives",
    "step",
    "q_bw",
    "wind_frame",
    "moment_allocation_terms",
    "thrust_for",
    "trim",
    "trim_state",
]

FloatArray = NDArray[np.float64]

P_N = np.s_[..., 0:3]
V_B = np.s_[..., 3:6]
Q_NB = np.s_[..., 6:10]
W_NB_B = np.s_[..., 10:13]

_TINY_VA = 1e-6  # m/s, floor on Va where it divides (rate non-dimensionalisation)


class AirData(NamedTuple):
    """Air-relative quantities (PHYSICS §1.3).

    Attributes:
        vr_b: (n, 3) air-relative velocity in body axes [m/s].
        Va: (n,) airspeed [m/s].
        alpha: (n,) angle of attack ``atan2(w_r, u_r)`` [rad].
        beta: (n,) sideslip ``asin(v_r / Va)`` [rad] (computed as an atan2).
    """

    vr_b: FloatArray
    Va: FloatArray
    alpha: FloatArray
    beta: FloatArray


class Trim(NamedTuple):
    """Result of :func:`trim` (straight wings-level flight, PHYSICS §3.1).

    Attributes:
        alpha: angle of attack [rad].
        beta: sideslip [rad].
        delta: (4,) ``[delta_e, delta_a, delta_r, delta_t]``.
        x: (13,) trimmed state at the origin, heading north, no wind.
        residual: 2-norm of ``[v_b_dot, w_nb_b_dot]`` at the solution [SI].
        feasible: False when the trim needs ``delta_t`` outside [0, 1] (then clamped),
            a surface beyond ``Airframe.delta_max``, or did not converge.
    """

    alpha: float
    beta: float
    delta: FloatArray
    x: FloatArray
    residual: float
    feasible: bool


class TrimError(ValueError):
    """Raised by :func:`trim` (``strict=True``) when no feasible trim exists."""


# --------------------------------------------------------------------------------------
# Constants derived once per Airframe.


class _Consts:
    __slots__ = (
        "af m inv_m mg kq CL0 CLa M_stall s_a s_b CDp k_ind post_stall "
        "K0 KF Kd IDX SGN "
        "p_a p_b0 p_b1 p_c2 p_ci0 p_cV p_d2 p_d1 p_e1 p_e0 kJ kT CT A0 A1 A2"
    ).split()


_CONSTS: dict[int, _Consts] = {}

# R_b_n entries (row-major) as 1*C + sum of two signed products of quaternion
# components: R = I + 2 eta S(eps) + 2 S(eps)^2 in the "1 - 2(y^2 + z^2)" form.
# Each entry: (C, (i, j, s), (k, l, t)) meaning C + s*q_i*q_j + t*q_k*q_l.
_R_TERMS = (
    (1.0, (2, 2, -2.0), (3, 3, -2.0)),
    (0.0, (1, 2, 2.0), (0, 3, -2.0)),
    (0.0, (1, 3, 2.0), (0, 2, 2.0)),
    (0.0, (1, 2, 2.0), (0, 3, 2.0)),
    (1.0, (1, 1, -2.0), (3, 3, -2.0)),
    (0.0, (2, 3, 2.0), (0, 1, -2.0)),
    (0.0, (1, 3, 2.0), (0, 2, -2.0)),
    (0.0, (2, 3, 2.0), (0, 1, 2.0)),
    (1.0, (1, 1, -2.0), (2, 2, -2.0)),
)
_RI = np.array(
    [4 * t[1][0] + t[1][1] for t in _R_TERMS]
    + [4 * t[2][0] + t[2][1] for t in _R_TERMS]
)  # flat index into the (4, 4) outer product q_i q_j
_RS = np.array([t[1][2] for t in _R_TERMS] + [t[2][2] for t in _R_TERMS])[:, None]
_RC = np.array([t[0] for t in _R_TERMS])[:, None]


def _consts(af: Airframe) -> _Consts:
    """Precomputed constants of ``af`` (cached by identity; Airframe is frozen)."""
    entry = _CONSTS.get(id(af))
    if entry is not None and entry.af is af:
        return entry
    c = _Consts()
    c.af = af
    m, b, ch = af.mass, af.b, af.c
    c.m, c.inv_m, c.mg = m, 1.0 / m, m * af.gravity
    c.kq = 0.5 * af.rho * af.S_wing
    c.CL0, c.CLa, c.M_stall = af.C_L_0, af.C_L_alpha, af.M
    c.CDp, c.k_ind = af.C_D_p, 1.0 / (math.pi * af.e_oswald * af.AR)
    c.post_stall = af.post_stall_drag
    # Linear coefficient rows [C_L extra, C_Y, C_D extra, b C_l, c C_m, b C_n]
    # (row 1 times qbar S is already the body side force).
    # Features F = [alpha, beta, p/(2Va), q/(2Va), r/(2Va)].
    c.K0 = np.array([0.0, af.C_Y_0, 0.0, b * af.C_ell_0, ch * af.C_m_0, b * af.C_n_0])
    KF = np.array(
        [
            [0.0, 0.0, 0.0, ch * af.C_L_q, 0.0],
            [0.0, af.C_Y_beta, b * af.C_Y_p, 0.0, b * af.C_Y_r],
            [0.0, 0.0, 0.0, ch * af.C_D_q, 0.0],
            [0.0, b * af.C_ell_beta, b * b * af.C_ell_p, 0.0, b * b * af.C_ell_r],
            [ch * af.C_m_alpha, 0.0, 0.0, ch * ch * af.C_m_q, 0.0],
            [0.0, b * af.C_n_beta, b * b * af.C_n_p, 0.0, b * b * af.C_n_r],
        ]
    )
    c.KF = KF[:, :, None]
    # Control rows, columns [delta_e, delta_a, delta_r].
    c.Kd = np.array(
        [
            [af.C_L_delta_e, 0.0, 0.0],
            [0.0, af.C_Y_delta_a, af.C_Y_delta_r],
            [af.C_D_delta_e, 0.0, 0.0],
            [0.0, b * af.C_ell_delta_a, b * af.C_ell_delta_r],
            [ch * af.C_m_delta_e, 0.0, 0.0],
            [0.0, b * af.C_n_delta_a, b * af.C_n_delta_r],
        ]
    )
    # Rigid body: Beard & McLain Gamma form of J w_dot = -w x J w + tau.
    Jx, Jy, Jz, Jxz = af.Jx, af.Jy, af.Jz, af.Jxz
    G = Jx * Jz - Jxz**2
    g1 = Jxz * (Jx - Jy + Jz) / G
    g2 = (Jz * (Jz - Jy) + Jxz**2) / G
    g5 = (Jz - Jx) / Jy
    g6 = Jxz / Jy
    g7 = ((Jx - Jy) * Jx + Jxz**2) / G
    # Source rows S (36, n): S[3 i + j] = Z_i w_j, Z = [v_b, q_nb, w_nb_b] (10 rows),
    # then S[30:33] = f_b, S[33:36] = tau_b. Each of the 10 outputs
    # [v_dot, q_dot, w_dot] is a signed sum of 5 entries (zero-padded): v x w + f/m,
    # 0.5 q (x) [0, w], and the Gamma-form gyroscopic and J^-1 tau terms.
    u, e, w = (0, 1, 2), (3, 4, 5, 6), (7, 8, 9)

    def P(i, j):  # index of Z_i * w_j
        return 3 * i + j

    f, t = (30, 31, 32), (33, 34, 35)
    im = 1.0 / m
    terms = [
        [(P(u[1], 2), 1.0), (P(u[2], 1), -1.0), (f[0], im)],
        [(P(u[2], 0), 1.0), (P(u[0], 2), -1.0), (f[1], im)],
        [(P(u[0], 1), 1.0), (P(u[1], 0), -1.0), (f[2], im)],
        [(P(e[1], 0), -0.5), (P(e[2], 1), -0.5), (P(e[3], 2), -0.5)],
        [(P(e[0], 0), 0.5), (P(e[2], 2), 0.5), (P(e[3], 1), -0.5)],
        [(P(e[0], 1), 0.5), (P(e[1], 2), -0.5), (P(e[3], 0), 0.5)],
        [(P(e[0], 2), 0.5), (P(e[1], 1), 0.5), (P(e[2], 0), -0.5)],
        [(P(w[0], 1), g1), (P(w[1], 2), -g2), (t[0], Jz / G), (t[2], Jxz / G)],
        [(P(w[0], 2), g5), (P(w[0], 0), -g6), (P(w[2], 2), g6), (t[1], 1.0 / Jy)],
        [(P(w[0], 1), g7), (P(w[1], 2), -g1), (t[0], Jxz / G), (t[2], Jx / G)],
    ]
    terms = [row + [(0, 0.0)] * (5 - len(row)) for row in terms]
    c.IDX = np.array([[t_[0] for t_ in row] for row in terms])
    c.SGN = np.array([[t_[1] for t_ in row] for row in terms])[:, :, None]
    # Propulsion (McLain): a W^2 + b W + c = 0, b = b1 Va + b0, c = c2 Va^2 + cdt.
    rho, D = af.rho, af.D_prop
    KQ = af.K_Q
    a = rho * D**5 * af.C_Q0 / (4.0 * math.pi**2)
    b0 = KQ * af.K_V / af.R_motor
    b1 = rho * D**4 * af.C_Q1 / (2.0 * math.pi)
    c2 = rho * D**3 * af.C_Q2
    c.p_a, c.p_b0, c.p_b1, c.p_c2 = a, b0, b1, c2
    c.p_ci0 = KQ * af.i0
    c.p_cV = -KQ * af.V_max / af.R_motor  # times delta_t
    s2a = 1.0 / (4.0 * a * a)  # (1/(2a))^2
    c.p_d2 = (b1 * b1 - 4.0 * a * c2) * s2a
    c.p_d1 = 2.0 * b1 * b0 * s2a
    c.p_e1, c.p_e0 = b1 / (2.0 * a), b0 / (2.0 * a)
    kJ = 2.0 * math.pi / D
    c.kJ = kJ
    kT = rho * D**4 / (4.0 * math.pi**2)
    kQ = rho * D**5 / (4.0 * math.pi**2)
    c.kT = kT
    c.CT = (af.C_T2, af.C_T1, af.C_T0)
    c.A0 = np.array([[kT * af.C_T0], [kQ * af.C_Q0]])
    c.A1 = np.array([[kT * af.C_T1 * kJ], [kQ * af.C_Q1 * kJ]])
    c.A2 = np.array([[kT * af.C_T2 * kJ**2], [kQ * af.C_Q2 * kJ**2]])
    # Stall blend: 1 - sigma = 1 / (s_a + s_b cosh(M alpha)) (PHYSICS §2.2 rewritten
    # with k = exp(M alpha0): e1 e2 = k^2, (1 + e1)(1 + e2) = 1 + k^2 + 2 k cosh).
    k = math.exp(af.M * af.alpha0)
    c.s_a, c.s_b = (1.0 + k * k) / (k * k), 2.0 / k
    _CONSTS[id(af)] = c
    return c


# --------------------------------------------------------------------------------------
# Component-major kernels: arrays are (k, n), one row per component.


def _rot9(Q: FloatArray) -> FloatArray:
    """(4, n) quaternion rows -> (9, n) rows of R_b_n, row-major."""
    T = (Q[:, None] * Q).reshape(16, -1)[_RI] * _RS
    return T[:9] + T[9:] + _RC


def _prop_T(c: _Consts, Va: FloatArray, Va2: FloatArray, K: FloatArray) -> FloatArray:
    """(2, n) rows [T_p, Q_p] (PHYSICS §2.3); ``K`` is the per-step throttle term.

    The motor root is ``W = sqrt(max(d2 Va^2 + d1 Va + K, 0)) - (e1 Va + e0)``
    (the quadratic formula with 1/(2a) folded in), and thrust and torque as
    polynomials in (W, Va),
    ``rho D^4 C_T(J) W^2 / (4 pi^2) = A0 W^2 + A1 Va W + A2 Va^2`` with
    ``J = 2 pi Va / (W D)``, which needs no division by W.
    """
    Om = np.sqrt(np.maximum(c.p_d2 * Va2 + c.p_d1 * Va + K, 0.0)) - (
        c.p_e1 * Va + c.p_e0
    )
    TQ = (c.A0 * Om + c.A1 * Va) * Om + c.A2 * Va2
    TQ *= Om >= 1.0  # guard: a stopped propeller gives nothing (PHYSICS §2.3)
    return TQ


def _aero_T(c: _Consts, V: FloatArray, W: FloatArray, R9: FloatArray, wind, gust):
    """Air data and aerodynamic feature rows shared by forces and allocation."""
    if wind is None:
        vr = V if gust is None else V - gust
    else:
        wind_b = (R9.reshape(3, 3, -1) * wind[:, None]).sum(0)  # R_n_b wind_n
        vr = V - wind_b if gust is None else V - wind_b - gust
    VV = vr * vr
    h2 = VV[0] + VV[2]
    Va2 = h2 + VV[1]
    Va = np.sqrt(Va2)
    alpha = np.arctan2(vr[2], vr[0])
    beta = np.arctan2(vr[1], np.sqrt(h2))
    return vr, Va2, Va, alpha, beta


def _coeffs_T(c: _Consts, lin0, Va, alpha, beta, W):
    """(6, n) linear coefficient rows (see ``_consts``), controls included via lin0."""
    n = Va.shape[0]
    F = np.empty((5, n))
    F[0] = alpha
    F[1] = beta
    np.multiply(W, 0.5 / np.maximum(Va, _TINY_VA), out=F[2:5])
    return lin0 + (c.KF * F).sum(1)


def _forces_T(c, X, lin0, K, wind, gust):
    """(6, n) rows [f_b, tau_b] and (9, n) R_b_n for the state rows X (13, n)."""
    V = X[3:6]
    W = X[10:13]
    R9 = _rot9(X[6:10])
    vr, Va2, Va, alpha, beta = _aero_T(c, V, W, R9, wind, gust)
    FM = _coeffs_T(c, lin0, Va, alpha, beta, W)
    # Nonlinear lift and drag in alpha (stall blend sigma, PHYSICS §2.2).
    sa = np.sin(alpha)
    ca = np.cos(alpha)
    linL = c.CLa * alpha + c.CL0
    s1 = 1.0 / (c.s_b * np.cosh(c.M_stall * alpha) + c.s_a)  # 1 - sigma
    s2 = sa * sa
    flat = np.copysign(s2, alpha) * (2.0 * ca)  # 2 sign(a) sin^2 a cos a
    CL = s1 * (linL - flat) + flat + FM[0]
    ind = c.k_ind * (linL * linL)
    if c.post_stall:
        flatD = 2.0 * np.abs(s2 * sa)
        ind = s1 * (ind - flatD) + flatD
    CD = ind + (FM[2] + c.CDp)
    qS = c.kq * Va2
    FM *= qS
    TQ = _prop_T(c, Va, Va2, K)
    FM[0] = (CL * sa - CD * ca) * qS + TQ[0]
    FM[2] = (CD * sa + CL * ca) * qS
    np.negative(FM[2], out=FM[2])
    FM[3] -= TQ[1]
    FM[:3] += c.mg * R9[6:9]  # gravity R_n_b [0, 0, m g]
    return FM, R9


def _rigid_T(c: _Consts, X: FloatArray, FM: FloatArray, R9: FloatArray) -> FloatArray:
    """(13, n) state derivative from state rows and force/moment rows (PHYSICS §2.1)."""
    n = X.shape[1]
    Xd = np.empty((13, n))
    np.sum(R9.reshape(3, 3, n) * X[3:6], axis=1, out=Xd[0:3])  # p_dot = R_b_n v_b
    S = np.empty((36, n))
    np.multiply(X[3:13, None], X[10:13], out=S[:30].reshape(10, 3, n))
    S[30:36] = FM
    np.sum(S[c.IDX] * c.SGN, axis=1, out=Xd[3:13])
    return Xd


def _deriv_T(c, X, lin0, K, wind, gust):
    FM, R9 = _forces_T(c, X, lin0, K, wind, gust)
    return _rigid_T(c, X, FM, R9)


def _controls_T(c: _Consts, D: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per-step constants from control rows D (4, n): (6, n) lin0, (n,) motor K."""
    lin0 = (c.Kd[:, :, None] * D[:3]).sum(1) + c.K0[:, None]
    return lin0, _motor_K(c, D[3])


def _motor_K(c: _Consts, delta_t: FloatArray) -> FloatArray:
    """Throttle-dependent part of the scaled motor discriminant (see ``_prop_T``)."""
    # b0^2 - 4 a c(delta_t) with c = ci0 + cV delta_t, times (1/(2a))^2.
    s2a = 0.25 / (c.p_a * c.p_a)
    return (c.p_b0 * c.p_b0 - 4.0 * c.p_a * c.p_ci0) * s2a - (
        4.0 * c.p_a * c.p_cV * s2a
    ) * delta_t


# --------------------------------------------------------------------------------------
# Public boundary: (n, k) arrays, cheap shape checks only.


def _batch(a: ArrayLike, k: int, name: str) -> tuple[FloatArray, bool]:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == k:
        return a[None], True
    if a.ndim != 2 or a.shape[1] != k:
        raise ValueError(f"{name} must have shape (n, {k}) or ({k},), got {a.shape}")
    return a, False


def _rows(a: ArrayLike | None, k: int, n: int, name: str) -> FloatArray | None:
    """(n, k) or (k,) -> contiguous (k, n) rows; None stays None."""
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64)
    if a.shape == (k,):
        return np.repeat(a[:, None], n, axis=1)
    if a.shape != (n, k):
        raise ValueError(f"{name} must have shape ({n}, {k}) or ({k},), got {a.shape}")
    return np.ascontiguousarray(a.T)


def air_data(x: ArrayLike, wind_n: ArrayLike | None, gust_b=None) -> AirData:
    """Air-relative velocity, airspeed, alpha and beta (PHYSICS §1.3).

    Args:
        x: (n, 13) or (13,) state.
        wind_n: (n, 3) or (3,) total wind in NED [m/s], or None for calm air.
        gust_b: optional (n, 3) or (3,) extra wind in body axes [m/s].

    Returns:
        :class:`AirData`; ``vr_b`` is ``v_b - R_n_b wind_n - gust_b``.
    """
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    X = np.ascontiguousarray(x2.T)
    c = None
    vr, _, Va, alpha, beta = _aero_T(
        c, X[3:6], X[10:13], _rot9(X[6:10]), _rows(wind_n, 3, n, "wind_n"),
        _rows(gust_b, 3, n, "gust_b"),
    )  # fmt: skip
    out = AirData(np.ascontiguousarray(vr.T), Va, alpha, beta)
    if single:
        return AirData(out.vr_b[0], out.Va[0], out.alpha[0], out.beta[0])
    return out


def propulsion(af: Airframe, Va: ArrayLike, delta_t: ArrayLike):
    """McLain motor and propeller model with its guards (PHYSICS §2.3).

    Args:
        af: airframe.
        Va: (...) airspeed [m/s].
        delta_t: (...) throttle in [0, 1], broadcast against Va.

    Returns:
        ``(T_p, Q_p)``: thrust along +x_b [N] (negative when windmilling) and
        propeller torque [N m] (enters the roll moment as ``-Q_p``), each (...).
    """
    c = _consts(af)
    Va, dt_ = np.broadcast_arrays(np.asarray(Va, float), np.asarray(delta_t, float))
    shape = Va.shape
    Va = Va.reshape(-1)
    TQ = _prop_T(c, Va, Va * Va, _motor_K(c, dt_.reshape(-1)))
    return TQ[0].reshape(shape), TQ[1].reshape(shape)


def forces_moments(
    af: Airframe,
    x: ArrayLike,
    delta: ArrayLike,
    wind_n: ArrayLike | None,
    gust_b: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Total body force (gravity + aerodynamics + thrust) and body moment.

    Args:
        af: airframe.
        x: (n, 13) or (13,) state.
        delta: (n, 4) or (4,) controls ``[delta_e, delta_a, delta_r, delta_t]``.
        wind_n: (n, 3) or (3,) total wind in NED [m/s], or None.
        gust_b: optional (n, 3) or (3,) extra wind in body axes [m/s].

    Returns:
        ``(f_b, tau_b)``: (n, 3) force [N] and (n, 3) moment about the CG [N m], body
        axes ((3,) each for a single aircraft).
    """
    c = _consts(af)
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    X = np.ascontiguousarray(x2.T)
    D = _rows(delta, 4, n, "delta")
    lin0, K = _controls_T(c, D)
    FM, _ = _forces_T(
        c, X, lin0, K, _rows(wind_n, 3, n, "wind_n"), _rows(gust_b, 3, n, "gust_b")
    )
    FM = FM.T
    if single:
        return FM[0, :3], FM[0, 3:]
    return FM[:, :3], FM[:, 3:]


def derivatives(
    af: Airframe, x: ArrayLike, f_b: ArrayLike, tau_b: ArrayLike
) -> FloatArray:
    """Rigid-body state derivative for given body force and moment (PHYSICS §2.1).

    Args:
        af: airframe (mass and inertia).
        x: (n, 13) or (13,) state.
        f_b: (n, 3) or (3,) total body force, gravity included [N].
        tau_b: (n, 3) or (3,) body moment [N m].

    Returns:
        (n, 13) or (13,) ``x_dot``; the quaternion part is ``0.5 q_nb (x) [0, w_nb_b]``.
    """
    c = _consts(af)
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    X = np.ascontiguousarray(x2.T)
    FM = np.concatenate((_rows(f_b, 3, n, "f_b"), _rows(tau_b, 3, n, "tau_b")))
    Xd = _rigid_T(c, X, FM, _rot9(X[6:10])).T
    return Xd[0] if single else Xd


def step(
    af: Airframe,
    x: ArrayLike,
    delta: ArrayLike,
    wind_n: ArrayLike | None,
    dt: float,
    gust_b: ArrayLike | None = None,
) -> FloatArray:
    """Advance the state by one fixed RK4 step; controls and wind held over the step.

    The quaternion is renormalised after the step. Controls are used as given (no
    saturation).

    Args:
        af: airframe.
        x: (n, 13) or (13,) state.
        delta: (n, 4) or (4,) controls.
        wind_n: (n, 3) or (3,) total wind in NED [m/s], or None for calm air.
        dt: step [s], e.g. 0.01.
        gust_b: optional (n, 3) or (3,) extra wind in body axes [m/s].

    Returns:
        (n, 13) or (13,) next state. A new array; for speed it is Fortran-ordered (the
        transpose of the internal (13, n) buffer), which only matters to code that
        relies on memory layout.
    """
    c = _consts(af)
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    X0 = np.ascontiguousarray(x2.T)  # no copy when x came from step()
    lin0, K = _controls_T(c, _rows(delta, 4, n, "delta"))
    wind = _rows(wind_n, 3, n, "wind_n")
    gust = _rows(gust_b, 3, n, "gust_b")
    h = 0.5 * dt
    k1 = _deriv_T(c, X0, lin0, K, wind, gust)
    k2 = _deriv_T(c, X0 + h * k1, lin0, K, wind, gust)
    k3 = _deriv_T(c, X0 + h * k2, lin0, K, wind, gust)
    k4 = _deriv_T(c, X0 + dt * k3, lin0, K, wind, gust)
    k2 += k3
    k2 *= 2.0
    k2 += k1
    k2 += k4
    k2 *= dt / 6.0
    k2 += X0
    Q = k2[6:10]
    Q /= np.sqrt((Q * Q).sum(0))
    return k2.T[0] if single else k2.T


def q_bw(alpha: ArrayLike, beta: ArrayLike) -> FloatArray:
    """Quaternion q_bw (rotates w into b; ``quat_to_matrix(q_bw) == R_w_b``), §1.3.

    ``q_bw = [cos(a/2), 0, -sin(a/2), 0] (x) [cos(b/2), 0, 0, sin(b/2)]``.

    Args:
        alpha: (...) angle of attack [rad].
        beta: (...) sideslip [rad].

    Returns:
        (..., 4).
    """
    alpha, beta = np.broadcast_arrays(np.asarray(alpha, float), np.asarray(beta, float))
    ca, sa = np.cos(0.5 * alpha), np.sin(0.5 * alpha)
    cb, sb = np.cos(0.5 * beta), np.sin(0.5 * beta)
    return np.stack((ca * cb, -sa * sb, -sa * cb, ca * sb), axis=-1)


def wind_frame(
    x: ArrayLike, wind_n: ArrayLike | None, gust_b: ArrayLike | None = None
) -> tuple[FloatArray, AirData]:
    """Wind-frame attitude ``q_nw = q_nb (x) q_bw`` and the air data.

    Args:
        x: (n, 13) or (13,) state.
        wind_n: (n, 3) or (3,) total wind in NED [m/s], or None.
        gust_b: optional (n, 3) or (3,) extra wind in body axes [m/s].

    Returns:
        ``(q_nw, air)``: (n, 4) (or (4,)) unit quaternion rotating w into n, and
        :class:`AirData`. By construction ``R_b_w vr_b = [Va, 0, 0]``.
    """
    air = air_data(x, wind_n, gust_b)
    x = np.asarray(x, dtype=np.float64)
    return quat_multiply(x[Q_NB], q_bw(air.alpha, air.beta)), air


def moment_allocation_terms(
    af: Airframe,
    Va: ArrayLike,
    alpha: ArrayLike,
    beta: ArrayLike,
    w_nb_b: ArrayLike,
    Q_p: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Affine moment model ``tau_b = tau0 + B @ [delta_a, delta_e, delta_r]`` (§5.3).

    Uses the same coefficient tables as :func:`forces_moments`, so that
    ``tau0 + B @ [da, de, dr]`` equals its moment exactly (up to rounding).

    Args:
        af: airframe.
        Va: (n,) airspeed [m/s].
        alpha, beta: (n,) aerodynamic angles [rad].
        w_nb_b: (n, 3) body rate [rad/s].
        Q_p: (n,) propeller torque [N m] (e.g. from :func:`propulsion`).

    Returns:
        ``(tau0, B)``: (n, 3) moment at zero deflection [N m] and (n, 3, 3) moment per
        radian of ``[delta_a, delta_e, delta_r]`` [N m/rad].
    """
    c = _consts(af)
    Va = np.atleast_1d(np.asarray(Va, dtype=np.float64))
    n = Va.shape[0]
    alpha = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (n,))
    beta = np.broadcast_to(np.asarray(beta, dtype=np.float64), (n,))
    W = _rows(w_nb_b, 3, n, "w_nb_b")
    K = _coeffs_T(c, np.repeat(c.K0[:, None], n, axis=1), Va, alpha, beta, W)
    qS = c.kq * (Va * Va)
    tau0 = (K[3:6] * qS).T.copy()
    tau0[:, 0] -= Q_p
    # Columns [da, de, dr] of Kd rows 3:6 (Kd columns are [de, da, dr]).
    B = c.Kd[3:6][:, [1, 0, 2]] * qS[:, None, None]
    return tau0, B


def thrust_for(af: Airframe, Va: ArrayLike, T_req: ArrayLike) -> FloatArray:
    """Throttle giving thrust ``T_req`` at airspeed ``Va`` (inverts :func:`propulsion`).

    Exact closed form instead of bisection: thrust is quadratic in the propeller speed
    Omega at fixed Va (``T = kT (C_T0 W^2 + C_T1 kJ Va W + C_T2 kJ^2 Va^2)``), and the
    motor balance ``a W^2 + b W + c(delta_t) = 0`` is linear in delta_t. The larger root
    (the branch where thrust rises with throttle) is taken. Results are clipped to
    [0, 1]; ``delta_t = 0`` where ``T_req <= T_p(Va, 0)`` (PHYSICS §2.3, §5.5), and 1
    where even full throttle is short.

    Args:
        af: airframe.
        Va: (...) airspeed [m/s].
        T_req: (...) required thrust [N], broadcast against Va.

    Returns:
        (...) throttle in [0, 1].
    """
    c = _consts(af)
    Va, T = np.broadcast_arrays(np.asarray(Va, float), np.asarray(T_req, float))
    kT, kJ = c.kT, c.kJ
    CT2, CT1, CT0 = c.CT
    # kT CT0 W^2 + kT CT1 kJ Va W + (kT CT2 kJ^2 Va^2 - T) = 0
    A = kT * CT0
    Bq = kT * CT1 * kJ * Va
    Cq = kT * CT2 * kJ * kJ * Va * Va - T
    disc = Bq * Bq - 4.0 * A * Cq
    Om = (np.sqrt(np.maximum(disc, 0.0)) - Bq) / (2.0 * A)
    # Motor: c = -(a W^2 + b W) = c2 Va^2 + ci0 + cV delta_t.
    a = c.p_a
    bq = c.p_b1 * Va + c.p_b0
    dt_ = (-(a * Om + bq) * Om - c.p_c2 * Va * Va - c.p_ci0) / c.p_cV
    T0, _ = propulsion(af, Va, 0.0)
    dt_ = np.where((T <= T0) | (disc < 0.0), 0.0, dt_)
    return np.clip(dt_, 0.0, 1.0)


# --------------------------------------------------------------------------------------
# Trim (PHYSICS §3.1).


def _trim_states(Va: float, gamma: float, Z: FloatArray):
    """States (13, k) and controls (4, k) for trim unknowns Z (6, k)."""
    alpha, beta = Z[0], Z[1]
    k = Z.shape[1]
    X = np.zeros((13, k))
    cb = np.cos(beta)
    X[3] = Va * np.cos(alpha) * cb
    X[4] = Va * np.sin(beta)
    X[5] = Va * np.sin(alpha) * cb
    th = 0.5 * (alpha + gamma)
    X[6] = np.cos(th)
    X[8] = np.sin(th)
    D = Z[[2, 3, 4, 5]]
    return X, D


def _trim_residual(c: _Consts, Va: float, gamma: float, Z: FloatArray) -> FloatArray:
    X, D = _trim_states(Va, gamma, Z)
    lin0, K = _controls_T(c, D)
    Xd = _deriv_T(c, X, lin0, K, None, None)
    return Xd[[3, 4, 5, 10, 11, 12]]


def _lm(c, Va, gamma, z0, free, iters=60, tol=1e-13):
    """Levenberg-Marquardt on the free unknowns; forward-difference Jacobian."""
    z = z0.copy()
    idx = np.flatnonzero(free)
    h = 1e-7
    lam = 1e-3
    Zp = np.repeat(z[:, None], idx.size + 1, axis=1)
    for _ in range(iters):
        Zp[:] = z[:, None]
        Zp[idx, np.arange(1, idx.size + 1)] += h
        Rk = _trim_residual(c, Va, gamma, Zp)
        r = Rk[:, 0]
        cost = r @ r
        if math.sqrt(cost) < tol:
            break
        Jm = (Rk[:, 1:] - r[:, None]) / h
        A = Jm.T @ Jm
        g = Jm.T @ r
        while True:
            dz = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -g)
            zn = z.copy()
            zn[idx] += dz
            rn = _trim_residual(c, Va, gamma, zn[:, None])[:, 0]
            if rn @ rn < cost:
                z = zn
                lam = max(lam * 0.1, 1e-12)
                break
            lam *= 10.0
            if lam > 1e12:
                break
        if lam > 1e12 or np.max(np.abs(dz)) < 1e-15:
            break
    r = _trim_residual(c, Va, gamma, z[:, None])[:, 0]
    return z, float(np.sqrt(r @ r))


@functools.lru_cache(maxsize=128)
def _trim_cached(af: Airframe, Va: float, gamma: float) -> Trim:
    c = _consts(af)
    z0 = np.array([0.05, 0.0, -0.1, 0.0, 0.0, 0.5])
    free = np.ones(6, dtype=bool)
    z, res = _lm(c, Va, gamma, z0, free)
    feasible = res < 1e-8
    if not (0.0 <= z[5] <= 1.0):
        z[5] = min(max(z[5], 0.0), 1.0)
        free[5] = False
        z, res = _lm(c, Va, gamma, z, free)
        feasible = False
    if np.any(np.abs(z[2:5]) > af.delta_max):
        feasible = False
    X, _ = _trim_states(Va, gamma, z[:, None])
    x = X[:, 0]
    delta = z[[2, 3, 4, 5]]
    x.setflags(write=False)
    delta.setflags(write=False)
    return Trim(float(z[0]), float(z[1]), delta, x, res, bool(feasible))


def trim(af: Airframe, Va: float, gamma: float = 0.0, *, strict: bool = True) -> Trim:
    """Straight, wings-level trim at airspeed Va and flight-path angle gamma (§3.1).

    Solves ``v_b_dot = 0, w_nb_b_dot = 0`` for ``(alpha, beta, delta_e, delta_a,
    delta_r, delta_t)`` by Levenberg-Marquardt (numpy only) from
    ``(0.05, 0, -0.1, 0, 0, 0.5)``, with ``theta = alpha + gamma``, ``phi = psi = 0``,
    ``w = 0``, no wind. If the solution needs ``delta_t`` outside [0, 1], the throttle
    is clamped and the other five unknowns are re-solved in the least-squares sense;
    such a trim (or one with a surface beyond ``af.delta_max``) is infeasible. Results
    are cached; the returned arrays are read-only.

    Args:
        af: airframe.
        Va: airspeed [m/s].
        gamma: flight-path angle [rad], positive climbing.
        strict: raise :class:`TrimError` if infeasible; otherwise return the result
            with ``feasible=False``.

    Returns:
        :class:`Trim`.

    Raises:
        TrimError: ``strict`` and the trim is infeasible (message gives the clamped
            throttle and residual).
    """
    if not (math.isfinite(Va) and Va > 0.0):
        raise ValueError(f"Va must be a positive airspeed [m/s], got {Va}")
    tr = _trim_cached(af, float(Va), float(gamma))
    if strict and not tr.feasible:
        raise TrimError(
            f"{af.name} cannot be trimmed at Va = {Va} m/s, gamma = {gamma} rad: "
            f"delta = {np.round(tr.delta, 4).tolist()} (delta_t clamped to [0, 1], "
            f"surfaces limited to +/-{af.delta_max} rad), residual "
            f"{tr.residual:.3g} (|[v_b_dot, w_dot]|)"
        )
    return tr


def trim_state(
    af: Airframe,
    Va: float,
    p_n: ArrayLike,
    heading: ArrayLike,
    gamma: float = 0.0,
    wind_n: ArrayLike | None = None,
) -> FloatArray:
    """Trimmed start state at position p_n, flying along ``heading`` through the air.

    The attitude is ``(phi, theta, psi) = (0, alpha + gamma, heading - psi_beta)``,
    where ``psi_beta`` (about beta) makes the horizontal air velocity point exactly
    along ``heading``; the air-relative velocity is the trim one, and the ground
    velocity is air + wind.

    Args:
        af: airframe.
        Va: airspeed [m/s].
        p_n: (..., 3) NED position [m].
        heading: (...) heading of the air velocity, from north towards east [rad].
        gamma: air-relative flight-path angle [rad].
        wind_n: optional (..., 3) mean wind in NED [m/s].

    Returns:
        (..., 13) state. Use :func:`trim` for the matching controls.
    """
    tr = trim(af, Va, gamma)
    p_n = np.asarray(p_n, dtype=np.float64)
    heading = np.asarray(heading, dtype=np.float64)
    shape = np.broadcast_shapes(p_n.shape[:-1], heading.shape)
    x = np.zeros(shape + (13,))
    x[..., 0:3] = p_n
    zero = np.zeros(shape)
    theta = tr.alpha + gamma
    u, v, w = tr.x[3:6]
    # the trim sideslip turns the air velocity off the body heading by this much
    psi_off = math.atan2(v, u * math.cos(theta) + w * math.sin(theta))
    q = quat_from_euler(np.stack((zero, zero + theta, heading - psi_off + zero), -1))
    x[..., 6:10] = q
    x[..., 3:6] = tr.x[3:6]
    if wind_n is not None:
        x[..., 3:6] += quat_rotate_inverse(q, np.asarray(wind_n, dtype=np.float64))
    return x
