"""Compiled backbone rod element (model.md §6): elastic and translational inertia force items.

The numpy kernels ``element_elastic_force`` and ``element_inertia_force`` of
``cmsr_fmu/components/backbone.py`` are the reference; these are the same formulas written as
scalar code (tests/test_compiled_backbone.py compares values and complex-step tangents to 1e-12).

Protocol (force item, as in cmsr_fmu/compiled/kernels.py): ``f(q, v, dv, p, out)``.  ``q``, ``v``,
``dv``, ``out`` are 1-D contiguous arrays of length 16, all of one dtype: float64, or complex128
(the caller takes exact tangents by complex step, ``out.imag / STEP`` at ``x + i STEP e_k``);
``p`` holds the float64 parameters of the element.  Element coordinates
``q = [r_i (3), a_i (4, unit quaternion, scalar first), eps_i, r_j (3), a_j (4), eps_j]``.

- ``backbone_elastic``: ``p = [l, EA, EI, GJ]``; ``out = +∂U/∂q = -element_elastic_force(q, l, section)``
  (the residual contribution); ``v``, ``dv`` unused;
- ``backbone_inertia``: ``p = [l, ρA]``; ``out = element_inertia_force(q, v, dv, l, section)
  = Bᵀ M_e (B q̈ + γ)``.

Complex-safe: only +, -, *, /, sqrt and arctan on the differentiated path (no abs, no
conjugation, no branch on a value), scalars and tuples only (no array allocated).  Every division
whose divisor depends on the state is :func:`quotient`: numba's complex division raises
ZeroDivisionError at a zero divisor, and an exception out of compiled code leaks the arrays of
every function it passes through (numba issue 1549), so a degenerate iterate (a zero tangent or
strain -1, only while Newton diverges) gives NaN tangents instead, as the numpy reference does.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..components.backbone import GAUSS_POINTS, GAUSS_WEIGHTS, hermite_shape

__all__ = ["backbone_elastic", "backbone_inertia", "backbone_inertia_velocity", "backbone_strain_energy", "quotient"]

# 4-point Gauss-Legendre on ξ ∈ [0, 1] and the Hermite derivatives there, (4 Gauss, 4 blocks);
# frozen into the compiled code as constants
_W = np.ascontiguousarray(GAUSS_WEIGHTS, dtype=np.float64)
_N1 = np.ascontiguousarray(hermite_shape(GAUSS_POINTS, 1), dtype=np.float64)  # H_b'(ξ_g)
_N2 = np.ascontiguousarray(hermite_shape(GAUSS_POINTS, 2), dtype=np.float64)  # H_b''(ξ_g)
_N0 = hermite_shape(GAUSS_POINTS, 0)
_MASS0 = np.ascontiguousarray(_N0.T @ (GAUSS_WEIGHTS[:, None] * _N0), dtype=np.float64)  # ∫ H_a H_b dξ
del _N0


# ----- small complex-safe helpers on tuples (3-vectors, quaternions) ---------------------------
@njit(error_model="numpy", inline="always")
def quotient(a, b):
    """``a / b``, NaN where ``b`` is exactly zero (module docstring: numba's complex division
    raises there whatever the error model; a real one gives inf or NaN anyway)."""
    if b == 0.0:
        return a * np.nan
    return a / b


@njit(error_model="numpy", inline="always")
def _dot(x, y):
    """Non-conjugating ``x · y`` of 3-vectors."""
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


@njit(error_model="numpy", inline="always")
def _dot4(x, y):
    """Non-conjugating ``x · y`` of 4-vectors."""
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2] + x[3] * y[3]


@njit(error_model="numpy", inline="always")
def _cross(x, y):
    """``x x y``."""
    return (x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0])


@njit(error_model="numpy", inline="always")
def _scale(s, x):
    """``s x``."""
    return (s * x[0], s * x[1], s * x[2])


@njit(error_model="numpy", inline="always")
def _lin2(a, x, b, y):
    """``a x + b y``."""
    return (a * x[0] + b * y[0], a * x[1] + b * y[1], a * x[2] + b * y[2])


@njit(error_model="numpy", inline="always")
def _acc2(acc, a, x, b, y):
    """``acc + a x + b y``."""
    return (acc[0] + a * x[0] + b * y[0], acc[1] + a * x[1] + b * y[1], acc[2] + a * x[2] + b * y[2])


@njit(error_model="numpy", inline="always")
def _comb3(c0, c1, c2, x0, x1, x2):
    """``Σ_b c_b x_b`` of three 3-vectors."""
    return (
        c0 * x0[0] + c1 * x1[0] + c2 * x2[0],
        c0 * x0[1] + c1 * x1[1] + c2 * x2[1],
        c0 * x0[2] + c1 * x1[2] + c2 * x2[2],
    )


@njit(error_model="numpy", inline="always")
def _comb4(c0, c1, c2, c3, x0, x1, x2, x3):
    """``Σ_b c_b x_b`` of four 3-vectors."""
    return (
        c0 * x0[0] + c1 * x1[0] + c2 * x2[0] + c3 * x3[0],
        c0 * x0[1] + c1 * x1[1] + c2 * x2[1] + c3 * x3[1],
        c0 * x0[2] + c1 * x1[2] + c2 * x2[2] + c3 * x3[2],
    )


@njit(error_model="numpy", inline="always")
def _axis_e1(a):
    """``f(a) = A(a) e1`` (model.md §2, first column of A)."""
    a0, a1, a2, a3 = a
    return (a0 * a0 + a1 * a1 - a2 * a2 - a3 * a3, 2.0 * (a1 * a2 + a0 * a3), 2.0 * (a1 * a3 - a0 * a2))


@njit(error_model="numpy", inline="always")
def _F_times(a, x):
    """``F(a) x`` with ``F = ∂f/∂a`` (3, 4)."""
    a0, a1, a2, a3 = a
    x0, x1, x2, x3 = x
    return (
        2.0 * (a0 * x0 + a1 * x1 - a2 * x2 - a3 * x3),
        2.0 * (a3 * x0 + a2 * x1 + a1 * x2 + a0 * x3),
        2.0 * (-a2 * x0 + a3 * x1 - a0 * x2 + a1 * x3),
    )


@njit(error_model="numpy", inline="always")
def _FT_times(a, g):
    """``F(a)ᵀ g`` (4,) for a 3-vector ``g``."""
    a0, a1, a2, a3 = a
    g0, g1, g2 = g
    return (
        2.0 * (a0 * g0 + a3 * g1 - a2 * g2),
        2.0 * (a1 * g0 + a2 * g1 + a3 * g2),
        2.0 * (-a2 * g0 + a1 * g1 - a0 * g2),
        2.0 * (-a3 * g0 + a0 * g1 + a1 * g2),
    )


@njit(error_model="numpy", inline="always")
def _P_times(a):
    """``P a`` with ``q1 = a_i · (P a_j)`` the first vector component of ``a_i* ⊗ a_j``."""
    return (a[1], -a[0], -a[3], a[2])


# ----- element geometry shared by the elastic force and the strain energy ------------------------
@njit(error_model="numpy", inline="always")
def _element_frame(q, l):
    """Nodal quantities of an element: ``a_i``, ``a_j``, the chord ``d``, ``f(a_i)``, ``f(a_j)``,
    ``1 + ε_i``, ``1 + ε_j``, ``l t_i``, ``l t_j``, the holonomy reference ``u = t_i / |t_i|`` and
    ``|t_i|``."""
    ai = (q[3], q[4], q[5], q[6])
    aj = (q[11], q[12], q[13], q[14])
    # chord d = r_j - r_i: H1' = -H3', H1'' = -H3'' (exactly, also in floating point), so
    # H1 r_i + H3 r_j enters r_ξ, r_ξξ as H3 d; forming d first keeps the full precision of r_ξ for
    # elements far from the origin (|r| >> l), where H1' r_i + H3' r_j would cancel
    d = (q[8] - q[0], q[9] - q[1], q[10] - q[2])
    # nodal tangents t = (1 + eps) f(a); the Hermite functions multiply es = [r_i, l t_i, r_j, l t_j]
    fi = _axis_e1(ai)
    fj = _axis_e1(aj)
    onei = 1.0 + q[7]
    onej = 1.0 + q[15]
    ti = _scale(onei, fi)
    ti_n = np.sqrt(_dot(ti, ti))
    u = (quotient(ti[0], ti_n), quotient(ti[1], ti_n), quotient(ti[2], ti_n))
    return ai, aj, d, fi, fj, onei, onej, _scale(l, ti), _scale(l, _scale(onej, fj)), u, ti_n


@njit(error_model="numpy", inline="always")
def _gauss_point(g, lti, d, ltj, u):
    """At Gauss point ``g``: ``p = r_ξ``, ``p_ξ = r_ξξ`` of ``r(ξ) = r_i + H2 l t_i + H3 d + H4 l t_j``,
    ``c = p x p_ξ``, ``|p|²``, ``|c|²``, ``|p|``, ``u·p``, ``D = |p| (|p| + u·p)`` and the Fuller holonomy
    density ``ψ = [u, p, p_ξ] / D`` (the twist's holonomy is ``h = Σ_g w_g ψ_g``)."""
    px = _comb3(_N1[g, 1], _N1[g, 2], _N1[g, 3], lti, d, ltj)
    pxx = _comb3(_N2[g, 1], _N2[g, 2], _N2[g, 3], lti, d, ltj)
    c = _cross(px, pxx)
    n2 = _dot(px, px)
    n = np.sqrt(n2)
    m = _dot(u, px)
    den = n * (n + m)
    return px, pxx, c, n2, _dot(c, c), n, m, den, quotient(_dot(u, c), den)


@njit(error_model="numpy", inline="always")
def _relative_rotation(ai, aj):
    """``P a_i``, ``P a_j`` and the first two components ``q0 = a_i·a_j``, ``q1 = a_i·(P a_j)`` of
    ``a_i* ⊗ a_j``: the relative twist about the tangent is ``2 arctan(q1/q0)``."""
    paj = _P_times(aj)
    return _P_times(ai), paj, _dot4(ai, aj), _dot4(ai, paj)


@njit(error_model="numpy")
def backbone_strain_energy(q, p):
    """``U = 1/2 ∫ [EA ε² + EI κ_b² + GJ κ_t²] ds`` of one element (backbone.element_strain_energy),
    ``p = [l, EA, EI, GJ]``: the energy whose gradient is :func:`backbone_elastic`."""
    l, ea, ei, gj = p[0], p[1], p[2], p[3]
    ai, aj, d, fi, fj, onei, onej, lti, ltj, u, ti_n = _element_frame(q, l)
    energy = 0.0
    hol = 0.0
    for g in range(4):
        px, pxx, c, n2, c2, n, m, den, psi = _gauss_point(g, lti, d, ltj, u)
        hol += _W[g] * psi
        strain = n / l - 1.0
        energy += _W[g] * 0.5 * l * (ea * strain * strain + quotient(ei * c2, l * l * n2 * n2))
    pai, paj, q0, q1 = _relative_rotation(ai, aj)
    theta = 2.0 * np.arctan(quotient(q1, q0)) - hol
    return energy + 0.5 * gj * theta * theta / l


# ----- force items ---------------------------------------------------------------------------
@njit(error_model="numpy")
def backbone_elastic(q, v, dv, p, out):
    """``out = +∂U/∂q`` of ``U = 1/2 ∫ [EA ε² + EI κ_b² + GJ κ_t²] ds`` (model.md §6;
    ``-backbone.element_elastic_force``), ``p = [l, EA, EI, GJ]``; ``v``, ``dv`` unused."""
    l, ea, ei, gj = p[0], p[1], p[2], p[3]
    ai, aj, d, fi, fj, onei, onej, lti, ltj, u, ti_n = _element_frame(q, l)

    # Gauss loop.  ∂U/∂p and ∂U/∂p_ξ (p = r_ξ) are linear in the torque τ = ∂U/∂θ, which needs
    # the holonomy h = Σ w ψ of all Gauss points: accumulate the τ-free part (g*) and the part per
    # unit τ (h*) on the blocks es, and ∂U/∂u per unit τ (gu); combine after the loop
    zero = 0.0 * q[0]
    z3 = (zero, zero, zero)
    g1, g2, g3 = z3, z3, z3  # ∂U/∂r_i = -∂U/∂r_j (g2): no g0
    h1, h2, h3 = z3, z3, z3
    gu = z3
    hol = zero
    for g in range(4):
        w = _W[g]
        px, pxx, c, n2, c2, n, m, den, psi = _gauss_point(g, lti, d, ltj, u)
        pp2 = _dot(pxx, pxx)  # |p_ξ|²
        pdp = _dot(px, pxx)  # p·p_ξ
        hol += w * psi
        # axial w_a = l/2 EA (n/l - 1)²: ∂/∂p = EA (1/l - 1/n) p
        # bending w_b = EI |p x p_ξ|² / (2 l n⁴), k_b = EI / (l n⁴):
        #   ∂/∂p = k_b [(|p_ξ|² - 2 |c|²/n²) p - (p·p_ξ) p_ξ],  ∂/∂p_ξ = k_b [n² p_ξ - (p·p_ξ) p]
        kb = quotient(ei / l, n2 * n2)
        s_p = ea * (1.0 / l - quotient(1.0, n)) + kb * (pp2 - quotient(2.0 * c2, n2))
        gp = _lin2(s_p, px, -(kb * pdp), pxx)
        gpp = _lin2(kb * n2, pxx, -(kb * pdp), px)
        # torsion per unit τ, -∂ψ/∂.: -∂ψ/∂p = (u x p_ξ)/D + ψ (2 + (u·p)/n) p/D + ψ n u/D,
        # -∂ψ/∂p_ξ = -(u x p)/D, -∂ψ/∂u = (ψ n p - c)/D
        tpd = quotient(1.0, den)
        tpsi = tpd * psi
        uxp = _cross(u, px)
        uxpp = _cross(u, pxx)
        hp = _acc2(_scale(tpsi * (2.0 + quotient(m, n)), px), tpd, uxpp, tpsi * n, u)
        hpp = _scale(-tpd, uxp)
        gu = _acc2(gu, w * tpsi * n, px, -(w * tpd), c)
        # to the blocks: ∂/∂es_b += w_g (H_b'(ξ_g) ∂/∂p + H_b''(ξ_g) ∂/∂p_ξ), b = l t_i, r_j, l t_j
        a1, a2, a3 = w * _N1[g, 1], w * _N1[g, 2], w * _N1[g, 3]
        b1, b2, b3 = w * _N2[g, 1], w * _N2[g, 2], w * _N2[g, 3]
        g1 = _acc2(g1, a1, gp, b1, gpp)
        g2 = _acc2(g2, a2, gp, b2, gpp)
        g3 = _acc2(g3, a3, gp, b3, gpp)
        h1 = _acc2(h1, a1, hp, b1, hpp)
        h2 = _acc2(h2, a2, hp, b2, hpp)
        h3 = _acc2(h3, a3, hp, b3, hpp)

    # relative twist θ = κ_t l = 2 arctan(q1/q0) - h, q = a_i* ⊗ a_j: q0 = a_i·a_j, q1 = a_i·(P a_j);
    # torsion energy GJ θ²/(2 l), torque τ = ∂U/∂θ = GJ θ / l
    pai, paj, q0, q1 = _relative_rotation(ai, aj)
    theta = 2.0 * np.arctan(quotient(q1, q0)) - hol
    tau = gj * theta / l
    # ∂U/∂[r_i, t_i, r_j, t_j] (∂/∂t = l ∂/∂(l t))
    gti = _scale(l, _lin2(1.0, g1, tau, h1))
    grj = _lin2(1.0, g2, tau, h2)
    gtj = _scale(l, _lin2(1.0, g3, tau, h3))
    # holonomy through u = t_i/|t_i|: ∂U/∂t_i += (I - u uᵀ) ∂U/∂u / |t_i|
    gu = _scale(tau, gu)
    ugu = _dot(u, gu)
    gti = (
        gti[0] + quotient(gu[0] - u[0] * ugu, ti_n),
        gti[1] + quotient(gu[1] - u[1] * ugu, ti_n),
        gti[2] + quotient(gu[2] - u[2] * ugu, ti_n),
    )
    # through t = (1 + eps) f(a) (Bᵀ): ∂U/∂a = (1 + eps) F(a)ᵀ ∂U/∂t, ∂U/∂eps = f(a)·∂U/∂t;
    # plus the twist angle: τ ∂φ/∂a, ∂φ/∂a = 2 (q0 ∂q1/∂a - q1 ∂q0/∂a)/(q0² + q1²) with
    # ∂q0/∂a_i = a_j, ∂q1/∂a_i = P a_j, ∂q0/∂a_j = a_i, ∂q1/∂a_j = -P a_i
    k = quotient(2.0 * tau, q0 * q0 + q1 * q1)
    kq0 = k * q0
    kq1 = k * q1
    gai = _FT_times(ai, gti)
    gaj = _FT_times(aj, gtj)
    for i in range(3):
        out[i] = -grj[i]
        out[8 + i] = grj[i]
    for i in range(4):
        out[3 + i] = onei * gai[i] + kq0 * paj[i] - kq1 * aj[i]
        out[11 + i] = onej * gaj[i] - kq0 * pai[i] - kq1 * ai[i]
    out[7] = _dot(fi, gti)
    out[15] = _dot(fj, gtj)


@njit(error_model="numpy", inline="always")
def _tangent_acceleration(q, v, dv, k):
    """``d²t/dt² = (1+eps) F(a) ä + ε̈ f(a) + γ_t`` of the node at ``q[k:k+8]`` (model.md §6):
    ``B q̈`` plus the velocity term ``γ_t = 2 ε̇ F(a) ȧ + (1+eps) F(ȧ) ȧ``."""
    a = (q[k + 3], q[k + 4], q[k + 5], q[k + 6])
    da = (v[k + 3], v[k + 4], v[k + 5], v[k + 6])
    dda = (dv[k + 3], dv[k + 4], dv[k + 5], dv[k + 6])
    onep = 1.0 + q[k + 7]
    fa = _axis_e1(a)
    fa_dda = _F_times(a, dda)
    fa_da = _F_times(a, da)
    fda_da = _F_times(da, da)
    s = 2.0 * v[k + 7]
    return (
        (onep * fa_dda[0] + dv[k + 7] * fa[0]) + (s * fa_da[0] + onep * fda_da[0]),
        (onep * fa_dda[1] + dv[k + 7] * fa[1]) + (s * fa_da[1] + onep * fda_da[1]),
        (onep * fa_dda[2] + dv[k + 7] * fa[2]) + (s * fa_da[2] + onep * fda_da[2]),
    )


@njit(error_model="numpy", inline="always")
def _velocity_term_derivative(q, v, w, k):
    """``∂γ_t/∂v · w`` of the node at ``q[k:k+8]``: ``γ_t = 2 ε̇ F(a) ȧ + (1+eps) F(ȧ) ȧ`` is quadratic
    in the velocity and ``F(x) y = F(y) x``, so it is ``2 (ε̇ F(a) w_a + w_eps F(a) ȧ + (1+eps) F(ȧ) w_a)``."""
    a = (q[k + 3], q[k + 4], q[k + 5], q[k + 6])
    da = (v[k + 3], v[k + 4], v[k + 5], v[k + 6])
    wa = (w[k + 3], w[k + 4], w[k + 5], w[k + 6])
    onep = 1.0 + q[k + 7]
    fa_wa = _F_times(a, wa)
    fa_da = _F_times(a, da)
    fda_wa = _F_times(da, wa)
    return (
        2.0 * (v[k + 7] * fa_wa[0] + w[k + 7] * fa_da[0] + onep * fda_wa[0]),
        2.0 * (v[k + 7] * fa_wa[1] + w[k + 7] * fa_da[1] + onep * fda_wa[1]),
        2.0 * (v[k + 7] * fa_wa[2] + w[k + 7] * fa_da[2] + onep * fda_wa[2]),
    )


@njit(error_model="numpy", inline="always")
def _mass_row(a, rl, sa, l, e0, e1, e2, e3):
    """Row ``a`` of ``m ë``: ``Σ_b (ρA l) s_a s_b ∫ H_a H_b dξ  ë_b`` (``s = [1, l, 1, l]``)."""
    return _comb4(
        rl * sa * 1.0 * _MASS0[a, 0],
        rl * sa * l * _MASS0[a, 1],
        rl * sa * 1.0 * _MASS0[a, 2],
        rl * sa * l * _MASS0[a, 3],
        e0,
        e1,
        e2,
        e3,
    )


@njit(error_model="numpy", inline="always")
def _node_force(q, k, yr, yt, out):
    """``out[k:k+8] = Bᵀ`` of the node covector ``[yr, yt]``: ``∂r/∂r = I``,
    ``∂t/∂a = (1 + eps) F(a)``, ``∂t/∂eps = f(a)``."""
    a = (q[k + 3], q[k + 4], q[k + 5], q[k + 6])
    onep = 1.0 + q[k + 7]
    ga = _FT_times(a, yt)
    for i in range(3):
        out[k + i] = yr[i]
    for i in range(4):
        out[k + 3 + i] = onep * ga[i]
    out[k + 7] = _dot(_axis_e1(a), yt)


@njit(error_model="numpy", inline="always")
def _add_mass_times(q, l, rho_a, e0, e1, e2, e3, out):
    """``out = Bᵀ M_e ë`` for ``ë`` on the blocks ``[r_i, t_i, r_j, t_j]``: ``M_e = m ⊗ I3``,
    ``m_ab = ρA l s_a s_b ∫ H_a H_b dξ``, ``s = [1, l, 1, l]``."""
    rl = rho_a * l
    y0 = _mass_row(0, rl, 1.0, l, e0, e1, e2, e3)
    y1 = _mass_row(1, rl, l, l, e0, e1, e2, e3)
    y2 = _mass_row(2, rl, 1.0, l, e0, e1, e2, e3)
    y3 = _mass_row(3, rl, l, l, e0, e1, e2, e3)
    _node_force(q, 0, y0, y1, out)
    _node_force(q, 8, y2, y3, out)


@njit(error_model="numpy")
def backbone_inertia(q, v, dv, p, out):
    """``out = Bᵀ M_e (B q̈ + γ)``, the translational inertia force of the element (model.md §6;
    ``backbone.element_inertia_force``), ``p = [l, ρA]``."""
    l, rho_a = p[0], p[1]
    # ë = B q̈ + γ on the blocks [r_i, t_i, r_j, t_j]
    e0 = (dv[0], dv[1], dv[2])
    e1 = _tangent_acceleration(q, v, dv, 0)
    e2 = (dv[8], dv[9], dv[10])
    e3 = _tangent_acceleration(q, v, dv, 8)
    _add_mass_times(q, l, rho_a, e0, e1, e2, e3, out)


@njit(error_model="numpy")
def backbone_inertia_velocity(q, v, w, p, out):
    """``out = ∂(Bᵀ M_e (B q̈ + γ))/∂v · w = Bᵀ M_e ∂γ/∂v · w``, the velocity tangent of
    :func:`backbone_inertia` along ``w``, in real arithmetic (exact: ``γ`` is quadratic in ``v``)."""
    zero = (0.0, 0.0, 0.0)
    _add_mass_times(q, p[0], p[1], zero, _velocity_term_derivative(q, v, w, 0), zero,
                    _velocity_term_derivative(q, v, w, 8), out)
