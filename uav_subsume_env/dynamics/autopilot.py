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
  thrust is inverted in closed form with :func:`fixedwing.thrust_inverse` (§5.5).

The model terms at the current state (air data, moment at zero deflection, F0_x^w and
its derivative by the surfaces, T_p(Va, 0)) come from one pass of
:func:`fixedwing.control_terms`, which runs the kernel of :func:`fixedwing.step`; the
aerodynamic model exists only there.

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


# rows of the autopilot in its workspace (after fixedwing.control_terms' 16 rows)
_AP_LAYOUT: dict[str, int] = {}
_AP_ROWS = 0
for _name, _k in (
    ("ha", 2), ("cs", 4), ("pbw", 4), ("o16", 16), ("qnw", 4), ("qdw", 4),
    ("rwd", 9), ("rwb", 9), ("wnw", 6), ("wnww", 3), ("werr", 3), ("a4", 4),
    ("s", 3), ("wdw", 3), ("wdb", 3), ("dqs", 3), ("draw", 3), ("ls", 1), ("tt", 4),
):  # fmt: skip
    _AP_LAYOUT[_name] = _AP_ROWS
    _AP_ROWS += _k
_HALF = np.array(0.5)
_ONE = np.array(1.0)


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
        self.n = n = int(n)
        self.gains = g = AutopilotGains() if gains is None else gains
        self._lam = float(g.lam)
        self._K = g.K_vec[:, None]  # (3, 1)
        self._J = af.J[:, :, None]  # (3, 3, 1)
        self._mass = float(af.mass)
        self._dmax = float(af.delta_max)
        self.sigma = np.ones(n)
        self.I_V = np.zeros(n)
        self.delta_t_prev = np.full(n, 0.5)
        self.delta_prev = np.zeros((n, 4))
        self.delta_prev[:, 3] = 0.5
        self._fresh = np.ones(n, dtype=bool)
        self._any_fresh = True
        self._sat = np.zeros(n)  # +1: delta_t at 1, -1: at 0, else 0
        self.Va_err = np.zeros(n)
        self.T_req = np.zeros(n)
        self._state_keys = (*self.__dict__, "_state_keys")
        self._build(n)

    def __getstate__(self) -> dict:
        """Pickle the controller state; workspace views are rebuilt on load."""
        state = {k: self.__dict__[k] for k in self._state_keys}
        state["_WS"] = self._w.WS.copy()
        return state

    def __setstate__(self, state: dict) -> None:
        """Restore from :meth:`__getstate__`: rebuild the workspace, copy its rows."""
        WS = state.pop("_WS")
        self.__dict__.update(state)
        self._build(self.n)
        self._w.WS[...] = WS

    def _build(self, n: int) -> None:
        """Workspace rows (shared with fixedwing.control_terms) and gather tables."""
        w = self._w = fw.control_workspace(self.af, n, self.gains.Va_min, _AP_ROWS)
        WS = w.WS
        base = w.r_user + 16
        R = {k: base + r for k, r in _AP_LAYOUT.items()}
        self._R = R

        def v(name: str, k: int) -> FloatArray:
            return WS[R[name] : R[name] + k]

        self._ha, self._cs, self._pbw = v("ha", 2), v("cs", 4), v("pbw", 4)
        self._pbw3 = self._pbw.reshape(2, 2, n)
        self._o16 = v("o16", 16)
        self._o44 = self._o16.reshape(4, 4, n)
        self._qnw, self._qdw = v("qnw", 4), v("qdw", 4)
        self._qdw[0] = 1.0  # eta~ = 1 before the first call
        self._rwd, self._rwb = v("rwd", 9), v("rwb", 9)
        self._rwd3, self._rwb3 = self._rwd.reshape(3, 3, n), self._rwb.reshape(3, 3, n)
        self._wnw = v("wnw", 6)  # [w_nd_w, w_nd_w_dot]
        self._wnww, self._werr, self._a4 = v("wnww", 3), v("werr", 3), v("a4", 4)
        self._sv, self._wdw, self._wdb = v("s", 3), v("wdw", 3), v("wdb", 3)
        self._dqs, self._draw = v("dqs", 3), v("draw", 3)
        self._ls, self._tt = WS[R["ls"]], v("tt", 4)
        self._G16 = np.empty((16, n))
        self._G36 = np.empty((36, n))
        self._PR3 = np.empty((3, 3, n))
        self._GL = np.empty((21, n))
        self._GR = np.empty((21, n))
        self._F4 = np.empty((4, n))
        # gather tables: q_nb (x) q_bw with q_bw = sgn * pbw[perm] (see __call__)
        perm, sg = np.array([0, 3, 2, 1]), np.array([1.0, -1.0, -1.0, 1.0])
        i, j = _QM_IDX // 4, _QM_IDX % 4
        o16 = R["o16"]
        self._i_qnw = (o16 + 4 * i + perm[j]).astype(np.intp)
        self._c_qnw = (_QM_SGN[:, 0] * sg[j])[:, None]
        self._i_qdw = (o16 + _QM_IDX).astype(np.intp)
        self._i_rwd = (o16 + _R_IDX).astype(np.intp)
        i, j = _R_IDX // 4, _R_IDX % 4
        self._i_rwb = (o16 + 4 * perm[i] + perm[j]).astype(np.intp)
        self._c_rwb = (_R_SGN[:, 0] * sg[i] * sg[j])[:, None]
        self._lay_wdot = self._layer_wdot()
        self._lay_dqs = self._layer_dqs()

    def _pad(self, rows: list[list[tuple[int, int, float]]], k: int):
        one = self._w.r_one
        rows = [r + [(one, one, 0.0)] * (k - len(r)) for r in rows]
        L = np.array([t[0] for r in rows for t in r], dtype=np.intp)
        Rr = np.array([t[1] for r in rows for t in r], dtype=np.intp)
        C = np.array([t[2] for r in rows for t in r])[:, None]
        return L, Rr, C, k

    def _layer_wdot(self):
        """w_dot_w = w_nd_w_dot - w~ x w_nd_w - ls eps_dot - K s (PHYSICS §5.2) as
        signed products, ``ls eps_dot = 0.5 (a4_0 w~ + a4_eps x w~)``, a4 = ls q_dw."""
        R, one = self._R, self._w.r_one
        we, wn, a4, s = R["werr"], R["wnw"], R["a4"], R["s"]
        K = self._K[:, 0]
        rows = []
        for i in range(3):
            j, k = (i + 1) % 3, (i + 2) % 3
            rows.append([
                (wn + 3 + i, one, 1.0),
                (we + j, wn + k, -1.0), (we + k, wn + j, 1.0),
                (a4, we + i, -0.5),
                (a4 + 1 + j, we + k, -0.5), (a4 + 1 + k, we + j, 0.5),
                (s + i, one, -float(K[i])),
            ])  # fmt: skip
        return self._pad(rows, 7)

    def _layer_dqs(self):
        """qS [de, da, dr] = inv_alloc (J w_dot_b + w x J w - tau0) (§5.2-5.3)."""
        R, w = self._R, self._w
        c = w.c
        J = self.af.J
        wdb, xw, one = R["wdb"], w.r_x[0] + 10, w.r_one
        tau0 = w.r_user + 2
        eps = np.zeros((3, 3, 3))
        eps[0, 1, 2] = eps[1, 2, 0] = eps[2, 0, 1] = 1.0
        eps[0, 2, 1] = eps[2, 1, 0] = eps[1, 0, 2] = -1.0
        rows = []
        for o in range(3):
            terms: dict[tuple[int, int], float] = {}

            def add(key, val, terms=terms):
                terms[key] = terms.get(key, 0.0) + val

            for i in range(3):
                a = c.inv_alloc[o, i]
                if a == 0.0:
                    continue
                for j in range(3):
                    add((wdb + j, one), a * J[i, j])
                for j in range(3):
                    for k in range(3):
                        for m in range(3):
                            e = eps[i, j, k] * J[k, m]
                            if e != 0.0:
                                jj, mm = min(j, m), max(j, m)
                                add((xw + jj, xw + mm), a * e)
                add((tau0 + i, one), -a)
            rows.append([(k[0], k[1], v) for k, v in terms.items() if v != 0.0])
        return self._pad(rows, max(len(r) for r in rows))

    def _bilinear(self, lay, out: FloatArray) -> None:
        L, Rr, C, k = lay
        m = L.shape[0]
        GL, GR = self._GL[:m], self._GR[:m]
        WS = self._w.WS
        np.take(WS, L, 0, GL, "clip")
        np.take(WS, Rr, 0, GR, "clip")
        np.multiply(GL, GR, out=GL)
        np.multiply(GL, C, out=GL)
        np.add.reduce(GL.reshape(-1, k, self.n), 1, None, out)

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
        self._any_fresh = bool(self._fresh.any())
        self.sigma = np.where(m, 1.0, self.sigma)
        self.I_V = np.where(m, 0.0, self.I_V)
        self.delta_t_prev = np.where(m, np.clip(dt_, 0.0, 1.0), self.delta_t_prev)
        self.delta_prev = np.where(m[:, None], 0.0, self.delta_prev)
        self.delta_prev[:, 3] = self.delta_t_prev
        self._sat = np.where(m, 0.0, self._sat)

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
        g, n = self.gains, self.n
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (n, 13):
            raise ValueError(f"x has shape {x.shape}, expected ({n}, 13)")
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
        mul, add, take, red = np.multiply, np.add, np.take, np.add.reduce
        WS = self._w.WS

        # --- model terms at the current state, one pass (fixedwing) -----------------
        t = fw.control_terms(self._w, x, wind_n, self.delta_t_prev)
        X = t.X
        w_nb_b = X[10:13]

        # --- wind frame (PHYSICS §1.3): q_bw from the half angles ------------------
        # q_bw = [cos a/2, 0, -sin a/2, 0] (x) [cos b/2, 0, 0, sin b/2]
        #      = [ca cb, -sa sb, -sa cb, ca sb] = sgn * pbw[perm], with
        # pbw = [ca cb, ca sb, sa cb, sa sb] (ca = cos(a/2), ...); the signs and the
        # permutation are folded into the gather tables below.
        cs = self._cs
        mul(t.ab, _HALF, out=self._ha)
        np.cos(self._ha, out=cs[0:2])
        np.sin(self._ha, out=cs[2:4])
        mul(cs[0::2, None], cs[None, 1::2], out=self._pbw3)
        G16 = self._G16
        mul(X[6:10, None], self._pbw[None], out=self._o44)  # q_nb (x) q_bw
        take(WS, self._i_qnw, 0, G16, "clip")
        mul(G16, self._c_qnw, out=G16)
        red(G16.reshape(4, 4, n), 1, None, self._qnw)

        # --- attitude error and the hysteretic sign (§5.1) --------------------------
        mul(q_nd.T[:, None], self._qnw[None], out=self._o44)  # q_nd* (x) q_nw
        take(WS, self._i_qdw, 0, G16, "clip")
        mul(G16, _QCM_SGN, out=G16)
        qdw = self._qdw
        red(G16.reshape(4, 4, n), 1, None, qdw)
        eta = qdw[0]
        sigma = self.sigma
        if self._any_fresh:
            sigma = np.where(self._fresh, np.where(eta >= 0.0, 1.0, -1.0), sigma)
            self._fresh[:] = False
            self._any_fresh = False
        # flip where sigma eta~ < -delta_h: sigma <- sign(sigma (sigma eta~ + delta_h))
        tt = self._tt[0]
        mul(sigma, eta, out=tt)
        add(tt, g.delta_h, out=tt)
        mul(tt, sigma, out=tt)
        sigma = np.copysign(_ONE, tt)

        # --- rotations R_w_d (of q_dw) and R_w_b (of q_bw) ---------------------------
        G36 = self._G36
        mul(qdw[:, None], qdw[None], out=self._o44)
        take(WS, self._i_rwd, 0, G36, "clip")
        mul(G36, _R_SGN, out=G36)
        red(G36.reshape(9, 4, n), 1, None, self._rwd)
        mul(self._pbw[:, None], self._pbw[None], out=self._o44)
        take(WS, self._i_rwb, 0, G36, "clip")
        mul(G36, self._c_rwb, out=G36)
        red(G36.reshape(9, 4, n), 1, None, self._rwb)
        PR3, wnw = self._PR3, self._wnw
        mul(self._rwd3, w_nd_d.T[:, None], out=PR3)  # R_d^w w_nd_d
        red(PR3, 0, None, wnw[0:3])
        mul(self._rwd3, w_nd_d_dot.T[:, None], out=PR3)
        red(PR3, 0, None, wnw[3:6])
        mul(self._rwb3, w_nb_b[:, None], out=PR3)  # R_b^w w_nb_b
        red(PR3, 0, None, self._wnww)
        if g.exact_wind_rate:
            w_bw_w = self._wind_frame_rate(x, wind_n, t)
            add(self._wnww, w_bw_w, out=self._wnww)

        # --- sliding surface and torque law (§5.2) ----------------------------------
        werr, a4, s = self._werr, self._a4, self._sv
        np.subtract(self._wnww, wnw[0:3], out=werr)  # w~ = w_dw^w
        mul(sigma, self._lam, out=self._ls)
        mul(qdw, self._ls, out=a4)
        add(werr, a4[1:4], out=s)
        wdw = self._wdw
        self._bilinear(self._lay_wdot, wdw)
        if g.k_s > 0.0:
            wdw -= g.k_s * np.clip(s / g.phi, -1.0, 1.0)
        if g.exact_wind_rate:
            # w_nw = R_b^w w_nb + w_bw => R_b^w w_nb_dot = w_nw_dot + w_bw x R_b^w w_nb
            # (w_bw_dot neglected)
            wdw += _cross(w_bw_w, self._wnww - w_bw_w)
        mul(self._rwb3, wdw[None], out=PR3)  # R_w_b w_dot_w
        red(PR3, 1, None, self._wdb)

        # --- moment allocation (§5.3): qS [de, da, dr] = A^-1 (tau - tau0) ----------
        draw = self._draw
        self._bilinear(self._lay_dqs, self._dqs)
        np.divide(self._dqs, t.qS, out=draw)
        D = np.empty((5, n))  # [1, de, da, dr, dt]
        dmax = self._dmax
        np.maximum(draw[0], -dmax, out=D[1])
        np.minimum(D[1], dmax, out=D[1])
        if g.scale_lateral:
            tt = self._tt
            np.abs(draw[1:3], out=tt[0:2])
            np.maximum(tt[0], tt[1], out=tt[2])
            np.maximum(tt[2], dmax, out=tt[2])
            np.divide(dmax, tt[2], out=tt[2])
            mul(draw[1:3], tt[2], out=D[2:4])
        else:
            np.maximum(draw[1:3], -dmax, out=D[2:4])
            np.minimum(D[2:4], dmax, out=D[2:4])

        # --- airspeed and throttle (§5.5) --------------------------------------------
        Va_err = np.subtract(t.Va, Vd)  # Vd, Vd_dot: scalar or (n,), broadcast
        # anti-windup: freeze I_V while delta_t sits at a limit and V~ pushes further in
        push = np.less(mul(self._sat, Va_err), 0.0)
        I_V = mul(Va_err, dt)
        add(I_V, self.I_V, out=I_V)
        np.copyto(I_V, self.I_V, where=push)
        # F_x^w without thrust at the new surfaces: F0 + dF . [de, da, dr]
        D[0] = 1.0
        F4 = self._F4
        mul(WS[self._w.r_user + 5 : self._w.r_user + 9], D[0:4], out=F4)
        F0 = red(F4, 0)
        ca_cb = np.maximum(t.cacb, g.cos_min)
        T_req = mul(Va_err, -self._mass * g.k_V)
        T_req -= (self._mass * g.k_I) * I_V
        if not (np.ndim(Vd_dot) == 0 and Vd_dot == 0.0):
            T_req += self._mass * np.asarray(Vd_dot, dtype=np.float64)
        T_req -= F0
        T_req /= ca_cb
        dt_cmd = fw.thrust_inverse(self.af, t.Va, t.Va2, T_req, t.T0)
        D[4] = dt_cmd
        sat = np.greater_equal(dt_cmd, 1.0).astype(np.float64)
        sat -= dt_cmd <= 0.0

        delta = D[1:5].T
        # --- state and diagnostics -------------------------------------------------
        self.sigma = sigma
        self.I_V = I_V
        self.delta_t_prev = dt_cmd
        self.delta_prev = delta
        self._sat = sat
        self.Va_err = Va_err
        self.T_req = T_req
        return delta

    # --- diagnostics of the last call (copies) ---------------------------------------

    @property
    def eta(self) -> FloatArray:
        """(n,) eta~ of q_dw."""
        return self._qdw[0].copy()

    @property
    def Va(self) -> FloatArray:
        """(n,) airspeed [m/s] at the last call."""
        return self._w.WS[self._w.r_b + 3].copy()

    @property
    def e_q(self) -> FloatArray:
        """(n, 4) error function ``[1 - sigma eta~, eps~]`` (§5.1)."""
        q = self._qdw.T.copy()
        q[:, 0] = 1.0 - self.sigma * q[:, 0]
        return q

    @property
    def s(self) -> FloatArray:
        """(n, 3) sliding surface in w [rad/s]."""
        return self._sv.T.copy()

    @property
    def w_dw_w(self) -> FloatArray:
        """(n, 3) rate error w~ = w_nw_w - R_d_w w_nd_d [rad/s]."""
        return self._werr.T.copy()

    @property
    def w_dot_cmd_b(self) -> FloatArray:
        """(n, 3) commanded body angular acceleration [rad/s^2]."""
        return self._wdb.T.copy()

    @property
    def tau_cmd(self) -> FloatArray:
        """(n, 3) commanded body moment ``J w_dot_cmd_b + w x J w`` [N m]."""
        w = self._w.X[0][10:13]
        tau = _mv(self._J, self._wdb) + _cross(w, _mv(self._J, w))
        return tau.T.copy()

    @property
    def delta_cmd(self) -> FloatArray:
        """(n, 4) command before surface saturation (throttle as output)."""
        return np.concatenate((self._draw.T, self.delta_t_prev[:, None]), axis=1)

    @property
    def saturated(self) -> BoolArray:
        """(n, 4) bool: channel limited (surfaces at +-delta_max, throttle at 0/1)."""
        return np.concatenate(
            (self._draw.T != self.delta_prev[:, :3], (self._sat != 0.0)[:, None]), 1
        )

    # --- helpers ---------------------------------------------------------------------

    def _wind_frame_rate(
        self, x: FloatArray, wind_n: ArrayLike, t: fw.ControlTerms
    ) -> FloatArray:
        """(3, n) ``w_bw^w = [-alpha_dot sin(beta), -alpha_dot cos(beta), beta_dot]``.

        From ``vr_b_dot = f_b / m - w_nb_b x vr_b`` (PHYSICS §1.3, wind rate neglected)
        with the force of the previous command.
        """
        f_b, _ = fw.forces_moments(self.af, x, self.delta_prev, wind_n)
        vr = t.vr
        vr_dot = f_b.T / self._mass - _cross(t.X[10:13], vr)
        u, v, w = vr
        ud, vd, wd = vr_dot
        Va_s = t.Va_s
        beta = t.ab[1]
        alpha_dot = (u * wd - w * ud) / np.maximum(u * u + w * w, self.gains.Va_min**2)
        Va_dot = (u * ud + v * vd + w * wd) / Va_s
        cb = np.maximum(np.cos(beta), 1e-3)
        beta_dot = (vd * Va_s - v * Va_dot) / (Va_s * Va_s * cb)
        sb = np.sin(beta)
        return np.stack((-alpha_dot * sb, -alpha_dot * np.cos(beta), beta_dot))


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
