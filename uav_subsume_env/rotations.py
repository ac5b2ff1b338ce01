"""Batched rotation and quaternion math, in the paper's conventions.

Conventions (stated once, used everywhere in the project):

* Quaternions are **scalar-first** unit quaternions ``q = [eta, eps]`` (float64), with
  the **Hamilton product** ``[e1, p1] (x) [e2, p2] = [e1 e2 - p1.p2,
  e1 p2 + e2 p1 + p1 x p2]``.
* ``q_ab`` (paper: q_{a,b}) rotates from frame b to frame a. Its matrix is
  ``quat_to_matrix(q_ab) == R_b_a`` (paper: R_b^a, maps b-coordinates to a-coordinates),
  built as ``R = I + 2 eta S(eps) + 2 S(eps)^2``. Composition keeps inner letters
  touching: ``quat_multiply(q_ab, q_bc) == q_ac``.
* ``S(a)`` is the skew matrix with ``S(a) b = a x b``.
* ``w_ab_c`` is the angular velocity of frame b relative to a, expressed in c.

Every function broadcasts over leading axes: a single quaternion is ``(4,)``, a batch
is ``(..., 4)``; vectors are ``(..., 3)`` and matrices ``(..., 3, 3)``. scipy's
``Rotation`` is scalar-last; it is used as a test oracle only.

>>> import numpy as np
>>> q = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
>>> np.round(quat_rotate(q, np.array([1.0, 0.0, 0.0])), 12)
array([0., 1., 0.])
>>> bool(np.allclose(quat_multiply(q, quat_conjugate(q)), [1, 0, 0, 0]))
True
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import kernel

__all__ = [
    "IDENTITY",
    "mat_vec",
    "skew",
    "skew_pinv",
    "quat_multiply",
    "quat_conjugate",
    "quat_normalize",
    "quat_rotate",
    "quat_rotate_inverse",
    "quat_to_matrix",
    "quat_from_matrix",
    "quat_from_axis_angle",
    "quat_from_rotvec",
    "quat_to_rotvec",
    "quat_from_two_vectors",
    "quat_error",
    "update_error_sign",
    "quat_make_continuous",
    "quat_to_euler",
    "quat_from_euler",
]

FloatArray = NDArray[np.float64]

IDENTITY: FloatArray = np.array([1.0, 0.0, 0.0, 0.0])
IDENTITY.setflags(write=False)

# --------------------------------------------------------------------------- kernels
# Per-quaternion / per-vector kernels: 1-D float64 arrays in, results written into
# ``out`` (which may alias an input: every kernel reads all inputs into locals first).
# They allocate nothing, so the compiled driver calls them per aircraft.


@kernel
def dot3(a, b):
    """a . b of two (3,) vectors."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def norm3(a):
    """|a| of a (3,) vector."""
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@kernel
def dist3(a, b):
    """|a - b| of two (3,) vectors."""
    d0, d1, d2 = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@kernel
def cross_k(a, b, out):
    """out = a x b, (3,)."""
    a0, a1, a2 = a[0], a[1], a[2]
    b0, b1, b2 = b[0], b[1], b[2]
    out[0] = a1 * b2 - a2 * b1
    out[1] = a2 * b0 - a0 * b2
    out[2] = a0 * b1 - a1 * b0


@kernel
def mat_vec_k(R, v, out):
    """out = R @ v, R (3, 3)."""
    v0, v1, v2 = v[0], v[1], v[2]
    out[0] = R[0, 0] * v0 + R[0, 1] * v1 + R[0, 2] * v2
    out[1] = R[1, 0] * v0 + R[1, 1] * v1 + R[1, 2] * v2
    out[2] = R[2, 0] * v0 + R[2, 1] * v1 + R[2, 2] * v2


@kernel
def mat_t_vec_k(R, v, out):
    """out = R.T @ v, R (3, 3)."""
    v0, v1, v2 = v[0], v[1], v[2]
    out[0] = R[0, 0] * v0 + R[1, 0] * v1 + R[2, 0] * v2
    out[1] = R[0, 1] * v0 + R[1, 1] * v1 + R[2, 1] * v2
    out[2] = R[0, 2] * v0 + R[1, 2] * v1 + R[2, 2] * v2


@kernel
def skew_pinv_apply_k(v, x, min_norm, out):
    """out = S(v)^+ x = -(v x x) / max(|v|^2, min_norm^2) (PHYSICS.md §1.2)."""
    n2 = max(v[0] * v[0] + v[1] * v[1] + v[2] * v[2], min_norm * min_norm)
    v0, v1, v2 = v[0], v[1], v[2]
    x0, x1, x2 = x[0], x[1], x[2]
    out[0] = -(v1 * x2 - v2 * x1) / n2
    out[1] = -(v2 * x0 - v0 * x2) / n2
    out[2] = -(v0 * x1 - v1 * x0) / n2


@kernel
def quat_multiply_k(q1, q2, out):
    """out = q1 (x) q2 (Hamilton; apply q2 first, then q1)."""
    w1, x1, y1, z1 = q1[0], q1[1], q1[2], q1[3]
    w2, x2, y2, z2 = q2[0], q2[1], q2[2], q2[3]
    out[0] = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    out[1] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    out[2] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    out[3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2


@kernel
def quat_conjugate_k(q, out):
    """out = [eta, -eps]."""
    out[0] = q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = -q[3]


@kernel
def quat_normalize_k(q, out):
    """out = q / |q|; a zero or non-finite quaternion gives the identity."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not (n >= 1e-300 and n < math.inf):
        out[0], out[1], out[2], out[3] = 1.0, 0.0, 0.0, 0.0
        return
    out[0] = q[0] / n
    out[1] = q[1] / n
    out[2] = q[2] / n
    out[3] = q[3] / n


@kernel
def quat_rotate_k(q, v, out):
    """out = R(q) v: with q = q_ab and v = v_b, out = v_a."""
    eta, e0, e1, e2 = q[0], q[1], q[2], q[3]
    v0, v1, v2 = v[0], v[1], v[2]
    t0 = 2.0 * (e1 * v2 - e2 * v1)
    t1 = 2.0 * (e2 * v0 - e0 * v2)
    t2 = 2.0 * (e0 * v1 - e1 * v0)
    out[0] = v0 + eta * t0 + (e1 * t2 - e2 * t1)
    out[1] = v1 + eta * t1 + (e2 * t0 - e0 * t2)
    out[2] = v2 + eta * t2 + (e0 * t1 - e1 * t0)


@kernel
def quat_rotate_inverse_k(q, v, out):
    """out = R(q)^T v: with q = q_ab and v = v_a, out = v_b."""
    eta, e0, e1, e2 = q[0], q[1], q[2], q[3]
    v0, v1, v2 = v[0], v[1], v[2]
    t0 = 2.0 * (e1 * v2 - e2 * v1)
    t1 = 2.0 * (e2 * v0 - e0 * v2)
    t2 = 2.0 * (e0 * v1 - e1 * v0)
    out[0] = v0 - eta * t0 + (e1 * t2 - e2 * t1)
    out[1] = v1 - eta * t1 + (e2 * t0 - e0 * t2)
    out[2] = v2 - eta * t2 + (e0 * t1 - e1 * t0)


@kernel
def quat_to_matrix_k(q, R):
    """R (3, 3) = I + 2 eta S(eps) + 2 S(eps)^2; q_ab gives R_b_a."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    R[0, 0] = 1.0 - 2.0 * (yy + zz)
    R[0, 1] = 2.0 * (xy - wz)
    R[0, 2] = 2.0 * (xz + wy)
    R[1, 0] = 2.0 * (xy + wz)
    R[1, 1] = 1.0 - 2.0 * (xx + zz)
    R[1, 2] = 2.0 * (yz - wx)
    R[2, 0] = 2.0 * (xz - wy)
    R[2, 1] = 2.0 * (yz + wx)
    R[2, 2] = 1.0 - 2.0 * (xx + yy)


@kernel
def quat_from_matrix_k(R, out):
    """Shepperd's method: the candidate with the largest pivot, eta >= 0."""
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    tr = m00 + m11 + m22
    k = 0
    best = tr
    if m00 > best:
        k, best = 1, m00
    if m11 > best:
        k, best = 2, m11
    if m22 > best:
        k = 3
    if k == 0:
        a = 1.0 + tr
        b = R[2, 1] - R[1, 2]
        c = R[0, 2] - R[2, 0]
        d = R[1, 0] - R[0, 1]
    elif k == 1:
        a = R[2, 1] - R[1, 2]
        b = 1.0 + m00 - m11 - m22
        c = R[0, 1] + R[1, 0]
        d = R[0, 2] + R[2, 0]
    elif k == 2:
        a = R[0, 2] - R[2, 0]
        b = R[0, 1] + R[1, 0]
        c = 1.0 - m00 + m11 - m22
        d = R[1, 2] + R[2, 1]
    else:
        a = R[1, 0] - R[0, 1]
        b = R[0, 2] + R[2, 0]
        c = R[1, 2] + R[2, 1]
        d = 1.0 - m00 - m11 + m22
    n = math.sqrt(a * a + b * b + c * c + d * d)
    s = -1.0 if a / n < 0.0 else 1.0
    out[0] = s * (a / n)
    out[1] = s * (b / n)
    out[2] = s * (c / n)
    out[3] = s * (d / n)


@kernel
def quat_from_axis_angle_k(axis, angle, out):
    """[cos(angle/2), k sin(angle/2)], k = axis / |axis| (a zero axis: identity)."""
    n = norm3(axis)
    half = 0.5 * angle
    if n < 1e-300:
        out[0], out[1], out[2], out[3] = 1.0, 0.0, 0.0, 0.0
        return
    s = math.sin(half)
    a0, a1, a2 = axis[0], axis[1], axis[2]
    out[0] = math.cos(half)
    out[1] = s * a0 / n
    out[2] = s * a1 / n
    out[3] = s * a2 / n


@kernel
def quat_from_rotvec_k(rv, out):
    """Quaternion of a rotation vector (axis times angle [rad]); zero: identity."""
    r0, r1, r2 = rv[0], rv[1], rv[2]
    angle = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    half = 0.5 * angle
    if angle < 1e-6:  # sin(half)/angle by its Taylor series
        scale = 0.5 - angle**2 / 48.0
    else:
        scale = math.sin(half) / angle
    out[0] = math.cos(half)
    out[1] = scale * r0
    out[2] = scale * r1
    out[3] = scale * r2


@kernel
def quat_to_rotvec_k(q, out):
    """Rotation vector (3,) of the shortest rotation of q (angle in [0, pi])."""
    sg = -1.0 if q[0] < 0.0 else 1.0
    w, x, y, z = sg * q[0], sg * q[1], sg * q[2], sg * q[3]
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-8:
        scale = 2.0 / max(w, 1e-300)
    else:
        scale = 2.0 * math.atan2(s, w) / s
    out[0] = scale * x
    out[1] = scale * y
    out[2] = scale * z


@kernel
def quat_from_two_vectors_k(a, b, fallback, has_fallback, min_norm, out):
    """Minimal rotation turning a's direction onto b's (see quat_from_two_vectors)."""
    na = norm3(a)
    nb = norm3(b)
    if na < min_norm or nb < min_norm:
        out[0], out[1], out[2], out[3] = 1.0, 0.0, 0.0, 0.0
        return
    a0, a1, a2 = a[0] / na, a[1] / na, a[2] / na
    b0, b1, b2 = b[0] / nb, b[1] / nb, b[2] / nb
    d = a0 * b0 + a1 * b1 + a2 * b2
    q0 = 1.0 + d
    q1 = a1 * b2 - a2 * b1
    q2 = a2 * b0 - a0 * b2
    q3 = a0 * b1 - a1 * b0
    qn = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    if qn < 1e-7:  # within ~1e-7 rad of antiparallel: 180 deg about an axis _|_ a
        ok = False
        if has_fallback:
            f0, f1, f2 = fallback[0], fallback[1], fallback[2]
            fd = f0 * a0 + f1 * a1 + f2 * a2
            x0, x1, x2 = f0 - fd * a0, f1 - fd * a1, f2 - fd * a2
            ok = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2) > 1e-6
        if not ok:  # the least aligned unit axis, projected
            aa0, aa1, aa2 = abs(a0), abs(a1), abs(a2)
            j = 0
            if aa1 < aa0:
                j = 1
            if aa2 < (aa1 if j == 1 else aa0):
                j = 2
            l0 = 1.0 if j == 0 else 0.0
            l1 = 1.0 if j == 1 else 0.0
            l2 = 1.0 if j == 2 else 0.0
            ld = l0 * a0 + l1 * a1 + l2 * a2
            x0, x1, x2 = l0 - ld * a0, l1 - ld * a1, l2 - ld * a2
        xn = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        out[0] = 0.0
        out[1] = x0 / xn
        out[2] = x1 / xn
        out[3] = x2 / xn
        return
    out[0] = q0 / qn
    out[1] = q1 / qn
    out[2] = q2 / qn
    out[3] = q3 / qn


@kernel
def quat_error_k(q_nd, q_nw, sigma, out):
    """e_q+- = [1 - sigma eta_dw, eps_dw] with q_dw = q_nd* (x) q_nw (§2)."""
    w1, x1, y1, z1 = q_nd[0], -q_nd[1], -q_nd[2], -q_nd[3]
    w2, x2, y2, z2 = q_nw[0], q_nw[1], q_nw[2], q_nw[3]
    eta = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    out[1] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    out[2] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    out[3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    out[0] = 1.0 - sigma * eta


@kernel
def update_error_sign_k(eta, sigma, delta_h):
    """Hysteretic sign (PHYSICS.md §5.1): flip only where sigma eta < -delta_h."""
    return -sigma if sigma * eta < -delta_h else sigma


@kernel
def quat_make_continuous_k(q, q_prev, out):
    """out = -q where q . q_prev < 0, else q."""
    d = q[0] * q_prev[0] + q[1] * q_prev[1] + q[2] * q_prev[2] + q[3] * q_prev[3]
    s = -1.0 if d < 0.0 else 1.0
    out[0], out[1], out[2], out[3] = s * q[0], s * q[1], s * q[2], s * q[3]


@kernel
def quat_to_euler_k(q, out):
    """ZYX Euler [phi, theta, psi] [rad] of q_nb."""
    e0, e1, e2, e3 = q[0], q[1], q[2], q[3]
    out[0] = math.atan2(2.0 * (e0 * e1 + e2 * e3), e0**2 + e3**2 - e1**2 - e2**2)
    out[1] = math.asin(min(max(2.0 * (e0 * e2 - e1 * e3), -1.0), 1.0))
    out[2] = math.atan2(2.0 * (e0 * e3 + e1 * e2), e0**2 + e1**2 - e2**2 - e3**2)


@kernel
def quat_from_euler_k(euler, out):
    """ZYX [phi, theta, psi] [rad] -> q_nb."""
    cphi, sphi = math.cos(euler[0] / 2), math.sin(euler[0] / 2)
    cth, sth = math.cos(euler[1] / 2), math.sin(euler[1] / 2)
    cpsi, spsi = math.cos(euler[2] / 2), math.sin(euler[2] / 2)
    out[0] = cpsi * cth * cphi + spsi * sth * sphi
    out[1] = cpsi * cth * sphi - spsi * sth * cphi
    out[2] = cpsi * sth * cphi + spsi * cth * sphi
    out[3] = spsi * cth * cphi - cpsi * sth * sphi


# --------------------------------------------------------------------------- loops
# The batched public API: validate and broadcast in Python, then one compiled loop
# over the kernels above on flat (N, 3|4) rows.


@kernel
def _loop_qq(kind, a, b, out):
    for i in range(a.shape[0]):
        if kind == 0:
            quat_multiply_k(a[i], b[i], out[i])
        else:
            quat_make_continuous_k(a[i], b[i], out[i])


@kernel
def _loop_qv(kind, q, v, out):
    for i in range(q.shape[0]):
        if kind == 0:
            quat_rotate_k(q[i], v[i], out[i])
        else:
            quat_rotate_inverse_k(q[i], v[i], out[i])


@kernel
def _loop_unary(kind, a, out):
    for i in range(a.shape[0]):
        if kind == 0:
            quat_conjugate_k(a[i], out[i])
        elif kind == 1:
            quat_normalize_k(a[i], out[i])
        elif kind == 2:
            quat_from_rotvec_k(a[i], out[i])
        elif kind == 3:
            quat_to_rotvec_k(a[i], out[i])
        elif kind == 4:
            quat_to_euler_k(a[i], out[i])
        else:
            quat_from_euler_k(a[i], out[i])


@kernel
def _loop_to_matrix(q, R):
    for i in range(q.shape[0]):
        quat_to_matrix_k(q[i], R[i])


@kernel
def _loop_from_matrix(R, q):
    for i in range(R.shape[0]):
        quat_from_matrix_k(R[i], q[i])


@kernel
def _loop_mat_vec(R, v, out):
    for i in range(R.shape[0]):
        mat_vec_k(R[i], v[i], out[i])


@kernel
def _loop_skew_pinv(v, min_norm, S):
    for i in range(v.shape[0]):
        n2 = max(v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2, min_norm * min_norm)
        S[i, 0, 0] = S[i, 1, 1] = S[i, 2, 2] = 0.0
        S[i, 0, 1] = v[i, 2] / n2
        S[i, 0, 2] = -v[i, 1] / n2
        S[i, 1, 0] = -v[i, 2] / n2
        S[i, 1, 2] = v[i, 0] / n2
        S[i, 2, 0] = v[i, 1] / n2
        S[i, 2, 1] = -v[i, 0] / n2


@kernel
def _loop_axis_angle(axis, angle, out):
    for i in range(axis.shape[0]):
        quat_from_axis_angle_k(axis[i], angle[i], out[i])


@kernel
def _loop_two_vectors(a, b, fb, has_fb, min_norm, out):
    for i in range(a.shape[0]):
        quat_from_two_vectors_k(a[i], b[i], fb[i], has_fb, min_norm, out[i])


@kernel
def _loop_error(q_nd, q_nw, sigma, out):
    for i in range(q_nd.shape[0]):
        quat_error_k(q_nd[i], q_nw[i], sigma[i], out[i])


def _as_float(x: ArrayLike, last: int, name: str) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != last:
        raise ValueError(f"{name} must have shape (..., {last}), got {a.shape}")
    return a


def _rows(*arrays: FloatArray, tails: tuple[tuple[int, ...], ...]):
    """Broadcast the leading axes; flat contiguous (N, *tail) copies + the shape."""
    lead = np.broadcast_shapes(
        *(a.shape[: a.ndim - len(t)] for a, t in zip(arrays, tails))
    )
    flat = tuple(
        np.ascontiguousarray(np.broadcast_to(a, lead + t)).reshape((-1,) + t)
        for a, t in zip(arrays, tails)
    )
    return lead, flat


def _binary_q(kind: int, q1: ArrayLike, q2: ArrayLike, n1: str, n2: str) -> FloatArray:
    a, b = _as_float(q1, 4, n1), _as_float(q2, 4, n2)
    lead, (a, b) = _rows(a, b, tails=((4,), (4,)))
    out = np.empty_like(a)
    _loop_qq(kind, a, b, out)
    return out.reshape(lead + (4,))


def _unary(kind: int, a: FloatArray, tail_in: int, tail_out: int) -> FloatArray:
    lead = a.shape[:-1]
    a = np.ascontiguousarray(a).reshape(-1, tail_in)
    out = np.empty((a.shape[0], tail_out))
    _loop_unary(kind, a, out)
    return out.reshape(lead + (tail_out,))


def mat_vec(R: ArrayLike, v: ArrayLike) -> FloatArray:
    """Batched matrix-vector product ``R @ v``: (..., 3, 3) x (..., 3) -> (..., 3)."""
    R = np.asarray(R, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if R.shape[-2:] != (3, 3) or v.shape[-1:] != (3,):
        return np.einsum("...ij,...j->...i", R, v)  # other sizes: plain algebra
    lead, (R, v) = _rows(R, v, tails=((3, 3), (3,)))
    out = np.empty_like(v)
    _loop_mat_vec(R, v, out)
    return out.reshape(lead + (3,))


def skew(v: ArrayLike) -> FloatArray:
    """Skew matrix S(v) with S(v) b = v x b.

    Args:
        v: (..., 3) vector.

    Returns:
        (..., 3, 3) skew-symmetric matrix.

    >>> skew([1.0, 2.0, 3.0]) @ np.array([4.0, 5.0, 6.0])
    array([-3.,  6., -3.])
    """
    v = _as_float(v, 3, "v")
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


def skew_pinv(v: ArrayLike, min_norm: float = 1e-9) -> FloatArray:
    """Moore-Penrose pseudo-inverse of S(v): ``-S(v) / |v|^2`` (PHYSICS.md §1.2).

    This is the true pseudo-inverse; the paper's printed (A.3) and (B.2) carry the
    opposite sign. ``S(v)^+ x`` is the solution w of ``S(v) w = x`` (x orthogonal to v)
    with no component along v (kernel: :func:`skew_pinv_apply_k`). ``|v|`` is clamped
    at ``min_norm`` so a tiny v gives a large but finite matrix.

    Args:
        v: (..., 3) vector.
        min_norm: lower clamp on ``|v|`` (same unit as v).

    Returns:
        (..., 3, 3).
    """
    v = _as_float(v, 3, "v")
    lead = v.shape[:-1]
    S = np.empty((int(np.prod(lead, dtype=np.int64)), 3, 3))
    _loop_skew_pinv(np.ascontiguousarray(v).reshape(-1, 3), float(min_norm), S)
    return S.reshape(lead + (3, 3))


def quat_multiply(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Hamilton product ``q1 (x) q2`` (apply q2 first, then q1).

    Args:
        q1, q2: (..., 4) quaternions, broadcast against each other.

    Returns:
        (..., 4).
    """
    return _binary_q(0, q1, q2, "q1", "q2")


def quat_conjugate(q: ArrayLike) -> FloatArray:
    """Conjugate ``[eta, -eps]``, the inverse of a unit quaternion: q_ab -> q_ba."""
    return _unary(0, _as_float(q, 4, "q"), 4, 4)


def quat_normalize(q: ArrayLike) -> FloatArray:
    """Scale to unit norm. A zero quaternion raises ``ValueError``."""
    q = _as_float(q, 4, "q")
    n = np.sqrt(np.sum(q * q, axis=-1))
    if np.any(n < 1e-300) or not np.all(np.isfinite(n)):
        raise ValueError("cannot normalise a zero or non-finite quaternion")
    return _unary(1, q, 4, 4)


def _rotate(kind: int, q: ArrayLike, v: ArrayLike) -> FloatArray:
    q = _as_float(q, 4, "q")
    v = _as_float(v, 3, "v")
    lead, (q, v) = _rows(q, v, tails=((4,), (3,)))
    out = np.empty_like(v)
    _loop_qv(kind, q, v, out)
    return out.reshape(lead + (3,))


def quat_rotate(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """Rotate vectors: ``R(q) v``. With ``q = q_ab`` and ``v = v_b`` this gives ``v_a``.

    Args:
        q: (..., 4) unit quaternion.
        v: (..., 3) vector, broadcast against q.

    Returns:
        (..., 3).
    """
    return _rotate(0, q, v)


def quat_rotate_inverse(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """Rotate by the inverse: ``R(q)^T v``. With ``q = q_ab``, ``v_a`` gives ``v_b``."""
    return _rotate(1, q, v)


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrix ``R = I + 2 eta S(eps) + 2 S(eps)^2``; ``q_ab`` gives ``R_b_a``.

    Args:
        q: (..., 4) unit quaternion.

    Returns:
        (..., 3, 3).
    """
    q = _as_float(q, 4, "q")
    lead = q.shape[:-1]
    R = np.empty((int(np.prod(lead, dtype=np.int64)), 3, 3))
    _loop_to_matrix(np.ascontiguousarray(q).reshape(-1, 4), R)
    return R.reshape(lead + (3, 3))


def quat_from_matrix(R: ArrayLike) -> FloatArray:
    """Quaternion of a rotation matrix (Shepperd's method), with ``eta >= 0``.

    Args:
        R: (..., 3, 3) rotation matrix ``R_b_a``.

    Returns:
        (..., 4) unit quaternion ``q_ab``.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (..., 3, 3), got {R.shape}")
    lead = R.shape[:-2]
    q = np.empty((int(np.prod(lead, dtype=np.int64)), 4))
    _loop_from_matrix(np.ascontiguousarray(R).reshape(-1, 3, 3), q)
    return q.reshape(lead + (4,))


def quat_from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> FloatArray:
    """Quaternion ``[cos(angle/2), k sin(angle/2)]``: rotation by ``angle`` about k.

    Args:
        axis: (..., 3) rotation axis; normalised here (a zero axis raises).
        angle: (...) angle [rad].

    Returns:
        (..., 4).
    """
    axis = _as_float(axis, 3, "axis")
    angle = np.asarray(angle, dtype=np.float64)
    if np.any(np.sqrt(np.sum(axis * axis, axis=-1)) < 1e-300):
        raise ValueError("rotation axis must be non-zero")
    lead, (axis, angle) = _rows(axis, angle[..., None], tails=((3,), (1,)))
    out = np.empty((axis.shape[0], 4))
    _loop_axis_angle(axis, angle[:, 0].copy(), out)
    return out.reshape(lead + (4,))


def quat_from_rotvec(rotvec: ArrayLike) -> FloatArray:
    """Quaternion of a rotation vector (axis times angle [rad]); zero gives identity.

    Args:
        rotvec: (..., 3).

    Returns:
        (..., 4).
    """
    return _unary(2, _as_float(rotvec, 3, "rotvec"), 3, 4)


def quat_to_rotvec(q: ArrayLike) -> FloatArray:
    """Rotation vector of the shortest rotation of q (angle in [0, pi]).

    Args:
        q: (..., 4) unit quaternion.

    Returns:
        (..., 3) axis times angle [rad].
    """
    return _unary(3, _as_float(q, 4, "q"), 4, 3)


def quat_from_two_vectors(
    a: ArrayLike,
    b: ArrayLike,
    fallback_axis: ArrayLike | None = None,
    min_norm: float = 1e-12,
) -> FloatArray:
    """Minimal rotation that turns the direction of ``a`` onto the direction of ``b``.

    The paper's construction ``theta = acos(a.b / |a||b|)``, ``k = a x b / |a x b|``
    (eqs. 5-6, 10, 14, 17), computed without acos as ``normalise([1 + a.b, a x b])``
    on unit vectors, which is smooth near theta = 0 (PHYSICS.md §6.9).

    * parallel (``a.b -> +1``): the identity, smoothly;
    * anti-parallel: 180 degrees about ``fallback_axis`` projected orthogonal to ``a``;
      if that is (nearly) parallel to ``a``, or not given, the unit axis most orthogonal
      to ``a``;
    * ``|a|`` or ``|b|`` below ``min_norm``: the identity.

    Args:
        a, b: (..., 3) vectors (any length), broadcast against each other.
        fallback_axis: optional (..., 3) axis for the anti-parallel case.
        min_norm: norms below this count as zero.

    Returns:
        (..., 4) unit quaternion q with ``quat_rotate(q, a/|a|) == b/|b|``.
    """
    a = _as_float(a, 3, "a")
    b = _as_float(b, 3, "b")
    has_fb = fallback_axis is not None
    fb = _as_float(fallback_axis, 3, "fallback_axis") if has_fb else np.zeros(3)
    lead, (a, b, fb) = _rows(a, b, fb, tails=((3,), (3,), (3,)))
    out = np.empty((a.shape[0], 4))
    _loop_two_vectors(a, b, fb, has_fb, float(min_norm), out)
    return out.reshape(lead + (4,))


def quat_error(q_nd: ArrayLike, q_nw: ArrayLike, sigma: ArrayLike = 1.0) -> FloatArray:
    """The paper's error function ``e_q+- = [1 -+ eta_dw, eps_dw]`` (§2).

    ``q_dw = q_nd* (x) q_nw`` is the attitude error of the wind frame w relative to the
    desired frame d. ``sigma = +1`` gives e_q+ (zero at q_dw = +1), ``sigma = -1`` gives
    e_q- (zero at q_dw = -1); both describe the same attitude.

    Args:
        q_nd: (..., 4) desired attitude.
        q_nw: (..., 4) wind-frame attitude.
        sigma: (...) sign, +1 or -1.

    Returns:
        (..., 4) error ``[1 - sigma eta_dw, eps_dw]``.
    """
    q_nd = _as_float(q_nd, 4, "q_nd")
    q_nw = _as_float(q_nw, 4, "q_nw")
    sigma = np.asarray(sigma, dtype=np.float64)
    lead, (q_nd, q_nw, sigma) = _rows(
        q_nd, q_nw, sigma[..., None], tails=((4,), (4,), (1,))
    )
    out = np.empty_like(q_nd)
    _loop_error(q_nd, q_nw, sigma[:, 0].copy(), out)
    return out.reshape(lead + (4,))


def update_error_sign(
    eta: ArrayLike, sigma: ArrayLike, delta_h: float = 0.1
) -> FloatArray:
    """Hysteretic shortest-rotation sign for e_q+- (PHYSICS.md §5.1).

    Flip ``sigma`` only where ``sigma * eta < -delta_h``, so the controller takes the
    shortest rotation without chattering at ``eta = 0`` (kernel:
    :func:`update_error_sign_k`).

    Args:
        eta: (...) scalar part of q_dw.
        sigma: (...) current sign, +1 or -1.
        delta_h: hysteresis half-width.

    Returns:
        (...) new sign.
    """
    eta = np.asarray(eta, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)
    return np.where(sigma * eta < -delta_h, -sigma, sigma)


def quat_make_continuous(q: ArrayLike, q_prev: ArrayLike) -> FloatArray:
    """Negate ``q`` where ``q . q_prev < 0``, keeping a reference sign-continuous."""
    return _binary_q(1, q, q_prev, "q", "q_prev")


def quat_to_euler(q: ArrayLike) -> FloatArray:
    """ZYX Euler angles (roll phi, pitch theta, yaw psi) [rad] of ``q_nb`` (logging).

    ``R_b_n = R_z(psi) R_y(theta) R_x(phi)``.

    Args:
        q: (..., 4).

    Returns:
        (..., 3) ``[phi, theta, psi]``.
    """
    return _unary(4, _as_float(q, 4, "q"), 4, 3)


def quat_from_euler(euler: ArrayLike) -> FloatArray:
    """Inverse of :func:`quat_to_euler`: ZYX ``[phi, theta, psi]`` [rad] -> ``q_nb``.

    Args:
        euler: (..., 3).

    Returns:
        (..., 4).
    """
    return _unary(5, _as_float(euler, 3, "euler"), 3, 4)
