"""Tests of the ACM plate element, clamped-plate modes and array modal integrals (model.md §5)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize
from numpy.polynomial import legendre
from scipy.spatial.transform import Rotation

from cmsr_fmu.plate import (
    PlateModes,
    acm_element_matrices,
    array_inertia,
    assemble_plate,
    clamped_dofs,
    clamped_plate_modes,
    plate_mesh,
)

E_AL, RHO_AL = 70e9, 2700.0


def _plate(length, width, thickness, poisson, n_span, n_chord, n_modes):
    return clamped_plate_modes(
        length=length,
        width=width,
        thickness=thickness,
        density=RHO_AL,
        modulus=E_AL,
        poisson=poisson,
        n_span=n_span,
        n_chord=n_chord,
        n_modes=n_modes,
    )


def _matrices(modes: PlateModes):
    return assemble_plate(
        length=modes.length,
        width=modes.width,
        thickness=modes.thickness,
        density=modes.density,
        modulus=modes.modulus,
        poisson=modes.poisson,
        n_span=modes.n_span,
        n_chord=modes.n_chord,
    )


def _nodal_field(nodes, w, dwdx, dwdy):
    """Nodal DOF vector [w, θx = ∂w/∂y, θy = -∂w/∂x] of a field given by callables of (x, y)."""
    x, y = nodes[:, 0], nodes[:, 1]
    return np.column_stack([w(x, y), dwdy(x, y), -dwdx(x, y)]).ravel()


def _linear_field(nodes, c0, cx, cy):
    """Nodal vector of the linear field c0 + cx x + cy y (represented exactly by the ACM element)."""
    return _nodal_field(
        nodes,
        lambda x, y: c0 + cx * x + cy * y,
        lambda x, y: cx + 0 * x,
        lambda x, y: cy + 0 * x,
    )


# ----------------------------------------------------------------------------------------------
# Independent references
# ----------------------------------------------------------------------------------------------


def _cantilever_beta_l(n: int) -> np.ndarray:
    """Roots of cos(βL) cosh(βL) = -1 (Euler-Bernoulli cantilever), to machine precision."""

    def f(b):
        return np.cos(b) * np.cosh(b) + 1.0

    return np.array(
        [scipy.optimize.brentq(f, (k + 0.5) * np.pi - 1.0, (k + 0.5) * np.pi + 1.0) for k in range(n)]
    )


def _ritz_cantilever_plate(poisson: float, p: int = 20) -> np.ndarray:
    """λ² = ω a² sqrt(ρt/D) of the square cantilever plate by a global polynomial Ritz method.

    Trial functions x² P_i(2x-1) P_j(2y) (Legendre, conforming, satisfy w = w_x = 0 at x = 0)
    on x ∈ [0, 1], y ∈ [-1/2, 1/2]: an upper bound converging from above; independent of the FE
    code.  p = 20 agrees with p = 24 to 1e-5 relative for the first five values.
    """
    g, wg = legendre.leggauss(p + 8)
    xq, wx = 0.5 * (g + 1.0), 0.5 * wg
    yq, wy = 0.5 * g, 0.5 * wg
    eye = np.eye(p)
    P = np.array([legendre.legval(2 * xq - 1, c) for c in eye])
    dP = np.array([2 * legendre.legval(2 * xq - 1, legendre.legder(c)) for c in eye])
    ddP = np.array([4 * legendre.legval(2 * xq - 1, legendre.legder(c, 2)) for c in eye])
    X = [xq**2 * P, 2 * xq * P + xq**2 * dP, 2 * P + 4 * xq * dP + xq**2 * ddP]
    Y = [
        np.array([legendre.legval(2 * yq, c) for c in eye]),
        np.array([2 * legendre.legval(2 * yq, legendre.legder(c)) for c in eye]),
        np.array([4 * legendre.legval(2 * yq, legendre.legder(c, 2)) for c in eye]),
    ]

    def integ(a, b, c, d):  # ∫ (a_i b_j)(c_k d_l) dA as a (p², p²) matrix
        ax = np.einsum("iq,kq,q->ik", a, c, wx)
        ay = np.einsum("jq,lq,q->jl", b, d, wy)
        return np.einsum("ik,jl->ijkl", ax, ay).reshape(p * p, p * p)

    M = integ(X[0], Y[0], X[0], Y[0])
    kxy = integ(X[2], Y[0], X[0], Y[2])
    K = (
        integ(X[2], Y[0], X[2], Y[0])
        + integ(X[0], Y[2], X[0], Y[2])
        + poisson * (kxy + kxy.T)
        + 2 * (1 - poisson) * integ(X[1], Y[1], X[1], Y[1])
    )
    lam = scipy.linalg.eigh(K, M, eigvals_only=True, subset_by_index=[0, 4])
    return np.sqrt(lam)


# ----------------------------------------------------------------------------------------------
# Element
# ----------------------------------------------------------------------------------------------


def test_element_rigid_modes_and_symmetry():
    Ke, Me = acm_element_matrices(0.3, 0.2, thickness=0.01, density=RHO_AL, modulus=E_AL, poisson=0.3)
    np.testing.assert_allclose(Ke, Ke.T, atol=0)
    ev = np.linalg.eigvalsh(Ke)
    # exactly three rigid modes (w = 1, x, y); round-off relative to the largest eigenvalue
    assert np.sum(np.abs(ev) < 1e-10 * ev.max()) == 3
    assert ev.min() > -1e-10 * ev.max()
    assert np.linalg.eigvalsh(Me).min() > 0
    # element mass: ρ t (2a)(2b) seen by the rigid translation
    u1 = np.tile([1.0, 0.0, 0.0], 4)
    assert u1 @ Me @ u1 == pytest.approx(RHO_AL * 0.01 * 0.6 * 0.4, rel=1e-13)


@pytest.mark.parametrize(
    "field, energy_density",
    [
        # (w, w_x, w_y), strain energy per area 1/2 D [(w_xx + w_yy)² - 2(1-ν)(w_xx w_yy - w_xy²)]
        ((lambda x, y: x**2, lambda x, y: 2 * x, lambda x, y: 0 * x), lambda D, nu: 0.5 * D * 4),
        ((lambda x, y: y**2, lambda x, y: 0 * x, lambda x, y: 2 * y), lambda D, nu: 0.5 * D * 4),
        ((lambda x, y: x * y, lambda x, y: y, lambda x, y: x), lambda D, nu: 0.5 * D * 2 * (1 - nu)),
        (
            (lambda x, y: x**2 + y**2, lambda x, y: 2 * x, lambda x, y: 2 * y),
            lambda D, nu: 0.5 * D * (16 - 2 * (1 - nu) * 4),
        ),
    ],
)
def test_patch_constant_curvature(field, energy_density):
    """Constant-curvature fields are represented exactly: strain energy = analytic (round-off only)."""
    L, W, t, nu = 1.3, 0.7, 0.01, 0.3
    K, _ = assemble_plate(
        length=L, width=W, thickness=t, density=RHO_AL, modulus=E_AL, poisson=nu, n_span=5, n_chord=3
    )
    nodes, _ = plate_mesh(L, W, 5, 3)
    d = _nodal_field(nodes, *field)
    D = E_AL * t**3 / (12 * (1 - nu**2))
    assert 0.5 * d @ K @ d == pytest.approx(energy_density(D, nu) * L * W, rel=1e-11)


# the ACM element's polynomial space: x^i y^j for these (i, j)
ACM_SPACE = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3), (3, 1), (1, 3)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_element_energies_are_exact_on_its_polynomial_space(seed):
    """For any w in the element's 12-term space (x³y and xy³ included), the element matrices give
    its exact bending energy 1/2 ∫ D [w_xx² + w_yy² + 2ν w_xx w_yy + 2(1-ν) w_xy²] dA and kinetic
    form 1/2 ρ t ∫ w² dA; reference: numpy's polynomial derivatives and a 6-point Gauss rule
    (exact for these degrees); tolerance: round-off."""
    from numpy.polynomial import polynomial as poly

    a, b, t, nu = 0.3, 0.2, 0.01, 0.3
    rng = np.random.default_rng(seed)
    C = np.zeros((4, 4))
    for i, j in ACM_SPACE:
        C[i, j] = rng.normal()
    def field(dx, dy):  # ∂^(dx+dy) w / ∂x^dx ∂y^dy as a function of (x, y)
        coefficients = poly.polyder(poly.polyder(C, dx, axis=0), dy, axis=1)
        return lambda x, y: poly.polyval2d(x, y, coefficients)

    w, w_x, w_y, w_xx, w_yy, w_xy = (field(*d) for d in ((0, 0), (1, 0), (0, 1), (2, 0), (0, 2), (1, 1)))
    corners = [(-a, -b), (a, -b), (a, b), (-a, b)]  # element node order; dofs [w, θx = w_y, θy = -w_x]
    d = np.array([[w(x, y), w_y(x, y), -w_x(x, y)] for x, y in corners]).ravel()
    g, wg = legendre.leggauss(6)
    X, Y = np.meshgrid(a * g, b * g, indexing="ij")
    dA = np.outer(wg, wg) * a * b
    D = E_AL * t**3 / (12 * (1 - nu**2))
    bending = 0.5 * D * np.sum(dA * (w_xx(X, Y) ** 2 + w_yy(X, Y) ** 2 + 2 * nu * w_xx(X, Y) * w_yy(X, Y)
                                     + 2 * (1 - nu) * w_xy(X, Y) ** 2))
    kinetic = 0.5 * RHO_AL * t * np.sum(dA * w(X, Y) ** 2)
    Ke, Me = acm_element_matrices(a, b, thickness=t, density=RHO_AL, modulus=E_AL, poisson=nu)
    assert 0.5 * d @ Ke @ d == pytest.approx(bending, rel=1e-11)
    assert 0.5 * d @ Me @ d == pytest.approx(kinetic, rel=1e-11)


def test_shape_functions_reproduce_cubics():
    """Interpolating any complete cubic (in the ACM space) from its nodal [w, w_y, -w_x] is exact.

    Checks the shape functions and the DOF sign convention θx = ∂w/∂y, θy = -∂w/∂x together;
    tolerance: round-off.
    """
    L, W, ns, nc = 2.0, 0.8, 4, 3
    nodes, _ = plate_mesh(L, W, ns, nc)
    c = np.array([0.3, -1.1, 0.7, 0.4, 1.3, -0.6, 0.25, -0.8, 0.55, 0.9])

    def w(x, y):
        return (
            c[0]
            + c[1] * x
            + c[2] * y
            + c[3] * x * x
            + c[4] * x * y
            + c[5] * y * y
            + c[6] * x**3
            + c[7] * x * x * y
            + c[8] * x * y * y
            + c[9] * y**3
        )

    def wx(x, y):
        return c[1] + 2 * c[3] * x + c[4] * y + 3 * c[6] * x * x + 2 * c[7] * x * y + c[8] * y * y

    def wy(x, y):
        return c[2] + c[4] * x + 2 * c[5] * y + c[7] * x * x + 2 * c[8] * x * y + 3 * c[9] * y * y

    shapes = _nodal_field(nodes, w, wx, wy)[:, None]
    modes = PlateModes(np.ones(1), L, W, 0.01, RHO_AL, E_AL, 0.3, ns, nc, shapes)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, L, 200), rng.uniform(-W / 2, W / 2, 200)])
    pts = np.vstack([pts, nodes, modes.edge_points(), [[0.5, 0.0], [L, W / 2 - 0.1]]])  # incl. boundaries
    np.testing.assert_allclose(modes.deflection(pts)[:, 0], w(pts[:, 0], pts[:, 1]), atol=1e-12)
    with pytest.raises(ValueError):
        modes.deflection([[L + 0.01, 0.0]])


# ----------------------------------------------------------------------------------------------
# Frequencies
# ----------------------------------------------------------------------------------------------

LEISSA_CFFF_SQUARE = np.array([3.492, 8.525, 21.43, 27.33, 31.11])  # Barton/Leissa, ν = 0.3


def test_square_cantilever_plate_frequencies():
    a, t, nu = 1.0, 0.01, 0.3
    modes = _plate(a, a, t, nu, 20, 20, 5)
    D = E_AL * t**3 / (12 * (1 - nu**2))
    lam2 = modes.frequencies * a**2 * np.sqrt(RHO_AL * t / D)
    # Leissa's table (36-term beam-function Ritz, itself an upper bound ~0.5 % high): brief's 1 %.
    np.testing.assert_allclose(lam2, LEISSA_CFFF_SQUARE, rtol=1e-2)
    # Converged polynomial Ritz (reference error ~1e-5): 20x20 ACM discretization error is
    # <= 5.5e-4 (mode 3, O(h²)); 1e-3 leaves a 2x margin.
    np.testing.assert_allclose(lam2, _ritz_cantilever_plate(nu), rtol=1e-3)


@pytest.mark.parametrize("n_chord", [1, 2])
def test_narrow_plate_vs_euler_bernoulli(n_chord):
    """L/W = 20, ν = 0: plate bending stiffness per width equals the beam's EI/W."""
    L, W, t = 1.0, 0.05, 0.002
    modes = _plate(L, W, t, 0.0, 20, n_chord, 3)
    EI, rhoA = E_AL * W * t**3 / 12, RHO_AL * W * t
    bl = _cantilever_beta_l(2)
    np.testing.assert_allclose(bl, [1.8751, 4.6941], atol=1e-4)  # the values model.md quotes
    ref = bl**2 * np.sqrt(EI / (rhoA * L**4))
    # 0.5 % from the brief; measured errors are < 1e-5 (the element reduces to a Hermite beam)
    np.testing.assert_allclose(modes.frequencies[:2], ref, rtol=5e-3)
    np.testing.assert_allclose(modes.frequencies[:2], ref, rtol=5e-5)


def test_narrow_plate_poisson_between_beam_and_strip():
    """ν = 0.3: free long edges let the plate bend anticlastically, so ω1 lies between the beam (E)
    and the plate strip (E/(1-ν²), +4.8 %), close to the beam (measured +0.42 %)."""
    L, W, t, nu = 1.0, 0.05, 0.002, 0.3
    modes = _plate(L, W, t, nu, 20, 2, 1)
    beam = _cantilever_beta_l(1)[0] ** 2 * np.sqrt(E_AL * t**2 / (12 * RHO_AL * L**4))
    err = modes.frequencies[0] / beam - 1
    assert 0.0 < err < 0.01


def test_convergence_first_frequency():
    # Narrow plate vs the exact beam: Hermite-cubic h⁴ convergence (measured slope 3.3 -> 4.2).
    L, W, t = 1.0, 0.05, 0.002
    exact = _cantilever_beta_l(1)[0] ** 2 * np.sqrt(E_AL * t**2 / (12 * RHO_AL * L**4))
    ns = np.array([1, 2, 4, 8])
    err = np.array([abs(_plate(L, W, t, 0.0, n, 1, 1).frequencies[0] / exact - 1) for n in ns])
    assert np.all(np.diff(err) < 0)
    slope = -np.polyfit(np.log(ns), np.log(err), 1)[0]
    assert slope > 3.5
    # Square plate (ν = 0.3) vs converged Ritz, on meshes where the error (1e-3..1e-4) dwarfs the
    # reference's 1e-5: ACM converges at least like h² (measured slope ≈ 3.5).
    a = 1.0
    D = E_AL * t**3 / (12 * (1 - 0.3**2))
    ref = _ritz_cantilever_plate(0.3)[0]
    ns = np.array([2, 3, 4, 6])
    lam = (
        np.array([_plate(a, a, t, 0.3, n, n, 1).frequencies[0] for n in ns]) * a**2 * np.sqrt(RHO_AL * t / D)
    )
    err = np.abs(lam / ref - 1)
    assert np.all(np.diff(err) < 0)
    assert -np.polyfit(np.log(ns), np.log(err), 1)[0] > 2.0


# ----------------------------------------------------------------------------------------------
# Mode shapes
# ----------------------------------------------------------------------------------------------


def test_mass_normalization_and_nodal_deflection():
    modes = _plate(1.2, 0.6, 0.005, 0.3, 8, 4, 6)
    K, M = _matrices(modes)
    phi = modes.shapes
    np.testing.assert_allclose(phi.T @ M @ phi, np.eye(6), atol=1e-10)
    # K entries are ~1e4 larger than M's: round-off relative to the largest ω²
    np.testing.assert_allclose(
        phi.T @ K @ phi, np.diag(modes.frequencies**2), atol=1e-11 * modes.frequencies[-1] ** 2
    )
    assert np.all(phi[clamped_dofs(8, 4)] == 0)
    np.testing.assert_allclose(modes.deflection(modes.nodes), phi[0::3], atol=1e-12)
    assert modes.deflection(modes.edge_points()).shape == (3, 6)
    np.testing.assert_allclose(modes.edge_points(), [[1.2, 0.0], [1.2, -0.3], [1.2, 0.3]])


def test_sign_convention():
    modes = _plate(1.0, 1.0, 0.01, 0.3, 8, 8, 3)
    mid, lo, hi = modes.deflection(modes.edge_points())  # rows: points, columns: modes
    # mode 1 bending (symmetric), mode 2 torsion (antisymmetric: mid ≈ 0), mode 3 symmetric
    assert mid[0] > 0 and mid[2] > 0
    assert abs(mid[1]) < 1e-8 * abs(hi[1]) and hi[1] > 0 and lo[1] < 0
    np.testing.assert_allclose(lo[[0, 2]], hi[[0, 2]], rtol=1e-8)
    np.testing.assert_allclose(lo[1], -hi[1], rtol=1e-8)


# ----------------------------------------------------------------------------------------------
# Modal integrals (model.md §5 item 3)
# ----------------------------------------------------------------------------------------------


def _fe_integrals(modes, mount, span, normal):
    """Rigid and modal integrals computed from the FE mass matrix alone: ∫ f g dm = u_fᵀ M u_g for
    fields f, g linear in (x, y), which the element represents exactly."""
    _, M = _matrices(modes)
    nodes = modes.nodes
    chord = np.cross(normal, span)
    u_one = _linear_field(nodes, 1.0, 0.0, 0.0)
    # base-frame coordinate k of ρ = mount + x span + y chord
    u_rho = [_linear_field(nodes, mount[k], span[k], chord[k]) for k in range(3)]
    rxn = [np.cross(mount, normal), np.cross(span, normal), np.cross(chord, normal)]
    u_rxn = [_linear_field(nodes, rxn[0][k], rxn[1][k], rxn[2][k]) for k in range(3)]
    m = u_one @ M @ u_one
    S = np.array([u @ M @ u_one for u in u_rho])
    second = np.array([[u @ M @ v for v in u_rho] for u in u_rho])
    inertia = np.trace(second) * np.eye(3) - second
    P = np.outer(normal, u_one @ M @ modes.shapes)
    H = np.array([u @ M @ modes.shapes for u in u_rxn])
    return m, S, inertia, P, H


def test_array_inertia_against_fe_mass_matrix():
    modes = _plate(1.5, 0.8, 0.004, 0.3, 6, 4, 5)
    mount, span, normal = np.array([0.4, -0.7, 0.2]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    ai = array_inertia(modes, mount=mount, span=span, normal=normal)
    m, S, inertia, P, H = _fe_integrals(modes, mount, span, normal)
    assert ai.mass == pytest.approx(RHO_AL * 0.004 * 1.5 * 0.8, rel=1e-14)
    # all identities exact (polynomial fields, exact Gauss quadrature): round-off tolerances
    assert ai.mass == pytest.approx(m, rel=1e-12)
    np.testing.assert_allclose(ai.first_moment, S, rtol=1e-12, atol=1e-12 * m)
    np.testing.assert_allclose(ai.inertia, inertia, rtol=1e-12, atol=1e-12 * m)
    np.testing.assert_allclose(ai.P, P, atol=1e-12 * np.sqrt(m))
    np.testing.assert_allclose(ai.H, H, atol=1e-12 * np.sqrt(m))
    np.testing.assert_allclose(ai.stiffness, modes.frequencies**2, rtol=1e-15)
    np.testing.assert_allclose(ai.inertia, ai.inertia.T, atol=0)


def test_effective_mass_completeness():
    """Over ALL modes of a coarse mesh, Σ_j (∫φ_j dm)² = bᵀ M_ff⁻¹ b with b = (M_p u_1)_free, u_1 the
    nodal vector of w = 1 (Φ Φᵀ = M_ff⁻¹ for the complete mass-normalized basis); round-off
    tolerance.  It is the M-norm² of the projection of w = 1 onto the clamped space, so it stays
    below the plate mass and tends to it under refinement (L² completeness)."""
    totals = []
    for ns, nc in [(2, 1), (4, 2), (8, 2)]:
        n_free = 3 * ns * (nc + 1)
        modes = _plate(1.0, 0.5, 0.003, 0.3, ns, nc, n_free)
        ai = array_inertia(modes, mount=np.zeros(3), span=np.array([1.0, 0, 0]), normal=np.array([0, 0, 1.0]))
        _, M = _matrices(modes)
        free = np.setdiff1d(np.arange(M.shape[0]), clamped_dofs(ns, nc))
        b = (M @ _linear_field(modes.nodes, 1.0, 0.0, 0.0))[free]
        total = np.sum(ai.P[2] ** 2)
        assert total == pytest.approx(b @ np.linalg.solve(M[np.ix_(free, free)], b), rel=1e-10)
        totals.append(total / ai.mass)
    assert np.all(np.diff(totals) > 0) and totals[-1] < 1.0
    assert 1.0 - totals[-1] < 0.5 * (1.0 - totals[0])


def test_effective_mass_fraction_vs_euler_bernoulli():
    """Narrow plate: (∫φ_j dm)² / m equals the cantilever's (∫φ dx)² / (L ∫φ² dx)."""
    L, W, t = 1.0, 0.05, 0.002
    modes = _plate(L, W, t, 0.0, 20, 2, 2)
    ai = array_inertia(modes, mount=np.zeros(3), span=np.array([1.0, 0, 0]), normal=np.array([0, 0, 1.0]))
    frac = ai.P[2] ** 2 / ai.mass
    ref = []
    for bl in _cantilever_beta_l(2):
        sig = (np.cosh(bl) + np.cos(bl)) / (np.sinh(bl) + np.sin(bl))

        def phi(x, bl=bl, sig=sig):
            return np.cosh(bl * x) - np.cos(bl * x) - sig * (np.sinh(bl * x) - np.sin(bl * x))

        i1 = scipy.integrate.quad(phi, 0, 1, epsabs=1e-13)[0]
        i2 = scipy.integrate.quad(lambda x: phi(x) ** 2, 0, 1, epsabs=1e-13)[0]
        ref.append(i1**2 / i2)
    np.testing.assert_allclose(ref[0], 0.6131, atol=1e-4)
    # brief: 1 %; measured agreement < 1e-6 at 20x2 elements (mode shapes converge like h⁴), 1e-4 is safe
    np.testing.assert_allclose(frac, ref, rtol=1e-4)


def test_rotated_mount_transforms_covariantly():
    modes = _plate(1.2, 0.5, 0.003, 0.3, 6, 2, 4)
    mount, span, normal = np.array([0.3, 0.5, -0.2]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    R = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    a = array_inertia(modes, mount=mount, span=span, normal=normal)
    b = array_inertia(modes, mount=R @ mount, span=R @ span, normal=R @ normal)
    tol = 1e-12 * a.mass
    np.testing.assert_allclose(b.first_moment, R @ a.first_moment, atol=tol)
    np.testing.assert_allclose(b.inertia, R @ a.inertia @ R.T, atol=tol)
    np.testing.assert_allclose(b.P, R @ a.P, atol=tol)
    np.testing.assert_allclose(b.H, R @ a.H, atol=tol)


def test_mirrored_arrays_on_opposite_sides():
    """Span +y at mount (0, d, 0) vs span -y at (0, -d, 0), normal +z: 180° about z maps one to the
    other, H = [d q0 + qx, qy, 0] and [-(d q0 + qx), -qy, 0] by hand (chord = z x span)."""
    d = 0.8
    modes = _plate(2.0, 0.6, 0.003, 0.3, 8, 2, 4)
    z = np.array([0.0, 0.0, 1.0])
    a = array_inertia(modes, mount=np.array([0, d, 0.0]), span=np.array([0, 1.0, 0]), normal=z)
    b = array_inertia(modes, mount=np.array([0, -d, 0.0]), span=np.array([0, -1.0, 0]), normal=z)
    # independent modal integrals from the FE mass matrix: q0 = ∫φ dm, qx = ∫xφ dm, qy = ∫yφ dm
    _, M = _matrices(modes)
    nodes = modes.nodes
    q0, qx, qy = (_linear_field(nodes, *c) @ M @ modes.shapes for c in [(1, 0, 0), (0, 1, 0), (0, 0, 1)])
    tol = 1e-12 * np.sqrt(a.mass)
    np.testing.assert_allclose(a.H, np.array([d * q0 + qx, qy, 0 * q0]), atol=tol)
    np.testing.assert_allclose(b.H, -np.array([d * q0 + qx, qy, 0 * q0]) * [[1], [1], [-1]], atol=tol)
    np.testing.assert_allclose(a.P, b.P, atol=tol)
    np.testing.assert_allclose(a.P, np.outer(z, q0), atol=tol)
    np.testing.assert_allclose(a.first_moment, a.mass * np.array([0, d + 1.0, 0]), rtol=1e-13)
    np.testing.assert_allclose(b.first_moment, -a.first_moment, rtol=1e-13)


# ----------------------------------------------------------------------------------------------
# Conventions and input checks (found by mutation testing, docs/testing.md)
# ----------------------------------------------------------------------------------------------


def test_sign_rule_of_every_mode_and_read_only_results():
    # PlateModes' sign: w(L, 0) > 0; for a mode that vanishes there (chord-antisymmetric),
    # w(L, +W/2) > 0
    modes = _plate(1.0, 1.0, 0.01, 0.3, 8, 8, 6)
    mid, _, corner = modes.deflection(modes.edge_points())
    symmetric = np.abs(mid) > 1e-6 * np.abs(modes.shapes[0::3]).max(axis=0)
    assert np.all(mid[symmetric] > 0) and np.all(corner[~symmetric] > 0)
    assert np.any(symmetric & (corner < 0))  # a mode whose corner moves against the middle: the rule matters
    assert not modes.shapes.flags.writeable and not modes.frequencies.flags.writeable


def test_frequencies_scale_with_the_square_root_of_the_modulus():
    # K ∝ E and M does not depend on E: ω ∝ √E exactly, also for modes far below 1 rad/s
    kwargs = dict(length=1.2, width=0.6, thickness=0.005, density=RHO_AL, poisson=0.3, n_span=4, n_chord=2,
                  n_modes=3)
    stiff = clamped_plate_modes(modulus=E_AL, **kwargs)
    soft = clamped_plate_modes(modulus=E_AL * 1e-10, **kwargs)
    assert soft.frequencies[0] < 1e-2
    np.testing.assert_allclose(soft.frequencies, 1e-5 * stiff.frequencies, rtol=1e-9)


@pytest.mark.parametrize(("n_span", "n_chord", "n_modes", "words"), [
    (0, 2, 1, r"^n_span and n_chord must be >= 1$"),
    (2, 0, 1, r"^n_span and n_chord must be >= 1$"),
    (2, 2, 0, r"^n_modes must be in \[1, 18\]$"),  # 3 DOFs x 2 x 3 free nodes
    (2, 2, 19, r"^n_modes must be in \[1, 18\]$"),
])
def test_mesh_and_mode_counts_are_checked(n_span, n_chord, n_modes, words):
    with pytest.raises(ValueError, match=words):
        _plate(1.0, 0.5, 0.01, 0.3, n_span, n_chord, n_modes)


def test_points_within_the_tolerance_band_snap_to_the_boundary():
    L, W = 1.2, 0.6
    modes = _plate(L, W, 0.005, 0.3, 8, 4, 4)
    tol = 1e-9 * max(L, W)  # _locate's band: points this close outside count as on the boundary
    on = np.array([[0.0, 0.1], [L, 0.0], [0.5, -W / 2], [0.5, W / 2], [L, W / 2]])
    near = on + 0.9 * tol * np.array([[-1, 0], [1, 0], [0, -1], [0, 1], [1, 1]])
    np.testing.assert_allclose(modes.deflection(near), modes.deflection(on), rtol=1e-12, atol=1e-14)
    for point in ([L + 3 * tol, 0.0], [-3 * tol, 0.0], [0.5, W / 2 + 3 * tol], [0.5, -W / 2 - 3 * tol]):
        with pytest.raises(ValueError, match=r"^point outside the plate \[0, length\] x \[-width/2, width/2\]$"):
            modes.deflection([point])


@pytest.mark.parametrize(("span", "normal"), [
    ((1.1, 0.0, 0.0), (0.0, 0.0, 1.0)),  # span not unit
    ((1.0, 0.0, 0.0), (0.0, 0.0, 1.1)),  # normal not unit
    ((1.0, 0.0, 0.0), (0.1, 0.0, np.sqrt(0.99))),  # unit, not orthogonal
])
def test_array_axes_must_be_orthonormal(span, normal):
    modes = _plate(1.0, 0.5, 0.01, 0.3, 2, 2, 2)
    with pytest.raises(ValueError, match=r"^span and normal must be orthonormal$"):
        array_inertia(modes, mount=np.zeros(3), span=np.array(span), normal=np.array(normal))


def test_array_inertia_carries_the_modal_frequencies():
    modes = _plate(1.0, 0.5, 0.01, 0.3, 4, 2, 3)
    ai = array_inertia(modes, mount=np.zeros(3), span=np.array([0.0, 1.0, 0.0]), normal=np.array([0.0, 0.0, 1.0]))
    np.testing.assert_array_equal(ai.frequencies, modes.frequencies)
    np.testing.assert_array_equal(ai.stiffness, modes.frequencies**2)
