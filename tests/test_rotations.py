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


# ----- the corners of the domain (found by mutation testing, docs/testing.md) ------------------------
def test_products_keep_any_batch_shape():
    """One quaternion, a batch and a batch of batches give the same per-quaternion results."""
    p, q = unit_quats(6), unit_quats(6)
    for shape in ((6,), (2, 3)):
        P, Q = p.reshape(*shape, 4), q.reshape(*shape, 4)
        L, R = rot.left_product_matrix(P), rot.right_product_matrix(Q)
        assert L.shape == R.shape == (*shape, 4, 4)
        assert np.allclose(np.einsum("...ij,...j->...i", L, Q), rot.quat_mul(P, Q), atol=TOL)
        assert np.allclose(np.einsum("...ij,...j->...i", R, P), rot.quat_mul(P, Q), atol=TOL)
    assert np.allclose(rot.left_product_matrix(p[0]) @ q[0], rot.quat_mul(p[0], q[0]), atol=TOL)
    assert np.allclose(rot.right_product_matrix(q[0]) @ p[0], rot.quat_mul(p[0], q[0]), atol=TOL)


def test_complex_arguments_keep_their_imaginary_parts():
    """The matrix-free products are used inside complex-step derivatives: a complex argument (in
    either position) must give the complex product, not its real part."""
    a, b, y = RNG.normal(size=(5, 4)), RNG.normal(size=(5, 4)), RNG.normal(size=(5, 3))
    da, dy = RNG.normal(size=(5, 4)), RNG.normal(size=(5, 3))
    eps = 1e-30
    G = rot.G_matrix(a)
    # d/da of G(a)^T y, d/dy of G(a)^T y, d/da of G(a) b and of a ⊗ b (all linear in each argument)
    assert np.allclose(rot.G_transpose_times(a + 1j * eps * da, y).imag / eps,
                       np.einsum("nji,nj->ni", rot.G_matrix(da), y), atol=1e-13)
    assert np.allclose(rot.G_transpose_times(a, y + 1j * eps * dy).imag / eps,
                       np.einsum("nji,nj->ni", G, dy), atol=1e-13)
    assert np.allclose(rot.G_times(a + 1j * eps * da, b).imag / eps, rot.G_times(da, b), atol=1e-13)
    assert np.allclose(rot.quat_mul(a, b + 1j * eps * da).imag / eps, rot.quat_mul(a, da), atol=1e-13)
    assert np.allclose(rot.cross(y[:, :3], y + 1j * eps * dy).imag / eps, np.cross(y, dy), atol=1e-13)
    assert np.allclose(rot.skew(y + 1j * eps * dy).imag / eps, rot.skew(dy), atol=1e-13)
    # the first argument complex, the second real (as the constraints' and cables' complex steps in q)
    assert np.allclose(rot.quat_mul(a + 1j * eps * da, b).imag / eps, rot.quat_mul(da, b), atol=1e-13)
    derivative = rot.rotate_derivative(a, y + 1j * eps * dy)  # linear in h
    assert np.allclose(derivative.imag / eps, rot.rotate_derivative(a, dy), atol=1e-13)


def test_dot_of_any_length_and_batch():
    """The unrolled 3-vector case and the general reduction (quaternions, batches of batches)."""
    for n in (3, 4):
        u, w = RNG.normal(size=(2, 3, n)), RNG.normal(size=(2, 3, n))
        assert np.allclose(rot.dot(u, w), np.einsum("...i,...i->...", u, w), atol=TOL)
        assert np.allclose(rot.dot(u[0, 0], w[0, 0]), u[0, 0] @ w[0, 0], atol=TOL)


def test_rotation_vectors_and_axis_derivative_batch_of_batches():
    """quat_from_rotvec and axis_e1_derivative on a (2, 3) batch equal their per-item values."""
    phi = RNG.normal(size=(2, 3, 3))
    a = RNG.normal(size=(2, 3, 4))
    quats, F = rot.quat_from_rotvec(phi), rot.axis_e1_derivative(a)
    assert quats.shape == (2, 3, 4) and F.shape == (2, 3, 3, 4)
    for idx in np.ndindex(2, 3):
        assert np.allclose(quats[idx], rot.quat_from_rotvec(phi[idx]), atol=TOL)
        assert np.allclose(rot.rotation_matrix(quats[idx]),
                           rot.rotation_matrix(rot.quat_from_rotvec(phi[idx][None]))[0], atol=1e-13)
        assert np.allclose(F[idx], complex_step_jacobian(rot.axis_e1, a[idx][None])[0], atol=1e-13)


@pytest.mark.parametrize("angle", [1e-9, 5e-9, 9.9e-9, 1.01e-8])
def test_rotvec_series_is_exact_to_round_off_where_it_switches(angle):
    """Below 1e-8 rad sin(x/2)/x is evaluated by its series; on both sides of the switch it must
    equal the Taylor value 1/2 - x²/48 + x⁴/3840 (exact to 1e-33 here) to an ulp or two."""
    axis = np.array([2.0, -1.0, 2.0]) / 3.0
    phi = angle * axis
    q = rot.quat_from_rotvec(phi)
    k = 0.5 - angle**2 / 48.0 + angle**4 / 3840.0
    assert np.allclose(q[1:] / phi, k, rtol=4e-16, atol=0.0)
    assert q[0] == pytest.approx(np.cos(0.5 * angle), rel=1e-16)


@pytest.mark.parametrize("axis", [(0, 1, 1), (1, 0, 1), (1, 1, 0), (1, 1, 1), (1, 0, 0), (0, 0, 1),
                                  (0.3, -0.9, 0.3)])
@pytest.mark.parametrize("angle", [np.pi, np.pi - 1e-7, 0.5 * np.pi])
def test_quaternion_from_matrix_at_half_turns(axis, angle):
    """Shepperd's method picks the largest of trace and diagonal: at half turns about axes in the
    coordinate planes the trace and one diagonal entry are -1, and any other pivot divides by ~0."""
    n = np.asarray(axis, float) / np.linalg.norm(axis)
    a = rot.quat_from_rotvec(angle * n)
    b = rot.quat_from_matrix(rot.rotation_matrix(a))
    assert np.all(np.isfinite(b))
    assert min(np.abs(b - a).max(), np.abs(b + a).max()) < 1e-12
    assert b[0] >= 0.0


def _one_zero_component():
    """Unit quaternions with one component 0 and the others +-1/sqrt(3): for each, one of
    Shepperd's four pivots is 0, and the trace or an off-diagonal entry ties the largest diagonal."""
    out = []
    for zero in range(4):
        for signs in np.ndindex(2, 2, 2):
            a = np.insert(np.where(np.array(signs) == 0, 1.0, -1.0), zero, 0.0) / np.sqrt(3.0)
            out.append(a)
    return np.array(out)


def test_quaternion_from_matrix_with_a_zero_component():
    a = _one_zero_component()
    b = rot.quat_from_matrix(rot.rotation_matrix(a))
    assert np.all(np.isfinite(b))
    assert np.abs(np.abs(np.einsum("ni,ni->n", a, b)) - 1.0).max() < 1e-14  # the same rotation, +-a
    assert np.abs(rot.rotation_matrix(b) - rot.rotation_matrix(a)).max() < 1e-14
