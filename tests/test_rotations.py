"""Rotation kernels against scipy's Rotation (scalar-last) and algebraic identities."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from uav_subsume_env import rotations as rot

RNG_SEED = 12345


def _scipy(q):
    """Our scalar-first q_ab -> scipy Rotation (scalar-last)."""
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def _random_quats(n, seed=RNG_SEED):
    rng = np.random.default_rng(seed)
    return rot.quat_normalize(rng.normal(size=(n, 4)))


finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, (3,), elements=finite)
quat4 = arrays(np.float64, (4,), elements=finite).filter(
    lambda q: np.linalg.norm(q) > 1e-3
)


def test_matrix_matches_scipy_and_paper_formula():
    q = _random_quats(200)
    R = rot.quat_to_matrix(q)
    np.testing.assert_allclose(R, _scipy(q).as_matrix(), atol=1e-14)
    # The paper's R = I + 2 eta S(eps) + 2 S(eps)^2.
    S = rot.skew(q[:, 1:])
    R_paper = np.eye(3) + 2 * q[:, 0, None, None] * S + 2 * S @ S
    np.testing.assert_allclose(R, R_paper, atol=1e-14)


def test_multiply_matches_scipy_composition():
    q1, q2 = _random_quats(100, 1), _random_quats(100, 2)
    q12 = rot.quat_multiply(q1, q2)
    # scipy: (p * q) applies q first, then p; same as our q1 (x) q2.
    expected = (_scipy(q1) * _scipy(q2)).as_matrix()
    np.testing.assert_allclose(rot.quat_to_matrix(q12), expected, atol=1e-14)


def test_inner_letters_touch():
    """quat_multiply(q_ab, q_bc) == q_ac, and quat_to_matrix(q_ab) == R_b_a."""
    q_ab, q_bc = _random_quats(10, 3), _random_quats(10, 4)
    v_c = np.random.default_rng(5).normal(size=(10, 3))
    v_b = rot.quat_rotate(q_bc, v_c)
    v_a = rot.quat_rotate(q_ab, v_b)
    q_ac = rot.quat_multiply(q_ab, q_bc)
    np.testing.assert_allclose(rot.quat_rotate(q_ac, v_c), v_a, atol=1e-13)
    np.testing.assert_allclose(
        rot.mat_vec(rot.quat_to_matrix(q_ab), v_b), v_a, atol=1e-13
    )


def test_rotate_and_inverse_match_scipy():
    q = _random_quats(50, 6)
    v = np.random.default_rng(7).normal(size=(50, 3))
    np.testing.assert_allclose(rot.quat_rotate(q, v), _scipy(q).apply(v), atol=1e-13)
    np.testing.assert_allclose(
        rot.quat_rotate_inverse(q, v), _scipy(q).inv().apply(v), atol=1e-13
    )


def test_from_matrix_round_trip_and_scipy():
    q = _random_quats(300, 8)
    # Include near-180-degree rotations where the trace pivot fails.
    q[:5] = rot.quat_normalize(
        np.array(
            [
                [1e-9, 1, 0, 0],
                [0, 0, 1, 1e-12],
                [0, 0, 0, 1],
                [1e-5, 1, 1, 1],
                [0, 1, 1, 0],
            ]
        )
    )
    qr = rot.quat_from_matrix(rot.quat_to_matrix(q))
    # Same rotation up to sign.
    np.testing.assert_allclose(np.abs(np.sum(qr * q, axis=-1)), 1.0, atol=1e-12)
    assert np.all(qr[:, 0] >= 0)
    qs = _scipy(q).as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(np.abs(np.sum(qr * qs, axis=-1)), 1.0, atol=1e-12)


def test_rotvec_axis_angle_match_scipy():
    rng = np.random.default_rng(9)
    rv = rng.normal(size=(100, 3))
    rv *= (rng.uniform(0, np.pi, size=100) / np.linalg.norm(rv, axis=-1))[:, None]
    q = rot.quat_from_rotvec(rv)
    np.testing.assert_allclose(
        rot.quat_to_matrix(q), Rotation.from_rotvec(rv).as_matrix(), atol=1e-13
    )
    np.testing.assert_allclose(rot.quat_to_rotvec(q), rv, atol=1e-12)
    angle = np.linalg.norm(rv, axis=-1)
    q2 = rot.quat_from_axis_angle(rv, angle)
    np.testing.assert_allclose(q2, q, atol=1e-14)
    # Tiny and zero rotation vectors.
    np.testing.assert_array_equal(rot.quat_from_rotvec(np.zeros(3)), [1, 0, 0, 0])
    small = np.array([1e-9, -2e-9, 3e-9])
    np.testing.assert_allclose(
        rot.quat_to_rotvec(rot.quat_from_rotvec(small)), small, rtol=1e-9
    )


def test_euler_matches_scipy_zyx():
    q = _random_quats(100, 10)
    eul = rot.quat_to_euler(q)
    # scipy intrinsic ZYX gives [psi, theta, phi].
    expected = _scipy(q).as_euler("ZYX")[:, ::-1]
    np.testing.assert_allclose(eul, expected, atol=1e-10)
    qr = rot.quat_from_euler(eul)
    np.testing.assert_allclose(np.abs(np.sum(qr * q, -1)), 1.0, atol=1e-12)


def test_skew_pinv_is_moore_penrose():
    v = np.random.default_rng(11).normal(size=(50, 3))
    P = rot.skew_pinv(v)
    np.testing.assert_allclose(P, np.linalg.pinv(rot.skew(v)), atol=1e-12)
    S = rot.skew(v)
    np.testing.assert_allclose(S @ P @ S, S, atol=1e-12)
    np.testing.assert_allclose(P @ S @ P, P, atol=1e-12)
    # Sign: the paper's printed (A.3) is the negative of this.
    e = np.array([5.0, 0.0, 0.0])
    assert rot.skew_pinv(e)[1, 2] == pytest.approx(1 / 5.0)
    assert np.all(np.isfinite(rot.skew_pinv(np.zeros(3))))


def test_two_vectors_singular_cases():
    x = np.array([1.0, 0.0, 0.0])
    # Parallel: identity.
    np.testing.assert_allclose(rot.quat_from_two_vectors(x, 3 * x), [1, 0, 0, 0])
    # Anti-parallel: 180 deg about the fallback axis (projected), rotates a onto -a.
    q = rot.quat_from_two_vectors(x, -x, fallback_axis=[0, 0, 1])
    np.testing.assert_allclose(q, [0, 0, 0, 1], atol=1e-15)
    q = rot.quat_from_two_vectors(x, -x, fallback_axis=x)  # useless fallback
    np.testing.assert_allclose(rot.quat_rotate(q, x), -x, atol=1e-14)
    # Nearly anti-parallel stays unit and correct.
    b = np.array([-1.0, 1e-9, 0.0])
    q = rot.quat_from_two_vectors(x, b)
    np.testing.assert_allclose(rot.quat_rotate(q, x), b / np.linalg.norm(b), atol=1e-8)
    # Tiny vectors: identity, no NaN.
    np.testing.assert_array_equal(
        rot.quat_from_two_vectors(np.zeros(3), x), [1, 0, 0, 0]
    )


def test_error_function_and_sign_hysteresis():
    q_nd = _random_quats(20, 12)
    e = rot.quat_error(q_nd, q_nd, 1.0)
    np.testing.assert_allclose(e, np.tile([0, 0, 0, 0.0], (20, 1)), atol=1e-14)
    e_minus = rot.quat_error(q_nd, -q_nd, -1.0)  # same attitude, other sign
    np.testing.assert_allclose(e_minus, 0.0, atol=1e-14)
    sigma = np.ones(5)
    eta = np.array([0.5, 0.0, -0.05, -0.1000001, -0.9])
    np.testing.assert_array_equal(rot.update_error_sign(eta, sigma), [1, 1, 1, -1, -1])


def test_batch_shapes_broadcast():
    q = _random_quats(6).reshape(2, 3, 4)
    v = np.ones(3)
    assert rot.quat_rotate(q, v).shape == (2, 3, 3)
    assert rot.quat_multiply(q, rot.IDENTITY).shape == (2, 3, 4)
    assert rot.quat_to_matrix(q[0, 0]).shape == (3, 3)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        rot.quat_multiply(np.ones(3), q)


@given(quat4)
def test_prop_unit_norm_and_inverse(q):
    q = rot.quat_normalize(q)
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(
        rot.quat_multiply(q, rot.quat_conjugate(q)), [1, 0, 0, 0], atol=1e-12
    )
    R = rot.quat_to_matrix(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1) < 1e-12


@given(quat4, quat4)
def test_prop_composition_is_matrix_product(q1, q2):
    q1, q2 = rot.quat_normalize(q1), rot.quat_normalize(q2)
    np.testing.assert_allclose(
        rot.quat_to_matrix(rot.quat_multiply(q1, q2)),
        rot.quat_to_matrix(q1) @ rot.quat_to_matrix(q2),
        atol=1e-12,
    )


@given(vec3, vec3)
def test_prop_two_vectors_rotates_a_onto_b(a, b):
    q = rot.quat_from_two_vectors(a, b)
    assert np.all(np.isfinite(q))
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na > 1e-6 and nb > 1e-6:
        np.testing.assert_allclose(rot.quat_rotate(q, a / na), b / nb, atol=1e-7)


@given(vec3)
def test_prop_pinv_identities(v):
    S = rot.skew(v)
    P = rot.skew_pinv(v)
    if np.linalg.norm(v) > 1e-3:
        np.testing.assert_allclose(S @ P @ S, S, atol=1e-9)
        np.testing.assert_allclose(P @ S @ P, P, atol=1e-9 * np.abs(P).max() + 1e-12)
        np.testing.assert_allclose((S @ P).T, S @ P, atol=1e-9)


@given(quat4, vec3)
def test_prop_kinematics_qdot_matches_rdot(q, w):
    """q_dot = 1/2 q (x) [0, w] gives R_dot = R S(w) (PHYSICS §1.2)."""
    q = rot.quat_normalize(q)
    h = 1e-6
    q_dot = 0.5 * rot.quat_multiply(q, np.concatenate(([0.0], w)))
    R_dot_fd = (
        rot.quat_to_matrix(q + h * q_dot) - rot.quat_to_matrix(q - h * q_dot)
    ) / (2 * h)
    np.testing.assert_allclose(R_dot_fd, rot.quat_to_matrix(q) @ rot.skew(w), atol=1e-6)


def test_dist3_is_the_norm_of_the_difference():
    from uav_subsume_env.rotations import dist3

    rng = np.random.default_rng(3)
    for _ in range(20):
        a, b = rng.normal(0, 100, 3), rng.normal(0, 100, 3)
        assert dist3(a, b) == pytest.approx(np.linalg.norm(a - b), rel=1e-15)
        assert dist3(a, b) == dist3(b, a)
