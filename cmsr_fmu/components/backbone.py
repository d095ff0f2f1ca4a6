"""Backbone rod: geometrically exact Euler-Bernoulli element with quaternion nodes (model.md §6).

Node coordinates ``q = [r (3, m), a (4, unit quaternion, scalar first), eps (1, -)]``; an
element couples two nodes, ``qe = [q_i, q_j]`` of shape ``(..., 16)``.  The element vectors
``e = [r_i, t_i, r_j, t_j]`` (``(..., 12)``) with the nodal tangent ``t = (1 + eps) A(a) e1``
drive a cubic Hermite centerline

    r(ξ) = H1 r_i + H2 l t_i + H3 r_j + H4 l t_j,   ξ ∈ [0, 1],  l = undeformed length.

Every kernel broadcasts over leading axes ``...`` (elements, plus the perturbation axis the
complex-step Jacobian adds) and is *complex-safe*: only +, -, *, /, sqrt and arctan on the
differentiated path, so ``derivatives.complex_step_jacobian`` of the force is the exact
tangent stiffness.  All integrals use 4-point Gauss-Legendre on ξ ∈ [0, 1]; Gauss points are
an array axis (no Python loops over elements or Gauss points).

Quaternion hemisphere (model.md §6): the relative rotation is ``q = a_i* ⊗ (s a_j)`` with
``s = sign(a_i·a_j)`` so that ``q0 > 0`` and ``2 atan2(q1, q0) = 2 arctan(q1/q0)``.  The ratio
``q1/q0`` does not depend on ``s`` at all, so the kernels evaluate ``2 arctan(q1/q0)`` of
the unsigned product ``a_i* ⊗ a_j``: this *is* the signed formula, needs no ``np.sign`` on
the differentiated path, and makes the element exactly blind to the sign of either nodal
quaternion (the tangent ``t`` is quadratic in ``a``).  The model still keeps neighbouring
quaternions in one hemisphere (``a_i·a_j > 0``) as model.md asks; ``q0 = 0`` (a 180° relative
rotation within one element) is the only excluded state.

Not in this module: the cross-section rotary (twist) inertia, which the system lumps on the
nodes as rigid bodies (model.md §6), and the unit-norm constraints (model.md §8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..derivatives import complex_step_jacobian

__all__ = [
    "GAUSS_POINTS",
    "GAUSS_WEIGHTS",
    "BackboneSection",
    "centerline",
    "element_B",
    "element_curvatures",
    "element_elastic_force",
    "element_gamma",
    "element_inertia_force",
    "element_kinetic_energy",
    "element_mass_matrix",
    "element_mass_matrix_constant",
    "element_momentum",
    "element_stiffness",
    "element_strain_energy",
    "element_vectors",
    "hermite_shape",
]


# ---------------------------------------------------------------------------------------------
# Section properties
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BackboneSection:
    """Cross-section stiffness and mass per unit undeformed length of a backbone.

    Fields are floats (or arrays broadcastable to the element axes ``...``).
    """

    EA: float
    """Axial stiffness E*A, N."""
    EI: float
    """Bending stiffness E*I (circular section, I2 = I3 = I), N m²."""
    GJ: float
    """Torsional stiffness G*J, N m²."""
    rho_A: float
    """Mass per unit length ρ*A, kg/m."""
    rho_Jp: float
    """Polar mass moment of inertia per unit length ρ*J_p (J_p = 2 I), kg m.  Not used here
    (the system lumps it on the nodes, model.md §6); carried for the assembler."""

    @classmethod
    def circular(cls, *, modulus: float, poisson: float, density: float, diameter: float) -> BackboneSection:
        """Solid circular section (model.md §6): ``A = π d²/4``, ``I = π d⁴/64``, ``J = 2 I``,
        ``G = E / (2 (1 + ν))``.

        ``modulus`` E in Pa, ``poisson`` ν (-), ``density`` ρ in kg/m³, ``diameter`` d in m.
        """
        area = np.pi * diameter**2 / 4.0
        inertia = np.pi * diameter**4 / 64.0
        polar = 2.0 * inertia
        shear = modulus / (2.0 * (1.0 + poisson))
        return cls(
            EA=modulus * area,
            EI=modulus * inertia,
            GJ=shear * polar,
            rho_A=density * area,
            rho_Jp=density * polar,
        )


# ---------------------------------------------------------------------------------------------
# Hermite shape functions and quadrature (model.md §6)
# ---------------------------------------------------------------------------------------------
def hermite_shape(xi: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Cubic Hermite functions ``[H1, H2, H3, H4]`` (or their ξ-derivatives) at ``xi``.

    ``H1 = 1 - 3ξ² + 2ξ³``, ``H2 = ξ - 2ξ² + ξ³``, ``H3 = 3ξ² - 2ξ³``, ``H4 = ξ³ - ξ²``
    (model.md §6).  ``xi`` (n,) -> (n, 4).  ``derivative`` in {0, 1, 2}.
    """
    x = np.asarray(xi, dtype=float)
    one = np.ones_like(x)
    if derivative == 0:
        cols = [1 - 3 * x**2 + 2 * x**3, x - 2 * x**2 + x**3, 3 * x**2 - 2 * x**3, x**3 - x**2]
    elif derivative == 1:
        cols = [-6 * x + 6 * x**2, 1 - 4 * x + 3 * x**2, 6 * x - 6 * x**2, 3 * x**2 - 2 * x]
    elif derivative == 2:
        cols = [-6 * one + 12 * x, -4 * one + 6 * x, 6 * one - 12 * x, 6 * x - 2 * one]
    else:
        raise ValueError("derivative must be 0, 1 or 2")
    return np.stack(cols, axis=-1)


_x, _w = np.polynomial.legendre.leggauss(4)
GAUSS_POINTS = 0.5 * (_x + 1.0)
"""4-point Gauss-Legendre abscissae on ξ ∈ [0, 1] (exact for polynomials of degree ≤ 7)."""
GAUSS_WEIGHTS = 0.5 * _w
"""Matching weights, summing to 1."""
del _x, _w

_N0 = hermite_shape(GAUSS_POINTS, 0)  # (4 gauss, 4 blocks)
_N1 = hermite_shape(GAUSS_POINTS, 1)
_N2 = hermite_shape(GAUSS_POINTS, 2)
_MASS0 = _N0.T @ (GAUSS_WEIGHTS[:, None] * _N0)  # ∫ H_a H_b dξ (exact by Gauss: degree 6)
_INT0 = GAUSS_WEIGHTS @ _N0  # ∫ H_a dξ = [1/2, 1/12, 1/2, -1/12]
_EYE3 = np.eye(3)


# ---------------------------------------------------------------------------------------------
# Small complex-safe kernels in matmul form.  They equal rotations.cross / dot / axis_e1 /
# axis_e1_derivative (tested), but cost one or two numpy calls each instead of ten to twenty:
# at 20 elements the force is dominated by the per-call overhead of numpy.
# ---------------------------------------------------------------------------------------------
def _levi_civita() -> np.ndarray:
    eps = np.zeros((3, 3, 3))
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        eps[i, j, k], eps[i, k, j] = 1.0, -1.0
    return eps


_EPS9 = np.ascontiguousarray(_levi_civita().transpose(1, 2, 0).reshape(9, 3))  # [(j,k), i]


def _quadratic_e1() -> np.ndarray:
    """``Q`` (4, 4, 3) with ``f(a)_k = A(a) e1 = aᵀ Q_k a`` (model.md §2, first column of A)."""
    q = np.zeros((4, 4, 3))
    q[0, 0, 0], q[1, 1, 0], q[2, 2, 0], q[3, 3, 0] = 1.0, 1.0, -1.0, -1.0  # a0² + a1² - a2² - a3²
    q[1, 2, 1] = q[2, 1, 1] = q[0, 3, 1] = q[3, 0, 1] = 1.0  # 2 (a1 a2 + a0 a3)
    q[1, 3, 2] = q[3, 1, 2] = 1.0  # 2 (a1 a3 - a0 a2)
    q[0, 2, 2] = q[2, 0, 2] = -1.0
    return q


_QE1 = _quadratic_e1()
_QF16 = np.ascontiguousarray(_QE1.reshape(16, 3))  # f = (a ⊗ a) @ this
_QF_LIN = np.ascontiguousarray(2.0 * _QE1.transpose(0, 2, 1).reshape(4, 12))  # F(a) = (a @ this) -> (3, 4)
_QF_T = np.ascontiguousarray(2.0 * _QE1.transpose(0, 2, 1).reshape(12, 4))  # F(a)ᵀ g = (a ⊗ g) @ this
# q1 of a_i* ⊗ a_j is the bilinear form a_i · (P a_j), P antisymmetric (model.md §6 torsion);
# q0 = a_i · a_j
_P = np.array([[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -1.0], [0.0, 0.0, 1.0, 0.0]])
_PT = np.ascontiguousarray(_P.T)


def _outer_flat(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``x_m y_n`` flattened over (m, n): (..., m), (..., n) -> (..., m n)."""
    o = x[..., :, None] * y[..., None, :]
    return o.reshape(o.shape[:-2] + (o.shape[-2] * o.shape[-1],))


def _cross(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Complex-safe ``x x y`` over the last axis (== rotations.cross)."""
    return _outer_flat(x, y) @ _EPS9


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Complex-safe, non-conjugating ``x · y`` over the last axis (== rotations.dot)."""
    return np.add.reduce(x * y, axis=-1)


def _f(a: np.ndarray) -> np.ndarray:
    """``f(a) = A(a) e1`` (..., 3) (== rotations.axis_e1)."""
    return _outer_flat(a, a) @ _QF16


def _F(a: np.ndarray) -> np.ndarray:
    """``F(a) = ∂f/∂a`` (..., 3, 4) (== rotations.axis_e1_derivative)."""
    return (a @ _QF_LIN).reshape(a.shape[:-1] + (3, 4))


def _FT_times(a: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``F(a)ᵀ g`` (..., 4) for ``g`` (..., 3)."""
    return _outer_flat(a, g) @ _QF_T


# ---------------------------------------------------------------------------------------------
# Kinematics: e(q), B(q), γ(q, dq)
# ---------------------------------------------------------------------------------------------
def _nodes(qe: np.ndarray):
    """Split ``qe (..., 16)`` into ``r (..., 2, 3)``, ``a (..., 2, 4)``, ``eps (..., 2, 1)``."""
    qn = qe.reshape(qe.shape[:-1] + (2, 8))
    return qn[..., 0:3], qn[..., 3:7], qn[..., 7:8]


def _block_scale(length) -> np.ndarray:
    """``[1, l, 1, l]`` (..., 4): the Hermite coefficients multiply ``[r_i, l t_i, r_j, l t_j]``."""
    l = np.asarray(length, dtype=float)
    one = np.ones_like(l)
    return np.stack([one, l, one, l], axis=-1)


def element_vectors(qe: np.ndarray) -> np.ndarray:
    """Element vectors ``e = [r_i, t_i, r_j, t_j]`` (..., 12) from ``qe`` (..., 16).

    ``t = (1 + eps) f(a)``, ``f(a) = A(a) e1`` (model.md §6); positions in m, tangents
    dimensionless (|t| = 1 + eps for a unit quaternion).
    """
    r, a, eps = _nodes(qe)
    t = (1.0 + eps) * _f(a)
    return np.concatenate([r, t], axis=-1).reshape(qe.shape[:-1] + (12,))


def _node_tangent_jacobian(qe: np.ndarray) -> np.ndarray:
    """``T_k = ∂t_k/∂[a_k, eps_k] = [(1+eps) F(a), f(a)]`` (..., 2, 3, 5) (model.md §6)."""
    _, a, eps = _nodes(qe)
    return np.concatenate([(1.0 + eps)[..., None] * _F(a), _f(a)[..., None]], axis=-1)


def element_B(qe: np.ndarray) -> np.ndarray:
    """Jacobian ``B = ∂e/∂qe`` (..., 12, 16), so that ``de = B dq``.

    Block-diagonal over the two nodes; per node ``∂r/∂r = I``, ``∂t/∂a = (1+eps) F(a)``,
    ``∂t/∂eps = f(a)`` (model.md §6: ``dt = (1+eps) F(a) da + deps f(a)``).
    """
    tj = _node_tangent_jacobian(qe)
    out = np.zeros(qe.shape[:-1] + (12, 16), dtype=tj.dtype)
    for k in range(2):  # the two nodes (not elements)
        out[..., 6 * k : 6 * k + 3, 8 * k : 8 * k + 3] = _EYE3
        out[..., 6 * k + 3 : 6 * k + 6, 8 * k + 3 : 8 * k + 8] = tj[..., k, :, :]
    return out


def _element_rates(qe: np.ndarray, dqe: np.ndarray) -> np.ndarray:
    """``de = B dq`` as (..., 2, 6) = per node ``[dr, dt]``, without forming B."""
    _, a, eps = _nodes(qe)
    dr, da, deps = _nodes(dqe)
    dt = (1.0 + eps) * (_F(a) @ da[..., None])[..., 0] + deps * _f(a)  # model.md §6 dt
    shape = np.broadcast_shapes(dr.shape, dt.shape)
    return np.concatenate([np.broadcast_to(dr, shape), np.broadcast_to(dt, shape)], axis=-1)


def element_gamma(qe: np.ndarray, dqe: np.ndarray) -> np.ndarray:
    """Velocity term ``γ`` (..., 12) of ``dde = B ddq + γ`` (model.md §6).

    Position slots zero; tangent slots ``2 deps F(a) da + (1 + eps) F(da) da``.
    ``qe``, ``dqe``: (..., 16) (``dqe`` in the units of ``qe`` per second).
    """
    _, a, eps = _nodes(qe)
    _, da, deps = _nodes(dqe)
    fa_da = (_F(a) @ da[..., None])[..., 0]  # F(a) da
    fda_da = (_F(da) @ da[..., None])[..., 0]  # F(da) da
    gt = 2.0 * deps * fa_da + (1.0 + eps) * fda_da  # model.md §6 ddt
    return np.concatenate([np.zeros_like(gt), gt], axis=-1).reshape(gt.shape[:-2] + (12,))


def _scaled_vectors(qe: np.ndarray, length) -> np.ndarray:
    """``es = [r_i, l t_i, r_j, l t_j]`` (..., 4, 3), so that ``r(ξ) = N(ξ) @ es``."""
    r, a, eps = _nodes(qe)
    l = np.asarray(length, dtype=float)
    t = (1.0 + eps) * _f(a)  # nodal tangents, model.md §6
    return np.concatenate([r, l[..., None, None] * t], axis=-1).reshape(qe.shape[:-1] + (4, 3))


def centerline(qe: np.ndarray, length, xi: np.ndarray) -> np.ndarray:
    """Hermite centerline ``r(ξ) = H1 r_i + H2 l t_i + H3 r_j + H4 l t_j`` (model.md §6).

    ``qe`` (..., 16), ``length`` l (...,) in m (broadcastable), ``xi`` (n_xi,) in [0, 1].
    Returns (..., n_xi, 3) in m.
    """
    return hermite_shape(xi, 0) @ _scaled_vectors(qe, length)


# ---------------------------------------------------------------------------------------------
# Strain measures and energy (model.md §6)
#
# Internally the strain kernels put the vector components FIRST: nodal quantities are
# (3 or 4, ..., 2 nodes), Gauss-point quantities (3, ..., 4 Gauss points), scalars (..., 4).
# Then every product runs over long contiguous trailing axes, and the constant maps (Hermite
# matrices, f(a), F(a)ᵀ, cross products) are single 2-D matrix products.  Same formulas.
# ---------------------------------------------------------------------------------------------
_N1T = np.ascontiguousarray(_N1.T)  # es @ _N1T = r_ξ at the Gauss points
_N2T = np.ascontiguousarray(_N2.T)
_NXW = np.ascontiguousarray(np.concatenate([_N1, _N2], axis=0) * np.tile(GAUSS_WEIGHTS, 2)[:, None])
_Q16T = np.ascontiguousarray(_QF16.T)  # (3, 16): f(a) = _Q16T @ (a ⊗ a)
_QFT4 = np.ascontiguousarray(_QF_T.T)  # (4, 12): F(a)ᵀ g = _QFT4 @ (a ⊗ g)
_EPS39 = np.ascontiguousarray(_EPS9.T)  # (3, 9): x x y = _EPS39 @ (x ⊗ y)
_SIGN_NODE = np.array([1.0, -1.0])


def _lmap(mat: np.ndarray, x: np.ndarray, k: int) -> np.ndarray:
    """``mat`` (m, n) applied to the first ``k`` axes of ``x`` (flattened to n): (m, ...)."""
    return (mat @ x.reshape(mat.shape[1], -1)).reshape(mat.shape[:1] + x.shape[k:])


def _cdot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Non-conjugating dot over the FIRST axis (components first)."""
    return np.add.reduce(x * y, axis=0)


def _ccross(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Complex-safe cross product over the FIRST axis (components first)."""
    return _lmap(_EPS39, x[:, None] * y[None, :], 2)


class _StrainState:
    """Quantities the energy and its gradient share (components-first layout, g = 4 Gauss)."""

    def __init__(self, qe: np.ndarray, length):
        lead = qe.shape[:-1]
        self.l = l = np.asarray(length, dtype=float)
        qn = qe.reshape(lead + (2, 8))
        qn = qn.transpose((qn.ndim - 1,) + tuple(range(qn.ndim - 1)))  # (8, ..., 2)
        r, self.a, eps = qn[0:3], qn[3:7], qn[7]
        a = self.a
        self.fa = fa = _lmap(_Q16T, a[:, None] * a[None, :], 2)  # f(a) = A(a) e1 (3, ..., 2)
        self.onep = onep = 1.0 + eps
        self.t = t = onep * fa  # nodal tangents t = (1 + eps) f(a), model.md §6
        es = np.stack([r, l[..., None] * t], axis=-1)  # (3, ..., 2 nodes, [r, l t])
        # r_ξ and r_ξξ at the Gauss points from r(ξ) = H1 r_i + H2 l t_i + H3 r_j + H4 l t_j
        es2 = es.reshape(-1, 4)
        gshape = es.shape[:-2] + (4,)
        self.p = p = (es2 @ _N1T).reshape(gshape)  # p = r_ξ (3, ..., g)
        self.pp = pp = (es2 @ _N2T).reshape(gshape)  # p_ξ = r_ξξ
        self.c = c = _ccross(p, pp)  # r_ξ x r_ξξ
        # holonomy of the Hermite unit tangent t̂ = p/|p| from u = t̂_i (model.md §6, Fuller):
        # (u x t̂)·t̂_ξ / (1 + u·t̂) = [u, p, p_ξ] / (|p| (|p| + u·p)),  [u, p, p_ξ] = u·(p x p_ξ)
        ti = t[..., 0]
        self.ti_n = ti_n = np.sqrt(_cdot(ti, ti))
        self.u = u = ti / ti_n
        self.z = z = np.concatenate([p, pp, c], axis=-1)  # (3, ..., 12)
        zz = _cdot(z, z)
        uz = _cdot(u[..., None], z)
        self.n2 = n2 = zz[..., :4]  # |p|²
        self.pp2 = zz[..., 4:8]  # |p_ξ|²
        self.c2 = zz[..., 8:]  # |p x p_ξ|²
        self.pdp = _cdot(p, pp)  # p·p_ξ
        self.n = n = np.sqrt(n2)  # |r_ξ|
        self.m = m = uz[..., :4]  # u·p
        self.den = den = n * (n + m)
        self.psi = psi = uz[..., 8:] / den
        hol = psi @ GAUSS_WEIGHTS  # h_e
        # relative twist: q = a_i* ⊗ a_j, q0 = a_i·a_j, q1 = a_i·(P a_j); 2 atan2(q1, q0) in the
        # hemisphere q0 > 0 equals 2 arctan(q1/q0) for either sign of the product (module doc)
        self.pa = pa = _lmap(_P, a, 1)  # [P a_i, P a_j]
        self.q0 = q0 = _cdot(a[..., 0], a[..., 1])
        self.q1 = q1 = _cdot(a[..., 0], pa[..., 1])
        self.theta = 2.0 * np.arctan(q1 / q0) - hol  # θ = κ_t l, model.md §6


def element_curvatures(qe: np.ndarray, length):
    """Strain measures of model.md §6 (diagnostics).

    Returns ``(eps_g, kappa_b2_g, kappa_t)``: axial strain ``|r'| - 1`` (..., 4) and squared
    bending curvature ``|r' x r''|² / |r'|⁴`` (..., 4, in 1/m²) at the 4 Gauss points
    ``GAUSS_POINTS``, and the element torsion ``κ_t = [2 atan2(q1, q0) - h_e] / l`` (..., in
    1/m).  ``'`` is d/ds with s the undeformed arc length (``r' = r_ξ / l``).
    """
    st = _StrainState(qe, length)
    lg = st.l[..., None]
    return st.n / lg - 1.0, st.c2 / (lg * lg * st.n2 * st.n2), st.theta / st.l


def element_strain_energy(qe: np.ndarray, length, section: BackboneSection) -> np.ndarray:
    """Strain energy ``U = 1/2 ∫_0^l [EA ε² + EI κ_b² + GJ κ_t²] ds`` (...,) in J (model.md §6).

    ``qe`` (..., 16) real or complex, ``length`` l in m broadcastable to ``...``.  4-point
    Gauss in ξ, ``ds = l dξ``; κ_t is one value per element, so its integral is ``GJ θ² / l``
    with ``θ = κ_t l``.
    """
    st = _StrainState(qe, length)
    l, lg = st.l, st.l[..., None]
    ea, ei, gj = (np.asarray(x, dtype=float) for x in (section.EA, section.EI, section.GJ))
    eps_g = st.n / lg - 1.0  # ε = |r'| - 1
    kb2 = st.c2 / (lg * lg * st.n2 * st.n2)  # κ_b² = |r' x r''|² / |r'|⁴
    u_ab = 0.5 * l * ((ea[..., None] * eps_g * eps_g + ei[..., None] * kb2) @ GAUSS_WEIGHTS)
    return u_ab + 0.5 * gj * st.theta * st.theta / l


def element_elastic_force(qe: np.ndarray, length, section: BackboneSection) -> np.ndarray:
    """Elastic generalized force ``-∂U/∂qe`` (..., 16) in N (r slots), N m (a, eps slots).

    ``qe`` (..., 16) real or complex, ``length`` l in m broadcastable to ``...``.  Analytic
    chain rule (model.md §6).  Per Gauss point, with ``p = r_ξ``, ``p_ξ = r_ξξ``, ``n = |p|``,
    ``c = p x p_ξ`` (``|c|² = n² |p_ξ|² - (p·p_ξ)²``):

    - axial ``w_a = l/2 EA (n/l - 1)²``: ``∂w_a/∂p = EA (1/l - 1/n) p``;
    - bending ``w_b = EI |c|² / (2 l n⁴)``, ``k_b = EI / (l n⁴)``:
      ``∂w_b/∂p = k_b [(|p_ξ|² - 2 |c|²/n²) p - (p·p_ξ) p_ξ]``,
      ``∂w_b/∂p_ξ = k_b [n² p_ξ - (p·p_ξ) p]``;
    - torsion ``GJ θ²/(2l)``, ``θ = φ - h``, ``φ = 2 arctan(q1/q0)``, ``h = Σ w_g ψ_g``,
      ``ψ = u·c / D``, ``D = n (n + u·p)``:
      ``∂ψ/∂p = (p_ξ x u)/D - ψ (2p + (u·p) p/n + n u)/D``, ``∂ψ/∂p_ξ = (u x p)/D``,
      ``∂ψ/∂u = (c - ψ n p)/D``, ``∂u/∂t_i = (I - u uᵀ)/|t_i|``,
      ``∂φ/∂a = 2 (q0 ∂q1/∂a - q1 ∂q0/∂a)/(q0² + q1²)``.

    Gauss-point gradients map to ``[r_i, l t_i, r_j, l t_j]`` with the Hermite derivative
    matrices, then to ``q`` through ``Bᵀ`` (``∂t/∂a = (1+eps) F(a)``, ``∂t/∂eps = f(a)``).
    Complex-safe, so its complex-step Jacobian is the exact stiffness.
    """
    st = _StrainState(qe, length)
    l, p, pp, n, n2, pdp, u, psi = st.l, st.p, st.pp, st.n, st.n2, st.pdp, st.u, st.psi
    ea, ei, gj = (np.asarray(x, dtype=float) for x in (section.EA, section.EI, section.GJ))
    lg = l[..., None]  # against the Gauss axis
    tau = gj * st.theta / l  # ∂U/∂θ (...)
    kb = (ei / l)[..., None] / (n2 * n2)  # EI / (l n⁴)
    tpd = tau[..., None] / st.den  # τ / D
    tpsi = tpd * psi
    ug = u[..., None]
    ux = _ccross(ug, st.z[..., :8])  # [u x p | u x p_ξ]
    # ∂U/∂p, ∂U/∂p_ξ at the Gauss points (3, ..., g): axial + bending + (-τ ∂h/∂.)
    s_p = ea[..., None] * (1.0 / lg - 1.0 / n) + kb * (st.pp2 - 2.0 * st.c2 / n2) + tpsi * (2.0 + st.m / n)
    g_p = s_p * p - (kb * pdp) * pp + tpd * ux[..., 4:] + (tpsi * n) * ug
    g_pp = (kb * n2) * pp - (kb * pdp) * p - tpd * ux[..., :4]
    g_x = np.concatenate([g_p, g_pp], axis=-1)
    g_es = (g_x.reshape(-1, 8) @ _NXW).reshape(g_x.shape[:-1] + (2, 2))  # ∂U/∂[r, l t] (3, ..., 2, 2)
    g_r = g_es[..., 0]  # ∂U/∂r (3, ..., 2)
    g_t = lg * g_es[..., 1]  # ∂U/∂t through p, p_ξ (fresh array)
    # holonomy through u = t_i/|t_i|: ∂U/∂u = -τ Σ_g w_g (c - ψ n p)/D, projected by (I - u uᵀ)/|t_i|
    wt = tpd * GAUSS_WEIGHTS
    g_u = np.add.reduce((wt * psi * n) * p - wt * st.c, axis=-1)
    g_t[..., 0] += (g_u - u * _cdot(u, g_u)) / st.ti_n
    # through t = (1 + eps) f(a): Bᵀ
    a = st.a
    g_a = st.onep * _lmap(_QFT4, a[:, None] * g_t[None, :], 2)  # (1+eps) F(a)ᵀ ∂U/∂t
    g_eps = _cdot(st.fa, g_t)
    # torsion, quaternion part: ∂U/∂a += τ ∂φ/∂a (model.md §6); with ā = [a_j, a_i]:
    # ∂q0/∂a = ā, ∂q1/∂a = [P a_j, -P a_i]
    q0, q1 = st.q0[..., None], st.q1[..., None]
    k = 2.0 * tau[..., None] / (q0 * q0 + q1 * q1)
    g_a = g_a + (k * q0) * (st.pa[..., ::-1] * _SIGN_NODE) - (k * q1) * a[..., ::-1]
    grad = np.concatenate([g_r, g_a, g_eps[None]], axis=0)  # (8, ..., 2)
    return -grad.transpose(tuple(range(1, grad.ndim)) + (0,)).reshape(qe.shape[:-1] + (16,))


def _force_kernel(y, length, ea, ei, gj):
    """Force of ``qe = [0, y]``: ``y = [a_i, eps_i, r_j - r_i, a_j, eps_j]`` (..., 13)."""
    qe = np.concatenate([np.zeros(y.shape[:-1] + (3,), dtype=y.dtype), y], axis=-1)
    return element_elastic_force(qe, length, BackboneSection(EA=ea, EI=ei, GJ=gj, rho_A=0.0, rho_Jp=0.0))


def element_stiffness(qe: np.ndarray, length, section: BackboneSection) -> np.ndarray:
    """Tangent stiffness ``K = -∂f/∂qe = ∂²U/∂qe²`` (..., 16, 16), exact by complex step of
    ``element_elastic_force`` (``derivatives.complex_step_jacobian``).

    ``qe`` real (..., 16) (flattened internally to (n_el, 16)), ``length`` (...,) in m.
    Units: N/m (r-r), N (r-a, r-eps), N m (a, eps blocks).
    Section fields may be scalars or arrays broadcastable to ``...``.  The force depends on
    ``r_i, r_j`` only through ``r_j - r_i`` (H1' + H3' = 0), so the Jacobian is taken w.r.t.
    the 13 coordinates ``[a_i, eps_i, r_j - r_i, a_j, eps_j]`` and ``∂f/∂r_i = -∂f/∂r_j``
    (3 fewer complex evaluations per element).
    """
    qe = np.asarray(qe, dtype=float)
    lead = qe.shape[:-1]
    flat = qe.reshape(-1, 16)
    n_el = flat.shape[0]

    def spread(x):
        return np.broadcast_to(np.asarray(x, dtype=float), lead).reshape(n_el)

    y = flat[:, 3:].copy()
    y[:, 5:8] -= flat[:, 0:3]
    args = [spread(x) for x in (length, section.EA, section.EI, section.GJ)]
    jac = complex_step_jacobian(_force_kernel, y, *args)  # (n_el, 16, 13) = ∂f/∂y
    k = np.empty((n_el, 16, 16))
    k[:, :, 3:] = -jac  # q[3:] = [a_i, eps_i, r_j, a_j, eps_j] ↔ y (∂/∂r_j = ∂/∂(r_j - r_i))
    k[:, :, 0:3] = jac[:, :, 5:8]  # ∂f/∂r_i = -∂f/∂(r_j - r_i)
    return k.reshape(lead + (16, 16))


# ---------------------------------------------------------------------------------------------
# Translational inertia (model.md §6)
# ---------------------------------------------------------------------------------------------
def _mass_blocks(length, section: BackboneSection) -> np.ndarray:
    """Scalar mass matrix ``m`` (..., 4, 4) in kg over the blocks ``[r_i, t_i, r_j, t_j]``:
    ``M_e = m ⊗ I3``, ``m_ab = ρA l ∫ N_a N_b dξ``, ``N = [H1, l H2, H3, l H4]``."""
    l = np.asarray(length, dtype=float)
    s = _block_scale(l)
    rho_a = np.asarray(section.rho_A, dtype=float)
    return (rho_a * l)[..., None, None] * s[..., :, None] * s[..., None, :] * _MASS0


def element_mass_matrix_constant(length, section: BackboneSection) -> np.ndarray:
    """``M_e = ρA l ∫ SᵀS dξ`` (..., 12, 12) over ``e = [r_i, t_i, r_j, t_j]``, constant.

    Units kg (r-r), kg m (r-t), kg m² (t-t).  ``length`` (...,) in m.
    """
    m = _mass_blocks(length, section)
    full = m[..., :, None, :, None] * _EYE3[:, None, :]
    return full.reshape(m.shape[:-2] + (12, 12))


def element_mass_matrix(qe: np.ndarray, length, section: BackboneSection) -> np.ndarray:
    """Generalized translational mass ``Bᵀ M_e B`` (..., 16, 16) (model.md §6).

    Assembled from the node blocks of B (``I3`` and ``T_k = [(1+eps) F(a), f(a)]``) without
    forming B.  Rank 12: per node it is singular along the gauge ``(δa, δeps) = (a, -2(1+eps))``
    (unit ``a``; closed by the norm constraint, model.md §2) and along the twist
    ``δa = a ⊗ [0, e1]`` (the twist inertia is lumped on the nodes by the system, model.md §6).
    """
    tj = _node_tangent_jacobian(qe)  # (..., node, 3, 5)
    mm = _mass_blocks(length, section)
    mm = mm.reshape(mm.shape[:-2] + (2, 2, 2, 2))  # [node k, r|t, node l, r|t]
    lead = np.broadcast_shapes(tj.shape[:-3], mm.shape[:-4])
    out = np.zeros(lead + (2, 8, 2, 8), dtype=tj.dtype)
    tj_l = np.moveaxis(tj, -3, -2)[..., None, :, :, :]  # T_l at (k, 3, l, 5)
    tjt_k = np.swapaxes(tj, -1, -2)[..., :, :, None, :]  # T_kᵀ at (k, 5, l, 3)
    ttt = np.swapaxes(tj, -1, -2)[..., :, None, :, :] @ tj[..., None, :, :, :]  # T_kᵀ T_l (k, l, 5, 5)
    out[..., :, 0:3, :, 0:3] = mm[..., :, 0, :, 0][..., :, None, :, None] * _EYE3[:, None, :]
    out[..., :, 0:3, :, 3:8] = mm[..., :, 0, :, 1][..., :, None, :, None] * tj_l
    out[..., :, 3:8, :, 0:3] = mm[..., :, 1, :, 0][..., :, None, :, None] * tjt_k
    out[..., :, 3:8, :, 3:8] = mm[..., :, 1, :, 1][..., :, None, :, None] * np.swapaxes(ttt, -3, -2)
    return out.reshape(lead + (16, 16))


def _generalized(qe: np.ndarray, g_e: np.ndarray) -> np.ndarray:
    """``Bᵀ g_e`` (..., 16) for a covector ``g_e`` (..., 2, 6) = per node ``[g_r, g_t]``."""
    _, a, eps = _nodes(qe)
    g_t = g_e[..., 3:6]
    g_a = (1.0 + eps) * _FT_times(a, g_t)  # (1+eps) F(a)ᵀ g_t
    g_eps = _dot(_f(a), g_t)[..., None]  # f(a)·g_t
    return np.concatenate([g_e[..., 0:3], g_a, g_eps], axis=-1).reshape(g_e.shape[:-2] + (16,))


def element_inertia_force(qe, dqe, ddqe, length, section: BackboneSection) -> np.ndarray:
    """Generalized inertia force ``Bᵀ M_e (B ddq + γ)`` (..., 16) in N / N m (model.md §6).

    ``qe``, ``dqe``, ``ddqe`` (..., 16).  Equals ``d/dt ∂T/∂dq - ∂T/∂q`` of
    ``T = 1/2 deᵀ M_e de`` (e is a function of q only, so ``∂T/∂q = Ḃᵀ M_e de`` cancels).
    """
    gam = element_gamma(qe, dqe)
    dde = _element_rates(qe, ddqe) + gam.reshape(gam.shape[:-1] + (2, 6))
    m = _mass_blocks(length, section)
    mdde = m @ dde.reshape(dde.shape[:-2] + (4, 3))
    return _generalized(qe, mdde.reshape(mdde.shape[:-2] + (2, 6)))


def element_kinetic_energy(qe, dqe, length, section: BackboneSection) -> np.ndarray:
    """Translational kinetic energy ``T = 1/2 deᵀ M_e de`` (...,) in J, ``de = B dq``."""
    de = _element_rates(qe, dqe)
    de = de.reshape(de.shape[:-2] + (4, 3))
    m = _mass_blocks(length, section)
    return 0.5 * np.sum(de * (m @ de), axis=(-2, -1))


def element_momentum(qe, dqe, length, section: BackboneSection):
    """Momentum of the translational mass: linear ``∫ρA ṙ ds`` (..., 3) in kg m/s and angular
    ``∫ρA r x ṙ ds`` about the inertial origin (..., 3) in kg m²/s.

    Exact (polynomial integrands): with ``r = Σ_a N_a e_a``, linear ``= ρA l Σ_a (∫N_a) de_a``,
    angular ``= Σ_ab m_ab e_a x de_b`` (``m`` the scalar mass matrix of ``M_e = m ⊗ I3``).
    """
    e = element_vectors(qe)
    e = e.reshape(e.shape[:-1] + (4, 3))
    de = _element_rates(qe, dqe)
    de = de.reshape(de.shape[:-2] + (4, 3))
    l = np.asarray(length, dtype=float)
    w = (np.asarray(section.rho_A, dtype=float) * l)[..., None] * _block_scale(l) * _INT0  # ρA l ∫N_a
    linear = np.sum(w[..., None] * de, axis=-2)
    angular = np.sum(_cross(e, _mass_blocks(length, section) @ de), axis=-2)
    return linear, angular
