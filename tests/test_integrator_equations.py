"""One generalized-α step against the equations that define it (model.md §10), on a damped
Cartesian pendulum with a horizontal load: the returned state must satisfy them, to the Newton
tolerance, whatever the implementation does to get there.

The equations (Arnold & Brüls 2007, in the stabilized index-2 form of Arnold, Brüls & Cardona
2015, with Chung & Hulbert's coefficients):

    v+ = v + h (1 - γ) a + h γ a+,
    (1 - α_m) a+ + α_m a = (1 - α_f) v̇+ + α_f v̇,
    q+ = q + h v + h² (1/2 - β) a + h² β a+ + Φ_q(q+)ᵀ μ+,
    r(q+, v+, v̇+) + Φ_q(q+)ᵀ λ+ = 0,   Φ(q+) = 0,   Φ_q(q+) v+ = 0,

and the consistent start: ``v0`` the projection of the given velocity onto ``Φ_q v = 0`` in the
mass metric, ``M v̇0 + Φ_qᵀ λ0 = -r(q0, v0, 0)``, ``Φ_q v̇0 = -(Φ_q v)_q v0``.  Also: the restart
after a load jump tends to the consistent accelerations (first order in h), and the momentum
projection keeps a free rigid triangle's momentum exact (conserved, or p0 + F t under a constant
force).
"""

import numpy as np
import pytest
import scipy.sparse as sp

from cmsr_fmu.integrator import Elimination, GAParameters, GeneralizedAlpha, _newton_matrix

from .test_integrator import GRAV, LEN, M_P, Pendulum
from .test_system_lagrangian import derivative

DAMPING = 0.4


class DampedPendulum(Pendulum):
    """test_integrator's Cartesian pendulum (Φ = x² + y² - L², input ``u``: a horizontal force) with
    a linear damper ``DAMPING v`` on the mass."""

    def residual(self, q, v, dv, u):
        return super().residual(q, v, dv, u) + DAMPING * v

    def iteration_matrices(self, q, v, dv, lam, u):
        M, _, K = super().iteration_matrices(q, v, dv, lam, u)
        return M, sp.identity(2, format="csr") * DAMPING, K


@pytest.mark.parametrize(("rho_inf", "alpha_m", "alpha_f", "gamma", "beta"), [
    (1.0, 0.5, 0.5, 0.5, 0.25),  # the trapezoidal rule
    (0.5, 0.0, 1.0 / 3.0, 5.0 / 6.0, 4.0 / 9.0),
    (0.0, -1.0, 0.0, 1.5, 1.0),
])
def test_coefficients_are_chung_hulberts(rho_inf, alpha_m, alpha_f, gamma, beta):
    p = GAParameters(rho_inf)
    assert (p.alpha_m, p.alpha_f, p.gamma, p.beta) == pytest.approx((alpha_m, alpha_f, gamma, beta), abs=1e-15)


def test_initial_state_is_consistent():
    system = DampedPendulum()
    ga = GeneralizedAlpha(system, rho_inf=0.8, tolerance=1e-13, max_iterations=30)
    q0 = LEN * np.array([np.sin(0.7), -np.cos(0.7)])
    given = np.array([1.0, 0.4])  # not tangent to the circle
    st = ga.initial_state(0.0, q0, given, 2.0)
    n = q0 / LEN
    assert st.v @ n == pytest.approx(0.0, abs=1e-14)  # Φ_q v0 = 0
    # the mass metric is a multiple of the identity: the projection removes the normal part
    np.testing.assert_allclose(st.v, given - (given @ n) * n, rtol=0, atol=1e-14)
    J = 2.0 * q0
    np.testing.assert_allclose(system.residual(q0, st.v, st.dv, 2.0) + J * st.lam[0], 0.0, atol=1e-12)
    assert J @ st.dv == pytest.approx(-2.0 * st.v @ st.v, abs=1e-12)  # Φ_q v̇ = -(Φ_q v)_q v
    np.testing.assert_array_equal(st.a, st.dv)


@pytest.mark.parametrize("rho_inf", [0.0, 0.6, 1.0])
def test_each_step_satisfies_the_scheme(rho_inf):
    system = DampedPendulum()
    ga = GeneralizedAlpha(system, rho_inf=rho_inf, tolerance=1e-13, max_iterations=30)
    p = ga.par
    h, u = 0.01, 2.0
    st = ga.initial_state(0.0, LEN * np.array([np.sin(1.0), -np.cos(1.0)]), np.zeros(2), u)
    for k in range(1, 21):
        new = ga.step(st, h, u, t_new=k * h)
        assert new.t == k * h
        np.testing.assert_allclose(new.v, st.v + h * (1 - p.gamma) * st.a + h * p.gamma * new.a, rtol=0, atol=1e-12)
        np.testing.assert_allclose((1 - p.alpha_m) * new.a + p.alpha_m * st.a,
                                   (1 - p.alpha_f) * new.dv + p.alpha_f * st.dv, rtol=0, atol=1e-9)
        J = 2.0 * new.q
        # the position update up to the GGL correction Φ_q(q+)ᵀ μ+ (along J), which is O(h³)
        gap = new.q - (st.q + h * st.v + h * h * (0.5 - p.beta) * st.a + h * h * p.beta * new.a)
        mu = gap @ J / (J @ J)
        np.testing.assert_allclose(gap, mu * J, rtol=0, atol=1e-12)
        assert abs(mu) * np.linalg.norm(J) < 10 * h**3
        scale = M_P * GRAV
        np.testing.assert_allclose(system.residual(new.q, new.v, new.dv, u) + J * new.lam[0], 0.0,
                                   atol=1e-6 * scale)
        assert abs(system.constraint(new.q)[0]) < 1e-12
        assert abs(J @ new.v) < 1e-10
        assert ga.last_info.iterations >= 1  # the stop rule: the last correction below the tolerance (|q| < 1 m)
        assert ga.last_info.correction <= ga.tolerance * max(1.0, np.abs(new.q).max())
        st = new


def test_a_load_jump_restarts_with_the_consistent_accelerations():
    # GeneralizedAlpha.restart: for a mode the step resolves, the shifted accelerations tend to the
    # consistent ones of the new load on the constraint manifold; the step's matrix holds the damping
    # as γ h C next to M, so they differ by O(h C / M), and by O(β h² K / M)
    system = DampedPendulum()
    q0 = LEN * np.array([np.sin(0.7), -np.cos(0.7)])
    errors = []
    for h in (1e-4, 1e-5):
        ga = GeneralizedAlpha(system, rho_inf=0.6, tolerance=1e-13, max_iterations=30)
        st = ga.initial_state(0.0, q0, 0.5 * np.array([np.cos(0.7), np.sin(0.7)]), 0.0)
        assert ga.restart(st, 0.0, 0.0, h) is st  # no jump: the same state
        jumped = ga.restart(st, 0.0, 2.0, h)
        consistent = ga.initial_state(0.0, st.q, st.v, 2.0)
        assert jumped.q is st.q and jumped.v is st.v and jumped.t == st.t
        np.testing.assert_allclose(jumped.a - st.a, jumped.dv - st.dv, rtol=0, atol=1e-12)  # a shifts with dv
        error = np.abs(jumped.dv - consistent.dv).max() / np.abs(consistent.dv).max()
        assert error < h * DAMPING / M_P
        np.testing.assert_allclose(jumped.lam, consistent.lam, rtol=h * DAMPING / M_P)
        errors.append(error)
    assert 8 < errors[0] / errors[1] < 12  # first order in h


MASSES = np.array([1.5, 0.5, 0.9])
PAIRS = ((0, 1), (1, 2), (2, 0))


class Triangle:
    """Three point masses held by three massless rods, free in space (a rigid body with a regular
    locked inertia), with the momentum protocol (rigid motions, momentum, external rate); input
    ``u``: a force (3,) on the first mass."""

    n_q, n_c = 9, 3
    masses = np.repeat(MASSES, 3)

    def __init__(self, q0):
        self.lengths2 = np.array([np.sum((q0[3 * i:3 * i + 3] - q0[3 * j:3 * j + 3]) ** 2) for i, j in PAIRS])

    def residual(self, q, v, dv, u):
        return self.masses * dv - np.concatenate([u, np.zeros(6)])

    def constraint(self, q):
        x = q.reshape(3, 3)
        return np.array([np.sum((x[i] - x[j]) ** 2) for i, j in PAIRS]) - self.lengths2

    def _rows(self, x):
        J = np.zeros((3, 9))
        for r, (i, j) in enumerate(PAIRS):
            J[r, 3 * i:3 * i + 3], J[r, 3 * j:3 * j + 3] = 2 * (x[i] - x[j]), -2 * (x[i] - x[j])
        return J

    def constraint_jacobian(self, q):
        return sp.csr_matrix(self._rows(q.reshape(3, 3)))

    def constraint_terms(self, q):
        return self.constraint(q), self.constraint_jacobian(q)

    def iteration_matrices(self, q, v, dv, lam, u):
        K = np.zeros((9, 9))
        for r, (i, j) in enumerate(PAIRS):  # ∂(Φ_qᵀ λ)/∂q of λ_r |x_i - x_j|²
            for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
                K[3 * a:3 * a + 3, 3 * b:3 * b + 3] += sign * 2.0 * lam[r] * np.eye(3)
        return sp.diags(self.masses, format="csr"), sp.csr_matrix((9, 9)), sp.csr_matrix(K)

    def constraint_velocity_jacobian(self, q, v):
        return sp.csr_matrix(self._rows(v.reshape(3, 3)))  # Φ_q is linear in q

    def rigid_velocity_basis(self, q):
        basis = np.zeros((9, 6))
        for k in range(3):
            x, y, z = q[3 * k:3 * k + 3]
            basis[3 * k:3 * k + 3, :3] = np.eye(3)
            basis[3 * k:3 * k + 3, 3:] = -np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])  # δΩ x r
        return basis

    def momentum_vector(self, q, v):
        p = (self.masses * v).reshape(v.shape[:-1] + (3, 3))
        return np.concatenate([p.sum(-2), np.cross(q.reshape(3, 3), p).sum(-2)], axis=-1)

    def external_momentum_rate(self, q, u):
        return np.concatenate([u, np.cross(q[:3], u)])


def test_the_momentum_projection_keeps_momentum_exact():
    # free: linear and angular momentum conserved to round-off; under a constant force F on one mass
    # the linear momentum is p0 + F t exactly (the recurrences integrate a constant rate exactly)
    q0 = np.array([0.1, 0.2, 0.3, 0.8, 0.2, 0.3, 0.3, 0.7, 0.1])
    v0 = np.array([0.3, 1.0, -0.2, -0.1, -1.5, 0.8, 0.5, 0.2, -0.4])
    system = Triangle(q0)
    for force in (np.zeros(3), np.array([0.4, -0.2, 0.1])):
        ga = GeneralizedAlpha(system, rho_inf=0.8, tolerance=1e-12, max_iterations=30)
        st = ga.initial_state(0.0, q0, v0, force)
        p0 = system.momentum_vector(st.q, st.v)
        h = 0.01
        for k in range(1, 51):
            st = ga.step(st, h, force, t_new=k * h)
            p = system.momentum_vector(st.q, st.v)
            np.testing.assert_allclose(p[:3], p0[:3] + force * st.t, rtol=0, atol=1e-13)
            if not force.any():
                np.testing.assert_allclose(p[3:], p0[3:], rtol=0, atol=1e-13)
            assert np.abs(system.constraint(st.q)).max() < 1e-10
            assert np.abs(system.constraint_jacobian(st.q) @ st.v).max() < 1e-9


def assert_newton_matrix_is_the_step_jacobian(s, ga, st, h, u, newton_matrix, seed=7):
    """The iteration matrix ``newton_matrix(q, v, dv, lam, coefficients) -> (S, D)`` of a step of ``h``
    from ``st`` is the Jacobian of the step's scaled GGL equations in ``x = [q, β h² λ, μ, w]``
    (integrator.py's module docstring), with ``a+ = (q - q̂ - w)/(β h²)``, ``v+ = v̂ + γ h a+`` and
    ``(1 - α_f) v̇+ = (1 - α_m) a+ + α_m a - α_f v̇``::

        F = [β h² r(q, v+, v̇+) + Φ_q(q)ᵀ β h² λ,  Φ(q),  Φ_q(q) v+ / γ',  w - Φ_q(q)ᵀ μ],

    at ``μ = 0``, where the curvature term ``∂(Φ_qᵀ μ)/∂q`` the matrix leaves out vanishes; ``D`` is
    its damping-mass block ``∂F_1/∂q - β h² ∂(r + Φ_qᵀ λ)/∂q``.  Central differences of the
    system's residual and constraints, at an iterate off the predictor and off the manifold."""
    p = ga.par
    n_q, n_c = s.n_q, s.n_c
    bh2, gamma_p = p.beta * h * h, p.gamma / (p.beta * h)
    q_hat = st.q + h * st.v + h * h * (0.5 - p.beta) * st.a
    v_hat = st.v + h * (1.0 - p.gamma) * st.a

    def velocities(q, w):
        a1 = (q - q_hat - w) / bh2
        dv = ((1.0 - p.alpha_m) * a1 + p.alpha_m * st.a - p.alpha_f * st.dv) / (1.0 - p.alpha_f)
        return v_hat + h * p.gamma * a1, dv

    def equations(x):
        q, scaled_lam, mu, w = np.split(x, np.cumsum([n_q, n_c, n_c]))
        v, dv = velocities(q, w)
        Pq = s.constraint_jacobian(q)
        return np.concatenate([bh2 * s.residual(q, v, dv, u) + Pq.T @ scaled_lam, s.constraint(q),
                               Pq @ v / gamma_p, w - Pq.T @ mu])

    rng = np.random.default_rng(seed)
    q = st.q + 1e-4 * np.abs(st.q).max() * rng.standard_normal(n_q)
    lam = st.lam + np.abs(st.lam).max() * rng.standard_normal(n_c)
    v, dv = velocities(q, np.zeros(n_q))
    coefficients = ((1.0 - p.alpha_m) / (1.0 - p.alpha_f), p.gamma * h, bh2, gamma_p)
    S, damping_mass = newton_matrix(q, v, dv, lam, coefficients)
    reference = derivative(equations, np.concatenate([q, bh2 * lam, np.zeros(n_c), np.zeros(n_q)]), 1e-7)
    # central differences of step 1e-7 on entries up to ~1e3: truncation ~1e-11, round-off ~1e-8
    scale = np.abs(reference).max()
    err = np.abs(S.toarray() - reference).max()
    assert err <= 1e-7 * scale, f"Newton matrix vs ∂F/∂x: {err:.3e} (scale {scale:.3e})"
    block = reference[:n_q, :n_q] - bh2 * derivative(lambda y: s.residual(y, v, dv, u)
                                                     + s.constraint_jacobian(y).T @ lam, q, 1e-7)
    np.testing.assert_allclose(damping_mass.toarray(), block, rtol=0, atol=1e-7 * scale)


def test_pendulum_newton_matrix_is_the_jacobian_of_the_step_equations():
    # the sparse-matrix form of the Newton matrix, for systems without local blocks
    system = DampedPendulum()
    ga = GeneralizedAlpha(system, rho_inf=0.6, tolerance=1e-13, max_iterations=30)
    u = 2.0
    st = ga.step(ga.initial_state(0.0, LEN * np.array([np.sin(1.0), -np.cos(1.0)]), np.array([0.3, 0.2]), u), 0.01, u)
    assert_newton_matrix_is_the_step_jacobian(
        system, ga, st, 0.01, u,
        lambda q, v, dv, lam, coefficients: _newton_matrix(
            *system.iteration_matrices(q, v, dv, lam, u), system.constraint_jacobian(q),
            system.constraint_velocity_jacobian(q, v), *coefficients))


def test_eliminating_w_gives_the_schur_complement_and_the_same_solution():
    """integrator.Elimination: ``S = [[A, B], [C, I]]`` over ``[x, w]`` reduces to ``A - B C`` over
    ``x``, which solves the same system when the ``w`` rows' right-hand side is zero (as in every
    Newton iteration).  A hand-checked 3 x 3 case with a stored zero, and the pendulum's own
    Newton matrix against dense algebra (exact products of two entries, summed in another order:
    1e-14 of the largest entry)."""
    # [[-, 0, 1], [0, 3, 0], [4, -, 1]] with a stored zero at (1, 0) (part of the pattern, not
    # structural) and nothing stored at (0, 0): that entry of A - B C is the product alone
    rows, cols = [1, 2, 1, 0, 2], [0, 0, 1, 2, 2]
    S = sp.csc_matrix(([0.0, 4.0, 3.0, 1.0, 1.0], (rows, cols)), shape=(3, 3))
    assert S.nnz == 5
    plan = Elimination(S, 2)
    reduced = plan.reduced(S)
    np.testing.assert_array_equal(reduced.toarray(), [[-1.0 * 4.0, 0.0], [0.0, 3.0]])
    assert sorted(zip(*reduced.nonzero(), strict=True)) == [(0, 0), (1, 1)] and reduced.nnz == 3
    structural = S.data != 0.0
    np.testing.assert_array_equal(plan.reduced_structure(structural), reduced.data != 0.0)
    # the product (0, 2) x (2, 0) is structural only if both of its factors are
    structural[S.indptr[2]] = False  # the entry (0, 2) of B
    assert plan.reduced_structure(structural).tolist() == [False, False, True]

    system = DampedPendulum()
    ga = GeneralizedAlpha(system, rho_inf=0.6, tolerance=1e-13, max_iterations=30)
    u, h = 2.0, 0.01
    st = ga.step(ga.initial_state(0.0, LEN * np.array([np.sin(1.0), -np.cos(1.0)]), np.array([0.3, 0.2]), u), h, u)
    p = ga.par
    S, _ = _newton_matrix(*system.iteration_matrices(st.q, st.v, st.dv, st.lam, u), system.constraint_jacobian(st.q),
                          system.constraint_velocity_jacobian(st.q, st.v), (1.0 - p.alpha_m) / (1.0 - p.alpha_f),
                          p.gamma * h, p.beta * h * h, p.gamma / (p.beta * h))
    S = sp.csc_matrix(S)
    m = system.n_q + 2 * system.n_c
    dense = S.toarray()
    reduced = Elimination(S, m).reduced(S).toarray()
    schur = dense[:m, :m] - dense[:m, m:] @ dense[m:, :m]
    assert np.abs(reduced - schur).max() <= 1e-14 * np.abs(dense).max()
    b = np.concatenate([np.random.default_rng(3).standard_normal(m), np.zeros(system.n_q)])
    np.testing.assert_allclose(np.linalg.solve(reduced, b[:m]), np.linalg.solve(dense, b)[:m], rtol=1e-10)
    with pytest.raises(ValueError, match="w block must be the identity"):
        Elimination(sp.csc_matrix(2.0 * S.toarray()), m)
