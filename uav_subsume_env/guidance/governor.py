"""Reference governor between guidance and autopilot (PHYSICS.md §5.6).

The tasks only concern the direction x_d = R_d^n e1 of the desired frame. The governor
keeps that direction as its target and makes it flyable:

* course chi and flight-path angle gamma are turned **separately**, each rate limited
  to Omega_max = min(a_max, g tan mu_max) / V_a, with |gamma_r| <= gamma_max: no
  great-circle turn through the vertical, hence no split-S;
* the roll about x is replaced by the bank mu from the required specific force, filtered
  (§6.8), which also gives mu_dot;
* q_nr comes from R_r^n = [x_r y_r z_r] by Shepperd's method
  (``rotations.quat_from_matrix``), kept sign-continuous;
* w_nr^r = R_n^r (chi_dot e3 + gamma_dot y_h + mu_dot x_r), exact for the
  R_r^n = R_z(chi) R_y(gamma) R_x(mu) construction; w_nr^r_dot from the §6.8 filter on
  it, clipped.

Frames as in :mod:`uav_subsume_env.guidance.tasks`; r is the reference frame. The state
(chi_r, gamma_r, mu filter, turn side) initialises from the current x_w on the first
call after a reset, wings level. With ``config.paper_literal`` q_nd, w_nd_d and the
filtered w_nd_d_dot pass straight through.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env.rotations import quat_make_continuous

from .filters import FilterState, filter_step
from .subsumption import GuidanceOutput
from .tasks import GuidanceConfig, GuidanceInput, _cols, _cross, _stack, _vnorm

__all__ = ["Reference", "ReferenceGovernor"]

FloatArray = NDArray[np.float64]
_E1 = np.array([1.0, 0.0, 0.0])
_E3 = np.array([0.0, 0.0, 1.0])


class Reference(NamedTuple):
    """Attitude reference for the autopilot (§5.2).

    Attributes:
        q_nr: (n, 4) reference attitude, sign-continuous.
        w_nr_r: (n, 3) its rate in r [rad/s].
        w_nr_r_dot: (n, 3) rate derivative, filtered and clipped [rad/s^2].
        chi: (n,) reference course [rad].
        gamma: (n,) reference flight-path angle [rad].
        mu: (n,) filtered bank [rad], > 0 right wing down.
    """

    q_nr: FloatArray
    w_nr_r: FloatArray
    w_nr_r_dot: FloatArray
    chi: FloatArray
    gamma: FloatArray
    mu: FloatArray

    @property
    def q(self) -> FloatArray:
        """Alias of ``q_nr``."""
        return self.q_nr

    @property
    def w(self) -> FloatArray:
        """Alias of ``w_nr_r``."""
        return self.w_nr_r

    @property
    def w_dot(self) -> FloatArray:
        """Alias of ``w_nr_r_dot``."""
        return self.w_nr_r_dot


def _qrot(q: tuple, v: tuple) -> tuple:
    """``quat_rotate(q, v)`` on component tuples (same operations as np.cross)."""
    eps = q[1:]
    t = tuple(2.0 * c for c in _cross(eps, v))
    u = _cross(eps, t)
    return tuple((v[i] + q[0] * t[i]) + u[i] for i in range(3))


def _shepperd(x: tuple, y: tuple, z: tuple) -> FloatArray:
    """``quat_from_matrix`` of R = [x y z] (columns), (n, 4)."""
    m00, m11, m22 = x[0], y[1], z[2]
    r21_12, r02_20, r10_01 = y[2] - z[1], z[0] - x[2], x[1] - y[0]
    r01p, r02p, r12p = y[0] + x[1], z[0] + x[2], z[1] + y[2]
    tr = m00 + m11 + m22
    cand = np.array(
        (
            1.0 + tr, r21_12, r02_20, r10_01,
            r21_12, 1.0 + m00 - m11 - m22, r01p, r02p,
            r02_20, r01p, 1.0 - m00 + m11 - m22, r12p,
            r10_01, r02p, r12p, 1.0 - m00 - m11 + m22,
        )
    ).reshape(4, 4, -1)  # fmt: skip
    k = np.argmax(np.array((tr, m00, m11, m22)), axis=0)
    q = cand[k, :, np.arange(len(k))]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def _wrap(a: FloatArray) -> FloatArray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class ReferenceGovernor:
    """Batched reference governor (PHYSICS §5.6) for n aircraft.

    Args:
        config: guidance config (its ``governor`` gains, ``paper_literal``, filters).
        n: number of aircraft.
    """

    def __init__(self, config: GuidanceConfig, n: int) -> None:
        if not isinstance(config, GuidanceConfig):
            raise ValueError("config must be a GuidanceConfig")
        self.config, self.n = config, int(n)
        self.chi = np.zeros(n)
        self.gamma = np.zeros(n)
        self.turn = np.zeros(n)  # last turn side, +1 right, -1 left, 0 none
        self.mu_cmd = np.zeros(n)
        self.mu_filt = FilterState(
            np.zeros((n, 1)), np.zeros((n, 1)), np.zeros(n, bool)
        )
        self.w_filt = FilterState.zeros((n,), 3)
        self.q_prev = np.zeros((n, 4))
        self.init = np.ones(n, bool)

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Re-initialise aircraft (all, or where ``mask`` (n,)) on the next call."""
        m = np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)
        self.init = self.init | m
        self.turn = np.where(m, 0.0, self.turn)
        self.mu_cmd = np.where(m, 0.0, self.mu_cmd)
        self.mu_filt = FilterState(
            np.where(m[:, None], 0.0, self.mu_filt.x),
            np.where(m[:, None], 0.0, self.mu_filt.x_dot),
            self.mu_filt.init & ~m,
        )
        self.w_filt = self.w_filt._replace(init=self.w_filt.init | m)

    def __call__(self, out: GuidanceOutput, inp: GuidanceInput) -> Reference:
        """One governor step.

        Args:
            out: guidance output (``q_nd``, ``w_nd_d``, ``w_nd_d_dot``).
            inp: the same step's guidance input (``Va``, ``x_w_n``, ``dt``).

        Returns:
            :class:`Reference`.
        """
        cfg, gc = self.config, self.config.governor
        dt = float(inp.dt)
        q_nd, w_nd_d = np.asarray(out.q_nd), np.asarray(out.w_nd_d)
        qd = _cols(q_nd)
        x_d = _qrot(qd, (1.0, 0.0, 0.0))  # 1. target direction x_d = R_d^n e1
        if cfg.paper_literal:
            chi_d = np.arctan2(x_d[1], x_d[0])
            gam_d = np.arcsin(np.clip(-x_d[2], -1.0, 1.0))
            self.init = np.zeros(self.n, bool)
            return Reference(
                q_nd, w_nd_d, np.asarray(out.w_nd_d_dot), chi_d, gam_d, np.zeros(self.n)
            )
        Va = np.maximum(np.asarray(inp.Va, np.float64), gc.Va_min)
        # 6. initialise from the current x_w
        xw = _cols(np.asarray(inp.x_w_n, np.float64))
        nxw = np.maximum(_vnorm(xw), 1e-12)
        ini = self.init
        if ini.any():
            chi_r = np.where(ini, np.arctan2(xw[1] / nxw, xw[0] / nxw), self.chi)
            gam_r = np.where(
                ini,
                np.clip(
                    np.arcsin(np.clip(-(xw[2] / nxw), -1, 1)),
                    -gc.gamma_max,
                    gc.gamma_max,
                ),
                self.gamma,
            )
        else:
            chi_r, gam_r = self.chi, self.gamma

        xN, xE, xD = x_d
        chi_d = np.arctan2(xE, xN)
        gam_d = np.clip(np.arcsin(np.clip(-xD, -1.0, 1.0)), -gc.gamma_max, gc.gamma_max)
        # feedforward: x_d_dot = (R_d^n w_nd^d) x x_d
        xdot = _cross(_qrot(qd, _cols(w_nd_d)), x_d)
        hor2 = np.maximum(xN * xN + xE * xE, 1e-6)
        chi_dot_ff = (xN * xdot[1] - xE * xdot[0]) / hor2
        gam_dot_ff = -xdot[2] / np.sqrt(hor2)

        # 2. rates, course and flight path separately (no split-S)
        dchi = _wrap(chi_d - chi_r)
        flip = (
            (np.abs(dchi) > gc.reversal_angle)
            & (self.turn != 0.0)
            & (np.sign(dchi) != self.turn)
        )
        dchi = np.where(
            flip, dchi + 2.0 * np.pi * self.turn, dchi
        )  # keep the turn side
        turn = np.where(np.abs(dchi) > 1e-9, np.sign(dchi), self.turn)
        Om = gc.turn_rate_limit_accel / Va
        chi_dot = np.clip(chi_dot_ff + gc.k_chi * dchi, -Om, Om)
        gam_dot = np.clip(gam_dot_ff + gc.k_gamma * (gam_d - gam_r), -Om, Om)
        # |gamma_r| <= gamma_max exactly, and gam_dot is the rate actually flown
        gam_dot = np.clip(
            gam_dot, (-gc.gamma_max - gam_r) / dt, (gc.gamma_max - gam_r) / dt
        )
        chi_r = _wrap(chi_r + chi_dot * dt)  # 6. integrate
        gam_r = np.clip(gam_r + gam_dot * dt, -gc.gamma_max, gc.gamma_max)

        # 3. reference axes
        cg, sg, cc, sc = np.cos(gam_r), np.sin(gam_r), np.cos(chi_r), np.sin(chi_r)
        zero = np.zeros_like(sc)
        x_r = (cg * cc, cg * sc, -sg)
        y_h = (-sc, cc, zero)
        z_h = _cross(x_r, y_h)
        # 4. bank from the required specific force
        cdc = chi_dot * cg
        g = gc.g
        f = tuple(
            Va * (cdc * y_h[i] - gam_dot * z_h[i]) - g * (_E3[i] - x_r[i] * x_r[2])
            for i in range(3)
        )
        fy = (f[0] * y_h[0] + f[1] * y_h[1]) + f[2] * y_h[2]
        fz = (f[0] * z_h[0] + f[1] * z_h[1]) + f[2] * z_h[2]
        mu = np.clip(np.arctan2(fy, -fz), -gc.mu_max, gc.mu_max)
        mu = np.where(_vnorm(f) < gc.f_min, self.mu_cmd, mu)
        mu_filt = filter_step(
            self.mu_filt,
            mu[:, None],
            dt,
            gc.mu_filter_omega,
            cfg.filter_zeta,
            cfg.filter_method,
        )  # §6.8, omega_f = 5
        mu_f, mu_dot = mu_filt.x[:, 0], mu_filt.x_dot[:, 0]
        cm, sm = np.cos(mu_f), np.sin(mu_f)
        z_r = tuple(cm * z_h[i] - sm * y_h[i] for i in range(3))
        y_r = _cross(z_r, x_r)
        # 5. q_nr by Shepperd's method, sign-continuous
        q_nr = _shepperd(x_r, y_r, z_r)
        q_nr = np.where(ini[:, None], q_nr, quat_make_continuous(q_nr, self.q_prev))
        w_nr_n = tuple(
            (chi_dot * _E3[i] + gam_dot * y_h[i]) + mu_dot * x_r[i] for i in range(3)
        )
        w_nr_r = _stack(
            [(a[0] * w_nr_n[0] + a[1] * w_nr_n[1]) + a[2] * w_nr_n[2]
             for a in (x_r, y_r, z_r)]
        )  # fmt: skip
        w_filt = filter_step(
            self.w_filt,
            w_nr_r,
            dt,
            gc.w_dot_filter_omega,
            cfg.filter_zeta,
            cfg.filter_method,
        )
        w_dot = np.clip(w_filt.x_dot, -gc.w_dot_max, gc.w_dot_max)

        self.chi, self.gamma, self.turn, self.mu_cmd = chi_r, gam_r, turn, mu
        self.mu_filt, self.w_filt, self.q_prev = mu_filt, w_filt, q_nr
        self.init = np.zeros(self.n, bool)
        return Reference(q_nr, w_nr_r, w_dot, chi_r, gam_r, mu_f)
