"""Attitude (sliding-mode, e_q+-) and airspeed (feedback-linearised) autopilot.

PHYSICS.md §5.1-5.5. The paper asks that ``(V~, e_q+-, w_dw) -> (0, 0, 0)`` (§2): the
wind frame w (x_w along the air-relative velocity) must track the desired frame d, and
the airspeed ``Va`` the desired ``Vd``. Its controller "[8]" was not found; this is our
design in that spirit:

* attitude error ``q_dw = q_nd* (x) q_nw = [eta~, eps~]``, ``e_q+- = [1 -+ eta~, eps~]``
  with the sign sigma held as state and flipped with hysteresis ``delta_h`` (§5.1);
* sliding surface ``s = w~ + lambda sigma eps~`` with ``w~ = w_nw_w - R_d_w w_nd_d``
  and a torque law inverting ``J w_dot = -w x J w + tau``, so ``s_dot = -K s`` (§5.2);
* moment allocation ``tau = tau0 + B [delta]``: a scalar solve for delta_e and a 2x2
  solve for (delta_a, delta_r), using the propeller torque of the previous throttle,
  then saturation at ``+-af.delta_max`` (§5.3);
* throttle: ``m Va_dot = T cos(alpha) cos(beta) + F0_x^w`` (F0: aerodynamic force plus
  gravity, without thrust) is feedback-linearised with PI action on ``V~`` and the
  thrust is inverted in closed form with :func:`fixedwing.thrust_inverse_k` (§5.5).

The model terms at the current state (air data, moment at zero deflection, F0_x^w and
its derivative by the surfaces, T_p(Va, 0)) come from :func:`fixedwing.control_terms_k`,
which uses the equations of :func:`fixedwing.forces_moments_k`; the aerodynamic model
exists only there.

Frames (PHYSICS.md §1): n = NED, b = body, w = wind, d = desired. ``q_ab`` rotates
b-vectors into a (``quat_to_matrix(q_ab) == R_b_a``); ``w_ab_c`` is the rate of b
relative to a, expressed in c.

The whole law for one aircraft is the compiled kernel :func:`autopilot_step_k` (run for
the rows i0 <= i < i1, one aircraft at a time), which reads :class:`AutopilotParams`
(airframe and gains) and reads and writes row ``i`` of the :class:`AutopilotState`
arrays (first axis = aircraft). :class:`Autopilot` is
the batched public API over a compiled loop of it; its ``params`` and ``state`` are
what a compiled driver passes to the kernel directly. Every aircraft sees the same
operations whatever n is, so a batch gives bitwise the same commands as single runs.
The driver calls it once per substep for the aircraft of a chunk of envs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import kernel, kernel_inline
from uav_subsume_env.dynamics.airframe import AEROSONDE_50, Airframe, AirframeParams
from uav_subsume_env.dynamics.fixedwing import (
    control_terms_k,
    forces_moments_k,
    q_bw_k,
    thrust_inverse_k,
)
from uav_subsume_env.rotations import (
    cross_k,
    quat_conjugate_k,
    quat_from_euler,
    quat_multiply_k,
    quat_rotate_inverse_k,
    quat_rotate_k,
    quat_to_matrix,  # noqa: F401  (used by the doctest below)
    update_error_sign_k,
)

__all__ = [
    "AutopilotGains",
    "AutopilotParams",
    "AutopilotState",
    "autopilot_params",
    "autopilot_state",
    "autopilot_step_k",
    "Autopilot",
    "coordinated_reference",
    "coordinated_rate",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


# --- gains ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AutopilotGains:
    """Gains of the attitude and airspeed loops (PHYSICS.md §5.2, §5.5).

    Overrides go through ``dataclasses.replace(AutopilotGains(), K=8.0)``.
    """

    lam: float = 1.5  # 1/s, lambda: sliding-surface slope, s = w~ + lam sigma eps~
    K: tuple[float, float, float] | float = 6.0  # 1/s, s_dot = -K s (per w-axis)
    delta_h: float = 0.1  # -, hysteresis half-width of the e_q+- sign switch
    k_V: float = 3.0  # 1/s, airspeed proportional gain (PHYSICS §5.5 PROTO: 0.5)
    k_I: float = 0.05  # 1/s^2, airspeed integral gain
    k_s: float = 0.0  # rad/s^2, boundary-layer robust term -k_s sat(s/phi); 0 = off
    phi: float = 0.1  # rad/s, boundary-layer width of the robust term
    exact_wind_rate: bool = False  # include w_bw^w from alpha_dot, beta_dot (§1.3)
    scale_lateral: bool = True  # on saturation scale (delta_a, delta_r) together
    cos_min: float = 0.5  # -, lower clamp on cos(alpha) cos(beta) in the thrust law
    Va_min: float = 1.0  # m/s, lower clamp on Va in divisions

    def __post_init__(self) -> None:
        K = self.K if isinstance(self.K, tuple) else (self.K,)
        if len(K) not in (1, 3):
            raise ValueError(f"AutopilotGains.K must be a float or a 3-tuple, got {K}")
        for name, val in (
            ("lam", self.lam),
            ("phi", self.phi),
            ("k_V", self.k_V),
            ("cos_min", self.cos_min),
            ("Va_min", self.Va_min),
            *((f"K[{i}]", k) for i, k in enumerate(K)),
        ):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"AutopilotGains.{name} must be > 0, got {val!r}")
        for name, val in (("k_I", self.k_I), ("k_s", self.k_s)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ValueError(f"AutopilotGains.{name} must be >= 0, got {val!r}")
        if not (0.0 <= self.delta_h < 1.0):
            raise ValueError(
                f"AutopilotGains.delta_h must be in [0, 1), got {self.delta_h!r}"
            )
        if self.cos_min > 1.0:
            raise ValueError(f"AutopilotGains.cos_min must be <= 1, got {self.cos_min}")

    @property
    def K_vec(self) -> FloatArray:
        """(3,) K per wind-frame axis [1/s]."""
        return np.broadcast_to(np.asarray(self.K, dtype=np.float64), (3,)).copy()


# --- compiled parameters and state ----------------------------------------------------


class AutopilotParams(NamedTuple):
    """Airframe and gains as :func:`autopilot_step_k` reads them (from the gains).

    Attributes:
        af: :class:`~uav_subsume_env.dynamics.airframe.AirframeParams`.
        lam, K, delta_h, k_V, k_I, k_s, phi, exact_wind_rate, scale_lateral, cos_min,
            Va_min: :class:`AutopilotGains` (``K`` as a 3-tuple per w-axis).
        m_k_V, m_k_I: ``mass k_V`` [kg/s], ``mass k_I`` [kg/s^2].
        alloc_e_m: ``1 / (c C_m_delta_e)``: ``qS delta_e = alloc_e_m (m - m0)``.
        alloc_a_l, alloc_a_n, alloc_r_l, alloc_r_n: inverse of the 2x2 roll/yaw block
            ``b [[C_ell_delta_a, C_ell_delta_r], [C_n_delta_a, C_n_delta_r]]``:
            ``qS delta_a = alloc_a_l (l - l0) + alloc_a_n (n - n0)``, the same for
            delta_r (PHYSICS §5.3).
    """

    af: AirframeParams
    lam: float
    K: tuple[float, float, float]
    delta_h: float
    k_V: float
    k_I: float
    k_s: float
    phi: float
    exact_wind_rate: bool
    scale_lateral: bool
    cos_min: float
    Va_min: float
    m_k_V: float
    m_k_I: float
    alloc_e_m: float
    alloc_a_l: float
    alloc_a_n: float
    alloc_r_l: float
    alloc_r_n: float


def autopilot_params(af: Airframe, gains: AutopilotGains) -> AutopilotParams:
    """:class:`AutopilotParams` of an airframe and gains."""
    p = af.params
    K = tuple(float(k) for k in gains.K_vec)
    # roll/yaw block of the moment per radian of [delta_a, delta_r] (PHYSICS §5.3)
    B_la, B_lr = p.b * p.C_ell_delta_a, p.b * p.C_ell_delta_r
    B_na, B_nr = p.b * p.C_n_delta_a, p.b * p.C_n_delta_r
    det = B_la * B_nr - B_lr * B_na
    return AutopilotParams(
        af=p,
        lam=float(gains.lam),
        K=K,
        delta_h=float(gains.delta_h),
        k_V=float(gains.k_V),
        k_I=float(gains.k_I),
        k_s=float(gains.k_s),
        phi=float(gains.phi),
        exact_wind_rate=bool(gains.exact_wind_rate),
        scale_lateral=bool(gains.scale_lateral),
        cos_min=float(gains.cos_min),
        Va_min=float(gains.Va_min),
        m_k_V=p.mass * gains.k_V,
        m_k_I=p.mass * gains.k_I,
        alloc_e_m=1.0 / (p.c * p.C_m_delta_e),
        alloc_a_l=B_nr / det,
        alloc_a_n=-B_lr / det,
        alloc_r_l=-B_na / det,
        alloc_r_n=B_la / det,
    )


class AutopilotState(NamedTuple):
    """What the autopilot keeps between calls, and its diagnostics (first axis n).

    Held state:

    ======================  ========  ================================================
    field                   shape     meaning
    ======================  ========  ================================================
    ``sigma``               (n,)      sign in use (+1: e_q+, -1: e_q-) (§5.1)
    ``fresh``               (n,)      bool: sigma is set from eta~ on the next call
    ``I_V``                 (n,)      airspeed integrator [m s]
    ``delta_t_prev``        (n,)      last throttle (propeller torque, anti-windup)
    ``delta_prev``          (n, 4)    last command (for ``exact_wind_rate``)
    ``sat``                 (n,)      +1: delta_t at 1, -1: at 0, else 0
    ======================  ========  ================================================

    Diagnostics of the last call:

    ======================  ========  ================================================
    ``eta``                 (n,)      eta~ of q_dw
    ``e_q``                 (n, 4)    ``[1 - sigma eta~, eps~]`` (§5.1)
    ``Va``, ``Va_err``      (n,)      airspeed and V~ = Va - Vd [m/s]
    ``T_req``               (n,)      thrust asked of the propeller [N]
    ``s``                   (n, 3)    sliding surface, w-frame [rad/s]
    ``w_dw_w``              (n, 3)    w~, rate error in w [rad/s]
    ``w_dot_cmd_b``         (n, 3)    commanded body angular acceleration [rad/s^2]
    ``tau_cmd``             (n, 3)    commanded body moment [N m]
    ``delta_cmd``           (n, 4)    command before surface saturation
    ``saturated``           (n, 4)    bool, channel limited (delta_t: at 0 or 1)
    ``vr_b``                (n, 3)    air-relative velocity in b [m/s]
    ``q_bw``, ``q_nw``      (n, 4)    wind-frame attitude relative to b and n
    ``w_nw_w``              (n, 3)    wind-frame rate ``R_b_w w_nb_b (+ w_bw_w)``
    ``w_nd_w``              (n, 3)    ``R_d_w w_nd_d`` [rad/s]
    ``w_nd_w_dot``          (n, 3)    ``R_d_w w_nd_d_dot`` [rad/s^2]
    ``f_b``, ``tau_b``      (n, 3)    force and moment of ``delta_prev``
                                      (``exact_wind_rate`` only)
    ======================  ========  ================================================
    """

    sigma: FloatArray
    fresh: BoolArray
    I_V: FloatArray
    delta_t_prev: FloatArray
    delta_prev: FloatArray
    sat: FloatArray
    eta: FloatArray
    e_q: FloatArray
    Va: FloatArray
    Va_err: FloatArray
    T_req: FloatArray
    s: FloatArray
    w_dw_w: FloatArray
    w_dot_cmd_b: FloatArray
    tau_cmd: FloatArray
    delta_cmd: FloatArray
    saturated: BoolArray
    vr_b: FloatArray
    q_bw: FloatArray
    q_nw: FloatArray
    w_nw_w: FloatArray
    w_nd_w: FloatArray
    w_nd_w_dot: FloatArray
    f_b: FloatArray
    tau_b: FloatArray


def autopilot_state(n: int, delta_t: float = 0.5) -> AutopilotState:
    """A fresh :class:`AutopilotState` for n aircraft (as after ``reset``)."""

    def zeros(*tail: int, dtype=np.float64):
        return np.zeros((n, *tail), dtype=dtype)

    st = AutopilotState(
        sigma=zeros(),
        fresh=zeros(dtype=np.bool_),
        I_V=zeros(),
        delta_t_prev=zeros(),
        delta_prev=zeros(4),
        sat=zeros(),
        eta=zeros(),
        e_q=zeros(4),
        Va=zeros(),
        Va_err=zeros(),
        T_req=zeros(),
        s=zeros(3),
        w_dw_w=zeros(3),
        w_dot_cmd_b=zeros(3),
        tau_cmd=zeros(3),
        delta_cmd=zeros(4),
        saturated=zeros(4, dtype=np.bool_),
        vr_b=zeros(3),
        q_bw=zeros(4),
        q_nw=zeros(4),
        w_nw_w=zeros(3),
        w_nd_w=zeros(3),
        w_nd_w_dot=zeros(3),
        f_b=zeros(3),
        tau_b=zeros(3),
    )
    st.sigma[:] = 1.0
    st.fresh[:] = True
    st.eta[:] = 1.0  # q_dw = identity before the first call
    st.delta_t_prev[:] = delta_t
    st.delta_prev[:, 3] = delta_t
    st.delta_cmd[:, 3] = delta_t
    return st


# --- the per-aircraft law -------------------------------------------------------------


@kernel
def autopilot_step_k(
    ap, st, i0, i1, x_rows, wind_n_rows, q_nd_rows, w_nd_d_rows, w_nd_d_dot_rows,
    Vd_rows, Vd_dot_rows, dt, delta_rows,
):  # fmt: skip
    """Control command of each aircraft i0 <= i < i1 for one step (PHYSICS §5.1-5.5),
    one at a time; every input is an n-first array ``<name>_rows`` whose row i the
    law reads as ``<name>`` (the loop is inside the kernel so that the driver makes
    one call per chunk of envs and substep, not one per aircraft: an out-of-line
    call copies ~370 machine words of arguments).

    Args:
        ap: :class:`AutopilotParams`.
        st: :class:`AutopilotState`; rows i are read and updated.
        i0, i1: the aircraft.
        x: (13,) state ``[p_n, v_b, q_nb, w_nb_b]``.
        wind_n: (3,) total wind (mean + gust) in NED [m/s].
        q_nd: (4,) desired attitude (rotates d into n), sign-continuous in time.
        w_nd_d: (3,) desired rate of d relative to n, in d [rad/s].
        w_nd_d_dot: (3,) its time derivative, in d [rad/s^2].
        Vd, Vd_dot: desired airspeed [m/s] and its rate [m/s^2].
        dt: control period [s] (integrator step).
        delta: (4,) output ``[delta_e, delta_a, delta_r, delta_t]``: surfaces within
            ``+-delta_max``, throttle in [0, 1].
    """
    for i in range(i0, i1):
        x, wind_n, q_nd = x_rows[i], wind_n_rows[i], q_nd_rows[i]
        w_nd_d, w_nd_d_dot = w_nd_d_rows[i], w_nd_d_dot_rows[i]
        Vd, Vd_dot, delta = Vd_rows[i], Vd_dot_rows[i], delta_rows[i]
        af = ap.af
        w_nb_b = x[10:13]
        # --- model terms at the current state (fixedwing; §5.3, §5.5) -----------------
        ct = control_terms_k(af, x, wind_n, st.delta_t_prev[i], ap.Va_min, st.vr_b[i])

        # --- wind frame (§1.3): q_nw = q_nb (x) q_bw ----------------------------------
        q_bw, q_nw = st.q_bw[i], st.q_nw[i]
        q_bw_k(ct.alpha, ct.beta, q_bw)
        quat_multiply_k(x[6:10], q_bw, q_nw)

        # --- attitude error q_dw = q_nd* (x) q_nw and the hysteretic sign (§5.1) ------
        # q_dw lives in e_q; its scalar part becomes 1 - sigma eta~ at the end
        q_dw = st.e_q[i]
        quat_conjugate_k(q_nd, q_dw)
        quat_multiply_k(q_dw, q_nw, q_dw)
        eta = q_dw[0]
        sigma = st.sigma[i]
        if st.fresh[i]:
            sigma = 1.0 if eta >= 0.0 else -1.0
            st.fresh[i] = False
        sigma = update_error_sign_k(eta, sigma, ap.delta_h)

        # --- rates in the wind frame --------------------------------------------------
        w_nd_w, w_nd_w_dot, w_nw_w = st.w_nd_w[i], st.w_nd_w_dot[i], st.w_nw_w[i]
        quat_rotate_inverse_k(q_dw, w_nd_d, w_nd_w)  # R_d_w w_nd_d
        quat_rotate_inverse_k(q_dw, w_nd_d_dot, w_nd_w_dot)
        quat_rotate_inverse_k(q_bw, w_nb_b, w_nw_w)  # R_b_w w_nb_b
        w_bw_0, w_bw_1, w_bw_2 = 0.0, 0.0, 0.0
        if ap.exact_wind_rate:
            w_bw_0, w_bw_1, w_bw_2 = _wind_frame_rate(ap, st, i, x, ct)
            w_nw_w[0] += w_bw_0
            w_nw_w[1] += w_bw_1
            w_nw_w[2] += w_bw_2

        # --- sliding surface and torque law (§5.2) ------------------------------------
        w_err, s = (
            st.w_dw_w[i],
            st.s[i],
        )  # w~ = w_nw_w - w_nd_w, s = w~ + lam sigma eps~
        ls = sigma * ap.lam
        a_0, a_1, a_2, a_3 = q_dw[0] * ls, q_dw[1] * ls, q_dw[2] * ls, q_dw[3] * ls
        for j in range(3):
            w_err[j] = w_nw_w[j] - w_nd_w[j]
        s[0], s[1], s[2] = w_err[0] + a_1, w_err[1] + a_2, w_err[2] + a_3
        # w_dot_cmd_w = w_nd_w_dot - w~ x w_nd_w - lam sigma eps~_dot - K s, with
        # lam sigma eps~_dot = 0.5 (a_0 w~ + a_eps x w~) and a = lam sigma q_dw
        w_dot = st.w_dot_cmd_b[i]  # w_dot_cmd_w first, rotated into b below
        K_x, K_y, K_z = ap.K
        w_dot[0] = (
            w_nd_w_dot[0]
            - (w_err[1] * w_nd_w[2] - w_err[2] * w_nd_w[1])
            - 0.5 * (a_0 * w_err[0] + (a_2 * w_err[2] - a_3 * w_err[1]))
            - K_x * s[0]
        )
        w_dot[1] = (
            w_nd_w_dot[1]
            - (w_err[2] * w_nd_w[0] - w_err[0] * w_nd_w[2])
            - 0.5 * (a_0 * w_err[1] + (a_3 * w_err[0] - a_1 * w_err[2]))
            - K_y * s[1]
        )
        w_dot[2] = (
            w_nd_w_dot[2]
            - (w_err[0] * w_nd_w[1] - w_err[1] * w_nd_w[0])
            - 0.5 * (a_0 * w_err[2] + (a_1 * w_err[1] - a_2 * w_err[0]))
            - K_z * s[2]
        )
        if ap.k_s > 0.0:  # boundary-layer robust term -k_s sat(s / phi)
            for j in range(3):
                w_dot[j] -= ap.k_s * min(max(s[j] / ap.phi, -1.0), 1.0)
        if ap.exact_wind_rate:
            # w_nw = R_b_w w_nb + w_bw => R_b_w w_nb_dot = w_nw_dot + w_bw x R_b_w w_nb
            # (w_bw_dot neglected)
            r_0, r_1, r_2 = w_nw_w[0] - w_bw_0, w_nw_w[1] - w_bw_1, w_nw_w[2] - w_bw_2
            w_dot[0] += w_bw_1 * r_2 - w_bw_2 * r_1
            w_dot[1] += w_bw_2 * r_0 - w_bw_0 * r_2
            w_dot[2] += w_bw_0 * r_1 - w_bw_1 * r_0
        quat_rotate_k(q_bw, w_dot, w_dot)  # w_dot_cmd_b = R_w_b w_dot_cmd_w

        # tau_cmd = J w_dot_cmd_b + w x J w (inverts J w_dot = -w x J w + tau)
        tau = st.tau_cmd[i]
        p, q, r = w_nb_b[0], w_nb_b[1], w_nb_b[2]
        tau[0], tau[1], tau[2] = (
            af.Jx * p - af.Jxz * r,
            af.Jy * q,
            af.Jz * r - af.Jxz * p,
        )
        cross_k(w_nb_b, tau, tau)
        tau[0] += af.Jx * w_dot[0] - af.Jxz * w_dot[2]
        tau[1] += af.Jy * w_dot[1]
        tau[2] += af.Jz * w_dot[2] - af.Jxz * w_dot[0]

        # --- moment allocation (§5.3): B [de, da, dr] = tau_cmd - tau0 ----------------
        d_l, d_m, d_n = tau[0] - ct.tau0_l, tau[1] - ct.tau0_m, tau[2] - ct.tau0_n
        de_raw = ap.alloc_e_m * d_m / ct.qS
        da_raw = (ap.alloc_a_l * d_l + ap.alloc_a_n * d_n) / ct.qS
        dr_raw = (ap.alloc_r_l * d_l + ap.alloc_r_n * d_n) / ct.qS
        d_max = af.delta_max
        de = min(max(de_raw, -d_max), d_max)
        if ap.scale_lateral:  # keep the delta_a : delta_r ratio
            scale = d_max / max(max(abs(da_raw), abs(dr_raw)), d_max)
            da, dr = da_raw * scale, dr_raw * scale
        else:
            da, dr = min(max(da_raw, -d_max), d_max), min(max(dr_raw, -d_max), d_max)

        # --- airspeed and throttle (§5.5) ---------------------------------------------
        Va_err = ct.Va - Vd
        I_V = st.I_V[i]
        # anti-windup: freeze I_V while delta_t sits at a limit and V~ pushes further in
        if not st.sat[i] * Va_err < 0.0:
            I_V = Va_err * dt + I_V
        # F_x^w without thrust at the new surfaces, and the thrust asked for
        F0 = ct.F0 + ct.dF_e * de + ct.dF_a * da + ct.dF_r * dr
        T_req = (Va_err * -ap.m_k_V - ap.m_k_I * I_V + af.mass * Vd_dot - F0) / max(
            ct.cacb, ap.cos_min
        )
        dt_cmd = thrust_inverse_k(af, ct.Va, ct.Va2, T_req, ct.T0)
        sat = 1.0 if dt_cmd >= 1.0 else (-1.0 if dt_cmd <= 0.0 else 0.0)

        # --- command, state and diagnostics -------------------------------------------
        delta[0], delta[1], delta[2], delta[3] = de, da, dr, dt_cmd
        st.sigma[i] = sigma
        st.I_V[i] = I_V
        st.delta_t_prev[i] = dt_cmd
        st.sat[i] = sat
        st.eta[i] = eta
        q_dw[0] = 1.0 - sigma * eta  # e_q
        st.Va[i] = ct.Va
        st.Va_err[i] = Va_err
        st.T_req[i] = T_req
        for j in range(4):
            st.delta_prev[i, j] = delta[j]
        st.delta_cmd[i, 0], st.delta_cmd[i, 1], st.delta_cmd[i, 2] = (
            de_raw,
            da_raw,
            dr_raw,
        )
        st.saturated[i, 0] = de_raw != de
        st.saturated[i, 1] = da_raw != da
        st.saturated[i, 2] = dr_raw != dr
        st.delta_cmd[i, 3] = dt_cmd
        st.saturated[i, 3] = sat != 0.0


@kernel_inline
def _wind_frame_rate(ap, st, i, x, ct):
    """``w_bw_w = [-alpha_dot sin(beta), -alpha_dot cos(beta), beta_dot]`` (§1.3).

    From ``vr_b_dot = f_b / m - w_nb_b x vr_b`` (wind rate neglected) with the force of
    the previous command.
    """
    af = ap.af
    vr_b, f_b = st.vr_b[i], st.f_b[i]
    forces_moments_k(af, x, st.delta_prev[i], vr_b, f_b, st.tau_b[i])
    u, v, w = vr_b[0], vr_b[1], vr_b[2]
    p, q, r = x[10], x[11], x[12]
    u_dot = f_b[0] / af.mass - (q * w - r * v)
    v_dot = f_b[1] / af.mass - (r * u - p * w)
    w_dot = f_b[2] / af.mass - (p * v - q * u)
    Va_s, beta = ct.Va_s, ct.beta
    alpha_dot = (u * w_dot - w * u_dot) / max(u * u + w * w, ap.Va_min * ap.Va_min)
    Va_dot = (u * u_dot + v * v_dot + w * w_dot) / Va_s
    cb = max(math.cos(beta), 1e-3)
    beta_dot = (v_dot * Va_s - v * Va_dot) / (Va_s * Va_s * cb)
    return -alpha_dot * math.sin(beta), -alpha_dot * math.cos(beta), beta_dot


@kernel
def _autopilot_loop(ap, st, x, wind_n, q_nd, w_nd_d, w_nd_d_dot, Vd, Vd_dot, dt, delta):
    autopilot_step_k(
        ap, st, 0, x.shape[0], x, wind_n, q_nd, w_nd_d, w_nd_d_dot, Vd, Vd_dot, dt,
        delta,
    )  # fmt: skip


# --- the batched autopilot ------------------------------------------------------------


def _vec(a: ArrayLike, n: int) -> FloatArray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), (n,)))


class Autopilot:
    """Batched sliding-mode attitude and airspeed autopilot for n aircraft.

    One compiled loop of :func:`autopilot_step_k` over the aircraft. ``params``
    (:class:`AutopilotParams`) and ``state`` (:class:`AutopilotState`, updated in
    place) are what a compiled driver passes to the kernel directly. State held
    between calls: the hysteretic sign ``sigma`` (n,), the airspeed integrator ``I_V``
    (n,) [m s], the previous throttle (for the propeller torque in the allocation and
    for anti-windup). Diagnostics of the last call are properties (copies):

    ======================  ========  ================================================
    attribute               shape     meaning
    ======================  ========  ================================================
    ``e_q``                 (n, 4)    ``[1 - sigma eta~, eps~]`` (§5.1)
    ``eta``                 (n,)      eta~ of q_dw
    ``sigma``               (n,)      sign in use (+1: e_q+, -1: e_q-)
    ``s``                   (n, 3)    sliding surface, w-frame [rad/s]
    ``w_dw_w``              (n, 3)    w~, rate error in w [rad/s]
    ``w_dot_cmd_b``         (n, 3)    commanded body angular acceleration [rad/s^2]
    ``tau_cmd``             (n, 3)    commanded body moment [N m]
    ``delta_cmd``           (n, 4)    unsaturated command [rad, rad, rad, -]
    ``saturated``           (n, 4)    bool, channel limited (delta_t: at 0 or 1)
    ``Va``, ``Va_err``      (n,)      airspeed and V~ = Va - Vd [m/s]
    ``T_req``               (n,)      thrust asked of the propeller [N]
    ======================  ========  ================================================

    Args:
        af: airframe (PHYSICS.md §2.5); default Set B.
        n: number of aircraft.
        gains: :class:`AutopilotGains`; default gains if None.
    """

    def __init__(
        self,
        af: Airframe = AEROSONDE_50,
        n: int = 1,
        gains: AutopilotGains | None = None,
    ) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.af = af
        self.n = n = int(n)
        self.gains = g = AutopilotGains() if gains is None else gains
        self.params = autopilot_params(af, g)
        self.state = autopilot_state(n)

    def reset(self, mask: ArrayLike | None = None, delta_t: ArrayLike = 0.5) -> None:
        """Reset the sign (re-initialised from eta~ on the next call), the integrator
        and the remembered throttle.

        Args:
            mask: (n,) bool, aircraft to reset; all if None.
            delta_t: throttle assumed as "previous" for the first propeller torque
                (scalar or (n,)); pass the trim throttle for a clean start.
        """
        m = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, bool)
        if m.shape != (self.n,):
            raise ValueError(f"mask has shape {m.shape}, expected ({self.n},)")
        dt_ = np.broadcast_to(np.asarray(delta_t, dtype=np.float64), (self.n,))
        st = self.state
        st.fresh[m] = True
        st.sigma[m] = 1.0
        st.I_V[m] = 0.0
        st.delta_t_prev[m] = np.clip(dt_[m], 0.0, 1.0)
        st.delta_prev[m] = 0.0
        st.delta_prev[:, 3] = st.delta_t_prev
        st.sat[m] = 0.0
        # diagnostics that read the reset state
        st.e_q[m, 0] = 1.0 - st.eta[m]
        st.delta_cmd[:, 3] = st.delta_t_prev
        st.saturated[m, 0:3] = st.delta_cmd[m, 0:3] != 0.0
        st.saturated[m, 3] = False

    def __call__(
        self,
        x: ArrayLike,
        wind_n: ArrayLike,
        q_nd: ArrayLike,
        w_nd_d: ArrayLike,
        w_nd_d_dot: ArrayLike,
        Vd: ArrayLike,
        dt: float,
        Vd_dot: ArrayLike = 0.0,
    ) -> FloatArray:
        """Control commands for one step.

        Args:
            x: (n, 13) state ``[p_n, v_b, q_nb, w_nb_b]`` (fixedwing layout).
            wind_n: (n, 3) or (3,) total wind (mean + gust) in NED [m/s].
            q_nd: (n, 4) desired attitude, rotates d-vectors into n; keep it
                sign-continuous in time (PHYSICS.md §1.2).
            w_nd_d: (n, 3) desired rate of d relative to n, in d [rad/s].
            w_nd_d_dot: (n, 3) its time derivative, in d [rad/s^2].
            Vd: scalar or (n,) desired airspeed [m/s].
            dt: control period [s] (integrator step).
            Vd_dot: scalar or (n,) desired airspeed rate [m/s^2].

        Returns:
            (n, 4) ``[delta_e, delta_a, delta_r, delta_t]`` [rad, rad, rad, -], surfaces
            within ``+-af.delta_max`` and throttle in [0, 1] (a new array).
        """
        n = self.n
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != (n, 13):
            raise ValueError(f"x has shape {x.shape}, expected ({n}, 13)")
        q_nd = np.ascontiguousarray(q_nd, dtype=np.float64)
        if q_nd.shape != (n, 4):
            raise ValueError(f"q_nd has shape {q_nd.shape}, expected ({n}, 4)")
        w_nd_d = np.ascontiguousarray(w_nd_d, dtype=np.float64)
        w_nd_d_dot = np.ascontiguousarray(w_nd_d_dot, dtype=np.float64)
        if w_nd_d.shape != (n, 3) or w_nd_d_dot.shape != (n, 3):
            raise ValueError(
                f"w_nd_d, w_nd_d_dot have shapes {w_nd_d.shape}, {w_nd_d_dot.shape}, "
                f"expected ({n}, 3)"
            )
        wind_n = np.asarray(wind_n, dtype=np.float64)
        if wind_n.shape == (3,):
            wind_n = np.broadcast_to(wind_n, (n, 3))
        elif wind_n.shape != (n, 3):
            raise ValueError(
                f"wind_n must have shape ({n}, 3) or (3,), got {wind_n.shape}"
            )
        delta = np.empty((n, 4))
        _autopilot_loop(
            self.params, self.state, x, np.ascontiguousarray(wind_n), q_nd, w_nd_d,
            w_nd_d_dot, _vec(Vd, n), _vec(Vd_dot, n), float(dt), delta,
        )  # fmt: skip
        return delta

    # --- held state and diagnostics of the last call (copies) -------------------------

    @property
    def sigma(self) -> FloatArray:
        """(n,) sign in use (+1: e_q+, -1: e_q-)."""
        return self.state.sigma.copy()

    @property
    def I_V(self) -> FloatArray:
        """(n,) airspeed integrator [m s]."""
        return self.state.I_V.copy()

    @property
    def delta_t_prev(self) -> FloatArray:
        """(n,) last throttle."""
        return self.state.delta_t_prev.copy()

    @property
    def delta_prev(self) -> FloatArray:
        """(n, 4) last command."""
        return self.state.delta_prev.copy()

    @property
    def eta(self) -> FloatArray:
        """(n,) eta~ of q_dw."""
        return self.state.eta.copy()

    @property
    def Va(self) -> FloatArray:
        """(n,) airspeed [m/s] at the last call."""
        return self.state.Va.copy()

    @property
    def Va_err(self) -> FloatArray:
        """(n,) V~ = Va - Vd [m/s] at the last call."""
        return self.state.Va_err.copy()

    @property
    def T_req(self) -> FloatArray:
        """(n,) thrust asked of the propeller at the last call [N]."""
        return self.state.T_req.copy()

    @property
    def e_q(self) -> FloatArray:
        """(n, 4) error function ``[1 - sigma eta~, eps~]`` (§5.1)."""
        return self.state.e_q.copy()

    @property
    def s(self) -> FloatArray:
        """(n, 3) sliding surface in w [rad/s]."""
        return self.state.s.copy()

    @property
    def w_dw_w(self) -> FloatArray:
        """(n, 3) rate error w~ = w_nw_w - R_d_w w_nd_d [rad/s]."""
        return self.state.w_dw_w.copy()

    @property
    def w_dot_cmd_b(self) -> FloatArray:
        """(n, 3) commanded body angular acceleration [rad/s^2]."""
        return self.state.w_dot_cmd_b.copy()

    @property
    def tau_cmd(self) -> FloatArray:
        """(n, 3) commanded body moment ``J w_dot_cmd_b + w x J w`` [N m]."""
        return self.state.tau_cmd.copy()

    @property
    def delta_cmd(self) -> FloatArray:
        """(n, 4) command before surface saturation (throttle as output)."""
        return self.state.delta_cmd.copy()

    @property
    def saturated(self) -> BoolArray:
        """(n, 4) bool: channel limited (surfaces at +-delta_max, throttle at 0/1)."""
        return self.state.saturated.copy()


# --- reference helpers for tests and demos --------------------------------------------


def coordinated_reference(
    chi: ArrayLike, gamma: ArrayLike, mu: ArrayLike
) -> FloatArray:
    """Desired attitude from course, flight-path angle and bank about the velocity.

    ``x_d = [cos(gamma) cos(chi), cos(gamma) sin(chi), -sin(gamma)]``; the bank mu
    rotates about x_d, mu > 0 puts the right wing down (a right turn). This is the ZYX
    Euler sequence (psi, theta, phi) = (chi, gamma, mu).

    Args:
        chi: (...) course [rad], clockwise from north.
        gamma: (...) flight-path angle [rad], positive up.
        mu: (...) bank about x_d [rad].

    Returns:
        (..., 4) unit quaternion ``q_nd`` (rotates d-vectors into n).

    >>> q = coordinated_reference(np.pi / 2, 0.0, 0.0)
    >>> np.round(quat_to_matrix(q)[:, 0], 12) + 0.0
    array([0., 1., 0.])
    """
    chi, gamma, mu = np.broadcast_arrays(
        np.asarray(chi, np.float64),
        np.asarray(gamma, np.float64),
        np.asarray(mu, np.float64),
    )
    return quat_from_euler(np.stack((mu, gamma, chi), axis=-1))


def coordinated_rate(
    gamma: ArrayLike,
    mu: ArrayLike,
    chi_dot: ArrayLike,
    gamma_dot: ArrayLike,
    mu_dot: ArrayLike,
) -> FloatArray:
    """Angular rate ``w_nd_d`` of :func:`coordinated_reference` (ZYX Euler kinematics).

    Args:
        gamma, mu: (...) flight-path and bank angle [rad].
        chi_dot, gamma_dot, mu_dot: (...) their rates [rad/s].

    Returns:
        (..., 3) rate of d relative to n, in d [rad/s].
    """
    gamma, mu, chi_dot, gamma_dot, mu_dot = np.broadcast_arrays(
        *(np.asarray(a, np.float64) for a in (gamma, mu, chi_dot, gamma_dot, mu_dot))
    )
    cg, sg, cm, sm = np.cos(gamma), np.sin(gamma), np.cos(mu), np.sin(mu)
    return np.stack(
        (
            mu_dot - chi_dot * sg,
            gamma_dot * cm + chi_dot * cg * sm,
            -gamma_dot * sm + chi_dot * cg * cm,
        ),
        axis=-1,
    )
