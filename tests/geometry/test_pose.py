import numpy as np
import pytest

from cloudvision_vps.geometry import (
    Pose, interpolate_poses, project_to_so3, quat_xyzw_to_rotmat, rotation_angle_deg,
    rotmat_to_quat_xyzw, so3_exp, so3_log,
)


def random_pose(rng) -> Pose:
    return Pose.exp(np.concatenate([rng.normal(size=3), rng.normal(size=3)]))


def test_compose_inverse_apply(rng=np.random.default_rng(0)):
    T_a_b, T_b_c = random_pose(rng), random_pose(rng)
    p_c = rng.normal(size=(10, 3))
    T_a_c = T_a_b @ T_b_c
    np.testing.assert_allclose(T_a_c.transform(p_c), T_a_b.transform(T_b_c.transform(p_c)), atol=1e-12)
    np.testing.assert_allclose((T_a_c @ T_a_c.inverse()).matrix(), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(T_a_c.matrix(), T_a_b.matrix() @ T_b_c.matrix(), atol=1e-12)


def test_matrix_and_quaternion_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        T = random_pose(rng)
        T2 = Pose.from_matrix(T.matrix())
        np.testing.assert_allclose(T2.matrix(), T.matrix(), atol=1e-12)
        T3 = Pose.from_quat_xyzw(T.quat_xyzw(), T.t)
        np.testing.assert_allclose(T3.R, T.R, atol=1e-12)
        assert T.quat_xyzw()[3] >= 0


def test_quaternion_convention_is_xyzw():
    # 90 degrees about z: (x, y, z, w) = (0, 0, sin 45, cos 45)
    q = np.array([0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    R = quat_xyzw_to_rotmat(q)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(rotmat_to_quat_xyzw(R), q, atol=1e-12)


def test_quaternion_near_pi_rotations():
    for axis in np.eye(3):
        R = so3_exp(axis * np.pi)
        np.testing.assert_allclose(quat_xyzw_to_rotmat(rotmat_to_quat_xyzw(R)), R, atol=1e-12)


def test_so3_exp_log_round_trip():
    rng = np.random.default_rng(2)
    for w in [*rng.normal(size=(50, 3)), np.zeros(3), np.array([1e-9, 0, 0]),
              np.array([0, np.pi - 1e-7, 0])]:
        w = np.asarray(w)
        if np.linalg.norm(w) > np.pi:
            w = w / np.linalg.norm(w) * (np.linalg.norm(w) % np.pi)
        np.testing.assert_allclose(so3_log(so3_exp(w)), w, atol=1e-7)


def test_se3_exp_log_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        xi = np.concatenate([rng.normal(size=3), rng.uniform(-1, 1, size=3)])
        np.testing.assert_allclose(Pose.exp(xi).log(), xi, atol=1e-9)
    np.testing.assert_allclose(Pose.exp(np.zeros(6)).matrix(), np.eye(4))


def test_se3_exp_matches_matrix_exponential():
    from scipy.linalg import expm

    xi = np.array([0.3, -0.2, 0.5, 0.4, -0.1, 0.7])
    X = np.zeros((4, 4))
    v, w = xi[:3], xi[3:]
    X[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    X[:3, 3] = v
    np.testing.assert_allclose(Pose.exp(xi).matrix(), expm(X), atol=1e-12)


def test_adjoint():
    rng = np.random.default_rng(4)
    T, xi = random_pose(rng), rng.normal(size=6) * 0.1
    lhs = T @ Pose.exp(xi) @ T.inverse()
    np.testing.assert_allclose(lhs.matrix(), Pose.exp(T.adjoint() @ xi).matrix(), atol=1e-12)


def test_interpolation():
    rng = np.random.default_rng(5)
    A, B = random_pose(rng), random_pose(rng)
    np.testing.assert_allclose(A.interpolate(B, 0.0).matrix(), A.matrix(), atol=1e-12)
    np.testing.assert_allclose(A.interpolate(B, 1.0).matrix(), B.matrix(), atol=1e-9)
    M = A.interpolate(B, 0.5)
    # the rotation halfway is equidistant from both ends
    assert abs(rotation_angle_deg(A.R, M.R) - rotation_angle_deg(M.R, B.R)) < 1e-6
    np.testing.assert_allclose(M.t, (A.t + B.t) / 2)
    out = interpolate_poses(np.array([0.0, 1.0, 2.0]), [A, B, A], np.array([0.5, 2.0]))
    np.testing.assert_allclose(out[0].matrix(), M.matrix(), atol=1e-12)
    with pytest.raises(ValueError, match="query times"):
        interpolate_poses(np.array([0.0, 1.0]), [A, B], np.array([1.5]))


def test_project_to_so3_removes_drift():
    R = so3_exp(np.array([0.1, 0.2, 0.3]))
    drifted = R * 0.9995
    assert rotation_angle_deg(R, drifted) > 0.5  # the false floor CONVENTIONS.md warns about
    assert rotation_angle_deg(R, project_to_so3(drifted)) < 1e-6


@pytest.mark.parametrize(
    "bad, msg",
    [
        (np.diag([1.0, 1.0, -1.0]), "not a rotation"),
        (np.eye(3) * 1.1, "not a rotation"),
        (np.full((3, 3), np.nan), "non-finite|not a rotation"),
    ],
)
def test_invalid_rotation_raises(bad, msg):
    with pytest.raises(ValueError, match=msg):
        Pose.from_Rt(bad, np.zeros(3))


def test_invalid_shapes_raise():
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        Pose.from_matrix(np.eye(3))
    with pytest.raises(ValueError, match="last row"):
        Pose.from_matrix(np.ones((4, 4)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Pose.identity().transform(np.zeros((3,)))
    with pytest.raises(ValueError, match="non-zero"):
        Pose.from_quat_xyzw([0, 0, 0, 0], np.zeros(3))
