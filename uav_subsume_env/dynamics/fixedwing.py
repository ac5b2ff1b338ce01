"""Six-DOF fixed-wing model, compiled per aircraft (PHYSICS.md §1.3, §2, §3).

Frames: n = NED (flat earth, inertial), b = body (x forward, y right, z down),
w = wind (x along the air-relative velocity). ``quat_to_matrix(q_nb) == R_b_n``.

State ``x (13,) = [p_n (0:3), v_b (3:6), q_nb (6:10), w_nb_b (10:13)]``: NED position
[m], body-axis ground velocity [m/s], unit quaternion rotating b into n, body rate
[rad/s]. Controls ``delta (4,) = [delta_e, delta_a, delta_r, delta_t]`` (rad x 3,
throttle in [0, 1]; not saturated here). ``wind_n (3,)`` is the total wind in NED
[m/s]; ``gust_b (3,)`` an extra wind in body axes (zeros in the env).

Every equation is written once, in a per-aircraft kernel (``*_k``, ``@njit``) that
takes the airframe as :class:`~uav_subsume_env.dynamics.airframe.AirframeParams`
(``Airframe.params``), 1-D views of one aircraft, and writes its results into output
arrays passed in (it allocates nothing):

* :func:`air_velocity_k`, :func:`air_terms_k`, :func:`air_data_k`: air data (§1.3);
* :func:`lift_drag_k`, :func:`side_moment_coefficients_k`: aerodynamics (§2.2);
* :func:`propulsion_k`, :func:`thrust_inverse_k`: motor and propeller (§2.3);
* :func:`forces_moments_k`, :func:`rigid_body_k`, :func:`derivatives_k`,
  :func:`rk4_step_k`: forces, the rigid body (§2.1), RK4;
* :func:`q_bw_k`, :func:`control_terms_k`, :func:`moment_allocation_k`: the wind frame
  and what the autopilot needs of the model (§5.3, §5.5).

The kernels are ``inline="always"`` (compiled into each caller: calling one with a
93-field params tuple and array views costs as much as a derivative) and
``error_model="numpy"`` (every division is guarded, and without ZeroDivisionError
paths numba prunes the reference counting of the array views; measured RK4 step of
one aircraft 0.4 us instead of 1.0 us).

The public functions (:func:`air_data`, :func:`forces_moments`, :func:`step`, ...) work
on a batch of n aircraft, ``(n, 13)``/``(n, 4)``/``(n, 3)`` (or single ``(13,)``/...
inputs for single outputs): they validate and broadcast, then run one compiled loop
over the kernels. Each aircraft sees the same operations whatever n is, so a batch
gives bitwise the same results as single calls.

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

from uav_subsume_env._jit import kernel, kernel_inline
from uav_subsume_env.dynamics.airframe import Airframe, AirframeParams
from uav_subsume_env.rotations import (
    quat_from_euler,
    quat_multiply_k,
    quat_normalize_k,
    quat_rotate_inverse,
    quat_rotate_inverse_k,
    quat_rotate_k,
)

__all__ = [
    "P_N",
    "V_B",
    "Q_NB",
    "W_NB_B",
    "TINY_VA",
    "AirData",
    "Trim",
    "TrimError",
    "ControlTerms",
    "AircraftControlTerms",
    "ControlWorkspace",
    # per-aircraft kernels
    "air_velocity_k",
    "air_terms_k",
    "air_data_k",
    "lift_drag_k",
    "side_moment_coefficients_k",
    "propulsion_k",
    "forces_moments_k",
    "rigid_body_k",
    "derivatives_k",
    "rk4_step_k",
    "rk4_steps_k",
    "q_bw_k",
    "thrust_inverse_k",
    "control_terms_k",
    "moment_allocation_k",
    # batched API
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

#: m/s, floor on Va where it divides (rate non-dimensionalisation) in the dynamics
TINY_VA = 1e-6
_TINY_H = 1e-300  # m/s, floor on sqrt(u_r^2 + w_r^2) in cos/sin(alpha), tan(beta)
_E3 = np.array([0.0, 0.0, 1.0])  # down, in n


class AirData(NamedTuple):
    """Air-relative quantities (PHYSICS §1.3).

    Attributes:
        vr_b: (n, 3) air-relative velocity in body axes [m/s].
        Va: (n,) airspeed [m/s].
        alpha: (n,) angle of attack ``atan2(w_r, u_r)`` [rad].
        beta: (n,) sideslip ``asin(v_r / Va)`` [rad] (computed as an atan).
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


class AircraftControlTerms(NamedTuple):
    """What the autopilot needs of the model for one aircraft (:func:`control_terms_k`).

    ``Va_s = max(Va, Va_min)`` is used for the rate non-dimensionalisation, the
    dynamic pressure ``qS = 1/2 rho S Va_s^2`` and the divisions.

    Attributes:
        Va, Va2, Va_s: airspeed [m/s], its square ``|vr_b|^2``, the floored airspeed.
        alpha, beta: aerodynamic angles [rad].
        cacb: ``cos(alpha) cos(beta) = u_r / Va_s``.
        qS: ``1/2 rho S Va_s^2`` [N].
        tau0_l, tau0_m, tau0_n: body moment at zero surface deflection, propeller
            torque of the previous throttle included [N m]; ``tau = tau0 + qS K_m
            [delta_e, delta_a, delta_r]``.
        F0: ``F_x^w`` (along the air velocity) of aerodynamics plus gravity, without
            thrust, at zero surface deflection [N] (PHYSICS §1.3, §5.5).
        dF_e, dF_a, dF_r: its derivative by ``delta_e, delta_a, delta_r`` [N/rad]
            (exact: drag and side force are affine in the deflections, lift does no
            work along x_w).
        T0: ``T_p(Va, 0)`` [N].
    """

    Va: float
    Va2: float
    Va_s: float
    alpha: float
    beta: float
    cacb: float
    qS: float
    tau0_l: float
    tau0_m: float
    tau0_n: float
    F0: float
    dF_e: float
    dF_a: float
    dF_r: float
    T0: float


# ======================================================================================
# Per-aircraft kernels


@kernel_inline
def air_velocity_k(x, wind_n, vr_b):
    """Air-relative velocity ``vr_b = v_b - R_n_b wind_n`` (PHYSICS §1.3) into vr_b."""
    quat_rotate_inverse_k(x[6:10], wind_n, vr_b)  # wind in b
    vr_b[0] = x[3] - vr_b[0]
    vr_b[1] = x[4] - vr_b[1]
    vr_b[2] = x[5] - vr_b[2]


@kernel_inline
def air_terms_k(vr_b, Va_floor):
    """Air data of the air-relative velocity vr_b (PHYSICS §1.3).

    Returns:
        ``(Va2, Va, Va_f, sh, sh_f, alpha, beta)``: ``Va2 = |vr_b|^2``, ``Va``, the
        floored ``Va_f = max(Va, Va_floor)``, ``sh = sqrt(u_r^2 + w_r^2)`` and
        ``sh_f = max(sh, 1e-300)`` (so ``cos(alpha) = u_r / sh_f``, ``sin(alpha) =
        w_r / sh_f``), ``alpha = atan2(w_r, u_r)``, ``beta = atan(v_r / sh_f)``
        (``= asin(v_r / Va)``).
    """
    u_r, v_r, w_r = vr_b[0], vr_b[1], vr_b[2]
    h2 = u_r * u_r + w_r * w_r
    Va2 = h2 + v_r * v_r
    sh = math.sqrt(h2)
    Va = math.sqrt(Va2)
    sh_f = max(sh, _TINY_H)
    Va_f = max(Va, Va_floor)
    alpha = math.atan2(w_r, u_r)
    beta = math.atan(v_r / sh_f)
    return Va2, Va, Va_f, sh, sh_f, alpha, beta


@kernel
def air_data_k(x, wind_n, gust_b, vr_b):
    """``vr_b = v_b - R_n_b wind_n - gust_b`` into vr_b; returns (Va, alpha, beta)."""
    air_velocity_k(x, wind_n, vr_b)
    vr_b[0] -= gust_b[0]
    vr_b[1] -= gust_b[1]
    vr_b[2] -= gust_b[2]
    _, Va, _, _, _, alpha, beta = air_terms_k(vr_b, TINY_VA)
    return Va, alpha, beta


@kernel_inline
def lift_drag_k(af, alpha, sin_a, cos_a, q_c_2Va, delta_e):
    """Stall-blended lift and drag coefficients ``(C_L, C_D)`` (PHYSICS §2.2).

    ``C_L = (1 - sigma) (C_L_0 + C_L_alpha alpha) + sigma 2 sign(alpha) sin^2(alpha)
    cos(alpha) + C_L_q c q / (2 Va) + C_L_delta_e delta_e``, with ``1 - sigma =
    1 / (stall_a + stall_b cosh(M alpha))``; ``C_D = C_D_p + k_ind (C_L_0 +
    C_L_alpha alpha)^2 + C_D_q c q / (2 Va) + C_D_delta_e delta_e``, the induced part
    blended towards the flat plate ``2 |sin(alpha)|^3`` if ``post_stall_drag``.

    Args:
        af: AirframeParams.
        alpha: angle of attack [rad]; sin_a, cos_a: its sine and cosine.
        q_c_2Va: non-dimensional pitch rate ``c q / (2 Va)``.
        delta_e: elevator [rad].
    """
    C_L_lin = af.C_L_alpha * alpha + af.C_L_0
    one_minus_sigma_inv = af.stall_b * math.cosh(af.M * alpha) + af.stall_a
    flat = abs(sin_a) * (sin_a * cos_a)
    flat = flat + flat  # 2 sign(alpha) sin^2(alpha) cos(alpha)
    C_L = (
        (C_L_lin - flat) / one_minus_sigma_inv
        + flat
        + (af.C_L_q * q_c_2Va + af.C_L_delta_e * delta_e)
    )
    C_D_ind = af.k_ind * C_L_lin * C_L_lin
    if af.post_stall_drag:
        plate = abs(sin_a) * (sin_a * sin_a)
        plate = plate + plate  # 2 |sin(alpha)|^3
        C_D_ind = (C_D_ind - plate) / one_minus_sigma_inv + plate
    C_D = C_D_ind + (af.C_D_q * q_c_2Va + af.C_D_delta_e * delta_e + af.C_D_p)
    return C_L, C_D


@kernel_inline
def side_moment_coefficients_k(
    af, alpha, beta, p_b_2Va, q_c_2Va, r_b_2Va, delta_e, delta_a, delta_r
):
    """Side force and moment coefficients ``(C_Y, C_ell, C_m, C_n)`` (PHYSICS §2.2).

    Linear in ``beta``, the non-dimensional rates ``b p / (2 Va)``, ``c q / (2 Va)``,
    ``b r / (2 Va)`` and the surfaces; ``C_m`` in alpha too.
    """
    C_Y = (
        af.C_Y_0
        + af.C_Y_beta * beta
        + af.C_Y_p * p_b_2Va
        + af.C_Y_r * r_b_2Va
        + af.C_Y_delta_a * delta_a
        + af.C_Y_delta_r * delta_r
    )
    C_ell = (
        af.C_ell_0
        + af.C_ell_beta * beta
        + af.C_ell_p * p_b_2Va
        + af.C_ell_r * r_b_2Va
        + af.C_ell_delta_a * delta_a
        + af.C_ell_delta_r * delta_r
    )
    C_m = (
        af.C_m_0 + af.C_m_alpha * alpha + af.C_m_q * q_c_2Va + af.C_m_delta_e * delta_e
    )
    C_n = (
        af.C_n_0
        + af.C_n_beta * beta
        + af.C_n_p * p_b_2Va
        + af.C_n_r * r_b_2Va
        + af.C_n_delta_a * delta_a
        + af.C_n_delta_r * delta_r
    )
    return C_Y, C_ell, C_m, C_n


@kernel_inline
def propulsion_k(af, Va, Va2, delta_t):
    """McLain motor and propeller (PHYSICS §2.3): ``(T_p, Q_p)`` [N, N m].

    The propeller speed is the larger root of the motor balance, ``W = sqrt(max(disc,
    0)) + W_Va Va + W_0`` (see ``AirframeParams``); thrust and torque are the
    polynomials ``T_Va2 Va^2 + T_VaW Va W + T_W2 W^2`` (the same with Q), which need no
    division by W. A stopped propeller (W < 1 rad/s) gives nothing. Thrust is
    negative when windmilling; the torque enters the roll moment as ``-Q_p``.

    Args:
        af: AirframeParams.
        Va: airspeed [m/s]; Va2: its square (as the caller has it).
        delta_t: throttle.
    """
    disc = (af.disc_Va2 * Va2 + af.disc_Va * Va) + (af.disc_dt * delta_t + af.disc_0)
    W = math.sqrt(max(disc, 0.0)) + (af.W_Va * Va + af.W_0)
    if not W >= 1.0:
        return 0.0, 0.0
    VaW, W2 = Va * W, W * W
    T_p = af.T_Va2 * Va2 + af.T_VaW * VaW + af.T_W2 * W2
    Q_p = af.Q_Va2 * Va2 + af.Q_VaW * VaW + af.Q_W2 * W2
    return T_p, Q_p


@kernel_inline
def forces_moments_k(af, x, delta, vr_b, f_b, tau_b):
    """Total body force (gravity, aerodynamics, thrust) and moment about the CG.

    Args:
        af: AirframeParams.
        x: (13,) state; delta: (4,) controls.
        vr_b: (3,) air-relative velocity (from :func:`air_velocity_k`).
        f_b, tau_b: (3,) outputs [N], [N m], body axes.

    Returns:
        ``(Va, alpha, beta)`` used.
    """
    Va2, Va, Va_f, sh, sh_f, alpha, beta = air_terms_k(vr_b, TINY_VA)
    cos_a, sin_a = vr_b[0] / sh_f, vr_b[2] / sh_f
    delta_e, delta_a, delta_r = delta[0], delta[1], delta[2]
    b_2Va, c_2Va = af.b / (2.0 * Va_f), af.c / (2.0 * Va_f)
    p_b_2Va, q_c_2Va, r_b_2Va = b_2Va * x[10], c_2Va * x[11], b_2Va * x[12]
    C_L, C_D = lift_drag_k(af, alpha, sin_a, cos_a, q_c_2Va, delta_e)
    C_Y, C_ell, C_m, C_n = side_moment_coefficients_k(
        af, alpha, beta, p_b_2Va, q_c_2Va, r_b_2Va, delta_e, delta_a, delta_r
    )
    T_p, Q_p = propulsion_k(af, Va, Va2, delta[3])
    qbar_S = af.rho_S_2 * Va2
    quat_rotate_inverse_k(x[6:10], _E3, f_b)  # gravity direction R_n_b e3
    # body axes: C_X = C_L sin(alpha) - C_D cos(alpha), C_Z = -C_L cos - C_D sin
    f_b[0] = qbar_S * (C_L * sin_a - C_D * cos_a) + T_p + af.mg * f_b[0]
    f_b[1] = qbar_S * C_Y + af.mg * f_b[1]
    f_b[2] = af.mg * f_b[2] - qbar_S * (C_L * cos_a + C_D * sin_a)
    tau_b[0] = qbar_S * af.b * C_ell - Q_p
    tau_b[1] = qbar_S * af.c * C_m
    tau_b[2] = qbar_S * af.b * C_n
    return Va, alpha, beta


@kernel_inline
def rigid_body_k(af, x, f_b, tau_b, x_dot):
    """Rigid-body state derivative for body force and moment (PHYSICS §2.1).

    ``p_n_dot = R_b_n v_b``, ``v_b_dot = -w x v_b + f_b / m``, ``q_nb_dot = 1/2 q_nb
    (x) [0, w]``, ``J w_dot = -w x J w + tau_b`` in Beard & McLain's Gamma form.
    f_b and tau_b may be views of x_dot (they are read first).
    """
    f_x, f_y, f_z = f_b[0], f_b[1], f_b[2]
    l, m, n = tau_b[0], tau_b[1], tau_b[2]
    u, v, w = x[3], x[4], x[5]
    p, q, r = x[10], x[11], x[12]
    quat_rotate_k(x[6:10], x[3:6], x_dot[0:3])
    x_dot[3] = v * r - w * q + f_x / af.mass
    x_dot[4] = w * p - u * r + f_y / af.mass
    x_dot[5] = u * q - v * p + f_z / af.mass
    q_dot = x_dot[6:10]
    q_dot[0], q_dot[1], q_dot[2], q_dot[3] = 0.0, p, q, r
    quat_multiply_k(x[6:10], q_dot, q_dot)
    for j in range(4):
        q_dot[j] *= 0.5
    x_dot[10] = (
        af.Gamma_1 * p * q - af.Gamma_2 * q * r + af.J_inv_xx * l + af.J_inv_xz * n
    )
    x_dot[11] = af.Gamma_5 * p * r - af.Gamma_6 * (p * p - r * r) + af.J_inv_yy * m
    x_dot[12] = (
        af.Gamma_7 * p * q - af.Gamma_1 * q * r + af.J_inv_xz * l + af.J_inv_zz * n
    )


@kernel_inline
def derivatives_k(af, x, delta, wind_n, gust_b, x_dot):
    """State derivative ``x_dot (13,)`` with controls and wind (PHYSICS §2)."""
    vr_b, f_b, tau_b = x_dot[0:3], x_dot[3:6], x_dot[10:13]  # scratch until the end
    air_velocity_k(x, wind_n, vr_b)
    vr_b[0] -= gust_b[0]
    vr_b[1] -= gust_b[1]
    vr_b[2] -= gust_b[2]
    forces_moments_k(af, x, delta, vr_b, f_b, tau_b)
    rigid_body_k(af, x, f_b, tau_b, x_dot)


@kernel_inline
def rk4_step_k(af, x, delta, wind_n, gust_b, dt, work, x_out):
    """One classical RK4 step of dt [s], controls and wind held; |q_nb| = 1 after.

    Args:
        af: AirframeParams.
        x: (13,) state; delta: (4,) controls; wind_n: (3,) total NED wind;
        gust_b: (3,) body-axis gust (zeros if none).
        dt: step [s].
        work: (4, 13) scratch.
        x_out: (13,) next state; may be x itself.
    """
    x_s, k, k1, acc = work[0], work[1], work[2], work[3]
    h, dt6 = 0.5 * dt, dt / 6.0
    for j in range(13):
        x_s[j] = x[j]
    for stage in range(4):  # one derivative call site: compiled once
        derivatives_k(af, x_s, delta, wind_n, gust_b, k)
        if stage == 0:  # k1
            for j in range(13):
                k1[j] = k[j]
                x_s[j] = k[j] * h + x[j]
        elif stage == 1:  # k2
            for j in range(13):
                acc[j] = k[j]
                x_s[j] = k[j] * h + x[j]
        elif stage == 2:  # k3
            for j in range(13):
                x_s[j] = k[j] * dt + x[j]
                acc[j] += k[j]
        else:  # k4: x + dt/6 (k1 + 2 (k2 + k3) + k4)
            for j in range(13):
                x_out[j] = (acc[j] * 2.0 + k1[j] + k[j]) * dt6 + x[j]
    quat_normalize_k(x_out[6:10], x_out[6:10])


@kernel_inline
def q_bw_k(alpha, beta, out):
    """q_bw (rotates w into b, §1.3): ``[cos(a/2), 0, -sin(a/2), 0] (x) [cos(b/2), 0, 0,
    sin(b/2)] = [ca cb, -sa sb, -sa cb, ca sb]`` into out (4,)."""
    ca, sa = math.cos(0.5 * alpha), math.sin(0.5 * alpha)
    cb, sb = math.cos(0.5 * beta), math.sin(0.5 * beta)
    out[0] = ca * cb
    out[1] = -(sa * sb)
    out[2] = -(sa * cb)
    out[3] = ca * sb


@kernel_inline
def thrust_inverse_k(af, Va, Va2, T, T0):
    """Throttle in [0, 1] giving thrust T at airspeed Va (inverts :func:`propulsion_k`).

    Thrust is quadratic in the propeller speed W at fixed Va, ``T_W2 W^2 + T_VaW Va W +
    T_Va2 Va^2 = T``; its larger root (thrust rising with throttle) into the motor
    balance, which is linear in delta_t. ``delta_t = 0`` where ``T <= T0 = T_p(Va,
    0)`` (PHYSICS §2.3, §5.5), 1 where even full throttle is short.
    """
    A = af.T_W2
    k1 = af.T_VaW
    disc = Va2 * (k1 * k1 - 4.0 * A * af.T_Va2) + (4.0 * A) * T
    if not (disc >= 0.0 and T > T0):  # (NaN included)
        return 0.0
    W = math.sqrt(disc) * (0.5 / A) - (0.5 * k1 / A) * Va
    # motor: a W^2 + (b1 Va + b0) W + c2 Va^2 + ci0 + cV delta_t = 0
    delta_t = (
        ((W * af.prop_a + af.prop_b1 * Va + af.prop_b0) * W + af.prop_c2 * Va2)
        + af.prop_ci0
    ) * (-1.0 / af.prop_cV)
    return min(max(delta_t, 0.0), 1.0)


@kernel_inline
def control_terms_k(af, x, wind_n, delta_t_prev, Va_min, vr_b):
    """Air data, moment and airspeed model terms of one aircraft (§5.3, §5.5).

    The equations of :func:`forces_moments_k` (same air data, coefficients,
    stall-blended drag and propulsion) at zero surface deflection, with the rates
    non-dimensionalised by ``Va_s = max(Va, Va_min)``.

    Args:
        af: AirframeParams.
        x: (13,) state; wind_n: (3,) total NED wind.
        delta_t_prev: throttle for the propeller torque in tau0.
        Va_min: floor on Va in divisions [m/s].
        vr_b: (3,) output, the air-relative velocity.

    Returns:
        :class:`AircraftControlTerms`.
    """
    quat_rotate_k(x[6:10], x[3:6], vr_b)  # v_n, only its down component is kept
    vr_n_z = vr_b[2] - wind_n[2]
    air_velocity_k(x, wind_n, vr_b)
    Va2, Va, Va_s, sh, sh_f, alpha, beta = air_terms_k(vr_b, Va_min)
    cos_a, sin_a = vr_b[0] / sh_f, vr_b[2] / sh_f
    b_2Va, c_2Va = af.b / (2.0 * Va_s), af.c / (2.0 * Va_s)
    p_b_2Va, q_c_2Va, r_b_2Va = b_2Va * x[10], c_2Va * x[11], b_2Va * x[12]
    _, C_D = lift_drag_k(af, alpha, sin_a, cos_a, q_c_2Va, 0.0)
    C_Y, C_ell, C_m, C_n = side_moment_coefficients_k(
        af, alpha, beta, p_b_2Va, q_c_2Va, r_b_2Va, 0.0, 0.0, 0.0
    )
    qS_Va = Va_s * af.rho_S_2
    qS = qS_Va * Va_s
    _, Q_p = propulsion_k(af, Va, Va2, delta_t_prev)
    T0, _ = propulsion_k(af, Va, Va2, 0.0)
    # F_x^w = (vr_b . f_b) / Va_s: qS (C_Y v_r - C_D sh) for the aerodynamic force
    # (lift does no work along x_w), m g (R_b_n vr_b)_z for gravity
    F0 = (C_Y * vr_b[1] - C_D * sh) * qS_Va + vr_n_z * af.mg / Va_s
    return AircraftControlTerms(
        Va,
        Va2,
        Va_s,
        alpha,
        beta,
        vr_b[0] / Va_s,
        qS,
        qS * af.b * C_ell - Q_p,
        qS * af.c * C_m,
        qS * af.b * C_n,
        F0,
        -af.C_D_delta_e * (qS_Va * sh),
        af.C_Y_delta_a * (qS_Va * vr_b[1]),
        af.C_Y_delta_r * (qS_Va * vr_b[1]),
        T0,
    )


@kernel_inline
def moment_allocation_k(af, Va, alpha, beta, w_nb_b, Q_p, tau0, B):
    """Affine moment model ``tau_b = tau0 + B [delta_a, delta_e, delta_r]`` (§5.3).

    The moment equations of :func:`forces_moments_k`: tau0 (3,) at zero deflection
    (propeller torque ``Q_p`` included), B (3, 3) per radian [N m/rad], ``qS = 1/2 rho S
    Va^2``, rates non-dimensionalised by ``max(Va, TINY_VA)``.
    """
    Va_f = max(Va, TINY_VA)
    b_2Va, c_2Va = af.b / (2.0 * Va_f), af.c / (2.0 * Va_f)
    _, C_ell, C_m, C_n = side_moment_coefficients_k(
        af,
        alpha,
        beta,
        b_2Va * w_nb_b[0],
        c_2Va * w_nb_b[1],
        b_2Va * w_nb_b[2],
        0.0,
        0.0,
        0.0,
    )
    qS = af.rho_S_2 * (Va * Va)
    tau0[0] = qS * af.b * C_ell - Q_p
    tau0[1] = qS * af.c * C_m
    tau0[2] = qS * af.b * C_n
    B[0, 0] = qS * af.b * af.C_ell_delta_a
    B[0, 1] = 0.0
    B[0, 2] = qS * af.b * af.C_ell_delta_r
    B[1, 0] = 0.0
    B[1, 1] = qS * af.c * af.C_m_delta_e
    B[1, 2] = 0.0
    B[2, 0] = qS * af.b * af.C_n_delta_a
    B[2, 1] = 0.0
    B[2, 2] = qS * af.b * af.C_n_delta_r


# ======================================================================================
# Compiled loops over aircraft (the batched API below is a thin wrapper around them)


@kernel
def _air_data_loop(x, wind_n, gust_b, vr_b, air):
    for i in range(x.shape[0]):
        air[i, 0], air[i, 1], air[i, 2] = air_data_k(
            x[i], wind_n[i], gust_b[i], vr_b[i]
        )


@kernel
def _propulsion_loop(af, Va, delta_t, out):
    for i in range(Va.shape[0]):
        out[i, 0], out[i, 1] = propulsion_k(af, Va[i], Va[i] * Va[i], delta_t[i])


@kernel
def _forces_moments_loop(af, x, delta, wind_n, gust_b, f_b, tau_b, vr_b):
    for i in range(x.shape[0]):
        air_velocity_k(x[i], wind_n[i], vr_b)
        for j in range(3):
            vr_b[j] -= gust_b[i, j]
        forces_moments_k(af, x[i], delta[i], vr_b, f_b[i], tau_b[i])


@kernel
def _rigid_body_loop(af, x, f_b, tau_b, x_dot):
    for i in range(x.shape[0]):
        rigid_body_k(af, x[i], f_b[i], tau_b[i], x_dot[i])


@kernel
def _derivatives_loop(af, x, delta, wind_n, gust_b, x_dot):
    for i in range(x.shape[0]):
        derivatives_k(af, x[i], delta[i], wind_n[i], gust_b[i], x_dot[i])


@kernel
def _step_loop(af, x, delta, wind_n, gust_b, dt, x_out, work):
    for i in range(x.shape[0]):
        rk4_step_k(af, x[i], delta[i], wind_n[i], gust_b[i], dt, work, x_out[i])


@kernel
def rk4_steps_k(af, i0, i1, live, x, delta, wind_n, gust_b, dt, work, x_out):
    """:func:`rk4_step_k` (inlined) for the aircraft i0 <= i < i1 with ``live[i]``
    (the driver's entry, one call per env and substep); n-first arrays: live (n,)
    bool, x and x_out (n, 13) (may be the same array), delta (n, 4), wind_n and gust_b
    (n, 3), work (n, 4, 13) scratch."""
    for i in range(i0, i1):
        if live[i]:
            rk4_step_k(af, x[i], delta[i], wind_n[i], gust_b[i], dt, work[i], x_out[i])


@kernel
def _q_bw_loop(alpha, beta, out):
    for i in range(alpha.shape[0]):
        q_bw_k(alpha[i], beta[i], out[i])


@kernel
def _wind_frame_loop(x, wind_n, gust_b, vr_b, air, q_nw):
    for i in range(x.shape[0]):
        Va, alpha, beta = air_data_k(x[i], wind_n[i], gust_b[i], vr_b[i])
        air[i, 0], air[i, 1], air[i, 2] = Va, alpha, beta
        q_bw_k(alpha, beta, q_nw[i])
        quat_multiply_k(x[i, 6:10], q_nw[i], q_nw[i])  # q_nw = q_nb (x) q_bw


@kernel
def _moment_allocation_loop(af, Va, alpha, beta, w_nb_b, Q_p, tau0, B):
    for i in range(Va.shape[0]):
        moment_allocation_k(
            af, Va[i], alpha[i], beta[i], w_nb_b[i], Q_p[i], tau0[i], B[i]
        )


@kernel
def _thrust_inverse_loop(af, Va, Va2, T, T0, out):
    for i in range(Va.shape[0]):
        out[i] = thrust_inverse_k(af, Va[i], Va2[i], T[i], T0[i])


@kernel
def _control_terms_loop(af, x, wind_n, delta_t_prev, Va_min, vr_b, out):
    for i in range(x.shape[0]):
        ct = control_terms_k(af, x[i], wind_n[i], delta_t_prev[i], Va_min, vr_b[i])
        for j in range(len(ct)):
            out[j, i] = ct[j]


# ======================================================================================
# Public boundary: (n, k) arrays, cheap shape checks only.


def _params(af: Airframe | AirframeParams) -> AirframeParams:
    return af if isinstance(af, AirframeParams) else af.params


def _batch(a: ArrayLike, k: int, name: str) -> tuple[FloatArray, bool]:
    """(n, k) C-contiguous float64 and whether the input was a single (k,) row."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == k:
        return np.ascontiguousarray(_finite(a, name)[None]), True
    if a.ndim != 2 or a.shape[1] != k:
        raise ValueError(f"{name} must have shape (n, {k}) or ({k},), got {a.shape}")
    return np.ascontiguousarray(_finite(a, name)), False


def _finite(a: FloatArray, name: str) -> FloatArray:
    """``a`` ((k,) or (n, k)) itself, or a ValueError naming ``name`` and its first
    row with a non-finite value."""
    rows = np.atleast_2d(a)
    bad = ~np.isfinite(rows).all(axis=1)
    if bad.any():
        r = int(np.argmax(bad))
        raise ValueError(f"{name} has non-finite values (row {r}: {rows[r].tolist()})")
    return a


def _rows(a: ArrayLike | None, k: int, n: int, name: str) -> FloatArray:
    """(n, k) or (k,) -> C-contiguous (n, k); None -> zeros."""
    if a is None:
        return np.zeros((n, k))
    a = np.asarray(a, dtype=np.float64)
    if a.shape == (k,):
        return np.ascontiguousarray(np.broadcast_to(_finite(a, name), (n, k)))
    if a.shape != (n, k):
        raise ValueError(f"{name} must have shape ({n}, {k}) or ({k},), got {a.shape}")
    return np.ascontiguousarray(_finite(a, name))


def _flat(*arrays: ArrayLike) -> tuple[tuple[int, ...], list[FloatArray]]:
    """Broadcast to one shape; return it and contiguous 1-D float64 copies."""
    b = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in arrays))
    return b[0].shape, [np.ascontiguousarray(v).reshape(-1) for v in b]


def air_data(x: ArrayLike, wind_n: ArrayLike | None, gust_b=None) -> AirData:
    """Air-relative velocity, airspeed, alpha and beta (PHYSICS §1.3).

    Args:
        x: (n, 13) or (13,) state.
        wind_n: (n, 3) or (3,) total wind in NED [m/s], or None for calm air.
        gust_b: optional (n, 3) or (3,) extra wind in body axes [m/s].

    Returns:
        :class:`AirData`; ``vr_b`` is ``v_b - R_n_b wind_n - gust_b``. The same
        kernel as inside :func:`step` (``beta = atan(v_r / sqrt(u_r^2 + w_r^2))``).
    """
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    vr_b, air = np.empty((n, 3)), np.empty((n, 3))
    wind, gust = _rows(wind_n, 3, n, "wind_n"), _rows(gust_b, 3, n, "gust_b")
    _air_data_loop(x2, wind, gust, vr_b, air)
    if single:
        return AirData(vr_b[0], air[0, 0], air[0, 1], air[0, 2])
    return AirData(vr_b, air[:, 0].copy(), air[:, 1].copy(), air[:, 2].copy())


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
    shape, (Va, dt_) = _flat(Va, delta_t)
    out = np.empty((Va.shape[0], 2))
    _propulsion_loop(_params(af), Va, dt_, out)
    return out[:, 0].reshape(shape), out[:, 1].reshape(shape)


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
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    f_b, tau_b = np.empty((n, 3)), np.empty((n, 3))
    _forces_moments_loop(
        _params(af),
        x2,
        _rows(delta, 4, n, "delta"),
        _rows(wind_n, 3, n, "wind_n"),
        _rows(gust_b, 3, n, "gust_b"),
        f_b,
        tau_b,
        np.empty(3),
    )
    return (f_b[0], tau_b[0]) if single else (f_b, tau_b)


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
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    x_dot = np.empty((n, 13))
    _rigid_body_loop(
        _params(af), x2, _rows(f_b, 3, n, "f_b"), _rows(tau_b, 3, n, "tau_b"), x_dot
    )
    return x_dot[0] if single else x_dot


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
        (n, 13) or (13,) next state (a new array).

    Raises:
        ValueError: a wrong shape, a non-finite input or a dt that is not > 0.
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite step > 0 [s], got {dt!r}")
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    x_out = np.empty((n, 13))
    _step_loop(
        _params(af),
        x2,
        _rows(delta, 4, n, "delta"),
        _rows(wind_n, 3, n, "wind_n"),
        _rows(gust_b, 3, n, "gust_b"),
        float(dt),
        x_out,
        np.empty((4, 13)),
    )
    return x_out[0] if single else x_out


def q_bw(alpha: ArrayLike, beta: ArrayLike) -> FloatArray:
    """Quaternion q_bw (rotates w into b; ``quat_to_matrix(q_bw) == R_w_b``), §1.3.

    ``q_bw = [cos(a/2), 0, -sin(a/2), 0] (x) [cos(b/2), 0, 0, sin(b/2)]``.

    Args:
        alpha: (...) angle of attack [rad].
        beta: (...) sideslip [rad].

    Returns:
        (..., 4).
    """
    shape, (alpha, beta) = _flat(alpha, beta)
    out = np.empty((alpha.shape[0], 4))
    _q_bw_loop(alpha, beta, out)
    return out.reshape(shape + (4,))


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
    x2, single = _batch(x, 13, "x")
    n = x2.shape[0]
    vr_b, air, q_nw = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
    wind, gust = _rows(wind_n, 3, n, "wind_n"), _rows(gust_b, 3, n, "gust_b")
    _wind_frame_loop(x2, wind, gust, vr_b, air, q_nw)
    if single:
        return q_nw[0], AirData(vr_b[0], air[0, 0], air[0, 1], air[0, 2])
    return q_nw, AirData(vr_b, air[:, 0].copy(), air[:, 1].copy(), air[:, 2].copy())


def moment_allocation_terms(
    af: Airframe,
    Va: ArrayLike,
    alpha: ArrayLike,
    beta: ArrayLike,
    w_nb_b: ArrayLike,
    Q_p: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Affine moment model ``tau_b = tau0 + B @ [delta_a, delta_e, delta_r]`` (§5.3).

    Uses the moment equations of :func:`forces_moments`, so that ``tau0 + B @ [da,
    de, dr]`` equals its moment (up to rounding).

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
    Va = np.ascontiguousarray(np.atleast_1d(np.asarray(Va, dtype=np.float64)))
    n = Va.shape[0]
    _, (alpha, beta, Q_p) = _flat(
        np.broadcast_to(np.asarray(alpha, float), (n,)),
        np.broadcast_to(np.asarray(beta, float), (n,)),
        np.broadcast_to(np.asarray(Q_p, float), (n,)),
    )
    tau0, B = np.empty((n, 3)), np.empty((n, 3, 3))
    _moment_allocation_loop(
        _params(af), Va, alpha, beta, _rows(w_nb_b, 3, n, "w_nb_b"), Q_p, tau0, B
    )
    return tau0, B


def thrust_inverse(
    af: Airframe, Va: FloatArray, Va2: FloatArray, T: FloatArray, T0: FloatArray
) -> FloatArray:
    """:func:`thrust_for` on (n,) rows, ``Va2 = Va^2`` and ``T0 = T_p(Va, 0)`` given.

    Returns a new (n,) array of throttles in [0, 1].
    """
    shape, (Va, Va2, T, T0) = _flat(Va, Va2, T, T0)
    out = np.empty(Va.shape[0])
    _thrust_inverse_loop(_params(af), Va, Va2, T, T0, out)
    return out.reshape(shape)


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
    shape, (Va, T) = _flat(Va, T_req)
    T0, _ = propulsion(af, Va, 0.0)
    return thrust_inverse(af, Va, Va * Va, T, T0).reshape(shape)


class ControlTerms(NamedTuple):
    """What the autopilot needs of the model at the current state (batched).

    (k, n) rows (component-major; new arrays). Fields as in
    :class:`AircraftControlTerms`, stacked: ``ab = [alpha, beta]``, ``tau0 = [l, m,
    n]``, ``dF = [dF_e, dF_a, dF_r]``; ``X`` is the state, ``vr`` the air-relative
    velocity in body axes.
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


class ControlWorkspace(NamedTuple):
    """Airframe, batch size and airspeed floor for :func:`control_terms`."""

    af: AirframeParams
    n: int
    Va_min: float


def control_workspace(
    af: Airframe, n: int, Va_min: float, extra: int = 0
) -> ControlWorkspace:
    """The settings of :func:`control_terms` for n aircraft (``extra`` is unused)."""
    return ControlWorkspace(_params(af), int(n), float(Va_min))


def control_terms(
    w: ControlWorkspace, x: FloatArray, wind_n: ArrayLike, delta_t_prev: ArrayLike
) -> ControlTerms:
    """Air data, moment and airspeed model terms at state x (§5.3, §5.5).

    One compiled loop over :func:`control_terms_k`.

    Args:
        w: from :func:`control_workspace`.
        x: (n, 13) state.
        wind_n: (n, 3) or (3,) total wind in NED [m/s].
        delta_t_prev: (n,) throttle for the propeller torque in ``tau0``.

    Returns:
        :class:`ControlTerms`.
    """
    n = w.n
    x2 = _rows(x, 13, n, "x")
    dt_ = np.ascontiguousarray(np.broadcast_to(np.asarray(delta_t_prev, float), (n,)))
    vr_b = np.empty((n, 3))
    out = np.empty((len(AircraftControlTerms._fields), n))
    wind = _rows(wind_n, 3, n, "wind_n")
    _control_terms_loop(w.af, x2, wind, dt_, w.Va_min, vr_b, out)
    Va, Va2, Va_s, _, _, cacb, qS, _, _, _, F0, _, _, _, T0 = out
    return ControlTerms(
        x2.T, vr_b.T, out[3:5], Va, Va2, Va_s, cacb, qS, out[7:10], F0, out[11:14], T0
    )


# --------------------------------------------------------------------------------------
# Trim (PHYSICS §3.1): Levenberg-Marquardt in numpy around the compiled derivative.


def _trim_states(Va: float, gamma: float, Z: FloatArray):
    """States (k, 13) and controls (k, 4) for trim unknowns Z (6, k)."""
    alpha, beta = Z[0], Z[1]
    k = Z.shape[1]
    X = np.zeros((k, 13))
    cb = np.cos(beta)
    X[:, 3] = Va * np.cos(alpha) * cb
    X[:, 4] = Va * np.sin(beta)
    X[:, 5] = Va * np.sin(alpha) * cb
    th = 0.5 * (alpha + gamma)
    X[:, 6] = np.cos(th)
    X[:, 8] = np.sin(th)
    D = np.ascontiguousarray(Z[[2, 3, 4, 5]].T)
    return X, D


def _trim_residual(af: AirframeParams, Va: float, gamma: float, Z: FloatArray):
    """(6, k) ``[v_b_dot, w_nb_b_dot]`` of :func:`derivatives_k` at the trim states."""
    X, D = _trim_states(Va, gamma, Z)
    k = X.shape[0]
    x_dot = np.empty((k, 13))
    zero = np.zeros((k, 3))
    _derivatives_loop(af, X, D, zero, zero, x_dot)
    return x_dot[:, [3, 4, 5, 10, 11, 12]].T


def _lm(af, Va, gamma, z0, free, iters=60, tol=1e-13):
    """Levenberg-Marquardt on the free unknowns; forward-difference Jacobian."""
    z = z0.copy()
    idx = np.flatnonzero(free)
    h = 1e-7
    lam = 1e-3
    Zp = np.repeat(z[:, None], idx.size + 1, axis=1)
    for _ in range(iters):
        Zp[:] = z[:, None]
        Zp[idx, np.arange(1, idx.size + 1)] += h
        Rk = _trim_residual(af, Va, gamma, Zp)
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
            rn = _trim_residual(af, Va, gamma, zn[:, None])[:, 0]
            if rn @ rn < cost:
                z = zn
                lam = max(lam * 0.1, 1e-12)
                break
            lam *= 10.0
            if lam > 1e12:
                break
        if lam > 1e12 or np.max(np.abs(dz)) < 1e-15:
            break
    r = _trim_residual(af, Va, gamma, z[:, None])[:, 0]
    return z, float(np.sqrt(r @ r))


@functools.lru_cache(maxsize=128)
def _trim_cached(af: Airframe, Va: float, gamma: float) -> Trim:
    p = af.params
    z0 = np.array([0.05, 0.0, -0.1, 0.0, 0.0, 0.5])
    free = np.ones(6, dtype=bool)
    z, res = _lm(p, Va, gamma, z0, free)
    feasible = res < 1e-8
    if not (0.0 <= z[5] <= 1.0):
        z[5] = min(max(z[5], 0.0), 1.0)
        free[5] = False
        z, res = _lm(p, Va, gamma, z, free)
        feasible = False
    if np.any(np.abs(z[2:5]) > af.delta_max):
        feasible = False
    X, _ = _trim_states(Va, gamma, z[:, None])
    x = X[0]
    delta = z[[2, 3, 4, 5]]
    x.setflags(write=False)
    delta.setflags(write=False)
    return Trim(float(z[0]), float(z[1]), delta, x, res, bool(feasible))


def trim(af: Airframe, Va: float, gamma: float = 0.0, *, strict: bool = True) -> Trim:
    """Straight, wings-level trim at airspeed Va and flight-path angle gamma (§3.1).

    Solves ``v_b_dot = 0, w_nb_b_dot = 0`` (:func:`derivatives_k`) for ``(alpha, beta,
    delta_e, delta_a, delta_r, delta_t)`` by Levenberg-Marquardt from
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
