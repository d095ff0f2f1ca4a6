"""The kept Newton matrix transported by the bodies' rotations (integrator ``transported``,
compiled/iteration.py ``transport``; docs/solver.md, "modified Newton").

The premise is frame indifference: turning the whole system rigidly about the origin (every
position by ``A(p)``, every quaternion by ``p ⊗ .``, strains and modal coordinates unchanged) maps
the equations onto themselves, so the residual turns with it and every iteration matrix is
``T X Tᵀ`` (``T`` the derivative of the rotation, orthogonal).  Checked here on every force and
constraint group of the free-floating models, with the rotation built independently of the code
under test.  Then the consequence the integrator relies on: after a rigid rotation, the matrix kept
from before it solves exactly as a fresh one, so a step takes the same iterations to the rotated
result; and the compiled iteration transports as the reference does."""

from __future__ import annotations

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.integrator import GAState, GeneralizedAlpha, _CompiledIteration, _NumpyIteration
from cmsr_fmu.rotations import left_product_matrix, quat_from_rotvec, quat_mul, rotation_matrix
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS, model_start, predictor

CASES = {
    "paper": ("paper_case.toml", {}),
    "free base, one array, cables": ("paper_case.toml", {"array.count": 1, "arm.count": 1, "arm.modules": 2,
                                                         "arm.cables_per_module": 3}),
}
TURN = quat_from_rotvec(np.array([0.9, -0.5, 1.3]))  # 1.7 rad about an oblique axis


@pytest.fixture(scope="module", params=list(CASES))
def system(request):
    model, overrides = CASES[request.param]
    return CMSRSystem(config.load(MODELS / model, overrides))


def rotation_map(s: CMSRSystem, p: np.ndarray) -> np.ndarray:
    """``T`` (n_q, n_q) of the rigid rotation ``p`` about the origin: ``A(p)`` on the base's and
    every node's position, ``L(p)`` (``p ⊗ .``) on their quaternions, identity elsewhere.  The
    rotation is linear in the coordinates, so the rotated state is ``T q`` and the rotated rates
    ``T v``, ``T dv``."""
    T = np.eye(s.n_q)
    points = np.concatenate([[0], s.node_dofs[:, 0]])
    for first in points:
        T[first:first + 3, first:first + 3] = rotation_matrix(p)
        T[first + 3:first + 7, first + 3:first + 7] = left_product_matrix(p)
    return T


def row_map(s: CMSRSystem, p: np.ndarray) -> np.ndarray:
    """``T_c`` (n_c, n_c): ``A(p)`` on the position rows and ``L(p)`` on the quaternion rows of every
    root clamp (``[r1 - r0 - A(a0) d, a1 - a0 ⊗ a_m]``, global), identity on the norms."""
    T_c = np.eye(s.n_c)
    for group in s.constraint_groups:
        if group.name == "root clamps":
            for rows in group.rows:
                T_c[np.ix_(rows[:3], rows[:3])] = rotation_matrix(p)
                T_c[np.ix_(rows[3:], rows[3:])] = left_product_matrix(p)
    return T_c


def random_point(s: CMSRSystem, seed: int):
    rng = np.random.default_rng(seed)
    q = s.initial_positions() + 0.02 * rng.standard_normal(s.n_q)
    v, dv = rng.standard_normal(s.n_q), rng.standard_normal(s.n_q)
    u = s.make_inputs(tensions=rng.uniform(0.5, 5.0, (s.n_arms, s.cfg.cables_per_arm)),
                      base_force=rng.standard_normal(3), base_torque=rng.standard_normal(3))
    return q, v, dv, rng.standard_normal(s.n_c), u


def test_the_map_is_the_rotation_of_the_bodies(system):
    # independent of the system's own bookkeeping: T q turns the first node's quaternion as the
    # Hamilton product does, and T is orthogonal
    s = system
    T = rotation_map(s, TURN)
    q = s.initial_positions()
    a = q[s.node_dofs[0, 3:7]]
    assert np.allclose((T @ q)[s.node_dofs[0, 3:7]], quat_mul(TURN, a), atol=1e-15)
    assert np.allclose(T @ T.T, np.eye(s.n_q), atol=1e-14)


@pytest.mark.parametrize("seed", [0, 1])
def test_equations_are_frame_indifferent(system, seed):
    """``r(T q, T v, T dv) = T r``, ``X(T q, ...) = T X Tᵀ`` for ``M``, ``C``, ``K`` (with the
    constraint Hessian of the turned multipliers), ``Φ(T q) = T_c Φ``, ``Φ_q(T q) = T_c Φ_q Tᵀ``,
    ``Z = T_c Z Tᵀ``: to 1e-12 of each matrix's size (the round-off of evaluating it; a term that is
    not frame indifferent, say a force in the wrong frame, differs at O(1)).  ``T_c`` turns the
    root clamps' rows, global position and quaternion differences, and leaves the norms alone."""
    s = system
    q, v, dv, lam, u = random_point(s, seed)
    T, T_c = rotation_map(s, TURN), row_map(s, TURN)
    turned = (T @ q, T @ v, T @ dv)

    def close(value, expected, what):
        scale = np.max(np.abs(expected))
        err = np.max(np.abs(value - expected))
        assert err <= 1e-12 * scale, f"{what}: {err:.2e} of {scale:.2e}"

    close(s.residual(*turned, u), T @ s.residual(q, v, dv, u), "residual")
    for name, turned_matrix, matrix in zip(("M", "C", "K"), s.iteration_matrices(*turned, T_c @ lam, u),
                                           s.iteration_matrices(q, v, dv, lam, u), strict=True):
        close(turned_matrix.toarray(), T @ matrix.toarray() @ T.T, name)
    close(s.constraint(T @ q), T_c @ s.constraint(q), "Φ")
    close(s.constraint_jacobian(T @ q).toarray(), T_c @ s.constraint_jacobian(q).toarray() @ T.T, "Φ_q")
    close(s.constraint_velocity_jacobian(T @ q, T @ v).toarray(),
          T_c @ s.constraint_velocity_jacobian(q, v).toarray() @ T.T, "Z")


def turned_state(state: GAState, T: np.ndarray, T_c: np.ndarray, p: np.ndarray) -> GAState:
    R = rotation_matrix(p)
    momentum = None if state.momentum is None else np.concatenate(
        [state.momentum[:, :3] @ R.T, state.momentum[:, 3:] @ R.T], axis=1)  # [L, H] of each record row
    return GAState(t=state.t, q=T @ state.q, v=T @ state.v, dv=T @ state.dv, a=T @ state.a, lam=T_c @ state.lam,
                   momentum=momentum)


def test_a_kept_matrix_steps_a_turned_system_like_a_fresh_one(system):
    """A step of the turned state with the matrix kept from the step of the state before turning
    it: the transported matrix is the fresh one, so the step takes the same iterations, re-forms
    nothing, and ends at the turned result: to 1e-10 of each variable's size (the iterations
    converge to 1e-13 both ways, by different paths), the multipliers to what the stop rule fixes
    of them.  The stop rule bounds the last ``Δq`` by ``1e-13 |q|``; the dynamic rows (scaled by
    ``β h²``) tie ``β h² Δλ`` to ``M Δq``, so the multipliers are fixed only to about
    ``1e-13 max|M| / (β h²)`` (5e-5 N here; seen: 1e-8).  Without the transport the kept matrix
    is off by the rotation itself (1.7 rad)."""
    s = system
    u = s.make_inputs(tensions=np.full((s.n_arms, s.cfg.cables_per_arm), 2.0))
    ga = GeneralizedAlpha(s, rho_inf=0.6, tolerance=1e-13, max_iterations=30)
    state = model_start(ga, u)
    h = 0.005
    fresh = ga.step(state, h, u)
    info = ga.last_info
    assert info.refactorizations == 1  # formed at the step's predictor, then kept
    T, T_c = rotation_map(s, TURN), row_map(s, TURN)
    kept = ga.step(turned_state(state, T, T_c, TURN), h, u)
    assert ga.last_info.refactorizations == 0
    assert ga.last_info.iterations == info.iterations
    expected = turned_state(fresh, T, T_c, TURN)
    for name in ("q", "v", "dv", "a", "momentum"):
        value, ref = getattr(kept, name), getattr(expected, name)
        assert np.max(np.abs(value - ref)) <= 1e-10 * max(np.max(np.abs(ref)), 1.0), name
    mass = abs(s.iteration_matrices(state.q, state.v, state.dv, state.lam, u)[0]).max()
    assert np.max(np.abs(kept.lam - expected.lam)) <= ga.tolerance * mass / (ga.par.beta * h * h)


def test_compiled_iteration_transports_like_the_reference(system):
    """One compiled iteration and one reference iteration with the matrix formed at a point turned
    away from the iterate (the transport then acts at full size): the same corrected ``q`` and
    ``v``, to 1e-12 of their size, and the same correction norm."""
    s = system
    u = s.make_inputs(tensions=np.full((s.n_arms, s.cfg.cables_per_arm), 1.0))
    ga = GeneralizedAlpha(s, rho_inf=0.6, tolerance=1e-13, max_iterations=30)
    state = model_start(ga, u)
    h, p = 0.005, ga.par
    T = rotation_map(s, quat_from_rotvec(np.array([0.0, 0.2, 0.1])))
    ga._factorize(T @ state.q, T @ state.v, T @ state.dv, state.lam, h, u)
    start = predictor(ga, state, h)[2]
    results = []
    for iteration in (_CompiledIteration(ga, state, s.packed_model(u), h),
                      _NumpyIteration(ga, state, u, h)):
        q, v, lam, mu = (x.copy() for x in start)
        iteration.start(q, v)
        norm, _, _ = iteration.iterate(q, v, lam, mu)
        results.append((q, v, norm))
    (q_c, v_c, n_c), (q_r, v_r, n_r) = results
    assert np.max(np.abs(q_c - q_r)) <= 1e-12 * np.max(np.abs(q_r))
    assert np.max(np.abs(v_c - v_r)) <= 1e-12 * max(np.max(np.abs(v_r)), p.gamma / (p.beta * h) * np.max(np.abs(q_r)))
    assert abs(n_c - n_r) <= 1e-12 * np.max(np.abs(q_r))
