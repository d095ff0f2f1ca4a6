"""Generalized-α alone on the index-3 Cartesian pendulum (model.md §10).

Reference: the pendulum angle ODE θ'' = -(g/L) sin θ solved by scipy's DOP853 to 1e-13, from
which x, y and the multiplier λ = m (L θ'² + g cos θ) / (2 L) follow exactly.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.integrate import solve_ivp

from cmsr_fmu.integrator import GeneralizedAlpha, NewtonDivergence

M_P, LEN, GRAV = 1.3, 0.8, 9.81


class Pendulum:
    """Point mass on a massless rod, Cartesian coordinates, Φ = x² + y² - L²."""

    n_q, n_c = 2, 1

    def residual(self, q, v, dv, u):
        return M_P * dv - np.array([0.0, -M_P * GRAV]) - u * np.array([1.0, 0.0])

    def constraint(self, q):
        return np.array([q @ q - LEN**2])

    def constraint_jacobian(self, q):
        return sp.csr_matrix(2.0 * q[None, :])

    def constraint_terms(self, q):
        return self.constraint(q), self.constraint_jacobian(q)

    def iteration_matrices(self, q, v, dv, lam, u):
        return (sp.identity(2, format="csr") * M_P, sp.csr_matrix((2, 2)),
                sp.identity(2, format="csr") * 2.0 * lam[0])

    def constraint_velocity_jacobian(self, q, v):
        return sp.csr_matrix(2.0 * v[None, :])


def reference(t_end, theta0=1.0):
    sol = solve_ivp(lambda t, y: [y[1], -GRAV / LEN * np.sin(y[0])], (0, t_end), [theta0, 0.0],
                    method="DOP853", rtol=1e-13, atol=1e-13)
    th, om = sol.y[:, -1]
    q = LEN * np.array([np.sin(th), -np.cos(th)])
    lam = M_P * (LEN * om**2 + GRAV * np.cos(th)) / (2 * LEN)
    return q, lam


def run(h, t_end, rho_inf, theta0=1.0):
    ga = GeneralizedAlpha(Pendulum(), rho_inf=rho_inf, tolerance=1e-13, max_iterations=30)
    q0 = LEN * np.array([np.sin(theta0), -np.cos(theta0)])
    st = ga.initial_state(0.0, q0, np.zeros(2), 0.0)
    n = round(t_end / h)
    for k in range(1, n + 1):
        st = ga.step(st, h, 0.0, t_new=k * h)
    return st


@pytest.mark.parametrize("rho_inf", [0.0, 0.3, 0.6, 0.9, 1.0])
def test_second_order_in_q_and_lambda(rho_inf):
    # Arnold & Brüls (2007) prove global order 2 in q, v and λ; the log-log slope of the error
    # over h = 8..1 ms must be 2 within 0.2 (asymptotic regime, 4 points).
    t_end = 1.0
    q_ref, lam_ref = reference(t_end)
    hs = np.array([0.004, 0.002, 0.001, 0.0005])
    eq, el = [], []
    for h in hs:
        st = run(h, t_end, rho_inf)
        eq.append(np.linalg.norm(st.q - q_ref))
        el.append(abs(st.lam[0] - lam_ref))
    slope_q = np.polyfit(np.log(hs), np.log(eq), 1)[0]
    slope_l = np.polyfit(np.log(hs), np.log(el), 1)[0]
    assert slope_q == pytest.approx(2.0, abs=0.2), (eq, slope_q)
    assert slope_l == pytest.approx(2.0, abs=0.2), (el, slope_l)
    assert eq[-1] < 1e-4 * LEN


def test_constraint_satisfied_to_tolerance():
    st = run(0.01, 2.0, 0.9)
    assert abs(st.q @ st.q - LEN**2) < 1e-12


def test_constraints_hold_at_the_returned_iterate_under_a_loose_position_tolerance():
    # With a position tolerance of 1e-6 the stale-matrix iteration would stop with the rod
    # length off by ~5e-7; the step must go on until the constraint holds to
    # ``constraint_tolerance`` at the iterate it returns, and report that residual.
    ga = GeneralizedAlpha(Pendulum(), rho_inf=0.9, tolerance=1e-6, max_iterations=30)
    st = ga.initial_state(0.0, LEN * np.array([np.sin(1.0), -np.cos(1.0)]), np.zeros(2), 0.0)
    for k in range(1, 401):
        st = ga.step(st, 0.01, 0.0, t_new=k * 0.01)
        phi = abs(st.q @ st.q - LEN**2)
        assert phi <= GeneralizedAlpha.constraint_tolerance
        assert ga.last_info.constraint_residual == phi


def test_energy_bounded_without_numerical_damping():
    # ρ∞ = 1 is energy-conserving to O(h²) without drift: check the oscillation stays small.
    ga = GeneralizedAlpha(Pendulum(), rho_inf=1.0, tolerance=1e-13, max_iterations=30)
    q0 = LEN * np.array([np.sin(1.0), -np.cos(1.0)])
    st = ga.initial_state(0.0, q0, np.zeros(2), 0.0)
    e0 = M_P * GRAV * q0[1]
    err = []
    for k in range(1, 2001):
        st = ga.step(st, 0.005, 0.0, t_new=k * 0.005)
        err.append(0.5 * M_P * st.v @ st.v + M_P * GRAV * st.q[1] - e0)
    err = np.abs(err) / abs(e0)
    assert err.max() < 1e-3
    assert err[-500:].max() < 2 * err[:500].max() + 1e-12  # bounded, no trend


def test_divergence_leaves_state_and_names_time():
    ga = GeneralizedAlpha(Pendulum(), rho_inf=0.9, tolerance=1e-14, max_iterations=2)
    q0 = LEN * np.array([np.sin(1.0), -np.cos(1.0)])
    st = ga.initial_state(0.0, q0, np.zeros(2), 0.0)
    before = (st.q.copy(), st.v.copy(), st.lam.copy())
    with pytest.raises(NewtonDivergence, match=r"t = 0\.5 s at iteration 2"):
        ga.step(st, 0.5, 1e6)
    assert np.array_equal(st.q, before[0]) and np.array_equal(st.v, before[1])
    assert np.array_equal(st.lam, before[2])


def test_consistent_initial_velocity_projection():
    ga = GeneralizedAlpha(Pendulum(), rho_inf=0.9, tolerance=1e-12, max_iterations=30)
    q0 = np.array([0.0, -LEN])
    st = ga.initial_state(0.0, q0, np.array([1.0, 0.7]), 0.0)
    assert np.allclose(st.v, [1.0, 0.0])  # radial part removed in the (isotropic) mass metric
    assert st.lam[0] == pytest.approx(M_P * (1.0 / LEN + GRAV) / (2 * LEN), rel=1e-12)


def pendulum_with_step_force(h, force, restart):
    """From rest at θ0 = 1, a horizontal force ``force`` held from t = 0 on (a step at t0)."""
    ga = GeneralizedAlpha(Pendulum(), rho_inf=0.9, tolerance=1e-14, max_iterations=30)
    st = ga.initial_state(0.0, LEN * np.array([np.sin(1.0), -np.cos(1.0)]), np.zeros(2), 0.0)
    if restart:
        st = ga.restart(st, 0.0, force, h)
    for k in range(1, round(1.0 / h) + 1):
        st = ga.step(st, h, force, t_new=k * h)
    return st.q


def test_a_load_step_keeps_second_order_with_the_restart():
    # A held input that jumps is a step in the load.  Reference: θ'' = -(g/L) sin θ + F cos θ/(m L)
    # from t = 0.  With the restart (accelerations shifted by the jump) the error falls 4x per
    # halving; without it the α_f-weighted old acceleration applies the load late: first order.
    force = 3.0
    sol = solve_ivp(lambda t, y: [y[1], -GRAV / LEN * np.sin(y[0]) + force * np.cos(y[0]) / (M_P * LEN)],
                    (0, 1.0), [1.0, 0.0], method="DOP853", rtol=1e-13, atol=1e-13)
    q_ref = LEN * np.array([np.sin(sol.y[0, -1]), -np.cos(sol.y[0, -1])])
    hs = [0.004, 0.002, 0.001]
    for restart, order in ((True, 2.0), (False, 1.0)):
        errors = [np.linalg.norm(pendulum_with_step_force(h, force, restart) - q_ref) for h in hs]
        assert np.polyfit(np.log(hs), np.log(errors), 1)[0] == pytest.approx(order, abs=0.15), (restart, errors)
