"""Pose2/Pose3 against their homogeneous matrices, and the exp/log round trip."""

import numpy as np
import pytest

import tether

rng = np.random.default_rng(7)


def random_pose2():
    x, y = rng.normal(size=2) * 3
    return tether.Pose2(x, y, rng.uniform(-np.pi, np.pi))


def random_pose3():
    return tether.Pose3.exp(rng.normal(size=6))


@pytest.mark.parametrize("make", [random_pose2, random_pose3])
def test_group_operations_are_matrix_products(make):
    for _ in range(20):
        a, b = make(), make()
        np.testing.assert_allclose((a * b).matrix(), a.matrix() @ b.matrix(), atol=1e-12)
        np.testing.assert_allclose(a.inverse().matrix(), np.linalg.inv(a.matrix()), atol=1e-12)
        np.testing.assert_allclose(a.between(b).matrix(), np.linalg.inv(a.matrix()) @ b.matrix(), atol=1e-12)
        np.testing.assert_allclose(type(a).exp(a.log()).matrix(), a.matrix(), atol=1e-12)
        np.testing.assert_allclose(type(a).from_matrix(a.matrix()).matrix(), a.matrix(), atol=1e-12)
        p = rng.normal(size=a.matrix().shape[0] - 1)
        np.testing.assert_allclose(a.transform_from(p), (a.matrix() @ np.append(p, 1))[:-1], atol=1e-12)


def test_pose2_exp_is_the_matrix_exponential():
    # exp of the Lie algebra element [[0, -θ, x], [θ, 0, y], [0, 0, 0]], by its power series.
    xi = np.array([0.7, -0.4, 1.1])
    a = np.array([[0, -xi[2], xi[0]], [xi[2], 0, xi[1]], [0, 0, 0]])
    series, term = np.eye(3), np.eye(3)
    for k in range(1, 30):
        term = term @ a / k
        series += term
    np.testing.assert_allclose(tether.Pose2.exp(xi).matrix(), series, atol=1e-12)


def test_pose3_quaternion_round_trip():
    p = random_pose3()
    q = p.quaternion()
    assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    back = tether.Pose3.from_quaternion(q, p.translation())
    np.testing.assert_allclose(back.matrix(), p.matrix(), atol=1e-12)


def test_pose3_refuses_a_matrix_that_is_not_a_rotation():
    with pytest.raises(ValueError, match="not a rotation matrix"):
        tether.Pose3(np.diag([1.0, 1.0, -1.0]), [0, 0, 0])
    with pytest.raises(ValueError, match=r"`translation`: expected shape \(3\)"):
        tether.Pose3(np.eye(3), [0, 0])
    with pytest.raises(ValueError, match="not finite"):
        tether.Pose2(np.nan, 0, 0)


def test_symbol_keys_follow_gtsam_layout():
    assert tether.symbol("x", 17) == (ord("x") << 56) + 17
    assert tether.key_name(tether.symbol("l", 3)) == "l3"
    with pytest.raises(ValueError):
        tether.symbol("x", 1 << 60)


@pytest.mark.parametrize("make", [lambda: tether.Rot2(rng.uniform(-4, 4)), lambda: tether.Rot3.exp(rng.normal(size=3))])
def test_rotations_are_matrix_products(make):
    for _ in range(20):
        a, b = make(), make()
        np.testing.assert_allclose((a * b).matrix(), a.matrix() @ b.matrix(), atol=1e-12)
        np.testing.assert_allclose(a.inverse().matrix(), a.matrix().T, atol=1e-12)
        np.testing.assert_allclose(a.between(b).matrix(), a.matrix().T @ b.matrix(), atol=1e-12)
        np.testing.assert_allclose(type(a).exp(a.log()).matrix(), a.matrix(), atol=1e-12)
        p = rng.normal(size=a.matrix().shape[0])
        np.testing.assert_allclose(a.rotate(p), a.matrix() @ p, atol=1e-12)


def test_poses_give_their_rotations():
    p2, p3 = random_pose2(), random_pose3()
    np.testing.assert_allclose(p2.rotation().matrix(), p2.matrix()[:2, :2], atol=1e-15)
    np.testing.assert_allclose(p3.rotation().matrix(), p3.matrix()[:3, :3], atol=1e-15)
    np.testing.assert_allclose(tether.Rot3(p3.rotation().matrix()).quaternion(), p3.quaternion(), atol=1e-12)
    assert tether.Rot2.from_degrees(90).theta == pytest.approx(np.pi / 2)
