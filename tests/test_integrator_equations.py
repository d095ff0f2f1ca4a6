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
mass metric, ``M v̇0 + Φ_qᵀ λ0 = -r(q0, v0, 0)``, ``Φ_q v̇0 = -(Φ_q v)_q v0``.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from cmsr_fmu.integrator import GAParameters, GeneralizedAlpha

M_P, LEN, GRAV, DAMPING = 1.3, 0.8, 9.81, 0.4


class DampedPendulum:
    """Point mass on a massless rod with a linear damper, Cartesian coordinates, Φ = x² + y² - L²;
    input ``u``: a horizontal force."""

    n_q, n_c = 2, 1

    def residual(self, q, v, dv, u):
        return M_P * dv + DAMPING * v - np.array([u, -M_P * GRAV])

    def constraint(self, q):
        return np.array([q @ q - LEN**2])

    def constraint_jacobian(self, q):
        return sp.csr_matrix(2.0 * q[None, :])

    def constraint_terms(self, q):
        return self.constraint(q), self.constraint_jacobian(q)

    def iteration_matrices(self, q, v, dv, lam, u):
        eye = sp.identity(2, format="csr")
        return eye * M_P, eye * DAMPING, eye * 2.0 * lam[0]

    def constraint_velocity_jacobian(self, q, v):
        return sp.csr_matrix(2.0 * v[None, :])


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
