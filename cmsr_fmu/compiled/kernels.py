"""Compiled item kernels of the force and constraint groups, and the drivers that run a whole
group in one call (docs/performance.md, "Compiled core").

The numpy kernels of ``cmsr_fmu/components`` and ``cmsr_fmu/constraints.py`` are the
reference; these are the same formulas as scalar loops (tests/test_compiled.py compares them
to 1e-12).  Protocols:

- force item ``f(q, v, dv, p, out)``: local coordinates, velocities and accelerations of one
  item (element, body, segment), all of one dtype (float64, or complex128 for the complex
  step), ``p`` the item's float64 parameters; writes its residual contribution into ``out``;
- constraint item ``c(q, p, phi, jac)``: writes ``Φ`` and ``Φ_q``.

A driver takes the group's *kind* (an integer, dispatched in :func:`_force` / :func:`_constraint`)
rather than the kernel itself: numba cannot cache functions that take functions as arguments.
Tangents are exact by complex step inside the compiled loops (``STEP = 1e-30``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..components.backbone import GAUSS_POINTS, GAUSS_WEIGHTS, hermite_shape
from ..derivatives import STEP
from .backbone_kernels import (
    _axis_e1,
    _F_times,
    _mass_row,
    backbone_elastic,
    backbone_inertia,
    backbone_inertia_velocity,
    quotient,
)
from .codes import BACKBONE_ELASTIC, BACKBONE_INERTIA, BASE, CABLES, FIXED_POSE, NODE_BODIES, ROOT_CLAMP, UNIT_NORM

_INT0 = np.ascontiguousarray(GAUSS_WEIGHTS @ hermite_shape(GAUSS_POINTS, 0))  # ∫ H_a dξ


# ----- quaternion algebra on 4-vectors (model.md §2), complex-safe --------------------------
@njit(error_model="numpy", inline="always")
def _rotate(a0, v0, v1, v2, h0, h1, h2):
    """``A(a) h`` as a tuple, ``a = [a0, v]``: ``(a0² - v·v) h + 2 v (v·h) + 2 a0 v x h``."""
    s = a0 * a0 - (v0 * v0 + v1 * v1 + v2 * v2)
    vh = 2.0 * (v0 * h0 + v1 * h1 + v2 * h2)
    return (s * h0 + vh * v0 + 2.0 * a0 * (v1 * h2 - v2 * h1),
            s * h1 + vh * v1 + 2.0 * a0 * (v2 * h0 - v0 * h2),
            s * h2 + vh * v2 + 2.0 * a0 * (v0 * h1 - v1 * h0))


@njit(error_model="numpy", inline="always")
def _rotate_directional(a0, v0, v1, v2, c0, w0, w1, w2, h0, h1, h2):
    """``∂(A(a) h)/∂a · c``, ``c = [c0, w]`` (rotations.rotate_directional):
    ``2 [(a0 c0 - v·w) h + v (w·h) + w (v·h) + (a0 w + c0 v) x h]``."""
    s = a0 * c0 - (v0 * w0 + v1 * w1 + v2 * w2)
    wh = w0 * h0 + w1 * h1 + w2 * h2
    vh = v0 * h0 + v1 * h1 + v2 * h2
    x0, x1, x2 = a0 * w0 + c0 * v0, a0 * w1 + c0 * v1, a0 * w2 + c0 * v2
    return (2.0 * (s * h0 + v0 * wh + w0 * vh + x1 * h2 - x2 * h1),
            2.0 * (s * h1 + v1 * wh + w1 * vh + x2 * h0 - x0 * h2),
            2.0 * (s * h2 + v2 * wh + w2 * vh + x0 * h1 - x1 * h0))


@njit(error_model="numpy", inline="always")
def _rotate_gradient(a, h0, h1, h2, e0, e1, e2, sign, out, at):
    """``out[at:at+4] = sign ∂(e · A(a) h)/∂a`` (rotations.rotate_gradient)."""
    a0, v0, v1, v2 = a[0], a[1], a[2], a[3]
    eh = e0 * h0 + e1 * h1 + e2 * h2
    x0, x1, x2 = h1 * e2 - h2 * e1, h2 * e0 - h0 * e2, h0 * e1 - h1 * e0  # h x e
    vh = v0 * h0 + v1 * h1 + v2 * h2
    ve = v0 * e0 + v1 * e1 + v2 * e2
    s2 = 2.0 * sign
    out[at] = s2 * (a0 * eh + v0 * x0 + v1 * x1 + v2 * x2)
    out[at + 1] = s2 * (-v0 * eh + e0 * vh + h0 * ve + a0 * x0)
    out[at + 2] = s2 * (-v1 * eh + e1 * vh + h1 * ve + a0 * x1)
    out[at + 3] = s2 * (-v2 * eh + e2 * vh + h2 * ve + a0 * x2)


@njit(error_model="numpy", inline="always")
def _G_times(a, b, at):
    """``G(a) b[at:at+4]``: ``-v b0 + a0 b_v - v x b_v`` (body angular velocity / 2)."""
    a0, v0, v1, v2 = a[0], a[1], a[2], a[3]
    b0, b1, b2, b3 = b[at], b[at + 1], b[at + 2], b[at + 3]
    return (-v0 * b0 + a0 * b1 - (v1 * b3 - v2 * b2),
            -v1 * b0 + a0 * b2 - (v2 * b1 - v0 * b3),
            -v2 * b0 + a0 * b3 - (v0 * b2 - v1 * b1))


@njit(error_model="numpy", inline="always")
def _add_GT_times(a, y0, y1, y2, scale, out, at):
    """``out[at:at+4] += scale G(a)ᵀ y``: ``G(a)ᵀ y = [-v·y, a0 y + v x y]``."""
    a0, v0, v1, v2 = a[0], a[1], a[2], a[3]
    out[at] += scale * -(v0 * y0 + v1 * y1 + v2 * y2)
    out[at + 1] += scale * (a0 * y0 + v1 * y2 - v2 * y1)
    out[at + 2] += scale * (a0 * y1 + v2 * y0 - v0 * y2)
    out[at + 3] += scale * (a0 * y2 + v0 * y1 - v1 * y0)


# ----- force items ---------------------------------------------------------------------------
@njit(error_model="numpy")
def node_bodies(q, v, dv, p, out):
    """Rigid body on a node (model.md §2, §7; bodies.rigid_body_inertia_force), local ``[r, a]``,
    ``p = [m, J_axial, J_t, J_t]``: ``[m r̈, 4 Gᵀ J G ä + 8 G(ȧ)ᵀ J G ȧ]``."""
    a, da = q[3:7], v[3:7]
    for i in range(3):
        out[i] = p[0] * dv[i]
    w = _G_times(a, v, 3)  # body angular velocity / 2
    dw = _G_times(a, dv, 3)  # its rate / 2 (G(ȧ) ȧ = 0)
    for i in range(4):
        out[3 + i] = 0.0
    _add_GT_times(a, p[1] * dw[0], p[2] * dw[1], p[3] * dw[2], 4.0, out, 3)
    _add_GT_times(da, p[1] * w[0], p[2] * w[1], p[3] * w[2], 8.0, out, 3)


@njit(error_model="numpy")
def node_bodies_velocity(q, v, w, p, out):
    """``∂f/∂v · w`` of :func:`node_bodies`, in real arithmetic (exact): its velocity term
    ``8 G(ȧ)ᵀ J G(a) ȧ`` is quadratic in ``ȧ``, so it is ``8 G(w_a)ᵀ J G(a) ȧ + 8 G(ȧ)ᵀ J G(a) w_a``."""
    w_body = _G_times(q[3:7], v, 3)  # body angular velocity / 2
    dw_body = _G_times(q[3:7], w, 3)  # its derivative along w
    for i in range(7):
        out[i] = 0.0
    _add_GT_times(w[3:7], p[1] * w_body[0], p[2] * w_body[1], p[3] * w_body[2], 8.0, out, 3)
    _add_GT_times(v[3:7], p[1] * dw_body[0], p[2] * dw_body[1], p[3] * dw_body[2], 8.0, out, 3)


@njit(error_model="numpy", inline="always")
def _segment_vector(q, h0, h1, h2):
    """``p_k+1 - p_k`` of a cable segment (cables.segment_vector), local ``[r_k, a_k, r_k+1, a_k+1]``."""
    b = _rotate(q[3], q[4], q[5], q[6], h0, h1, h2)
    c = _rotate(q[10], q[11], q[12], q[13], h0, h1, h2)
    return q[7] + c[0] - q[0] - b[0], q[8] + c[1] - q[1] - b[1], q[9] + c[2] - q[2] - b[2]


@njit(error_model="numpy")
def cables(q, v, dv, p, out):
    """Cable segment (model.md §9; cables.segment_residual), local ``[r_k, a_k, r_k+1, a_k+1]``,
    ``p = [T, h (3)]``: ``+T ∂ℓ/∂q`` with ``ℓ = |r_k+1 + A(a_k+1) h - r_k - A(a_k) h|``; a slack
    segment (``T = 0``, most of them in a run that pulls one cable) is skipped: zero, exactly."""
    t = p[0]
    if t == 0.0:
        for i in range(14):
            out[i] = 0.0
        return
    h0, h1, h2 = p[1], p[2], p[3]
    d0, d1, d2 = _segment_vector(q, h0, h1, h2)
    inv = quotient(1.0, np.sqrt(d0 * d0 + d1 * d1 + d2 * d2))  # (a zero length: NaN, not an exception)
    e0, e1, e2 = d0 * inv, d1 * inv, d2 * inv  # unit vector from hole k to hole k+1
    out[0], out[1], out[2] = -t * e0, -t * e1, -t * e2
    out[7], out[8], out[9] = t * e0, t * e1, t * e2
    _rotate_gradient(q[3:7], h0, h1, h2, e0, e1, e2, -t, out, 3)
    _rotate_gradient(q[10:14], h0, h1, h2, e0, e1, e2, t, out, 10)


@njit(cache=True, error_model="numpy")
def add_cable_lengths(q, dofs, holes, cable_of_segment, out):
    """``out[c] += |p_k+1 - p_k|`` over the segments of every cable (system.cable_lengths)."""
    local = np.empty(14)
    for s in range(dofs.shape[0]):
        for i in range(14):
            local[i] = q[dofs[s, i]]
        d0, d1, d2 = _segment_vector(local, holes[s, 0], holes[s, 1], holes[s, 2])
        out[cable_of_segment[s]] += np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(error_model="numpy")
def base(q, v, dv, p, out):
    """Base + arrays (model.md §4, §5; base.floating_body_residual), local ``[r0, a0, η (n)]``,
    ``p = [f (3), τ (3), M_b ((6+n)², row-major), 2ζω (n), ω² (n)]``."""
    n = q.size - 7
    nb = 6 + n
    a, da = q[3:7], v[3:7]
    # ν = [A0ᵀ ṙ0, 2 G(a0) ȧ0, η̇],  ν̇ = [Ȧ0ᵀ ṙ0 + A0ᵀ r̈0, 2 G(a0) ä0, η̈];  A0ᵀ = A(a0*)
    nu = np.empty_like(q[:nb])
    dnu = np.empty_like(q[:nb])
    u = _rotate(a[0], -a[1], -a[2], -a[3], v[0], v[1], v[2])
    du = _rotate(a[0], -a[1], -a[2], -a[3], dv[0], dv[1], dv[2])
    dut = _rotate_directional(a[0], -a[1], -a[2], -a[3], da[0], -da[1], -da[2], -da[3], v[0], v[1], v[2])
    for i in range(3):
        nu[i] = u[i]
        dnu[i] = du[i] + dut[i]
    w = _G_times(a, v, 3)
    dw = _G_times(a, dv, 3)
    for i in range(3):
        nu[3 + i] = 2.0 * w[i]
        dnu[3 + i] = 2.0 * dw[i]
    for j in range(n):
        nu[6 + j] = v[7 + j]
        dnu[6 + j] = dv[7 + j]
    # p = M_b ν, ṗ = M_b ν̇
    mom = np.zeros_like(nu)
    dmom = np.zeros_like(nu)
    for i in range(nb):
        for j in range(nb):
            m = p[6 + i * nb + j]
            mom[i] += m * nu[j]
            dmom[i] += m * dnu[j]
    # F_r0 = A0 (ṗ_u - f) + Ȧ0 p_u
    fr = _rotate(a[0], a[1], a[2], a[3], dmom[0] - p[0], dmom[1] - p[1], dmom[2] - p[2])
    fd = _rotate_directional(a[0], a[1], a[2], a[3], da[0], da[1], da[2], da[3], mom[0], mom[1], mom[2])
    for i in range(3):
        out[i] = fr[i] + fd[i]
    # F_a0 = 2 G(a0)ᵀ (ṗ_w - τ) + 4 G(ȧ0)ᵀ p_w - ∂(ṙ0 · A(a0) p_u)/∂a0
    _rotate_gradient(a, mom[0], mom[1], mom[2], v[0], v[1], v[2], -1.0, out, 3)
    _add_GT_times(a, dmom[3] - p[3], dmom[4] - p[4], dmom[5] - p[5], 2.0, out, 3)
    _add_GT_times(da, mom[3], mom[4], mom[5], 4.0, out, 3)
    # F_η = ṗ_η + 2ζω η̇ + ω² η (model.md §5.4)
    off = 6 + nb * nb
    for j in range(n):
        out[7 + j] = dmom[6 + j] + p[off + j] * v[7 + j] + p[off + n + j] * q[7 + j]


@njit(error_model="numpy", inline="always")
def _quasi_velocity(q, v):
    """``ν = [A0ᵀ ṙ0, 2 G(a0) ȧ0, η̇]`` of base + arrays (base.quasi_velocities), local ``[r0, a0, η]``."""
    nu = np.empty(q.size - 1)
    u = _rotate(q[3], -q[4], -q[5], -q[6], v[0], v[1], v[2])
    w = _G_times(q[3:7], v, 3)
    for i in range(3):
        nu[i], nu[3 + i] = u[i], 2.0 * w[i]
    for j in range(6, nu.size):  # a loop: the first slice assignment of a process takes seconds to compile
        nu[j] = v[j + 1]
    return nu


@njit(cache=True, error_model="numpy")
def floating_body_energies(q, v, Mb, base_mass, base_inertia, modal_stiffness):
    """``(base kinetic, arrays kinetic, arrays elastic)`` (base.floating_body_energies): ``1/2 νᵀ M_b ν``
    less the base's own ``1/2 m_B |u|² + 1/2 wᵀ J_B w``, and ``1/2 Σ ω_j² η_j²``."""
    n = q.size - 7
    nu = _quasi_velocity(q, v)
    total = 0.0
    for i in range(6 + n):
        for j in range(6 + n):
            total += 0.5 * nu[i] * Mb[i, j] * nu[j]
    own = 0.0
    for i in range(3):
        own += 0.5 * (base_mass * nu[i] * nu[i] + base_inertia[i] * nu[3 + i] * nu[3 + i])
    elastic = 0.0
    for j in range(n):
        elastic += 0.5 * modal_stiffness[j] * q[7 + j] * q[7 + j]
    return own, total - own, elastic


@njit(error_model="numpy", inline="always")  # inlined: a call per item cost ~0.1 µs
def _force(kind, q, v, dv, p, out):
    if kind == BASE:
        base(q, v, dv, p, out)
    elif kind == NODE_BODIES:
        node_bodies(q, v, dv, p, out)
    elif kind == BACKBONE_INERTIA:
        backbone_inertia(q, v, dv, p, out)
    elif kind == BACKBONE_ELASTIC:
        backbone_elastic(q, v, dv, p, out)
    elif kind == CABLES:
        cables(q, v, dv, p, out)
    else:
        raise ValueError("unknown force kind")


# ----- constraint items (model.md §8; constraints.py) ---------------------------------------
@njit(error_model="numpy")
def unit_norm(q, p, phi, jac):
    """``a·a - 1`` and ``2 aᵀ``."""
    phi[0] = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] - 1.0
    for i in range(4):
        jac[0, i] = 2.0 * q[i]


@njit(error_model="numpy")
def root_clamp(q, p, phi, jac):
    """``[r1 - r0 - A(a0) d_m, a1 - a0 ⊗ a_m]`` on ``[r0, a0, r1, a1]``, ``p = [d_m (3), a_m (4)]``."""
    a0 = q[3:7]
    d = _rotate(a0[0], a0[1], a0[2], a0[3], p[0], p[1], p[2])
    for i in range(3):
        phi[i] = q[7 + i] - q[i] - d[i]
    m0, m1, m2, m3 = p[3], p[4], p[5], p[6]
    # a0 ⊗ a_m = R(a_m) a0 (rotations.right_product_matrix)
    R = ((m0, -m1, -m2, -m3), (m1, m0, m3, -m2), (m2, -m3, m0, m1), (m3, m2, -m1, m0))
    jac[:, :] = 0.0
    for i in range(4):
        s = R[i][0] * a0[0] + R[i][1] * a0[1] + R[i][2] * a0[2] + R[i][3] * a0[3]
        phi[3 + i] = q[10 + i] - s
        for j in range(4):
            jac[3 + i, 3 + j] = -R[i][j]
        jac[3 + i, 10 + i] = 1.0
    for i in range(3):
        jac[i, i] = -1.0
        jac[i, 7 + i] = 1.0
    # -∂(A(a0) d_m)/∂a0 (rotations.rotate_derivative): column k is the rate along e_k
    h0, h1, h2 = p[0], p[1], p[2]
    x, y, z = a0[1], a0[2], a0[3]
    s0 = a0[0]
    jac[0, 3] = -2.0 * (s0 * h0 + y * h2 - z * h1)
    jac[1, 3] = -2.0 * (s0 * h1 + z * h0 - x * h2)
    jac[2, 3] = -2.0 * (s0 * h2 + x * h1 - y * h0)
    vh = 2.0 * (x * h0 + y * h1 + z * h2)
    vv = (x, y, z)
    hh = (h0, h1, h2)
    for i in range(3):
        for j in range(3):
            jac[i, 4 + j] = -2.0 * (vv[i] * hh[j] - hh[i] * vv[j])
        jac[i, 4 + i] -= vh
    jac[0, 5] -= 2.0 * s0 * h2
    jac[0, 6] += 2.0 * s0 * h1
    jac[1, 4] += 2.0 * s0 * h2
    jac[1, 6] -= 2.0 * s0 * h0
    jac[2, 4] -= 2.0 * s0 * h1
    jac[2, 5] += 2.0 * s0 * h0


@njit(error_model="numpy")
def fixed_pose(q, p, phi, jac):
    """``[r0, a0] - reference`` and ``I`` (the base held in inertial space)."""
    jac[:, :] = 0.0
    for i in range(7):
        phi[i] = q[i] - p[i]
        jac[i, i] = 1.0


@njit(error_model="numpy", inline="always")  # inlined: a call per item cost ~0.1 µs
def _constraint(kind, q, p, phi, jac):
    if kind == UNIT_NORM:
        unit_norm(q, p, phi, jac)
    elif kind == ROOT_CLAMP:
        root_clamp(q, p, phi, jac)
    elif kind == FIXED_POSE:
        fixed_pose(q, p, phi, jac)
    else:
        raise ValueError("unknown constraint kind")


# ----- drivers: one call per group -----------------------------------------------------------
@njit(cache=True, error_model="numpy")
def add_group_residual(kind, q, v, dv, dofs, params, r):
    """``r[dofs[e]] += f(q[dofs[e]], v[..], dv[..], params[e])`` over the items ``e`` of a group."""
    n = dofs.shape[1]
    ql, vl, dl, out = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for e in range(dofs.shape[0]):
        for i in range(n):
            k = dofs[e, i]
            ql[i], vl[i], dl[i] = q[k], v[k], dv[k]
        _force(kind, ql, vl, dl, params[e], out)
        for i in range(n):
            r[dofs[e, i]] += out[i]


@njit(error_model="numpy")
def _body_jacobian(kind, argument, q, v, p, out):
    """``out = ∂f/∂dv = M(q)`` (``argument`` 2) or ``∂f/∂v`` (1), (n, n), of a body item (NODE_BODIES,
    BACKBONE_INERTIA), exact like the complex step, in real arithmetic: its force is ``M(q) dv`` plus
    velocity terms quadratic in ``v``, so column ``j`` of ``M`` is the force at ``v = 0``, ``dv = e_j``
    (as ``arm_energies`` uses it), and that of ``∂f/∂v`` the velocity terms' derivative along ``e_j``."""
    n = q.size
    zero, unit, column = np.zeros(n), np.zeros(n), np.empty(n)
    for j in range(n):
        unit[j] = 1.0
        if argument == 2 and kind == NODE_BODIES:
            node_bodies(q, zero, unit, p, column)
        elif argument == 2:
            backbone_inertia(q, zero, unit, p, column)
        elif kind == NODE_BODIES:
            node_bodies_velocity(q, v, unit, p, column)
        else:
            backbone_inertia_velocity(q, v, unit, p, column)
        unit[j] = 0.0
        for i in range(n):
            out[i, j] = column[i]


@njit(cache=True, error_model="numpy")
def group_jacobians(kind, q, v, dv, dofs, params, which, out):
    """``out[w, e] = ∂f_e/∂(argument which[w])`` (0: q, 1: v, 2: dv), ``(len(which), N, n, n)``,
    exact: by complex step, those along v and dv of body items by :func:`_body_jacobian`."""
    n = dofs.shape[1]
    args = np.empty((3, n), dtype=np.complex128)
    res = np.empty(n, dtype=np.complex128)
    ql, vl = np.empty(n), np.empty(n)
    for e in range(dofs.shape[0]):
        for i in range(n):
            k = dofs[e, i]
            args[0, i], args[1, i], args[2, i] = q[k], v[k], dv[k]
            ql[i], vl[i] = q[k], v[k]
        for w in range(which.size):
            if which[w] > 0 and (kind == NODE_BODIES or kind == BACKBONE_INERTIA):
                _body_jacobian(kind, which[w], ql, vl, params[e], out[w, e])
                continue
            row = args[which[w]]
            for j in range(n):
                row[j] += 1j * STEP
                _force(kind, args[0], args[1], args[2], params[e], res)
                row[j] -= 1j * STEP
                for i in range(n):
                    out[w, e, i, j] = res[i].imag / STEP


@njit(cache=True, error_model="numpy")
def group_constraints(kind, q, dofs, params, phi, jac):
    """``Φ`` (N, m) and ``Φ_q`` (N, m, n) of a constraint group."""
    n = dofs.shape[1]
    ql = np.empty(n)
    for e in range(dofs.shape[0]):
        for i in range(n):
            ql[i] = q[dofs[e, i]]
        _constraint(kind, ql, params[e], phi[e], jac[e])


@njit(cache=True, error_model="numpy")
def group_constraint_derivatives(kind, q, dofs, params, weights, transpose, out):
    """Complex-step Jacobians of constraint products: ``∂(Φ_qᵀ w)/∂q`` (N, n, n) with ``transpose``
    (the multiplier-weighted Hessian, ``w = λ`` (N, m)), else ``∂(Φ_q w)/∂q`` (N, m, n) (the
    velocity Jacobian ``Z``, ``w = v`` local (N, n))."""
    n = dofs.shape[1]
    m = out.shape[1] if not transpose else weights.shape[1]
    x = np.empty(n, dtype=np.complex128)
    phi = np.empty(m, dtype=np.complex128)
    jac = np.empty((m, n), dtype=np.complex128)
    for e in range(dofs.shape[0]):
        for i in range(n):
            x[i] = q[dofs[e, i]]
        for j in range(n):
            x[j] += 1j * STEP
            _constraint(kind, x, params[e], phi, jac)
            x[j] -= 1j * STEP
            if transpose:
                for i in range(n):
                    s = 0.0
                    for c in range(m):
                        s += (jac[c, i] * weights[e, c]).imag
                    out[e, i, j] = s / STEP
            else:
                for c in range(m):
                    s = 0.0
                    for i in range(n):
                        s += (jac[c, i] * weights[e, i]).imag
                    out[e, c, j] = s / STEP


@njit(cache=True, error_model="numpy")
def add_block_product(rows, cols, data, x, transpose, out):
    """``out[rows[e]] += data[e] @ x[cols[e]]``, or with ``transpose`` ``out[cols[e]] += data[e]ᵀ x[rows[e]]``,
    over the local blocks ``data (N, m, n)`` of a sparse operator; ``x``, ``out`` (·, k)."""
    for e in range(data.shape[0]):
        for i in range(data.shape[1]):
            for j in range(data.shape[2]):
                d = data[e, i, j]
                if transpose:
                    for c in range(x.shape[1]):
                        out[cols[e, j], c] += d * x[rows[e, i], c]
                else:
                    for c in range(x.shape[1]):
                        out[rows[e, i], c] += d * x[cols[e, j], c]


# ----- momentum (real only: the momentum projection, docs/solver.md) ---------------------------
@njit(error_model="numpy")
def base_momentum(q, v, p, out):
    """Base + arrays (base.floating_body_momentum): ``A0 p_u`` and ``r0 x A0 p_u + A0 p_w`` with
    ``p = M_b ν`` (parameters as :func:`base`)."""
    nb = q.size - 1
    nu = _quasi_velocity(q, v)
    mom = np.zeros(6)
    for i in range(6):
        for j in range(nb):
            mom[i] += p[6 + i * nb + j] * nu[j]
    lin = _rotate(q[3], q[4], q[5], q[6], mom[0], mom[1], mom[2])
    spin = _rotate(q[3], q[4], q[5], q[6], mom[3], mom[4], mom[5])
    _linear_angular(q[0], q[1], q[2], lin, spin, out)


@njit(error_model="numpy")
def body_momentum(q, v, p, out):
    """Rigid body on a node (bodies.rigid_body_momentum): ``m ṙ`` and ``r x m ṙ + A(a) J w'``."""
    w = _G_times(q[3:7], v, 3)
    spin = _rotate(q[3], q[4], q[5], q[6], 2.0 * p[1] * w[0], 2.0 * p[2] * w[1], 2.0 * p[3] * w[2])
    _linear_angular(q[0], q[1], q[2], (p[0] * v[0], p[0] * v[1], p[0] * v[2]), spin, out)


@njit(error_model="numpy", inline="always")
def _node_tangent(q, v, o):
    """``t = (1 + ε) f(a)`` and ``ṫ = (1 + ε) F(a) ȧ + ε̇ f(a)`` of the node at ``q[o:o+8]``."""
    a = (q[o + 3], q[o + 4], q[o + 5], q[o + 6])
    f = _axis_e1(a)
    fd = _F_times(a, (v[o + 3], v[o + 4], v[o + 5], v[o + 6]))
    s = 1.0 + q[o + 7]
    return (s * f[0], s * f[1], s * f[2]), (s * fd[0] + v[o + 7] * f[0], s * fd[1] + v[o + 7] * f[1],
                                            s * fd[2] + v[o + 7] * f[2])


@njit(error_model="numpy")
def element_momentum(q, v, p, out):
    """Backbone element (backbone.element_momentum), parameters ``[l, ρA]``: ``ρA l Σ_a (∫N_a) ė_a``
    and ``Σ_ab m_ab e_a x ė_b`` over ``e = [r_i, t_i, r_j, t_j]``, ``N = [H1, l H2, H3, l H4]``
    (scalars and tuples only: no array allocated, it runs for every field of the momentum projection)."""
    l, rho_l = p[0], p[1] * p[0]
    t_i, dt_i = _node_tangent(q, v, 0)
    t_j, dt_j = _node_tangent(q, v, 8)
    e = ((q[0], q[1], q[2]), t_i, (q[8], q[9], q[10]), t_j)
    de = ((v[0], v[1], v[2]), dt_i, (v[8], v[9], v[10]), dt_j)
    scale = (1.0, l, 1.0, l)
    lin0 = lin1 = lin2 = ang0 = ang1 = ang2 = 0.0
    for a in range(4):
        m = _mass_row(a, rho_l, scale[a], l, de[0], de[1], de[2], de[3])  # Σ_b m_ab ė_b
        w = rho_l * scale[a] * _INT0[a]
        lin0 += w * de[a][0]
        lin1 += w * de[a][1]
        lin2 += w * de[a][2]
        ang0 += e[a][1] * m[2] - e[a][2] * m[1]
        ang1 += e[a][2] * m[0] - e[a][0] * m[2]
        ang2 += e[a][0] * m[1] - e[a][1] * m[0]
    out[0], out[1], out[2], out[3], out[4], out[5] = lin0, lin1, lin2, ang0, ang1, ang2


@njit(error_model="numpy", inline="always")
def _linear_angular(r0, r1, r2, lin, spin, out):
    """``out = [L, r x L + spin]``."""
    out[0], out[1], out[2] = lin[0], lin[1], lin[2]
    out[3] = r1 * lin[2] - r2 * lin[1] + spin[0]
    out[4] = r2 * lin[0] - r0 * lin[2] + spin[1]
    out[5] = r0 * lin[1] - r1 * lin[0] + spin[2]


@njit(cache=True, error_model="numpy")
def add_group_momentum(kind, q, velocities, dofs, params, out):
    """``out[c] += Σ_e [L, H]_e(q, velocities[c])`` (k, 6) over the items of a group of kind
    BASE, NODE_BODIES or BACKBONE_INERTIA (the bodies that carry momentum)."""
    n = dofs.shape[1]
    ql, vl, res = np.empty(n), np.empty(n), np.empty(6)
    for e in range(dofs.shape[0]):
        for i in range(n):
            ql[i] = q[dofs[e, i]]
        for c in range(velocities.shape[0]):
            for i in range(n):
                vl[i] = velocities[c, dofs[e, i]]
            if kind == BASE:
                base_momentum(ql, vl, params[e], res)
            elif kind == NODE_BODIES:
                body_momentum(ql, vl, params[e], res)
            elif kind == BACKBONE_INERTIA:
                element_momentum(ql, vl, params[e], res)
            else:
                raise ValueError("this kind carries no momentum")
            for i in range(6):
                out[c, i] += res[i]
