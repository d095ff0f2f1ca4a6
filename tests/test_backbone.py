"""Tests of the backbone element (model.md §6): cmsr_fmu/components/backbone.py.

Every check compares with something computed independently: complex-step derivatives of the
energy or of the kinematics, closed-form states (stretch, torsion, arc, helix), the classical
Hermite beam mass matrix, brute-force quadrature, or a plain re-implementation of the §6
formulas with the helpers of cmsr_fmu.rotations.  Tolerances are stated with their reason.
"""

from __future__ import annotations

import ast
import inspect

import numpy as np
import pytest
from scipy.integrate import simpson

from cmsr_fmu.components import backbone as bb
from cmsr_fmu.components.backbone import (
    GAUSS_POINTS,
    GAUSS_WEIGHTS,
    BackboneSection,
    centerline,
    element_B,
    element_curvatures,
    element_elastic_force,
    element_gamma,
    element_inertia_force,
    element_kinetic_energy,
    element_mass_matrix,
    element_mass_matrix_constant,
    element_momentum,
    element_stiffness,
    element_strain_energy,
    element_vectors,
    hermite_shape,
)
from cmsr_fmu.derivatives import complex_step_directional, complex_step_jacobian
from cmsr_fmu.rotations import (
    E_matrix,
    G_matrix,
    axis_e1,
    axis_e1_derivative,
    cross,
    dot,
    quat_conj,
    quat_from_matrix,
    quat_from_rotvec,
    quat_mul,
    rotate,
)

# reference rod of the project (paper_case.md): E = 45 MPa, ν = 0.45, ρ = 1200 kg/m³, d = 35.33 mm
SECTION = BackboneSection.circular(modulus=45e6, poisson=0.45, density=1200.0, diameter=0.03533)
L_EL = 0.125  # 1 m module / 8 elements


def make_qe(r_i, a_i, eps_i, r_j, a_j, eps_j) -> np.ndarray:
    """Stack node data (..., 3), (..., 4), (...) into qe (..., 16)."""
    eps_i, eps_j = np.asarray(eps_i, dtype=float), np.asarray(eps_j, dtype=float)
    return np.concatenate([r_i, a_i, eps_i[..., None], r_j, a_j, eps_j[..., None]], axis=-1)


def random_elements(rng, n, length=L_EL, bend=0.3, strain=0.02, offset=0.02) -> np.ndarray:
    """Perturbed, bent and twisted elements (n, 16): random frames, relative rotation of
    ``bend`` rad rms, strains of ``strain`` rms, chord perturbed by ``offset * length``."""
    a_i = quat_from_rotvec(rng.normal(size=(n, 3)))
    a_j = quat_mul(a_i, quat_from_rotvec(bend * rng.normal(size=(n, 3))))
    r_i = rng.normal(size=(n, 3))
    r_j = r_i + length * (axis_e1(a_i) + axis_e1(a_j)) / 2 + offset * length * rng.normal(size=(n, 3))
    return make_qe(r_i, a_i, strain * rng.normal(size=n), r_j, a_j, strain * rng.normal(size=n))


def straight_element(a, r0, length=L_EL, eps=0.0) -> np.ndarray:
    """Straight element along A(a) e1 starting at r0, uniform strain ``eps`` (16,)."""
    r1 = r0 + length * (1.0 + eps) * axis_e1(a)
    return make_qe(r0, a, eps, r1, a, eps)


def rigid_motion(qe, a_rot, shift):
    """Apply r -> R r + shift, a -> a_rot ⊗ a to both nodes (eps unchanged)."""
    out = np.array(qe, dtype=float)
    for k in (0, 8):
        out[..., k : k + 3] = rotate(a_rot, qe[..., k : k + 3]) + shift
        out[..., k + 3 : k + 7] = quat_mul(a_rot, qe[..., k + 3 : k + 7])
    return out


def energy_gradient(qe, length, section=SECTION):
    """∂U/∂qe (n, 16) by complex step of the energy (independent of the analytic force)."""
    return complex_step_jacobian(
        lambda x, l: element_strain_energy(x, l, section)[..., None],
        qe,
        np.broadcast_to(length, qe.shape[:1]),
    )[:, 0, :]


# ----------------------------------------------------------------------------------------------
# helpers and kinematics
# ----------------------------------------------------------------------------------------------
def test_section_circular():
    d, e_mod, nu, rho = 0.02, 2e9, 0.3, 1500.0
    s = BackboneSection.circular(modulus=e_mod, poisson=nu, density=rho, diameter=d)
    area, inertia = np.pi * d**2 / 4, np.pi * d**4 / 64
    expected = [
        e_mod * area,
        e_mod * inertia,
        e_mod / (2 * (1 + nu)) * 2 * inertia,
        rho * area,
        rho * 2 * inertia,
    ]
    # plain arithmetic: equal to roundoff
    np.testing.assert_allclose([s.EA, s.EI, s.GJ, s.rho_A, s.rho_Jp], expected, rtol=1e-14)


def test_matmul_kernels_equal_rotation_helpers():
    """The module's one-call matmul forms of f, F, Fᵀg, cross and dot equal cmsr_fmu.rotations."""
    rng = np.random.default_rng(1)
    a, g = rng.normal(size=(5, 2, 4)), rng.normal(size=(5, 2, 3))
    x, y = rng.normal(size=(5, 7, 3)), rng.normal(size=(5, 7, 3))
    # same polynomials, different summation order: roundoff only
    np.testing.assert_allclose(bb._f(a), axis_e1(a), atol=1e-14)
    np.testing.assert_allclose(bb._F(a), axis_e1_derivative(a), atol=1e-14)
    np.testing.assert_allclose(
        bb._FT_times(a, g), np.einsum("...ki,...k->...i", axis_e1_derivative(a), g), atol=1e-13
    )
    np.testing.assert_allclose(bb._cross(x, y), cross(x, y), atol=1e-14)
    np.testing.assert_allclose(bb._dot(x, y), dot(x, y), atol=1e-14)
    x0, y0 = np.moveaxis(x, -1, 0), np.moveaxis(y, -1, 0)  # components-first layout
    np.testing.assert_allclose(np.moveaxis(bb._ccross(x0, y0), 0, -1), cross(x, y), atol=1e-14)
    np.testing.assert_allclose(bb._cdot(x0, y0), dot(x, y), atol=1e-14)


def test_kernels_use_only_complex_safe_functions():
    """No abs / norm / sign / arctan2 / maximum / real / imag / where on any kernel path."""
    forbidden = {"abs", "absolute", "norm", "sign", "arctan2", "maximum", "minimum", "real", "imag"}
    forbidden |= {"where", "hypot", "conj", "conjugate", "vdot", "fabs", "copysign"}
    tree = ast.parse(inspect.getsource(bb))
    used = {node.attr for node in ast.walk(tree) if isinstance(node, ast.Attribute)}
    used |= {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}
    assert not (used & forbidden), used & forbidden


def test_hermite_shape_functions():
    xi = np.linspace(0.0, 1.0, 11)
    h0, h1, h2 = (hermite_shape(xi, k) for k in range(3))
    # nodal interpolation conditions of the cubic Hermite basis (exact numbers)
    np.testing.assert_allclose(
        hermite_shape(np.array([0.0, 1.0]), 0), [[1, 0, 0, 0], [0, 0, 1, 0]], atol=1e-15
    )
    np.testing.assert_allclose(
        hermite_shape(np.array([0.0, 1.0]), 1), [[0, 1, 0, 0], [0, 0, 0, 1]], atol=1e-15
    )
    # derivatives against exact differentiation of the cubic polynomials fitted to the values
    for k in range(4):
        c = np.polyfit(xi, h0[:, k], 3)
        np.testing.assert_allclose(h1[:, k], np.polyval(np.polyder(c), xi), atol=1e-11)  # fit roundoff
        np.testing.assert_allclose(h2[:, k], np.polyval(np.polyder(c, 2), xi), atol=1e-10)
    # Gauss rule: 4 points integrate degree 7 exactly
    np.testing.assert_allclose(GAUSS_WEIGHTS @ GAUSS_POINTS**7, 1 / 8, rtol=1e-14)
    assert np.isclose(GAUSS_WEIGHTS.sum(), 1.0, rtol=1e-15)


def test_centerline_interpolates_nodes_and_tangents():
    rng = np.random.default_rng(2)
    qe = random_elements(rng, 4)
    e = element_vectors(qe).reshape(4, 4, 3)
    r_end = centerline(qe, L_EL, np.array([0.0, 1.0]))
    np.testing.assert_allclose(r_end[:, 0], e[:, 0], atol=1e-14)
    np.testing.assert_allclose(r_end[:, 1], e[:, 2], atol=1e-14)
    # r_ξ at the ends = l t (central differences, h = 1e-5: truncation ~1e-10 l)
    h = 1e-5
    dr = (centerline(qe, L_EL, np.array([h, 1 + h])) - centerline(qe, L_EL, np.array([-h, 1 - h]))) / (2 * h)
    np.testing.assert_allclose(dr[:, 0], L_EL * e[:, 1], atol=1e-9)
    np.testing.assert_allclose(dr[:, 1], L_EL * e[:, 3], atol=1e-9)
    # tangent definition t = (1 + eps) A(a) e1
    np.testing.assert_allclose(e[:, 1], (1 + qe[:, 7:8]) * axis_e1(qe[:, 3:7]), atol=1e-15)


def test_B_is_jacobian_of_element_vectors():
    rng = np.random.default_rng(3)
    qe = random_elements(rng, 6)
    # complex step is exact: agreement to roundoff
    np.testing.assert_allclose(element_B(qe), complex_step_jacobian(element_vectors, qe), atol=1e-14)


def test_B_null_direction_is_quaternion_scaling():
    """δt = 0 along (δa, δeps) = (a, -2(1+eps)) for unit a (model.md §2 note on the node mass)."""
    rng = np.random.default_rng(4)
    qe = random_elements(rng, 3)
    b = element_B(qe)
    for k in (0, 8):
        v = np.zeros((3, 16))
        v[:, k + 3 : k + 7] = qe[:, k + 3 : k + 7]
        v[:, k + 7] = -2.0 * (1.0 + qe[:, k + 7])
        np.testing.assert_allclose(np.einsum("nij,nj->ni", b, v), 0.0, atol=1e-14)


def test_gamma_is_velocity_derivative_of_B_dq():
    """γ = (∂(B(q) dq)/∂q) dq, by complex step along dq."""
    rng = np.random.default_rng(5)
    qe = random_elements(rng, 5)
    dq = rng.normal(size=(5, 16))
    ref = complex_step_directional(lambda q: np.einsum("nij,nj->ni", element_B(q), dq), qe, dq)
    np.testing.assert_allclose(element_gamma(qe, dq), ref, atol=1e-13 * np.abs(ref).max())  # exact; roundoff


# ----------------------------------------------------------------------------------------------
# strain energy and force
# ----------------------------------------------------------------------------------------------
def reference_energy(qe, length, section=SECTION):
    """Plain single-element re-implementation of the §6 energy with cmsr_fmu.rotations helpers
    (np.linalg.norm, atan2 with the hemisphere sign): independent of the module's kernels."""
    r_i, a_i, e_i, r_j, a_j, e_j = qe[0:3], qe[3:7], qe[7], qe[8:11], qe[11:15], qe[15]
    t_i, t_j = (1 + e_i) * axis_e1(a_i), (1 + e_j) * axis_e1(a_j)
    nodes = np.array([r_i, length * t_i, r_j, length * t_j])
    u = t_i / np.linalg.norm(t_i)
    w_ab, hol = 0.0, 0.0
    for xg, wg in zip(GAUSS_POINTS, GAUSS_WEIGHTS, strict=True):
        p = hermite_shape(np.array([xg]), 1)[0] @ nodes
        pp = hermite_shape(np.array([xg]), 2)[0] @ nodes
        rs, rss = p / length, pp / length**2
        eps = np.linalg.norm(rs) - 1
        kb2 = np.linalg.norm(np.cross(rs, rss)) ** 2 / np.linalg.norm(rs) ** 4
        w_ab += wg * length * 0.5 * (section.EA * eps**2 + section.EI * kb2)
        # Fuller: (u x t̂)·t̂_ξ / (1 + u·t̂), t̂_ξ by the quotient rule
        th = p / np.linalg.norm(p)
        th_xi = pp / np.linalg.norm(p) - p * (p @ pp) / np.linalg.norm(p) ** 3
        hol += wg * np.cross(u, th) @ th_xi / (1 + u @ th)
    s = np.sign(a_i @ a_j)
    q = quat_mul(quat_conj(a_i), s * a_j)
    theta = 2 * np.arctan2(q[1], q[0]) - hol
    return w_ab + 0.5 * section.GJ * theta**2 / length


def test_energy_matches_plain_reimplementation():
    rng = np.random.default_rng(6)
    qe = random_elements(rng, 6, bend=0.5)
    ref = np.array([reference_energy(q, L_EL) for q in qe])
    # same formulas, different operation order (and |c|² by Lagrange in neither): roundoff
    np.testing.assert_allclose(element_strain_energy(qe, L_EL, SECTION), ref, rtol=1e-11)


@pytest.mark.parametrize("bend, strain", [(0.05, 0.001), (0.3, 0.02), (0.8, 0.05)])
def test_force_is_minus_energy_gradient(bend, strain):
    """Analytic force = -(complex-step gradient of the energy); both are exact derivatives, so
    they agree to roundoff (1e-10 relative to the largest entry is ~6 orders of margin)."""
    rng = np.random.default_rng(7)
    lengths = rng.uniform(0.05, 0.2, size=8)
    qe = random_elements(rng, 8, length=lengths[:, None], bend=bend, strain=strain)
    force = element_elastic_force(qe, lengths, SECTION)
    grad = energy_gradient(qe, lengths)
    scale = np.abs(grad).max(axis=1, keepdims=True)
    assert np.all(np.abs(force + grad) <= 1e-10 * scale)


def test_force_with_per_element_section_and_broadcasting():
    rng = np.random.default_rng(8)
    qe = random_elements(rng, 6).reshape(2, 3, 16)
    lengths = np.array([0.1, 0.12, 0.15])
    ea, ei, gj = np.array([1e4, 2e4, 3e4]), np.array([1.0, 2.0, 3.0]), np.array([0.5, 1, 2])
    sec = BackboneSection(EA=ea, EI=ei, GJ=gj, rho_A=1.0, rho_Jp=0.0)
    f = element_elastic_force(qe, lengths, sec)
    u = element_strain_energy(qe, lengths, sec)
    k = element_stiffness(qe, lengths, sec)
    for i in range(2):
        for j in range(3):
            sj = BackboneSection(EA=sec.EA[j], EI=sec.EI[j], GJ=sec.GJ[j], rho_A=1.0, rho_Jp=0.0)
            one = qe[i, j][None]
            # same arithmetic on a different array shape: roundoff only
            np.testing.assert_allclose(
                f[i, j], element_elastic_force(one, lengths[j], sj)[0], rtol=1e-12, atol=1e-12
            )
            np.testing.assert_allclose(u[i, j], element_strain_energy(one, lengths[j], sj)[0], rtol=1e-12)
            np.testing.assert_allclose(
                k[i, j], element_stiffness(one, lengths[j], sj)[0], rtol=1e-11, atol=1e-9
            )


def test_kinematics_and_inertia_keep_any_batch_shape():
    """The system's complex steps call the kernels on batches of batches, (elements, perturbations,
    16): every kernel on a (2, 3) batch equals its per-element value."""
    rng = np.random.default_rng(21)
    qe = random_elements(rng, 6).reshape(2, 3, 16)
    dqe, ddqe = rng.normal(size=(2, 3, 16)), rng.normal(size=(2, 3, 16))
    xi = np.array([[0.1, 0.5], [0.7, 0.9]])
    batch = {"B": element_B(qe), "gamma": element_gamma(qe, dqe), "M": element_mass_matrix(qe, L_EL, SECTION),
             "inertia": element_inertia_force(qe, dqe, ddqe, L_EL, SECTION),
             "T": element_kinetic_energy(qe, dqe, L_EL, SECTION), "p": element_momentum(qe, dqe, L_EL, SECTION),
             "x": centerline(qe, L_EL, xi[0])}
    assert hermite_shape(xi, 1).shape == (2, 2, 4)
    np.testing.assert_allclose(hermite_shape(xi, 1)[1], hermite_shape(xi[1], 1), atol=1e-15)
    for i, j in np.ndindex(2, 3):
        one = qe[i, j][None]
        single = {"B": element_B(one), "gamma": element_gamma(one, dqe[i, j][None]),
                  "M": element_mass_matrix(one, L_EL, SECTION),
                  "inertia": element_inertia_force(one, dqe[i, j][None], ddqe[i, j][None], L_EL, SECTION),
                  "T": element_kinetic_energy(one, dqe[i, j][None], L_EL, SECTION),
                  "p": element_momentum(one, dqe[i, j][None], L_EL, SECTION), "x": centerline(one, L_EL, xi[0])}
        for name, value in single.items():  # element_momentum returns (linear, angular)
            for got, want in zip(_parts(batch[name]), _parts(value), strict=True):
                np.testing.assert_allclose(got[i, j], want[0], rtol=1e-12, atol=1e-12, err_msg=name)


def _parts(x) -> list:
    return list(x) if isinstance(x, tuple) else [x]


def test_hermite_shape_defaults_to_values_and_rejects_higher_derivatives():
    xi = np.linspace(0.0, 1.0, 5)
    np.testing.assert_array_equal(hermite_shape(xi), hermite_shape(xi, 0))
    with pytest.raises(ValueError, match=r"^derivative must be 0, 1 or 2$"):
        hermite_shape(xi, 3)


def test_stiffness_symmetric_and_consistent():
    rng = np.random.default_rng(9)
    qe = random_elements(rng, 6, bend=0.5)
    k = element_stiffness(qe, L_EL, SECTION)
    scale = np.abs(k).max(axis=(1, 2), keepdims=True)
    # Hessian of an energy: symmetric to roundoff (1e-9 asked; complex step gives ~1e-15)
    assert np.all(np.abs(k - np.swapaxes(k, 1, 2)) <= 1e-9 * scale)
    # the 13-column translation-reduced Jacobian equals the plain 16-column one (roundoff)
    k16 = -complex_step_jacobian(lambda x, l: element_elastic_force(x, l, SECTION), qe, np.full(6, L_EL))
    assert np.all(np.abs(k - k16) <= 1e-12 * scale)
    # and central finite differences of the force (h = 1e-6: truncation + cancellation ~1e-8)
    h = 1e-6

    def force(x):
        return element_elastic_force(x, L_EL, SECTION)

    fd = np.stack([-(force(qe + h * ek) - force(qe - h * ek)) / (2 * h) for ek in np.eye(16)], axis=-1)
    assert np.all(np.abs(k - fd) <= 1e-6 * scale)


def test_stiffness_rank_of_straight_element():
    """Straight unstrained element: null space = 6 rigid motions + 2 quaternion-scaling gauges,
    the other 8 (3 axial, 4 bending, 1 torsion) are stiff: 4-point Gauss leaves no spurious
    zero-energy mode (model.md §6)."""
    a = quat_from_rotvec(np.array([0.2, -0.4, 0.9]))
    qe = straight_element(a, np.array([0.3, -0.1, 0.2]))[None]
    lam = np.linalg.eigvalsh(element_stiffness(qe, L_EL, SECTION)[0])
    rel = np.abs(lam) / np.abs(lam).max()
    # zero modes: roundoff (~1e-15); smallest true mode ~GJ/(EA l²) ~ 1e-4 of the largest
    assert np.sum(rel < 1e-10) == 8
    assert np.sort(rel)[8] > 1e-6
    assert np.all(lam > -1e-10 * np.abs(lam).max())


# ----------------------------------------------------------------------------------------------
# invariance
# ----------------------------------------------------------------------------------------------
def test_rigid_motion_of_straight_element_is_strain_free():
    rng = np.random.default_rng(10)
    for _ in range(5):
        a = quat_from_rotvec(rng.normal(size=3) * 2)
        straight = straight_element(quat_from_rotvec(rng.normal(size=3)), rng.normal(size=3))
        qe = rigid_motion(straight, a, rng.normal(size=3))[None]
        u = element_strain_energy(qe, L_EL, SECTION)[0]
        f = element_elastic_force(qe, L_EL, SECTION)[0]
        # roundoff strains ~1e-16: U ~ EA l 1e-32, forces ~ EA 1e-16
        assert abs(u) < 1e-24 * SECTION.EA * L_EL
        assert np.abs(f).max() < 1e-12 * SECTION.EA


def test_rigid_motion_leaves_bent_element_energy_unchanged():
    rng = np.random.default_rng(11)
    qe = random_elements(rng, 6, bend=0.6)
    u0 = element_strain_energy(qe, L_EL, SECTION)
    for _ in range(3):
        moved = rigid_motion(qe, quat_from_rotvec(2 * rng.normal(size=3)), 10 * rng.normal(size=3))
        # invariant by construction; roundoff of the rotated coordinates (|r| ~ 10 m) only
        np.testing.assert_allclose(element_strain_energy(moved, L_EL, SECTION), u0, rtol=1e-9)


def test_element_forces_are_self_equilibrated():
    """Internal forces: zero net force and zero net moment Σ [r x f_r + ½ E(a) f_a] (the
    quaternion slots carry the moment ½ E(a) f_a since δa = ½ E(a)ᵀ δω), i.e. f is orthogonal
    to every infinitesimal rigid motion."""
    rng = np.random.default_rng(12)
    qe = random_elements(rng, 8, bend=0.6)
    f = element_elastic_force(qe, L_EL, SECTION)
    scale = np.abs(f).max(axis=1) * (1 + np.abs(qe).max(axis=1))
    net_force = f[:, 0:3] + f[:, 8:11]
    moment = np.zeros((8, 3))
    for k in (0, 8):
        e_mat = E_matrix(qe[:, k + 3 : k + 7])
        moment += cross(qe[:, k : k + 3], f[:, k : k + 3]) + 0.5 * np.einsum(
            "nij,nj->ni", e_mat, f[:, k + 3 : k + 7]
        )
    # cancellation of terms of size |f| |r|: roundoff
    assert np.all(np.abs(net_force) <= 1e-12 * scale[:, None])
    assert np.all(np.abs(moment) <= 1e-12 * scale[:, None])
    # the same through the energy: dU along an infinitesimal rigid rotation about a random axis
    w = rng.normal(size=3)
    dq = np.zeros_like(qe)
    for k in (0, 8):
        dq[:, k : k + 3] = cross(np.broadcast_to(w, (8, 3)), qe[:, k : k + 3])
        dq[:, k + 3 : k + 7] = 0.5 * quat_mul(np.concatenate([[0.0], w]), qe[:, k + 3 : k + 7])
    du = complex_step_directional(lambda x: element_strain_energy(x, L_EL, SECTION), qe, dq)
    assert np.all(np.abs(du) <= 1e-12 * scale * np.linalg.norm(w))


@pytest.mark.parametrize("node", [0, 1])
def test_quaternion_hemisphere_flip(node):
    rng = np.random.default_rng(13)
    qe = random_elements(rng, 6, bend=0.6)
    flipped = qe.copy()
    sl = slice(3 + 8 * node, 7 + 8 * node)
    flipped[:, sl] *= -1.0
    # the kernels are even in a (tangent) and use q1/q0 (sign-free): equal to roundoff
    u, u_flipped = element_strain_energy(qe, L_EL, SECTION), element_strain_energy(flipped, L_EL, SECTION)
    np.testing.assert_allclose(u_flipped, u, rtol=1e-14)
    f, ff = element_elastic_force(qe, L_EL, SECTION), element_elastic_force(flipped, L_EL, SECTION)
    back = ff.copy()
    back[:, sl] *= -1.0  # ∂U/∂(-a) = -∂U/∂a: map the flipped node's slots back
    np.testing.assert_allclose(back, f, rtol=1e-12, atol=1e-12 * np.abs(f).max())


# ----------------------------------------------------------------------------------------------
# exact states
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("eps", [-0.05, 0.001, 0.03, 0.2])
def test_uniform_stretch_is_exact(eps):
    """Hermite reproduces the uniformly stretched straight rod: U = ½ EA ε² l exactly."""
    a = quat_from_rotvec(np.array([0.3, 1.1, -0.7]))
    qe = straight_element(a, np.array([1.0, 2.0, 3.0]), eps=eps)[None]
    expected = 0.5 * SECTION.EA * eps**2 * L_EL
    # roundoff amplified by cancellation: r_j - r_i (|r| ≈ 3.7 m vs l = 0.125 m, ~1.5 digits)
    # and ε = |r'| - 1 (log10(1/ε) digits): measured 3e-12 at ε = 1e-3, 4e-14 otherwise
    np.testing.assert_allclose(element_strain_energy(qe, L_EL, SECTION), expected, rtol=1e-10)
    eps_g, kb2, kt = element_curvatures(qe, L_EL)
    np.testing.assert_allclose(eps_g, eps, atol=1e-14)
    # roundoff: r_ξξ ~ 1e-16 |r| / l² gives κ_b² ~ 1e-26 1/m² (vs 1/l² = 64); twist ~1e-15
    assert np.all(kb2 < 1e-20) and abs(kt[0]) < 1e-13


@pytest.mark.parametrize("phi", [1e-3, 0.4, 1.5, 3.0])
def test_pure_torsion_is_exact(phi):
    a = quat_from_rotvec(np.array([-0.5, 0.2, 0.4]))
    qe = straight_element(a, np.zeros(3))
    qe[11:15] = quat_mul(a, quat_from_rotvec(np.array([phi, 0.0, 0.0])))  # twist about e1
    expected = 0.5 * SECTION.GJ * phi**2 / L_EL
    # q1/q0 = tan(φ/2) and arctan: a few ulps
    np.testing.assert_allclose(element_strain_energy(qe[None], L_EL, SECTION), expected, rtol=1e-12)
    np.testing.assert_allclose(element_curvatures(qe[None], L_EL)[2], phi / L_EL, rtol=1e-12)


def convergence_slope(h, err):
    return np.polyfit(np.log(h), np.log(err), 1)[0]


def arc_element(kappa, length, a0):
    """Nodes on a circular arc of curvature κ and arc length l in the (d1, d2) plane of a0, with
    tangent-aligned frames parallel-transported along the arc (rotation about d3)."""
    angle = kappa * length
    local = np.array([np.sin(angle), 1 - np.cos(angle), 0.0]) / kappa
    a1 = quat_mul(a0, quat_from_rotvec(np.array([0.0, 0.0, angle])))
    r0 = np.array([0.4, -0.3, 0.2])
    return make_qe(r0, a0, 0.0, r0 + rotate(a0, local), a1, 0.0)


def test_circular_arc_bending_energy_converges_at_fourth_order():
    """U → ½ EI κ² l.  Cubic Hermite with exact nodal positions and unit tangents reproduces the
    circle to O((lκ)⁴) (optimal Bézier handle (4/3) tan(θ/4) vs θ/3), and the energy error of
    the 4-point rule follows at fourth order; the axial part is O((lκ)⁸)."""
    kappa = 2.0
    a0 = quat_from_rotvec(np.array([0.3, -0.2, 0.5]))
    lk = np.array([0.4, 0.2, 0.1, 0.05, 0.025])
    err = []
    for x in lk:
        length = x / kappa
        qe = arc_element(kappa, length, a0)[None]
        exact = 0.5 * SECTION.EI * kappa**2 * length
        err.append(abs(element_strain_energy(qe, length, SECTION)[0] / exact - 1))
        # planar bend with parallel-transported frames: no torsion (roundoff)
        assert abs(element_curvatures(qe, length)[2][0]) < 1e-12 * kappa
    slope = convergence_slope(lk, err)
    assert 3.8 < slope < 4.3, (slope, err)  # measured 4.03
    assert err[0] < 1e-4  # 22.9° per element: 3.9e-5


def helix_frame(s, radius, pitch, tau_m):
    """Helix r(s) = (R cos(s/c), R sin(s/c), b s/c), c = √(R² + b²), with the material frame
    [t, d1, d2] = Bishop (parallel-transported) frame rotated about t by τ_m s."""
    c = np.hypot(radius, pitch)
    th = s / c
    tg = pitch / c**2  # geometric torsion
    t = np.array([-radius * np.sin(th) / c, radius * np.cos(th) / c, pitch / c])
    nrm = np.array([-np.cos(th), -np.sin(th), 0.0])
    bnm = np.cross(t, nrm)
    ang = -tg * s  # Bishop: M1' ∥ t  <=>  angle' = -τ_g
    m1 = np.cos(ang) * nrm + np.sin(ang) * bnm
    m2 = np.cross(t, m1)
    d1 = np.cos(tau_m * s) * m1 + np.sin(tau_m * s) * m2
    pos = np.array([radius * np.cos(th), radius * np.sin(th), pitch * th])
    return pos, quat_from_matrix(np.stack([t, d1, np.cross(t, d1)], axis=-1))


def helix_element(s0, length, radius=0.3, pitch=0.1, tau_m=0.7):
    p0, a0 = helix_frame(s0, radius, pitch, tau_m)
    p1, a1 = helix_frame(s0 + length, radius, pitch, tau_m)
    if a0 @ a1 < 0:
        a1 = -a1
    return make_qe(p0, a0, 0.0, p1, a1, 0.0)


def simple_twist_measure(qe, length):
    """Gauss average of e1·2G(â)â' on the normalized linear quaternion interpolation."""
    ai, aj = qe[3:7], qe[11:15]
    out = 0.0
    for xg, wg in zip(GAUSS_POINTS, GAUSS_WEIGHTS, strict=True):
        ah = (1 - xg) * ai + xg * aj
        nrm = np.linalg.norm(ah)
        dah = (aj - ai) / nrm - ah * (ah @ (aj - ai)) / nrm**3
        out += wg * 2 * (G_matrix(ah / nrm) @ dah)[0] / length
    return out


def test_helix_torsion_converges_at_fourth_order():
    """κ_t of a helix element with material twist rate τ_m relative to the Bishop frame
    → τ_m at fourth order (model.md §6); the simple e1·2G(â)â' measure only at second."""
    radius, pitch, tau_m = 0.3, 0.1, 0.7  # κ = 3 1/m, τ_g = 1 1/m
    lengths = np.array([0.4, 0.2, 0.1, 0.05, 0.025])
    err, err_simple = [], []
    for length in lengths:
        qe = helix_element(0.37, length, radius, pitch, tau_m)
        err.append(abs(element_curvatures(qe[None], length)[2][0] - tau_m))
        err_simple.append(abs(simple_twist_measure(qe, length) - tau_m))
    slope, slope_simple = convergence_slope(lengths, err), convergence_slope(lengths, err_simple)
    assert 3.8 < slope < 4.3, (slope, err)  # measured 3.98
    assert 1.8 < slope_simple < 2.3, (slope_simple, err_simple)  # measured 2.01
    assert err[1] < 1e-3 * tau_m and err_simple[1] > 20 * err[1]  # at l = 0.2 m: 2.8e-4 vs 1.3e-2 relative


def test_helix_bending_curvature_converges():
    """κ_b at the Gauss points of a helix element → κ = R/(R² + b²)."""
    radius, pitch = 0.3, 0.1
    kappa = radius / (radius**2 + pitch**2)
    lengths = np.array([0.2, 0.1, 0.05, 0.025])
    err = [
        np.abs(np.sqrt(element_curvatures(helix_element(0.1, h)[None], h)[1][0]) - kappa).max()
        for h in lengths
    ]
    # pointwise curvature of the cubic Hermite: second order
    assert 1.9 < convergence_slope(lengths, err) < 2.2


# ----------------------------------------------------------------------------------------------
# inertia
# ----------------------------------------------------------------------------------------------
def test_mass_matrix_transverse_block_is_classical():
    length = 0.37
    m = element_mass_matrix_constant(length, SECTION)
    idx = [1, 4, 7, 10]  # y components of [r_i, t_i, r_j, t_j]
    ll = length
    classical = (
        SECTION.rho_A
        * length
        / 420
        * np.array(
            [
                [156, 22 * ll, 54, -13 * ll],
                [22 * ll, 4 * ll**2, 13 * ll, -3 * ll**2],
                [54, 13 * ll, 156, -22 * ll],
                [-13 * ll, -3 * ll**2, -22 * ll, 4 * ll**2],
            ]
        )
    )
    # Gauss is exact for the degree-6 integrand: roundoff
    np.testing.assert_allclose(m[np.ix_(idx, idx)], classical, rtol=1e-13, atol=1e-16)
    # no coupling between components
    np.testing.assert_allclose(m[np.ix_([0, 3, 6, 9], idx)], 0.0, atol=1e-16)
    # a rigid translation v (de = [v, 0, v, 0]) carries the element mass ρA l
    v = np.array([0.3, -1.2, 0.7])
    de = np.concatenate([v, np.zeros(3), v, np.zeros(3)])
    np.testing.assert_allclose(de @ m @ de, SECTION.rho_A * length * (v @ v), rtol=1e-13)


def test_mass_matrix_is_Bt_Me_B():
    rng = np.random.default_rng(14)
    qe = random_elements(rng, 5)
    lengths = rng.uniform(0.05, 0.2, 5)
    b = element_B(qe)
    ref = np.swapaxes(b, 1, 2) @ element_mass_matrix_constant(lengths, SECTION) @ b
    mm = element_mass_matrix(qe, lengths, SECTION)
    np.testing.assert_allclose(mm, ref, atol=1e-14 * np.abs(ref).max())  # different assembly: roundoff
    np.testing.assert_allclose(mm, np.swapaxes(mm, 1, 2), atol=1e-16)
    # per node, the tangent t(a, eps) ignores the quaternion-scaling gauge (a, -2(1+eps)) (model.md
    # §2) and the twist δa = a ⊗ [0, e1] (twist inertia is lumped by the system, not here): rank 12
    assert np.linalg.matrix_rank(mm[0], tol=1e-12 * np.abs(mm[0]).max()) == 12
    for k in (0, 8):
        a, eps = qe[:, k + 3 : k + 7], qe[:, k + 7]
        for da, deps in ((a, -2.0 * (1.0 + eps)), (quat_mul(a, np.array([0.0, 1.0, 0.0, 0.0])), 0.0 * eps)):
            v = np.zeros((5, 16))
            v[:, k + 3 : k + 7], v[:, k + 7] = da, deps
            np.testing.assert_allclose(np.einsum("nij,nj->ni", mm, v), 0.0, atol=1e-15)


def test_inertia_force_at_rest_is_M_ddq():
    rng = np.random.default_rng(15)
    qe = random_elements(rng, 5)
    ddq = rng.normal(size=(5, 16))
    ref = np.einsum("nij,nj->ni", element_mass_matrix(qe, L_EL, SECTION), ddq)
    got = element_inertia_force(qe, np.zeros_like(qe), ddq, L_EL, SECTION)
    np.testing.assert_allclose(got, ref, atol=1e-13 * np.abs(ref).max())


def test_inertia_force_is_lagrangian():
    """Bᵀ M_e (B ddq + γ) = d/dt(∂T/∂dq) - ∂T/∂q, with ∂T/∂dq = M(q) dq, its time derivative
    M ddq + (∂(M dq)/∂q) dq and ∂T/∂q all by complex step (exact)."""
    rng = np.random.default_rng(16)
    qe = random_elements(rng, 4)
    dq, ddq = rng.normal(size=(4, 16)), rng.normal(size=(4, 16))

    def m_dq(q):
        return np.einsum("...ij,...j->...i", element_mass_matrix(q, L_EL, SECTION), dq)

    def kinetic(q, v):
        return element_kinetic_energy(q, v, L_EL, SECTION)[..., None]

    m_ddq = np.einsum("nij,nj->ni", element_mass_matrix(qe, L_EL, SECTION), ddq)
    d_dt = m_ddq + complex_step_directional(m_dq, qe, dq)
    dt_dq = complex_step_jacobian(kinetic, qe, dq)[:, 0]
    ref = d_dt - dt_dq
    got = element_inertia_force(qe, dq, ddq, L_EL, SECTION)
    np.testing.assert_allclose(got, ref, atol=1e-12 * np.abs(ref).max())


def test_kinetic_energy_and_momentum_by_brute_force_quadrature():
    """Against Simpson on 4001 points of the centerline and its velocity ṙ(ξ) = d/dt r(q(t), ξ)
    (complex step of `centerline` along dq: independent of B, γ and M_e)."""
    rng = np.random.default_rng(17)
    n = 3
    qe = random_elements(rng, n, bend=0.6)
    dq = rng.normal(size=(n, 16))
    lengths = np.array([0.1, 0.15, 0.3])
    xi = np.linspace(0.0, 1.0, 4001)
    r = centerline(qe, lengths, xi)  # (n, n_xi, 3)
    v = complex_step_directional(lambda q: centerline(q, lengths, xi), qe, dq)
    w = SECTION.rho_A * lengths[:, None]
    t_ref = 0.5 * w[:, 0] * simpson(np.sum(v * v, axis=-1), x=xi, axis=-1)
    lin_ref = w * simpson(v, x=xi, axis=1)
    ang_ref = w * simpson(np.cross(r, v), x=xi, axis=1)
    lin, ang = element_momentum(qe, dq, lengths, SECTION)
    # Simpson error ~ h⁴ f⁽⁴⁾/180 with h = 2.5e-4: < 1e-13 relative; 1e-10 leaves margin
    np.testing.assert_allclose(element_kinetic_energy(qe, dq, lengths, SECTION), t_ref, rtol=1e-10)
    np.testing.assert_allclose(lin, lin_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ang, ang_ref, rtol=1e-10, atol=1e-12)
    # T = ½ dqᵀ M dq with the generalized mass matrix (same quadratic form)
    mm = element_mass_matrix(qe, lengths, SECTION)
    np.testing.assert_allclose(0.5 * np.einsum("ni,nij,nj->n", dq, mm, dq), t_ref, rtol=1e-10)
