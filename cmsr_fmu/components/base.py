"""The base spacecraft with its solar arrays as one floating-frame body (model.md §4, §5).

Coordinates ``[r0 (3), a0 (4), eta (n)]``: centroid position, unit quaternion, and the modal
coordinates of all arrays.  With the quasi-velocities ``ν = [u, w, η̇]``,
``u = A0ᵀ ṙ0`` (body-frame velocity) and ``w = 2 G(a0) ȧ0``, the kinetic energy of base plus
arrays (model.md §5.3, inertia coefficients at the undeformed arrays) is ``T = 1/2 νᵀ M_b ν``
with the *constant* matrix

    M_b = [[m I,      -skew(S), P],
           [skew(S),   I_o,     H],
           [Pᵀ,        Hᵀ,      I]]

(``m``, ``S``, ``I_o`` of base plus arrays about the centroid, ``P``, ``H`` the arrays' modal
integrals).  Lagrange's equations in ``(r0, a0, η)`` then read, with ``p = M_b ν``:

    F_r0 = d/dt (A0 p_u),
    F_a0 = 2 Gᵀ ṗ_w + 4 G(ȧ0)ᵀ p_w - (∂(A0ᵀ ṙ0)/∂a0)ᵀ p_u,
    F_η  = ṗ_η.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rotations import (
    G_matrix,
    G_times,
    cross,
    quat_conj,
    rotate,
    rotate_gradient,
    rotation_matrix,
    rotation_matrix_rate,
    skew,
)


@dataclass(frozen=True, eq=False)
class FloatingBody:
    """Constant inertia data of base + arrays; SI units, base frame at the centroid."""

    base_mass: float
    base_inertia: np.ndarray  # (3,) principal moments of the base alone
    mass: float  # base + arrays
    first_moment: np.ndarray  # (3,) S = Σ ∫ρ dm of the arrays
    inertia: np.ndarray  # (3, 3) about the centroid, base + arrays
    P: np.ndarray  # (3, n_modes)
    H: np.ndarray  # (3, n_modes)
    modal_stiffness: np.ndarray  # (n_modes,) ω_j²
    modal_damping: np.ndarray  # (n_modes,) 2 ζ ω_j

    @property
    def n_modes(self) -> int:
        return self.P.shape[1]

    def quasi_mass_matrix(self) -> np.ndarray:
        """``M_b`` ((6+n) x (6+n)), see the module docstring."""
        n = self.n_modes
        Mb = np.zeros((6 + n, 6 + n))
        Mb[:3, :3] = self.mass * np.eye(3)
        Mb[:3, 3:6] = -skew(self.first_moment)
        Mb[3:6, :3] = skew(self.first_moment)
        Mb[3:6, 3:6] = self.inertia
        Mb[:3, 6:] = self.P
        Mb[6:, :3] = self.P.T
        Mb[3:6, 6:] = self.H
        Mb[6:, 3:6] = self.H.T
        Mb[6:, 6:] = np.eye(n)
        return Mb


def quasi_velocities(q, v):
    """``ν = [A0ᵀ ṙ0, 2 G(a0) ȧ0, η̇]`` (..., 6+n)."""
    a = q[..., 3:7]
    u = rotate(quat_conj(a), v[..., :3])
    w = 2.0 * G_times(a, v[..., 3:7])
    return np.concatenate([u, w, v[..., 7:]], axis=-1)


def floating_body_residual(q, v, dv, body: FloatingBody, Mb, force, torque):
    """Inertia minus applied forces of base + arrays, ``(..., 7 + n)``.

    Applied: modal stiffness and damping of the arrays (model.md §5.4) and the base force
    ``f`` / torque ``τ`` in the body frame, ``Q_r0 = A0 f``, ``Q_a0 = 2 G(a0)ᵀ τ`` (§9).
    Written with the matrices ``A0``, ``Ȧ0``, ``G(a0)``, ``G(ȧ0)`` (a handful of batched
    products: this kernel runs at every Newton iteration for a single body).
    """
    a, da = q[..., 3:7], v[..., 3:7]
    dr = v[..., :3]
    A = rotation_matrix(a)
    dA = rotation_matrix_rate(a, da)
    G = G_matrix(np.stack([a, da], axis=-2))  # (..., 2, 3, 4): G(a0), G(ȧ0)
    At = np.swapaxes(A, -1, -2)
    # ν = [A0ᵀ ṙ0, 2 G(a0) ȧ0, η̇];  ν̇ = [Ȧ0ᵀ ṙ0 + A0ᵀ r̈0, 2 G(a0) ä0, η̈]  (G(ȧ0) ȧ0 = 0)
    u = _mv(At, dr)
    du = _mv(np.swapaxes(dA, -1, -2), dr) + _mv(At, dv[..., :3])
    nu = np.concatenate([u, 2.0 * _mv(G[..., 0, :, :], da), v[..., 7:]], axis=-1)
    dnu = np.concatenate([du, 2.0 * _mv(G[..., 0, :, :], dv[..., 3:7]), dv[..., 7:]], axis=-1)
    p = nu @ Mb.T
    dp = dnu @ Mb.T
    p_u, p_w = p[..., :3], p[..., 3:6]
    # F_r0 = A0 ṗ_u + Ȧ0 p_u - A0 f
    f_r = _mv(A, dp[..., :3] - force) + _mv(dA, p_u)
    # F_a0 = 2 G(a0)ᵀ (ṗ_w - τ) + 4 G(ȧ0)ᵀ p_w - ∂(ṙ0 · A(a0) p_u)/∂a0
    f_a = (2.0 * _mtv(G[..., 0, :, :], dp[..., 3:6] - torque) + 4.0 * _mtv(G[..., 1, :, :], p_w)
           - rotate_gradient(a, p_u, dr))
    f_eta = dp[..., 6:] + body.modal_damping * v[..., 7:] + body.modal_stiffness * q[..., 7:]
    return np.concatenate([f_r, f_a, f_eta], axis=-1)


def _mv(M, x):
    """Batched ``M x``."""
    return np.einsum("...ij,...j->...i", M, x)


def _mtv(M, x):
    """Batched ``Mᵀ x``."""
    return np.einsum("...ji,...j->...i", M, x)


def floating_body_energies(q, v, body: FloatingBody, Mb):
    """``(base kinetic, arrays kinetic, arrays elastic)``; the arrays' kinetic share is the
    total of ``T`` minus the base's own ``1/2 m_B |u|² + 1/2 wᵀ J_B w`` (it holds the coupling)."""
    nu = quasi_velocities(q, v)
    total = 0.5 * nu @ Mb @ nu
    u, w = nu[:3], nu[3:6]
    base = 0.5 * body.base_mass * u @ u + 0.5 * w @ (body.base_inertia * w)
    elastic = 0.5 * np.sum(body.modal_stiffness * q[7:] ** 2)
    return base, total - base, elastic


def floating_body_momentum(q, v, Mb):
    """Linear momentum ``A0 p_u`` and angular momentum about the inertial origin
    ``r0 x A0 p_u + A0 p_w`` of base + arrays (∂L/∂ν of the model's Lagrangian), each ``(..., 3)``
    for ``q (7+n,)`` and velocities ``v (..., 7+n)``."""
    a = q[3:7]
    p = quasi_velocities(np.broadcast_to(q, v.shape), v) @ Mb.T
    lin = rotate(a, p[..., :3])
    return lin, cross(q[:3], lin) + rotate(a, p[..., 3:6])
