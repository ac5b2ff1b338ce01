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
  thrust is inverted with :func:`fixedwing.thrust_for` (bisection) (§5.5).

Frames (PHYSICS.md §1): n = NED, b = body, w = wind, d = desired. ``q_ab`` rotates
b-vectors into a (``quat_to_matrix(q_ab) == R_b_a``); ``w_ab_c`` is the rate of b
relative to a, expressed in c. Arrays are batched over the first axis (n aircraft);
internally the hot path works on component-major ``(k, n)`` arrays so that each numpy
call handles all aircraft and reductions run over short leading axes.

All elementwise arithmetic is per aircraft (no BLAS, no reductions across aircraft), so
a batch of aircraft gives bitwise the same commands as single runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.airframe import AEROSONDE_50, Airframe
from uav_subsume_env.rotations import quat_from_euler, quat_to_matrix  # noqa: F401

__all__ = [
    "AutopilotGains",
    "Autopilot",
    "coordinated_reference",
    "coordinated_rate",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# --- component-major kernels on (k, n) arrays ---------------------------------------
# Hamilton product q1 (x) q2 from the outer product P[i, j] = q1_i q2_j (flat 4 i + j):
# each output component is a signed sum of four entries of P.
_QM_IDX = np.array([0, 5, 10, 15, 1, 4, 11, 14, 2, 7, 8, 13, 3, 6, 9, 12])
_QM_SGN = np.array([1, -1, -1, -1, 1, 1, 1, -1, 1, -1, 1, 1, 1, 1, -1, 1.0])
# conj(q1) (x) q2: rows i = 1..3 of P change sign.
_QCM_SGN = _QM_SGN * np.where(_QM_IDX >= 4, -1.0, 1.0)
_QM_SGN = _QM_SGN[:, None]
_QCM_SGN = _QCM_SGN[:, None]
# Rotation matrix R(q) = I + 2 eta S(eps) + 2 S(eps)^2 written homogeneously in q q^T,
# each entry a signed sum of four entries of P = q q^T (valid for unit q):
#   R00 = ww + xx - yy - zz,  R01 = xy + yx - wz - zw,  ...
_w, _x, _y, _z = 0, 1, 2, 3


def _p(i: int, j: int) -> int:
    return 4 * i + j


_R_TERMS = [
    # row 0
    [(_w, _w, 1), (_x, _x, 1), (_y, _y, -1), (_z, _z, -1)],
    [(_x, _y, 1), (_y, _x, 1), (_w, _z, -1), (_z, _w, -1)],
    [(_x, _z, 1), (_z, _x, 1), (_w, _y, 1), (_y, _w, 1)],
    # row 1
    [(_x, _y, 1), (_y, _x, 1), (_w, _z, 1), (_z, _w, 1)],
    [(_w, _w, 1), (_x, _x, -1), (_y, _y, 1), (_z, _z, -1)],
    [(_y, _z, 1), (_z, _y, 1), (_w, _x, -1), (_x, _w, -1)],
    # row 2
    [(_x, _z, 1), (_z, _x, 1), (_w, _y, -1), (_y, _w, -1)],
    [(_y, _z, 1), (_z, _y, 1), (_w, _x, 1), (_x, _w, 1)],
    [(_w, _w, 1), (_x, _x, -1), (_y, _y, -1), (_z, _z, 1)],
]
_R_IDX = np.array([_p(i, j) for entry in _R_TERMS for (i, j, _) in entry])
_R_SGN = np.array([float(s) for entry in _R_TERMS for (_, _, s) in entry])[:, None]
_CROSS_A = np.array([1, 2, 0])
_CROSS_B = np.array([2, 0, 1])


def _qmul(q1: FloatArray, q2: FloatArray, sgn: FloatArray = _QM_SGN) -> FloatArray:
    """Hamilton product of (4, n) quaternions (``sgn=_QCM_SGN``: conj(q1) (x) q2)."""
    n = q1.shape[-1]
    P = (q1[:, None, :] * q2[None, :, :]).reshape(16, n)
    return (P[_QM_IDX] * sgn).reshape(4, 4, n).sum(axis=1)


def _qmat(q: FloatArray) -> FloatArray:
    """(3, 3, n) rotation matrix of (4, n) unit quaternions: ``q_ab -> R_b_a``."""
    n = q.shape[-1]
    P = (q[:, None, :] * q[None, :, :]).reshape(16, n)
    return (P[_R_IDX] * _R_SGN).reshape(3, 3, 4, n).sum(axis=2)


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product of (3, ...) arrays along the first axis."""
    return a[_CROSS_A] * b[_CROSS_B] - a[_CROSS_B] * b[_CROSS_A]


def _mv(R: FloatArray, v: FloatArray) -> FloatArray:
    """``R v`` for (3, 3, n) R and (3, n) v."""
    return (R * v[None, :, :]).sum(axis=1)


def _mtv(R: FloatArray, v: FloatArray) -> FloatArray:
    """``R^T v`` for (3, 3, n) R and (3, n) v."""
    return (R * v[:, None, :]).sum(axis=0)


# --- gains ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AutopilotGains:
    """Gains of the attitude and airspeed loops (PHYSICS.md §5.2, §5.5).

    Overrides go through ``dataclasses.replace(AutopilotGains(), K=8.0)``.
    """

    lam: float = 1.5  # 1/s, lambda: sliding-surface slope, s = w~ + lam sigma eps~
    K: tuple[float, float, float] | float = 6.0  # 1/s, s_dot = -K s (per w-axis)
    delta_h: float = 0.1  # -, hysteresis half-width of the e_q+- sign switch
    k_V: float = 0.5  # 1/s, airspeed proportional gain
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


# --- the autopilot --------------------------------------------------------------------


class Autopilot:
    """Batched sliding-mode attitude and airspeed autopilot for n aircraft.

    State held between calls: the hysteretic sign ``sigma`` (n,), the airspeed
    integrator ``I_V`` (n,) [m s], the previous throttle (for the propeller torque in
    the allocation and for anti-windup). Diagnostics of the last call are attributes:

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
        self.n = int(n)
        self.gains = AutopilotGains() if gains is None else gains
        g = self.gains
        self._lam = float(g.lam)
        self._K = g.K_vec[:, None]  # (3, 1)
        self._J = af.J[:, :, None]  # (3, 3, 1)
        self._mass = float(af.mass)
        self._dmax = float(af.delta_max)
        self.sigma = np.ones(self.n)
        self.I_V = np.zeros(self.n)
        self.delta_t_prev = np.full(self.n, 0.5)
        self.delta_prev = np.zeros((self.n, 4))
        self.delta_prev[:, 3] = 0.5
        self._fresh = np.ones(self.n, dtype=bool)
        self._sat_hi = np.zeros(self.n, dtype=bool)  # delta_t at 1
        self._sat_lo = np.zeros(self.n, dtype=bool)  # delta_t at 0
        z3 = np.zeros((3, self.n))
        self.eta = np.ones(self.n)
        self._eps = self._s = self._w_err = self._w_dot_b = self._tau = z3
        self._d_raw = (z3[0], z3[0], z3[0])
        self.Va = np.zeros(self.n)
        self.Va_err = np.zeros(self.n)
        self.T_req = np.zeros(self.n)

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
        self._fresh = self._fresh | m
        self.sigma = np.where(m, 1.0, self.sigma)
        self.I_V = np.where(m, 0.0, self.I_V)
        self.delta_t_prev = np.where(m, np.clip(dt_, 0.0, 1.0), self.delta_t_prev)
        self.delta_prev = np.where(m[:, None], 0.0, self.delta_prev)
        self.delta_prev[:, 3] = self.delta_t_prev
        self._sat_hi = self._sat_hi & ~m
        self._sat_lo = self._sat_lo & ~m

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
            within ``+-af.delta_max`` and throttle in [0, 1].
        """
        af, g, n = self.af, self.gains, self.n
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (n, 13):
            raise ValueError(f"x has shape {x.shape}, expected ({n}, 13)")
        wind_n = np.asarray(wind_n, dtype=np.float64)
        q_nd = np.asarray(q_nd, dtype=np.float64)
        if q_nd.shape != (n, 4):
            raise ValueError(f"q_nd has shape {q_nd.shape}, expected ({n}, 4)")
        w_nd_d = np.asarray(w_nd_d, dtype=np.float64)
        w_nd_d_dot = np.asarray(w_nd_d_dot, dtype=np.float64)
        if w_nd_d.shape != (n, 3) or w_nd_d_dot.shape != (n, 3):
            raise ValueError(
                f"w_nd_d, w_nd_d_dot have shapes {w_nd_d.shape}, {w_nd_d_dot.shape}, "
                f"expected ({n}, 3)"
            )

        # --- air data and the wind frame (PHYSICS §1.3) ----------------------------
        ad = fw.air_data(x, wind_n)
        Va, alpha, beta = ad.Va, ad.alpha, ad.beta
        Va_s = np.maximum(Va, g.Va_min)  # for divisions and the allocation
        xT = x.T
        w_nb_b = xT[10:13]  # (3, n)
        # q_bw = [cos a/2, 0, -sin a/2, 0] (x) [cos b/2, 0, 0, sin b/2] (§1.3), as in
        # fixedwing.q_bw, written on (4, n) rows to save the stacking
        ha = 0.5 * alpha
        hb = 0.5 * beta
        ca, sa, cb, sb = np.cos(ha), np.sin(ha), np.cos(hb), np.sin(hb)
        q_bw = np.empty((4, n))
        q_bw[0] = ca * cb
        q_bw[1] = -sa * sb
        q_bw[2] = -sa * cb
        q_bw[3] = ca * sb
        R_w_b = _qmat(q_bw)  # (3, 3, n)
        q_nw = _qmul(xT[6:10], q_bw)

        # --- attitude error and the hysteretic sign (§5.1) --------------------------
        q_dw = _qmul(q_nd.T, q_nw, _QCM_SGN)  # q_nd* (x) q_nw
        eta = q_dw[0]
        eps = q_dw[1:]
        sigma = np.where(self._fresh, np.where(eta >= 0.0, 1.0, -1.0), self.sigma)
        sigma = np.where(sigma * eta < -g.delta_h, -sigma, sigma)
        self._fresh[:] = False

        # --- sliding surface and torque law (§5.2) ----------------------------------
        R_w_d = _qmat(q_dw)
        # R_d^w = (R_w^d)^T applied to [w_nd_d, w_nd_d_dot]: (3, 2, n)
        w_nd_w = _mtv(R_w_d, w_nd_d.T)
        w_nd_w_dot = _mtv(R_w_d, w_nd_d_dot.T)  # R_d^w applied to w_nd_d_dot
        w_nw_w = _mtv(R_w_b, w_nb_b)  # R_b^w w_nb_b
        if g.exact_wind_rate:
            w_bw_w = self._wind_frame_rate(x, wind_n, ad, Va_s)
            w_nw_w = w_nw_w + w_bw_w
        w_err = w_nw_w - w_nd_w  # w~ = w_dw^w
        ls = self._lam * sigma
        s = w_err + ls * eps
        eps_dot = 0.5 * (eta * w_err + _cross(eps, w_err))
        w_dot_w = w_nd_w_dot - _cross(w_err, w_nd_w) - ls * eps_dot - self._K * s
        if g.k_s > 0.0:
            w_dot_w = w_dot_w - g.k_s * np.clip(s / g.phi, -1.0, 1.0)
        if g.exact_wind_rate:
            # w_nw = R_b^w w_nb + w_bw => R_b^w w_nb_dot = w_nw_dot + w_bw x R_b^w w_nb
            # (w_bw_dot neglected)
            w_dot_w = w_dot_w + _cross(w_bw_w, w_nw_w - w_bw_w)
        w_dot_b = _mv(R_w_b, w_dot_w)
        tau = _mv(self._J, w_dot_b) + _cross(w_nb_b, _mv(self._J, w_nb_b))

        # --- moment allocation (§5.3) -----------------------------------------------
        T_p, Q_p = fw.propulsion(af, Va, self.delta_t_prev)
        tau0, B = fw.moment_allocation_terms(af, Va_s, alpha, beta, x[:, 10:13], Q_p)
        r = tau.T - tau0  # (n, 3) moment still needed from the surfaces
        de, da, dr = self._allocate(r, B)
        dmax = self._dmax
        de_s = np.minimum(np.maximum(de, -dmax), dmax)
        if g.scale_lateral:
            big = np.maximum(np.maximum(np.abs(da), np.abs(dr)), dmax)
            k = dmax / big
            da_s, dr_s = da * k, dr * k
        else:
            da_s = np.minimum(np.maximum(da, -dmax), dmax)
            dr_s = np.minimum(np.maximum(dr, -dmax), dmax)

        # --- airspeed and throttle (§5.5) --------------------------------------------
        Va_err = Va - Vd  # Vd, Vd_dot: scalar or (n,), broadcast
        # anti-windup: freeze I_V while delta_t sits at a limit and V~ pushes further in
        push = (self._sat_hi & (Va_err < 0.0)) | (self._sat_lo & (Va_err > 0.0))
        I_V = np.where(push, self.I_V, self.I_V + Va_err * dt)
        delta_sfc = np.stack((de_s, da_s, dr_s, self.delta_t_prev), axis=1)
        F0_xw = self._force_xw_without_thrust(x, wind_n, ad, delta_sfc, T_p, Va_s)
        ca_cb = np.maximum(np.cos(alpha) * np.cos(beta), g.cos_min)
        a_cmd = Vd_dot - g.k_V * Va_err - g.k_I * I_V
        T_req = (self._mass * a_cmd - F0_xw) / ca_cb
        dt_cmd = fw.thrust_for(af, Va, T_req)
        sat_hi = dt_cmd >= 1.0
        sat_lo = dt_cmd <= 0.0

        delta = np.stack((de_s, da_s, dr_s, dt_cmd), axis=1)

        # --- state and diagnostics -------------------------------------------------
        self.sigma = sigma
        self.I_V = I_V
        self.delta_t_prev = dt_cmd
        self.delta_prev = delta
        self._sat_hi, self._sat_lo = sat_hi, sat_lo
        # diagnostics: cheap references now, (n, k) arrays built on access
        self.eta = eta
        self._eps = eps
        self._s = s
        self._w_err = w_err
        self._w_dot_b = w_dot_b
        self._tau = tau
        self._d_raw = (de, da, dr)
        self.Va = Va
        self.Va_err = Va_err
        self.T_req = T_req
        return delta

    # --- diagnostics of the last call ------------------------------------------------

    @property
    def e_q(self) -> FloatArray:
        """(n, 4) error function ``[1 - sigma eta~, eps~]`` (§5.1)."""
        return np.concatenate(((1.0 - self.sigma * self.eta)[:, None], self._eps.T), 1)

    @property
    def s(self) -> FloatArray:
        """(n, 3) sliding surface in w [rad/s]."""
        return self._s.T

    @property
    def w_dw_w(self) -> FloatArray:
        """(n, 3) rate error w~ = w_nw_w - R_d_w w_nd_d [rad/s]."""
        return self._w_err.T

    @property
    def w_dot_cmd_b(self) -> FloatArray:
        """(n, 3) commanded body angular acceleration [rad/s^2]."""
        return self._w_dot_b.T

    @property
    def tau_cmd(self) -> FloatArray:
        """(n, 3) commanded body moment [N m]."""
        return self._tau.T

    @property
    def delta_cmd(self) -> FloatArray:
        """(n, 4) command before surface saturation (throttle as output)."""
        return np.stack((*self._d_raw, self.delta_t_prev), axis=1)

    @property
    def saturated(self) -> BoolArray:
        """(n, 4) bool: channel limited (surfaces at +-delta_max, throttle at 0/1)."""
        raw = np.stack(self._d_raw, axis=1)
        return np.concatenate(
            (raw != self.delta_prev[:, :3], (self._sat_hi | self._sat_lo)[:, None]), 1
        )

    # --- helpers ---------------------------------------------------------------------

    def _allocate(
        self, r: FloatArray, B: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Solve ``B [delta_a, delta_e, delta_r] = r`` using B's structure (§5.3).

        delta_e comes from the pitch row alone, (delta_a, delta_r) from the 2x2
        roll/yaw block (Set A/B determinant ``-0.0117 b^2 qS^2``, never zero).

        Args:
            r: (n, 3) moment still needed from the surfaces [N m].
            B: (n, 3, 3) moment per radian of ``[delta_a, delta_e, delta_r]``.

        Returns:
            Unsaturated ``(delta_e, delta_a, delta_r)``, each (n,) [rad].
        """
        b00, b02 = B[:, 0, 0], B[:, 0, 2]
        b20, b22 = B[:, 2, 0], B[:, 2, 2]
        det = b00 * b22 - b02 * b20
        r0, r2 = r[:, 0], r[:, 2]
        de = r[:, 1] / B[:, 1, 1]
        da = (b22 * r0 - b02 * r2) / det
        dr = (b00 * r2 - b20 * r0) / det
        return de, da, dr

    def _force_xw_without_thrust(
        self,
        x: FloatArray,
        wind_n: FloatArray,
        ad: fw.AirData,
        delta: FloatArray,
        T_p: FloatArray,
        Va_s: FloatArray,
    ) -> FloatArray:
        """``F0_x^w``: component along x_w of the aerodynamic force plus gravity [N].

        ``m Va_dot = F_x^w`` (PHYSICS §1.3); the thrust ``T_p`` (along x_b) of the
        throttle in ``delta`` is taken out again.
        """  # fmt: skip
        f_b, _ = fw.forces_moments(self.af, x, delta, wind_n)
        vr = ad.vr_b
        return (
            vr[:, 0] * (f_b[:, 0] - T_p) + vr[:, 1] * f_b[:, 1] + vr[:, 2] * f_b[:, 2]
        ) / Va_s

    def _wind_frame_rate(
        self, x: FloatArray, wind_n: FloatArray, ad: fw.AirData, Va_s: FloatArray
    ) -> FloatArray:
        """(3, n) ``w_bw^w = [-alpha_dot sin(beta), -alpha_dot cos(beta), beta_dot]``.

        From ``vr_b_dot = f_b / m - w_nb_b x vr_b`` (PHYSICS §1.3, wind rate neglected)
        with the force of the previous command.
        """
        f_b, _ = fw.forces_moments(self.af, x, self.delta_prev, wind_n)
        vr = ad.vr_b.T
        vr_dot = f_b.T / self._mass - _cross(x.T[10:13], vr)
        u, v, w = vr
        ud, vd, wd = vr_dot
        alpha_dot = (u * wd - w * ud) / np.maximum(u * u + w * w, self.gains.Va_min**2)
        Va_dot = (u * ud + v * vd + w * wd) / Va_s
        cb = np.maximum(np.cos(ad.beta), 1e-3)
        beta_dot = (vd * Va_s - v * Va_dot) / (Va_s * Va_s * cb)
        sb = np.sin(ad.beta)
        return np.stack((-alpha_dot * sb, -alpha_dot * np.cos(ad.beta), beta_dot))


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
