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

import numpy as np
from numpy.typing import ArrayLike, NDArray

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


def _as_float(x: ArrayLike, last: int, name: str) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != last:
        raise ValueError(f"{name} must have shape (..., {last}), got {a.shape}")
    return a


def mat_vec(R: ArrayLike, v: ArrayLike) -> FloatArray:
    """Batched matrix-vector product ``R @ v``: (..., 3, 3) x (..., 3) -> (..., 3)."""
    R = np.asarray(R, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    return np.einsum("...ij,...j->...i", R, v)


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
    with no component along v. ``|v|`` is clamped at ``min_norm`` so a tiny v gives a
    large but finite matrix.

    Args:
        v: (..., 3) vector.
        min_norm: lower clamp on ``|v|`` (same unit as v).

    Returns:
        (..., 3, 3).
    """
    v = _as_float(v, 3, "v")
    n2 = np.maximum(np.sum(v * v, axis=-1), min_norm * min_norm)
    return -skew(v) / n2[..., None, None]


def quat_multiply(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Hamilton product ``q1 (x) q2`` (apply q2 first, then q1).

    Args:
        q1, q2: (..., 4) quaternions, broadcast against each other.

    Returns:
        (..., 4).
    """
    q1 = _as_float(q1, 4, "q1")
    q2 = _as_float(q2, 4, "q2")
    w1, x1, y1, z1 = np.moveaxis(q1, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q2, -1, 0)
    return np.stack(
        (
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ),
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> FloatArray:
    """Conjugate ``[eta, -eps]``, the inverse of a unit quaternion: q_ab -> q_ba."""
    q = _as_float(q, 4, "q")
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: ArrayLike) -> FloatArray:
    """Scale to unit norm. A zero quaternion raises ``ValueError``."""
    q = _as_float(q, 4, "q")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-300) or not np.all(np.isfinite(n)):
        raise ValueError("cannot normalise a zero or non-finite quaternion")
    return q / n


def quat_rotate(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """Rotate vectors: ``R(q) v``. With ``q = q_ab`` and ``v = v_b`` this gives ``v_a``.

    Args:
        q: (..., 4) unit quaternion.
        v: (..., 3) vector, broadcast against q.

    Returns:
        (..., 3).
    """
    q = _as_float(q, 4, "q")
    v = _as_float(v, 3, "v")
    eta = q[..., :1]
    eps = q[..., 1:]
    t = 2.0 * np.cross(eps, v)
    return v + eta * t + np.cross(eps, t)


def quat_rotate_inverse(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """Rotate by the inverse: ``R(q)^T v``. With ``q = q_ab``, ``v_a`` gives ``v_b``."""
    q = _as_float(q, 4, "q")
    v = _as_float(v, 3, "v")
    eta = q[..., :1]
    eps = q[..., 1:]
    t = 2.0 * np.cross(eps, v)
    return v - eta * t + np.cross(eps, t)


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrix ``R = I + 2 eta S(eps) + 2 S(eps)^2``; ``q_ab`` gives ``R_b_a``.

    Args:
        q: (..., 4) unit quaternion.

    Returns:
        (..., 3, 3).
    """
    q = _as_float(q, 4, "q")
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1.0 - 2.0 * (yy + zz)
    R[..., 0, 1] = 2.0 * (xy - wz)
    R[..., 0, 2] = 2.0 * (xz + wy)
    R[..., 1, 0] = 2.0 * (xy + wz)
    R[..., 1, 1] = 1.0 - 2.0 * (xx + zz)
    R[..., 1, 2] = 2.0 * (yz - wx)
    R[..., 2, 0] = 2.0 * (xz - wy)
    R[..., 2, 1] = 2.0 * (yz + wx)
    R[..., 2, 2] = 1.0 - 2.0 * (xx + yy)
    return R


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
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidate formulas; pick the one with the largest pivot (Shepperd).
    cand = np.stack(
        (
            np.stack(
                (
                    1.0 + tr,
                    R[..., 2, 1] - R[..., 1, 2],
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 1, 0] - R[..., 0, 1],
                ),
                -1,
            ),
            np.stack(
                (
                    R[..., 2, 1] - R[..., 1, 2],
                    1.0 + m00 - m11 - m22,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                ),
                -1,
            ),
            np.stack(
                (
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 0, 1] + R[..., 1, 0],
                    1.0 - m00 + m11 - m22,
                    R[..., 1, 2] + R[..., 2, 1],
                ),
                -1,
            ),
            np.stack(
                (
                    R[..., 1, 0] - R[..., 0, 1],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1.0 - m00 - m11 + m22,
                ),
                -1,
            ),
        ),
        -2,
    )  # (..., 4 candidates, 4)
    pivots = np.stack((tr, m00, m11, m22), -1)
    k = np.argmax(pivots, axis=-1)
    q = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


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
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(n < 1e-300):
        raise ValueError("rotation axis must be non-zero")
    half = 0.5 * angle[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * axis / n), axis=-1)


def quat_from_rotvec(rotvec: ArrayLike) -> FloatArray:
    """Quaternion of a rotation vector (axis times angle [rad]); zero gives identity.

    Args:
        rotvec: (..., 3).

    Returns:
        (..., 4).
    """
    rv = _as_float(rotvec, 3, "rotvec")
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle with its Taylor series near zero.
    small = angle < 1e-6
    safe = np.where(small, 1.0, angle)
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate((np.cos(half), scale * rv), axis=-1)


def quat_to_rotvec(q: ArrayLike) -> FloatArray:
    """Rotation vector of the shortest rotation of q (angle in [0, pi]).

    Args:
        q: (..., 4) unit quaternion.

    Returns:
        (..., 3) axis times angle [rad].
    """
    q = _as_float(q, 4, "q")
    q = np.where(q[..., :1] < 0.0, -q, q)
    eps = q[..., 1:]
    s = np.linalg.norm(eps, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    small = s < 1e-8
    safe = np.where(small, 1.0, s)
    scale = np.where(small, 2.0 / np.maximum(q[..., :1], 1e-300), angle / safe)
    return scale * eps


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
    a, b = np.broadcast_arrays(a, b)
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    tiny = (na < min_norm) | (nb < min_norm)
    ua = a / np.where(tiny, 1.0, na)
    ub = b / np.where(tiny, 1.0, nb)
    d = np.sum(ua * ub, axis=-1, keepdims=True)
    q = np.concatenate((1.0 + d, np.cross(ua, ub)), axis=-1)
    qn = np.linalg.norm(q, axis=-1, keepdims=True)
    anti = qn < 1e-7  # 1 + d ~ 0 and |a x b| ~ 0: within ~1e-7 rad of antiparallel
    if np.any(anti):
        # Axis orthogonal to a: the fallback axis projected, else the least aligned
        # unit axis projected.
        eye = np.eye(3)
        least = eye[np.argmin(np.abs(ua), axis=-1)]
        if fallback_axis is not None:
            fb = np.broadcast_to(_as_float(fallback_axis, 3, "fallback_axis"), a.shape)
            fb_perp = fb - np.sum(fb * ua, axis=-1, keepdims=True) * ua
            ok = np.linalg.norm(fb_perp, axis=-1, keepdims=True) > 1e-6
            axis = np.where(
                ok, fb_perp, least - np.sum(least * ua, -1, keepdims=True) * ua
            )
        else:
            axis = least - np.sum(least * ua, axis=-1, keepdims=True) * ua
        axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
        q = np.where(anti, np.concatenate((np.zeros_like(d), axis), -1), q)
        qn = np.where(anti, 1.0, qn)
    q = q / qn
    return np.where(tiny, IDENTITY, q)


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
    q_dw = quat_multiply(quat_conjugate(q_nd), q_nw)
    sigma = np.asarray(sigma, dtype=np.float64)
    return np.concatenate((1.0 - sigma[..., None] * q_dw[..., :1], q_dw[..., 1:]), -1)


def update_error_sign(
    eta: ArrayLike, sigma: ArrayLike, delta_h: float = 0.1
) -> FloatArray:
    """Hysteretic shortest-rotation sign for e_q+- (PHYSICS.md §5.1).

    Flip ``sigma`` only where ``sigma * eta < -delta_h``, so the controller takes the
    shortest rotation without chattering at ``eta = 0``.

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
    q = _as_float(q, 4, "q")
    q_prev = _as_float(q_prev, 4, "q_prev")
    return np.where(np.sum(q * q_prev, axis=-1, keepdims=True) < 0.0, -q, q)


def quat_to_euler(q: ArrayLike) -> FloatArray:
    """ZYX Euler angles (roll phi, pitch theta, yaw psi) [rad] of ``q_nb`` (logging).

    ``R_b_n = R_z(psi) R_y(theta) R_x(phi)``.

    Args:
        q: (..., 4).

    Returns:
        (..., 3) ``[phi, theta, psi]``.
    """
    q = _as_float(q, 4, "q")
    e0, e1, e2, e3 = np.moveaxis(q, -1, 0)
    phi = np.arctan2(2.0 * (e0 * e1 + e2 * e3), e0**2 + e3**2 - e1**2 - e2**2)
    theta = np.arcsin(np.clip(2.0 * (e0 * e2 - e1 * e3), -1.0, 1.0))
    psi = np.arctan2(2.0 * (e0 * e3 + e1 * e2), e0**2 + e1**2 - e2**2 - e3**2)
    return np.stack((phi, theta, psi), axis=-1)


def quat_from_euler(euler: ArrayLike) -> FloatArray:
    """Inverse of :func:`quat_to_euler`: ZYX ``[phi, theta, psi]`` [rad] -> ``q_nb``.

    Args:
        euler: (..., 3).

    Returns:
        (..., 4).
    """
    e = _as_float(euler, 3, "euler")
    cphi, sphi = np.cos(e[..., 0] / 2), np.sin(e[..., 0] / 2)
    cth, sth = np.cos(e[..., 1] / 2), np.sin(e[..., 1] / 2)
    cpsi, spsi = np.cos(e[..., 2] / 2), np.sin(e[..., 2] / 2)
    return np.stack(
        (
            cpsi * cth * cphi + spsi * sth * sphi,
            cpsi * cth * sphi - spsi * sth * cphi,
            cpsi * sth * cphi + spsi * cth * sphi,
            spsi * cth * cphi - cpsi * sth * sphi,
        ),
        axis=-1,
    )
