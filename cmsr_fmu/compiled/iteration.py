"""The generalized-α Newton iteration's vector algebra in compiled code (issue 12, item 3).

The reference is the numpy algebra of cmsr_fmu/integrator.py (``_NumpyIteration``) over the
system's per-group calls; here a whole system is one *packed model*
(:meth:`cmsr_fmu.system.CMSRSystem.packed_model`) and an iteration is one compiled call,
:func:`newton_iteration`, made of three parts (its helpers are inlined into it, so that the
kernels under them are compiled and optimized once more, not once per helper):

- :func:`newton_rhs`: the GGL residuals ``r1`` (position relation), ``r2 = M dv - Q + Φ_qᵀ λ``,
  ``r4 = Φ_q v`` and the scaled right-hand side of the Newton system (integrator module docstring);
- :func:`lu_solve`: the triangular solves over SuperLU's factors, with the kept matrix transported
  to the iterate by the bodies' rotations (:func:`transport`);
- :func:`newton_update`: the corrections applied to ``q, v, λ, μ``, then ``Φ`` and ``Φ_q`` at the
  new ``q``, and the stop rule's group verdict (integrator ``_converged``).

The momentum projection's terms (:func:`momentum`, :func:`rigid_velocity_basis`) and the arms'
energies (:func:`arm_energies`) use the same packed model.

Packed model: ``force = (kind, n_loc, n_par, count, dofs, params)`` over the force groups and
``cons = (kind, n_loc, n_rows, n_par, count, dofs, params)`` over the constraint groups; ``dofs``
and ``params`` are flat, group after group and item after item, and the constraint rows are
numbered consecutively in that order (as system._constraint_groups assigns them).  ``jac`` holds
every constraint item's ``Φ_q`` block ``(n_rows, n_loc)`` flat, in the same order.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .backbone_kernels import backbone_strain_energy
from .codes import (
    BACKBONE_ELASTIC,
    BACKBONE_INERTIA,
    BASE,
    CONVERGED,
    EXHAUSTED,
    GROWING,
    NODE_BODIES,
    NON_FINITE,
    REFACTOR,
)
from .kernels import (
    _force,
    _G_times,
    add_cable_lengths,
    add_group_momentum,
    add_group_residual,
    floating_body_energies,
    group_constraints,
)
from .sparse_lu import numeric as lu_numeric  # noqa: F401  (the factorization with a kept pivot order)
from .sparse_lu import symbolic as lu_symbolic  # noqa: F401


@njit(error_model="numpy", inline="always")
def residual(force, q, v, dv, r):
    """``r = M(q) dv - Q(q, v)`` of every force group (system.residual)."""
    kind, n_loc, n_par, count, dofs, params = force
    r[:] = 0.0
    d0 = p0 = 0
    for g in range(kind.size):
        n, m, items = n_loc[g], n_par[g], count[g]
        add_group_residual(kind[g], q, v, dv, dofs[d0:d0 + items * n].reshape((items, n)),
                           params[p0:p0 + items * m].reshape((items, m)), r)
        d0 += items * n
        p0 += items * m


@njit(cache=True, error_model="numpy")
def constraint_terms(cons, q, phi, jac):
    """``Φ(q)`` (n_c,) and the flat local blocks ``jac`` of ``Φ_q(q)`` of every constraint group."""
    kind, n_loc, n_rows, n_par, count, dofs, params = cons
    d0 = p0 = r0 = j0 = 0
    for g in range(kind.size):
        n, m, k, items = n_loc[g], n_rows[g], n_par[g], count[g]
        group_constraints(kind[g], q, dofs[d0:d0 + items * n].reshape((items, n)),
                          params[p0:p0 + items * k].reshape((items, k)), phi[r0:r0 + items * m].reshape((items, m)),
                          jac[j0:j0 + items * m * n].reshape((items, m, n)))
        d0 += items * n
        p0 += items * k
        r0 += items * m
        j0 += items * m * n


@njit(error_model="numpy", inline="always")
def _add_product(cons, jac, x, transposed, out):
    """``out += Φ_q x`` (n_c,), or with ``transposed`` ``out += Φ_qᵀ x`` (n_q,), from the flat blocks."""
    kind, n_loc, n_rows, n_par, count, dofs, params = cons
    d0 = r0 = j0 = 0
    for g in range(kind.size):
        n, m = n_loc[g], n_rows[g]
        for e in range(count[g]):
            for i in range(m):
                row = r0 + e * m + i
                for j in range(n):
                    d = jac[j0 + (e * m + i) * n + j]
                    col = dofs[d0 + e * n + j]
                    if transposed:
                        out[col] += d * x[row]
                    else:
                        out[row] += d * x[col]
        d0 += count[g] * n
        r0 += count[g] * m
        j0 += count[g] * m * n


@njit(error_model="numpy", inline="always")
def _csr_row_times(data, indices, start, stop, x):
    """``Σ_k data[k] x[indices[k]]`` over ``start <= k < stop`` (one row of a CSR matrix times ``x``)
    in four partial sums: one sum waits for every add before it (measured on the paper case's
    damping-mass block, 4329 entries: 9.7 -> 7.2 µs)."""
    s0 = s1 = s2 = s3 = 0.0
    k = start
    while k + 3 < stop:
        s0 += data[k] * x[indices[k]]
        s1 += data[k + 1] * x[indices[k + 1]]
        s2 += data[k + 2] * x[indices[k + 2]]
        s3 += data[k + 3] * x[indices[k + 3]]
        k += 4
    for j in range(k, stop):
        s0 += data[j] * x[indices[j]]
    return (s0 + s1) + (s2 + s3)


@njit(error_model="numpy", inline="always")
def newton_rhs(force, cons, jac, phi, q, v, dv, a1, lam, mu, q_hat, bh2, gamma_p, d_data, d_indices, d_indptr,
               r1, rhs):
    """The right-hand side ``-[β h² r2 + D r1, Φ, (r4 + γ' Φ_q r1)/γ']`` of the scaled GGL Newton
    system (``w`` eliminated: integrator.Elimination) at the iterate ``(q, v, dv, a1, λ, μ)``, ``D``
    (CSR) the damping-mass block; ``r1`` (the position relation) is kept for :func:`newton_update`."""
    n_q, n_c = q.size, phi.size
    pq_mu = np.zeros(n_q)
    _add_product(cons, jac, mu, True, pq_mu)
    for i in range(n_q):
        r1[i] = q[i] - pq_mu[i] - q_hat[i] - bh2 * a1[i]
    r2 = np.empty(n_q)
    residual(force, q, v, dv, r2)
    _add_product(cons, jac, lam, True, r2)  # r2 = M dv - Q + Φ_qᵀ λ
    pq_r1, r4 = np.zeros(n_c), np.zeros(n_c)
    _add_product(cons, jac, r1, False, pq_r1)
    _add_product(cons, jac, v, False, r4)  # Φ_q v
    for i in range(n_q):
        rhs[i] = -(bh2 * r2[i] + _csr_row_times(d_data, d_indices, d_indptr[i], d_indptr[i + 1], r1))
    for c in range(n_c):
        rhs[n_q + c] = -phi[c]
        rhs[n_q + n_c + c] = -(r4[c] + gamma_p * pq_r1[c]) / gamma_p


@njit(error_model="numpy", inline="always")
def newton_update(cons, jac, phi, sol, q, v, lam, mu, r1, bh2, gamma_p, group_of, n_groups, tolerance):
    """Apply the Newton correction ``sol = [Δq, β h² Δλ, Δμ]`` in place:
    ``v += γ' (Δq - Φ_qᵀ Δμ + r1)`` (with the old ``Φ_q``), ``q += Δq``, ``λ += Δλ``, ``μ += Δμ``;
    then ``Φ``, ``Φ_q`` at the new ``q``.  Returns ``(max |Δq|, max |Φ|, groups converged)``, the
    groups' verdict ``max |Δq_g| <= tolerance · max(1, max |q_g|)`` for every coordinate group ``g``
    (``group_of[i]``: the group of coordinate ``i``).  A non-finite correction returns NaN as its
    norm and changes nothing."""
    n_q, n_c = q.size, phi.size
    norm = 0.0
    for k in range(sol.size):
        if not np.isfinite(sol[k]):
            return np.nan, np.nan, False
    for i in range(n_q):
        norm = max(norm, abs(sol[i]))
    pq_dmu = np.zeros(n_q)
    _add_product(cons, jac, sol[n_q + n_c:n_q + 2 * n_c], True, pq_dmu)
    for i in range(n_q):
        v[i] += gamma_p * (sol[i] - pq_dmu[i] + r1[i])
        q[i] += sol[i]
    for c in range(n_c):
        lam[c] += sol[n_q + c] / bh2
        mu[c] += sol[n_q + n_c + c]
    constraint_terms(cons, q, phi, jac)
    largest = 0.0
    for c in range(n_c):
        largest = max(largest, abs(phi[c]))
    step_size, size = np.zeros(n_groups), np.ones(n_groups)
    for i in range(n_q):
        g = group_of[i]
        if g >= 0:
            step_size[g] = max(step_size[g], abs(sol[i]))
            size[g] = max(size[g], abs(q[i]))
    converged = True
    for g in range(n_groups):
        converged = converged and step_size[g] <= tolerance * size[g]
    return norm, largest, converged



@njit(error_model="numpy")
def body_turns(bodies, q_matrix, q, turn):
    """``turn[b] = a_b ⊗ a_b,S*`` (normalized): the rotation of every body (quaternion dofs
    ``bodies[b]``) from the matrix's point ``q_matrix`` to the iterate ``q`` (integrator
    ``body_rotations``)."""
    for b in range(bodies.shape[0]):
        m = bodies[b]
        s0, s1, s2, s3 = q_matrix[m[0]], q_matrix[m[1]], q_matrix[m[2]], q_matrix[m[3]]
        a0, a1, a2, a3 = q[m[0]], q[m[1]], q[m[2]], q[m[3]]
        # a ⊗ s* = [a0 s0 + a·s, -a0 s + s0 a - a x s] (vector parts a, s)
        p0 = a0 * s0 + (a1 * s1 + a2 * s2 + a3 * s3)
        p1 = -a0 * s1 + s0 * a1 - (a2 * s3 - a3 * s2)
        p2 = -a0 * s2 + s0 * a2 - (a3 * s1 - a1 * s3)
        p3 = -a0 * s3 + s0 * a3 - (a1 * s2 - a2 * s1)
        n = np.sqrt(p0 * p0 + p1 * p1 + p2 * p2 + p3 * p3)
        turn[b, 0], turn[b, 1], turn[b, 2], turn[b, 3] = p0 / n, p1 / n, p2 / n, p3 / n


@njit(error_model="numpy")
def transport(frames, turn, x, transposed):
    """``x <- T x`` or, ``transposed``, ``x <- Tᵀ x`` in place (integrator ``transported``), with
    ``frames = (body quaternions (B, 4), points (K, 3), their body (K,), quaternions (J, 4), their
    body (J,))`` and the bodies' rotations ``turn`` (:func:`body_turns`): body ``b``'s rotation turns
    the entries ``x[points[k]]`` by ``A(p_b)`` and ``x[quaternions[j]]`` by ``p_b ⊗ .``; ``Tᵀ`` is
    ``T`` of the conjugate rotations (``A(p)ᵀ = A(p*)``, ``L(p)ᵀ = L(p*)``)."""
    _, points, point_body, quats, quat_body = frames
    sign = -1.0 if transposed else 1.0
    for k in range(points.shape[0]):  # A(p) x = (p0² - v·v) x + 2 v (v·x) + 2 p0 v x x
        b = point_body[k]
        p0, p1, p2, p3 = turn[b, 0], sign * turn[b, 1], sign * turn[b, 2], sign * turn[b, 3]
        i, j, l = points[k, 0], points[k, 1], points[k, 2]
        x0, x1, x2 = x[i], x[j], x[l]
        c = p0 * p0 - (p1 * p1 + p2 * p2 + p3 * p3)
        vx = 2.0 * (p1 * x0 + p2 * x1 + p3 * x2)
        x[i] = c * x0 + vx * p1 + 2.0 * p0 * (p2 * x2 - p3 * x1)
        x[j] = c * x1 + vx * p2 + 2.0 * p0 * (p3 * x0 - p1 * x2)
        x[l] = c * x2 + vx * p3 + 2.0 * p0 * (p1 * x1 - p2 * x0)
    for k in range(quats.shape[0]):  # p ⊗ x = [p0 x0 - v·x_v, p0 x_v + x0 v + v x x_v]
        b = quat_body[k]
        p0, p1, p2, p3 = turn[b, 0], sign * turn[b, 1], sign * turn[b, 2], sign * turn[b, 3]
        m = quats[k]
        a, e, c, d = x[m[0]], x[m[1]], x[m[2]], x[m[3]]
        x[m[0]] = p0 * a - (p1 * e + p2 * c + p3 * d)
        x[m[1]] = p0 * e + a * p1 + (p2 * d - p3 * c)
        x[m[2]] = p0 * c + a * p2 + (p3 * e - p1 * d)
        x[m[3]] = p0 * d + a * p3 + (p1 * c - p2 * e)


@njit(error_model="numpy", inline="always")
def newton_iteration(force, cons, jac, phi, factors, damping, turning, q, v, dv, a1, lam, mu, q_hat, v_hat, a_old,
                     dv_old, coefficients, group_of, n_groups, tolerance, r1, rhs):
    """One whole Newton iteration in place: :func:`newton_rhs`, the triangular solves
    (:func:`lu_solve` over ``factors``) of the kept matrix transported to the iterate
    (:func:`body_turns`, :func:`transport`; ``turning = (frames, q_matrix)``), :func:`newton_update`, and the
    accelerations ``a1`` (acceleration-like) and ``dv`` at the new ``v`` (integrator
    ``_accelerations``); ``coefficients = (α_m, α_f, γ, h, β h², γ')``, ``damping``: ``D`` as CSR
    arrays.  Returns :func:`newton_update`'s ``(max |Δq|, max |Φ|, groups converged)``."""
    alpha_m, alpha_f, gamma, h, bh2, gamma_p = coefficients
    frames, q_matrix = turning
    newton_rhs(force, cons, jac, phi, q, v, dv, a1, lam, mu, q_hat, bh2, gamma_p, damping[0], damping[1], damping[2],
               r1, rhs)
    sol = np.empty(rhs.size)
    turn = np.empty((frames[0].shape[0], 4))
    body_turns(frames[0], q_matrix, q, turn)  # once for both passes
    transport(frames, turn, rhs, True)
    lu_solve(factors[0], factors[1], factors[2], factors[3], factors[4], factors[5], factors[6], factors[7], rhs, sol)
    transport(frames, turn, sol, False)
    result = newton_update(cons, jac, phi, sol, q, v, lam, mu, r1, bh2, gamma_p, group_of, n_groups, tolerance)
    accelerations(alpha_m, alpha_f, gamma, h, v, v_hat, a_old, dv_old, a1, dv)
    return result


@njit(cache=True, error_model="numpy")
def predictor(q_old, v_old, a_old, dv_old, alpha_m, alpha_f, gamma, beta, h, q_hat, v_hat, q, v, a1, dv, cons, phi,
              jac):
    """The step's first iterate in place (integrator ``_NumpyIteration.__init__``; Arnold & Brüls,
    Algorithm 1, ``dv = 0``): ``q̂ = q + h v + h² (1/2 - β) a``, ``v̂ = v + h (1 - γ) a``, ``a1``
    from ``(1-α_m) a1 + α_m a = α_f dv_old``, ``q = q̂ + β h² a1``, ``v = v̂ + γ h a1``; then ``a1``
    and ``dv`` at that ``v`` (:func:`accelerations`), and ``Φ``, ``Φ_q`` at that ``q``
    (:func:`constraint_terms`).  The numpy reference's operations in its order."""
    c_q, c_v, bh2, gh = h * h * (0.5 - beta), h * (1.0 - gamma), beta * h * h, h * gamma
    for i in range(q.size):
        a1[i] = (alpha_f * dv_old[i] - alpha_m * a_old[i]) / (1.0 - alpha_m)
        q_hat[i] = q_old[i] + h * v_old[i] + c_q * a_old[i]
        v_hat[i] = v_old[i] + c_v * a_old[i]
        q[i] = q_hat[i] + bh2 * a1[i]
        v[i] = v_hat[i] + gh * a1[i]
    accelerations(alpha_m, alpha_f, gamma, h, v, v_hat, a_old, dv_old, a1, dv)
    constraint_terms(cons, q, phi, jac)


@njit(cache=True, error_model="numpy")
def accelerations(alpha_m, alpha_f, gamma, h, v, v_hat, a_old, dv_old, a1, dv):
    """``a1`` from ``v = v̂ + γ h a1`` and ``dv`` from ``(1-α_m) a1 + α_m a = (1-α_f) dv + α_f dv_old``
    in place (integrator ``_accelerations``)."""
    for i in range(v.size):
        a1[i] = (v[i] - v_hat[i]) / (h * gamma)
        dv[i] = ((1.0 - alpha_m) * a1[i] + alpha_m * a_old[i] - alpha_f * dv_old[i]) / (1.0 - alpha_f)


@njit(cache=True, error_model="numpy")
def newton_iterations(force, cons, jac, phi, factors, damping, turning, q, v, dv, a1, lam, mu, q_hat, v_hat, a_old,
                      dv_old, coefficients, group_of, n_groups, tolerance, r1, rhs, first, last, previous, policy):
    """Newton iterations ``first, first + 1, ... <= last`` (:func:`newton_iteration` each) with the
    integrator's policy (``_step``; ``policy = (constraint tolerance, contraction limit, full
    Newton)``), until the stop rule holds with the constraints (CONVERGED), a correction is not
    finite (NON_FINITE) or grows 1000-fold (GROWING), the matrix must be re-formed (REFACTOR: an
    iteration contracted by less than the limit, or every iteration in full Newton) or ``last``
    is reached (EXHAUSTED).  Returns ``(status, iteration, correction norm, max |Φ|, previous
    correction norm)``."""
    constraint_tolerance, contraction_limit, full_newton = policy
    norm = residual = np.nan
    for it in range(first, last + 1):
        norm, residual, converged = newton_iteration(force, cons, jac, phi, factors, damping, turning, q, v, dv, a1,
                                                     lam, mu, q_hat, v_hat, a_old, dv_old, coefficients, group_of,
                                                     n_groups, tolerance, r1, rhs)
        if not np.isfinite(norm):
            return NON_FINITE, it, norm, residual, previous
        if residual <= constraint_tolerance and converged:
            return CONVERGED, it, norm, residual, previous
        if norm > 1e3 * previous and it > 2:
            return GROWING, it, norm, residual, previous
        stale = full_newton or (it > 1 and norm > contraction_limit * previous)
        previous = norm
        if stale and it < last:
            return REFACTOR, it, norm, residual, previous
    return EXHAUSTED, last, norm, residual, previous


# ----- momentum projection (integrator._project_momentum, docs/solver.md) ---------------------
@njit(cache=True, error_model="numpy")
def momentum(force, q, velocities, out):
    """``out[c] = [L, H]`` (k, 6) of the velocity field ``velocities[c]`` (system.momentum_vector):
    the groups that carry momentum (base and arrays, node bodies, backbone inertia)."""
    kind, n_loc, n_par, count, dofs, params = force
    out[:] = 0.0
    d0 = p0 = 0
    for g in range(kind.size):
        n, m, items = n_loc[g], n_par[g], count[g]
        if kind[g] == BASE or kind[g] == NODE_BODIES or kind[g] == BACKBONE_INERTIA:
            add_group_momentum(kind[g], q, velocities, dofs[d0:d0 + items * n].reshape((items, n)),
                               params[p0:p0 + items * m].reshape((items, m)), out)
        d0 += items * n
        p0 += items * m


@njit(cache=True, error_model="numpy")
def arm_energies(force, q, v):
    """``(T, U)`` of the arms (system.energies): the kinetic energy of the node bodies and of the
    backbone's translational mass, ``1/2 vᵀ M v`` with ``M v`` their residual at zero velocity and
    acceleration ``v`` (their velocity terms vanish with the velocity), and the backbone's strain
    energy."""
    kind, n_loc, n_par, count, dofs, params = force
    kinetic = strain = 0.0
    d0 = p0 = 0
    for g in range(kind.size):
        n, m, items, k = n_loc[g], n_par[g], count[g], kind[g]
        if k == NODE_BODIES or k == BACKBONE_INERTIA or k == BACKBONE_ELASTIC:
            ql, vl, zero, mv = np.empty(n), np.empty(n), np.zeros(n), np.empty(n)
            for e in range(items):
                for i in range(n):
                    ql[i], vl[i] = q[dofs[d0 + e * n + i]], v[dofs[d0 + e * n + i]]
                p = params[p0 + e * m:p0 + (e + 1) * m]
                if k == BACKBONE_ELASTIC:
                    strain += backbone_strain_energy(ql, p)
                else:
                    _force(k, ql, zero, vl, p, mv)
                    for i in range(n):
                        kinetic += 0.5 * vl[i] * mv[i]
        d0 += items * n
        p0 += items * m
    return kinetic, strain


@njit(cache=True, error_model="numpy")
def diagnostics(force, q, v, base, edge, cable, out):
    """The computed outputs of a state in one call (system.diagnostics; outputs.output_groups, in
    their order): ``out = [w' (3), edge deflections (n_arrays x 3), energies (6), L (3), H (3), cable
    lengths]`` with the base's body angular velocity ``w' = 2 G(a0) ȧ0``, the arrays' transverse
    deflections ``η_k · edge modes`` (system.edge_deflections), the energies ``[base, arrays kinetic,
    arrays elastic, arms kinetic, arms strain, total]`` (system.energies), the total momentum
    (:func:`momentum`) and the cables' path lengths (system.cable_lengths).  ``base = (n_b, M_b,
    base mass, base inertia (3), modal stiffness)`` (:func:`floating_body_energies` on
    ``q[:n_b]``), ``edge = (first modal coordinate, number of arrays, edge modes (3, n_modes))``, ``cable = (segment
    dofs (N, 14), holes (N, 3), cable of each segment (N,))``."""
    w = _G_times(q[3:7], v, 3)
    for i in range(3):
        out[i] = 2.0 * w[i]
    eta_offset, n_arrays, edge_modes = edge
    n_modes = edge_modes.shape[1]
    at = 3
    for k in range(n_arrays):
        for c in range(3):
            s = 0.0
            for j in range(n_modes):
                s += q[eta_offset + k * n_modes + j] * edge_modes[c, j]
            out[at] = s
            at += 1
    n_b, mass_matrix, base_mass, base_inertia, modal_stiffness = base
    base_t, arrays_t, arrays_u = floating_body_energies(q[:n_b], v[:n_b], mass_matrix, base_mass, base_inertia,
                                                        modal_stiffness)
    arms_t, arms_u = arm_energies(force, q, v)
    energies = (base_t, arrays_t, arrays_u, arms_t, arms_u, base_t + (arrays_t + arrays_u) + (arms_t + arms_u))
    for i in range(6):
        out[at + i] = energies[i]
    moments = np.empty((1, 6))
    momentum(force, q, v.reshape((1, v.size)), moments)
    for i in range(6):
        out[at + 6 + i] = moments[0, i]
    lengths = out[at + 12:]  # the rest: one per cable
    for i in range(lengths.size):  # a loop: slice assignments take seconds to compile
        lengths[i] = 0.0
    add_cable_lengths(q, cable[0], cable[1], cable[2], lengths)


@njit(cache=True, error_model="numpy")
def rigid_velocity_basis(points, quats, q, basis):
    """``basis (n_q, 6)`` (system.rigid_velocity_basis): for every body ``b`` with position dofs
    ``points[b]`` and quaternion dofs ``quats[b]``, ``dr = δV + δΩ x r`` and ``da = E(a)ᵀ δΩ / 2``
    (``E(a) = [-v, a0 I + skew(v)]``)."""
    basis[:, :] = 0.0
    for b in range(points.shape[0]):
        i, j, k = points[b, 0], points[b, 1], points[b, 2]
        x, y, z = q[i], q[j], q[k]
        basis[i, 0], basis[j, 1], basis[k, 2] = 1.0, 1.0, 1.0
        basis[j, 3], basis[k, 3] = -z, y  # e_x x r
        basis[k, 4], basis[i, 4] = -x, z  # e_y x r
        basis[i, 5], basis[j, 5] = -y, x  # e_z x r
        a0, v = q[quats[b, 0]], (q[quats[b, 1]], q[quats[b, 2]], q[quats[b, 3]])
        for c in range(3):
            basis[quats[b, 0], 3 + c] = -0.5 * v[c]
            basis[quats[b, 1 + c], 3 + c] = 0.5 * a0
        # E[c, 1 + i] += skew(v)[c, i]: skew(v) = [[0, -v3, v2], [v3, 0, -v1], [-v2, v1, 0]]
        basis[quats[b, 2], 3] += -0.5 * v[2]
        basis[quats[b, 3], 3] += 0.5 * v[1]
        basis[quats[b, 1], 4] += 0.5 * v[2]
        basis[quats[b, 3], 4] += -0.5 * v[0]
        basis[quats[b, 1], 5] += -0.5 * v[1]
        basis[quats[b, 2], 5] += 0.5 * v[0]


@njit(cache=True, error_model="numpy")
def momentum_step(force, points, quats, q, v, momentum_old, rate1, alpha_m, alpha_f, gamma, h, momentum_new):
    """The momentum projection of one step (integrator._project_momentum) in one call.

    The target momentum by the generalized-α recurrences from ``momentum_old = [p, p_a, F]``
    (3, 6) with the new external rate ``F+ = rate1``: ``(1-α_m) p_a+ + α_m p_a = (1-α_f) F+ + α_f F``,
    ``p+ = p + h (1-γ) p_a + h γ p_a+``; ``momentum_new`` gets ``[p+, p_a+, F+]``.  Returns
    ``v + R Λ⁻¹ (p+ - Rᵀ M v)``, ``Λ = Rᵀ M R``: the smallest change of ``v`` in the mass metric
    with the momentum ``p+``, with ``R`` the rigid-motion fields of :func:`rigid_velocity_basis` and
    the momenta of :func:`momentum`.  ``Λ``, the locked inertia of the whole system, is symmetric
    positive definite: Cholesky."""
    for i in range(6):
        p_a1 = ((1.0 - alpha_f) * rate1[i] + alpha_f * momentum_old[2, i] - alpha_m * momentum_old[1, i]) \
            / (1.0 - alpha_m)
        momentum_new[0, i] = momentum_old[0, i] + h * ((1.0 - gamma) * momentum_old[1, i] + gamma * p_a1)
        momentum_new[1, i] = p_a1
        momentum_new[2, i] = rate1[i]
    target = momentum_new[0]
    n_q = q.size
    basis = np.empty((n_q, 6))
    rigid_velocity_basis(points, quats, q, basis)
    fields = np.empty((7, n_q))
    for i in range(n_q):  # loops: slice assignments take seconds to compile
        for k in range(6):
            fields[k, i] = basis[i, k]
        fields[6, i] = v[i]
    moments = np.empty((7, 6))
    momentum(force, q, fields, moments)  # row k: the momentum of field k; Λ[i, k] = moments[k, i]
    chol = np.zeros((6, 6))
    for i in range(6):
        for k in range(i + 1):
            s = moments[k, i]
            for m in range(k):
                s -= chol[i, m] * chol[k, m]
            chol[i, k] = np.sqrt(s) if i == k else s / chol[k, k]
    weights = np.empty(6)
    for i in range(6):  # Λ x = target - Rᵀ M v: forward, then backward
        s = target[i] - moments[6, i]
        for m in range(i):
            s -= chol[i, m] * weights[m]
        weights[i] = s / chol[i, i]
    for i in range(5, -1, -1):
        s = weights[i]
        for m in range(i + 1, 6):
            s -= chol[m, i] * weights[m]
        weights[i] = s / chol[i, i]
    out = v.copy()
    for i in range(n_q):
        for k in range(6):
            out[i] += basis[i, k] * weights[k]
    return out


# ----- sparse triangular solves over SuperLU's factors --------------------------------------
@njit(cache=True, error_model="numpy")
def lu_solve(l_data, l_indices, l_indptr, u_data, u_indices, u_indptr, perm_r, perm_c, b, x):
    """``x = A⁻¹ b`` from SuperLU's ``Pr A Pc = L U`` (scipy's ``splu``: ``L`` unit lower and ``U``
    upper triangular, CSC with sorted indices, so the diagonal is the first entry of an ``L``
    column and the last of a ``U`` column): ``L U y = Pr b``, ``x = Pc y``."""
    n = b.size
    y = np.empty(n)
    for j in range(n):
        y[perm_r[j]] = b[j]
    for j in range(n):  # forward: L has a unit diagonal
        yj = y[j]
        for k in range(l_indptr[j] + 1, l_indptr[j + 1]):
            y[l_indices[k]] -= l_data[k] * yj
    for j in range(n - 1, -1, -1):  # backward
        last = u_indptr[j + 1] - 1
        y[j] /= u_data[last]
        yj = y[j]
        for k in range(u_indptr[j], last):
            y[u_indices[k]] -= u_data[k] * yj
    for i in range(n):
        x[i] = y[perm_c[i]]
