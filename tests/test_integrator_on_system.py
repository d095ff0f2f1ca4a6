"""The generalized-α integrator on the assembled system (model.md §10 over §3-§9): the Newton
matrix and the returned steps against the equations that define them, on the two small models of
test_system_lagrangian (a free base with one array and one cable-driven arm; a clamped cantilever).
The tests run on whichever path the environment selects (the compiled Newton iteration by
default, the reference numpy iteration with ``CMSR_FMU_COMPILED=0``); both must pass them.

References, none of them the integrator's code:

- the Newton matrix is the Jacobian of the step's scaled GGL equations in the unknowns
  ``x = [q, β h² λ, μ, w]`` (module docstring of integrator.py), with ``a+ = (q - q̂ - w)/(β h²)``,
  ``v+ = v̂ + γ h a+`` and ``(1 - α_f) v̇+ = (1 - α_m) a+ + α_m a - α_f v̇``::

      F = [β h² r(q, v+, v̇+) + Φ_q(q)ᵀ β h² λ,  Φ(q),  Φ_q(q) v+ / γ',  w - Φ_q(q)ᵀ μ],

  at ``μ = 0`` (where the curvature term ``∂(Φ_qᵀ μ)/∂q`` the matrix leaves out vanishes), by
  central differences of the system's residual and constraints (themselves checked against the
  Lagrangian structure in test_system_lagrangian);
- every step satisfies the scheme's recurrences, the dynamics with the multipliers, ``Φ = 0`` and
  ``Φ_q v = 0``, and its position update differs from the generalized-α one by a vector in the range
  of ``Φ_q(q+)ᵀ`` (the GGL correction);
- on the free base, cable tensions are internal forces: linear and angular momentum are conserved
  (the momentum projection restores them exactly, so the velocity recurrence holds up to a rigid
  motion field).
"""

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.integrator import GeneralizedAlpha, NewtonDivergence, StepInfo
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS
from .test_integrator_equations import assert_newton_matrix_is_the_step_jacobian
from .test_system_lagrangian import CASES

H = 1e-3


@pytest.fixture(scope="module", params=list(CASES))
def system(request):
    model, overrides = CASES[request.param]
    return CMSRSystem(config.load(MODELS / model, overrides))


@pytest.fixture(scope="module")
def free_base():
    """The free-base model, whose steps converge in a few modified-Newton iterations (4 at H)."""
    model, overrides = CASES["free base, one array, one arm with cables"]
    return CMSRSystem(config.load(MODELS / model, overrides))


def pulled(s):
    """Inputs with every cable pulled (internal forces only)."""
    return s.make_inputs(tensions=np.linspace(0.5, 2.0, s.n_arms * s.cfg.cables_per_arm).reshape(s.n_arms, -1))


def moving_state(s, ga, u):
    """A consistent initial state with the configured base and tip velocities."""
    q0 = s.initial_positions()
    return ga.initial_state(0.0, q0, s.initial_velocities(q0), u)


def integrator(s, rho_inf=0.6, tolerance=1e-12):
    return GeneralizedAlpha(s, rho_inf=rho_inf, tolerance=tolerance, max_iterations=30)


def test_newton_matrix_is_the_jacobian_of_the_step_equations():
    model, overrides = CASES["two arms, two arrays, coarse"]  # every kind of block (free base: no fixed pose)
    s = CMSRSystem(config.load(MODELS / model, overrides))
    ga = integrator(s)
    u = pulled(s)
    assert_newton_matrix_is_the_step_jacobian(
        s, ga, moving_state(s, ga, u), H, u,
        lambda q, v, dv, lam, coefficients: ga._newton_matrix_from_blocks(s.iteration_blocks(q, v, dv, lam, u),
                                                                          *coefficients))


@pytest.mark.parametrize("rho_inf", [0.0, 0.9])
def test_each_step_satisfies_the_scheme(system, rho_inf):
    s = system
    ga = integrator(s, rho_inf)
    p = ga.par
    u = pulled(s)
    st = moving_state(s, ga, u)
    basis = s.rigid_velocity_basis(st.q)
    p0 = None if basis is None else s.momentum_vector(st.q, st.v)
    for k in range(1, 6):
        new = ga.step(st, H, u, t_new=k * H)
        assert new.t == k * H
        np.testing.assert_allclose((1 - p.alpha_m) * new.a + p.alpha_m * st.a,
                                   (1 - p.alpha_f) * new.dv + p.alpha_f * st.dv, rtol=0,
                                   atol=1e-12 * np.abs(new.dv).max())
        recurrence = new.v - (st.v + H * (1 - p.gamma) * st.a + H * p.gamma * new.a)
        if basis is not None:  # the momentum projection adds a rigid motion field
            R = s.rigid_velocity_basis(new.q)
            recurrence -= R @ np.linalg.lstsq(R, recurrence, rcond=None)[0]
            np.testing.assert_allclose(s.momentum_vector(new.q, new.v), p0, rtol=0, atol=1e-12 * np.abs(p0).max())
        assert np.abs(recurrence).max() <= 1e-10 * np.abs(new.v).max()
        Pq = s.constraint_jacobian(new.q)
        gap = new.q - (st.q + H * st.v + H * H * (0.5 - p.beta) * st.a + H * H * p.beta * new.a)
        mu = np.linalg.lstsq(Pq.T.toarray(), gap, rcond=None)[0]
        assert np.abs(gap - Pq.T @ mu).max() <= 1e-10 * H * np.abs(new.v).max()  # the GGL correction only
        forces = s.residual(new.q, new.v, new.dv, u)
        inertia = np.abs(s.iteration_matrices(new.q, new.v, new.dv, new.lam, u)[0] @ new.dv).max()
        assert np.abs(forces + Pq.T @ new.lam).max() <= 1e-6 * max(inertia, np.abs(Pq.T @ new.lam).max())
        assert np.abs(s.constraint(new.q)).max() <= ga.constraint_tolerance
        assert np.abs(Pq @ new.v).max() <= 1e-9 * np.abs(new.v).max()
        assert ga.last_info.correction <= ga.tolerance * max(1.0, np.abs(new.q).max())
        st = new


def test_the_factorization_is_kept_and_re_formed_as_documented(free_base):
    # GeneralizedAlpha's docstring: the factorized matrix is kept across iterations and steps, and
    # re-formed when the step size changes, after a step that needed more iterations than the
    # matrix's average per step so far (its formation counted as refresh_cost iterations) and more
    # than refresh_noise over its first step, after a
    # step that needed more than refresh_margin iterations more than the matrix's first step (more
    # than refresh_after while that is not known), and when an iteration contracts by less than
    # contraction_limit
    s = free_base
    ga = integrator(s)
    u = pulled(s)
    st = moving_state(s, ga, u)

    def record():
        return ga.last_info.matrix_first, ga.last_info.matrix_steps, ga.last_info.matrix_iterations

    assert ga.jacobian_point is None  # the initial state forms no Newton matrix
    st = ga.step(st, H, u)
    assert ga.last_info.refactorizations == 1 and ga.jacobian_point[4] == H
    point, first = ga.jacobian_point, ga.last_info.iterations
    assert record() == (first, 1, first)  # formed before the step's first iteration
    total = first
    for k in range(3):
        st = ga.step(st, H, u)
        total += ga.last_info.iterations
        assert ga.last_info.refactorizations == 0 and ga.jacobian_point is point
        assert record() == (first, k + 2, total)  # the record is kept with the matrix
    st = ga.step(st, 0.5 * H, u)  # a new step size: a new matrix at the first iterate
    assert ga.last_info.refactorizations >= 1 and ga.jacobian_point[4] == 0.5 * H

    def next_step_re_forms(iterations, fresh, steps, total):
        ga.step(st, 0.5 * H, u)  # a matrix for this step size, formed at a nearby point
        ga.last_info = StepInfo(iterations=iterations, matrix_first=fresh, matrix_steps=steps,
                                matrix_iterations=total)  # as after a step with that record
        ga.step(st, 0.5 * H, u)
        re_formed = ga.last_info.refactorizations
        assert record()[1] == (1 if re_formed else steps + 1)  # a new record, or the kept one
        return re_formed

    # the average: 10 steps of 65 iterations in all, (55 + 65) / 10 = 12 per step (the margin allows 16)
    assert ga.refresh_cost == 55 and ga.refresh_margin == 8 and ga.refresh_after == 10 and ga.refresh_noise == 1
    assert [next_step_re_forms(n, 8, 10, 65) for n in (12, 13)] == [0, 1]
    # above the average of an old matrix (100 steps, (55 + 150) / 100 = 2.05) but only one more
    # than its first step: noise, not age
    assert [next_step_re_forms(n, 2, 100, 150) for n in (3, 4)] == [0, 1]
    # the margin over the first step, on a young matrix (its average still holds its formation)
    assert [next_step_re_forms(n, 8, 1, 8) for n in (16, 17)] == [0, 1]
    # the first step not known: the absolute limit
    assert [next_step_re_forms(n, 0, 1, n) for n in (10, 11)] == [0, 1]
    # a matrix formed far from the iterate contracts slowly: it is re-formed within the step
    near = ga.jacobian_point
    ga.restore_jacobian((near[0], near[1], near[2], 1e6 * (near[3] + 1.0), near[4], near[5]))  # huge λ
    ga.last_info = StepInfo(iterations=1)
    ga.step(st, 0.5 * H, u)
    assert 1 <= ga.last_info.refactorizations < ga.last_info.iterations  # re-formed, not a full-Newton retry
    assert record()[:2] == (0, 1)  # formed near the solution: the next step tells what it needs
    point = ga.jacobian_point
    ga.step(st, 0.5 * H, u)
    assert ga.jacobian_point is point and record()[:2] == (ga.last_info.iterations, 2)
    assert np.abs(ga.jacobian_point[3]).max() < 1e-3 * np.abs(1e6 * (near[3] + 1.0)).max()


def test_a_stalled_modified_iteration_is_retried_with_full_newton(free_base):
    # the iteration limit too low for modified Newton on a bad matrix, enough for full Newton
    s = free_base
    u = pulled(s)
    ga = integrator(s)
    st = moving_state(s, ga, u)
    reference = ga.step(st, H, u)
    full_newton_iterations = ga.last_info.iterations
    ga = GeneralizedAlpha(s, rho_inf=0.6, tolerance=1e-12, max_iterations=full_newton_iterations)
    st = moving_state(s, ga, u)
    ga.step(st, H, u)
    point = ga.jacobian_point
    ga.restore_jacobian((point[0], point[1], point[2], 1e6 * (point[3] + 1.0), point[4], point[5]))
    ga.contraction_limit = np.inf  # the modified iteration keeps the bad matrix until it fails
    new = ga.step(st, H, u)
    np.testing.assert_allclose(new.q, reference.q, rtol=0, atol=1e-10)
    assert ga.last_info.refactorizations == ga.last_info.iterations  # full Newton: one per iteration


def test_divergence_names_the_step_and_leaves_the_matrix_to_be_re_formed(system):
    s = system
    ga = integrator(s)
    u = pulled(s)
    st = moving_state(s, ga, u)
    bad = s.make_inputs(tensions=np.full((s.n_arms, s.cfg.cables_per_arm), np.nan),
                        base_force=np.full(3, np.nan))
    with pytest.raises(NewtonDivergence, match=r"t = 0\.25 s") as info:
        ga.step(st, H, bad, t_new=0.25)
    assert info.value.time == 0.25
    assert ga._lu is None  # the next step forms a fresh matrix
    new = ga.step(st, H, u)
    assert ga.last_info.refactorizations >= 1 and np.all(np.isfinite(new.q))


def test_a_restart_keeps_the_momentum_record_and_takes_the_new_external_rate(free_base):
    # GeneralizedAlpha.restart: at a jump of the held inputs the state keeps t, q, v and the momentum
    # p, and the momentum's recurrences restart from the new external rate; cable tensions are
    # internal, so after a tension jump the momentum stays conserved
    s = free_base
    ga = integrator(s)
    st = moving_state(s, ga, s.make_inputs())
    st = ga.step(st, H, s.make_inputs())
    p0 = s.momentum_vector(st.q, st.v)
    pushed = s.make_inputs(base_force=np.array([2.0, -1.0, 0.5]), base_torque=np.array([0.0, 0.3, 0.1]))
    jumped = ga.restart(st, s.make_inputs(), pushed, H)
    assert jumped.q is st.q and jumped.v is st.v and jumped.t == st.t
    rate = s.external_momentum_rate(st.q, pushed)
    assert np.abs(rate).min() > 0
    np.testing.assert_array_equal(jumped.momentum[0], st.momentum[0])
    np.testing.assert_array_equal(jumped.momentum[1:], np.stack([rate, rate]))
    assert not np.allclose(jumped.dv, st.dv)  # the accelerations take the new load
    u = pulled(s)
    st = ga.restart(st, s.make_inputs(), u, H)
    np.testing.assert_array_equal(st.momentum[1:], 0.0)
    for _ in range(3):
        st = ga.step(st, H, u)
        np.testing.assert_allclose(s.momentum_vector(st.q, st.v), p0, rtol=0, atol=1e-12 * np.abs(p0).max())
