"""How a generalized-α step fails (integrator.py, docs/solver.md): every failure is a
NewtonDivergence naming the step's time, the iteration and the reason, and the caller's state
is untouched.  On test_integrator's Cartesian pendulum, made singular or fed non-finite inputs
where a case needs it.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from cmsr_fmu.integrator import GAState, GeneralizedAlpha, NewtonDivergence

from .test_integrator import LEN, Pendulum

Q0 = LEN * np.array([np.sin(1.0), -np.cos(1.0)])


class MasslessPendulum(Pendulum):
    """No mass at the end of the rod: the mass matrix, and at λ = 0 the whole iteration matrix
    but for the constraint rows, is zero."""

    def residual(self, q, v, dv, u):
        return -u * np.array([1.0, 0.0])

    def iteration_matrices(self, q, v, dv, lam, u):
        zero = sp.csr_matrix((2, 2))
        return zero, zero, sp.identity(2, format="csr") * 2.0 * lam[0]


def resting(ga, q=Q0):
    return ga.initial_state(0.0, q, np.zeros(2), 0.0)


def test_a_step_size_must_be_positive_and_finite():
    ga = GeneralizedAlpha(Pendulum(), rho_inf=0.9, tolerance=1e-12, max_iterations=30)
    st = resting(ga)
    for h in (0.0, -1e-3, np.nan, np.inf):
        with pytest.raises(ValueError, match=f"step size must be positive and finite, got {h!r}"):
            ga.step(st, h, 0.0)
    assert ga.step(st, 0.01, 0.0).t == 0.01  # without t_new: t + h
    assert ga.step(st, 0.01, 0.0, t_new=0.25).t == 0.25


def test_non_finite_inputs_name_the_step_and_the_first_iteration():
    ga = GeneralizedAlpha(Pendulum(), rho_inf=0.9, tolerance=1e-12, max_iterations=30)
    st = resting(ga)
    with pytest.raises(NewtonDivergence) as info:
        ga.step(st, 0.01, np.nan, t_new=0.75)
    e = info.value
    assert (e.time, e.iteration, e.reason) == (0.75, 1, "non-finite correction") and np.isnan(e.residual)
    assert str(e) == ("Newton failed in the step to t = 0.75 s at iteration 1: non-finite correction "
                      "(correction norm nan)")
    assert ga.step(st, 0.01, 0.0).t == 0.01  # and the next step recovers


def test_no_convergence_names_the_limit_and_the_last_correction():
    ga = GeneralizedAlpha(Pendulum(), rho_inf=0.9, tolerance=1e-15, max_iterations=1)
    st = resting(ga)
    with pytest.raises(NewtonDivergence, match=r"t = 0\.5 s at iteration 1: no convergence to 1e-15 in 1 "
                                               r"iterations \(correction norm [0-9.]+e-0[0-9]\)") as info:
        ga.step(st, 0.5, 0.0)
    assert info.value.iteration == 1 and 1e-9 < info.value.residual < 1.0
    assert ga._lu is None  # the next step forms a fresh matrix


def test_a_singular_iteration_matrix_names_the_step():
    ga = GeneralizedAlpha(MasslessPendulum(), rho_inf=0.9, tolerance=1e-12, max_iterations=30)
    zero = np.zeros(2)
    st = GAState(t=0.0, q=Q0, v=zero, dv=zero, a=zero, lam=np.zeros(1))
    with pytest.raises(NewtonDivergence, match=r"t = 0\.125 s at iteration 0: singular iteration matrix") as info:
        ga.step(st, 0.01, 0.0, t_new=0.125)
    assert info.value.time == 0.125 and np.isnan(info.value.residual)
    assert ga._lu is None


def test_a_singular_mass_matrix_is_reported_at_the_initial_state():
    ga = GeneralizedAlpha(MasslessPendulum(), rho_inf=0.9, tolerance=1e-12, max_iterations=30)
    with pytest.raises(NewtonDivergence, match=r"t = 2 s at iteration 0: singular mass/constraint matrix at the "
                                               r"initial state .*a node or body without mass or inertia, or a "
                                               r"degenerate section") as info:
        ga.initial_state(2.0, Q0, np.zeros(2), 0.0)
    assert info.value.time == 2.0 and np.isnan(info.value.residual)
