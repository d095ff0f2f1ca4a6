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

from ..rotations import G_times, G_transpose_times, cross, quat_conj, rotate, rotate_directional, rotate_gradient, skew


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
    """
    a, da = q[..., 3:7], v[..., 3:7]
    ac = quat_conj(a)
    dr = v[..., :3]
    # d/dt (A0ᵀ ṙ0) = (∂(A0ᵀ ṙ0)/∂a0) ȧ0 + A0ᵀ r̈0, and ∂(A0ᵀ x)/∂a0 ȧ0 = rotate_derivative(a0*, x) ȧ0*
    du = rotate_directional(ac, dr, quat_conj(da))
    nu = np.concatenate([rotate(ac, dr), 2.0 * G_times(a, da), v[..., 7:]], axis=-1)
    dnu = np.concatenate([du + rotate(ac, dv[..., :3]),
                          2.0 * G_times(a, dv[..., 3:7]), dv[..., 7:]], axis=-1)
    p = nu @ Mb.T
    dp = dnu @ Mb.T
    p_u, p_w = p[..., :3], p[..., 3:6]
    # F_r0 = A0 ṗ_u + Ȧ0 p_u ;  Ȧ0 x = rotate_derivative(a0, x) ȧ0
    f_r = rotate(a, dp[..., :3]) + rotate_directional(a, p_u, da)
    # (∂(A0ᵀ ṙ0)/∂a0)ᵀ p_u = conj of the gradient of p_u · A(a0*) ṙ0 with respect to a0*
    f_a = (2.0 * G_transpose_times(a, dp[..., 3:6] - torque) + 4.0 * G_transpose_times(da, p_w)
           - quat_conj(rotate_gradient(ac, dr, p_u)))
    f_eta = dp[..., 6:] + body.modal_damping * v[..., 7:] + body.modal_stiffness * q[..., 7:]
    return np.concatenate([f_r - rotate(a, force), f_a, f_eta], axis=-1)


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
    ``r0 x A0 p_u + A0 p_w`` of base + arrays (∂L/∂ν of the model's Lagrangian)."""
    a = q[3:7]
    p = Mb @ quasi_velocities(q, v)
    lin = rotate(a, p[:3])
    return lin, cross(q[:3], lin) + rotate(a, p[3:6])
