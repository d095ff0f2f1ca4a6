"""Quaternion identities of model.md §2 and round trips (all to round-off, 1e-14)."""

import numpy as np
import pytest

from cmsr_fmu import rotations as rot
from cmsr_fmu.derivatives import complex_step_jacobian

RNG = np.random.default_rng(42)
TOL = 1e-14  # every identity is algebraic: only round-off remains


def unit_quats(n=20):
    a = RNG.normal(size=(n, 4))
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def test_rotation_matrix_orthonormal_and_proper():
    A = rot.rotation_matrix(unit_quats())
    assert np.abs(A @ np.swapaxes(A, 1, 2) - np.eye(3)).max() < 10 * TOL
    assert np.abs(np.linalg.det(A) - 1).max() < 10 * TOL


def test_G_identities():
    a = unit_quats()
    G = rot.G_matrix(a)
    assert np.abs(np.einsum("nij,nj->ni", G, a)).max() < TOL  # G(a) a = 0
    assert np.abs(G @ np.swapaxes(G, 1, 2) - np.eye(3)).max() < 10 * TOL  # G Gᵀ = I
    da = RNG.normal(size=a.shape)
    assert np.abs(np.einsum("nij,nj->ni", rot.G_matrix(da), da)).max() < 10 * TOL  # G(ȧ) ȧ = 0
    # A = E Gᵀ
    assert np.abs(rot.E_matrix(a) @ np.swapaxes(G, 1, 2) - rot.rotation_matrix(a)).max() < 10 * TOL


def test_angular_velocity_matches_finite_rotation():
    # w' = 2 G(a) ȧ: compare with the body rate of A(t) = A0 exp(skew(w t)) from A^T dA/dt
    a = unit_quats(1)[0]
    w = np.array([0.3, -1.1, 0.7])
    da = 0.5 * rot.quat_mul(a, np.concatenate([[0.0], w]))  # ȧ = 1/2 a ⊗ [0, w']
    assert np.allclose(2 * rot.G_matrix(a) @ da, w, atol=TOL)
    dA = np.einsum("ijk,k->ij", complex_step_jacobian(lambda x: rot.rotation_matrix(x).reshape(*x.shape[:-1], 9),
                                                      a[None])[0].reshape(3, 3, 4), da)
    assert np.allclose(rot.rotation_matrix(a).T @ dA, rot.skew(w), atol=1e-13)


def test_hamilton_product_composes_rotations():
    p, q = unit_quats(), unit_quats()
    composed = rot.rotation_matrix(p) @ rot.rotation_matrix(q)
    assert np.abs(rot.rotation_matrix(rot.quat_mul(p, q)) - composed).max() < 1e-13
    assert np.abs(np.einsum("nij,nj->ni", rot.left_product_matrix(p), q) - rot.quat_mul(p, q)).max() < TOL
    assert np.abs(np.einsum("nij,nj->ni", rot.right_product_matrix(q), p) - rot.quat_mul(p, q)).max() < TOL


def test_quaternion_matrix_round_trip_and_sign():
    a = unit_quats()
    b = rot.quat_from_matrix(rot.rotation_matrix(a))
    assert np.abs(b - a * np.sign(a[:, :1])).max() < 1e-13
    assert np.all(b[:, 0] >= 0)


@pytest.mark.parametrize("angle", [0.0, 1e-10, 0.4, np.pi - 1e-6])
def test_rotvec_matches_rodrigues(angle):
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    A = rot.rotation_matrix(rot.quat_from_rotvec(angle * axis))
    K = rot.skew(axis)
    rodrigues = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    assert np.abs(A - rodrigues).max() < 1e-14


def test_analytic_derivatives_equal_complex_step():
    a = RNG.normal(size=(10, 4))  # also off the unit sphere: the formulas are polynomial
    h = RNG.normal(size=3)
    assert np.abs(complex_step_jacobian(lambda x: rot.rotate(x, h), a) - rot.rotate_derivative(a, h)).max() < 1e-13
    assert np.abs(complex_step_jacobian(rot.axis_e1, a) - rot.axis_e1_derivative(a)).max() < 1e-13
    e = RNG.normal(size=(10, 3))
    assert np.abs(rot.rotate_gradient(a, h, e) - np.einsum("nij,ni->nj", rot.rotate_derivative(a, h), e)).max() < 1e-13
    c = RNG.normal(size=(10, 4))
    directional = np.einsum("nij,nj->ni", rot.rotate_derivative(a, h), c)
    assert np.abs(rot.rotate_directional(a, h, c) - directional).max() < 1e-13
    F = rot.axis_e1_derivative(a)
    assert np.abs(np.einsum("nij,nj->ni", F, a) - 2 * rot.axis_e1(a)).max() < 1e-13  # F(a) a = 2 f(a)


def test_matrix_free_products_equal_matrices():
    a = RNG.normal(size=(7, 4))
    b = RNG.normal(size=(7, 4))
    y = RNG.normal(size=(7, 3))
    G = rot.G_matrix(a)
    assert np.abs(rot.G_times(a, b) - np.einsum("nij,nj->ni", G, b)).max() < TOL * 10
    assert np.abs(rot.G_transpose_times(a, y) - np.einsum("nji,nj->ni", G, y)).max() < TOL * 10
    assert np.abs(rot.rotate(a, y) - np.einsum("nij,nj->ni", rot.rotation_matrix(a), y)).max() < 1e-13
