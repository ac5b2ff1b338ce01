"""Reference governor between guidance and autopilot (PHYSICS.md §5.6).

The tasks only concern the direction x_d = R_d^n e1 of the desired frame. The governor
keeps that direction as its target and makes it flyable:

* course chi and flight-path angle gamma are turned **separately**, each rate limited
  to Omega_max = min(a_max, g tan mu_max) / V_a, with |gamma_r| <= gamma_max: no
  great-circle turn through the vertical, hence no split-S;
* the roll about x is replaced by the bank mu from the required specific force, filtered
  (§6.8), which also gives mu_dot;
* q_nr comes from R_r^n = [x_r y_r z_r] by Shepperd's method
  (``rotations.quat_from_matrix_k``), kept sign-continuous;
* w_nr^r = R_n^r (chi_dot e3 + gamma_dot y_h + mu_dot x_r), exact for the
  R_r^n = R_z(chi) R_y(gamma) R_x(mu) construction; w_nr^r_dot from the §6.8 filter on
  it, clipped.

Frames as in :mod:`uav_subsume_env.guidance.tasks`; r is the reference frame. The state
(chi_r, gamma_r, mu filter, turn side) initialises from the current x_w on the first
call after a reset, wings level. With ``config.paper_literal`` q_nd, w_nd_d and the
filtered w_nd_d_dot pass straight through.

Compiled kernel (per aircraft, over rows i0 <= i < i1, allocates nothing):
:func:`governor_step_k` on
``ReferenceGovernor.params`` (:class:`~uav_subsume_env.guidance.tasks.GovernorParams`)
and ``.kstate`` (:class:`GovernorKernelState`), writing a :class:`Reference` of n-first
arrays at rows i. :class:`ReferenceGovernor` is the batched wrapper.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import kernel, kernel_inline
from uav_subsume_env.rotations import (
    quat_from_matrix_k,
    quat_make_continuous_k,
    quat_rotate_k,
)

from .filters import FilterState, filter_coefficients_k, filter_step_k, filter_update
from .subsumption import GuidanceOutput
from .tasks import GuidanceConfig, GuidanceInput, _arr

__all__ = ["Reference", "ReferenceGovernor", "GovernorKernelState", "governor_step_k"]

FloatArray = NDArray[np.float64]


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

    @classmethod
    def empty(cls, n: int) -> Reference:
        """Output arrays for n aircraft."""
        z = np.zeros
        return cls(z((n, 4)), z((n, 3)), z((n, 3)), z(n), z(n), z(n))


class GovernorKernelState(NamedTuple):
    """The governor's state, n-first arrays updated in place by the kernel.

    Attributes:
        chi, gamma: (n,) reference course and flight-path angle [rad].
        turn: (n,) last turn side, +1 right, -1 left, 0 none.
        mu_cmd: (n,) last unfiltered bank command [rad].
        mu_x, mu_x_dot: (n, 1) bank filter; mu_init (n,) bool.
        w_x, w_x_dot: (n, 3) filter on w_nr_r; w_init (n,) bool.
        q_prev: (n, 4) previous q_nr.
        init: (n,) bool, (re)initialise from x_w on the next step.
        work_R: (n, 3, 3) scratch; work_v: (n, 3, 3) scratch vectors.
    """

    chi: FloatArray
    gamma: FloatArray
    turn: FloatArray
    mu_cmd: FloatArray
    mu_x: FloatArray
    mu_x_dot: FloatArray
    mu_init: NDArray[np.bool_]
    w_x: FloatArray
    w_x_dot: FloatArray
    w_init: NDArray[np.bool_]
    q_prev: FloatArray
    init: NDArray[np.bool_]
    work_R: FloatArray
    work_v: FloatArray

    @classmethod
    def fresh(cls, n: int) -> GovernorKernelState:
        """The state of a new governor: everything starts on the first call."""
        z = np.zeros
        return cls(
            chi=z(n), gamma=z(n), turn=z(n), mu_cmd=z(n), mu_x=z((n, 1)),
            mu_x_dot=z((n, 1)), mu_init=z(n, bool), w_x=z((n, 3)), w_x_dot=z((n, 3)),
            w_init=np.ones(n, bool), q_prev=z((n, 4)), init=np.ones(n, bool),
            work_R=z((n, 3, 3)), work_v=z((n, 3, 3)),
        )  # fmt: skip


@kernel_inline
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@kernel_inline
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@kernel_inline
def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@kernel_inline
def _ff_weight(ff, err, guard):
    """Weight of a feedforward rate ``ff`` against the error ``err`` [rad]: 1 when they
    agree in sign, else ``max(0, 1 - |err| / guard)`` (none beyond ``guard``)."""
    if ff * err >= 0.0:
        return 1.0
    return max(0.0, 1.0 - abs(err) / guard)


@kernel
def governor_step_k(
    gvp, gs, i0, i1, dt, Va_rows, x_w_n_rows, q_nd_rows, w_nd_d_rows, w_nd_d_dot_rows,
    ref,
):  # fmt: skip
    """One governor step of each aircraft i0 <= i < i1 (PHYSICS §5.6), one at a time.

    Args:
        gvp: :class:`~uav_subsume_env.guidance.tasks.GovernorParams`.
        gs: :class:`GovernorKernelState` (updated at rows i).
        i0, i1: the aircraft (rows of every n-first array).
        dt: step [s].
        Va_rows: (n,) airspeed [m/s] (``Va`` below is row i).
        x_w_n_rows: (n, 3) wind-frame x axis (``x_w_n``).
        q_nd_rows: (n, 4) desired attitude (``q_nd``); w_nd_d_rows, w_nd_d_dot_rows:
            (n, 3) its rate and derivative (``w_nd_d``, ``w_nd_d_dot``).
        ref: :class:`Reference` of n-first arrays, written at rows i.

    The loop is inside the kernel so that the driver makes one call per chunk of
    envs and substep: an out-of-line call copies every array of its NamedTuple
    arguments (~9 machine words each), which per aircraft cost more than the work.
    """
    # the §6.8 filters' step coefficients: the same for every aircraft of the call
    coef_mu = filter_coefficients_k(
        gvp.mu_filter_omega, dt, gvp.filter_zeta, gvp.filter_semi_implicit
    )
    coef_w = filter_coefficients_k(
        gvp.w_dot_filter_omega, dt, gvp.filter_zeta, gvp.filter_semi_implicit
    )
    for i in range(i0, i1):
        Va, x_w_n, q_nd = Va_rows[i], x_w_n_rows[i], q_nd_rows[i]
        w_nd_d, w_nd_d_dot = w_nd_d_rows[i], w_nd_d_dot_rows[i]
        x_d = gs.work_v[i, 0]
        x_d[0], x_d[1], x_d[2] = 1.0, 0.0, 0.0
        quat_rotate_k(q_nd, x_d, x_d)  # 1. target direction x_d = R_d^n e1
        xN, xE, xD = x_d[0], x_d[1], x_d[2]
        if gvp.paper_literal:
            for k in range(4):
                ref.q_nr[i, k] = q_nd[k]
            for k in range(3):
                ref.w_nr_r[i, k] = w_nd_d[k]
                ref.w_nr_r_dot[i, k] = w_nd_d_dot[k]
            ref.chi[i] = math.atan2(xE, xN)
            ref.gamma[i] = math.asin(_clip(-xD, -1.0, 1.0))
            ref.mu[i] = 0.0
            gs.init[i] = False
            continue
        g_max = gvp.gamma_max
        Va = max(Va, gvp.Va_min)
        ini = gs.init[i]
        if ini:  # 6. initialise from the current x_w
            nxw = max(
                math.sqrt(
                    x_w_n[0] * x_w_n[0] + x_w_n[1] * x_w_n[1] + x_w_n[2] * x_w_n[2]
                ),
                1e-12,
            )
            chi_r = math.atan2(x_w_n[1] / nxw, x_w_n[0] / nxw)
            gam_r = _clip(math.asin(_clip(-(x_w_n[2] / nxw), -1.0, 1.0)), -g_max, g_max)
        else:
            chi_r, gam_r = gs.chi[i], gs.gamma[i]
        chi_d = math.atan2(xE, xN)
        gam_d = _clip(math.asin(_clip(-xD, -1.0, 1.0)), -g_max, g_max)
        # feedforward: x_d_dot = (R_d^n w_nd^d) x x_d
        w_n = gs.work_v[i, 1]
        quat_rotate_k(q_nd, w_nd_d, w_n)
        xd0 = w_n[1] * xD - w_n[2] * xE
        xd1 = w_n[2] * xN - w_n[0] * xD
        xd2 = w_n[0] * xE - w_n[1] * xN
        hor2 = max(xN * xN + xE * xE, 1e-6)
        chi_dot_ff = (xN * xd1 - xE * xd0) / hor2
        gam_dot_ff = -xd2 / math.sqrt(hor2)

        # 2. rates, course and flight path separately (no split-S)
        dchi = _wrap(chi_d - chi_r)
        turn = gs.turn[i]
        if abs(dchi) > gvp.reversal_angle and turn != 0.0 and _sign(dchi) != turn:
            dchi = dchi + 2.0 * math.pi * turn  # keep the turn side
        if abs(dchi) > 1e-9:
            turn = _sign(dchi)
        Om = gvp.turn_rate_limit_accel / Va
        dgam = gam_d - gam_r
        if gvp.ff_guard > 0.0:  # the feedforward never turns against the error
            chi_dot_ff *= _ff_weight(chi_dot_ff, dchi, gvp.ff_guard)
            gam_dot_ff *= _ff_weight(gam_dot_ff, dgam, gvp.ff_guard)
        chi_dot = _clip(chi_dot_ff + gvp.k_chi * dchi, -Om, Om)
        gam_dot = _clip(gam_dot_ff + gvp.k_gamma * dgam, -Om, Om)
        # |gamma_r| <= gamma_max exactly, and gam_dot is the rate actually flown
        gam_dot = _clip(gam_dot, (-g_max - gam_r) / dt, (g_max - gam_r) / dt)
        chi_r = _wrap(chi_r + chi_dot * dt)  # 6. integrate
        gam_r = _clip(gam_r + gam_dot * dt, -g_max, g_max)

        # 3. reference axes
        cg, sg = math.cos(gam_r), math.sin(gam_r)
        cc, sc = math.cos(chi_r), math.sin(chi_r)
        x0, x1, x2 = cg * cc, cg * sc, -sg  # x_r
        y0, y1, y2 = -sc, cc, 0.0  # y_h
        z0, z1, z2 = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0  # z_h
        # 4. bank from the required specific force
        cdc = chi_dot * cg
        g = gvp.g
        f0 = Va * (cdc * y0 - gam_dot * z0) - g * (0.0 - x0 * x2)
        f1 = Va * (cdc * y1 - gam_dot * z1) - g * (0.0 - x1 * x2)
        f2 = Va * (cdc * y2 - gam_dot * z2) - g * (1.0 - x2 * x2)
        fy = (f0 * y0 + f1 * y1) + f2 * y2
        fz = (f0 * z0 + f1 * z1) + f2 * z2
        mu = _clip(math.atan2(fy, -fz), -gvp.mu_max, gvp.mu_max)
        if math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) < gvp.f_min:
            mu = gs.mu_cmd[i]
        mu_f, mu_dot = filter_update(
            gs.mu_x[i, 0], gs.mu_x_dot[i, 0], mu, gs.mu_init[i], coef_mu
        )  # §6.8, omega_f = 5
        gs.mu_x[i, 0], gs.mu_x_dot[i, 0] = mu_f, mu_dot
        gs.mu_init[i] = False
        cm, sm = math.cos(mu_f), math.sin(mu_f)
        zr0, zr1, zr2 = cm * z0 - sm * y0, cm * z1 - sm * y1, cm * z2 - sm * y2  # z_r
        yr0, yr1, yr2 = (
            zr1 * x2 - zr2 * x1,
            zr2 * x0 - zr0 * x2,
            zr0 * x1 - zr1 * x0,
        )  # y_r
        # 5. q_nr by Shepperd's method from R_r^n = [x_r y_r z_r], sign-continuous
        R = gs.work_R[i]
        R[0, 0], R[1, 0], R[2, 0] = x0, x1, x2
        R[0, 1], R[1, 1], R[2, 1] = yr0, yr1, yr2
        R[0, 2], R[1, 2], R[2, 2] = zr0, zr1, zr2
        q_nr = ref.q_nr[i]
        quat_from_matrix_k(R, q_nr)
        if not ini:
            quat_make_continuous_k(q_nr, gs.q_prev[i], q_nr)
        # w_nr^n = chi_dot e3 + gamma_dot y_h + mu_dot x_r;  w_nr^r = R_n^r w_nr^n
        wn0 = (chi_dot * 0.0 + gam_dot * y0) + mu_dot * x0
        wn1 = (chi_dot * 0.0 + gam_dot * y1) + mu_dot * x1
        wn2 = (chi_dot * 1.0 + gam_dot * y2) + mu_dot * x2
        w_nr_r = ref.w_nr_r[i]
        w_nr_r[0] = (x0 * wn0 + x1 * wn1) + x2 * wn2
        w_nr_r[1] = (yr0 * wn0 + yr1 * wn1) + yr2 * wn2
        w_nr_r[2] = (zr0 * wn0 + zr1 * wn1) + zr2 * wn2
        w_x_dot = gs.w_x_dot[i]
        filter_step_k(gs.w_x[i], w_x_dot, gs.w_init[i], w_nr_r, coef_w)
        gs.w_init[i] = False
        for k in range(3):
            ref.w_nr_r_dot[i, k] = _clip(w_x_dot[k], -gvp.w_dot_max, gvp.w_dot_max)
        gs.chi[i], gs.gamma[i], gs.turn[i], gs.mu_cmd[i] = chi_r, gam_r, turn, mu
        for k in range(4):
            gs.q_prev[i, k] = q_nr[k]
        gs.init[i] = False
        ref.chi[i], ref.gamma[i], ref.mu[i] = chi_r, gam_r, mu_f


@kernel
def _governor_loop(gvp, gs, dt, Va, x_w_n, q_nd, w_nd_d, w_nd_d_dot, ref):
    governor_step_k(
        gvp, gs, 0, q_nd.shape[0], dt, Va, x_w_n, q_nd, w_nd_d, w_nd_d_dot, ref
    )


def _state_array(name: str, doc: str) -> property:
    """A :class:`ReferenceGovernor` attribute reading / writing ``kstate.<name>``."""

    def get(self: ReferenceGovernor) -> NDArray:
        return getattr(self.kstate, name).copy()

    def put(self: ReferenceGovernor, value: ArrayLike) -> None:
        cur = getattr(self.kstate, name)
        self.kstate = self.kstate._replace(**{name: _arr(value, cur.shape, cur.dtype)})

    return property(get, put, doc=doc)


def _state_filter(prefix: str, doc: str) -> property:
    """A :class:`FilterState` attribute over ``kstate.<prefix>_x / _x_dot / _init``."""

    def get(self: ReferenceGovernor) -> FilterState:
        ks = self.kstate
        return FilterState(
            *(getattr(ks, f"{prefix}_{k}").copy() for k in ("x", "x_dot", "init"))
        )

    def put(self: ReferenceGovernor, value: FilterState) -> None:
        x = getattr(self.kstate, f"{prefix}_x")
        self.kstate = self.kstate._replace(
            **{
                f"{prefix}_x": _arr(value.x, x.shape),
                f"{prefix}_x_dot": _arr(value.x_dot, x.shape),
                f"{prefix}_init": _arr(value.init, x.shape[:1], np.bool_),
            }
        )

    return property(get, put, doc=doc)


class ReferenceGovernor:
    """Batched reference governor (PHYSICS §5.6) for n aircraft.

    The state lives in :attr:`kstate` (:class:`GovernorKernelState`); the attributes
    ``chi``, ``gamma``, ``turn``, ``mu_cmd``, ``q_prev``, ``init`` and the filters
    ``mu_filt``, ``w_filt`` (:class:`FilterState`) read copies of it and write into
    it. :attr:`params` and :attr:`kstate` are what :func:`governor_step_k` takes.

    Args:
        config: guidance config (its ``governor`` gains, ``paper_literal``, filters).
        n: number of aircraft.
    """

    def __init__(self, config: GuidanceConfig, n: int) -> None:
        if not isinstance(config, GuidanceConfig):
            raise ValueError("config must be a GuidanceConfig")
        self.config, self.n = config, int(n)
        self.params = config.governor_params
        self.kstate = GovernorKernelState.fresh(self.n)

    chi = _state_array("chi", "(n,) reference course [rad]")
    gamma = _state_array("gamma", "(n,) reference flight-path angle [rad]")
    turn = _state_array("turn", "(n,) last turn side, +1 right, -1 left, 0 none")
    mu_cmd = _state_array("mu_cmd", "(n,) last unfiltered bank command [rad]")
    q_prev = _state_array("q_prev", "(n, 4) previous q_nr")
    init = _state_array("init", "(n,) bool, initialise on the next call")
    mu_filt = _state_filter("mu", "bank filter, x (n, 1)")
    w_filt = _state_filter("w", "filter on w_nr_r, x (n, 3)")

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Re-initialise aircraft (all, or where ``mask`` (n,)) on the next call."""
        m = np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)
        ks = self.kstate
        ks.init[m] = True
        ks.turn[m] = 0.0
        ks.mu_cmd[m] = 0.0
        ks.mu_x[m] = 0.0
        ks.mu_x_dot[m] = 0.0
        ks.mu_init[m] = False
        ks.w_init[m] = True

    def __call__(self, out: GuidanceOutput, inp: GuidanceInput) -> Reference:
        """One governor step.

        Args:
            out: guidance output (``q_nd``, ``w_nd_d``, ``w_nd_d_dot``).
            inp: the same step's guidance input (``Va``, ``x_w_n``, ``dt``).

        Returns:
            :class:`Reference`.
        """
        n = self.n
        ref = Reference.empty(n)
        _governor_loop(
            self.params,
            self.kstate,
            float(inp.dt),
            _arr(inp.Va, (n,)),
            _arr(inp.x_w_n, (n, 3)),
            _arr(out.q_nd, (n, 4)),
            _arr(out.w_nd_d, (n, 3)),
            _arr(out.w_nd_d_dot, (n, 3)),
            ref,
        )
        return ref
