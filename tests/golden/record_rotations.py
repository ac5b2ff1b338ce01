"""Record the rotation golden set from the numpy engine (run once, before the rewrite).

    PYTHONPATH=/path/to/numpy-engine-checkout python tests/golden/record_rotations.py

1,000 random quaternions / vectors / matrices (seed 20261217), one call of each public
function; written to tests/golden/rotations.npz.
"""

from pathlib import Path

import numpy as np

from uav_subsume_env import rotations as rot

N = 1000


def inputs() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(20261217)
    q1 = rng.normal(size=(N, 4))
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    q2 = rng.normal(size=(N, 4))
    q2 /= np.linalg.norm(q2, axis=1, keepdims=True)
    v = rng.normal(size=(N, 3)) * 10.0
    b = rng.normal(size=(N, 3))
    b[:50] = -v[:50] * 3.0  # anti-parallel cases
    b[50:100] = v[50:100] * 2.0  # parallel cases
    rv = rng.normal(size=(N, 3)) * 2.0
    rv[:20] *= 1e-8
    sigma = np.where(rng.random(N) < 0.5, -1.0, 1.0)
    euler = rng.uniform(-1.5, 1.5, size=(N, 3))
    return dict(q1=q1, q2=q2, v=v, b=b, rv=rv, sigma=sigma, euler=euler)


def outputs(x: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    q1, q2, v, b = x["q1"], x["q2"], x["v"], x["b"]
    R = rot.quat_to_matrix(q1)
    return {
        "mul": rot.quat_multiply(q1, q2),
        "conj": rot.quat_conjugate(q1),
        "normalize": rot.quat_normalize(q1 * 3.0),
        "rotate": rot.quat_rotate(q1, v),
        "rotate_inv": rot.quat_rotate_inverse(q1, v),
        "to_matrix": R,
        "from_matrix": rot.quat_from_matrix(R),
        "mat_vec": rot.mat_vec(R, v),
        "skew_pinv": rot.skew_pinv(v),
        "axis_angle": rot.quat_from_axis_angle(v, x["rv"][:, 0]),
        "from_rotvec": rot.quat_from_rotvec(x["rv"]),
        "to_rotvec": rot.quat_to_rotvec(q1),
        "two_vectors": rot.quat_from_two_vectors(v, b),
        "two_vectors_fb": rot.quat_from_two_vectors(v, b, fallback_axis=q2[:, 1:]),
        "error": rot.quat_error(q1, q2, x["sigma"]),
        "continuous": rot.quat_make_continuous(q1, q2),
        "to_euler": rot.quat_to_euler(q1),
        "from_euler": rot.quat_from_euler(x["euler"]),
    }


if __name__ == "__main__":
    out = Path(__file__).with_name("rotations.npz")
    np.savez_compressed(out, **outputs(inputs()))
    print(f"wrote {out}")
