"""Clamped rectangular plate modes and floating-frame modal integrals (model.md §5).

The solar array is a uniform rectangular Kirchhoff plate discretized with the 12-DOF
ACM element (Adini-Clough-Melosh, non-conforming): 4 nodes, nodal DOFs
``[w, θx = ∂w/∂y, θy = -∂w/∂x]``, interpolation space
``{1, ξ, η, ξ², ξη, η², ξ³, ξ²η, ξη², η³, ξ³η, ξη³}``.  Along every element edge ``w`` is the
cubic Hermite interpolant of the two edge nodes, so ``w`` is continuous across elements
(only the normal slope is not); :meth:`PlateModes.deflection` is therefore well defined on
element boundaries.

Local plate coordinates: ``x ∈ [0, length]`` along the span (root edge ``x = 0`` clamped),
``y ∈ [-width/2, width/2]`` along the chord.  Mesh: ``n_span x n_chord`` equal elements,
node ``(i, j)`` (``i`` along x, ``j`` along y) has number ``i (n_chord + 1) + j`` and global
DOFs ``3 node + [0, 1, 2]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg

# Element-local node order and natural coordinates (ξ, η) ∈ [-1, 1]².
_NODE_XI = np.array([-1.0, 1.0, 1.0, -1.0])
_NODE_ETA = np.array([-1.0, -1.0, 1.0, 1.0])
_N_GAUSS = 4  # 4x4 Gauss: exact for the mass (degree 6 per direction) and stiffness integrands


# ----------------------------------------------------------------------------------------------
# Element (model.md §5 item 1)
# ----------------------------------------------------------------------------------------------


def _monomials(xi: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, ...]:
    """ACM polynomial basis and its natural derivatives at points; each ``(n, 12)``.

    Returns ``P, P_ξ, P_η, P_ξξ, P_ηη, P_ξη``.
    """
    x = np.asarray(xi, dtype=float).reshape(-1)
    e = np.asarray(eta, dtype=float).reshape(-1)
    o, z = np.ones_like(x), np.zeros_like(x)
    P = np.stack([o, x, e, x * x, x * e, e * e, x**3, x * x * e, x * e * e, e**3, x**3 * e, x * e**3], -1)
    Px = np.stack([z, o, z, 2 * x, e, z, 3 * x * x, 2 * x * e, e * e, z, 3 * x * x * e, e**3], -1)
    Pe = np.stack([z, z, o, z, x, 2 * e, z, x * x, 2 * x * e, 3 * e * e, x**3, 3 * x * e * e], -1)
    Pxx = np.stack([z, z, z, 2 * o, z, z, 6 * x, 2 * e, z, z, 6 * x * e, z], -1)
    Pee = np.stack([z, z, z, z, z, 2 * o, z, z, 2 * x, 6 * e, z, 6 * x * e], -1)
    Pxe = np.stack([z, z, z, z, o, z, z, 2 * x, 2 * e, z, 3 * x * x, 3 * e * e], -1)
    return P, Px, Pe, Pxx, Pee, Pxe


@lru_cache(maxsize=32)
def _coefficient_inverse(a: float, b: float) -> np.ndarray:
    """``C⁻¹`` (12, 12) mapping element DOFs to basis coefficients, half-sides ``a`` (x), ``b`` (y)."""
    P, Px, Pe, *_ = _monomials(_NODE_XI, _NODE_ETA)
    # rows per node: w, θx = ∂w/∂y = (1/b) ∂w/∂η, θy = -∂w/∂x = -(1/a) ∂w/∂ξ
    C = np.stack([P, Pe / b, -Px / a], axis=1).reshape(12, 12)
    Cinv = np.linalg.inv(C)
    Cinv.setflags(write=False)
    return Cinv


def acm_shape_functions(xi: np.ndarray, eta: np.ndarray, a: float, b: float) -> np.ndarray:
    """ACM shape functions ``N`` (n, 12) at natural coordinates ``xi``, ``eta`` (n,).

    ``w(ξ, η) = N @ d_e`` with element DOFs ``d_e = [w, θx, θy]`` of nodes
    ``(-1,-1), (1,-1), (1,1), (-1,1)`` (in that order); ``a``, ``b``: half side lengths (m) in x, y.
    """
    return _monomials(xi, eta)[0] @ _coefficient_inverse(float(a), float(b))


def acm_element_matrices(
    a: float, b: float, *, thickness: float, density: float, modulus: float, poisson: float
) -> tuple[np.ndarray, np.ndarray]:
    """Element stiffness and consistent mass (12, 12) of the ACM element (model.md §5 item 1).

    ``K_e = ∫ Bᵀ D_b B dA`` with curvatures ``B d = [w_xx, w_yy, 2 w_xy]`` and
    ``D_b = D [[1, ν, 0], [ν, 1, 0], [0, 0, (1-ν)/2]]``, ``D = E t³ / (12 (1-ν²))`` (N m);
    ``M_e = ρ t ∫ Nᵀ N dA`` (kg, kg m, kg m² entries).  4x4 Gauss quadrature (exact).
    ``a``, ``b``: half side lengths (m) along x, y.
    """
    g, wg = np.polynomial.legendre.leggauss(_N_GAUSS)
    xi, eta = (arr.ravel() for arr in np.meshgrid(g, g, indexing="ij"))
    wq = np.outer(wg, wg).ravel() * a * b  # dA = a b dξ dη
    P, _, _, Pxx, Pee, Pxe = _monomials(xi, eta)
    Cinv = _coefficient_inverse(float(a), float(b))
    N = P @ Cinv
    B = np.stack([Pxx @ Cinv / a**2, Pee @ Cinv / b**2, 2.0 * (Pxe @ Cinv) / (a * b)], axis=1)  # (g,3,12)
    D = modulus * thickness**3 / (12.0 * (1.0 - poisson**2))
    Db = D * np.array([[1.0, poisson, 0.0], [poisson, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - poisson)]])
    Ke = np.einsum("g,gki,kl,glj->ij", wq, B, Db, B)
    Me = density * thickness * np.einsum("g,gi,gj->ij", wq, N, N)
    return 0.5 * (Ke + Ke.T), 0.5 * (Me + Me.T)


# ----------------------------------------------------------------------------------------------
# Mesh and assembly
# ----------------------------------------------------------------------------------------------


def plate_mesh(length: float, width: float, n_span: int, n_chord: int) -> tuple[np.ndarray, np.ndarray]:
    """Structured mesh: node coordinates (n_nodes, 2) in m and element connectivity (n_el, 4).

    Element ``(i, j)`` (number ``i n_chord + j``) has nodes ``(i,j), (i+1,j), (i+1,j+1), (i,j+1)``.
    """
    xs = np.linspace(0.0, length, n_span + 1)
    ys = np.linspace(-0.5 * width, 0.5 * width, n_chord + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    nodes = np.column_stack([X.ravel(), Y.ravel()])
    ii, jj = (arr.ravel() for arr in np.meshgrid(np.arange(n_span), np.arange(n_chord), indexing="ij"))
    nc = n_chord + 1
    elements = np.column_stack([ii * nc + jj, (ii + 1) * nc + jj, (ii + 1) * nc + jj + 1, ii * nc + jj + 1])
    return nodes, elements


def _element_dofs(elements: np.ndarray) -> np.ndarray:
    """Global DOF numbers (n_el, 12) of each element, in element DOF order."""
    return (3 * elements[:, :, None] + np.arange(3)).reshape(len(elements), 12)


def assemble_plate(
    *,
    length: float,
    width: float,
    thickness: float,
    density: float,
    modulus: float,
    poisson: float,
    n_span: int,
    n_chord: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Dense global stiffness ``K_p`` and consistent mass ``M_p`` (n_dof, n_dof), all DOFs (no BCs).

    ``n_dof = 3 (n_span + 1)(n_chord + 1)``; DOF ``3 node + k``, ``k`` = w, θx, θy.
    """
    _, elements = plate_mesh(length, width, n_span, n_chord)
    Ke, Me = acm_element_matrices(
        0.5 * length / n_span,
        0.5 * width / n_chord,
        thickness=thickness,
        density=density,
        modulus=modulus,
        poisson=poisson,
    )
    dofs = _element_dofs(elements)
    n_dof = 3 * (n_span + 1) * (n_chord + 1)
    rows = np.broadcast_to(dofs[:, :, None], (len(dofs), 12, 12))
    cols = np.broadcast_to(dofs[:, None, :], (len(dofs), 12, 12))
    K = np.zeros((n_dof, n_dof))
    M = np.zeros((n_dof, n_dof))
    np.add.at(K, (rows, cols), np.broadcast_to(Ke, rows.shape))
    np.add.at(M, (rows, cols), np.broadcast_to(Me, rows.shape))
    return K, M


def clamped_dofs(n_span: int, n_chord: int) -> np.ndarray:
    """Global DOFs fixed by the root clamp (all three DOFs of the nodes at ``x = 0``)."""
    return np.arange(3 * (n_chord + 1))  # nodes (0, j) are numbered 0..n_chord


# ----------------------------------------------------------------------------------------------
# Modes
# ----------------------------------------------------------------------------------------------


def _locate(points: np.ndarray, length: float, width: float, n_span: int, n_chord: int):
    """Element index (n,) and natural coordinates ``ξ, η`` (n,) of local points (n, 2)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    tol = 1e-9 * max(length, width)
    x, y = p[:, 0], p[:, 1] + 0.5 * width
    if np.any((x < -tol) | (x > length + tol) | (y < -tol) | (y > width + tol)):
        raise ValueError("point outside the plate [0, length] x [-width/2, width/2]")
    dx, dy = length / n_span, width / n_chord
    i = np.clip(np.floor(x / dx).astype(int), 0, n_span - 1)
    j = np.clip(np.floor(y / dy).astype(int), 0, n_chord - 1)
    xi = np.clip(2.0 * (x - (i + 0.5) * dx) / dx, -1.0, 1.0)
    eta = np.clip(2.0 * (y - (j + 0.5) * dy) / dy, -1.0, 1.0)
    return i * n_chord + j, xi, eta


@dataclass(frozen=True, eq=False)
class PlateModes:
    """First modes of the root-clamped rectangular plate (model.md §5 item 1).

    Attributes
    ----------
    frequencies : (n_modes,) natural circular frequencies ω_j, rad/s, ascending.
    length, width, thickness : plate dimensions, m (length along span x, width along chord y).
    density : kg/m³.  modulus : Pa.  poisson : -.
    n_span, n_chord : number of elements along x and y.
    shapes : (n_dof, n_modes) mass-normalized nodal mode vectors over ALL DOFs (clamped ones 0),
        ``φᵀ M_p φ = I``; DOF ``3 node + k``, ``k`` = w (1/√kg), θx = ∂w/∂y, θy = -∂w/∂x
        (1/(√kg m)); the modal coordinate η is in √kg m.  Sign: ``w(length, 0) > 0``, or, for
        modes antisymmetric in the chord (w there ≈ 0), ``w(length, +width/2) > 0``, else the
        largest nodal ``|w|`` positive.
    """

    frequencies: np.ndarray
    length: float
    width: float
    thickness: float
    density: float
    modulus: float
    poisson: float
    n_span: int
    n_chord: int
    shapes: np.ndarray

    @property
    def n_modes(self) -> int:
        return self.shapes.shape[1]

    @property
    def mass(self) -> float:
        """Total plate mass ρ t L W, kg."""
        return self.density * self.thickness * self.length * self.width

    @property
    def nodes(self) -> np.ndarray:
        """Node coordinates (n_nodes, 2), m, local ``(x, y)``."""
        return plate_mesh(self.length, self.width, self.n_span, self.n_chord)[0]

    def deflection(self, points: np.ndarray) -> np.ndarray:
        """Modal transverse displacements ``w_j(x, y)`` (n_points, n_modes) at local points (n_points, 2).

        Evaluated with the ACM shape functions of the element containing each point; boundary
        points are allowed (``w`` is continuous across elements).  Units: 1/√kg (m per √kg m of
        modal coordinate).  Raises ``ValueError`` for points outside the plate.
        """
        return _deflection(self.shapes, self.length, self.width, self.n_span, self.n_chord, points)

    def edge_points(self) -> np.ndarray:
        """Output points (3, 2) (model.md §5 item 5): free-edge middle, corner ``-W/2``, corner ``+W/2``."""
        L, h = self.length, 0.5 * self.width
        return np.array([[L, 0.0], [L, -h], [L, h]])

    def quadrature(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gauss points of the FE discretization for modal integrals ``∫ f φ dm``.

        Returns local points (n_q, 2) m, mass weights ``dm`` (n_q,) kg and mode values
        ``w_j`` (n_q, n_modes) from the element shape functions (4x4 Gauss per element: exact for
        ``∫ p(x, y) φ dm`` with ``p`` of degree <= 4 per direction).
        """
        nodes, elements = plate_mesh(self.length, self.width, self.n_span, self.n_chord)
        a, b = 0.5 * self.length / self.n_span, 0.5 * self.width / self.n_chord
        g, wg = np.polynomial.legendre.leggauss(_N_GAUSS)
        xi, eta = (arr.ravel() for arr in np.meshgrid(g, g, indexing="ij"))
        N = acm_shape_functions(xi, eta, a, b)  # (g, 12), same for every element (uniform mesh)
        centers = nodes[elements].mean(axis=1)  # (n_el, 2)
        pts = centers[:, None, :] + np.stack([a * xi, b * eta], axis=-1)[None]
        values = np.einsum("gi,eim->egm", N, self.shapes[_element_dofs(elements)])
        dm = np.broadcast_to(self.density * self.thickness * a * b * np.outer(wg, wg).ravel(), pts.shape[:2])
        return pts.reshape(-1, 2), dm.reshape(-1).copy(), values.reshape(-1, self.n_modes)


def _deflection(shapes, length, width, n_span, n_chord, points) -> np.ndarray:
    el, xi, eta = _locate(points, length, width, n_span, n_chord)
    _, elements = plate_mesh(length, width, n_span, n_chord)
    N = acm_shape_functions(xi, eta, 0.5 * length / n_span, 0.5 * width / n_chord)  # (n, 12)
    return np.einsum("ni,nim->nm", N, shapes[_element_dofs(elements)[el]])


def clamped_plate_modes(
    *,
    length: float,
    width: float,
    thickness: float,
    density: float,
    modulus: float,
    poisson: float,
    n_span: int,
    n_chord: int,
    n_modes: int,
) -> PlateModes:
    """Lowest ``n_modes`` modes of the plate clamped at its root edge ``x = 0`` (model.md §5 item 1).

    Solves ``K_p φ = ω² M_p φ`` on the free DOFs (``scipy.linalg.eigh``), mass-normalizes
    (``φᵀ M_p φ = 1``) and fixes the sign (see :class:`PlateModes`).  Inputs in m, kg/m³, Pa;
    ``1 <= n_modes <= 3 n_span (n_chord + 1)`` (the number of free DOFs).
    """
    if n_span < 1 or n_chord < 1:
        raise ValueError("n_span and n_chord must be >= 1")
    K, M = assemble_plate(
        length=length,
        width=width,
        thickness=thickness,
        density=density,
        modulus=modulus,
        poisson=poisson,
        n_span=n_span,
        n_chord=n_chord,
    )
    free = np.setdiff1d(np.arange(K.shape[0]), clamped_dofs(n_span, n_chord))
    if not 1 <= n_modes <= free.size:
        raise ValueError(f"n_modes must be in [1, {free.size}]")
    lam, vec = scipy.linalg.eigh(
        K[np.ix_(free, free)], M[np.ix_(free, free)], subset_by_index=[0, n_modes - 1]
    )
    # eigh already M-normalizes; renormalize to make φᵀ M φ = 1 hold to round-off
    Mff = M[np.ix_(free, free)]
    vec = vec / np.sqrt(np.einsum("im,ij,jm->m", vec, Mff, vec))
    shapes = np.zeros((K.shape[0], n_modes))
    shapes[free] = vec
    # deterministic sign: w at free-edge middle > 0; if that is ≈ 0 (chord-antisymmetric mode),
    # w at the corner (length, +width/2) > 0; else the largest nodal |w| > 0.
    probe = _deflection(shapes, length, width, n_span, n_chord, [[length, 0.0], [length, 0.5 * width]])
    wmax = np.abs(shapes[0::3]).max(axis=0)
    big = shapes[0::3][np.argmax(np.abs(shapes[0::3]), axis=0), np.arange(n_modes)]
    thresh = 1e-6 * wmax
    ref = np.where(np.abs(probe[0]) > thresh, probe[0], np.where(np.abs(probe[1]) > thresh, probe[1], big))
    shapes *= np.where(ref < 0.0, -1.0, 1.0)
    shapes.setflags(write=False)
    omega = np.sqrt(np.clip(lam, 0.0, None))
    omega.setflags(write=False)
    return PlateModes(
        frequencies=omega,
        length=float(length),
        width=float(width),
        thickness=float(thickness),
        density=float(density),
        modulus=float(modulus),
        poisson=float(poisson),
        n_span=int(n_span),
        n_chord=int(n_chord),
        shapes=shapes,
    )


# ----------------------------------------------------------------------------------------------
# Floating-frame modal integrals (model.md §5 items 2-4)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ArrayInertia:
    """Inertia coefficients of one array in the base frame (model.md §5 item 3).

    mass : m_s = ∫ dm, kg.
    first_moment : S_s = ∫ ρ dm (3,), kg m.
    inertia : I_s = -∫ skew(ρ)² dm = ∫ (|ρ|² I - ρ ρᵀ) dm (3, 3), kg m², about the base-frame origin
        (the base centroid).
    P : n ⊗ ∫ φ dm (3, n_modes), √kg.
    H : ∫ skew(ρ) n φᵀ dm = ∫ (ρ × n) φᵀ dm (3, n_modes), √kg m.
    stiffness : ω_j² (n_modes,), 1/s² (modal stiffness of unit modal mass).
    frequencies : ω_j (n_modes,), rad/s.
    """

    mass: float
    first_moment: np.ndarray
    inertia: np.ndarray
    P: np.ndarray
    H: np.ndarray
    stiffness: np.ndarray
    frequencies: np.ndarray


def _unit_frame(span: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.asarray(span, dtype=float).reshape(3)
    n = np.asarray(normal, dtype=float).reshape(3)
    if abs(np.linalg.norm(s) - 1.0) > 1e-9 or abs(np.linalg.norm(n) - 1.0) > 1e-9 or abs(s @ n) > 1e-9:
        raise ValueError("span and normal must be orthonormal")
    return s, n, np.cross(n, s)


def array_inertia(
    modes: PlateModes, *, mount: np.ndarray, span: np.ndarray, normal: np.ndarray
) -> ArrayInertia:
    """Modal integrals of an array mounted in the base frame (model.md §5 items 2-3).

    Material point at local ``(x, y)``: ``ρ = mount + x span + y chord`` (base frame, m),
    ``chord = normal x span``; it deflects by ``w(x, y) = φ(x, y)ᵀ η`` along ``normal``.
    ``mount`` (3,): root-edge midpoint; ``span``, ``normal`` (3,): orthonormal unit vectors.

    Thin plate: all mass sits on the mid-surface (the thickness contributes no ``t²/12`` terms
    to ``I_s``).  ``m_s, S_s, I_s`` are analytic for the uniform rectangle; ``∫ φ dm`` and
    ``∫ (x, y) φ dm`` use the element shape functions at the Gauss points, so they equal
    ``uᵀ M_p φ`` for the nodal representations ``u`` of the fields 1, x, y (consistent with the FE
    mass matrix).
    """
    d = np.asarray(mount, dtype=float).reshape(3)
    s, n, c = _unit_frame(span, normal)
    L, W, m = modes.length, modes.width, modes.mass
    # analytic rigid-plate integrals: ∫x dm = m L/2, ∫y dm = 0, ∫x² = m L²/3, ∫y² = m W²/12, ∫xy = 0
    S = m * (d + 0.5 * L * s)
    sym = np.outer(d, s) + np.outer(s, d)
    second = m * (np.outer(d, d) + 0.5 * L * sym + L**2 / 3.0 * np.outer(s, s) + W**2 / 12.0 * np.outer(c, c))
    inertia = np.trace(second) * np.eye(3) - second
    # FE-consistent modal integrals
    pts, dm, w = modes.quadrature()
    q0 = dm @ w  # ∫ φ dm
    qx = (dm * pts[:, 0]) @ w  # ∫ x φ dm
    qy = (dm * pts[:, 1]) @ w  # ∫ y φ dm
    P = np.outer(n, q0)
    # ρ × n = d × n + x (s × n) + y (c × n)
    H = np.outer(np.cross(d, n), q0) + np.outer(np.cross(s, n), qx) + np.outer(np.cross(c, n), qy)
    omega = np.asarray(modes.frequencies)
    return ArrayInertia(
        mass=m,
        first_moment=S,
        inertia=0.5 * (inertia + inertia.T),
        P=P,
        H=H,
        stiffness=omega**2,
        frequencies=omega,
    )
