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
import threading
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env.dynamics.airframe import AEROSONDE_50, Airframe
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
    "thrust_inverse",
    "ControlTerms",
    "control_workspace",
    "control_terms",
    "trim",
    "trim_state",
]

FloatArray = NDArray[np.float64]

P_N = np.s_[..., 0:3]
V_B = np.s_[..., 3:6]
Q_NB = np.s_[..., 6:10]
W_NB_B = np.s_[..., 10:13]

_TINY_VA = 1e-6  # m/s, floor on Va where it divides (rate non-dimensionalisation)
_NLIN = 9  # linear coefficient rows of the kernel (see _consts)
_SIGN_F = np.array([[1.0], [1.0], [-1.0]])
_ZERO0, _ONE0, _TWO0 = np.array(0.0), np.array(1.0), np.array(2.0)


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
        "s_a0 s_b0 K0 KF Kd gam KFL3 KdL3 K0L KP3 KTQ3 p_K0 p_K1 inv_alloc "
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
# Rows 0-8: R_b_n row-major; rows 9-17: its transpose row-major (entry (a, b) = R_ba).
_R18 = list(range(9)) + [3 * (e % 3) + e // 3 for e in range(9)]
_RIDX = (
    [4 * _R_TERMS[t][1][0] + _R_TERMS[t][1][1] for t in _R18],
    [4 * _R_TERMS[t][2][0] + _R_TERMS[t][2][1] for t in _R18],
)  # flat indices into the (4, 4) outer product q_i q_j
_RSGN = np.array([_R_TERMS[t][k][2] for k in (1, 2) for t in _R18])[:, None]
_RC18 = np.array([_R_TERMS[t][0] for t in _R18])[:, None]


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
    c.gam = (g1, g2, g5, g6, g7, G)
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
    c.s_a0, c.s_b0 = np.array(c.s_a), np.array(c.s_b)  # 0-d: cheaper ufunc operands
    # Kernel tables (see _Work). LIN rows: 0 C_L extra, 1 C_Y, 2 C_D extra (C_D_p in
    # the constant), 3 b C_l, 4 c C_m, 5 b C_n, 6 C_L0 + C_La alpha, 7 M alpha,
    # 8 sqrt(k_ind) (C_L0 + C_La alpha); features [alpha, beta, p/Va, q/Va, r/Va]
    # (the 1/2 of p b/(2 Va) is in the table).
    sk = math.sqrt(c.k_ind)
    KFL = np.zeros((_NLIN, 5))
    KFL[:6] = KF
    KFL[:6, 2:5] *= 0.5
    KFL[6, 0], KFL[7, 0], KFL[8, 0] = af.C_L_alpha, af.M, sk * af.C_L_alpha
    c.KFL3 = KFL[:, :, None]
    KdL = np.zeros((_NLIN, 3))
    KdL[:6] = c.Kd
    c.KdL3 = KdL[:, :, None]
    c.K0L = np.zeros(_NLIN)
    c.K0L[:6] = c.K0
    c.K0L[2] = af.C_D_p
    c.K0L[6], c.K0L[8] = af.C_L_0, sk * af.C_L_0
    # motor term K(delta_t) = p_K0 - p_K1 delta_t; rows [disc, -(e1 Va + e0)] from
    # features [Va^2, Va]; [T_p, Q_p] from features [Va^2, Va Omega, Omega^2].
    s2a = 0.25 / (a * a)
    c.p_K0 = (b0 * b0 - 4.0 * a * c.p_ci0) * s2a
    c.p_K1 = 4.0 * a * c.p_cV * s2a
    c.KP3 = np.array([[c.p_d2, c.p_d1], [0.0, -c.p_e1]])[:, :, None]
    c.KTQ3 = np.concatenate((c.A2, c.A1, c.A0), axis=1)[:, :, None]
    # Surface allocation: [b C_l, c C_m, b C_n] per radian of [de, da, dr] is
    # Kd[3:6]; delta qS = inv_alloc @ (tau - tau0), using its block structure.
    Km = c.Kd[3:6]
    det = Km[0, 1] * Km[2, 2] - Km[0, 2] * Km[2, 1]
    inv = np.zeros((3, 3))
    inv[0, 1] = 1.0 / Km[1, 0]
    inv[1, 0], inv[1, 2] = Km[2, 2] / det, -Km[0, 2] / det
    inv[2, 0], inv[2, 2] = -Km[2, 1] / det, Km[0, 1] / det
    c.inv_alloc = inv
    _CONSTS[id(af)] = c
    return c


# --------------------------------------------------------------------------------------
# Component-major kernel on a per-(airframe, n) workspace.
#
# All intermediate rows live in one (R, n) float64 buffer ``WS`` (one row per quantity,
# aircraft along the columns), so that any set of equally spaced rows is a strided view
# and one ufunc call handles several quantities, and the few small gathers
# (``np.take``) can pick source rows from anywhere in it. Nothing is allocated on the
# hot path except the returned arrays. Reductions run over short leading axes (<= 6
# terms, summed in order), transcendental functions only on contiguous rows, so every
# aircraft column sees the same operations whatever n is (bitwise batch == singles).


class _Rows:
    """Row allocator for the workspace layout."""

    def __init__(self) -> None:
        self.n = 0

    def __call__(self, k: int) -> int:
        r = self.n
        self.n += k
        return r


def _strided(a: FloatArray, shape, strides) -> FloatArray:
    return np.lib.stride_tricks.as_strided(a, shape, strides, writeable=True)


class _Work:
    """Preallocated buffers, views and gather tables for n aircraft of one airframe."""

    def __init__(
        self, c: _Consts, n: int, floor_va: float = _TINY_VA, user: int = 16
    ) -> None:
        self.c, self.n = c, n
        r = _Rows()
        self.r_x = (r(13), r(13))  # X0 (start of step) and XS (RK stage state)
        self.r_k = tuple(r(16) for _ in range(4))  # 13 derivative rows + wind_b (3)
        self.r_wind, self.r_gust, self.r_one, self.r_zero = r(3), r(3), r(1), r(1)
        self.r_p16, self.r_r18 = r(16), r(18)
        self.r_vr, self.r_vv = r(3), r(3)
        # B: 0 h2, 1 Va2, 2 sh = sqrt(h2), 3 Va, 4 Omega, 5 Va*Omega, 6 max(sh, tiny),
        # 7 max(Va, floor), 8 scale (Va2 or floored Va2), 9 Omega^2
        self.r_b = r(10)
        self.r_div, self.r_f, self.r_lin = r(3), r(5), r(_NLIN)
        self.r_ch, self.r_t1, self.r_t2, self.r_flat = r(1), r(1), r(1), r(1)
        self.r_clcd, self.r_m1, self.r_m2 = r(2), r(2), r(2)
        self.r_aer, self.r_pd, self.r_tq, self.r_s30 = r(6), r(2), r(2), r(30)
        self.r_user = r(user)  # rows for callers (control_terms, the autopilot)
        WS = self.WS = np.zeros((r.n, n))
        WS[self.r_one] = 1.0
        rs = WS.strides[0]
        self.rs = rs

        def v(r0: int, k: int = 1, step: int = 1) -> FloatArray:
            return WS[r0 : r0 + k * step : step] if k > 1 else WS[r0]

        self.v = v
        self.X = tuple(v(x, 13) for x in self.r_x)
        self.Q41 = tuple(v(x + 6, 4)[:, None] for x in self.r_x)
        self.Q14 = tuple(v(x + 6, 4)[None] for x in self.r_x)
        self.V = tuple(v(x + 3, 3) for x in self.r_x)
        self.W = tuple(v(x + 10, 3) for x in self.r_x)
        # [v_b; wind_n] as (2, 1, 3, n) for the [R v_b; R^T wind_n] products
        self.VW = tuple(
            _strided(WS[x + 3], (2, 1, 3, n), ((self.r_wind - x - 3) * rs, 0, rs, 8))
            for x in self.r_x
        )
        self.ZX = tuple(v(x + 3, 10)[:, None] for x in self.r_x)
        self.WX = tuple(v(x + 10, 3)[None] for x in self.r_x)
        self.K = tuple(v(k, 13) for k in self.r_k)
        self.KD = tuple(v(k + 3, 10) for k in self.r_k)
        self.WB = tuple(v(k + 13, 3) for k in self.r_k)
        self.OUT = tuple(_strided(WS[k], (2, 3, n), (13 * rs, rs, 8)) for k in self.r_k)
        self.wind, self.gust = v(self.r_wind, 3), v(self.r_gust, 3)
        self.P44 = v(self.r_p16, 16).reshape(4, 4, n)
        self.R18 = v(self.r_r18, 18)
        self.RR = self.R18.reshape(2, 3, 3, n)
        self.vr, self.vv = v(self.r_vr, 3), v(self.r_vv, 3)
        b = self.r_b
        self.B = v(b, 10)
        self.sqin, self.sqout, self.mx = v(b, 2), v(b + 2, 2), v(b + 6, 2)
        self.vaf = v(b + 1, 2, 2)  # [Va2, Va]
        self.vaom = v(b + 3, 2)  # [Va, Omega]
        self.vo_oo = v(b + 5, 2, 4)  # [Va Omega, Omega^2]
        self.tqf = v(b + 1, 3, 4)  # [Va2, Va Omega, Omega^2]
        self.div = v(self.r_div, 3)  # [cos a, tan b, sin a]
        self.saca = v(self.r_div + 2, 2, -2)
        self.casa = v(self.r_div, 2, 2)
        self.F = v(self.r_f, 5)
        self.F1 = self.F[None]
        self.LIN = v(self.r_lin, _NLIN)
        self.clcd = v(self.r_clcd, 2)
        self.m1, self.m2 = v(self.r_m1, 2), v(self.r_m2, 2)
        self.aer, self.tq = v(self.r_aer, 6), v(self.r_tq, 2)
        self.pd = v(self.r_pd, 2)
        self.S30 = v(self.r_s30, 30).reshape(10, 3, n)
        self.floor = np.array([[1e-300], [floor_va]])
        self.scale = WS[b + 1]  # row that scales the coefficients (Va2)
        # separate buffers (never gathered from)
        self.T36 = np.empty((36, n))
        self.PR = np.empty((2, 3, 3, n))
        self.LB = np.empty((_NLIN, 6, n))
        self.LB[:, 5] = c.K0L[:, None]
        self.LB5 = self.LB[:, :5]
        self.PB = np.empty((2, 3, n))
        self.PB[1, 2] = -c.p_e0
        self.PB2 = self.PB[:, :2]
        self.TB = np.empty((2, 3, n))
        self.GB = np.empty(n, dtype=bool)
        self.G50 = np.empty((50, n))
        self.G53 = self.G50.reshape(10, 5, n)
        self.QQ = np.empty((4, n))
        self.has_gust = False
        # gather tables with workspace row numbers
        p16 = self.r_p16
        self.RIDX = np.array(
            [p16 + i for i in _RIDX[0]] + [p16 + i for i in _RIDX[1]], dtype=np.intp
        )
        self.RIG_IDX, self.RIG_C = self._rigid_table(forces_given=False)

    def _rigid_table(self, forces_given: bool):
        """(50,) rows and (50, 1) coefficients of rigid-body derivative rows 3:13."""
        c, s30, aer = self.c, self.r_s30, self.r_aer
        r2 = self.r_r18 + 6  # R_b_n row 2: gravity direction in b
        t_row, q_row = self.r_tq, self.r_tq + 1

        def P(i, j):  # Z_i * w_j, Z = [v_b, q_nb, w_nb_b]
            return s30 + 3 * i + j

        g1, g2, g5, g6, g7, G = c.gam
        af = c.af
        Jx, Jy, Jz, Jxz = af.Jx, af.Jy, af.Jz, af.Jxz
        im = 1.0 / af.mass
        kf = im if forces_given else c.kq * im  # f rows: f_b, or coefficient * Va2
        kt = 1.0 if forces_given else c.kq
        u, e, w = (0, 1, 2), (3, 4, 5, 6), (7, 8, 9)
        rows = [
            [(P(u[1], 2), 1.0), (P(u[2], 1), -1.0), (aer, kf)],
            [(P(u[2], 0), 1.0), (P(u[0], 2), -1.0), (aer + 1, kf)],
            [(P(u[0], 1), 1.0), (P(u[1], 0), -1.0), (aer + 2, -kf)],
            [(P(e[1], 0), -0.5), (P(e[2], 1), -0.5), (P(e[3], 2), -0.5)],
            [(P(e[0], 0), 0.5), (P(e[2], 2), 0.5), (P(e[3], 1), -0.5)],
            [(P(e[0], 1), 0.5), (P(e[1], 2), -0.5), (P(e[3], 0), 0.5)],
            [(P(e[0], 2), 0.5), (P(e[1], 1), 0.5), (P(e[2], 0), -0.5)],
            [(P(w[0], 1), g1), (P(w[1], 2), -g2), (aer + 3, kt * Jz / G),
             (aer + 5, kt * Jxz / G)],
            [(P(w[0], 2), g5), (P(w[0], 0), -g6), (P(w[2], 2), g6),
             (aer + 4, kt / Jy)],
            [(P(w[0], 1), g7), (P(w[1], 2), -g1), (aer + 3, kt * Jxz / G),
             (aer + 5, kt * Jx / G)],
        ]  # fmt: skip
        if forces_given:
            rows[2][2] = (aer + 2, kf)
        else:
            for i in range(3):
                rows[i].append((r2 + i, af.gravity))
            rows[0].append((t_row, im))
            rows[7].append((q_row, -Jz / G))
            rows[9].append((q_row, -Jxz / G))
        rows = [row + [(self.r_zero, 0.0)] * (5 - len(row)) for row in rows]
        idx = np.array([t[0] for row in rows for t in row], dtype=np.intp)
        coef = np.array([t[1] for row in rows for t in row])[:, None]
        return idx, coef

    # ---------------------------------------------------------------- inputs
    def load_state(self, x2: FloatArray, wind_n, gust_b) -> None:
        """State (n, 13) into X0; wind (n, 3)/(3,)/None and body gust to their rows."""
        self.X[0][...] = x2.T
        if wind_n is None:
            self.wind.fill(0.0)
        else:
            self._load_rows(self.wind, wind_n, "wind_n")
        self.has_gust = gust_b is not None
        if self.has_gust:
            self._load_rows(self.gust, gust_b, "gust_b")

    def _load_rows(self, dst: FloatArray, a: ArrayLike, name: str) -> None:
        """A (3,) or (n, 3) vector into the (3, n) rows ``dst``."""
        a = np.asarray(a, dtype=np.float64)
        if a.shape == (3,):
            dst[...] = a[:, None]
        elif a.shape == (self.n, 3):
            dst[...] = a.T
        else:
            raise ValueError(
                f"{name} must have shape ({self.n}, 3) or (3,), got {a.shape}"
            )

    def load_controls(self, D: FloatArray) -> None:
        """Per-step constants from control rows D (4, n) (any strides)."""
        c = self.c
        lin0 = self.LB[:, 5]
        np.multiply(c.KdL3, D[None, :3], out=self.LB[:, :3])
        np.add.reduce(self.LB[:, :3], 1, None, lin0)
        np.add(lin0, c.K0L[:, None], out=lin0)
        self.motor_K(D[3])

    def motor_K(self, delta_t) -> None:
        c = self.c
        np.multiply(delta_t, -c.p_K1, out=self.PB[0, 2])
        np.add(self.PB[0, 2], c.p_K0, out=self.PB[0, 2])

    # ---------------------------------------------------------------- kernels
    def air(self, s: int, k: int) -> None:
        """Rotation, p_dot, air data and the features F of state s (0: X0, 1: XS)."""
        mul, add = np.multiply, np.add
        mul(self.Q41[s], self.Q14[s], out=self.P44)
        np.take(self.WS, self.RIDX, 0, self.T36, "clip")
        mul(self.T36, _RSGN, out=self.T36)
        add(self.T36[:18], self.T36[18:], out=self.R18)
        add(self.R18, _RC18, out=self.R18)
        mul(self.RR, self.VW[s], out=self.PR)
        add.reduce(self.PR, 2, None, self.OUT[k])  # [R v_b -> p_dot; R^T wind_n]
        vr, WS, b = self.vr, self.WS, self.r_b
        np.subtract(self.V[s], self.WB[k], out=vr)
        if self.has_gust:
            np.subtract(vr, self.gust, out=vr)
        vv = self.vv
        mul(vr, vr, out=vv)
        add(vv[0], vv[2], out=WS[b])
        add(WS[b], vv[1], out=WS[b + 1])
        np.sqrt(self.sqin, out=self.sqout)  # [sh, Va]
        np.maximum(self.sqout, self.floor, out=self.mx)
        np.divide(vr, WS[b + 6], out=self.div)  # [cos a, tan b, sin a]
        F = self.F
        np.arctan2(vr[2], vr[0], out=F[0])
        np.arctan(self.div[1], out=F[1])
        np.divide(self.W[s], WS[b + 7], out=F[2:5])  # (p, q, r) / Va

    def coeffs(self) -> None:
        """Linear coefficient rows LIN (see ``_consts``)."""
        np.multiply(self.c.KFL3, self.F1, out=self.LB5)
        np.add.reduce(self.LB, 1, None, self.LIN)

    def stall_den(self) -> None:
        """``1 / (1 - sigma) = s_a + s_b cosh(M alpha)`` into r_ch (PHYSICS §2.2)."""
        ch, c = self.WS[self.r_ch], self.c
        np.cosh(self.LIN[7], out=ch)
        np.multiply(ch, c.s_b0, out=ch)
        np.add(ch, c.s_a0, out=ch)

    def drag(self) -> None:
        """C_D into clcd[1] (post-stall drag needs :meth:`stall_den` first)."""
        WS, c, L = self.WS, self.c, self.LIN
        t2 = WS[self.r_t2]
        np.multiply(L[8], L[8], out=t2)  # k_ind (C_L0 + C_La alpha)^2
        if c.post_stall:
            t1, sa = WS[self.r_t1], self.div[2]
            np.multiply(sa, sa, out=t1)
            np.abs(sa, out=self.clcd[1])
            np.multiply(t1, self.clcd[1], out=t1)
            np.add(t1, t1, out=t1)  # 2 |sin a|^3
            np.subtract(t2, t1, out=t2)
            np.divide(t2, WS[self.r_ch], out=t2)
            np.add(t2, t1, out=t2)
        np.add(t2, L[2], out=self.clcd[1])

    def aero(self) -> None:
        """Stall-blended lift and drag; AER = [X, C_Y, -Z, b C_l, c C_m, b C_n] * Va2
        with X, Z the body-axis aerodynamic force coefficients (PHYSICS §2.2)."""
        WS, L = self.WS, self.LIN
        mul, add = np.multiply, np.add
        self.coeffs()
        ch, t1, t2 = WS[self.r_ch], WS[self.r_t1], WS[self.r_t2]
        flat = WS[self.r_flat]
        self.stall_den()
        sa = self.div[2]
        np.abs(sa, out=t1)
        mul(sa, self.div[0], out=t2)
        mul(t1, t2, out=flat)
        add(flat, flat, out=flat)  # 2 sign(a) sin^2 a cos a
        np.subtract(L[6], flat, out=t1)
        np.divide(t1, ch, out=t1)
        add(t1, flat, out=t1)
        add(t1, L[0], out=self.clcd[0])  # C_L
        self.drag()
        mul(self.clcd, self.saca, out=self.m1)  # [C_L sin a, C_D cos a]
        mul(self.clcd, self.casa, out=self.m2)  # [C_L cos a, C_D sin a]
        np.subtract(self.m1[0], self.m1[1], out=L[0])
        add(self.m2[0], self.m2[1], out=L[2])
        mul(L[0:6], self.scale, out=self.aer)

    def prop(self) -> None:
        """Thrust and torque [T_p, Q_p] rows (PHYSICS §2.3) at the motor term in PB.

        ``Omega = sqrt(max(d2 Va^2 + d1 Va + K, 0)) - (e1 Va + e0)`` (the quadratic
        formula with 1/(2a) folded in), and thrust and torque as polynomials in
        (Omega, Va): ``rho D^4 C_T(J) Omega^2 / (4 pi^2) = A0 Omega^2 + A1 Va Omega +
        A2 Va^2`` with ``J = 2 pi Va / (Omega D)``, which needs no division by Omega.
        A stopped propeller (Omega < 1 rad/s) gives nothing.
        """
        c, pd, WS, b = self.c, self.pd, self.WS, self.r_b
        np.multiply(c.KP3, self.vaf[None], out=self.PB2)
        np.add.reduce(self.PB, 1, None, pd)
        np.maximum(pd[0], _ZERO0, out=pd[0])
        np.sqrt(pd[0], out=pd[0])
        np.add(pd[0], pd[1], out=WS[b + 4])
        np.multiply(self.vaom, WS[b + 4], out=self.vo_oo)
        np.multiply(c.KTQ3, self.tqf[None], out=self.TB)
        np.add.reduce(self.TB, 1, None, self.tq)
        np.greater_equal(WS[b + 4], _ONE0, out=self.GB)
        np.multiply(self.tq, self.GB, out=self.tq)

    def rigid(self, s: int, k: int, idx=None, coef=None) -> None:
        """Rows 3:13 of the state derivative (PHYSICS §2.1) into K[k]."""
        np.multiply(self.ZX[s], self.WX[s], out=self.S30)
        np.take(self.WS, self.RIG_IDX if idx is None else idx, 0, self.G50, "clip")
        np.multiply(self.G50, self.RIG_C if coef is None else coef, out=self.G50)
        np.add.reduce(self.G53, 1, None, self.KD[k])

    def deriv(self, s: int, k: int) -> None:
        self.air(s, k)
        self.aero()
        self.prop()
        self.rigid(s, k)

    def rk4(self, dt: float) -> FloatArray:
        """One RK4 step from X0 with the loaded controls and wind; new (13, n) array."""
        mul, add = np.multiply, np.add
        X0, XS = self.X
        K1, K2, K3, K4 = self.K
        h, dt, dt6 = np.array(0.5 * dt), np.array(dt), np.array(dt / 6.0)
        self.deriv(0, 0)
        mul(K1, h, out=XS)
        add(XS, X0, out=XS)
        self.deriv(1, 1)
        mul(K2, h, out=XS)
        add(XS, X0, out=XS)
        self.deriv(1, 2)
        mul(K3, dt, out=XS)
        add(XS, X0, out=XS)
        self.deriv(1, 3)
        K2 += K3
        K2 *= _TWO0
        K2 += K1
        K2 += K4
        K2 *= dt6
        out = add(K2, X0)
        Q, QQ = out[6:10], self.QQ
        mul(Q, Q, out=QQ)
        nq = np.add.reduce(QQ, 0)
        np.sqrt(nq, out=nq)
        np.divide(Q, nq, out=Q)
        return out


_WORK: dict[tuple, _Work] = {}
_AIR_AF = AEROSONDE_50  # air data does not depend on the airframe


def _work(c: _Consts, n: int, tag: object = None, floor_va: float = _TINY_VA) -> _Work:
    """Cached workspace for (airframe, n, tag) in this thread."""
    key = (id(c), n, tag, floor_va, threading.get_ident())
    w = _WORK.get(key)
    if w is None or w.c is not c:
        if len(_WORK) > 64:
            _WORK.clear()
        w = _WORK[key] = _Work(c, n, floor_va)
    return w


def _coeffs_T(c: _Consts, lin0, Va, alpha, beta, W):
    """(6, n) linear coefficient rows (see ``_consts``), controls included via lin0."""
    n = Va.shape[0]
    F = np.empty((5, n))
    F[0] = alpha
    F[1] = beta
    np.multiply(W, 0.5 / np.maximum(Va, _TINY_VA), out=F[2:5])
    return lin0 + (c.KF * F).sum(1)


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
        :class:`AirData`; ``vr_b`` is ``v_b - R_n_b wind_n - gust_b``. The same
        arithmetic as inside :func:`step` (``beta = atan(v_r / sqrt(u_r^2 + w_r^2))``).
    """
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    w = _work(_consts(_AIR_AF), n, "air")
    w.load_state(x2, wind_n, gust_b)
    w.air(0, 0)
    out = AirData(w.vr.T.copy(), w.WS[w.r_b + 3].copy(), w.F[0].copy(), w.F[1].copy())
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
    w = _work(c, Va.shape[0], "prop")
    b = w.r_b
    w.WS[b + 3] = Va
    np.multiply(Va, Va, out=w.WS[b + 1])
    w.motor_K(dt_.reshape(-1))
    w.prop()
    return w.tq[0].reshape(shape).copy(), w.tq[1].reshape(shape).copy()


def _forces(w: _Work) -> tuple[FloatArray, FloatArray]:
    """(3, n) f_b (gravity, aerodynamics, thrust) and tau_b from the kernel rows."""
    c = w.c
    f = np.multiply(w.aer[0:3], c.kq * _SIGN_F)
    f[0] += w.tq[0]
    f += c.mg * w.R18[6:9]
    tau = np.multiply(w.aer[3:6], c.kq)
    tau[0] -= w.tq[1]
    return f, tau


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
    w = _work(c, n)
    w.load_state(x2, wind_n, gust_b)
    w.load_controls(_ctrl_rows(delta, n))
    w.air(0, 0)
    w.aero()
    w.prop()
    f, tau = _forces(w)
    if single:
        return f[:, 0], tau[:, 0]
    return f.T, tau.T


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
    w = _work(c, n, "deriv")
    if not hasattr(w, "RIG_F"):
        w.RIG_F = w._rigid_table(forces_given=True)
    w.load_state(x2, None, None)
    w.air(0, 0)  # p_dot = R_b_n v_b
    w.aer[0:3] = _rows(f_b, 3, n, "f_b")
    w.aer[3:6] = _rows(tau_b, 3, n, "tau_b")
    w.rigid(0, 0, *w.RIG_F)
    Xd = w.K[0].T.copy()
    return Xd[0] if single else Xd


def _ctrl_rows(delta: ArrayLike, n: int) -> FloatArray:
    """(4, n) control rows (a transposed view where possible)."""
    d = np.asarray(delta, dtype=np.float64)
    if d.shape == (n, 4):
        return d.T
    if d.shape == (4,):
        return np.broadcast_to(d[:, None], (4, n))
    raise ValueError(f"delta must have shape ({n}, 4) or (4,), got {d.shape}")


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
    w = _work(c, n)
    w.load_state(x2, wind_n, gust_b)
    w.load_controls(_ctrl_rows(delta, n))
    out = w.rk4(dt)
    return out[:, 0] if single else out.T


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


def thrust_inverse(
    af: Airframe, Va: FloatArray, Va2: FloatArray, T: FloatArray, T0: FloatArray
) -> FloatArray:
    """:func:`thrust_for` on (n,) rows, ``Va2 = Va^2`` and ``T0 = T_p(Va, 0)`` given.

    Returns a new (n,) array of throttles in [0, 1].
    """
    c = _consts(af)
    # kT (C_T0 W^2 + C_T1 kJ Va W + C_T2 kJ^2 Va^2) = T, larger root in W:
    # W = (sqrt(disc) - B) / (2 A), disc = B^2 - 4 A C = cd Va^2 + 4 A T.
    A = c.kT * c.CT[2]
    k1 = c.kT * c.CT[1] * c.kJ
    k2 = c.kT * c.CT[0] * c.kJ * c.kJ
    disc = np.multiply(Va2, k1 * k1 - 4.0 * A * k2)
    disc += (4.0 * A) * T
    bad = np.less(disc, 0.0)
    np.logical_or(bad, np.less_equal(T, T0), out=bad)
    Om = np.maximum(disc, 0.0)
    np.sqrt(Om, out=Om)
    Om *= 0.5 / A
    Om -= (0.5 * k1 / A) * Va
    # motor: a W^2 + (b1 Va + b0) W + c2 Va^2 + ci0 + cV delta_t = 0
    dt_ = np.multiply(Om, c.p_a)
    dt_ += c.p_b1 * Va
    dt_ += c.p_b0
    dt_ *= Om
    dt_ += c.p_c2 * Va2
    dt_ += c.p_ci0
    dt_ *= -1.0 / c.p_cV
    np.copyto(dt_, 0.0, where=bad)
    np.maximum(dt_, 0.0, out=dt_)
    np.minimum(dt_, 1.0, out=dt_)
    return dt_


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
    Va, T = np.broadcast_arrays(np.asarray(Va, float), np.asarray(T_req, float))
    shape = Va.shape
    Va, T = Va.reshape(-1), T.reshape(-1)
    T0, _ = propulsion(af, Va, 0.0)
    return thrust_inverse(af, Va, Va * Va, T, T0).reshape(shape)


class ControlTerms(NamedTuple):
    """What the autopilot needs of the model at the current state.

    (k, n) rows, views into the workspace, valid until its next use. ``Va_s`` is
    ``max(Va, Va_min)``, used for the rate non-dimensionalisation, the dynamic pressure
    ``qS = 1/2 rho S Va_s^2`` and the divisions.

    Attributes:
        X: (13, n) state rows.
        vr: (3, n) air-relative velocity in body axes [m/s].
        ab: (2, n) ``[alpha, beta]`` [rad].
        Va, Va2, Va_s: (n,) airspeed, its square (``|vr|^2``) and the floored airspeed.
        cacb: (n,) ``cos(alpha) cos(beta) = u_r / Va_s``.
        qS: (n,) ``1/2 rho S Va_s^2`` [N].
        tau0: (3, n) moment at zero surface deflection, propeller torque of
            ``delta_t_prev`` included [N m]; ``tau = tau0 + qS K_m [de, da, dr]``.
        F0: (n,) ``F_x^w`` (along the air velocity) of aerodynamics plus gravity,
            without thrust, at zero surface deflection [N] (PHYSICS §1.3, §5.5).
        dF: (3, n) its derivative by ``[delta_e, delta_a, delta_r]`` [N/rad] (exact:
            drag and side force are affine in the deflections, lift does no work
            along x_w).
        T0: (n,) ``T_p(Va, 0)`` [N].
    """

    X: FloatArray
    vr: FloatArray
    ab: FloatArray
    Va: FloatArray
    Va2: FloatArray
    Va_s: FloatArray
    cacb: FloatArray
    qS: FloatArray
    tau0: FloatArray
    F0: FloatArray
    dF: FloatArray
    T0: FloatArray


def control_workspace(af: Airframe, n: int, Va_min: float, extra: int = 0) -> _Work:
    """A private workspace for :func:`control_terms` (one per autopilot).

    ``extra`` more rows from ``w.r_user + 16`` on are left to the caller.
    """
    return _Work(_consts(af), int(n), float(Va_min), 16 + int(extra))


def control_terms(
    w: _Work, x: FloatArray, wind_n: ArrayLike, delta_t_prev: FloatArray
) -> ControlTerms:
    """Air data, moment and airspeed model terms at state x in one pass (§5.3, §5.5).

    Uses the kernel of :func:`step` (same air data, coefficient tables, stall-blended
    drag and propulsion), with zero surface deflections.

    Args:
        w: workspace from :func:`control_workspace`.
        x: (n, 13) state.
        wind_n: (n, 3) or (3,) total wind in NED [m/s].
        delta_t_prev: (n,) throttle for the propeller torque in ``tau0``.

    Returns:
        :class:`ControlTerms` (views into ``w``).
    """
    c, WS, b, u = w.c, w.WS, w.r_b, w.r_user
    mul = np.multiply
    w.load_state(x, wind_n, None)
    w.motor_K(delta_t_prev)
    w.air(0, 0)
    w.coeffs()
    if c.post_stall:
        w.stall_den()
    w.drag()
    L, vr, Va_s, sh = w.LIN, w.vr, WS[b + 7], WS[b + 2]
    qS, a, tau0, F0 = WS[u], WS[u + 1], WS[u + 2 : u + 5], WS[u + 5]
    dF = WS[u + 6 : u + 9]
    T0, cacb, t1, t2 = WS[u + 9], WS[u + 10], WS[u + 11], WS[u + 12]
    mul(Va_s, c.kq, out=a)  # qS / Va_s
    mul(a, Va_s, out=qS)
    w.prop()
    mul(L[3:6], qS, out=tau0)
    np.subtract(tau0[0], w.tq[1], out=tau0[0])
    # F_x^w = (vr . f) / Va_s: qS (C_Y v_r - C_D sh) for the aerodynamic force, and
    # m g (R_b_n vr)_z = m g (p_dot_z - wind_z) for gravity.
    mul(L[1], vr[1], out=t1)
    mul(w.clcd[1], sh, out=t2)
    np.subtract(t1, t2, out=t1)
    mul(t1, a, out=t1)
    np.subtract(w.K[0][2], w.wind[2], out=t2)
    mul(t2, c.mg, out=t2)
    np.divide(t2, Va_s, out=t2)
    np.add(t1, t2, out=F0)
    mul(a, sh, out=t1)
    mul(t1, -c.Kd[2, 0], out=dF[0])
    mul(a, vr[1], out=t2)
    mul(c.Kd[1, 1:, None], t2, out=dF[1:3])
    np.divide(vr[0], Va_s, out=cacb)
    w.PB[0, 2].fill(c.p_K0)
    w.prop()
    T0[...] = w.tq[0]
    return ControlTerms(
        w.X[0], vr, w.F[0:2], WS[b + 3], WS[b + 1], Va_s, cacb, qS, tau0, F0, dF, T0
    )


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
    w = _work(c, X.shape[1], "trim")
    w.load_state(X.T, None, None)
    w.load_controls(D)
    w.deriv(0, 0)
    return w.K[0][[3, 4, 5, 10, 11, 12]]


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
