"""The assembled system (system.py) against the Lagrangian structure it must have (model.md §3-§9).

References, none of them the assembly code itself:

- at rest (``v = 0``, ``v̇ = 0``) and without inputs the residual is the gradient of the potential
  energy (arms' strain energy plus the arrays' modal strain energy), differentiated numerically;
- the inertia matrix ``∂r/∂v̇`` is the Hessian of the kinetic energy in the velocities (the kinetic
  energy is a quadratic form in ``v``, so a central difference of it is exact up to round-off);
- a cable tension ``T`` adds ``T ∂ℓ/∂q`` for the cable's path length ``ℓ`` (virtual work), a base
  force ``f`` and torque ``τ`` (body frame) add ``-A0 f`` and ``-2 G(a0)ᵀ τ``;
- the tangents ``∂r/∂q``, ``∂r/∂v``, ``Φ_q`` and ``∂(Φ_q v)/∂q`` equal central differences;
- the rigid motions of the whole system satisfy every velocity constraint, its momentum is the
  kinetic energy's derivative along them (its linear part is the total mass times the translation),
  and the loads' momentum rate is their virtual power along them.

Finite differences: central, step 1e-6 on quantities of order one, so the truncation error is
~1e-12 of the curvature and the round-off ~1e-10 of the values; the tolerance is 1e-6 of the
largest entry compared (a wrong coefficient shows at its own size).
"""

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.rotations import G_matrix, rotate
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS

STEP, TOL = 1e-6, 1e-6
CASES = {
    "free base, one array, one arm with cables": ("paper_case.toml", {"array.count": 1, "arm.count": 1,
                                                                       "arm.modules": 2, "arm.cables_per_module": 3}),
    "cantilever arm": ("cantilever_arm.toml", {}),
    "two arms, two arrays, coarse": ("paper_case.toml", {"arm.disks_per_module": 1, "array.elements_span": 4,
                                                         "array.elements_chord": 2, "array.n_modes": 3,
                                                         "arm.initial_velocity_pattern": "opposite"}),
}


@pytest.fixture(scope="module", params=list(CASES))
def system(request):
    model, overrides = CASES[request.param]
    return CMSRSystem(config.load(MODELS / model, overrides))


def state(s, seed=0):
    rng = np.random.default_rng(seed)
    q = s.initial_positions() + 0.02 * rng.standard_normal(s.n_q)
    return q, rng.standard_normal(s.n_q), rng.standard_normal(s.n_q), rng.standard_normal(s.n_c)


def derivative(f, x, step=STEP):
    """Central differences of ``f`` (scalar or vector valued) at ``x``: ``(..., n)`` columns."""
    cols = []
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = step
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * step))
    return np.stack(cols, axis=-1)


def assert_matches(value, reference, what, scale=None):
    """``value == reference`` to TOL of the reference's largest entry (or of ``scale``, for a zero reference)."""
    scale = np.abs(reference).max() if scale is None else scale
    err = np.abs(np.asarray(value) - reference).max()
    assert err <= TOL * scale, f"{what}: differs by {err:.3e} (scale {scale:.3e})"


def potential(s, q):
    e = s.energies(q, np.zeros(s.n_q))
    return e["arms.strain"] + e["arrays.elastic"]


def kinetic(s, q, v):
    e = s.energies(q, v)
    return e["base.kinetic"] + e["arrays.kinetic"] + e["arms.kinetic"]


def test_residual_at_rest_is_the_gradient_of_the_strain_energy(system):
    s = system
    q, *_ = state(s)
    zero = np.zeros(s.n_q)
    assert_matches(s.residual(q, zero, zero, s.make_inputs()), derivative(lambda x: potential(s, x), q),
                   "residual at rest vs ∇U")


def test_inertia_matrix_is_the_hessian_of_the_kinetic_energy(system):
    # T = 1/2 vᵀ M(q) v, so ∂T/∂v = M v at every v (a central difference of a quadratic is exact
    # for any step: unit steps)
    s = system
    q, v, dv, lam = state(s, 1)
    M = s.iteration_matrices(q, v, dv, lam, s.make_inputs())[0].toarray()
    assert_matches(M, M.T, "inertia matrix symmetry")
    for w in (v, dv):
        assert_matches(M @ w, derivative(lambda y: kinetic(s, q, y), w, 1.0), "∂r/∂v̇ v vs ∂T/∂v")


def test_cable_and_base_loads_are_their_virtual_work(system):
    s = system
    q, *_ = state(s, 2)
    zero = np.zeros(s.n_q)
    rng = np.random.default_rng(3)
    tensions = rng.uniform(0.5, 3.0, (s.n_arms, s.cfg.cables_per_arm))
    force, torque = rng.standard_normal(3), rng.standard_normal(3)
    free = s.residual(q, zero, zero, s.make_inputs())
    if tensions.size:
        pulled = s.residual(q, zero, zero, s.make_inputs(tensions=tensions))
        work = derivative(lambda x: np.sum(tensions * s.cable_lengths(x)), q)
        assert_matches(pulled - free, work, "cable forces vs T ∂ℓ/∂q")
    loaded = s.residual(q, zero, zero, s.make_inputs(base_force=force, base_torque=torque)) - free
    expected = np.zeros(s.n_q)  # only on the base (a fixed base's clamp takes them up)
    expected[:3] = -rotate(q[3:7], force)
    expected[3:7] = -2.0 * G_matrix(q[3:7]).T @ torque
    assert_matches(loaded, expected, "base loads vs -A0 f, -2 Gᵀ τ")


def test_tangents_are_the_derivatives_of_the_residual(system):
    s = system
    q, v, dv, lam = state(s, 4)
    u = s.make_inputs(tensions=np.full((s.n_arms, s.cfg.cables_per_arm), 1.5), base_force=np.ones(3),
                      base_torque=-np.ones(3))
    M, C, K = (m.toarray() for m in s.iteration_matrices(q, v, dv, lam, u))
    constrained = lambda x: s.residual(x, v, dv, u) + s.constraint_jacobian(x).T @ lam  # noqa: E731
    assert_matches(K, derivative(constrained, q), "∂(r + Φ_qᵀ λ)/∂q")
    assert_matches(C, derivative(lambda x: s.residual(q, x, dv, u), v), "∂r/∂v")
    assert_matches(M, derivative(lambda x: s.residual(q, v, x, u), dv), "∂r/∂v̇")
    assert_matches(s.constraint_jacobian(q).toarray(), derivative(s.constraint, q), "Φ_q")
    assert_matches(s.constraint_velocity_jacobian(q, v).toarray(),
                   derivative(lambda x: s.constraint_jacobian(x) @ v, q), "∂(Φ_q v)/∂q")
    phi, operator = s.constraint_terms(q)
    assert_matches(phi, s.constraint(q), "constraint_terms Φ")
    assert_matches(operator @ v, s.constraint_jacobian(q) @ v, "constraint_terms Φ_q v")
    assert_matches(operator.T @ lam, s.constraint_jacobian(q).T @ lam, "constraint_terms Φ_qᵀ λ")
    columns, multipliers = np.column_stack([v, -2.0 * dv, q]), np.column_stack([lam, 3.0 * lam[::-1]])
    assert_matches(operator @ columns, s.constraint_jacobian(q) @ columns, "constraint_terms Φ_q [v, ...]")
    assert_matches(operator.T @ multipliers, s.constraint_jacobian(q).T @ multipliers,
                   "constraint_terms Φ_qᵀ [λ, ...]")
    assert_matches(operator.T.toarray(), s.constraint_jacobian(q).toarray().T, "constraint_terms (Φ_q)ᵀ")


def test_rigid_motions_momentum_and_load_rates(system):
    s = system
    basis = s.rigid_velocity_basis(s.initial_positions())
    if s.cfg.base.fixed:
        assert basis is None
        return
    q, v, dv, lam = state(s, 5)
    on_manifold = q.copy()  # Gauss-Newton onto Φ = 0 (the root clamps' Φ_q R is δΩ x Φ off it)
    for _ in range(8):
        J = s.constraint_jacobian(on_manifold).toarray()
        on_manifold -= J.T @ np.linalg.solve(J @ J.T, s.constraint(on_manifold))
    assert np.abs(s.constraint(on_manifold)).max() < 1e-12
    J, R = s.constraint_jacobian(on_manifold), s.rigid_velocity_basis(on_manifold)
    assert_matches(J @ R, np.zeros((s.n_c, 6)), "Φ_q R (rigid motions are admissible)",
                   scale=abs(J).max() * np.abs(R).max())
    R = s.rigid_velocity_basis(q)
    M = s.iteration_matrices(q, v, dv, lam, s.make_inputs())[0].toarray()
    momentum = s.momentum_vector(q, v)
    assert_matches(momentum, R.T @ (M @ v), "momentum vs Rᵀ M v")
    lin, ang = s.momentum(q, v)
    assert_matches(np.concatenate([lin, ang]), momentum, "momentum vs momentum_vector")
    mass = s.centers_of_mass(on_manifold)["total"][0]  # (off it a non-unit base quaternion scales A0)
    translation = s.momentum_vector(on_manifold, s.rigid_velocity_basis(on_manifold)[:, 0])
    assert_matches(translation[:3], np.array([mass, 0, 0]), "translation momentum = total mass")
    force, torque = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -0.4])
    zero = np.zeros(s.n_q)
    u = s.make_inputs(base_force=force, base_torque=torque)
    load = -(s.residual(q, zero, zero, u) - s.residual(q, zero, zero, s.make_inputs()))
    assert_matches(s.external_momentum_rate(q, u), R.T @ load, "momentum rate vs Rᵀ Q")
